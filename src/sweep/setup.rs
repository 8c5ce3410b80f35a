//! A sweep set up: its space, base config, budgets, seeds and directory, checked by `walker
//! sweep` before anything trains; the directories and plans of its trials, and the writing of
//! its record.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::{self, Config, Overrides, Plan, RunHome, Source};
use crate::mujoco::Model;
use crate::sweep::record::Record;
use crate::sweep::space::{Params, Space};

/// Everything the sweep needs, checked before anything trains.
pub(crate) struct Sweep {
    pub(crate) space: Space,
    pub(crate) space_name: String,
    /// The base config's text with `--set`, and the overrides of `--steps`.
    pub(crate) source: Source,
    pub(crate) base_overrides: Overrides,
    pub(crate) trials: usize,
    pub(crate) budgets: Vec<u64>,
    pub(crate) train_seeds: Vec<u64>,
    pub(crate) dir: PathBuf,
    pub(crate) name: String,
    /// Threads of each training.
    pub(crate) threads: Option<usize>,
    pub(crate) jobs: usize,
    /// What the sweep was started with, as written to `inputs.toml`.
    pub(crate) inputs: String,
}

impl Sweep {
    /// Trial `i`'s directory name.
    pub(crate) fn trial_dir(&self, i: usize) -> String {
        format!("trial-{i:03}")
    }

    /// The run directory of trial `i`'s seed `seed`.
    pub(crate) fn unit_dir(&self, i: usize, seed: u64) -> PathBuf {
        let t = self.dir.join(self.trial_dir(i));
        if self.train_seeds.len() == 1 {
            t
        } else {
            crate::experiment::group::seed_dir(&t, seed)
        }
    }

    /// The config of trial `i` with `params` (before any run-directory override), and its
    /// source for messages.
    pub(crate) fn trial_config(
        &self,
        i: usize,
        params: &Params,
    ) -> anyhow::Result<(Config, Source)> {
        let values: Vec<(String, toml::Value)> =
            params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let origin = format!("trial {i} of space {}", self.space_name);
        let source = self.source.clone().with_values(&values, &origin);
        let config = source.parse()?.with(&self.base_overrides);
        Ok((config, source))
    }

    /// Plans trial `i`'s training of `seed` (a fresh plan: the checks a config file gets).
    pub(crate) fn unit_plan(
        &self,
        i: usize,
        params: &Params,
        seed: u64,
    ) -> anyhow::Result<(Plan, Model)> {
        let (config, source) = self.trial_config(i, params)?;
        let dir = self.unit_dir(i, seed);
        let o = Overrides {
            seed: Some(seed),
            threads: self.threads,
            out: dir.parent().map(Path::to_path_buf),
            name: dir.file_name().map(|n| n.to_string_lossy().into_owned()),
            ..Overrides::default()
        };
        let source = source.overridden(&o);
        config::prepare(config.with(&o), &source, RunHome::Existing(dir))
    }

    /// Ranks and writes `sweep.json` (rank 0).
    pub(crate) fn save(&self, record: &mut Record, root: bool) -> anyhow::Result<()> {
        record.rank();
        if !root {
            return Ok(());
        }
        let path = self.dir.join("sweep.json");
        crate::checkpoint::write_atomic(&path, record.to_json().as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))
    }
}
