//! `walker train`: the training loop — collect and update, check, report, checkpoint.
//!
//! A learner collects in one of two ways ([`Collect`]): a fixed `[T, N]` rollout of the
//! stochastic policy ([`RolloutStep`]), or whole episodes of test policies (a policy search,
//! `algo = "fd"`, [`episode_step::step`]). Each way is one step function beside the trait it
//! drives; everything after the step is the same for both.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;

use crate::algo::episode_step;
use crate::algo::evaluation::{self, EvalPlan};
use crate::algo::rollout_step::{Learning, RolloutPlan, RolloutStep};
use crate::algo::{Collect, Iteration};
use crate::checkpoint::{Standby, TensorBag, Walk};
use crate::config::Plan;
use crate::env::{EnvPool, EnvState, Share};
use crate::error::{Interrupted, Unanimous};
use crate::metrics::{Evaluation, MetricsRow, MetricsWriter};
use crate::mujoco::Model;
use crate::state::TrainState;
use crate::team::Team;
use crate::tensorboard::EventWriter;

/// Hears about each finished update (the CLI's progress bar; tests collect rows).
pub(crate) trait Reporter {
    fn update(&mut self, row: &MetricsRow, plan: &Plan);
    /// A line the user should read (a learner's failure), already rate-limited.
    fn warn(&mut self, message: &str);
}

/// A reporter that does nothing.
pub(crate) struct Silent;
impl Reporter for Silent {
    fn update(&mut self, _: &MetricsRow, _: &Plan) {}
    fn warn(&mut self, _: &str) {}
}

/// Passes on a learner's warnings at a readable rate: every one of the first
/// [`Warnings::FIRST`], then one in [`Warnings::EVERY`], each with its update number.
#[derive(Default)]
struct Warnings {
    seen: u64,
}

impl Warnings {
    const FIRST: u64 = 3;
    const EVERY: u64 = 10;

    fn pass(&mut self, update: u64, message: &str, reporter: &mut dyn Reporter) {
        self.seen += 1;
        let n = self.seen;
        if n <= Self::FIRST || n.is_multiple_of(Self::EVERY) {
            let more = if n == Self::FIRST {
                format!(" (further warnings: one in {})", Self::EVERY)
            } else {
                String::new()
            };
            reporter.warn(&format!("warning: update {update}: {message}{more}"));
        }
    }
}

/// How a training run ended.
#[derive(Clone, Debug)]
pub(crate) struct TrainSummary {
    pub final_checkpoint: PathBuf,
    pub rows: Vec<MetricsRow>,
    /// The learner's end-of-run summary, if it has one (NAC: failed solves).
    pub learner_summary: Option<String>,
    /// The best evaluation return, which picked `best.safetensors`, when the run evaluates
    /// and has evaluated.
    pub best_eval_return: Option<f64>,
}

