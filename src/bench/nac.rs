//! The cost of one NAC update next to the simulation of its batch, for `walker bench`.

use std::time::Instant;

use anyhow::Context;

use crate::algo::agent::Agent;
use crate::algo::nac::Nac;
use crate::algo::rollout::{Collector, Rollout};
use crate::config::{AlgoConfig, Plan};
use crate::env::normalize::ObsNormalizer;
use crate::env::EnvPool;
use crate::mujoco::Model;

/// One NAC update timed on a real batch.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub(crate) struct UpdateTiming {
    /// Env steps in the batch (`envs × steps_per_env`).
    pub batch: usize,
    /// Seconds to collect the batch (simulation and acting), on the plan's threads.
    pub sim_seconds: f64,
    /// Median seconds of one update on it (each from the same starting state).
    pub update_seconds: f64,
}

impl UpdateTiming {
    /// Update time over simulation time (the issue's bar: ≤ 0.5).
    pub(crate) fn ratio(&self) -> f64 {
        self.update_seconds / self.sim_seconds
    }
}

/// Collects a batch with `plan`'s freshly initialised policy (after one batch to warm up the
/// observation normaliser), then runs `reps` NAC updates on it, each from the same learner and
/// policy state, and reports the median. `plan` must have `algo = "nac"`, e.g. from
/// [`crate::config::NAC_CONFIG`].
pub(crate) fn bench_update(
    plan: &Plan,
    model: &Model,
    reps: usize,
) -> anyhow::Result<UpdateTiming> {
    let AlgoConfig::Nac(cfg) = &plan.config.algo else {
        anyhow::bail!("bench_update needs a config with algo = \"nac\"");
    };
    let seed = plan.config.run.seed;
    let n = plan.config.run.envs;
    std::thread::scope(|s| -> anyhow::Result<UpdateTiming> {
        let mut pool = EnvPool::new(s, model, &plan.env, n, plan.threads, seed)?;
        let (od, ad) = (pool.obs_dim(), pool.act_dim());
        let agent = Agent::new(&plan.config.policy, plan.precision, od, ad, seed);
        let mut norm = ObsNormalizer::new(od);
        let mut collector = Collector::new(seed, n);
        let mut rollout = Rollout::default();
        collector
            .collect(&mut pool, &agent, &norm, plan.steps_per_env, &mut rollout)
            .context("warm-up batch")?;
        norm.update(&rollout.raw_obs);
        let t = Instant::now();
        collector.collect(&mut pool, &agent, &norm, plan.steps_per_env, &mut rollout)?;
        let sim_seconds = t.elapsed().as_secs_f64();
        let learner = Nac::new(cfg, &plan.setup());
        let mut times: Vec<f64> = (0..reps.max(1))
            .map(|_| {
                let (mut l, mut a) = (learner.clone(), agent.clone());
                let t = Instant::now();
                l.learn(
                    &mut a,
                    &rollout,
                    &rollout.rewards,
                    crate::sum::Split::here(1),
                );
                t.elapsed().as_secs_f64()
            })
            .collect();
        times.sort_by(f64::total_cmp);
        Ok(UpdateTiming {
            batch: rollout.len(),
            sim_seconds,
            update_seconds: times[times.len() / 2],
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{prepare, RunHome, Source};

    /// NAC-CG on a tiny network: 2 envs × 128 steps per batch.
    const TINY_CG: &str = r#"
algo = "nac"
[run]
seed = 3
envs = 2
threads = 1
[policy]
hidden = [16, 16]
value_hidden = [16, 16]
[nac]
variant = "cg"
steps_per_env = 128
kl_target = 0.002
[nac.cg]
fvp_subsample = 1.0
value_minibatches = 4
"#;

    fn plan(text: &str) -> (Plan, Model) {
        let source = Source::text(text, "tiny");
        prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap()
    }

    /// The timing is of the batch the plan asks for, and its ratio is update over simulation.
    #[test]
    fn bench_update_times_one_update_of_the_planned_batch() {
        let (plan, model) = plan(TINY_CG);
        let t = bench_update(&plan, &model, 3).unwrap();
        assert_eq!(t.batch, 2 * 128);
        assert!(t.sim_seconds > 0.0 && t.update_seconds > 0.0, "{t:?}");
        assert_eq!(t.ratio(), t.update_seconds / t.sim_seconds);
    }

    #[test]
    fn bench_update_refuses_a_ppo_plan() {
        let (ppo, model) = plan(crate::config::DEFAULT_CONFIG);
        let e = bench_update(&ppo, &model, 1).unwrap_err();
        assert!(e.to_string().contains("algo = \"nac\""), "{e}");
    }
}
