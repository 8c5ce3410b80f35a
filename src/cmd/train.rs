//! `walker train`: a new run from a config, or `--resume` one from its checkpoint.

use std::path::PathBuf;

use super::progress::ProgressReporter;
use crate::error::{Interrupted, Quiet, UsageError};
use crate::team::Team;
use crate::{checkpoint, config};

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    #[command(flatten)]
    pub run: RunFlags,
    /// Continue a run exactly from one of its checkpoints (its config is used; `--set` may
    /// change ppo.lr, ppo.clip, ppo.ent_coef, ppo.vf_coef or ppo.max_grad_norm).
    #[arg(long, conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Override `run.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override `run.name`.
    #[arg(long)]
    pub name: Option<String>,
    /// Override `env.model` with an MJCF file.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Train a group of seeds, e.g. `1,2,3` or `1-5`, into `<out>/<name>/seed-<s>/` (each
    /// overriding `run.seed`). Finished seeds of an existing group are skipped, stopped ones
    /// resumed.
    #[arg(long, conflicts_with_all = ["resume", "seed"])]
    pub seeds: Option<String>,
    /// With --seeds: how many seeds train side by side, sharing the threads (default 1: one
    /// after another, each with every thread). Results do not depend on it.
    #[arg(long, requires = "seeds", default_value_t = 1, value_parser = super::bounds::TRAIN_JOBS)]
    pub jobs: usize,
}

/// The config a command trains runs with, and what it overrides: the flags `walker train` and
/// `walker sweep` share.
#[derive(Debug, clap::Args)]
pub struct RunFlags {
    /// TOML config file, or the name of a built-in config (ppo, nac, nac-linear, ppo-shared, ars, fd-gait; see `walker
    /// config list`). Default: the built-in ppo.
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Override `run.threads` (0 = one per core); runs side by side (--jobs) share them.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Override `run.total_steps`: each run's budget, or a resumed run's new total, e.g.
    /// 1000000, 1_000_000 or 1e6.
    #[arg(long, value_parser = super::steps::parse_steps)]
    pub steps: Option<u64>,
    /// Override `run.out`, the directory that holds run directories (and groups and sweeps).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Set any config key, e.g. `--set ppo.lr=1e-4 --set run.envs=16` (repeatable; VALUE is a
    /// TOML value), checked as the file is; each run's config.toml records the result.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    // First, before MPI's threads start (they inherit the blocked signals).
    super::interrupt::watch_user_signals();
    let team = Team::join(crate::cmd::exit_code)?;
    if let Some(spec) = &a.seeds {
        let group = super::train_group::Request {
            seeds: spec.clone(),
            jobs: a.jobs,
            threads: a.run.threads,
            config: a.run.config.clone(),
            sets: a.run.set.clone(),
            overrides: config::Overrides {
                total_steps: a.run.steps,
                out: a.run.out.clone(),
                name: a.name.clone(),
                model: a.model.clone(),
                ..config::Overrides::default()
            },
        };
        return super::train_group::run(group, &team);
    }
    // Every rank checks its own input; all go on only if all accept the same (`Team::agree`).
    let prepared = prepare(&a).and_then(|p| fits(&team, p));
    let (mut plan, model, resume) = team.agree(prepared, fingerprint)?;
    plan.threads = team_threads(
        &team,
        plan.threads,
        crate::env::Share::of(team.rank(), team.size(), plan.config.run.envs).len,
    );
    let result = train(&team, &plan, &model, resume.as_ref());
    settle(&team, result)
}

/// What the ranks of a job must have alike, hashed: the config, the model text and where a
/// resumed run starts.
fn fingerprint((plan, _, resume): &Prepared) -> u64 {
    let start = resume.as_ref().map(|b| {
        let n = |k| b.meta_num::<u64>(k).unwrap_or(u64::MAX);
        (n("update"), n("env_steps"))
    });
    crate::team::fnv1a(
        format!("{}\0{}\0{start:?}", plan.config.to_toml(), plan.model.xml).into_bytes(),
    )
}

/// A job of K ranks needs at least K envs, so that every rank steps at least one.
fn fits(team: &Team, p: Prepared) -> anyhow::Result<Prepared> {
    let envs = p.0.config.run.envs;
    if team.size() > envs {
        return Err(UsageError(format!(
            "{} ranks share run.envs = {envs}: every rank needs at least one env; start at \
             most {envs} ranks or raise run.envs",
            team.size()
        ))
        .into());
    }
    Ok(p)
}

/// Threads for this rank: the plan's, but when several ranks share a host and the config
/// left threads to walker, each takes its share of the host's cores.
fn team_threads(team: &Team, planned: usize, share: usize) -> usize {
    if team.size() == 1 {
        return planned;
    }
    planned.min(team.cores_here()).min(share).max(1)
}

