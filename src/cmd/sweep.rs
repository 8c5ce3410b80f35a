//! `walker sweep`: a hyperparameter search whose trials are ordinary runs in
//! `<out>/<name>/trial-NNN/` (docs/sweep.md).
//!
//! The search is replayed from the start every time the command runs: trial `i`'s values are a
//! function of the space, the sweep's seed and the objectives of the batches before it, and
//! a trial already trained to a rung's budget is read, not trained again. So a sweep stopped
//! by Ctrl-C or killed resumes by running the same command, and `--jobs` or `mpirun -np K`
//! change only how many trainings run at once, never a value, a decision or a result. Under
//! MPI every rank replays the same search and trains every K-th training of each stage; rank
//! 0 writes the sweep's own files. Population-based training's copies are the one thing a
//! replay cannot read back from the trials' files, so `sweep.json` records each generation's
//! once they are made, and a resumed sweep does not make them again.

use std::collections::VecDeque;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use anyhow::Context;

use crate::checkpoint::TensorBag;
use crate::config::{self, Config, Flag, Overrides, Plan, RunHome, Source};
use crate::error::{Interrupted, Quiet, UsageError};
use crate::metrics::MetricsRow;
use crate::mujoco::Model;
use crate::sweep::halving;
use crate::sweep::pbt::{self, MAX_GENERATIONS};
use crate::sweep::record::{number, Generation, PbtSettings, Record, Rung, Score, Segment, Trial};
use crate::sweep::sampler::{self, Observation};
use crate::sweep::space::{Params, SamplerKind, SchedulerKind, Space, MAX_TRIALS};
use crate::team::Team;
use crate::train::Reporter;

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

/// Everything the sweep needs, checked before anything trains.
struct Sweep {
    space: Space,
    space_name: String,
    /// The base config's text with `--set`, and the overrides of `--steps`.
    source: Source,
    base_overrides: Overrides,
    trials: usize,
    budgets: Vec<u64>,
    train_seeds: Vec<u64>,
    dir: PathBuf,
    name: String,
    /// Threads of each training.
    threads: Option<usize>,
    jobs: usize,
    /// What the sweep was started with, as written to `inputs.toml`.
    inputs: String,
}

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
                crate::error::print_error(format_args!("{e:#}"));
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

impl Sweep {
    /// Trial `i`'s directory name.
    fn trial_dir(&self, i: usize) -> String {
        format!("trial-{i:03}")
    }

    /// The run directory of trial `i`'s seed `seed`.
    fn unit_dir(&self, i: usize, seed: u64) -> PathBuf {
        let t = self.dir.join(self.trial_dir(i));
        if self.train_seeds.len() == 1 {
            t
        } else {
            crate::experiment::group::seed_dir(&t, seed)
        }
    }

    /// The config of trial `i` with `params` (before any run-directory override), and its
    /// source for messages.
    fn trial_config(&self, i: usize, params: &Params) -> anyhow::Result<(Config, Source)> {
        let values: Vec<(String, toml::Value)> =
            params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let origin = format!("trial {i} of space {}", self.space_name);
        let source = self.source.clone().with_values(&values, &origin);
        let config = source.parse()?.with(&self.base_overrides);
        Ok((config, source))
    }

    /// Plans trial `i`'s training of `seed` (a fresh plan: the checks a config file gets).
    fn unit_plan(&self, i: usize, params: &Params, seed: u64) -> anyhow::Result<(Plan, Model)> {
        let (config, source) = self.trial_config(i, params)?;
        let dir = self.unit_dir(i, seed);
        let o = Overrides {
            seed: Some(seed),
            threads: self.threads,
            out: dir.parent().map(Path::to_path_buf),
            name: dir.file_name().map(|n| n.to_string_lossy().into_owned()),
            ..Overrides::default()
        };
        let source = source.overridden(&o);
        config::prepare(config.with(&o), &source, RunHome::Existing(dir))
    }
}

