//! `best.toml`: the best trial's config, ready to train.

use std::path::PathBuf;

use anyhow::Context;

use crate::config::{self, RunHome};
use crate::sweep::record::{number, Record, Trial};
use crate::sweep::setup::Sweep;

/// `best.toml`: the best trial's resolved config, named `<sweep>-best`, with the base seed and
/// full budget, ready for `walker train -c`.
pub(crate) fn write(sw: &Sweep, best: &Trial, record: &Record) -> anyhow::Result<PathBuf> {
    let (mut config, source) = sw.trial_config(best.trial, &best.params)?;
    config.run.name = format!("{}-best", sw.name);
    let (plan, _) = config::prepare(config, &source, RunHome::Existing(PathBuf::new()))?;
    let last = best.scores.last().expect("scored");
    let text = format!(
        "# walker sweep {}: {} ({} = {} at {} steps, seeds {}); train it with\n\
         # `walker train -c <this file>`, and judge it on seeds the sweep never used.\n{}",
        sw.name,
        best.dir,
        record.objective,
        number(last.objective),
        last.steps,
        record
            .train_seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        plan.config.to_toml()
    );
    let text = if record.pbt.is_some() {
        format!(
            "# population-based training: these are {}'s values at the end; it trained with\n\
             # the schedule in sweep.json, so its run is in {0}/, not this config from scratch.\n{text}",
            best.dir
        )
    } else {
        text
    };
    let path = sw.dir.join("best.toml");
    crate::checkpoint::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}
