//! `walker bench`: how fast walker runs, as ratios to raw MuJoCo measured in the same run.
//!
//! Every rate is the median of three timed repetitions, and the measurements interleave so that
//! a noisy neighbour slows raw MuJoCo and walker alike. The baseline is `mj_step` in a tight loop
//! with no env logic: the walker under random controls (changed every `frame_skip` steps, as an
//! agent would) and reset when it falls, so both sides simulate the same mix of standing,
//! falling and contact.
//!
//! - `sim`: the simulation measurements (raw MuJoCo, one env, the pool, reset).
//! - `learning`: acting, one PPO update and a short training run.
//! - `nac`: one NAC update next to the simulation of its batch.
//! - `fd`: ARS iterations (whole test episodes) next to the pool's raw rate.

mod fd;
mod learning;
pub(crate) mod mpi;
mod nac;
mod options;
mod sim;

pub(crate) use fd::FdRate;
pub(crate) use learning::LearningReport;

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Serialize;

use crate::env::{load_model, EnvSpec, WalkerEnv};
use crate::eval::{load_policy, LoadedPolicy};
use crate::mujoco::{Data, Model};
pub(crate) use options::BenchOptions;
use sim::{action_table, env_rate, policy_pool_rate, pool_rate, raw_rate, reset_rate, Until};

/// One row of the thread-scaling table.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct ThreadRow {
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
pub(crate) struct BenchReport {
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
    pub learning: Option<LearningReport>,
    /// ARS iterations against the pool (with `learning`).
    pub fd: Option<FdRate>,
    /// Thread counts left unmeasured because `--seconds` was spent (none if every count up
    /// to `--threads` was measured).
    pub threads_skipped: Option<String>,
}

/// The pool stepped by a checkpoint's policy, measured alternately with random controls.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct PolicyPool {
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

