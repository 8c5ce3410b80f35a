//! `walker export`: a checkpoint's policy alone, as safetensors or ONNX, for deployment.

use std::path::PathBuf;

use anyhow::Context;

use crate::error::UsageError;
use crate::export::{mean_actions, PolicyExport};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The checkpoint whose policy to export, or a run directory (its final checkpoint, else
    /// its newest).
    #[arg(value_name = "CKPT|RUNDIR")]
    pub checkpoint: PathBuf,
    /// The output: `.safetensors` (weights, normaliser, action bounds, metadata) or `.onnx`
    /// (float32 `obs` [N, obs_dim] -> `action` [N, act_dim], clipped to the control range).
    #[arg(long, short, alias = "out")]
    pub output: PathBuf,
    /// Instead of exporting, write to OUTPUT (.npy) walker's own deterministic actions for the
    /// raw observations in this .npy ([N, obs_dim]): normaliser, mean action and control range,
    /// as `walker eval` computes them. For checking an export against walker.
    #[arg(long, value_name = "OBS_NPY", hide = true)]
    pub mean_actions: Option<PathBuf>,
}

pub(crate) fn run(mut a: Args) -> anyhow::Result<()> {
    a.checkpoint = super::render::checkpoint_of(&a.checkpoint)?;
    let mut inputs = vec![a.checkpoint.as_path()];
    inputs.extend(a.mean_actions.as_deref());
    crate::checkpoint::refuse_clobber(&a.output, "--output", &inputs)?;
    let ext = a.output.extension().and_then(|e| e.to_str()).unwrap_or("");
    if let Some(obs_path) = &a.mean_actions {
        let bytes = std::fs::read(obs_path)
            .with_context(|| format!("cannot read {}", obs_path.display()))?;
        let (obs, n, _) =
            crate::npy::read_2d(&bytes).with_context(|| format!("{}", obs_path.display()))?;
        let actions = mean_actions(&a.checkpoint, &obs)?;
        let ad = actions.len() / n.max(1);
        crate::checkpoint::write_atomic(&a.output, &crate::npy::write_2d(&actions, n, ad))
            .with_context(|| format!("cannot write {}", a.output.display()))?;
        return Ok(());
    }
    let export = PolicyExport::from_checkpoint(&a.checkpoint)?;
    let bytes = match ext {
        "safetensors" => export.safetensors_bytes()?,
        "onnx" => crate::onnx::model_bytes(&export),
        _ => {
            return Err(UsageError(format!(
                "--output {}: the format comes from the extension; use .safetensors or .onnx",
                a.output.display()
            ))
            .into())
        }
    };
    crate::checkpoint::write_atomic(&a.output, &bytes)
        .with_context(|| format!("cannot write {}", a.output.display()))?;
    let layers: Vec<String> = export.layers.iter().map(|l| l.n_out.to_string()).collect();
    // Worded as the other commands' confirmations, and short (issue 27 #10 and #18).
    errln!(
        "wrote {}: the {} -> {} policy, {} bytes",
        a.output.display(),
        export.obs_dim(),
        layers.join(" -> "),
        bytes.len(),
    );
    Ok(())
}
