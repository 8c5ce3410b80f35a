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
use crate::nn::fma_peak_loop;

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
    /// Floating-point operations of the matrix products in one default PPO update (both
    /// networks' forward and backward, every epoch; see `Mlp::matmul_flops`).
    pub ppo_update_flops: f64,
    /// `ppo_update_flops / ppo_update_s`, in GFLOP/s.
    pub ppo_update_gflops: f64,
    /// The machine's f32 FMA peak on `threads` threads together, GFLOP/s (best of three runs
    /// of a loop of independent fused multiply-adds on the kernels' vector width).
    pub fma_peak_gflops: f64,
    /// `ppo_update_gflops / fma_peak_gflops`.
    pub ppo_update_peak_share: f64,
    /// The training run's window: env steps from the end of its first update to the end of
    /// its last, and the wall-clock seconds they took.
    pub window_steps: f64,
    pub window_seconds: f64,
    /// The pool's env steps/s with random controls, measured just before and just after the
    /// training run (their mean), at the same thread count.
    pub window_pool_steps_per_s: f64,
    /// The window's wall time over the pool's time for as many steps: the end-to-end cost of
    /// training against simulation alone (1.0 would mean learning and acting are free).
    pub end_to_end_ratio: f64,
    /// One NAC-CG update (configs/nac.toml, with a 768-step-per-env batch to keep the bench
    /// short) against the time to simulate its batch.
    pub nac: super::nac::UpdateTiming,
    pub threads: usize,
}

fn temp_run_dir() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("walker-bench-{}", std::process::id()))
}

/// The f32 FMA peak of `threads` threads running [`fma_peak_loop`] side by side, GFLOP/s: the
/// best of three runs of about `each`.
pub(crate) fn fma_peak_gflops(threads: usize, each: Duration) -> f64 {
    let rounds = 200_000;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let start = Instant::now();
        let flops: u64 = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads.max(1))
                .map(|_| {
                    s.spawn(move || {
                        let (mut flops, mut sink) = (0u64, 0.0f32);
                        while flops == 0 || start.elapsed() < each {
                            let (f, x) = fma_peak_loop(rounds);
                            flops += f;
                            sink += x;
                        }
                        std::hint::black_box(sink);
                        flops
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("FMA loop"))
                .sum()
        });
        best = best.max(flops as f64 / start.elapsed().as_secs_f64() / 1e9);
    }
    best
}

/// Matrix-product flops of one PPO update of `agent`'s separate networks: `epochs` passes over
/// `batch` samples, each through both networks' forward and backward.
fn update_flops(agent: &Agent, batch: usize, epochs: usize) -> f64 {
    let per_sample: f64 = [&agent.policy, &agent.value]
        .iter()
        .map(|net| {
            let (fwd, bwd) = net.matmul_flops();
            fwd + bwd
        })
        .sum();
    per_sample * (batch * epochs) as f64
}

