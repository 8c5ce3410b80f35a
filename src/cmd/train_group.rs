//! `walker train --seeds`: one config, many seeds, each an ordinary run in `<group>/seed-<s>/`.
//!
//! Every seed is planned before any trains, so a bad config fails at once. A finished seed is
//! skipped (one line says so), a stopped one resumes from its latest checkpoint with its own
//! config, a new one starts from the group's config with `run.seed` overridden. Seeds run one
//! after another with every thread, or `--jobs` at a time sharing them; a seed's results do
//! not depend on either (walker is bit-for-bit whatever the thread count).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;

use super::progress::ProgressReporter;
use crate::checkpoint::{Standby, TensorBag};
use crate::config::{self, Overrides, Plan, RunHome};
use crate::error::{Interrupted, Quiet, UsageError};
use crate::experiment::group::{self, Progress};
use crate::metrics::MetricsRow;
use crate::mujoco::Model;
use crate::team::Team;
use crate::train::{Reporter, TrainSummary};

/// One seed to train: its plan, model and, when resuming, its checkpoint.
struct Job {
    seed: u64,
    plan: Plan,
    model: Model,
    resume: Option<TensorBag>,
}

/// Prints a side-by-side seed's warnings with its seed; no bar (several would fight).
struct SeedLines(u64);
impl Reporter for SeedLines {
    fn update(&mut self, _: &MetricsRow, _: &Plan) {}
    fn warn(&mut self, message: &str) {
        errln!("seed {}: {message}", self.0);
    }
}

/// The group `walker train --seeds` asks for.
pub(super) struct Request {
    /// The `--seeds` spelling, e.g. `1-5,8`.
    pub(super) seeds: String,
    /// `--jobs`: seeds trained side by side.
    pub(super) jobs: usize,
    /// `--threads`, if given.
    pub(super) threads: Option<usize>,
    /// `--config`, else the built-in default.
    pub(super) config: Option<PathBuf>,
    /// `--set KEY=VALUE`s, applied to the config of every new seed.
    pub(super) sets: Vec<String>,
    /// What the other flags override in every seed's config (`run.seed` aside).
    pub(super) overrides: Overrides,
}

/// What the group will train: the seeds still to do, how many at a time, and where.
struct Group {
    todo: Vec<Job>,
    jobs: usize,
    group_dir: PathBuf,
    algo: &'static str,
}

/// Plans every seed of the group still to train.
fn plan_group(a: &Request, cores: Option<usize>) -> anyhow::Result<Group> {
    let seeds = crate::experiment::seeds::parse(&a.seeds)?;
    if a.jobs == 0 {
        return Err(UsageError("--jobs must be at least 1".into()).into());
    }
    let source = super::config::source(a.config.as_deref())?
        .with_sets(&a.sets)?
        .overridden(&a.overrides);
    let base = source.parse()?.with(&a.overrides);
    let group_dir = base.run.out.join(&base.run.name);
    let algo = base.algo_name();
    let existing = group::runs_of(&group_dir)?.unwrap_or_default();
    if existing == [group_dir.clone()] {
        return Err(UsageError(format!(
            "{} is a single run, not a group of seeds; choose another --name for the group",
            group_dir.display()
        ))
        .into());
    }
    let mut progress = Vec::new();
    for &seed in &seeds {
        let dir = group::seed_dir(&group_dir, seed);
        match group::progress(&dir)? {
            Progress::Finished(last) => {
                errln!("seed {seed}: finished ({}), skipped", last.display());
            }
            // Finished ones never get here.
            p => progress.push((seed, dir, p)),
        }
    }
    let jobs = a.jobs.min(progress.len()).max(1);
    let threads = if jobs > 1 {
        Some((cores.unwrap_or_else(|| crate::parallel::threads_or_cores(a.threads)) / jobs).max(1))
    } else {
        a.threads.or(cores)
    };
    let mut todo = Vec::new();
    for (seed, dir, p) in progress {
        match p {
            Progress::Stopped(ckpt) => {
                let bag = TensorBag::load(&ckpt)?;
                let (cfg, src) = config::embedded(&bag)?;
                let o = Overrides {
                    threads,
                    total_steps: a.overrides.total_steps,
                    ..Overrides::default()
                };
                let src = src.overridden(&o);
                let (plan, model) = config::prepare(cfg.with(&o), &src, RunHome::Existing(dir))?;
                errln!("seed {seed}: resuming from {}", ckpt.display());
                todo.push(Job {
                    seed,
                    plan,
                    model,
                    resume: Some(bag),
                });
            }
            Progress::Fresh | Progress::Finished(_) => {
                let o = Overrides {
                    seed: Some(seed),
                    threads,
                    out: Some(group_dir.clone()),
                    name: Some(format!("seed-{seed}")),
                    ..Overrides::default()
                };
                let (plan, model) =
                    config::prepare(base.clone().with(&o), &source, RunHome::Existing(dir))?;
                check_same_experiment(&plan, &existing)?;
                todo.push(Job {
                    seed,
                    plan,
                    model,
                    resume: None,
                });
            }
        }
    }
    Ok(Group {
        todo,
        jobs,
        group_dir,
        algo,
    })
}