/// One training to do: trial `trial`'s seed `seed` to `stop` env steps.
struct Job {
    trial: usize,
    seed: u64,
    plan: Plan,
    model: Model,
    resume: Option<TensorBag>,
}

/// The sweep, from the first batch to the last rung.
fn search(sw: &Sweep, team: &Team, a: &Args) -> anyhow::Result<()> {
    let s = &sw.space.settings;
    let root = team.is_root();
    if root {
        std::fs::create_dir_all(&sw.dir)
            .with_context(|| format!("cannot create directory {}", sw.dir.display()))?;
        let path = sw.dir.join("inputs.toml");
        crate::checkpoint::write_atomic(&path, sw.inputs.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!(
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
    let mut record = Record::new(&sw.name, s, sw.train_seeds.clone(), sw.budgets.clone());
    if s.scheduler == SchedulerKind::Pbt {
        record.pbt = Some(PbtSettings {
            generation_steps: sw.budgets[0],
            quantile: s.quantile,
            resample_probability: s.resample_probability,
        });
        population(sw, team, &stop, &mut record, root)?;
    } else {
        trials_and_rungs(sw, team, &stop, &mut record, root)?;
    }
    record.status = "done";
    save(sw, &mut record, root)?;
    if !root {
        return Ok(());
    }
    let best = record.best.expect("a finished sweep has a best trial");
    let best_path = write_best(sw, &record.trials[best], &record)?;
    let plots = crate::sweep::plot::write_all(&record, &sw.space, &sw.dir.join("plots"), &a.plots)?;
    print!("{}", record.table(a.markdown));
    let b = &record.trials[best];
    let last = b.scores.last().expect("scored");
    eprintln!(
        "best: {} ({} = {} at {} steps); its config: {}",
        b.dir,
        record.objective,
        number(last.objective),
        last.steps,
        best_path.display()
    );
    eprintln!(
        "record: {}; plots: {} in {}",
        sw.dir.join("sweep.json").display(),
        plots.len(),
        sw.dir.join("plots").display()
    );
    eprintln!(
        "judge it on fresh seeds: walker train -c {} --seeds 101-110, then walker eval",
        best_path.display()
    );
    Ok(())
}

/// The trials, batch by batch, then the rungs of halving (if any).
fn trials_and_rungs(
    sw: &Sweep,
    team: &Team,
    stop: &AtomicBool,
    record: &mut Record,
    root: bool,
) -> anyhow::Result<()> {
    let s = &sw.space.settings;
    let mut history: Vec<Observation> = Vec::new();
    // The batches of proposals: all at once, but TPE's startup trials, then `batch` at a time.
    let mut starts = vec![0];
    if s.sampler == SamplerKind::Tpe {
        let mut at = s.startup_trials.min(sw.trials);
        while at < sw.trials {
            starts.push(at);
            at += s.batch;
        }
    }
    starts.push(sw.trials);
    starts.dedup();
    for w in starts.windows(2) {
        let batch: Vec<(usize, Params)> = (w[0]..w[1])
            .map(|i| (i, sampler::propose(&sw.space, i, &history)))
            .collect();
        // Every training of the batch is planned before any trains: a bad combination stops
        // the sweep here, naming the trial and its values.
        let units = batch
            .iter()
            .flat_map(|(i, p)| sw.train_seeds.iter().map(move |&seed| (*i, p, seed)))
            .collect::<Vec<_>>();
        let scores = train_stage(sw, team, &units, sw.budgets[0], stop)?;
        for ((i, params), score) in batch.into_iter().zip(scores) {
            history.push((params.clone(), score.objective));
            record.trials.push(Trial {
                trial: i,
                dir: sw.trial_dir(i),
                params,
                scores: vec![score],
                schedule: Vec::new(),
            });
        }
        save(sw, record, root)?;
    }
    let mut alive: Vec<usize> = (0..sw.trials).collect();
    for k in 1..sw.budgets.len() {
        let scored: Vec<(usize, f64)> = alive
            .iter()
            .map(|&i| (i, record.trials[i].scores[k - 1].objective))
            .collect();
        let promoted = halving::promote(&scored, s.direction, s.reduction_factor);
        record.rungs.push(Rung {
            steps: sw.budgets[k - 1],
            trials: alive.clone(),
            promoted: promoted.clone(),
        });
        if root {
            eprintln!(
                "rung {} ({} steps): trial{} {} of {} go{} on to {} steps",
                k - 1,
                sw.budgets[k - 1],
                if promoted.len() == 1 { "" } else { "s" },
                list(&promoted),
                scored.len(),
                if promoted.len() == 1 { "es" } else { "" },
                sw.budgets[k]
            );
        }
        alive = promoted;
        let units: Vec<(usize, &Params, u64)> = alive
            .iter()
            .flat_map(|&i| {
                let p = &record.trials[i].params;
                sw.train_seeds.iter().map(move |&seed| (i, p, seed))
            })
            .collect();
        let scores = train_stage(sw, team, &units, sw.budgets[k], stop)?;
        for (&i, score) in alive.iter().zip(scores) {
            record.trials[i].scores.push(score);
        }
        save(sw, record, root)?;
    }
    record.rungs.push(Rung {
        steps: *sw.budgets.last().expect("one budget at least"),
        trials: alive,
        promoted: Vec::new(),
    });
    Ok(())
}

/// Population-based training (docs/sweep.md §7): the population trains to each generation's
/// end; there the bottom quantile copies the top's checkpoints and explores
/// ([`pbt::exploit_explore`]), and every member trains on by `train --resume` with its
/// values set. A generation an earlier run of the command recorded in `sweep.json` had its
/// copies made: the replay checks that it decides the same, and does not copy again.
fn population(
    sw: &Sweep,
    team: &Team,
    stop: &AtomicBool,
    record: &mut Record,
    root: bool,
) -> anyhow::Result<()> {
    let path = sw.dir.join("sweep.json");
    let before = recorded_generations(&path)?;
    let mut params: Vec<Params> = (0..sw.trials)
        .map(|i| sampler::propose(&sw.space, i, &[]))
        .collect();
    record.trials = params
        .iter()
        .enumerate()
        .map(|(i, p)| Trial {
            trial: i,
            dir: sw.trial_dir(i),
            params: p.clone(),
            scores: Vec::new(),
            schedule: vec![Segment {
                steps: 0,
                copied: None,
                params: p.clone(),
            }],
        })
        .collect();
    for (g, &budget) in sw.budgets.iter().enumerate() {
        let units: Vec<(usize, &Params, u64)> = params
            .iter()
            .enumerate()
            .flat_map(|(i, p)| sw.train_seeds.iter().map(move |&seed| (i, p, seed)))
            .collect();
        let scores = train_stage(sw, team, &units, budget, stop)?;
        let objectives: Vec<f64> = scores.iter().map(|sc| sc.objective).collect();
        for (t, score) in record.trials.iter_mut().zip(scores) {
            t.scores.push(score);
        }
        if g + 1 == sw.budgets.len() {
            break;
        }
        let (ranking, exploits) = pbt::exploit_explore(&sw.space, g, &objectives, &params);
        let generation = Generation {
            generation: g,
            steps: budget,
            ranking,
            exploits,
        };
        match before.get(g) {
            Some(made) if *made == generation => {}
            Some(_) => {
                return Err(UsageError(format!(
                    "{} records other copies at generation {g} than its trials' metrics give \
                     now: the trials' files were changed since; start the sweep afresh with \
                     another --name",
                    path.display()
                ))
                .into())
            }
            None if root => copy(sw, &generation)?,
            None => {}
        }
        for m in &generation.exploits {
            params[m.member] = m.params.clone();
            let t = &mut record.trials[m.member];
            t.params = m.params.clone();
            t.schedule.push(Segment {
                steps: budget,
                copied: Some(m.from),
                params: m.params.clone(),
            });
        }
        if root {
            for m in &generation.exploits {
                let values: Vec<String> = m
                    .params
                    .iter()
                    .map(|(k, v)| format!("{k} = {}", crate::sweep::record::value_text(v)))
                    .collect();
                eprintln!(
                    "generation {g} ({budget} steps): trial {} copies trial {}, then {}",
                    m.member,
                    m.from,
                    values.join(", ")
                );
            }
        }
        record.generations.push(generation);
        save(sw, record, root)?;
        // Every rank trains on only once rank 0 has made the copies.
        team.wait_for_all();
    }
    Ok(())
}

/// The generations an earlier run of the sweep recorded in `path` (none if it has no file).
fn recorded_generations(path: &Path) -> anyhow::Result<Vec<Generation>> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(Vec::new());
    };
    let bad = |why: String| {
        UsageError(format!(
            "{} cannot be read back ({why}); it records which copies population-based \
             training made, so the sweep cannot resume without it: start it afresh with \
             another --name",
            path.display()
        ))
    };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    match v.get("generations") {
        None => Ok(Vec::new()),
        Some(g) => serde_json::from_value(g.clone()).map_err(|e| bad(e.to_string()).into()),
    }
}

/// Makes a generation's copies (rank 0): each copying member's run (each of its seeds) gets
/// the copied member's checkpoint at the generation's end, byte for byte, as its
/// `final.safetensors`, which becomes its latest. The copied members have not trained on
/// yet, so making the copies again after a kill makes the same bytes.
fn copy(sw: &Sweep, generation: &Generation) -> anyhow::Result<()> {
    for m in &generation.exploits {
        for &seed in &sw.train_seeds {
            let (from, to) = (sw.unit_dir(m.from, seed), sw.unit_dir(m.member, seed));
            let (steps, src) = latest(&from)?
                .with_context(|| format!("{} holds no checkpoint to copy", from.display()))?;
            if steps != generation.steps {
                anyhow::bail!(
                    "{} is at {steps} env steps, not at generation {}'s end ({} steps)",
                    src.display(),
                    generation.generation,
                    generation.steps
                );
            }
            let bytes =
                std::fs::read(&src).with_context(|| format!("cannot read {}", src.display()))?;
            let dst = crate::train::checkpoint_dir(&to).join("final.safetensors");
            crate::checkpoint::write_atomic(&dst, &bytes)
                .with_context(|| format!("cannot write {}", dst.display()))?;
            match latest(&to)? {
                Some((s, p)) if s == steps && p == dst => {}
                other => anyhow::bail!(
                    "{}'s latest checkpoint is {other:?}, not the copy {}",
                    to.display(),
                    dst.display()
                ),
            }
        }
    }
    Ok(())
}

fn list(xs: &[usize]) -> String {
    xs.iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Ranks and writes `sweep.json` (rank 0).
fn save(sw: &Sweep, record: &mut Record, root: bool) -> anyhow::Result<()> {
    record.rank();
    if !root {
        return Ok(());
    }
    let path = sw.dir.join("sweep.json");
    crate::checkpoint::write_atomic(&path, record.to_json().as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// `best.toml`: the best trial's resolved config, named `<sweep>-best`, with the base seed and
/// full budget, ready for `walker train -c`.
fn write_best(sw: &Sweep, best: &Trial, record: &Record) -> anyhow::Result<PathBuf> {
    let (mut config, source) = sw.trial_config(best.trial, &best.params)?;
    config.run.name = format!("{}-best", sw.name);
    let (plan, _) = config::prepare(config, &source, RunHome::Existing(PathBuf::new()))?;
    let last = best.scores.last().expect("scored");
    let text = format!(
        "# walker sweep {}: {} ({} = {} at {} steps, seeds {}); train it with\n\
         # `walker train -c <this file>`, and judge it on seeds the sweep never used.\n{}",
        sw.name,
        best.dir,
        record.objective,
        number(last.objective),
        last.steps,
        record
            .train_seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        plan.config.to_toml()
    );
    let text = if record.pbt.is_some() {
        format!(
            "# population-based training: these are {}'s values at the end; it trained with\n\
             # the schedule in sweep.json, so its run is in {0}/, not this config from scratch.\n{text}",
            best.dir
        )
    } else {
        text
    };
    let path = sw.dir.join("best.toml");
    crate::checkpoint::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Trains every `(trial, params, seed)` of a stage to `budget` env steps (those already there
/// are only read) and returns each trial's score, in the order the trials first appear.
fn train_stage(
    sw: &Sweep,
    team: &Team,
    units: &[(usize, &Params, u64)],
    budget: u64,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<Score>> {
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
        if let Some(job) = job(sw, i, seed, plan, model, changes)? {
            todo.push(job);
        }
    }
    let results = run_jobs(todo, sw.jobs, stop, team.size() > 1);
    settle(team, results, sw)?;
    // Every training of the stage has ended on every rank: read the objectives.
    let mut scores: Vec<(usize, Score)> = Vec::new();
    for (&(i, _, seed), &until) in units.iter().zip(&stops) {
        let y = objective(&sw.unit_dir(i, seed), &sw.space.settings.objective, until)?;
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

/// The training that brings trial `i`'s seed to `plan.step_budget`: none if a checkpoint is
/// there already, a resume from its latest checkpoint, or a fresh run. Under PBT the resume
/// sets the member's current values (`changes`), run directory and name, as `walker train
/// --resume --set` does: its latest checkpoint may be a copy of another member's.
fn job(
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
fn latest(run_dir: &Path) -> anyhow::Result<Option<(u64, PathBuf)>> {
    let most = crate::checkpoint::MostSteps { with_final: true };
    crate::checkpoint::newest(&crate::train::checkpoint_dir(run_dir), most)
}

/// The objective of the run in `run_dir` at the update where it reached `until` env steps:
/// column `name` of that metrics.csv row.
fn objective(run_dir: &Path, name: &str, until: u64) -> anyhow::Result<f64> {
    let path = run_dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let header: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
    if !header.contains(&name) {
        return Err(UsageError(format!(
            "{} has no column `{name}`, the sweep's objective; its columns are {}; set \
             [sweep] objective to one of them (eval_return_mean needs evaluation during \
             training)",
            path.display(),
            header.join(", ")
        ))
        .into());
    }
    let rows = crate::metrics::parse_columns(&text, &path, &["env_steps", name])?;
    rows.iter()
        .find(|r| r[0] as u64 >= until)
        .map(|r| r[1])
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{} ends before {until} env steps, where the trial's rung ends",
                path.display()
            )
        })
}

/// A training's warnings with its trial and seed; no bar (several would fight).
struct Lines(String);
impl Reporter for Lines {
    fn update(&mut self, _: &MetricsRow, _: &Plan) {}
    fn warn(&mut self, message: &str) {
        eprintln!("{}: {message}", self.0);
    }
}

type JobResult = (usize, u64, anyhow::Result<()>);

/// `jobs` trainings at a time, each on its own thread with its share of the cores; a Ctrl-C
/// stops the running ones and starts no other. A failure is said here when `say` (under MPI,
/// where only this rank knows it), else by the command's error.
fn run_jobs(todo: Vec<Job>, jobs: usize, stop: &AtomicBool, say: bool) -> Vec<JobResult> {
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
                eprintln!(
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
                        eprintln!("{who}: failed: {e:#}");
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

/// Ends the stage on every rank alike: all go on only if every training of every rank
/// finished; a stop anywhere stops the sweep (resumable), a failure fails it.
fn settle(team: &Team, results: Vec<JobResult>, sw: &Sweep) -> anyhow::Result<()> {
    let stopped = super::interrupt::flag().load(Ordering::SeqCst);
    let mut code = 0u8;
    let mut first = None;
    for (_, _, r) in results {
        if let Err(e) = r {
            let c = super::exit_code(&e);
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
                crate::error::print_error(format_args!(
                    "a training of the sweep failed (above); fix it and {resume}"
                ));
            }
            Err(Quiet(c).into())
        }
    }
}
