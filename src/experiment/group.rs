//! A group of runs: `<group>/seed-<s>/`, each an ordinary run directory, and the group's
//! summary `group.json`.
//!
//! Commands that read runs take a run directory (it holds `metrics.csv` or `checkpoints/`) or
//! a group (a directory whose children are run directories); [`runs_of`] tells them apart.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use crate::config::Config;
use crate::error::UsageError;
use crate::train::checkpoint_dir;

/// The run directory of `seed` in `group`.
pub(crate) fn seed_dir(group: &Path, seed: u64) -> PathBuf {
    group.join(format!("seed-{seed}"))
}

/// The file a finished group's summary is written to.
pub(crate) fn summary_path(group: &Path) -> PathBuf {
    group.join("group.json")
}

/// How far one seed's run has got.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Progress {
    /// Nothing to resume from: train from scratch.
    Fresh,
    /// Stopped before the end: resume from this checkpoint (the one with the most env steps).
    Stopped(PathBuf),
    /// `checkpoints/final.safetensors` exists.
    Finished(PathBuf),
}

/// How far the run in `run_dir` has got.
pub(crate) fn progress(run_dir: &Path) -> anyhow::Result<Progress> {
    let dir = checkpoint_dir(run_dir);
    let last = dir.join("final.safetensors");
    if last.is_file() {
        return Ok(Progress::Finished(last));
    }
    let latest =
        crate::checkpoint::newest(&dir, crate::checkpoint::MostSteps { with_final: false })?;
    Ok(latest.map_or(Progress::Fresh, |(_, p)| Progress::Stopped(p)))
}

/// True if `dir` is a run directory (it has metrics or checkpoints).
pub(crate) fn is_run(dir: &Path) -> bool {
    dir.join("metrics.csv").is_file() || checkpoint_dir(dir).is_dir()
}

/// The run directories of `dir`: `[dir]` if it is a run, else its children that are runs, in
/// seed order (`seed-2` before `seed-10`; other names after, by name). `None` if it holds no
/// run.
pub(crate) fn runs_of(dir: &Path) -> anyhow::Result<Option<Vec<PathBuf>>> {
    if is_run(dir) {
        return Ok(Some(vec![dir.to_path_buf()]));
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(None);
    };
    let mut runs = Vec::new();
    for entry in entries {
        let path = entry
            .with_context(|| format!("cannot list {}", dir.display()))?
            .path();
        if path.is_dir() && is_run(&path) {
            runs.push(path);
        }
    }
    runs.sort_by_key(|p| {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let seed = seed_of(p);
        (seed.is_none(), seed, name)
    });
    Ok((!runs.is_empty()).then_some(runs))
}

/// What a path on `walker eval`'s command line names.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Target {
    /// Checkpoint files: the path itself, a run's final checkpoint or (asked for) all of a
    /// run's checkpoints.
    Checkpoints(Vec<PathBuf>),
    /// A group: each finished run's final checkpoint, and the runs left out unfinished.
    Group {
        dir: PathBuf,
        finals: Vec<PathBuf>,
        unfinished: Vec<PathBuf>,
    },
}

/// The checkpoints of a run, periodic ones by env steps, then `final` (not `best` nor
/// `interrupted`, which are not points of the run's schedule).
pub(crate) fn schedule(run_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let dir = checkpoint_dir(run_dir);
    let mut steps = Vec::new();
    let entries =
        std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(n) = name
            .strip_prefix("step-")
            .and_then(|n| n.strip_suffix(".safetensors"))
            .and_then(|n| n.parse::<u64>().ok())
        {
            steps.push((n, path));
        }
    }
    steps.sort();
    let mut all: Vec<PathBuf> = steps.into_iter().map(|(_, p)| p).collect();
    let last = dir.join("final.safetensors");
    if last.is_file() {
        all.push(last);
    }
    Ok(all)
}

