//! What `walker bench` is asked to measure.

use std::path::PathBuf;

use crate::env::EnvSpec;

/// What to measure and for how long.
#[derive(Clone, Debug)]
pub(crate) struct BenchOptions {
    /// Total wall-clock budget, split over the measurements.
    pub seconds: f64,
    /// Largest thread count measured (rates are reported for 1..=threads).
    pub threads: usize,
    /// Envs in the pool.
    pub envs: usize,
    pub spec: EnvSpec,
    pub seed: u64,
    /// Also measure acting, the PPO update and a short training run.
    pub learning: bool,
    /// Also measure the pool driven by this checkpoint's policy.
    pub policy: Option<PathBuf>,
}
