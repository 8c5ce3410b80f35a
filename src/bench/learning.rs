//! `walker bench`'s learning half: policy forward, one PPO update, and a short real training
//! run split into simulation and learning time.

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use faer::MatRef;
use serde::Serialize;

use crate::algo::agent::{ActScratch, Agent};
use crate::algo::rollout::{Collector, Rollout};
use crate::algo::Collect;
use crate::config::{prepare, AlgoConfig, Overrides, RunHome, Source};
use crate::env::normalize::ObsNormalizer;
use crate::env::{EnvPool, EnvSpec};

/// Learning throughput with the default config (`configs/ppo.toml`).
#[derive(Clone, Debug, Serialize)]
pub(crate) struct LearningReport {
    /// Batched policy+value forward on `envs` observations, samples per second (acting).
    pub act_samples_per_s: f64,
    /// Seconds per PPO update of one default batch (2048 samples × 10 epochs).
    pub ppo_update_s: f64,
    /// Samples through forward and backward per second in that update (batch × epochs / time).
    pub ppo_samples_per_s: f64,
    /// A short real training run: env steps per second end to end.
    pub train_steps_per_s: f64,
    /// Share of that run's time spent collecting (simulation and acting).
    pub train_sim_share: f64,
    /// Share spent learning (GAE and the update).
    pub train_learn_share: f64,
    /// Pool env steps/s (same threads) over train steps/s: the training run's time relative to
    /// simulating the same steps alone. 1.0 would mean learning is free.
    pub train_time_over_pool_time: f64,
    /// One NAC-CG update (configs/nac.toml, with a 768-step-per-env batch to keep the bench
    /// short) against the time to simulate its batch.
    pub nac: super::nac::UpdateTiming,
    pub threads: usize,
}

fn temp_run_dir() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("walker-bench-{}", std::process::id()))
}