/// Paths inside a run directory.
pub(crate) fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Trains according to `plan`, from scratch or from a checkpoint's state. `stop` is polled
/// between updates: when set, a checkpoint is written and `Interrupted` returned.
/// `model` is the one `plan.env` names, loaded once by the caller. `team` is the processes
/// that share the run's envs ([`crate::team`]); its rank 0 alone writes the run directory.
///
/// With a `standby` (given on every rank or on none: it costs every rank an exchange per
/// update), the writing rank keeps the checkpoint of the last completed update in it, as
/// `interrupted.safetensors`, for a signal handler to write at once: a launcher's SIGKILL may
/// come before the update in progress ends (`docs/mpi.md` §3). The run's metrics rows take
/// its lock, and it is cleared however the run ends.
pub(crate) fn run(
    plan: &Plan,
    model: &Model,
    resume: Option<&TensorBag>,
    reporter: &mut dyn Reporter,
    stop: &AtomicBool,
    team: &Team,
    standby: Option<&Standby>,
) -> anyhow::Result<TrainSummary> {
    // A resumed state is checked whole before anything is written; every rank goes on only
    // if every rank's state loaded and rank 0 could set up the run directory.
    let loaded = team.agree(start(plan, resume, team.is_root(), reporter), |_| 0)?;
    let standby_path = checkpoint_dir(&plan.run_dir).join(INTERRUPTED);
    let _disarm = standby.map(|s| Disarm(s, &standby_path));
    std::thread::scope(|scope| -> anyhow::Result<TrainSummary> {
        let (seed, envs) = (plan.config.run.seed, plan.config.run.envs);
        let share = Share::of(team.rank(), team.size(), envs);
        let mut pool = EnvPool::of_share(scope, model, &plan.env, share, plan.threads, seed)?;
        let mut st = match loaded {
            Some((st, envs)) => {
                pool.restore(&envs[share.range()])?;
                st
            }
            None => TrainState::new(plan, pool.obs_dim(), pool.act_dim()),
        };
        let mut out = Outputs::open(plan, &st, resume.is_some(), team.is_root(), standby)?;
        let mut rollouts = RolloutStep::default();
        let (wall_base, started) = (st.counters.wall_seconds, Instant::now());
        if let Some(standby) = standby {
            keep(&mut st, &mut pool, plan, team, &out.ckpt_dir, standby)?;
        }
        while st.counters.env_steps < plan.step_budget {
            // The one exchange of every update: the ranks stop together and still agree.
            let update = st.counters.update;
            if team.after_update(stop.load(Ordering::Relaxed), &st.agent.params, update)? {
                return Err(out.interrupted(&mut st, &mut pool, plan, team));
            }
            let it = step(&mut st, &mut pool, &mut rollouts, plan, team)?;
            diverging(&it, envs, update + 1, out.last_saved.as_deref())?;
            finite(&st, update + 1, out.last_saved.as_deref())?;
            let wall = wall_base + started.elapsed().as_secs_f64();
            st.record(&it, plan.config.run.return_window, wall);
            let eval = evaluation_due(&st, model, plan, team)?;
            let row = out.report(&st, &it, eval, plan, reporter)?;
            let best = out.best(&mut st, &row, plan);
            // Kept before the update's own checkpoints are written, which may take long.
            if let Some(standby) = standby {
                keep(&mut st, &mut pool, plan, team, &out.ckpt_dir, standby)?;
            }
            out.checkpoint(&mut st, &mut pool, best, plan, team)?;
        }
        // Past the last update a signal only stops the run: nothing older is written.
        if let Some(standby) = standby {
            standby.clear(&standby_path);
        }
        let final_checkpoint = save(&mut st, &mut pool, plan, &out.ckpt_dir, "final", team)?;
        let best_eval = st.counters.best_eval_return;
        Ok(TrainSummary {
            final_checkpoint,
            rows: out.rows,
            learner_summary: st.learner.summary(),
            best_eval_return: (plan.config.run.eval_every > 0 && best_eval.is_finite())
                .then_some(best_eval),
        })
    })
}

/// A resumed run's state and its envs', loaded from the checkpoint and checked whole.
type Loaded = (TrainState, Vec<EnvState>);

/// Loads `resume`'s state, if any, and on the rank that `writes` creates (or reopens) the run
/// directory.
fn start(
    plan: &Plan,
    resume: Option<&TensorBag>,
    writes: bool,
    reporter: &mut dyn Reporter,
) -> anyhow::Result<Option<Loaded>> {
    let loaded = resume
        .map(|bag| TrainState::load(bag, plan, plan.obs_dim, plan.act_dim))
        .transpose()?;
    if writes {
        set_up(plan, resume.is_some(), reporter)?;
    }
    Ok(loaded)
}

/// One collect-and-update step of the run's learner, in the way it collects.
fn step(
    st: &mut TrainState,
    pool: &mut EnvPool<'_>,
    rollouts: &mut RolloutStep,
    plan: &Plan,
    team: &Team,
) -> anyhow::Result<Iteration> {
    let normalize_obs = plan.config.policy.normalize_obs;
    Ok(match st.learner.collect() {
        Collect::Rollouts(learner) => {
            let how = RolloutPlan {
                steps_per_env: plan.steps_per_env,
                normalize_obs,
                normalize_reward: plan.normalize_reward,
                shards: plan.config.run.shards,
            };
            let x = Learning {
                agent: &mut st.agent,
                obs_norm: &mut st.obs_norm,
                reward_scaler: &mut st.reward_scaler,
                collector: &mut st.collector,
            };
            let progress = st.counters.update as f64 / plan.updates as f64;
            rollouts.run(learner, x, pool, team, &how, progress)?
        }
        Collect::Episodes(learner) => {
            let (agent, norm) = (&mut st.agent, &mut st.obs_norm);
            let env_steps = st.counters.env_steps;
            episode_step::step(learner, agent, norm, normalize_obs, pool, team, env_steps)?
        }
    })
}

