//! A trial's objective: a column of its run's metrics.csv at the update where a budget ends.

use std::path::Path;

use anyhow::Context;

use crate::error::UsageError;

/// The objective of the run in `run_dir` at the update where it reached `until` env steps:
/// column `name` of that metrics.csv row.
pub(crate) fn read(run_dir: &Path, name: &str, until: u64) -> anyhow::Result<f64> {
    let path = run_dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let header: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
    if !header.contains(&name) {
        return Err(UsageError(format!(
            "{} has no column `{name}`, the sweep's objective; its columns are {}; set \
             [sweep] objective to one of them (eval_return_mean needs evaluation during \
             training)",
            path.display(),
            header.join(", ")
        ))
        .into());
    }
    let rows = crate::metrics::parse_columns(&text, &path, &["env_steps", name])?;
    rows.iter()
        .find(|r| r[0] as u64 >= until)
        .map(|r| r[1])
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{} ends before {until} env steps, where the trial's rung ends",
                path.display()
            )
        })
}
