//! The simulation measurements: raw `mj_step`, one env, the pool under random controls and under
//! a policy, and the cost of a reset.
//!
//! Each returns the work done and the time it took. [`Until`] says how long to run: a time when
//! timing, a number of rounds when a test checks what was done.

use std::time::{Duration, Instant};

use faer::MatRef;

use crate::algo::agent::ActScratch;
use crate::env::{EnvPool, EnvSpec, WalkerEnv};
use crate::eval::LoadedPolicy;
use crate::mujoco::{Data, Model};
use crate::rng::{Rng, Stream};

use super::options::BenchOptions;

/// Rows in the table of random controls.
const TABLE_ROWS: usize = 4096;

/// Env steps between two looks at the clock in the raw and one-env loops.
const ROUND: u64 = 64;

/// How long a measurement runs.
#[derive(Clone, Copy, Debug)]
pub(super) enum Until {
    /// Until this much time has passed (timing).
    Elapsed(Duration),
    /// For this many rounds (tests: the work done is then known).
    #[cfg(test)]
    Rounds(u64),
}

/// Counts rounds against an [`Until`].
struct Clock {
    until: Until,
    start: Instant,
    rounds: u64,
}

impl Clock {
    fn start(until: Until) -> Clock {
        Clock {
            until,
            start: Instant::now(),
            rounds: 0,
        }
    }

    /// Whether to run another round.
    fn more(&mut self) -> bool {
        self.rounds += 1;
        match self.until {
            Until::Elapsed(d) => self.start.elapsed() < d,
            #[cfg(test)]
            Until::Rounds(n) => self.rounds <= n,
        }
    }
}

/// A fixed table of random controls in [-1, 1], `[TABLE_ROWS, nu]`, shared by every measurement.
pub(super) fn action_table(seed: u64, nu: usize) -> Vec<f64> {
    let mut rng = Rng::new(seed, Stream::Action, u64::MAX);
    (0..TABLE_ROWS * nu)
        .map(|_| rng.uniform_in(-1.0, 1.0))
        .collect()
}

/// Row `row` (modulo the table's length) of the control table.
fn controls(table: &[f64], nu: usize, row: usize) -> &[f64] {
    let r = row % TABLE_ROWS;
    &table[r * nu..(r + 1) * nu]
}

/// One thread of the raw loop: `mj_step` on its own data with the env's reset rule and noise
/// written out, and no other env logic.
struct RawSim<'m, 't> {
    data: Data<'m>,
    spec: &'t EnvSpec,
    table: &'t [f64],
    rng: Rng,
    qpos0: Vec<f64>,
    nu: usize,
    row: usize,
    episode_steps: usize,
    /// `mj_step` calls so far.
    mj_steps: u64,
}

impl<'m, 't> RawSim<'m, 't> {
    /// Thread `t`'s loop. Thread 0 follows exactly the trajectory of the one-env measurement
    /// (same stream, same actions), so their ratio is pure overhead; the others simulate the
    /// same mix of standing, falling and lying.
    fn new(model: &'m Model, spec: &'t EnvSpec, table: &'t [f64], t: usize, seed: u64) -> Self {
        let mut sim = RawSim {
            data: Data::new(model).expect("mjData"),
            spec,
            table,
            rng: Rng::new(seed, Stream::Env, t as u64),
            qpos0: model.qpos0().to_vec(),
            nu: model.nu(),
            row: t * 97,
            episode_steps: 0,
            mj_steps: 0,
        };
        sim.reset();
        sim
    }

    fn reset(&mut self) {
        let noise = self.spec.reset_noise_scale;
        self.data.reset();
        for (q, q0) in self.data.qpos_mut().iter_mut().zip(&self.qpos0) {
            *q = q0 + self.rng.uniform_in(-noise, noise);
        }
        for v in self.data.qvel_mut() {
            *v = self.rng.uniform_in(-noise, noise);
        }
        self.episode_steps = 0;
    }

