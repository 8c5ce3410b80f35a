//! N walker envs sharing one model, stepped by T persistent worker threads that never wait for
//! each other.
//!
//! Each env sits in a slot of its own with its row of the batch: env `i` owns its random stream
//! `(seed, Env, i)` and writes only its own slot, so no result depends on which thread stepped
//! it or when, and a seed gives the same bits for any T and any split of the work.
//!
//! Work is handed out env by env. Participant `w` (the calling thread is participant 0, the
//! T − 1 spawned threads the others) has a home, envs `⌊wN/T⌋ .. ⌊(w+1)N/T⌋`, and claims them one
//! at a time from its home's counter; once its home is empty it claims what is left of the
//! others' homes. A participant that is slow (descheduled on a busy machine, or given the
//! envs whose physics costs most this step) so never holds the others up by more than the one
//! env it is stepping, and in the balanced case every env stays on the core whose cache holds
//! it. A job is done when its N envs are: the caller counts finished envs rather than waiting
//! for every worker to report, so a worker that has not even woken up costs nothing.
//!
//! Hand-offs spin briefly before they block, because waking a parked thread on a busy machine can
//! cost as much as a physics step. T is clamped to N (a worker with no home would only steal).
//! T above the number of cores is allowed and correct, just slower: the workers then share cores.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};

use crate::parallel::receive_or_hang_up;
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

/// How the pool's work was shared over its lifetime: measures of load balance that do not
/// depend on the clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolBalance {
    /// Jobs run on every env (steps, resets, ...).
    pub jobs: u64,
    /// Env jobs done by a participant outside its home (work that would have waited).
    pub stolen: u64,
    /// Jobs after which the caller, its claims done, still had to wait for an env in progress
    /// on another thread.
    pub waited: u64,
}

/// A job for every env.
#[derive(Clone)]
enum Job {
    Reset,
    Step,
    GetState,
    /// Each slot restores the state placed in it.
    Restore,
    /// Whole episodes of test policies (see [`super::episodes`]).
    Episodes(EpisodeJob),
}

enum Message {
    /// Nothing to do; wait for the next message asleep instead of spinning.
    Rest,
    /// Claim and run envs of job number `generation`.
    Work { job: Job, generation: usize },
}

/// One env and its row of the batch.
struct Slot<'m> {
    env: WalkerEnv<'m>,
    /// The env's index in the whole run.
    index: usize,
    action: Vec<f64>,
    out: Batch,
    /// The state read by [`Job::GetState`], or the one [`Job::Restore`] restores.
    state: Option<EnvState>,
    /// `(episode, score)` of the last [`Job::Episodes`].
    scores: Vec<(usize, EpisodeScore)>,
    error: Option<EnvError>,
}

impl Slot<'_> {
    fn run(&mut self, job: &Job) -> Result<(), EnvError> {
        let (env, o) = (&mut self.env, &mut self.out);
        match job {
            Job::Reset => {
                env.reset(&mut o.obs);
                o.final_obs.copy_from_slice(&o.obs);
                o.reward[0] = 0.0;
                o.outcome[0] = Outcome::Running;
                o.episode_steps[0] = 0;
            }
            Job::Step => {
                let s = env.step(&self.action, &mut o.final_obs, self.index)?;
                o.reward[0] = s.reward;
                o.outcome[0] = s.outcome;
                if s.outcome.done() {
                    o.episode_return[0] = env.episode_return();
                    o.episode_length[0] = env.episode_steps();
                    env.reset(&mut o.obs);
                } else {
                    o.obs.copy_from_slice(&o.final_obs);
                }
                o.episode_steps[0] = env.episode_steps();
            }
            Job::GetState => self.state = Some(env.state()),
            Job::Restore => {
                let s = self.state.take().expect("a state to restore in every slot");
                env.restore(&s)?;
                env.observe(&mut o.obs);
                o.final_obs.copy_from_slice(&o.obs);
                o.outcome[0] = Outcome::Running;
                o.episode_steps[0] = env.episode_steps();
            }
            Job::Episodes(job) => {
                run_share(std::slice::from_mut(env), self.index, job, &mut self.scores)?;
            }
        }
        Ok(())
    }
}

