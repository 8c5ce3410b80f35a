//! `walker bench`: how fast walker runs, as ratios to raw MuJoCo measured in the same run.
//!
//! Every rate is the median of three timed repetitions, and the measurements interleave so that
//! a noisy neighbour slows raw MuJoCo and walker alike. The baseline is `mj_step` in a tight loop
//! with no env logic: the walker under random controls (changed every `frame_skip` steps, as an
//! agent would) and reset when it falls, so both sides simulate the same mix of standing,
//! falling and contact.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;

use faer::MatRef;

use crate::algo::agent::ActScratch;
use crate::env::{load_model, EnvPool, EnvSpec, WalkerEnv};
use crate::eval::{load_policy, LoadedPolicy};
use crate::mujoco::{Data, Model};
use crate::rng::{Rng, Stream};

/// What to measure and for how long.
#[derive(Clone, Debug)]
pub struct BenchOptions {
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

/// One row of the thread-scaling table.
#[derive(Clone, Debug, Serialize)]
pub struct ThreadRow {
    pub threads: usize,
    /// Worker threads the pool really used (clamped to the number of envs).
    pub pool_threads: usize,
    /// Raw `mj_step` calls per second, all threads together, each thread owning its data.
    pub raw_mj_steps_per_s: f64,
    /// Pool env steps per second (each = `frame_skip` mj_steps).
    pub pool_env_steps_per_s: f64,
    /// `pool_env_steps_per_s × frame_skip / raw_mj_steps_per_s`: 1.0 means no overhead.
    pub pool_ratio: f64,
}

/// The whole report, as printed and as `--json`.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub mujoco_version: String,
    pub integrator: String,
    pub timestep: f64,
    pub frame_skip: usize,
    pub envs: usize,
    pub cores: usize,
    pub threads: Vec<ThreadRow>,
    /// One env stepped on one thread, env steps per second.
    pub env_steps_per_s: f64,
    /// `env_steps_per_s × frame_skip / raw 1-thread mj_step rate`.
    pub env_ratio: f64,
    /// Cost of one env reset, microseconds.
    pub reset_us: f64,
    /// MuJoCo memory held by one env, bytes.
    pub memory_per_env_bytes: usize,
    /// The pool under a trained policy (with `--policy`).
    pub policy_pool: Option<PolicyPool>,
    /// Learning throughput (absent with `--no-learning`).
    pub learning: Option<crate::bench_learning::LearningReport>,
}

/// The pool stepped by a checkpoint's policy, measured alternately with random controls.
#[derive(Clone, Debug, Serialize)]
pub struct PolicyPool {
    pub checkpoint: PathBuf,
    pub threads: usize,
    /// Env steps per second under the policy's mean actions, timing `EnvPool::step` only
    /// (acting is the learning section's "acting forward").
    pub env_steps_per_s: f64,
    /// The pool under random controls, in the same run and at the same thread count.
    pub random_env_steps_per_s: f64,
    /// `env_steps_per_s / random_env_steps_per_s`.
    pub ratio: f64,
    /// Mean length of the episodes that ended while measuring (0 if none did).
    pub mean_episode_length: f64,
}

/// A fixed table of random controls in [-1, 1], shared by every measurement.
fn action_table(seed: u64, nu: usize) -> Vec<f64> {
    let mut rng = Rng::new(seed, Stream::Action, u64::MAX);
    (0..4096 * nu).map(|_| rng.uniform_in(-1.0, 1.0)).collect()
}