/// The evaluation of the policy the update just recorded left, when `[run] eval_every` makes
/// one due (after every `eval_every`-th update; [`crate::algo::evaluation`]). Every rank runs
/// its share and all get the same result.
fn evaluation_due(
    st: &TrainState,
    model: &Model,
    plan: &Plan,
    team: &Team,
) -> anyhow::Result<Option<Evaluation>> {
    let run = &plan.config.run;
    if run.eval_every == 0 || !st.counters.update.is_multiple_of(run.eval_every) {
        return Ok(None);
    }
    let how = EvalPlan {
        model,
        spec: &plan.env,
        run_seed: run.seed,
        episodes: run.eval_episodes,
        envs: run.eval_envs(),
        threads: plan.threads,
    };
    Ok(Some(evaluation::evaluate(
        &st.agent,
        &st.obs_norm,
        &how,
        team,
    )?))
}

/// Where a run writes as it goes (rank 0 only: the others keep no files), and what it has
/// written: the rows, the last checkpoint, the warnings passed on.
struct Outputs<'s> {
    writers: Option<(MetricsWriter, EventWriter)>,
    /// Whose lock a metrics row takes ([`run`]).
    standby: Option<&'s Standby>,
    ckpt_dir: PathBuf,
    rows: Vec<MetricsRow>,
    last_saved: Option<PathBuf>,
    warnings: Warnings,
}

impl<'s> Outputs<'s> {
    /// Opens the run's metrics and TensorBoard files on the rank that `writes`; a resumed run
    /// keeps the rows up to its checkpoint's update.
    fn open(
        plan: &Plan,
        st: &TrainState,
        resumed: bool,
        writes: bool,
        standby: Option<&'s Standby>,
    ) -> anyhow::Result<Outputs<'s>> {
        let run_dir = &plan.run_dir;
        let columns = st.learner.columns();
        let evaluates = plan.config.run.eval_every > 0;
        let writers = if writes {
            let keep = resumed.then_some(st.counters.update);
            let name = &plan.config.run.name;
            let metrics = MetricsWriter::open(run_dir, name, (columns, evaluates), keep)
                .with_context(|| format!("cannot write metrics in {}", run_dir.display()))?;
            let resumed_at = resumed.then_some(st.counters.env_steps);
            let events = EventWriter::create(run_dir, columns, resumed_at).with_context(|| {
                format!("cannot write a TensorBoard file in {}", run_dir.display())
            })?;
            Some((metrics, events))
        } else {
            None
        };
        Ok(Outputs {
            writers,
            standby,
            ckpt_dir: checkpoint_dir(run_dir),
            rows: Vec::new(),
            last_saved: None,
            warnings: Warnings::default(),
        })
    }

    /// The row of the update just recorded, with the evaluation after it if one ran: written,
    /// shown and kept.
    fn report(
        &mut self,
        st: &TrainState,
        it: &Iteration,
        eval: Option<Evaluation>,
        plan: &Plan,
        reporter: &mut dyn Reporter,
    ) -> anyhow::Result<MetricsRow> {
        if let Some(w) = &it.update.warning {
            self.warnings.pass(st.counters.update, w, reporter);
        }
        let (sim, comm, learn) = (it.sim_seconds, it.comm_seconds, it.learn_seconds);
        let mut row = st.metrics_row(&it.update, it.steps as usize, sim, comm, learn);
        row.eval = eval;
        let done = st.counters.env_steps >= plan.step_budget;
        if let Some((metrics, events)) = &mut self.writers {
            let _hold = self.standby.map(Standby::hold);
            metrics.push(&row, done)?;
            events.push(&row)?;
        }
        reporter.update(&row, plan);
        self.rows.push(row.clone());
        Ok(row)
    }

    /// Whether this update's policy is the run's best so far, recorded if so: by the
    /// evaluation's mean return when the run evaluates (`[run] eval_every`), else by the recent
    /// return over a full window. The training return's best is kept either way (a
    /// checkpoint's `best_return`).
    fn best(&self, st: &mut TrainState, row: &MetricsRow, plan: &Plan) -> bool {
        let run = &plan.config.run;
        let c = &mut st.counters;
        let best_recent = row.return_mean > c.best_return && st.recent.len() == run.return_window;
        if best_recent {
            c.best_return = row.return_mean;
        }
        match row.eval {
            _ if run.eval_every == 0 => best_recent,
            Some(e) if e.return_mean > c.best_eval_return => {
                c.best_eval_return = e.return_mean;
                true
            }
            _ => false,
        }
    }

    /// `best` when [`Outputs::best`] said so; `step-<steps>` every `[run] checkpoint_every`
    /// updates but the last.
    fn checkpoint(
        &mut self,
        st: &mut TrainState,
        pool: &mut EnvPool<'_>,
        best: bool,
        plan: &Plan,
        team: &Team,
    ) -> anyhow::Result<()> {
        let run = &plan.config.run;
        if best {
            self.last_saved = Some(save(st, pool, plan, &self.ckpt_dir, "best", team)?);
        }
        let every = run.checkpoint_every;
        let done = st.counters.env_steps >= plan.step_budget;
        if every > 0 && st.counters.update.is_multiple_of(every) && !done {
            let name = format!("step-{:012}", st.counters.env_steps);
            self.last_saved = Some(save(st, pool, plan, &self.ckpt_dir, &name, team)?);
        }
        Ok(())
    }

    /// Ctrl-C reached the ranks: `interrupted.safetensors`, the curve drawn, and the error
    /// that says how to go on.
    fn interrupted(
        &self,
        st: &mut TrainState,
        pool: &mut EnvPool<'_>,
        plan: &Plan,
        team: &Team,
    ) -> anyhow::Error {
        let path = match save(st, pool, plan, &self.ckpt_dir, "interrupted", team) {
            Ok(path) => path,
            Err(e) => return e,
        };
        if let Some((metrics, _)) = &self.writers {
            metrics.plot().ok();
        }
        // No rank ends before rank 0 has written: a launcher ends the whole job when any rank
        // exits with an error.
        team.wait_for_all();
        Interrupted(format!(
            "checkpoint written to {}; continue with `walker train --resume {}`",
            path.display(),
            path.display()
        ))
        .into()
    }
}

