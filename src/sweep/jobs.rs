//! The trainings of a sweep's trials: the one a trial's seed needs to reach a budget (none, a
//! resume or a fresh run), and running them side by side.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use anyhow::Context;

use crate::checkpoint::TensorBag;
use crate::config::{self, Flag, Overrides, Plan, RunHome};
use crate::error::{Interrupted, UsageError};
use crate::metrics::MetricsRow;
use crate::mujoco::Model;
use crate::sweep::setup::Sweep;
use crate::sweep::space::Params;
use crate::team::Team;
use crate::train::Reporter;

/// One training to do: trial `trial`'s seed `seed` to `stop` env steps.
pub(crate) struct Job {
    trial: usize,
    seed: u64,
    plan: Plan,
    model: Model,
    resume: Option<TensorBag>,
}

/// The training that brings trial `i`'s seed to `plan.step_budget`: none if a checkpoint is
/// there already, a resume from its latest checkpoint, or a fresh run. Under PBT the resume
/// sets the member's current values (`changes`), run directory and name, as `walker train
/// --resume --set` does: its latest checkpoint may be a copy of another member's.
pub(crate) fn job(
    sw: &Sweep,
    i: usize,
    seed: u64,
    plan: Plan,
    model: Model,
    changes: Option<&Params>,
) -> anyhow::Result<Option<Job>> {
    let dir = plan.run_dir.clone();
    let until = plan.step_budget;
    match latest(&dir)? {
        Some((steps, _)) if steps >= until => Ok(None),
        Some((_, ckpt)) => {
            let bag = TensorBag::load(&ckpt)?;
            let mut o = Overrides {
                threads: sw.threads,
                ..Overrides::default()
            };
            let mut flags = Vec::new();
            if let Some(params) = changes {
                o.out = dir.parent().map(Path::to_path_buf);
                o.name = dir.file_name().map(|n| n.to_string_lossy().into_owned());
                let origin = format!("trial {i} of space {}", sw.space_name);
                flags = params
                    .iter()
                    .map(|(k, v)| Flag::value(k, v, &origin))
                    .collect();
            }
            let home = RunHome::Existing(dir);
            let (mut plan, model) = config::resumed_with(&bag, &o, &flags, home)?;
            plan.step_budget = until;
            Ok(Some(Job {
                trial: i,
                seed,
                plan,
                model,
                resume: Some(bag),
            }))
        }
        None => {
            if dir.exists() {
                // A training killed before its first checkpoint: start it again. One killed
                // while writing its marker left the directory with only that write's
                // temporary file.
                crate::checkpoint::remove_stale_temps(&dir);
                let empty = std::fs::read_dir(&dir).is_ok_and(|mut d| d.next().is_none());
                if !empty && !dir.join(crate::run_dir::MARKER).is_file() {
                    return Err(UsageError(format!(
                        "{} is in the way of trial {i} and is not a run walker made; move it away",
                        dir.display()
                    ))
                    .into());
                }
                std::fs::remove_dir_all(&dir)
                    .with_context(|| format!("cannot remove {}", dir.display()))?;
            }
            Ok(Some(Job {
                trial: i,
                seed,
                plan,
                model,
                resume: None,
            }))
        }
    }
}

/// The checkpoint of `run_dir` with the most env steps (periodic, interrupted or final), and
/// its env steps.
pub(crate) fn latest(run_dir: &Path) -> anyhow::Result<Option<(u64, PathBuf)>> {
    let most = crate::checkpoint::MostSteps { with_final: true };
    crate::checkpoint::newest(&crate::train::checkpoint_dir(run_dir), most)
}

/// A training's warnings with its trial and seed; no bar (several would fight).
struct Lines(String);
impl Reporter for Lines {
    fn update(&mut self, _: &MetricsRow, _: &Plan) {}
    fn warn(&mut self, message: &str) {
        errln!("{}: {message}", self.0);
    }
}

pub(crate) type JobResult = (usize, u64, anyhow::Result<()>);

/// `jobs` trainings at a time, each on its own thread with its share of the cores; a Ctrl-C
/// stops the running ones and starts no other. A failure is said here when `say` (under MPI,
/// where only this rank knows it), else by the command's error.
pub(crate) fn run_jobs(
    todo: Vec<Job>,
    jobs: usize,
    stop: &AtomicBool,
    say: bool,
) -> Vec<JobResult> {
    let queue = Mutex::new(VecDeque::from(todo));
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| loop {
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let Some(job) = queue.lock().expect("queue lock").pop_front() else {
                    break;
                };
                let who = format!("trial {} seed {}", job.trial, job.seed);
                errln!(
                    "{who}: training to {} steps in {}",
                    job.plan.step_budget,
                    job.plan.run_dir.display()
                );
                let r = crate::train::run(
                    &job.plan,
                    &job.model,
                    job.resume.as_ref(),
                    &mut Lines(who.clone()),
                    stop,
                    &Team::solo(),
                    None,
                )
                .map(|_| ());
                if let (true, Err(e)) = (say, &r) {
                    if e.downcast_ref::<Interrupted>().is_none() {
                        errln!("{who}: failed: {e:#}");
                    }
                }
                results
                    .lock()
                    .expect("results lock")
                    .push((job.trial, job.seed, r));
            });
        }
    });
    let mut results = results.into_inner().expect("results lock");
    results.sort_by_key(|r| (r.0, r.1));
    results
}