fn rate((n, took): (u64, Duration)) -> f64 {
    n as f64 / took.as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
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

/// `Err` naming `--envs` when the pool's simulations (and the policy search's test policies)
/// would need more memory than the machine has, before any is made.
fn memory_fits(o: &BenchOptions, model: &Model) -> Result<(), crate::error::UsageError> {
    let needs = crate::budget::bench_needs(o.envs, model.data_bytes(), o.threads);
    crate::budget::fits(&needs, crate::budget::machine_bytes()).map_err(crate::budget::flag_error)
}

/// Microseconds per reset: the median of three timed runs, each given `dur / 3`.
fn reset_cost_us(model: &Model, spec: &EnvSpec, seed: u64, dur: Duration) -> f64 {
    let rates: Vec<f64> = (0..3)
        .map(|_| rate(reset_rate(model, spec, seed, Until::Elapsed(dur / 3))))
        .collect();
    1e6 / median(rates)
}

/// Runs every measurement. `progress` hears the name of each one as it starts.
pub(crate) fn run(o: &BenchOptions, mut progress: impl FnMut(&str)) -> anyhow::Result<BenchReport> {
    let model = load_model(&o.spec)?;
    memory_fits(o, &model)?;
    let policy = match &o.policy {
        Some(path) => Some((path, checked_policy(path, &model, &o.spec)?)),
        None => None,
    };
    let table = action_table(o.seed, model.nu());
    let threads = o.threads.max(1);
    // Budget: per thread count a raw and a pool measurement, the single env and reset, two for
    // the pool under a policy, and (with learning) as much again for the learning half.
    // With learning, one more for the policy search's iterations.
    let slots = 2 * threads as u32 + 2 + 2 * u32::from(o.policy.is_some()) + u32::from(o.learning);
    let total = Duration::from_secs_f64(o.seconds.max(0.3));
    let sim_budget = if o.learning { total / 2 } else { total };
    let slot = sim_budget / slots;
    let third = Until::Elapsed(slot / 3);
    let mut rows = Vec::new();
    let mut raw1 = 0.0;
    let mut env_steps = 0.0;
    let sim_start = std::time::Instant::now();
    let mut threads_skipped = None;
    for t in 1..=threads {
        // A thread count costs about as much as the last one again: stop once the simulation
        // half's budget would be overrun by much (a loaded machine overruns it a little; an
        // oversubscribed one by a square of the thread count), so --seconds bounds the run
        // whatever --threads is.
        let spent = sim_start.elapsed();
        let slack = sim_budget * 2 + Duration::from_secs(1);
        if t > 1 && spent + spent / (t as u32 - 1) > slack {
            threads_skipped = Some(format!(
                "{t} to {threads} threads not measured: --seconds {} was spent on 1 to {}; \
                 give more --seconds to measure them",
                o.seconds,
                t - 1
            ));
            break;
        }
        progress(&format!("raw mj_step and the pool, {}", threads_word(t)));
        // Alternate the two so that a noisy neighbour slows both alike; median of three each.
        let (mut raw, mut pool, mut env) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..3 {
            raw.push(rate(raw_rate(&model, &o.spec, &table, t, o.seed, third)));
            if t == 1 {
                env.push(rate(env_rate(&model, &o.spec, &table, o.seed, third)));
            }
            pool.push(rate(pool_rate(&model, o, &table, t, third)));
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
    // What follows runs at the largest thread count measured.
    let threads = rows.last().map_or(1, |r| r.threads);
    let policy_pool = match policy {
        Some((path, p)) => {
            progress(&format!(
                "the pool under {}, {}",
                path.display(),
                threads_word(threads)
            ));
            let (mut under, mut random, mut lengths) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..3 {
                let (r, l) = policy_pool_rate(&model, o, &p, threads, third)?;
                under.push(rate(r));
                lengths.extend(l);
                random.push(rate(pool_rate(&model, o, &table, threads, third)));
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
        let mut measure_pool = || rate(pool_rate(&model, o, &table, threads, third));
        let pool_rate = rows.last().map_or(1.0, |r| r.pool_env_steps_per_s);
        Some(learning::run(
            &o.spec,
            threads,
            total - sim_budget,
            pool_rate,
            &mut measure_pool,
        )?)
    } else {
        None
    };
    let fd = if o.learning {
        progress("policy search: ARS iterations of whole episodes");
        let pool_rate = rows.last().map_or(1.0, |r| r.pool_env_steps_per_s);
        Some(fd::run(
            o.envs.min(fd::MAX_DIRECTIONS),
            threads,
            slot,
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
        threads_skipped,
        env_steps_per_s: env_steps,
        env_ratio: env_steps * o.spec.frame_skip as f64 / raw1,
        reset_us,
        memory_per_env_bytes: memory,
        policy_pool,
        learning,
        fd,
    })
}

/// `1 thread`, `2 threads` (it said `1 thread(s)`).
fn threads_word(n: usize) -> String {
    format!("{n} thread{}", if n == 1 { "" } else { "s" })
}

/// MuJoCo's version number as its releases are named: `222` → `2.2.2`, as `walker --version`
/// prints it (the JSON keeps the number).
fn version_name(v: &str) -> String {
    match v.parse::<u32>() {
        Ok(n) => format!("{}.{}.{}", n / 100, n / 10 % 10, n % 10),
        Err(_) => v.to_string(),
    }
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "walker bench: MuJoCo {}, {} dt={} s, frame_skip {}, {} cores",
            version_name(&self.mujoco_version),
            self.integrator,
            self.timestep,
            self.frame_skip,
            self.cores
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
        if let Some(note) = &self.threads_skipped {
            writeln!(f, "({note})")?;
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
            writeln!(
                f,
                "  end to end:      {:.0} env steps in {:.2} s of training wall time = {:.3} x \
                 the pool's time for them ({:.0} env steps/s, measured around the run)",
                l.window_steps, l.window_seconds, l.end_to_end_ratio, l.window_pool_steps_per_s
            )?;
            writeln!(
                f,
                "  update speed:    {:.2} GFLOP in matrix products = {:.1} GFLOP/s = {:.0}% of \
                 the f32 FMA peak of {} threads ({:.1} GFLOP/s measured)",
                l.ppo_update_flops / 1e9,
                l.ppo_update_gflops,
                100.0 * l.ppo_update_peak_share,
                l.threads,
                l.fma_peak_gflops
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
        if let Some(r) = &self.fd {
            writeln!(f)?;
            write!(
                f,
                "policy search (configs/ars.toml, {} directions on {} envs, {} threads): \
                 {:.1} test episodes/s, {:.0} env steps/s = {:.3} x the pool's {:.0} \
                 (episodes {:.0} steps long, {} iterations)",
                r.envs,
                r.envs,
                r.threads,
                r.episodes_per_s,
                r.env_steps_per_s,
                r.ratio,
                r.pool_env_steps_per_s,
                r.mean_episode_length,
                r.iterations
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every ratio in the report is the quotient of the rates it is made of, with one row per
    /// thread count and the pool's threads clamped to its envs.
    #[test]
    fn report_ratios_are_the_quotients_of_its_rates() {
        let o = BenchOptions {
            seconds: 0.3,
            threads: 3,
            envs: 2,
            spec: EnvSpec::default(),
            seed: 1,
            learning: false,
            policy: None,
        };
        let mut heard = Vec::new();
        let r = run(&o, |what| heard.push(what.to_string())).unwrap();
        let fs = o.spec.frame_skip as f64;
        assert_eq!(r.frame_skip, o.spec.frame_skip);
        assert_eq!(r.envs, 2);
        assert_eq!(r.threads.len(), 3);
        for (i, row) in r.threads.iter().enumerate() {
            assert_eq!((row.threads, row.pool_threads), (i + 1, (i + 1).min(2)));
            assert!(row.raw_mj_steps_per_s > 0.0 && row.pool_env_steps_per_s > 0.0);
            assert_eq!(
                row.pool_ratio,
                row.pool_env_steps_per_s * fs / row.raw_mj_steps_per_s
            );
        }
        assert!(r.env_steps_per_s > 0.0);
        assert_eq!(
            r.env_ratio,
            r.env_steps_per_s * fs / r.threads[0].raw_mj_steps_per_s
        );
        assert!(r.reset_us > 0.0 && r.reset_us.is_finite());
        assert!(r.memory_per_env_bytes > 0);
        assert!(r.policy_pool.is_none() && r.learning.is_none());
        assert_eq!(
            heard,
            [
                "raw mj_step and the pool, 1 thread",
                "raw mj_step and the pool, 2 threads",
                "raw mj_step and the pool, 3 threads",
                "reset"
            ]
        );
        // The table prints the same figures: raw/frame_skip is the raw rate over frame_skip.
        let text = r.to_string();
        assert!(
            text.starts_with("walker bench: MuJoCo 2.2.2, RK4"),
            "{text}"
        );
        for row in &r.threads {
            let line = format!(
                "{:>7}  {:>13.0}  {:>14.0}  {:>26.0}  {:>8.3}",
                row.threads,
                row.raw_mj_steps_per_s,
                row.raw_mj_steps_per_s / fs,
                row.pool_env_steps_per_s,
                row.pool_ratio
            );
            assert!(text.lines().any(|l| l == line), "{line:?} not in\n{text}");
        }
    }
}