/// Trains the group. Under MPI every rank plans the same group, and rank `r` of `K` trains
/// every K-th seed still to do, starting at the r-th; rank 0 reports them all at the end and
/// writes the group's summary.
pub(super) fn run(a: Request, team: &Team) -> anyhow::Result<()> {
    // With several ranks on a host, each trains with its share of the host's cores.
    let cores = (team.size() > 1 && a.threads.is_none()).then(|| team.cores_here());
    let plan = plan_group(&a, cores);
    let Group {
        todo,
        jobs,
        group_dir,
        algo,
    } = team.agree(plan, |g| {
        let seeds: Vec<(u64, bool)> = g
            .todo
            .iter()
            .map(|j| (j.seed, j.resume.is_some()))
            .collect();
        crate::team::fnv1a(format!("{seeds:?}").into_bytes())
    })?;
    let (rank, ranks) = (team.rank(), team.size());
    let total = todo.len();
    let todo: Vec<Job> = todo
        .into_iter()
        .enumerate()
        .filter(|(i, _)| i % ranks == rank)
        .map(|(_, j)| j)
        .collect();
    let jobs = jobs.min(todo.len()).max(1);
    if let Some(j) = todo.first().filter(|_| team.is_root()) {
        let ranks_note = if ranks > 1 {
            format!(" on each of {ranks} ranks")
        } else {
            String::new()
        };
        // Two short lines, and the note a single run prints (issue 27 #10 and #12).
        errln!(
            "training {} seed{} of {} into {}, {} at a time{ranks_note}\n\
             each seed trains {}, on {} thread{}",
            total,
            if total == 1 { "" } else { "s" },
            j.plan.config.algo_name(),
            group_dir.display(),
            jobs,
            super::progress::length(&j.plan, 0),
            j.plan.threads,
            if j.plan.threads == 1 { "" } else { "s" },
        );
        if let Some(note) = super::progress::rounding_note(&j.plan) {
            errln!("{note}");
        }
    }
    let stop = super::interrupt::flag();
    let results = if jobs == 1 && ranks == 1 {
        one_after_another(todo, &stop)
    } else {
        // Under a launcher, a signal may be followed by SIGKILL before a seed's update ends:
        // each running seed keeps its last completed update ready to write (`train::run`).
        let standby = (ranks > 1).then(super::interrupt::seeds_standby);
        side_by_side(todo, jobs, &stop, ranks == 1, standby)
    };
    if ranks > 1 {
        return settle_ranks(team, results, &group_dir, algo);
    }
    settle_alone(results, &stop, &group_dir, algo)
}

/// One process: each seed was said as it ended; then the group's summary, or what stopped it.
fn settle_alone(
    results: Vec<SeedResult>,
    stop: &AtomicBool,
    group_dir: &std::path::Path,
    algo: &str,
) -> anyhow::Result<()> {
    let mut stopped = Vec::new();
    let mut failed = None;
    // Each seed's outcome was said as it ended (`say_outcome`).
    for (seed, result) in results {
        match result {
            Ok(_) => {}
            Err(e) if e.downcast_ref::<Interrupted>().is_some() => stopped.push(seed),
            Err(e) => {
                failed.get_or_insert(e);
            }
        }
    }
    if let Some(e) = failed {
        return Err(e);
    }
    if !stopped.is_empty() || stop.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(Interrupted(stopped_line(&stopped, group_dir)).into());
    }
    let summary = group::write_summary(group_dir, algo)?;
    errln!("group summary: {}", summary.display());
    errln!(
        "evaluate the group with: walker eval {}",
        group_dir.display()
    );
    Ok(())
}

