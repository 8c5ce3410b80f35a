//! N walker envs sharing one model, stepped by T persistent worker threads.
//!
//! Worker `w` owns envs `⌊wN/T⌋ .. ⌊(w+1)N/T⌋` for the whole run (contiguous chunks); env `i` owns its own
//! random stream `(seed, Env, i)`, and writes into slot `i` of the batch buffers. No result
//! depends on which thread ran an env or when, so a seed gives the same bits for any T.
//!
//! The calling thread is worker 0: it steps its own chunk while T − 1 spawned threads step
//! theirs, so one thread means no thread hand-off at all. Hand-offs spin briefly before they
//! block, because waking a parked thread on a busy machine can cost as much as a physics step.
//!
//! T is clamped to N (a worker with no env would only idle). T above the number of cores is
//! allowed and correct, just slower: the workers then share cores.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

use crate::parallel::{receive, receive_or_hang_up};
use std::thread::Scope;

use crate::mujoco::Model;

use super::episodes::{run_share, Controller, EpisodeJob, EpisodePlan, EpisodeScore};
use super::spec::EnvSpec;
use super::walker::{EnvError, EnvState, Outcome, WalkerEnv};

/// Which of a run's envs a pool steps: `first .. first + len` of `total`. One process steps
/// them all; rank `r` of `K` steps `⌊rN/K⌋ .. ⌊(r+1)N/K⌋` ([`crate::team`]). Env `i` is the same
/// env (streams `(seed, i)`) in any share.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Share {
    pub first: usize,
    pub len: usize,
    pub total: usize,
}

impl Share {
    /// All of `total` envs.
    pub fn all(total: usize) -> Share {
        Share {
            first: 0,
            len: total,
            total,
        }
    }
    /// Part `part` of `parts` equal-as-can-be contiguous parts of `total`.
    pub fn of(part: usize, parts: usize, total: usize) -> Share {
        let (first, end) = (part * total / parts, (part + 1) * total / parts);
        Share {
            first,
            len: end - first,
            total,
        }
    }
    /// The run's env indices in this share.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.len
    }
}

/// The outputs of the last [`EnvPool::step`], env-major: env `i` owns row `i`.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// `[N, obs_dim]`: the observation to act on next (a fresh episode's where one ended).
    pub obs: Vec<f64>,
    /// `[N, obs_dim]`: the observation the step reached, before any auto-reset. For a
    /// truncated episode this is the state to bootstrap from.
    pub final_obs: Vec<f64>,
    /// `[N]`: raw (unscaled) rewards.
    pub reward: Vec<f64>,
    /// `[N]`: how each env's step ended.
    pub outcome: Vec<Outcome>,
    /// `[N]`: the return of the episode that ended on this step (where `outcome.done()`).
    pub episode_return: Vec<f64>,
    /// `[N]`: the length of the episode that ended on this step (where `outcome.done()`).
    pub episode_length: Vec<usize>,
    /// `[N]`: steps already taken in the episode that `obs` belongs to (0 for a fresh one).
    pub episode_steps: Vec<usize>,
}

impl Batch {
    fn sized(n: usize, obs_dim: usize) -> Batch {
        Batch {
            obs: vec![0.0; n * obs_dim],
            final_obs: vec![0.0; n * obs_dim],
            reward: vec![0.0; n],
            outcome: vec![Outcome::Running; n],
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
            episode_steps: vec![0; n],
        }
    }
}

/// Counters over the pool's lifetime.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolCounters {
    pub steps: u64,
    pub episodes: u64,
    pub terminated: u64,
    pub truncated: u64,
    pub diverged: u64,
}

enum Job {
    /// Nothing to do; wait for the next job asleep instead of spinning.
    Rest,
    Reset,
    Step,
    GetState,
    Restore(Vec<EnvState>),
    /// Whole episodes of test policies (see [`super::episodes`]).
    Episodes(EpisodeJob),
}

/// One worker's share of the batch, passed back and forth so nothing is allocated per step.
struct Chunk {
    actions: Vec<f64>,
    out: Batch,
    states: Vec<EnvState>,
    /// `(episode, score)` of the last [`Job::Episodes`].
    scores: Vec<(usize, EpisodeScore)>,
    error: Option<EnvError>,
}