/// A participant's own envs `first .. first + len`, and how many of them its claims have taken
/// over the pool's life (`generation × len` once job `generation` is handed out).
struct Home {
    first: usize,
    len: usize,
    claimed: AtomicUsize,
}

/// What the caller and the workers share.
struct Shared<'m> {
    slots: Vec<Mutex<Slot<'m>>>,
    homes: Vec<Home>,
    /// Env jobs finished over the pool's life.
    done: AtomicUsize,
    stolen: AtomicU64,
    /// A worker panicked (its env may never finish).
    failed: AtomicBool,
}

impl<'m> Shared<'m> {
    fn lock(&self, i: usize) -> MutexGuard<'_, Slot<'m>> {
        self.slots[i].lock().expect("an env worker panicked")
    }

    /// The next unclaimed env of `home` in job `generation`, if any.
    fn claim(&self, home: usize, generation: usize) -> Option<usize> {
        let h = &self.homes[home];
        let end = (generation + 1) * h.len;
        let mut v = h.claimed.load(Ordering::Acquire);
        loop {
            // A worker that is late for its job finds it claimed: v is past its end.
            if v >= end {
                return None;
            }
            match h
                .claimed
                .compare_exchange_weak(v, v + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(h.first + v - generation * h.len),
                Err(now) => v = now,
            }
        }
    }

    /// Participant `me`'s part of job `generation`: its home's envs, then what is left of the
    /// others' (in participant order after its own).
    fn work(&self, job: &Job, generation: usize, me: usize) {
        let t = self.homes.len();
        for k in 0..t {
            while let Some(i) = self.claim((me + k) % t, generation) {
                if k > 0 {
                    self.stolen.fetch_add(1, Ordering::Relaxed);
                }
                let mut slot = self.lock(i);
                slot.error = slot.run(job).err();
                drop(slot);
                self.done.fetch_add(1, Ordering::AcqRel);
            }
        }
    }

    /// Waits until `target` env jobs are done; whether it had to wait at all.
    fn wait_done(&self, target: usize) -> bool {
        let mut polls = 0usize;
        while self.done.load(Ordering::Acquire) < target {
            assert!(
                !self.failed.load(Ordering::Relaxed),
                "env worker stopped unexpectedly"
            );
            polls += 1;
            if polls < SPIN_POLLS {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        polls > 0
    }
}

/// Polls of the finished-env count before the caller yields its core between polls.
const SPIN_POLLS: usize = 20_000;

struct Worker {
    jobs: Sender<Message>,
}

/// The env pool. Create it inside `std::thread::scope`; its workers stop when it is dropped.
pub struct EnvPool<'m> {
    shared: Arc<Shared<'m>>,
    workers: Vec<Worker>,
    /// Env jobs handed out so far.
    generation: usize,
    batch: Batch,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    counters: PoolCounters,
    waited: u64,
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
        Self::with_homes(scope, model, spec, share, n_threads, n_threads, seed)
    }