/// What a Ctrl-C left of the group: the seeds it checkpointed mid-run — or, when it came
/// between two seeds, that none needed a checkpoint (issue 28: the list was empty).
fn stopped_line(stopped: &[u64], group_dir: &std::path::Path) -> String {
    let dir = group_dir.display();
    if stopped.is_empty() {
        return format!(
            "stopped between seeds, so none needed a checkpoint; run the same command again to \
             train the rest of {dir}"
        );
    }
    let list: Vec<String> = stopped.iter().map(u64::to_string).collect();
    format!(
        "seed{} {} checkpointed in {dir}; run the same command again to resume",
        if list.len() == 1 { "" } else { "s" },
        list.join(", "),
    )
}

/// Under MPI: waits for every rank's seeds, then rank 0 reports them all and writes the
/// group's summary; a failure anywhere is the group's exit code.
fn settle_ranks(
    team: &Team,
    results: Vec<SeedResult>,
    group_dir: &std::path::Path,
    algo: &str,
) -> anyhow::Result<()> {
    use crate::experiment::outcome::{self, SeedEnd, SeedOutcome};
    let mine: Vec<SeedOutcome> = results
        .iter()
        .map(|(seed, r)| SeedOutcome {
            seed: *seed,
            rank: team.rank(),
            end: match r {
                Ok(s) => {
                    // Fitted to the line rank 0 prints it on, `seed N (rank R): done, …`.
                    let prefix = format!("seed {seed} (rank {}): ", team.rank());
                    let line = done_line(&prefix, s);
                    SeedEnd::Done(line.strip_prefix(&prefix).unwrap_or(&line).to_string())
                }
                Err(e) if e.downcast_ref::<Interrupted>().is_some() => SeedEnd::Stopped,
                Err(e) => SeedEnd::Failed {
                    exit_code: super::exit_code(e),
                    message: format!("{e:#}"),
                },
            },
        })
        .collect();
    team.wait_for_all();
    let all = outcome::gather(team, &mine);
    let worst = outcome::worst(&all);
    if !team.is_root() {
        return match worst {
            None => Ok(()),
            Some(SeedEnd::Stopped) => Err(Quiet(130).into()),
            Some(SeedEnd::Failed { exit_code, .. }) => Err(Quiet(*exit_code).into()),
            Some(SeedEnd::Done(_)) => unreachable!("a done seed is no group's worst"),
        };
    }
    for o in &all {
        let (seed, rank) = (o.seed, o.rank);
        match &o.end {
            SeedEnd::Done(line) => errln!("seed {seed} (rank {rank}): {line}"),
            SeedEnd::Stopped => errln!("seed {seed} (rank {rank}): stopped and checkpointed"),
            SeedEnd::Failed { message, .. } => {
                errln!("seed {seed} (rank {rank}): failed: {message}")
            }
        }
    }
    match worst {
        Some(SeedEnd::Stopped) => Err(Interrupted(format!(
            "run the same command again to resume the group in {}",
            group_dir.display()
        ))
        .into()),
        Some(SeedEnd::Failed { exit_code, .. }) => {
            crate::say::print_error("some seeds failed (above)");
            Err(Quiet(*exit_code).into())
        }
        Some(SeedEnd::Done(_)) | None => {
            let summary = group::write_summary(group_dir, algo)?;
            errln!("group summary: {}", summary.display());
            errln!(
                "evaluate the group with: walker eval {}",
                group_dir.display()
            );
            Ok(())
        }
    }
}

/// Refuses a new seed whose config differs from a seed already in the group: the group's
/// statistics would mix two experiments.
fn check_same_experiment(plan: &Plan, existing: &[PathBuf]) -> anyhow::Result<()> {
    for run in existing {
        let path = run.join("config.toml");
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let theirs = config::Source::text(&text, &path.display().to_string()).parse()?;
        if let Some(key) = group::first_difference(&plan.config, &theirs) {
            return Err(UsageError(format!(
                "{} was trained with another config (`{key}` differs); a group holds one \
                 experiment: train with that config, or choose another --name",
                run.display()
            ))
            .into());
        }
    }
    Ok(())
}

