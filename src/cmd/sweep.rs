//! `walker sweep`: a hyperparameter search whose trials are ordinary runs in
//! `<out>/<name>/trial-NNN/` (docs/sweep.md). Here are its flags, the checks of its base
//! config and space before anything trains, and what it prints; the search itself is
//! `crate::sweep::search`.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::{self, Overrides, Plan, RunHome};
use crate::error::{Quiet, UsageError};
use crate::sweep::halving;
use crate::sweep::pbt::{self, MAX_GENERATIONS};
use crate::sweep::record::number;
use crate::sweep::setup::Sweep;
use crate::sweep::space::{SamplerKind, SchedulerKind, Space, MAX_TRIALS};
use crate::sweep::stage::Trainings;
use crate::team::Team;

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// The base config and its overrides (`--threads` in all, shared by the --jobs; `--steps`
    /// each trial's full budget).
    #[command(flatten)]
    pub run: super::train::RunFlags,
    /// The space file: `[sweep]` settings and `[space]` keys, e.g. configs/sweeps/ppo.toml.
    #[arg(long)]
    pub space: PathBuf,
    /// Trials to train (overrides `[sweep] trials`).
    #[arg(long, value_parser = super::bounds::SWEEP_TRIALS)]
    pub trials: Option<usize>,
    /// Trainings side by side, sharing the threads. Results do not depend on it.
    #[arg(long, default_value_t = 1, value_parser = super::bounds::SWEEP_JOBS)]
    pub jobs: usize,
    /// The sweep's name: it lives in `<out>/<name>/` (default: the space file's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Print the ranked table as markdown.
    #[arg(long)]
    pub markdown: bool,
    /// The figures' format.
    #[arg(long, default_value = "svg", value_parser = ["svg", "png"])]
    pub plots: String,
}

/// The largest space file walker reads.
const MAX_SPACE_BYTES: u64 = 1 << 20;
/// The most trainings (trials × seeds) one sweep runs.
const MAX_TRAININGS: usize = 100_000;

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let team = Team::join(super::exit_code)?;
    let cores = (team.size() > 1 && a.run.threads.is_none()).then(|| team.cores_here());
    let sweep = team.agree(set_up(&a, cores), |s| {
        crate::team::fnv1a(s.inputs.clone().into_bytes())
    })?;
    let result = search(&sweep, &team, &a);
    if team.size() > 1 {
        if let Err(e) = &result {
            if e.downcast_ref::<Quiet>().is_none() && team.is_root() {
                crate::say::print_error(format_args!("{e:#}"));
            }
            return Err(Quiet(super::exit_code(e)).into());
        }
    }
    result
}