    /// One env step: the next controls for `frame_skip` physics steps, then a reset if the
    /// walker fell or the episode is over.
    fn step(&mut self) {
        let a = controls(self.table, self.nu, self.row);
        self.data.ctrl_mut().copy_from_slice(a);
        self.row += 1;
        // A failing step would be a bug in the model, not a measurement.
        self.data.step(self.spec.frame_skip).expect("mj_step");
        self.mj_steps += self.spec.frame_skip as u64;
        self.episode_steps += 1;
        let ([zl, zh], [al, ah]) = (self.spec.healthy_z_range, self.spec.healthy_angle_range);
        let (z, a) = (self.data.qpos()[1], self.data.qpos()[2]);
        let healthy = zl < z && z < zh && al < a && a < ah;
        if !healthy || self.episode_steps >= self.spec.max_episode_steps {
            self.reset();
        }
    }
}

/// Raw MuJoCo: `threads` threads, each stepping its own data; `mj_step` calls, all threads
/// together.
pub(super) fn raw_rate(
    model: &Model,
    spec: &EnvSpec,
    table: &[f64],
    threads: usize,
    seed: u64,
    until: Until,
) -> (u64, Duration) {
    let start = Instant::now();
    let total: u64 = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut sim = RawSim::new(model, spec, table, t, seed);
                    let mut clock = Clock::start(until);
                    while clock.more() {
                        for _ in 0..ROUND {
                            sim.step();
                        }
                    }
                    sim.mj_steps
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

/// One env on the calling thread; env steps.
pub(super) fn env_rate(
    model: &Model,
    spec: &EnvSpec,
    table: &[f64],
    seed: u64,
    until: Until,
) -> (u64, Duration) {
    let nu = model.nu();
    let mut env = WalkerEnv::new(model, spec, seed, 0).expect("env");
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(&mut obs);
    let (mut steps, mut row) = (0u64, 0usize);
    let mut clock = Clock::start(until);
    while clock.more() {
        for _ in 0..ROUND {
            let s = env
                .step(controls(table, nu, row), &mut obs, 0)
                .expect("finite actions");
            row += 1;
            if s.outcome.done() {
                env.reset(&mut obs);
            }
            steps += 1;
        }
    }
    (steps, clock.start.elapsed())
}

/// The pool with `threads` workers under random controls; env steps, as the pool counts them.
pub(super) fn pool_rate(
    model: &Model,
    o: &BenchOptions,
    table: &[f64],
    threads: usize,
    until: Until,
) -> (u64, Duration) {
    let nu = model.nu();
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, model, &o.spec, o.envs, threads, o.seed).expect("pool");
        let mut actions = vec![0.0; o.envs * nu];
        let mut row = 0usize;
        let mut clock = Clock::start(until);
        while clock.more() {
            for a in actions.chunks_exact_mut(nu) {
                a.copy_from_slice(controls(table, nu, row));
                row += 1;
            }
            pool.step(&actions).expect("finite actions");
        }
        (pool.counters().steps, clock.start.elapsed())
    })
}

/// The pool with `threads` workers acting with `p`'s mean action; the time counted is that of
/// `EnvPool::step` alone. Also returns the lengths of the episodes that ended.
pub(super) fn policy_pool_rate(
    model: &Model,
    o: &BenchOptions,
    p: &LoadedPolicy,
    threads: usize,
    until: Until,
) -> anyhow::Result<((u64, Duration), Vec<usize>)> {
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, model, &o.spec, o.envs, threads, o.seed)?;
        let (od, ad, n) = (pool.obs_dim(), pool.act_dim(), o.envs);
        let (mut obs, mut mean, mut values) = (vec![0.0; n * od], vec![0.0; n * ad], vec![0.0; n]);
        let mut scratch = ActScratch::default();
        let (mut stepping, mut lengths) = (Duration::ZERO, Vec::new());
        let mut clock = Clock::start(until);
        while clock.more() {
            p.obs_norm.normalize(&pool.batch().obs, &mut obs);
            let m = MatRef::from_column_major_slice(&obs, od, n);
            let steps = &pool.batch().episode_steps;
            p.agent
                .act_batch(m, steps, &mut scratch, &mut mean, &mut values);
            let t = Instant::now();
            let b = pool.step(&mean)?;
            stepping += t.elapsed();
            lengths.extend(
                (0..n)
                    .filter(|&e| b.outcome[e].done())
                    .map(|e| b.episode_length[e]),
            );
        }
        Ok(((pool.counters().steps, stepping), lengths))
    })
}