fn rate((n, took): (u64, Duration)) -> f64 {
    n as f64 / took.as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median of three timed runs of `f`, each given `budget / 3`; `f` returns work units done.
fn median_rate(budget: Duration, mut f: impl FnMut(Duration) -> (u64, Duration)) -> f64 {
    let mut rates: Vec<f64> = (0..3)
        .map(|_| {
            let (n, took) = f(budget / 3);
            n as f64 / took.as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    rates[1]
}

/// Raw MuJoCo: `threads` threads, each stepping its own data for `dur`.
fn raw_rate(
    model: &Model,
    spec: &EnvSpec,
    table: &[f64],
    threads: usize,
    seed: u64,
    dur: Duration,
) -> (u64, Duration) {
    let nu = model.nu();
    let start = Instant::now();
    let total: u64 = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut d = Data::new(model).expect("mjData");
                    // The env's reset rule and noise, written out: thread 0 follows exactly the
                    // trajectory of the one-env measurement (same stream, same actions), so
                    // their ratio is pure overhead; the others simulate the same mix of
                    // standing, falling and lying.
                    let mut rng = Rng::new(seed, Stream::Env, t as u64);
                    let qpos0 = model.qpos0().to_vec();
                    let noise = spec.reset_noise_scale;
                    let mut reset = |d: &mut Data<'_>| {
                        d.reset();
                        for (q, q0) in d.qpos_mut().iter_mut().zip(&qpos0) {
                            *q = q0 + rng.uniform_in(-noise, noise);
                        }
                        for v in d.qvel_mut() {
                            *v = rng.uniform_in(-noise, noise);
                        }
                    };
                    reset(&mut d);
                    let ([zl, zh], [al, ah]) = (spec.healthy_z_range, spec.healthy_angle_range);
                    let (mut steps, mut episode_steps) = (0u64, 0usize);
                    let mut row = t * 97;
                    let deadline = Instant::now() + dur;
                    while Instant::now() < deadline {
                        for _ in 0..64 {
                            let a = &table[(row % 4096) * nu..(row % 4096 + 1) * nu];
                            d.ctrl_mut().copy_from_slice(a);
                            row += 1;
                            // A failing step would be a bug in the model, not a measurement.
                            d.step(spec.frame_skip).expect("mj_step");
                            steps += spec.frame_skip as u64;
                            episode_steps += 1;
                            let (z, a) = (d.qpos()[1], d.qpos()[2]);
                            let healthy = zl < z && z < zh && al < a && a < ah;
                            if !healthy || episode_steps >= spec.max_episode_steps {
                                reset(&mut d);
                                episode_steps = 0;
                            }
                        }
                    }
                    steps
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread"))
            .sum()
    });
    (total, start.elapsed())
}

/// One env on the calling thread.
fn env_rate(
    model: &Model,
    spec: &EnvSpec,
    table: &[f64],
    seed: u64,
    dur: Duration,
) -> (u64, Duration) {
    let nu = model.nu();
    let mut env = WalkerEnv::new(model, spec, seed, 0).expect("env");
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(&mut obs);
    let (mut steps, mut row) = (0u64, 0usize);
    let start = Instant::now();
    let deadline = start + dur;
    while Instant::now() < deadline {
        for _ in 0..64 {
            let a = &table[(row % 4096) * nu..(row % 4096 + 1) * nu];
            row += 1;
            let s = env.step(a, &mut obs, 0).expect("finite actions");
            if s.outcome.done() {
                env.reset(&mut obs);
            }
            steps += 1;
        }
    }
    (steps, start.elapsed())
}

/// The pool with `threads` workers.
fn pool_rate(
    model: &Model,
    o: &BenchOptions,
    table: &[f64],
    threads: usize,
    dur: Duration,
) -> (u64, Duration) {
    let nu = model.nu();
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, model, &o.spec, o.envs, threads, o.seed).expect("pool");
        let mut actions = vec![0.0; o.envs * nu];
        let (mut steps, mut row) = (0u64, 0usize);
        let start = Instant::now();
        let deadline = start + dur;
        while Instant::now() < deadline {
            for a in actions.chunks_exact_mut(nu) {
                a.copy_from_slice(&table[(row % 4096) * nu..(row % 4096 + 1) * nu]);
                row += 1;
            }
            pool.step(&actions).expect("finite actions");
            steps += o.envs as u64;
        }
        (steps, start.elapsed())
    })
}

/// The pool with `threads` workers acting with `p`'s mean action; the time counted is that of
/// `EnvPool::step` alone. Also returns the lengths of the episodes that ended.
fn policy_pool_rate(
    model: &Model,
    o: &BenchOptions,
    p: &LoadedPolicy,
    threads: usize,
    dur: Duration,
) -> anyhow::Result<((u64, Duration), Vec<usize>)> {
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, model, &o.spec, o.envs, threads, o.seed)?;
        let (od, ad, n) = (pool.obs_dim(), pool.act_dim(), o.envs);
        let (mut obs, mut mean, mut values) = (vec![0.0; n * od], vec![0.0; n * ad], vec![0.0; n]);
        let mut scratch = ActScratch::default();
        let (mut steps, mut stepping, mut lengths) = (0u64, Duration::ZERO, Vec::new());
        let start = Instant::now();
        while start.elapsed() < dur {
            p.obs_norm.normalize(&pool.batch().obs, &mut obs);
            let m = MatRef::from_column_major_slice(&obs, od, n);
            p.agent.act_batch(m, &mut scratch, &mut mean, &mut values);
            let t = Instant::now();
            let b = pool.step(&mean)?;
            stepping += t.elapsed();
            steps += n as u64;
            lengths.extend(
                (0..n)
                    .filter(|&e| b.outcome[e].done())
                    .map(|e| b.episode_length[e]),
            );
        }
        Ok(((steps, stepping), lengths))
    })
}