/// Reads and checks the base config and the space, and the sweep directory's inputs.
fn set_up(a: &Args, cores: Option<usize>) -> anyhow::Result<Sweep> {
    let r = &a.run;
    let base_overrides = Overrides {
        total_steps: r.steps,
        ..Overrides::default()
    };
    let source = super::config::source(r.config.as_deref())?
        .with_sets(&r.set)?
        .overridden(&base_overrides);
    let base = source.parse()?.with(&base_overrides);
    // The base config is planned once, so its own errors come first and its resolved keys
    // are what the space is checked against.
    let (plan, _) = config::prepare(base.clone(), &source, RunHome::Existing(PathBuf::new()))?;
    let resolved: toml::Table = plan
        .config
        .to_toml()
        .parse()
        .expect("a config's TOML parses");
    let (text, space_name) = read_space(&a.space)?;
    let mut space = Space::parse(&text, &space_name, &resolved)?;
    let s = &space.settings;
    let fail = |why: String| UsageError(format!("space {space_name}: {why}"));
    let grid = (s.sampler == SamplerKind::Grid).then(|| space.grid_size());
    let trials = match (a.trials.or(s.trials), grid) {
        (Some(t), Some(g)) if t > g => {
            return Err(fail(format!(
                "{t} trials asked of a grid of {g} combinations; ask for at most {g}"
            ))
            .into())
        }
        (Some(t), _) => t,
        (None, Some(g)) if g > MAX_TRIALS => {
            return Err(fail(format!(
                "the grid has {g} combinations, more than a sweep trains ({MAX_TRIALS}); \
                 give fewer values, fewer grid_points, or --trials"
            ))
            .into())
        }
        (None, Some(g)) => g,
        (None, None) => 20,
    };
    space.settings.trials = Some(trials);
    let s = &space.settings;
    if trials * s.seeds_per_trial > MAX_TRAININGS {
        return Err(fail(format!(
            "{trials} trials × {} seeds is more than {MAX_TRAININGS} trainings",
            s.seeds_per_trial
        ))
        .into());
    }
    let total = base.run.total_steps;
    let budgets = match s.scheduler {
        SchedulerKind::Halving => halving::budgets(s.min_steps, s.reduction_factor, total),
        SchedulerKind::Pbt => pbt_budgets(s, &plan, &fail)?,
        SchedulerKind::None => vec![total],
    };
    if s.scheduler == SchedulerKind::Pbt && trials < 2 {
        return Err(fail(format!(
            "scheduler = \"pbt\" with {trials} trial: a population needs at least 2 members \
             (one to copy, one to be copied); ask for more trials"
        ))
        .into());
    }
    // Under PBT each member's seed trains once a generation (a resume after the first).
    let trainings = trials * s.seeds_per_trial * budgets.len();
    if s.scheduler == SchedulerKind::Pbt && trainings > MAX_TRAININGS {
        return Err(fail(format!(
            "{trials} members × {} seeds × {} generations is {trainings} trainings, more than \
             {MAX_TRAININGS}; give fewer trials or a longer interval",
            s.seeds_per_trial,
            budgets.len()
        ))
        .into());
    }
    let train_seeds: Vec<u64> = (0..s.seeds_per_trial as u64)
        .map(|k| base.run.seed.wrapping_add(k))
        .collect();
    let name = match &a.name {
        Some(n) => n.clone(),
        None => a
            .space
            .file_stem()
            .map_or("sweep".into(), |s| s.to_string_lossy().into_owned()),
    };
    if name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\']) {
        return Err(UsageError(format!(
            "--name {name:?}: a sweep's name is one plain directory name, e.g. --name ppo-lr"
        ))
        .into());
    }
    let dir = r.out.clone().unwrap_or(base.run.out.clone()).join(&name);
    let jobs = a.jobs.max(1);
    let threads = if jobs > 1 {
        Some((cores.unwrap_or_else(|| crate::parallel::threads_or_cores(r.threads)) / jobs).max(1))
    } else {
        r.threads.or(cores)
    };
    let mut neutral = plan.config.clone();
    neutral.run.threads = 0;
    let inputs = format!(
        "# what walker sweep {name} was started with; the same command resumes it\n\
         trials = {trials}\n\n# the space ({space_name})\n{text}\n\n# the base config, resolved\n{}",
        neutral.to_toml()
    );
    let sweep = Sweep {
        space,
        space_name,
        source,
        base_overrides,
        trials,
        budgets,
        train_seeds,
        dir,
        name,
        threads,
        jobs,
        inputs,
    };
    if sweep.space.settings.scheduler == SchedulerKind::Pbt {
        explorable(&sweep)?;
    }
    let path = sweep.dir.join("inputs.toml");
    if let Ok(before) = std::fs::read_to_string(&path) {
        if before != sweep.inputs {
            return Err(UsageError(format!(
                "{} was started with another space, base config or trial count (see {}); run \
                 the command that started it to resume it, or choose another --name",
                sweep.dir.display(),
                path.display()
            ))
            .into());
        }
    }
    Ok(sweep)
}

/// PBT's generations' ends for the base plan's budget, checked: at least two generations (else
/// no member ever copies), at most [`MAX_GENERATIONS`].
fn pbt_budgets(
    s: &crate::sweep::space::Settings,
    plan: &Plan,
    fail: &dyn Fn(String) -> UsageError,
) -> anyhow::Result<Vec<u64>> {
    let batch = plan.batch as u64;
    let full = plan
        .config
        .algo
        .learner()
        .step_budget(plan.config.run.total_steps, plan.batch);
    let ends = pbt::boundaries(s.interval, batch, full);
    if ends.len() < 2 {
        return Err(fail(format!(
            "[sweep] interval = {}: a generation of {} steps (whole updates of {batch}) is the \
             whole budget of {full} steps, so no member would ever copy another; give an \
             interval below {full}",
            s.interval,
            s.interval.div_ceil(batch).max(1).saturating_mul(batch)
        ))
        .into());
    }
    if ends.len() > MAX_GENERATIONS {
        return Err(fail(format!(
            "[sweep] interval = {}: more than {MAX_GENERATIONS} generations of the budget of \
             {full} steps; give an interval of at least {}",
            s.interval,
            full.div_ceil(MAX_GENERATIONS as u64)
        ))
        .into());
    }
    Ok(ends)
}