impl Chunk {
    fn sized(n: usize, obs_dim: usize, act_dim: usize) -> Chunk {
        Chunk {
            actions: vec![0.0; n * act_dim],
            out: Batch::sized(n, obs_dim),
            states: Vec::new(),
            scores: Vec::new(),
            error: None,
        }
    }
}

struct Worker {
    first: usize,
    len: usize,
    jobs: Sender<(Job, Chunk)>,
    done: Receiver<Chunk>,
    chunk: Option<Chunk>,
}

/// The env pool. Create it inside `std::thread::scope`; its workers stop when it is dropped.
pub struct EnvPool<'m> {
    local: Vec<WalkerEnv<'m>>,
    local_chunk: Chunk,
    workers: Vec<Worker>,
    batch: Batch,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    counters: PoolCounters,
    memory_per_env: usize,
    share: Share,
}

impl<'m> EnvPool<'m> {
    /// Builds `n_envs` envs on `n_threads` workers (clamped to 1..=n_envs) and resets them all.
    pub fn new<'scope>(
        scope: &'scope Scope<'scope, '_>,
        model: &'m Model,
        spec: &EnvSpec,
        n_envs: usize,
        n_threads: usize,
        seed: u64,
    ) -> Result<EnvPool<'m>, EnvError>
    where
        'm: 'scope,
    {
        Self::of_share(scope, model, spec, Share::all(n_envs), n_threads, seed)
    }

    /// Builds the envs of `share` (numbered as in the whole run) on `n_threads` workers; rows
    /// of the batch are the share's envs in order.
    pub fn of_share<'scope>(
        scope: &'scope Scope<'scope, '_>,
        model: &'m Model,
        spec: &EnvSpec,
        share: Share,
        n_threads: usize,
        seed: u64,
    ) -> Result<EnvPool<'m>, EnvError>
    where
        'm: 'scope,
    {
        let n_envs = share.len;
        assert!(n_envs > 0, "an env pool needs at least one env");
        let t = n_threads.clamp(1, n_envs);
        let mut envs = Vec::with_capacity(n_envs);
        for i in share.range() {
            envs.push(WalkerEnv::new(model, spec, seed, i)?);
        }
        let (obs_dim, act_dim) = (envs[0].obs_dim(), envs[0].act_dim());
        let memory_per_env = envs[0].data().memory_bytes();
        let mut workers = Vec::with_capacity(t - 1);
        let mut rest = envs;
        let local_len = n_envs / t;
        let local: Vec<WalkerEnv<'m>> = rest.drain(..local_len).collect();
        let local_chunk = Chunk::sized(local_len, obs_dim, act_dim);
        for w in 1..t {
            let (first, end) = (w * n_envs / t, (w + 1) * n_envs / t);
            let mine: Vec<WalkerEnv<'m>> = rest.drain(..end - first).collect();
            let (job_tx, job_rx) = channel::<(Job, Chunk)>();
            let (done_tx, done_rx) = channel::<Chunk>();
            let index = share.first + first;
            scope.spawn(move || serve(mine, index, job_rx, done_tx));
            workers.push(Worker {
                first,
                len: end - first,
                jobs: job_tx,
                done: done_rx,
                chunk: Some(Chunk::sized(end - first, obs_dim, act_dim)),
            });
        }
        let mut pool = EnvPool {
            local,
            local_chunk,
            workers,
            batch: Batch::sized(n_envs, obs_dim),
            n: n_envs,
            obs_dim,
            act_dim,
            counters: PoolCounters::default(),
            memory_per_env,
            share,
        };
        pool.reset_all()?;
        Ok(pool)
    }

    /// The envs this pool steps (its share's).
    pub fn n_envs(&self) -> usize {
        self.n
    }
    /// Which of the run's envs this pool steps.
    pub fn share(&self) -> Share {
        self.share
    }
    pub fn n_threads(&self) -> usize {
        self.workers.len() + 1
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn counters(&self) -> PoolCounters {
        self.counters
    }
    /// Bytes of MuJoCo memory each env holds.
    pub fn memory_per_env(&self) -> usize {
        self.memory_per_env
    }
    /// The last step's outputs; after construction or reset, `obs` holds the first observations.
    pub fn batch(&self) -> &Batch {
        &self.batch
    }

    /// Starts a new episode in every env.
    pub fn reset_all(&mut self) -> Result<&Batch, EnvError> {
        self.run(|_| Job::Reset)?;
        Ok(&self.batch)
    }

    /// Steps every env with its row of `actions` (`[N, act_dim]`, unclipped), auto-resetting the
    /// envs whose episode ended.
    pub fn step(&mut self, actions: &[f64]) -> Result<&Batch, EnvError> {
        let need = self.n * self.act_dim;
        if actions.len() != need {
            return Err(EnvError::ActionSize {
                got: actions.len(),
                want: need,
            });
        }
        let a = self.act_dim;
        let nl = self.local.len();
        self.local_chunk.actions.copy_from_slice(&actions[..nl * a]);
        for w in &mut self.workers {
            let chunk = w.chunk.as_mut().expect("chunk is home between jobs");
            chunk
                .actions
                .copy_from_slice(&actions[w.first * a..(w.first + w.len) * a]);
        }
        self.run(|_| Job::Step)?;
        let c = &mut self.counters;
        c.steps += self.n as u64;
        for o in &self.batch.outcome {
            match o {
                Outcome::Running => {}
                Outcome::Terminated => c.terminated += 1,
                Outcome::Truncated => c.truncated += 1,
                Outcome::Diverged => c.diverged += 1,
            }
            if o.done() {
                c.episodes += 1;
            }
        }
        Ok(&self.batch)
    }

    /// Tells the workers that no step follows soon (the caller is about to learn): they sleep
    /// until the next job instead of first spinning for it, which would take a core from the
    /// learner. Changes no result.
    pub fn rest(&mut self) -> Result<(), EnvError> {
        self.run(|_| Job::Rest)
    }

    /// Every env's state, in env order, for a checkpoint.
    pub fn states(&mut self) -> Result<Vec<EnvState>, EnvError> {
        self.run(|_| Job::GetState)?;
        let mut all = Vec::with_capacity(self.n);
        all.append(&mut self.local_chunk.states);
        for w in &mut self.workers {
            all.append(&mut w.chunk.as_mut().expect("chunk is home").states);
        }
        Ok(all)
    }

    /// Restores every env from [`EnvPool::states`] (env order); `obs` becomes their observations.
    pub fn restore(&mut self, states: &[EnvState]) -> Result<&Batch, EnvError> {
        if states.len() != self.n {
            return Err(EnvError::UnsuitableModel {
                model: "checkpoint".into(),
                reason: format!("it holds {} envs, the pool has {}", states.len(), self.n),
            });
        }
        let nl = self.local.len();
        let slices: Vec<Vec<EnvState>> = std::iter::once(states[..nl].to_vec())
            .chain(
                self.workers
                    .iter()
                    .map(|w| states[w.first..w.first + w.len].to_vec()),
            )
            .collect();
        let mut slices = slices.into_iter();
        self.run(|_| Job::Restore(slices.next().expect("one slice per worker")))?;
        Ok(&self.batch)
    }

    /// Runs `plan`'s episodes with `controller` and returns their scores in episode order:
    /// episode `e` is test policy `e / plan.per_policy`, run on env `e mod N` from a fresh
    /// reset (see [`super::episodes`]). Afterwards `batch().obs` is stale: call
    /// [`EnvPool::reset_all`] before stepping the pool again. The pool must hold all the
    /// run's envs; a share runs its part with [`EnvPool::run_episodes_of_share`].
    pub fn run_episodes(
        &mut self,
        controller: Arc<dyn Controller>,
        plan: EpisodePlan,
    ) -> Result<Vec<EpisodeScore>, EnvError> {
        assert_eq!(
            self.share.len, self.share.total,
            "run_episodes needs every env"
        );
        let mine = self.run_episodes_of_share(controller, plan)?;
        debug_assert!(mine.iter().enumerate().all(|(i, (e, _))| i == *e));
        Ok(mine.into_iter().map(|(_, s)| s).collect())
    }

    /// The episodes of `plan` that fall on this pool's share of envs (episode `e` on env
    /// `e mod N` of the whole run), as `(e, score)` in increasing `e`.
    pub fn run_episodes_of_share(
        &mut self,
        controller: Arc<dyn Controller>,
        plan: EpisodePlan,
    ) -> Result<Vec<(usize, EpisodeScore)>, EnvError> {
        let job = EpisodeJob {
            controller,
            plan,
            envs: self.share.total,
        };
        self.run(|_| Job::Episodes(job.clone()))?;
        let chunks = std::iter::once(&mut self.local_chunk).chain(
            self.workers
                .iter_mut()
                .map(|w| w.chunk.as_mut().expect("chunk is home")),
        );
        let mut scores: Vec<(usize, EpisodeScore)> = Vec::new();
        for chunk in chunks {
            scores.append(&mut chunk.scores);
        }
        scores.sort_by_key(|(e, _)| *e);
        let c = &mut self.counters;
        for (_, s) in &scores {
            c.steps += s.length as u64;
            c.episodes += 1;
            c.diverged += u64::from(s.diverged);
        }
        Ok(scores)
    }

    /// Sends one job to every worker (job 0 is the calling thread's), waits for all, and
    /// gathers their outputs in env order.
    fn run(&mut self, mut job: impl FnMut(usize) -> Job) -> Result<(), EnvError> {
        let local_job = job(0);
        for (i, w) in self.workers.iter_mut().enumerate() {
            let chunk = w.chunk.take().expect("chunk is home between jobs");
            w.jobs
                .send((job(i + 1), chunk))
                .expect("env worker stopped unexpectedly");
        }
        let mut first_error = run_job(
            &mut self.local,
            self.share.first,
            local_job,
            &mut self.local_chunk,
        )
        .err();
        let d = self.obs_dim;
        gather(&mut self.batch, &self.local_chunk, 0, self.local.len(), d);
        for w in &mut self.workers {
            let mut chunk = receive(&w.done);
            gather(&mut self.batch, &chunk, w.first, w.len, d);
            if let Some(e) = chunk.error.take() {
                first_error.get_or_insert(e);
            }
            w.chunk = Some(chunk);
        }
        first_error.map_or(Ok(()), Err)
    }
}