/// Stops a run whose update made a policy parameter non-finite.
fn finite(st: &TrainState, update: u64, saved: Option<&Path>) -> anyhow::Result<()> {
    match st.agent.params.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Unanimous(format!(
            "update {update} made policy parameter {i} {}: learning diverged (a learning rate \
             or step size too large for this task?); {}",
            st.agent.params[i],
            kept(saved)
        ))
        .into()),
    }
}

/// Stops a run in which most episodes of an iteration ended because the simulation diverged:
/// the model, not the policy, is the problem, and training on would only produce nonsense.
/// Checked before anything of the iteration is saved.
fn diverging(it: &Iteration, envs: usize, update: u64, saved: Option<&Path>) -> anyhow::Result<()> {
    let ended = it.episodes.len() as u64;
    if it.diverged >= envs as u64 && 2 * it.diverged > ended {
        return Err(Unanimous(format!(
            "the simulation diverged in {} of the {ended} episodes that ended in update {update}: \
             the model's actuator gears or timestep are likely too large for MuJoCo to integrate \
             (the built-in walker's gears are 100 with a 0.002 s timestep); {}",
            it.diverged,
            kept(saved)
        ))
        .into());
    }
    Ok(())
}

/// What a failed run leaves to resume from.
fn kept(saved: Option<&Path>) -> String {
    match saved {
        Some(p) => format!("stopped; the last good checkpoint is {}", p.display()),
        None => "stopped before any checkpoint was written".into(),
    }
}