/// PBT explores the whole of every key's domain mid-run, so each end of a numeric domain and
/// every choice must pass the config's checks (on the base config) before anything trains:
/// the checks are ranges, so the values between two good ends are good too.
fn explorable(sw: &Sweep) -> anyhow::Result<()> {
    use crate::sweep::space::Domain;
    for (key, domain) in &sw.space.keys {
        let values = match *domain {
            Domain::Uniform(a, b) | Domain::LogUniform(a, b) => {
                vec![toml::Value::Float(a), toml::Value::Float(b)]
            }
            Domain::IntUniform(a, b) | Domain::LogInt(a, b) => {
                vec![toml::Value::Integer(a), toml::Value::Integer(b)]
            }
            Domain::Choice(ref v) => v.clone(),
        };
        for value in values {
            let origin = format!(
                "space {}: scheduler = \"pbt\" may try any value of the domain of",
                sw.space_name
            );
            let source = sw
                .source
                .clone()
                .with_values(&[(key.clone(), value)], &origin);
            let config = source.parse()?.with(&sw.base_overrides);
            config::prepare(config, &source, RunHome::Existing(PathBuf::new()))?;
        }
    }
    Ok(())
}

/// The space file's text and its name for messages.
fn read_space(path: &Path) -> anyhow::Result<(String, String)> {
    let name = path.display().to_string();
    let fail = |why: String| UsageError(format!("space {name}: {why}"));
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SPACE_BYTES + 1).read_to_end(&mut bytes))
        .map_err(|e| fail(format!("cannot read it: {e}")))?;
    if bytes.len() as u64 > MAX_SPACE_BYTES {
        return Err(fail(format!(
            "larger than any space file ({MAX_SPACE_BYTES} bytes at most)"
        ))
        .into());
    }
    let text = String::from_utf8(bytes).map_err(|_| fail("not UTF-8 text".into()))?;
    Ok((text, name))
}

/// Writes `inputs.toml`, says what the sweep will do, runs its search, and writes and prints
/// its results (rank 0).
fn search(sw: &Sweep, team: &Team, a: &Args) -> anyhow::Result<()> {
    let s = &sw.space.settings;
    let root = team.is_root();
    if root {
        std::fs::create_dir_all(&sw.dir)
            .with_context(|| format!("cannot create directory {}", sw.dir.display()))?;
        let path = sw.dir.join("inputs.toml");
        crate::checkpoint::write_atomic(&path, sw.inputs.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        errln!(
            "sweep {}: {} trials ({} sampler, {}), {} seed{} each, into {}",
            sw.name,
            sw.trials,
            match s.sampler {
                SamplerKind::Grid => "grid",
                SamplerKind::Random => "random",
                SamplerKind::Tpe => "TPE",
            },
            match s.scheduler {
                SchedulerKind::Halving => format!(
                    "successive halving over rungs of {} steps",
                    sw.budgets
                        .iter()
                        .map(u64::to_string)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                SchedulerKind::Pbt => format!(
                    "population-based training in {} generations of {} steps",
                    sw.budgets.len(),
                    sw.budgets[0]
                ),
                SchedulerKind::None => format!("{} steps each", sw.budgets[0]),
            },
            sw.train_seeds.len(),
            if sw.train_seeds.len() == 1 { "" } else { "s" },
            sw.dir.display()
        );
    }
    team.wait_for_all();
    let stop = super::interrupt::flag();
    let trainings = Trainings {
        sweep: sw,
        team,
        stop: &stop,
        exit_code: super::exit_code,
    };
    let record = crate::sweep::search::run(&trainings)?;
    if !root {
        return Ok(());
    }
    let best = record.best.expect("a finished sweep has a best trial");
    let best_path = crate::sweep::best::write(sw, &record.trials[best], &record)?;
    let plots = crate::sweep::plot::write_all(&record, &sw.space, &sw.dir.join("plots"), &a.plots)?;
    out!("{}", record.table(a.markdown));
    let b = &record.trials[best];
    let last = b.scores.last().expect("scored");
    errln!(
        "best: {} ({} = {} at {} steps); its config: {}",
        b.dir,
        record.objective,
        number(last.objective),
        last.steps,
        best_path.display()
    );
    errln!(
        "record: {}; plots: {} in {}",
        sw.dir.join("sweep.json").display(),
        plots.len(),
        sw.dir.join("plots").display()
    );
    errln!(
        "judge it on fresh seeds: walker train -c {} --seeds 101-110, then walker eval",
        best_path.display()
    );
    Ok(())
}