    /// [`EnvPool::of_share`] with the envs cut into `homes` (at least one per thread) homes:
    /// with more homes than threads, the threads steal the spare homes' envs (for tests).
    fn with_homes<'scope>(
        scope: &'scope Scope<'scope, '_>,
        model: &'m Model,
        spec: &EnvSpec,
        share: Share,
        n_threads: usize,
        homes: usize,
        seed: u64,
    ) -> Result<EnvPool<'m>, EnvError>
    where
        'm: 'scope,
    {
        let n_envs = share.len;
        assert!(n_envs > 0, "an env pool needs at least one env");
        let t = n_threads.clamp(1, n_envs);
        let h = homes.clamp(t, n_envs);
        let mut slots = Vec::with_capacity(n_envs);
        for index in share.range() {
            let env = WalkerEnv::new(model, spec, seed, index)?;
            let (od, ad) = (env.obs_dim(), env.act_dim());
            slots.push(Mutex::new(Slot {
                env,
                index,
                action: vec![0.0; ad],
                out: Batch::sized(1, od),
                state: None,
                scores: Vec::new(),
                error: None,
            }));
        }
        let (obs_dim, act_dim, memory_per_env) = {
            let s = slots[0].lock().expect("a fresh slot");
            (
                s.env.obs_dim(),
                s.env.act_dim(),
                s.env.data().memory_bytes(),
            )
        };
        let homes = (0..h)
            .map(|w| {
                let (first, end) = (w * n_envs / h, (w + 1) * n_envs / h);
                Home {
                    first,
                    len: end - first,
                    claimed: AtomicUsize::new(0),
                }
            })
            .collect();
        let shared = Arc::new(Shared {
            slots,
            homes,
            done: AtomicUsize::new(0),
            stolen: AtomicU64::new(0),
            failed: AtomicBool::new(false),
        });
        let mut workers = Vec::with_capacity(t - 1);
        for w in 1..t {
            let (job_tx, job_rx) = channel::<Message>();
            let shared = Arc::clone(&shared);
            scope.spawn(move || serve(&shared, w, job_rx));
            workers.push(Worker { jobs: job_tx });
        }
        let mut pool = EnvPool {
            shared,
            workers,
            generation: 0,
            batch: Batch::sized(n_envs, obs_dim),
            n: n_envs,
            obs_dim,
            act_dim,
            counters: PoolCounters::default(),
            waited: 0,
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
    /// How the work was shared so far.
    pub fn balance(&self) -> PoolBalance {
        PoolBalance {
            jobs: self.generation as u64,
            stolen: self.shared.stolen.load(Ordering::Relaxed),
            waited: self.waited,
        }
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
        self.run(Job::Reset)?;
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
        // Check every action first, so that an error leaves every env untouched.
        for (k, row) in actions.chunks_exact(a).enumerate() {
            if let Some((index, &value)) = row.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(EnvError::NonFiniteAction {
                    env: self.share.first + k,
                    index,
                    value,
                });
            }
        }
        for (i, row) in actions.chunks_exact(a).enumerate() {
            self.shared.lock(i).action.copy_from_slice(row);
        }
        self.run(Job::Step)?;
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
        for w in &self.workers {
            w.jobs
                .send(Message::Rest)
                .expect("env worker stopped unexpectedly");
        }
        Ok(())
    }

    /// Every env's state, in env order, for a checkpoint.
    pub fn states(&mut self) -> Result<Vec<EnvState>, EnvError> {
        self.run(Job::GetState)?;
        Ok((0..self.n)
            .map(|i| self.shared.lock(i).state.take().expect("a state per env"))
            .collect())
    }

    /// Restores every env from [`EnvPool::states`] (env order); `obs` becomes their observations.
    pub fn restore(&mut self, states: &[EnvState]) -> Result<&Batch, EnvError> {
        if states.len() != self.n {
            return Err(EnvError::UnsuitableModel {
                model: "checkpoint".into(),
                reason: format!("it holds {} envs, the pool has {}", states.len(), self.n),
            });
        }
        for (i, s) in states.iter().enumerate() {
            self.shared.lock(i).state = Some(s.clone());
        }
        self.run(Job::Restore)?;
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
        self.run(Job::Episodes(job))?;
        let mut scores: Vec<(usize, EpisodeScore)> = Vec::new();
        for i in 0..self.n {
            scores.append(&mut self.shared.lock(i).scores);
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

    /// Hands `job` to every worker, claims envs of it here too until none is left, waits for
    /// the envs still in progress elsewhere, and gathers every slot's row in env order. The
    /// first error in env order is returned.
    fn run(&mut self, job: Job) -> Result<(), EnvError> {
        let generation = self.generation;
        self.generation += 1;
        for w in &self.workers {
            let job = job.clone();
            w.jobs
                .send(Message::Work { job, generation })
                .expect("env worker stopped unexpectedly");
        }
        self.shared.work(&job, generation, 0);
        if self.shared.wait_done((generation + 1) * self.n) {
            self.waited += 1;
        }
        let (d, b) = (self.obs_dim, &mut self.batch);
        let mut first_error = None;
        for i in 0..self.n {
            let mut s = self.shared.lock(i);
            let o = &s.out;
            b.obs[i * d..(i + 1) * d].copy_from_slice(&o.obs);
            b.final_obs[i * d..(i + 1) * d].copy_from_slice(&o.final_obs);
            b.reward[i] = o.reward[0];
            b.outcome[i] = o.outcome[0];
            b.episode_return[i] = o.episode_return[0];
            b.episode_length[i] = o.episode_length[0];
            b.episode_steps[i] = o.episode_steps[0];
            if let Some(e) = s.error.take() {
                first_error.get_or_insert(e);
            }
        }
        first_error.map_or(Ok(()), Err)
    }
}

/// Marks the pool failed if a worker's job panics, so that the caller stops waiting for it.
struct PanicFlag<'a>(&'a AtomicBool);

impl Drop for PanicFlag<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// A worker's loop: claim envs of each job until the pool hangs up.
fn serve(shared: &Shared<'_>, me: usize, jobs: Receiver<Message>) {
    let _flag = PanicFlag(&shared.failed);
    let mut spin = true;
    loop {
        let next = if spin {
            receive_or_hang_up(&jobs)
        } else {
            jobs.recv().ok()
        };
        match next {
            None => return,
            Some(Message::Rest) => spin = false,
            Some(Message::Work { job, generation }) => {
                spin = true;
                shared.work(&job, generation, me);
            }
        }
    }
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

    type Trace = (Vec<f64>, Vec<f64>, Vec<Outcome>);

    fn rollout(threads: usize, envs: usize, steps: usize) -> Trace {
        rollout_resting(threads, threads, envs, steps, usize::MAX).0
    }

    /// [`rollout`], with [`EnvPool::rest`] after every `rest_every`-th step (checked to leave the
    /// batch as it was).
    /// `homes` envs' homes on `threads` threads; also returns how the work was shared.
    fn rollout_resting(
        threads: usize,
        homes: usize,
        envs: usize,
        steps: usize,
        rest_every: usize,
    ) -> (Trace, PoolBalance) {
        let m = builtin_model();
        let spec = EnvSpec {
            max_episode_steps: 40,
            ..EnvSpec::default()
        };
        std::thread::scope(|s| {
            let share = Share::all(envs);
            let mut pool = EnvPool::with_homes(s, &m, &spec, share, threads, homes, 11).unwrap();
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
            ((obs, rew, out), pool.balance())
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
        let resting = rollout_resting(2, 2, 5, 60, 7).0;
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&plain.0), bits(&resting.0));
        assert_eq!(bits(&plain.1), bits(&resting.1));
        assert_eq!(plain.2, resting.2);
    }

    /// Envs stepped away from their home (here one thread, or two, with five homes: the
    /// caller claims the spare homes' envs as it would a slow worker's) give the same bits, and
    /// the balance counts the jobs and the stolen envs: with one thread every env outside home
    /// 0 (four of five), each of the 1 + 60 jobs.
    #[test]
    fn stolen_envs_give_the_same_bits() {
        let plain = rollout(1, 5, 60);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for threads in [1, 2] {
            let (stolen, balance) = rollout_resting(threads, 5, 5, 60, 9);
            assert_eq!(bits(&plain.0), bits(&stolen.0), "{threads} threads");
            assert_eq!(bits(&plain.1), bits(&stolen.1), "{threads} threads");
            assert_eq!(plain.2, stolen.2, "{threads} threads");
            assert_eq!(balance.jobs, 61);
            if threads == 1 {
                assert_eq!((balance.stolen, balance.waited), (4 * 61, 0));
            } else {
                assert!(balance.stolen >= 3 * 61, "{balance:?}");
            }
        }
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
