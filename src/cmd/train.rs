//! `walker train`: a new run from a config, or `--resume` one from its checkpoint.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::progress::ProgressReporter;
use crate::error::UsageError;
use crate::{checkpoint, config};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// TOML config file, or the name of a built-in config (ppo, nac, nac-linear; see `walker
    /// config list`). Default: the built-in ppo.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Continue a run exactly from one of its checkpoints (its config is used).
    #[arg(long, conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Override `run.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override `run.threads` (0 = one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Override `run.total_steps` (with --resume: the new total to train to).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override `run.out`, the directory that holds run directories.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override `run.name`.
    #[arg(long)]
    pub name: Option<String>,
    /// Override `env.model` with an MJCF file.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

/// Set by Ctrl-C; the training loop checkpoints and stops when it sees it.
fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        // If a handler cannot be installed, Ctrl-C just kills the process as usual; periodic
        // checkpoints still bound the loss.
        let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
        flag
    })
    .clone()
}

/// A run directory that does not exist yet: `dir`, else `dir-2`, `dir-3`, ...
fn fresh_run_dir(dir: &Path) -> PathBuf {
    if !dir.exists() {
        return dir.to_path_buf();
    }
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    (2..)
        .map(|i| dir.with_file_name(format!("{name}-{i}")))
        .find(|d| !d.exists())
        .expect("some suffix is free")
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let overrides = config::Overrides {
        seed: a.seed,
        threads: a.threads,
        total_steps: a.steps,
        out: a.out.clone(),
        name: a.name.clone(),
        model: a.model.clone(),
    };
    let (plan, resume) = match &a.resume {
        Some(ckpt) => {
            if a.seed.is_some() || a.out.is_some() || a.name.is_some() || a.model.is_some() {
                return Err(UsageError(
                    "--resume continues the checkpoint's own run: only --steps and --threads may change".into(),
                )
                .into());
            }
            let bag = checkpoint::TensorBag::load(ckpt)?;
            let text = bag.meta_str("config")?.to_string();
            let file = format!("{} (embedded config)", ckpt.display());
            let mut cfg = config::Config::parse(&text, &file)?;
            // Checkpoints from before `[policy] precision` existed were trained in f64 (eval
            // reads them so too).
            cfg.policy.precision.get_or_insert(config::Precision::F64);
            let mut plan = cfg.plan(&overrides, &text, &file)?;
            // The checkpoint lives in <run>/checkpoints/: continue in that run directory.
            plan.run_dir = ckpt
                .parent()
                .and_then(Path::parent)
                .map(Path::to_path_buf)
                .unwrap_or_else(|| PathBuf::from("."));
            (plan, Some(bag))
        }
        None => {
            let (cfg, text, file) = match &a.config {
                Some(p) => {
                    let (text, file) = super::config::read(p)?;
                    (config::Config::parse(&text, &file)?, text, file)
                }
                None => (
                    config::Config::parse(config::DEFAULT_CONFIG, config::DEFAULT_CONFIG_NAME)?,
                    config::DEFAULT_CONFIG.to_string(),
                    config::DEFAULT_CONFIG_NAME.to_string(),
                ),
            };
            let mut plan = cfg.plan(&overrides, &text, &file)?;
            plan.run_dir = fresh_run_dir(&plan.run_dir);
            (plan, None)
        }
    };
    let start = resume
        .as_ref()
        .and_then(|b| b.meta_num::<u64>("env_steps").ok())
        .unwrap_or(0);
    eprintln!(
        "training {} for {} updates of {} steps ({} envs, {} threads) into {}",
        plan.config.algo_name(),
        plan.updates,
        plan.batch,
        plan.config.run.envs,
        plan.threads,
        plan.run_dir.display()
    );
    let mut bar = ProgressReporter::new(&plan, start);
    let stop = interrupt_flag();
    let result = crate::train::run(&plan, resume.as_ref(), &mut bar, &stop);
    bar.finish();
    let summary = result?;
    let last = summary.rows.last();
    eprintln!(
        "done: {} env steps, recent return {:.1}; final checkpoint {}",
        last.map_or(0, |r| r.env_steps),
        last.map_or(f64::NAN, |r| r.return_mean),
        summary.final_checkpoint.display()
    );
    if let Some(line) = &summary.learner_summary {
        eprintln!("note: {line}");
    }
    eprintln!(
        "evaluate it with: walker eval {}",
        summary.final_checkpoint.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fresh_run_dir_takes_the_first_free_suffix() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("tiny");
        assert_eq!(fresh_run_dir(&run), run);
        std::fs::create_dir(&run).unwrap();
        assert_eq!(fresh_run_dir(&run), tmp.path().join("tiny-2"));
        std::fs::create_dir(tmp.path().join("tiny-3")).unwrap();
        assert_eq!(fresh_run_dir(&run), tmp.path().join("tiny-2"));
        std::fs::create_dir(tmp.path().join("tiny-2")).unwrap();
        assert_eq!(fresh_run_dir(&run), tmp.path().join("tiny-4"));
    }
}