/// Creates (or, resuming, reopens) the run directory and writes its `config.toml`, removing
/// what killed writes left behind.
fn set_up(plan: &Plan, resumed: bool, reporter: &mut dyn Reporter) -> anyhow::Result<()> {
    let run_dir = &plan.run_dir;
    let ckpt_dir = checkpoint_dir(run_dir);
    if !resumed {
        crate::run_dir::create(run_dir)?;
    }
    for dir in [run_dir, &ckpt_dir] {
        for stale in crate::checkpoint::remove_stale_temps(dir) {
            reporter.warn(&format!(
                "removed {}, left by a write that was killed",
                stale.display()
            ));
        }
    }
    std::fs::create_dir_all(&ckpt_dir)
        .with_context(|| format!("cannot create directory {}", ckpt_dir.display()))?;
    let config = run_dir.join("config.toml");
    crate::checkpoint::write_atomic(&config, plan.config.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", config.display()))
}

/// Writes a checkpoint of the whole state as `<dir>/<name>.safetensors`: every rank sends its
/// envs, rank 0 writes. A failure here is the run's (disk full, a non-finite number), not the
/// user's input. It takes no lock of a `standby`: an atomic write of another file cannot
/// tear the standby's, and one cut short by the process's end leaves only a temporary file,
/// which the resumed run removes; holding the lock through its fsync could make the signal's
/// write miss its deadline.
fn save(
    st: &mut TrainState,
    pool: &mut EnvPool<'_>,
    plan: &Plan,
    dir: &Path,
    name: &str,
    team: &Team,
) -> anyhow::Result<PathBuf> {
    let path = dir.join(format!("{name}.safetensors"));
    if let Some(mut bag) = whole_state(st, pool, plan, team, &path)? {
        bag.save(&path)
            .map_err(|e| cannot_write(&path, &e.reason))?;
    }
    Ok(path)
}

/// The whole state as a checkpoint's tensors, on rank 0 (`None` on the others): every rank
/// sends its envs. `path` names the checkpoint in errors.
fn whole_state(
    st: &mut TrainState,
    pool: &mut EnvPool<'_>,
    plan: &Plan,
    team: &Team,
    path: &Path,
) -> anyhow::Result<Option<TensorBag>> {
    let rngs = &mut st.collector.action_rngs;
    let mut envs = crate::env::gather_envs(team, pool.share(), pool.states()?, rngs);
    if !team.is_root() {
        return Ok(None);
    }
    let mut bag = TensorBag::new();
    st.walk(&mut Walk::saving(&mut bag), plan, &mut envs)
        .map_err(|e| cannot_write(path, &e.reason))?;
    Ok(Some(bag))
}

fn cannot_write(path: &Path, reason: &str) -> anyhow::Error {
    anyhow::anyhow!("cannot write checkpoint {}: {reason}", path.display())
}

/// Keeps the checkpoint of the state now, the last completed update, in `standby` as
/// `<dir>/interrupted.safetensors` (on rank 0; every rank sends its envs).
fn keep(
    st: &mut TrainState,
    pool: &mut EnvPool<'_>,
    plan: &Plan,
    team: &Team,
    dir: &Path,
    standby: &Standby,
) -> anyhow::Result<()> {
    let path = dir.join(INTERRUPTED);
    if let Some(mut bag) = whole_state(st, pool, plan, team, &path)? {
        standby.keep(path, bag.file_bytes());
    }
    Ok(())
}

/// The file a standby checkpoint is written to, in the run's checkpoints directory.
const INTERRUPTED: &str = "interrupted.safetensors";

/// Clears a run's standby checkpoint (the one kept for this path) however the run ends.
struct Disarm<'a>(&'a Standby, &'a Path);
impl Drop for Disarm<'_> {
    fn drop(&mut self) {
        self.0.clear(self.1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Collects warnings.
    #[derive(Default)]
    struct Lines(Vec<String>);
    impl Reporter for Lines {
        fn update(&mut self, _: &MetricsRow, _: &Plan) {}
        fn warn(&mut self, message: &str) {
            self.0.push(message.to_string());
        }
    }

    /// Of 25 warnings the first three pass, the third saying what comes next, then every
    /// tenth; each names its update.
    #[test]
    fn warnings_are_rate_limited() {
        let (mut w, mut lines) = (Warnings::default(), Lines::default());
        for update in 1..=25 {
            w.pass(update * 2, "solve failed", &mut lines);
        }
        assert_eq!(
            lines.0,
            [
                "warning: update 2: solve failed",
                "warning: update 4: solve failed",
                "warning: update 6: solve failed (further warnings: one in 10)",
                "warning: update 20: solve failed",
                "warning: update 40: solve failed",
            ]
        );
    }
}