/// Reads a path of `walker eval`'s command line: a checkpoint file, a run directory (its
/// final checkpoint, or with `every_checkpoint` its whole [`schedule`]) or a group.
pub(crate) fn resolve(path: &Path, every_checkpoint: bool) -> anyhow::Result<Target> {
    // Issue 27 #6: the hint was torn by a run of spaces and pointed at a folder of none.
    let unfinished = |run: &Path| match progress(run) {
        Ok(Progress::Stopped(latest)) => UsageError(format!(
            "{} has no final checkpoint (training has not finished): resume it with \
             `walker train --resume {}`, or evaluate that checkpoint",
            run.display(),
            latest.display()
        )),
        _ => UsageError(format!(
            "{} has no checkpoints (nothing in {}): a run writes them as it trains; \
             train it (again) to evaluate it",
            run.display(),
            checkpoint_dir(run).display()
        )),
    };
    // Anything but a directory is a checkpoint file, which its loader checks (an absent or
    // corrupt file gets the checkpoint's own message).
    if !path.is_dir() {
        return Ok(Target::Checkpoints(vec![path.to_path_buf()]));
    }
    let Some(runs) = runs_of(path)? else {
        return Err(UsageError(format!(
            "{} is neither a run directory nor a group of runs (no metrics.csv or checkpoints/ \
             in it or its subdirectories)",
            path.display()
        ))
        .into());
    };
    if runs == [path.to_path_buf()] {
        if every_checkpoint {
            let all = schedule(path)?;
            if all.is_empty() {
                return Err(unfinished(path).into());
            }
            return Ok(Target::Checkpoints(all));
        }
        return match progress(path)? {
            Progress::Finished(last) => Ok(Target::Checkpoints(vec![last])),
            _ => Err(unfinished(path).into()),
        };
    }
    let (mut finals, mut left) = (Vec::new(), Vec::new());
    for run in runs {
        match progress(&run)? {
            Progress::Finished(last) => finals.push(last),
            _ => left.push(run),
        }
    }
    if finals.is_empty() {
        return Err(UsageError(format!(
            "no run of the group {} has finished (no final checkpoint)",
            path.display()
        ))
        .into());
    }
    Ok(Target::Group {
        dir: path.to_path_buf(),
        finals,
        unfinished: left,
    })
}

/// A short name for a run or group directory: its last component.
pub(crate) fn label(dir: &Path) -> String {
    dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// One seed's line in `group.json`: where its run is and how it ended.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct SeedSummary {
    pub seed: u64,
    pub run_dir: PathBuf,
    pub final_checkpoint: PathBuf,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// The last metrics row's recent training return (NaN, written `null`, before any episode).
    pub return_mean: f64,
}

/// `group.json`: the group's learner and every finished seed.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct GroupSummary {
    pub group: PathBuf,
    pub algo: String,
    pub seeds: Vec<SeedSummary>,
}

/// The seed of a group member named `seed-<s>`.
pub(crate) fn seed_of(run_dir: &Path) -> Option<u64> {
    label(run_dir).strip_prefix("seed-")?.parse().ok()
}