/// Measures learning speed with `threads` threads for about `budget`; `pool_rate` is the pool's
/// env steps/s at the same thread count, for the ratio, and `measure_pool` measures it again
/// (random controls, same threads) on either side of the training window.
pub(super) fn run(
    spec: &EnvSpec,
    threads: usize,
    budget: Duration,
    pool_rate: f64,
    measure_pool: &mut dyn FnMut() -> f64,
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
    let (act, update_s, flops) = std::thread::scope(|s| -> anyhow::Result<(f64, f64, f64)> {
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
        let flops = update_flops(&agent, batch_steps, epochs);
        Ok((act, times[times.len() / 2], flops))
    })?;
    let fma_peak = fma_peak_gflops(threads, budget / 30);

    // A short real training run: as many updates as fit in about a third of the budget; the
    // NAC update (two batches of simulation and three updates) takes the rest.
    let updates = ((budget.as_secs_f64() * 0.35)
        / (update_s + batch_steps as f64 / pool_rate.max(1.0)))
    .floor()
    .max(3.0) as u64;
    let overrides = Overrides {
        total_steps: Some(updates * batch_steps as u64),
        ..overrides
    };
    let mut cfg = cfg.with(&overrides);
    cfg.run.checkpoint_every = 0;
    let (plan, model) = prepare(cfg, &source, RunHome::Fresh)?;
    let pool_before = measure_pool();
    let summary = crate::train::run(
        &plan,
        &model,
        None,
        &mut crate::train::Silent,
        &AtomicBool::new(false),
        &crate::team::Team::solo(),
        None,
    );
    let pool_after = measure_pool();
    let _ = std::fs::remove_dir_all(&out);
    let nac = nac_update(spec, threads, &out);
    let (summary, nac) = (summary?, nac?);
    let (sim, learn): (f64, f64) = summary.rows.iter().fold((0.0, 0.0), |(s, l), r| {
        (s + r.sim_seconds, l + r.learn_seconds)
    });
    let steps = summary.rows.last().map_or(0, |r| r.env_steps) as f64;
    let train_rate = steps / (sim + learn);
    // The window leaves out the run's setup and its first update, which includes the pool's
    // start and the first rollout's page faults.
    let (first, last) = (&summary.rows[0], summary.rows.last().expect("rows"));
    let window_steps = (last.env_steps - first.env_steps) as f64;
    let window_seconds = last.wall_seconds - first.wall_seconds;
    let window_pool = 0.5 * (pool_before + pool_after);
    let ppo_update_gflops = flops / update_s / 1e9;
    Ok(LearningReport {
        act_samples_per_s: act,
        ppo_update_s: update_s,
        ppo_samples_per_s: (batch_steps * epochs) as f64 / update_s,
        train_steps_per_s: train_rate,
        train_sim_share: sim / (sim + learn),
        train_learn_share: learn / (sim + learn),
        train_time_over_pool_time: pool_rate / train_rate,
        ppo_update_flops: flops,
        ppo_update_gflops,
        fma_peak_gflops: fma_peak,
        ppo_update_peak_share: ppo_update_gflops / fma_peak,
        window_steps,
        window_seconds,
        window_pool_steps_per_s: window_pool,
        end_to_end_ratio: window_seconds / (window_steps / window_pool),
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
        let mut measured = [7_000.0, 9_000.0].into_iter();
        let r = run(
            &EnvSpec::default(),
            1,
            Duration::from_millis(500),
            pool_rate,
            &mut || measured.next().expect("measured twice"),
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
        // The update's flops follow from the default networks, 17-64-64-6 and 17-64-64-1: per
        // sample 2·(17·64 + 64·64 + 64·6) forward, as much again for the weight gradients and
        // 2·(64·64 + 64·6) for the hidden inputs' (and likewise for the value network).
        let policy = 2.0 * (2.0 * (1088.0 + 4096.0 + 384.0) + (4096.0 + 384.0));
        let value = 2.0 * (2.0 * (1088.0 + 4096.0 + 64.0) + (4096.0 + 64.0));
        assert_eq!(r.ppo_update_flops, (policy + value) * samples as f64);
        assert_eq!(
            r.ppo_update_gflops,
            r.ppo_update_flops / r.ppo_update_s / 1e9
        );
        assert!(r.fma_peak_gflops > 0.1, "{r:?}");
        assert_eq!(
            r.ppo_update_peak_share,
            r.ppo_update_gflops / r.fma_peak_gflops
        );
        // The window's pool rate is the mean of the two measured around the run.
        assert_eq!(r.window_pool_steps_per_s, 8_000.0);
        assert!(r.window_steps >= 2.0 * (cfg.run.envs * ppo.steps_per_env) as f64);
        assert!(r.window_seconds > 0.0);
        assert_eq!(
            r.end_to_end_ratio,
            r.window_seconds / (r.window_steps / 8_000.0)
        );
        let nac = Source::text(crate::config::NAC_CONFIG, "nac")
            .parse()
            .unwrap();
        assert_eq!(r.nac.batch, nac.run.envs * 768);
        assert_eq!(r.threads, 1);
    }
}