/// Resets of one env, 256 per round.
pub(super) fn reset_rate(
    model: &Model,
    spec: &EnvSpec,
    seed: u64,
    until: Until,
) -> (u64, Duration) {
    let mut env = WalkerEnv::new(model, spec, seed, 0).expect("env");
    let mut obs = vec![0.0; env.obs_dim()];
    let mut n = 0u64;
    let mut clock = Clock::start(until);
    while clock.more() {
        for _ in 0..256 {
            env.reset(&mut obs);
        }
        n += 256;
    }
    (n, clock.start.elapsed())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::load_model;

    fn options(envs: usize) -> BenchOptions {
        BenchOptions {
            seconds: 1.0,
            threads: 2,
            envs,
            spec: EnvSpec::default(),
            seed: 7,
            learning: false,
            policy: None,
        }
    }

    /// Raw thread 0 and the one env step the same walker with the same controls and the same
    /// reset noise, so `env_ratio` measures overhead only: their states agree bit for bit over
    /// several episodes (random controls topple the walker within a few dozen steps).
    #[test]
    fn raw_thread_zero_replays_the_one_env_trajectory() {
        let spec = EnvSpec::default();
        let model = load_model(&spec).unwrap();
        let table = action_table(7, model.nu());
        let mut raw = RawSim::new(&model, &spec, &table, 0, 7);
        let mut env = WalkerEnv::new(&model, &spec, 7, 0).unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(&mut obs);
        let mut episodes = 0;
        for row in 0..1000 {
            raw.step();
            let s = env
                .step(controls(&table, model.nu(), row), &mut obs, 0)
                .unwrap();
            if s.outcome.done() {
                env.reset(&mut obs);
                episodes += 1;
            }
            assert_eq!(raw.data.qpos(), env.data().qpos(), "qpos after step {row}");
            assert_eq!(raw.data.qvel(), env.data().qvel(), "qvel after step {row}");
            assert_eq!(raw.episode_steps, env.episode_steps(), "step {row}");
        }
        assert!(episodes >= 3, "only {episodes} episodes ended");
        assert_eq!(raw.mj_steps, 1000 * spec.frame_skip as u64);
    }

    /// Each measurement counts exactly the work it was asked for.
    #[test]
    fn measurements_count_the_work_done() {
        let o = options(3);
        let model = load_model(&o.spec).unwrap();
        let table = action_table(o.seed, model.nu());
        let fs = o.spec.frame_skip as u64;
        let (n, _) = raw_rate(&model, &o.spec, &table, 2, o.seed, Until::Rounds(3));
        assert_eq!(n, 2 * 3 * ROUND * fs);
        let (n, _) = env_rate(&model, &o.spec, &table, o.seed, Until::Rounds(3));
        assert_eq!(n, 3 * ROUND);
        for threads in [1, 2, 5] {
            let (n, _) = pool_rate(&model, &o, &table, threads, Until::Rounds(7));
            assert_eq!(n, 7 * 3, "{threads} threads");
        }
        let (n, _) = reset_rate(&model, &o.spec, o.seed, Until::Rounds(2));
        assert_eq!(n, 2 * 256);
    }

    /// A timed measurement does some work, takes at least its time, and so gives a positive
    /// finite rate.
    #[test]
    fn timed_measurements_take_their_time() {
        let o = options(2);
        let model = load_model(&o.spec).unwrap();
        let table = action_table(o.seed, model.nu());
        let d = Duration::from_millis(20);
        let until = Until::Elapsed(d);
        for (n, took) in [
            raw_rate(&model, &o.spec, &table, 2, o.seed, until),
            env_rate(&model, &o.spec, &table, o.seed, until),
            pool_rate(&model, &o, &table, 2, until),
            reset_rate(&model, &o.spec, o.seed, until),
        ] {
            assert!(n > 0 && took >= d, "{n} in {took:?}");
        }
    }

    #[test]
    fn the_control_table_is_in_range_and_wraps() {
        let table = action_table(1, 6);
        assert_eq!(table.len(), TABLE_ROWS * 6);
        assert!(table.iter().all(|a| (-1.0..=1.0).contains(a)));
        assert_eq!(controls(&table, 6, 5), controls(&table, 6, TABLE_ROWS + 5));
        assert_ne!(action_table(1, 6), action_table(2, 6));
    }
}