/// Copies one chunk's outputs into rows `first..first + len` of the batch.
fn gather(b: &mut Batch, c: &Chunk, first: usize, len: usize, d: usize) {
    let (lo, hi) = (first, first + len);
    b.obs[lo * d..hi * d].copy_from_slice(&c.out.obs);
    b.final_obs[lo * d..hi * d].copy_from_slice(&c.out.final_obs);
    b.reward[lo..hi].copy_from_slice(&c.out.reward);
    b.outcome[lo..hi].copy_from_slice(&c.out.outcome);
    b.episode_return[lo..hi].copy_from_slice(&c.out.episode_return);
    b.episode_length[lo..hi].copy_from_slice(&c.out.episode_length);
    b.episode_steps[lo..hi].copy_from_slice(&c.out.episode_steps);
}

/// A worker's loop: do each job on its envs until the pool hangs up.
fn serve(
    mut envs: Vec<WalkerEnv<'_>>,
    first: usize,
    jobs: Receiver<(Job, Chunk)>,
    done: Sender<Chunk>,
) {
    let mut spin = true;
    loop {
        let next = if spin {
            receive_or_hang_up(&jobs)
        } else {
            jobs.recv().ok()
        };
        let Some((job, mut chunk)) = next else {
            return;
        };
        spin = !matches!(job, Job::Rest);
        chunk.error = run_job(&mut envs, first, job, &mut chunk).err();
        if done.send(chunk).is_err() {
            return;
        }
    }
}

