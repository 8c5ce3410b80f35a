//! A stage of a sweep: every training of its trials to one budget, shared among the ranks and
//! the `--jobs`, ended alike on every rank, and the trials' scores.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{Interrupted, Quiet};
use crate::sweep::jobs::{self, JobResult};
use crate::sweep::objective;
use crate::sweep::record::Score;
use crate::sweep::setup::Sweep;
use crate::sweep::space::{Params, SchedulerKind};
use crate::team::Team;

/// How a sweep's trainings run: the sweep, the ranks that share them, the flag Ctrl-C sets,
/// and the exit code the command gives an error (to end a stage alike on every rank).
pub(crate) struct Trainings<'a> {
    pub(crate) sweep: &'a Sweep,
    pub(crate) team: &'a Team,
    pub(crate) stop: &'a AtomicBool,
    pub(crate) exit_code: fn(&anyhow::Error) -> u8,
}

impl Trainings<'_> {
    /// Trains every `(trial, params, seed)` of a stage to `budget` env steps (those already there
    /// are only read) and returns each trial's score, in the order the trials first appear.
    pub(crate) fn stage(
        &self,
        units: &[(usize, &Params, u64)],
        budget: u64,
    ) -> anyhow::Result<Vec<Score>> {
        let (sw, team) = (self.sweep, self.team);
        // Plan every training first (each rank plans all: the checks are the same everywhere).
        let mut stops = Vec::new();
        let mut todo = Vec::new();
        for (n, &(i, params, seed)) in units.iter().enumerate() {
            let (mut plan, model) = sw.unit_plan(i, params, seed)?;
            let until = plan.config.algo.learner().step_budget(budget, plan.batch);
            plan.step_budget = until;
            stops.push(until);
            if n % team.size() != team.rank() {
                continue;
            }
            let changes = (sw.space.settings.scheduler == SchedulerKind::Pbt).then_some(params);
            if let Some(job) = jobs::job(sw, i, seed, plan, model, changes)? {
                todo.push(job);
            }
        }
        let results = jobs::run_jobs(todo, sw.jobs, self.stop, team.size() > 1);
        self.settle(results)?;
        // Every training of the stage has ended on every rank: read the objectives.
        let mut scores: Vec<(usize, Score)> = Vec::new();
        for (&(i, _, seed), &until) in units.iter().zip(&stops) {
            let y = objective::read(&sw.unit_dir(i, seed), &sw.space.settings.objective, until)?;
            match scores.last_mut() {
                Some((t, sc)) if *t == i => sc.seeds.push(y),
                _ => scores.push((
                    i,
                    Score {
                        steps: budget,
                        objective: f64::NAN,
                        seeds: vec![y],
                    },
                )),
            }
        }
        Ok(scores
            .into_iter()
            .map(|(_, mut s)| {
                s.objective = s.seeds.iter().sum::<f64>() / s.seeds.len() as f64;
                s
            })
            .collect())
    }

    /// Ends the stage on every rank alike: all go on only if every training of every rank
    /// finished; a stop anywhere stops the sweep (resumable), a failure fails it.
    fn settle(&self, results: Vec<JobResult>) -> anyhow::Result<()> {
        let (sw, team) = (self.sweep, self.team);
        let stopped = self.stop.load(Ordering::SeqCst);
        let mut code = 0u8;
        let mut first = None;
        for (_, _, r) in results {
            if let Err(e) = r {
                let c = (self.exit_code)(&e);
                if code == 0 || (code == 130 && c != 130) {
                    code = c;
                    first = Some(e);
                }
            }
        }
        if code == 0 && stopped {
            code = 130;
        }
        let all = team.all_gather(&[code]);
        let worst = all
            .iter()
            .filter_map(|v| v.first().copied())
            .fold(0u8, |w, c| {
                if w == 0 || (w == 130 && c != 130) {
                    c
                } else {
                    w
                }
            });
        let resume = format!(
            "run the same command again to resume the sweep in {}",
            sw.dir.display()
        );
        match (worst, first) {
            (0, _) => Ok(()),
            (130, _) => Err(Interrupted(resume).into()),
            (_, Some(e)) if code == worst && team.size() == 1 => Err(e),
            (c, _) => {
                if team.is_root() {
                    crate::say::print_error(format_args!(
                        "a training of the sweep failed (above); fix it and {resume}"
                    ));
                }
                Err(Quiet(c).into())
            }
        }
    }
}