/// Loads the checkpoint's policy and checks that it fits the benchmarked model.
fn checked_policy(path: &Path, model: &Model, spec: &EnvSpec) -> anyhow::Result<LoadedPolicy> {
    let p = load_policy(path)?;
    let env = WalkerEnv::new(model, spec, 0, 0)?;
    let (od, ad) = (env.obs_dim(), model.nu());
    if (od, ad) != (p.agent.obs_dim(), p.agent.act_dim()) {
        anyhow::bail!(
            "the policy in {} maps {} observations to {} actions, but the benchmarked model has \
             {od} and {ad}: pass the --model it was trained on",
            path.display(),
            p.agent.obs_dim(),
            p.agent.act_dim()
        );
    }
    Ok(p)
}

fn reset_cost_us(model: &Model, spec: &EnvSpec, seed: u64, dur: Duration) -> f64 {
    let mut env = WalkerEnv::new(model, spec, seed, 0).expect("env");
    let mut obs = vec![0.0; env.obs_dim()];
    1e6 / median_rate(dur, |d| {
        let (mut n, start) = (0u64, Instant::now());
        while start.elapsed() < d {
            for _ in 0..256 {
                env.reset(&mut obs);
            }
            n += 256;
        }
        (n, start.elapsed())
    })
}

/// Runs every measurement. `progress` hears the name of each one as it starts.
pub fn run(o: &BenchOptions, mut progress: impl FnMut(&str)) -> anyhow::Result<BenchReport> {
    let model = load_model(&o.spec)?;
    let policy = match &o.policy {
        Some(path) => Some((path, checked_policy(path, &model, &o.spec)?)),
        None => None,
    };
    let table = action_table(o.seed, model.nu());
    let threads = o.threads.max(1);
    // Budget: per thread count a raw and a pool measurement, the single env and reset, two for
    // the pool under a policy, and (with learning) as much again for the learning half.
    let slots = 2 * threads as u32 + 2 + 2 * u32::from(o.policy.is_some());
    let total = Duration::from_secs_f64(o.seconds.max(0.3));
    let sim_budget = if o.learning { total / 2 } else { total };
    let slot = sim_budget / slots;
    let mut rows = Vec::new();
    let mut raw1 = 0.0;
    let mut env_steps = 0.0;
    for t in 1..=threads {
        progress(&format!("raw mj_step and the pool, {t} thread(s)"));
        // Alternate the two so that a noisy neighbour slows both alike; median of three each.
        let (mut raw, mut pool, mut env) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..3 {
            raw.push(rate(raw_rate(&model, &o.spec, &table, t, o.seed, slot / 3)));
            if t == 1 {
                env.push(rate(env_rate(&model, &o.spec, &table, o.seed, slot / 3)));
            }
            pool.push(rate(pool_rate(&model, o, &table, t, slot / 3)));
        }
        let (raw, pool) = (median(raw), median(pool));
        if t == 1 {
            raw1 = raw;
            env_steps = median(env);
        }
        rows.push(ThreadRow {
            threads: t,
            pool_threads: t.min(o.envs),
            raw_mj_steps_per_s: raw,
            pool_env_steps_per_s: pool,
            pool_ratio: pool * o.spec.frame_skip as f64 / raw,
        });
    }
    let policy_pool = match policy {
        Some((path, p)) => {
            progress(&format!(
                "the pool under {}, {threads} thread(s)",
                path.display()
            ));
            let (mut under, mut random, mut lengths) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..3 {
                let (r, l) = policy_pool_rate(&model, o, &p, threads, slot / 3)?;
                under.push(rate(r));
                lengths.extend(l);
                random.push(rate(pool_rate(&model, o, &table, threads, slot / 3)));
            }
            let (under, random) = (median(under), median(random));
            Some(PolicyPool {
                checkpoint: path.clone(),
                threads: threads.min(o.envs),
                env_steps_per_s: under,
                random_env_steps_per_s: random,
                ratio: under / random,
                mean_episode_length: if lengths.is_empty() {
                    0.0
                } else {
                    lengths.iter().sum::<usize>() as f64 / lengths.len() as f64
                },
            })
        }
        None => None,
    };
    progress("reset");
    let reset_us = reset_cost_us(&model, &o.spec, o.seed, slot);
    let memory = Data::new(&model)?.memory_bytes();
    let learning = if o.learning {
        progress("learning: acting, one PPO update, a short training run");
        let pool_rate = rows.last().map_or(1.0, |r| r.pool_env_steps_per_s);
        Some(crate::bench_learning::run(
            &o.spec,
            threads,
            total - sim_budget,
            pool_rate,
        )?)
    } else {
        None
    };
    Ok(BenchReport {
        mujoco_version: format!("{}", crate::mujoco::library_version()),
        integrator: model.integrator().to_string(),
        timestep: model.timestep(),
        frame_skip: o.spec.frame_skip,
        envs: o.envs,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        threads: rows,
        env_steps_per_s: env_steps,
        env_ratio: env_steps * o.spec.frame_skip as f64 / raw1,
        reset_us,
        memory_per_env_bytes: memory,
        policy_pool,
        learning,
    })
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "walker bench: MuJoCo {}, {} dt={} s, frame_skip {}, {} cores",
            self.mujoco_version, self.integrator, self.timestep, self.frame_skip, self.cores
        )?;
        writeln!(f)?;
        writeln!(
            f,
            "threads  raw mj_step/s  raw/frame_skip  pool env steps/s ({} envs)  pool/raw",
            self.envs
        )?;
        for r in &self.threads {
            writeln!(
                f,
                "{:>7}  {:>13.0}  {:>14.0}  {:>26.0}  {:>8.3}",
                r.threads,
                r.raw_mj_steps_per_s,
                r.raw_mj_steps_per_s / self.frame_skip as f64,
                r.pool_env_steps_per_s,
                r.pool_ratio
            )?;
        }
        writeln!(f)?;
        writeln!(
            f,
            "one env, one thread: {:.0} env steps/s = {:.3} x raw/frame_skip",
            self.env_steps_per_s, self.env_ratio
        )?;
        if let Some(p) = &self.policy_pool {
            let episodes = if p.mean_episode_length > 0.0 {
                format!("episodes {:.0} steps long", p.mean_episode_length)
            } else {
                "no episode ended while measuring".to_string()
            };
            writeln!(
                f,
                "pool under {} ({} threads): {:.0} env steps/s = {:.3} x random controls \
                 ({:.0}; {episodes})",
                p.checkpoint.display(),
                p.threads,
                p.env_steps_per_s,
                p.ratio,
                p.random_env_steps_per_s,
            )?;
        }
        writeln!(f, "reset: {:.1} us per env", self.reset_us)?;
        write!(
            f,
            "memory: {:.2} MB per env",
            self.memory_per_env_bytes as f64 / 1e6
        )?;
        if let Some(l) = &self.learning {
            writeln!(f)?;
            writeln!(f)?;
            writeln!(f, "learning (configs/ppo.toml, {} threads):", l.threads)?;
            writeln!(f, "  acting forward:  {:.0} samples/s", l.act_samples_per_s)?;
            writeln!(
                f,
                "  PPO update:      {:.3} s per 2048-step batch ({:.0} samples/s through forward+backward)",
                l.ppo_update_s, l.ppo_samples_per_s
            )?;
            writeln!(
                f,
                "  training:        {:.0} env steps/s end to end ({:.0}% simulation, {:.0}% learning)",
                l.train_steps_per_s,
                100.0 * l.train_sim_share,
                100.0 * l.train_learn_share
            )?;
            writeln!(
                f,
                "  training time / simulation-only time for the same steps: {:.2}",
                l.train_time_over_pool_time
            )?;
            write!(
                f,
                "  NAC-CG update:   {:.3} s for a {}-step batch = {:.2} x its {:.3} s of simulation",
                l.nac.update_seconds,
                l.nac.batch,
                l.nac.ratio(),
                l.nac.sim_seconds
            )?;
        }
        Ok(())
    }
}