fn run_job(
    envs: &mut [WalkerEnv<'_>],
    first: usize,
    job: Job,
    c: &mut Chunk,
) -> Result<(), EnvError> {
    let d = c.out.obs.len() / envs.len().max(1);
    match job {
        Job::Rest => {}
        Job::Reset => {
            for (k, env) in envs.iter_mut().enumerate() {
                env.reset(&mut c.out.obs[k * d..(k + 1) * d]);
                c.out.final_obs[k * d..(k + 1) * d].copy_from_slice(&c.out.obs[k * d..(k + 1) * d]);
                c.out.reward[k] = 0.0;
                c.out.outcome[k] = Outcome::Running;
                c.out.episode_steps[k] = 0;
            }
        }
        Job::Step => {
            let a = c.actions.len() / envs.len().max(1);
            // Check every action first, so that an error leaves every env untouched.
            for (k, row) in c.actions.chunks_exact(a).enumerate() {
                if let Some((index, &value)) = row.iter().enumerate().find(|(_, x)| !x.is_finite())
                {
                    return Err(EnvError::NonFiniteAction {
                        env: first + k,
                        index,
                        value,
                    });
                }
            }
            for (k, env) in envs.iter_mut().enumerate() {
                let fin = &mut c.out.final_obs[k * d..(k + 1) * d];
                let s = env.step(&c.actions[k * a..(k + 1) * a], fin, first + k)?;
                c.out.reward[k] = s.reward;
                c.out.outcome[k] = s.outcome;
                let obs = &mut c.out.obs[k * d..(k + 1) * d];
                if s.outcome.done() {
                    c.out.episode_return[k] = env.episode_return();
                    c.out.episode_length[k] = env.episode_steps();
                    env.reset(obs);
                } else {
                    obs.copy_from_slice(fin);
                }
                c.out.episode_steps[k] = env.episode_steps();
            }
        }
        Job::GetState => {
            c.states.clear();
            c.states.extend(envs.iter().map(|e| e.state()));
        }
        Job::Episodes(job) => run_share(envs, first, &job, &mut c.scores)?,
        Job::Restore(states) => {
            for (k, (env, s)) in envs.iter_mut().zip(&states).enumerate() {
                env.restore(s)?;
                env.observe(&mut c.out.obs[k * d..(k + 1) * d]);
                c.out.final_obs[k * d..(k + 1) * d].copy_from_slice(&c.out.obs[k * d..(k + 1) * d]);
                c.out.outcome[k] = Outcome::Running;
                c.out.episode_steps[k] = env.episode_steps();
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvSpec, Outcome, BUILTIN_MODEL_XML};
    use crate::mujoco::Model;
    use crate::test_util::builtin_model;

    /// K shares of N envs tile 0..N in order, none empty when K ≤ N, sizes within one.
    #[test]
    fn shares_tile_the_envs() {
        for n in 1..=9 {
            for k in 1..=n {
                let shares: Vec<Share> = (0..k).map(|r| Share::of(r, k, n)).collect();
                let mut next = 0;
                for s in &shares {
                    assert_eq!((s.first, s.total), (next, n));
                    assert!(s.len == n / k || s.len == n / k + 1, "n {n} k {k}: {s:?}");
                    next += s.len;
                }
                assert_eq!(next, n);
            }
        }
        assert_eq!(Share::all(5), Share::of(0, 1, 5));
    }

    #[test]
    fn absurd_gear_diverges_and_the_pool_carries_on() {
        let xml = BUILTIN_MODEL_XML.replace("gear=\"100\"", "gear=\"1e30\"");
        let m = Model::from_xml_str(&xml, "absurd-gear.xml").unwrap();
        let spec = EnvSpec::default();
        std::thread::scope(|s| {
            let mut pool = EnvPool::new(s, &m, &spec, 3, 2, 9).unwrap();
            let mut actions = vec![0.0; 3 * 6];
            // Env 1 pushes with full force; envs 0 and 2 stay passive and healthy for a while.
            actions[6..12].fill(1.0);
            let b = pool.step(&actions).unwrap();
            assert_eq!(b.outcome[1], Outcome::Diverged);
            assert_eq!(b.outcome[0], Outcome::Running);
            assert_eq!(b.outcome[2], Outcome::Running);
            assert!(b.obs.iter().all(|x| x.is_finite()));
            for _ in 0..5 {
                pool.step(&[0.0; 18]).unwrap();
            }
            assert_eq!(pool.counters().diverged, 1);
            assert_eq!(pool.counters().steps, 18);
        });
    }

    fn rollout(threads: usize, envs: usize, steps: usize) -> (Vec<f64>, Vec<f64>, Vec<Outcome>) {
        rollout_resting(threads, envs, steps, usize::MAX)
    }

    /// [`rollout`], with [`EnvPool::rest`] after every `rest_every`-th step (checked to leave the
    /// batch as it was).
    fn rollout_resting(
        threads: usize,
        envs: usize,
        steps: usize,
        rest_every: usize,
    ) -> (Vec<f64>, Vec<f64>, Vec<Outcome>) {
        let m = builtin_model();
        let spec = EnvSpec {
            max_episode_steps: 40,
            ..EnvSpec::default()
        };
        std::thread::scope(|s| {
            let mut pool = EnvPool::new(s, &m, &spec, envs, threads, 11).unwrap();
            let mut rng = crate::rng::Rng::new(11, crate::rng::Stream::Action, 0);
            let (mut obs, mut rew, mut out) = (pool.batch().obs.clone(), vec![], vec![]);
            for t in 1..=steps {
                let a: Vec<f64> = (0..envs * 6).map(|_| rng.uniform_in(-1.5, 1.5)).collect();
                let b = pool.step(&a).unwrap().clone();
                if t % rest_every == 0 {
                    let before = (b.obs.clone(), b.final_obs.clone(), b.reward.clone());
                    pool.rest().unwrap();
                    let after = pool.batch();
                    assert_eq!(
                        before,
                        (
                            after.obs.clone(),
                            after.final_obs.clone(),
                            after.reward.clone()
                        )
                    );
                }
                obs.extend_from_slice(&b.obs);
                obs.extend_from_slice(&b.final_obs);
                rew.extend_from_slice(&b.reward);
                out.extend_from_slice(&b.outcome);
            }
            (obs, rew, out)
        })
    }

    #[test]
    fn same_seed_gives_identical_batches_for_1_2_and_4_threads() {
        let one = rollout(1, 5, 120);
        assert!(
            one.2.iter().any(|o| o.done()),
            "episodes should end within the test"
        );
        for t in [2, 4] {
            let other = rollout(t, 5, 120);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one.0), bits(&other.0), "{t} threads: observations");
            assert_eq!(bits(&one.1), bits(&other.1), "{t} threads: rewards");
            assert_eq!(one.2, other.2, "{t} threads: outcomes");
        }
    }

    /// Resting the workers between steps (as training does before each update) changes no bit.
    #[test]
    fn resting_the_workers_changes_nothing() {
        let plain = rollout(1, 5, 60);
        let resting = rollout_resting(2, 5, 60, 7);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&plain.0), bits(&resting.0));
        assert_eq!(bits(&plain.1), bits(&resting.1));
        assert_eq!(plain.2, resting.2);
    }

    #[test]
    fn pool_state_round_trip_continues_bit_for_bit() {
        let m = builtin_model();
        let spec = EnvSpec::default();
        std::thread::scope(|s| {
            let mut a = EnvPool::new(s, &m, &spec, 3, 2, 12).unwrap();
            let act: Vec<f64> = (0..18).map(|i| ((i * 7 % 11) as f64 / 5.5) - 1.0).collect();
            for _ in 0..10 {
                a.step(&act).unwrap();
            }
            let states = a.states().unwrap();
            let mut b = EnvPool::new(s, &m, &spec, 3, 1, 99).unwrap();
            b.restore(&states).unwrap();
            assert_eq!(a.batch().obs, b.batch().obs);
            for _ in 0..30 {
                let ra = a.step(&act).unwrap().clone();
                let rb = b.step(&act).unwrap().clone();
                assert_eq!(ra.obs, rb.obs);
                assert_eq!(ra.reward, rb.reward);
            }
        });
    }
}
