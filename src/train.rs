//! `walker train`: the training loop — collect, GAE, update, report, checkpoint.
//!
//! A learner collects in one of two ways ([`Collect`]): a fixed `[T, N]` rollout of the
//! stochastic policy, or whole episodes of test policies (a policy search, `algo = "fd"`).
//! Everything after the collect-and-update step is the same for both.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;

use crate::algo::rollout::Rollout;
use crate::algo::{Collect, Iteration};
use crate::checkpoint::{TensorBag, Walk};
use crate::config::Plan;
use crate::env::EnvPool;
use crate::error::Interrupted;
use crate::metrics::{MetricsRow, MetricsWriter};
use crate::mujoco::Model;
use crate::state::TrainState;
use crate::team::tree::Split;
use crate::team::{Team, Unanimous};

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
}

/// Paths inside a run directory.
pub(crate) fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Trains according to `plan`, from scratch or from a checkpoint's state. `stop` is polled
/// between updates: when set, a checkpoint is written and `Interrupted` returned.
/// `model` is the one `plan.env` names, loaded once by the caller. `team` is the processes
/// that share the run's envs ([`crate::team`]); its rank 0 alone writes the run directory.
pub(crate) fn run(
    plan: &Plan,
    model: &Model,
    resume: Option<&TensorBag>,
    reporter: &mut dyn Reporter,
    stop: &AtomicBool,
    team: &Team,
) -> anyhow::Result<TrainSummary> {
    let cfg = &plan.config;
    let seed = cfg.run.seed;
    let n = cfg.run.envs;
    let run_dir = plan.run_dir.clone();
    let ckpt_dir = checkpoint_dir(&run_dir);
    // A resumed state is checked whole before anything is written; every rank goes on only
    // if every rank's state loaded and rank 0 could set up the run directory.
    let loaded = team.agree(
        resume
            .map(|bag| TrainState::load(bag, plan, plan.obs_dim, plan.act_dim))
            .transpose()
            .map_err(anyhow::Error::from)
            .and_then(|loaded| {
                if team.is_root() {
                    set_up(plan, resume.is_some(), reporter)?;
                }
                Ok(loaded)
            }),
        |_| 0,
    )?;

    std::thread::scope(|scope| -> anyhow::Result<TrainSummary> {
        let share = team.share(n);
        let mut pool = EnvPool::of_share(scope, model, &plan.env, share, plan.threads, seed)?;
        let (od, ad) = (pool.obs_dim(), pool.act_dim());
        let mut st = match loaded {
            Some((st, envs)) => {
                pool.restore(&envs[share.range()])?;
                st
            }
            None => TrainState::new(plan, od, ad),
        };
        let columns = st.learner.columns();
        let keep = resume.map(|_| st.counters.update);
        let resumed_at = resume.map(|_| st.counters.env_steps);
        let mut writers = if team.is_root() {
            let metrics = MetricsWriter::open(&run_dir, &cfg.run.name, columns, keep)
                .with_context(|| format!("cannot write metrics in {}", run_dir.display()))?;
            let events = crate::tensorboard::EventWriter::create(&run_dir, columns, resumed_at)
                .with_context(|| {
                    format!("cannot write a TensorBoard file in {}", run_dir.display())
                })?;
            Some((metrics, events))
        } else {
            None
        };
        let mut warnings = Warnings::default();
        let mut rows = Vec::new();
        let mut rollout = Rollout::default();
        let (mut scaled, mut dones) = (Vec::new(), Vec::new());
        let wall_base = st.counters.wall_seconds;
        let started = Instant::now();
        let steps = plan.steps_per_env;
        let mut last_saved: Option<PathBuf> = None;
        while st.counters.env_steps < plan.step_budget {
            // The one exchange of every update: the ranks stop together and still agree.
            let stopping = team.after_update(
                stop.load(Ordering::Relaxed),
                &st.agent.params,
                st.counters.update,
            )?;
            if stopping {
                let path = save(&mut st, &mut pool, plan, &ckpt_dir, "interrupted", team)?;
                if let Some((metrics, _)) = &writers {
                    metrics.plot().ok();
                }
                // No rank ends before rank 0 has written: a launcher ends the whole job when
                // any rank exits with an error.
                team.wait_for_all();
                return Err(Interrupted(format!(
                    "checkpoint written to {}; continue with `walker train --resume {}`",
                    path.display(),
                    path.display()
                ))
                .into());
            }
            let it = match st.learner.collect() {
                Collect::Rollouts(learner) => {
                    // collect
                    let t0 = Instant::now();
                    st.collector.collect(
                        &mut pool,
                        &st.agent,
                        &st.obs_norm,
                        steps,
                        &mut rollout,
                    )?;
                    pool.rest()?;
                    let sim_seconds = t0.elapsed().as_secs_f64();
                    let t_comm = Instant::now();
                    team.gather_rollout(share, &mut rollout);
                    let comm_seconds = t_comm.elapsed().as_secs_f64();
                    let t1 = Instant::now();
                    let split = Split::over(team, cfg.run.shards);
                    if cfg.policy.normalize_obs {
                        st.obs_norm.update_in_parts(&rollout.raw_obs, split);
                    }

                    // update (GAE inside: each learner estimates advantages its own way)
                    let len = rollout.len();
                    scaled.resize(len, 0.0);
                    if plan.normalize_reward {
                        dones.clear();
                        dones.extend(
                            (0..len).map(|k| rollout.terminated[k] || rollout.truncated[k]),
                        );
                        st.reward_scaler.process_in_parts(
                            &rollout.rewards,
                            &dones,
                            &mut scaled,
                            split,
                        );
                    } else {
                        scaled.copy_from_slice(&rollout.rewards);
                    }
                    let progress = st.counters.update as f64 / plan.updates as f64;
                    let update = learner.update(&mut st.agent, &rollout, &scaled, progress, team);
                    // The exchanges of shared sums count as communication, not learning.
                    let sums = team.take_sum_seconds();
                    Iteration {
                        update,
                        episodes: std::mem::take(&mut rollout.episodes),
                        steps: len as u64,
                        diverged: rollout.diverged as u64,
                        sim_seconds,
                        comm_seconds: comm_seconds + sums,
                        learn_seconds: t1.elapsed().as_secs_f64() - sums,
                    }
                }
                // collect whole test episodes, update
                Collect::Episodes(learner) => crate::algo::fd::iterate(
                    learner,
                    &mut st.agent,
                    &mut st.obs_norm,
                    cfg.policy.normalize_obs,
                    &mut pool,
                    team,
                    st.counters.env_steps,
                )?,
            };
            let (update, len) = (&it.update, it.steps as usize);
            let (sim_seconds, learn_seconds) = (it.sim_seconds, it.learn_seconds);
            diverging(&it, n, st.counters.update + 1, last_saved.as_deref())?;
            if let Some(i) = st.agent.params.iter().position(|x| !x.is_finite()) {
                return Err(Unanimous(format!(
                    "update {} made policy parameter {i} {}: learning diverged (a learning rate \
                     or step size too large for this task?); {}",
                    st.counters.update + 1,
                    st.agent.params[i],
                    kept(last_saved.as_deref())
                ))
                .into());
            }

            // report
            let c = &mut st.counters;
            c.update += 1;
            c.env_steps += it.steps;
            c.episodes += it.episodes.len() as u64;
            c.diverged += it.diverged;
            c.wall_seconds = wall_base + started.elapsed().as_secs_f64();
            for &e in &it.episodes {
                st.recent.push_back(e);
                if st.recent.len() > cfg.run.return_window {
                    st.recent.pop_front();
                }
            }
            if let Some(w) = &update.warning {
                warnings.pass(st.counters.update, w, reporter);
            }
            let row = st.metrics_row(update, len, sim_seconds, it.comm_seconds, learn_seconds);
            let done = st.counters.env_steps >= plan.step_budget;
            if let Some((metrics, events)) = &mut writers {
                metrics.push(&row, done)?;
                events.push(&row)?;
            }
            reporter.update(&row, plan);
            rows.push(row.clone());

            // checkpoint
            if row.return_mean > st.counters.best_return && st.recent.len() == cfg.run.return_window
            {
                st.counters.best_return = row.return_mean;
                last_saved = Some(save(&mut st, &mut pool, plan, &ckpt_dir, "best", team)?);
            }
            let every = cfg.run.checkpoint_every;
            if every > 0 && st.counters.update.is_multiple_of(every) && !done {
                let name = format!("step-{:012}", st.counters.env_steps);
                last_saved = Some(save(&mut st, &mut pool, plan, &ckpt_dir, &name, team)?);
            }
        }
        let final_checkpoint = save(&mut st, &mut pool, plan, &ckpt_dir, "final", team)?;
        Ok(TrainSummary {
            final_checkpoint,
            rows,
            learner_summary: st.learner.summary(),
        })
    })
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
/// user's input.
fn save(
    st: &mut TrainState,
    pool: &mut EnvPool<'_>,
    plan: &Plan,
    dir: &Path,
    name: &str,
    team: &Team,
) -> anyhow::Result<PathBuf> {
    let path = dir.join(format!("{name}.safetensors"));
    let mut envs = team.gather_envs(pool.share(), pool.states()?, &mut st.collector.action_rngs);
    if !team.is_root() {
        return Ok(path);
    }
    let mut bag = TensorBag::new();
    let written = st
        .walk(&mut Walk::saving(&mut bag), plan, &mut envs)
        .and_then(|()| bag.save(&path));
    written
        .map_err(|e| anyhow::anyhow!("cannot write checkpoint {}: {}", path.display(), e.reason))?;
    Ok(path)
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