/// Measures learning speed with `threads` threads for about `budget`; `pool_rate` is the pool's
/// env steps/s at the same thread count, for the ratio.
pub(super) fn run(
    spec: &EnvSpec,
    threads: usize,
    budget: Duration,
    pool_rate: f64,
) -> anyhow::Result<LearningReport> {
    let source = Source::default_config();
    let cfg = source.parse()?;
    let AlgoConfig::Ppo(ppo) = &cfg.algo else {
        unreachable!("the default config is PPO's");
    };
    let (batch_steps, epochs) = (cfg.run.envs * ppo.steps_per_env, ppo.epochs);
    let out = temp_run_dir();
    let overrides = Overrides {
        threads: Some(threads),
        out: Some(out.clone()),
        name: Some("bench".into()),
        model: spec.model.clone(),
        total_steps: Some(batch_steps as u64),
        ..Overrides::default()
    };
    let (plan, model) = prepare(cfg.clone().with(&overrides), &source, RunHome::Fresh)?;

    // Acting forward and one update on a real batch.
    let (act, update_s) = std::thread::scope(|s| -> anyhow::Result<(f64, f64)> {
        let mut pool = EnvPool::new(s, &model, &plan.env, plan.config.run.envs, threads, 0)?;
        let (od, ad) = (pool.obs_dim(), pool.act_dim());
        let mut agent = Agent::new(&plan.config.policy, plan.precision, od, ad, 0);
        let norm = ObsNormalizer::new(od);
        let mut rollout = Rollout::default();
        Collector::new(0, pool.n_envs()).collect(
            &mut pool,
            &agent,
            &norm,
            plan.steps_per_env,
            &mut rollout,
        )?;
        let n = pool.n_envs();
        let obs = MatRef::from_column_major_slice(&rollout.obs[..n * od], od, n);
        let (mut mean, mut values, mut scratch) =
            (vec![0.0; n * ad], vec![0.0; n], ActScratch::default());
        let start = Instant::now();
        let mut reps = 0u64;
        while start.elapsed() < budget / 10 {
            for _ in 0..100 {
                agent.act_batch(
                    obs,
                    &rollout.time[..n],
                    &mut scratch,
                    &mut mean,
                    &mut values,
                );
            }
            reps += 100;
        }
        let act = (reps * n as u64) as f64 / start.elapsed().as_secs_f64();
        let mut learner = plan.learner(agent.params.len());
        let rewards = rollout.rewards.clone();
        let mut times = Vec::new();
        let start = Instant::now();
        while times.len() < 3 || (start.elapsed() < budget / 5 && times.len() < 50) {
            let t = Instant::now();
            if let Collect::Rollouts(l) = learner.collect() {
                l.update(&mut agent, &rollout, &rewards, 0.0, &crate::sum::Alone);
            }
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        Ok((act, times[times.len() / 2]))
    })?;

    // A short real training run: as many updates as fit in about a third of the budget; the
    // NAC update (two batches of simulation and three updates) takes the rest.
    let updates = ((budget.as_secs_f64() * 0.35)
        / (update_s + batch_steps as f64 / pool_rate.max(1.0)))
    .floor()
    .max(2.0) as u64;
    let overrides = Overrides {
        total_steps: Some(updates * batch_steps as u64),
        ..overrides
    };
    let mut cfg = cfg.with(&overrides);
    cfg.run.checkpoint_every = 0;
    let (plan, model) = prepare(cfg, &source, RunHome::Fresh)?;
    let summary = crate::train::run(
        &plan,
        &model,
        None,
        &mut crate::train::Silent,
        &AtomicBool::new(false),
        &crate::team::Team::solo(),
        None,
    );
    let _ = std::fs::remove_dir_all(&out);
    let nac = nac_update(spec, threads, &out);
    let (summary, nac) = (summary?, nac?);
    let (sim, learn): (f64, f64) = summary.rows.iter().fold((0.0, 0.0), |(s, l), r| {
        (s + r.sim_seconds, l + r.learn_seconds)
    });
    let steps = summary.rows.last().map_or(0, |r| r.env_steps) as f64;
    let train_rate = steps / (sim + learn);
    Ok(LearningReport {
        act_samples_per_s: act,
        ppo_update_s: update_s,
        ppo_samples_per_s: (batch_steps * epochs) as f64 / update_s,
        train_steps_per_s: train_rate,
        train_sim_share: sim / (sim + learn),
        train_learn_share: learn / (sim + learn),
        train_time_over_pool_time: pool_rate / train_rate,
        nac,
        threads,
    })
}

/// Times one NAC-CG update of the built-in NAC config on a real batch.
fn nac_update(
    spec: &EnvSpec,
    threads: usize,
    out: &std::path::Path,
) -> anyhow::Result<super::nac::UpdateTiming> {
    use crate::config::{NAC_CONFIG, NAC_CONFIG_NAME};
    let source = Source::text(NAC_CONFIG, NAC_CONFIG_NAME);
    let overrides = Overrides {
        threads: Some(threads),
        out: Some(out.to_path_buf()),
        model: spec.model.clone(),
        ..Overrides::default()
    };
    let mut cfg = source.parse()?.with(&overrides);
    if let AlgoConfig::Nac(nac) = &mut cfg.algo {
        nac.steps_per_env = 768;
    }
    let (plan, model) = prepare(cfg, &source, RunHome::Fresh)?;
    super::nac::bench_update(&plan, &model, 3)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The learning figures are what their definitions say: samples through the update are the
    /// default batch × epochs over its time, the training run's shares add up to one, and its
    /// ratio to the pool is the quotient of the two rates.
    #[test]
    fn learning_figures_follow_from_their_measurements() {
        let pool_rate = 10_000.0;
        let r = run(
            &EnvSpec::default(),
            1,
            Duration::from_millis(500),
            pool_rate,
        )
        .unwrap();
        let cfg = Source::default_config().parse().unwrap();
        let AlgoConfig::Ppo(ppo) = &cfg.algo else {
            panic!("the default config is PPO's")
        };
        let samples = cfg.run.envs * ppo.steps_per_env * ppo.epochs;
        assert!(r.act_samples_per_s > 0.0 && r.ppo_update_s > 0.0, "{r:?}");
        assert_eq!(r.ppo_samples_per_s, samples as f64 / r.ppo_update_s);
        assert!(r.train_steps_per_s > 0.0);
        assert!(
            r.train_sim_share > 0.0 && r.train_learn_share > 0.0,
            "{r:?}"
        );
        assert!((r.train_sim_share + r.train_learn_share - 1.0).abs() < 1e-12);
        assert_eq!(r.train_time_over_pool_time, pool_rate / r.train_steps_per_s);
        let nac = Source::text(crate::config::NAC_CONFIG, "nac")
            .parse()
            .unwrap();
        assert_eq!(r.nac.batch, nac.run.envs * 768);
        assert_eq!(r.threads, 1);
    }
}
