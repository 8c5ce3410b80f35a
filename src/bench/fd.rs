//! The policy search against the pool: configs/ars.toml's iteration (linear policy, V2) with
//! one direction per env, timed end to end, next to the pool's raw rate under random controls.

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::algo::agent::Agent;
use crate::algo::episode_step::step;
use crate::algo::Collect;
use crate::config::{prepare, Overrides, RunHome, Source, ARS_CONFIG};
use crate::env::normalize::ObsNormalizer;
use crate::env::EnvPool;

/// An ARS iteration's speed.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct FdRate {
    pub threads: usize,
    pub envs: usize,
    pub iterations: u64,
    /// Test episodes per second, end to end (simulation, acting, the update).
    pub episodes_per_s: f64,
    /// Env steps per second of those episodes.
    pub env_steps_per_s: f64,
    /// The pool's env steps per second under random controls, same envs and threads.
    pub pool_env_steps_per_s: f64,
    /// `env_steps_per_s / pool_env_steps_per_s`: 1 is simulation-bound.
    pub ratio: f64,
    pub mean_episode_length: f64,
}

/// The most directions the measurement uses: an iteration runs 2 × directions whole
/// episodes, at least once whatever the budget, so a larger `--envs` is capped here.
pub(super) const MAX_DIRECTIONS: usize = 64;

/// Runs ARS iterations on `envs` envs and `threads` threads for about `budget`.
pub(super) fn run(
    envs: usize,
    threads: usize,
    budget: Duration,
    pool_rate: f64,
) -> anyhow::Result<FdRate> {
    let text = ARS_CONFIG.replace("directions = 40 ", &format!("directions = {envs} "));
    let text = text.replace("top_directions = 30", &format!("top_directions = {envs}"));
    let source = Source::text(&text, "<bench: configs/ars.toml>");
    let overrides = Overrides {
        threads: Some(threads),
        ..Overrides::default()
    };
    let mut cfg = source.parse()?.with(&overrides);
    cfg.run.envs = envs;
    let (plan, model) = prepare(cfg, &source, RunHome::Fresh)?;
    let seed = plan.config.run.seed;
    let solo = crate::sum::Alone;
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, &model, &plan.env, envs, threads, seed)?;
        let (od, ad) = (pool.obs_dim(), pool.act_dim());
        let mut agent = Agent::new(&plan.config.policy, plan.precision, od, ad, seed);
        let mut learner = plan.learner(agent.params.len());
        let mut norm = ObsNormalizer::new(od);
        let Collect::Episodes(search) = learner.collect() else {
            anyhow::bail!("configs/ars.toml is a policy search");
        };
        let (mut iterations, mut episodes, mut steps) = (0u64, 0u64, 0u64);
        let start = Instant::now();
        while iterations == 0 || start.elapsed() < budget {
            let it = step(search, &mut agent, &mut norm, true, &mut pool, &solo, steps)?;
            iterations += 1;
            episodes += it.episodes.len() as u64;
            steps += it.steps;
        }
        let secs = start.elapsed().as_secs_f64();
        let rate = steps as f64 / secs;
        Ok(FdRate {
            threads: pool.n_threads(),
            envs,
            iterations,
            episodes_per_s: episodes as f64 / secs,
            env_steps_per_s: rate,
            pool_env_steps_per_s: pool_rate,
            ratio: rate / pool_rate,
            mean_episode_length: steps as f64 / episodes as f64,
        })
    })
}