/// Writes `group.json` for every finished `seed-<s>` run of the group.
pub(crate) fn write_summary(group: &Path, algo: &str) -> anyhow::Result<PathBuf> {
    let mut lines = Vec::new();
    for run_dir in runs_of(group)?.unwrap_or_default() {
        let Some(seed) = seed_of(&run_dir) else {
            continue;
        };
        let Progress::Finished(final_checkpoint) = progress(&run_dir)? else {
            continue;
        };
        let rows =
            crate::metrics::read_columns(&run_dir, &["env_steps", "wall_seconds", "return_mean"])?;
        let last = rows.last().cloned().unwrap_or(vec![0.0, 0.0, f64::NAN]);
        lines.push(SeedSummary {
            seed,
            run_dir,
            final_checkpoint,
            env_steps: last[0] as u64,
            wall_seconds: last[1],
            return_mean: last[2],
        });
    }
    let summary = GroupSummary {
        group: group.to_path_buf(),
        algo: algo.to_string(),
        seeds: lines,
    };
    let path = summary_path(group);
    let text = serde_json::to_string_pretty(&summary)?;
    crate::checkpoint::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// The first key (dotted, e.g. `ppo.lr`) at which two seeds' configs differ, leaving out what
/// differs between the seeds of one group by design: `run.seed`, `run.threads` and where the
/// run writes (`run.name`, `run.out`).
pub(crate) fn first_difference(a: &Config, b: &Config) -> Option<String> {
    let table = |c: &Config| {
        let mut c = c.clone();
        c.run.seed = 0;
        c.run.threads = 0;
        c.run.name = String::new();
        c.run.out = PathBuf::new();
        c.to_toml()
            .parse::<toml::Table>()
            .expect("a config's TOML parses")
    };
    differ(&table(a), &table(b), "")
}

fn differ(a: &toml::Table, b: &toml::Table, prefix: &str) -> Option<String> {
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter().find_map(|k| {
        let path = format!("{prefix}{k}");
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                differ(x, y, &format!("{path}."))
            }
            (x, y) => (x != y).then_some(path),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"").unwrap();
    }

    /// A run is fresh without checkpoints, stopped at its latest step checkpoint, finished
    /// once `final` exists.
    #[test]
    fn progress_follows_the_checkpoints() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("seed-1");
        assert_eq!(progress(&run).unwrap(), Progress::Fresh);
        let ck = run.join("checkpoints");
        touch(&ck.join("best.safetensors"));
        assert_eq!(progress(&run).unwrap(), Progress::Fresh);
        touch(&ck.join("step-000000000256.safetensors"));
        touch(&ck.join("step-000000001024.safetensors"));
        touch(&ck.join("step-000000000512.safetensors"));
        assert_eq!(
            progress(&run).unwrap(),
            Progress::Stopped(ck.join("step-000000001024.safetensors"))
        );
        touch(&ck.join("final.safetensors"));
        assert_eq!(
            progress(&run).unwrap(),
            Progress::Finished(ck.join("final.safetensors"))
        );
    }

    /// A group's runs come in seed order; a run is its own one-run list; an empty directory
    /// holds none.
    #[test]
    fn runs_of_a_group_come_in_seed_order() {
        let tmp = tempfile::tempdir().unwrap();
        let g = tmp.path().join("ppo");
        for s in [10, 2, 1] {
            touch(&seed_dir(&g, s).join("metrics.csv"));
        }
        touch(&g.join("other/metrics.csv"));
        std::fs::create_dir_all(g.join("not-a-run")).unwrap();
        let names: Vec<String> = runs_of(&g)
            .unwrap()
            .unwrap()
            .iter()
            .map(|p| label(p))
            .collect();
        assert_eq!(names, ["seed-1", "seed-2", "seed-10", "other"]);
        assert_eq!(
            runs_of(&seed_dir(&g, 2)).unwrap().unwrap(),
            [seed_dir(&g, 2)]
        );
        assert_eq!(runs_of(&g.join("not-a-run")).unwrap(), None);
        assert_eq!(runs_of(&g.join("nowhere")).unwrap(), None);
    }

    /// Seeds of one group may differ in seed, threads and place, nothing else; the first other
    /// difference is named by its dotted key.
    #[test]
    fn configs_of_one_group_differ_only_by_seed() {
        let a = Config::default();
        let mut b = a.clone();
        b.run.seed = 9;
        b.run.threads = 3;
        b.run.name = "seed-9".into();
        assert_eq!(first_difference(&a, &b), None);
        b.run.total_steps += 1;
        assert_eq!(first_difference(&a, &b).as_deref(), Some("run.total_steps"));
        let mut c = a.clone();
        c.policy.log_std_init += 0.5;
        assert_eq!(
            first_difference(&a, &c).as_deref(),
            Some("policy.log_std_init")
        );
    }
}
