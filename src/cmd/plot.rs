//! `walker plot`: several runs' reward curves in one SVG.

use std::path::PathBuf;

use crate::metrics::{line_plot_svg, read_curve};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run directories (each holding a metrics.csv).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output SVG file.
    #[arg(long, short, default_value = "curves.svg")]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value = "training return")]
    pub title: String,
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let mut named = Vec::new();
    for run in &a.runs {
        let name = run.file_name().map_or_else(
            || run.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        named.push((name, read_curve(run)?));
    }
    let series: Vec<(&str, &[(f64, f64)])> = named
        .iter()
        .map(|(n, c)| (n.as_str(), c.as_slice()))
        .collect();
    let svg = line_plot_svg(
        &series,
        "env steps",
        "mean return (recent episodes)",
        &a.title,
    )
    .map_err(anyhow::Error::msg)?;
    crate::checkpoint::write_atomic(&a.out, svg.as_bytes())?;
    println!("wrote {}", a.out.display());
    Ok(())
}