type SeedResult = (u64, anyhow::Result<TrainSummary>);

/// A finished seed's line after `prefix` (`seed 1: `), its final checkpoint's path on a line
/// of its own when the whole would pass 80 columns (it was 94 for `runs/g/seed-1/…`).
fn done_line(prefix: &str, s: &TrainSummary) -> String {
    let head = format!(
        "{prefix}done, recent return {:.1}; final checkpoint:",
        s.rows.last().map_or(f64::NAN, |r| r.return_mean)
    );
    let path = s.final_checkpoint.display().to_string();
    super::progress::beside_or_below(&head, &path)
}

/// Says how a seed ended, as it ends (issue 27 #4: "seed 1: done" came after seed 2 had
/// ended). A stopped seed is said with the group's resume line.
fn say_outcome(seed: u64, r: &anyhow::Result<TrainSummary>) {
    match r {
        Ok(s) => errln!("{}", done_line(&format!("seed {seed}: "), s)),
        Err(e) if e.downcast_ref::<Interrupted>().is_some() => {}
        Err(e) => errln!("seed {seed}: failed: {e:#}"),
    }
}

/// Each seed with every thread and a progress bar; a Ctrl-C stops the running one and starts
/// no other.
fn one_after_another(todo: Vec<Job>, stop: &AtomicBool) -> Vec<SeedResult> {
    let mut results = Vec::new();
    for job in todo {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            break;
        }
        errln!(
            "seed {}: training in {}",
            job.seed,
            job.plan.run_dir.display()
        );
        let start = job
            .resume
            .as_ref()
            .and_then(|b| b.meta_num::<u64>("env_steps").ok())
            .unwrap_or(0);
        let mut bar = ProgressReporter::new(&job.plan, start).with_prefix(job.seed);
        let solo = Team::solo();
        let r = crate::train::run(
            &job.plan,
            &job.model,
            job.resume.as_ref(),
            &mut bar,
            stop,
            &solo,
            None,
        );
        bar.finish();
        say_outcome(job.seed, &r);
        let failed = r.is_err();
        results.push((job.seed, r));
        if failed {
            break;
        }
    }
    results
}

/// `jobs` seeds at a time, each on its own thread with its share of the cores; `say` each
/// seed's outcome as it ends (not under MPI, where rank 0 says them all). With a `standby`,
/// each running seed keeps its last completed update in it.
fn side_by_side(
    todo: Vec<Job>,
    jobs: usize,
    stop: &AtomicBool,
    say: bool,
    standby: Option<&Standby>,
) -> Vec<SeedResult> {
    let queue = Mutex::new(VecDeque::from(todo));
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| loop {
                if stop.load(std::sync::atomic::Ordering::SeqCst) {
                    break;
                }
                let Some(job) = queue.lock().expect("queue lock").pop_front() else {
                    break;
                };
                errln!(
                    "seed {}: training in {}",
                    job.seed,
                    job.plan.run_dir.display()
                );
                let mut lines = SeedLines(job.seed);
                let r = crate::train::run(
                    &job.plan,
                    &job.model,
                    job.resume.as_ref(),
                    &mut lines,
                    stop,
                    &Team::solo(),
                    standby,
                );
                if say {
                    say_outcome(job.seed, &r);
                }
                results.lock().expect("results lock").push((job.seed, r));
            });
        }
    });
    let mut results = results.into_inner().expect("results lock");
    results.sort_by_key(|(seed, _)| *seed);
    results
}

#[cfg(test)]
mod tests {
    use super::stopped_line;
    use std::path::Path;

    /// Issue 28: a Ctrl-C between two seeds printed `seeds  checkpointed in …`.
    #[test]
    fn a_stop_between_seeds_names_no_empty_list() {
        let dir = Path::new("runs/g");
        let none = stopped_line(&[], dir);
        assert!(!none.contains("seeds  "), "{none}");
        assert!(none.starts_with("stopped between seeds"), "{none}");
        assert_eq!(
            stopped_line(&[2, 5], dir),
            "seeds 2, 5 checkpointed in runs/g; run the same command again to resume"
        );
        assert!(stopped_line(&[3], dir).starts_with("seed 3 checkpointed"));
    }
}