/// How a rank's part of a job ends. Alone, the error is the command's. In a job, an error all
/// ranks reached together (Ctrl-C, a diverged run) is reported by rank 0; any other error is
/// this rank's own, so it says so and ends the whole job, which would otherwise wait for it.
fn settle(team: &Team, result: anyhow::Result<()>) -> anyhow::Result<()> {
    let Err(e) = result else {
        return Ok(());
    };
    if team.size() == 1 || e.downcast_ref::<Quiet>().is_some() {
        return Err(e);
    }
    let together = e.downcast_ref::<Interrupted>().is_some()
        || e.downcast_ref::<crate::error::Unanimous>().is_some();
    if together {
        // Said now, before MPI is finalised: when the launcher is ending the job (Ctrl-C on
        // mpirun), finalising may never return before its SIGKILL.
        if team.is_root() {
            crate::say::print_error(format_args!("{e:#}"));
        }
        return Err(Quiet(super::exit_code(&e)).into());
    }
    crate::say::print_error(format_args!("{}: {e:#}", team.who()));
    team.abort(super::exit_code(&e))
}

type Prepared = (
    config::Plan,
    crate::mujoco::Model,
    Option<checkpoint::TensorBag>,
);

/// The plan of a new run from `--config`, or of a resumed one from its checkpoint.
fn prepare(a: &Args) -> anyhow::Result<Prepared> {
    let overrides = config::Overrides {
        seed: a.seed,
        threads: a.run.threads,
        total_steps: a.run.steps,
        out: a.run.out.clone(),
        name: a.name.clone(),
        model: a.model.clone(),
    };
    let (plan, model, resume) = match &a.resume {
        Some(ckpt) => {
            if a.seed.is_some() || a.run.out.is_some() || a.name.is_some() || a.model.is_some() {
                return Err(UsageError(format!(
                    "--resume continues the checkpoint's own run: only --steps, --threads and \
                     --set of {} may change",
                    config::RESUMABLE.join(", ")
                ))
                .into());
            }
            // A changed key is refused before the checkpoint is read if it cannot change.
            let changes = a
                .run
                .set
                .iter()
                .map(|s| config::Flag::set(s))
                .collect::<Result<Vec<_>, _>>()?;
            for f in &changes {
                config::resumable(f.key()).map_err(|why| {
                    UsageError(format!(
                        "{} with --resume: {why}; start a new run with --config to change it",
                        f.text()
                    ))
                })?;
            }
            let bag = checkpoint::TensorBag::load(ckpt)?;
            // Continue in the run directory the checkpoint lives in.
            let home = config::RunHome::Existing(crate::run_dir::of_resumed(ckpt)?);
            let (plan, model) = config::resumed_with(&bag, &overrides, &changes, home)?;
            (plan, model, Some(bag))
        }
        None => {
            // `--set` is applied as the text is parsed; errors about a key a flag set blame it.
            let source = super::config::source(a.run.config.as_deref())?
                .with_sets(&a.run.set)?
                .overridden(&overrides);
            let cfg = source.parse()?.with(&overrides);
            let (plan, model) = config::prepare(cfg, &source, config::RunHome::Fresh)?;
            (plan, model, None)
        }
    };
    Ok((plan, model, resume))
}

/// Trains the plan; rank 0 talks to the user, the other ranks are silent.
fn train(
    team: &Team,
    plan: &config::Plan,
    model: &crate::mujoco::Model,
    resume: Option<&checkpoint::TensorBag>,
) -> anyhow::Result<()> {
    let stop = super::interrupt::flag();
    // Under a launcher, a signal may be followed by SIGKILL before the update ends: keep the
    // last completed one ready to write (`train::run`). One process stops between updates.
    let standby = (team.size() > 1).then(super::interrupt::standby);
    if !team.is_root() {
        let silent = &mut crate::train::Silent;
        crate::train::run(plan, model, resume, silent, &stop, team, standby)?;
        return Ok(());
    }
    let start = resume
        .and_then(|b| b.meta_num::<u64>("env_steps").ok())
        .unwrap_or(0);
    for note in &plan.notes {
        errln!("{note}");
    }
    for line in super::progress::start_lines(plan, start, team.size()) {
        errln!("{line}");
    }
    let mut bar = ProgressReporter::new(plan, start);
    if team.size() > 1 {
        // mpirun hands rank 0's stderr on through a pipe, where no bar draws.
        bar = bar.with_lines(std::time::Duration::from_secs(10));
        if let Some(note) = shards_note(plan, team) {
            errln!("{note}");
        }
    }
    let result = crate::train::run(plan, model, resume, &mut bar, &stop, team, standby);
    bar.finish();
    let summary = result?;
    for line in super::progress::done_lines(&summary) {
        errln!("{line}");
    }
    Ok(())
}

/// Under MPI, how the ranks take the update: each the whole of it, or its sums in parts.
/// Nothing for the policy search, whose update is one small step.
fn shards_note(plan: &config::Plan, team: &Team) -> Option<String> {
    if plan.config.algo.algo() == crate::config::Algo::Fd {
        return None;
    }
    let shards = plan.config.run.shards;
    Some(if shards == 1 {
        "every rank runs the whole update on the gathered rollout ([run] shards = 1); \
         `shards = K` shares its sums among the ranks (docs/mpi.md)"
            .to_string()
    } else {
        let idle = if shards < team.size() {
            format!(
                "; {} of the {} ranks own no part and wait for the others",
                team.size() - shards,
                team.size()
            )
        } else {
            String::new()
        };
        format!("the ranks share the update's sums, cut into {shards} parts ([run] shards){idle}")
    })
}
