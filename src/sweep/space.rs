//! The space file: `[sweep]` settings and `[space]`, one domain per config key.
//!
//! ```toml
//! [sweep]
//! sampler = "tpe"
//! scheduler = "halving"
//! trials = 24
//! [space]
//! "ppo.lr" = { log_uniform = [1e-5, 1e-3] }
//! "ppo.epochs" = { choice = [5, 10, 20] }
//! ```
//!
//! A domain is checked here on its own (bounds in order, logs of positive numbers, a non-empty
//! choice) and against the base config (the key exists, holds a value and may be swept); the
//! values it yields are then checked by the config's own checks, as `--set` values are.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::UsageError;
use crate::rng::Rng;

/// The most trials one sweep trains.
pub(crate) const MAX_TRIALS: usize = 10_000;
/// The most keys one space sweeps.
pub(crate) const MAX_KEYS: usize = 64;
/// The most values one `choice` lists.
pub(crate) const MAX_CHOICES: usize = 1000;
/// The most seeds one trial trains.
pub(crate) const MAX_SEEDS_PER_TRIAL: usize = 100;

/// Which sampler proposes trials.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum SamplerKind {
    /// Every combination of the keys' values (`grid_points` points of a numeric range).
    Grid,
    /// Independent draws from each key's domain.
    Random,
    /// The tree-structured Parzen estimator (docs/sweep.md §2).
    Tpe,
}

/// How trials are scheduled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum SchedulerKind {
    /// Every trial trains the whole budget.
    None,
    /// Synchronous successive halving (docs/sweep.md §3).
    Halving,
    /// Population-based training (docs/sweep.md §7).
    Pbt,
}

/// Whether the objective is maximised or minimised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Direction {
    #[serde(alias = "maximise", alias = "max")]
    Maximize,
    #[serde(alias = "minimise", alias = "min")]
    Minimize,
}

impl Direction {
    /// The objective as a loss (lower is better); a missing (NaN) objective is the worst.
    pub(crate) fn loss(self, y: f64) -> f64 {
        if y.is_nan() {
            return f64::INFINITY;
        }
        match self {
            Direction::Maximize => -y,
            Direction::Minimize => y,
        }
    }
}

/// `[sweep]`: everything about the search but its keys.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct Settings {
    /// grid, random or tpe. Default tpe.
    pub sampler: SamplerKind,
    /// none or halving. Default none.
    pub scheduler: SchedulerKind,
    /// Trials to train (`--trials` overrides; a grid's default is its size). Default 20.
    pub trials: Option<usize>,
    /// Seed of the sampler's draws (not of the trainings: those use `run.seed`). Default 1.
    pub seed: u64,
    /// The metrics.csv column the trials are ranked by. Default "return_mean".
    pub objective: String,
    /// maximize or minimize. Default maximize.
    pub direction: Direction,
    /// Seeds each trial trains (`run.seed`, `run.seed + 1`, …); the objective is their mean.
    /// Default 1.
    pub seeds_per_trial: usize,
    /// TPE: trials proposed together, each seeing the results of all earlier batches (so that
    /// results do not depend on `--jobs`). Default 4.
    pub batch: usize,
    /// TPE: random trials before the estimator is used. Default 10.
    pub startup_trials: usize,
    /// TPE: candidates drawn from ℓ(x) per key. Default 24.
    pub candidates: usize,
    /// Grid: points of a numeric range (log-spaced for log domains). Default 3.
    pub grid_points: usize,
    /// Halving: env steps of the first rung. Default 100_000.
    pub min_steps: u64,
    /// Halving: η, the budget's factor from rung to rung and the fraction 1/η kept. Default 3.
    pub reduction_factor: u64,
    /// PBT: env steps of a generation (rounded up to whole updates). Default 100_000.
    pub interval: u64,
    /// PBT: the fraction of the population that copies, and that is copied from. Default 0.25.
    pub quantile: f64,
    /// PBT: the chance that an explored key is drawn afresh from its domain rather than
    /// multiplied by 0.8 or 1.2. Default 0.25.
    pub resample_probability: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            sampler: SamplerKind::Tpe,
            scheduler: SchedulerKind::None,
            trials: None,
            seed: 1,
            objective: "return_mean".into(),
            direction: Direction::Maximize,
            seeds_per_trial: 1,
            batch: 4,
            startup_trials: 10,
            candidates: 24,
            grid_points: 3,
            min_steps: 100_000,
            reduction_factor: 3,
            interval: 100_000,
            quantile: 0.25,
            resample_probability: 0.25,
        }
    }
}

/// Where a key's values come from.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Domain {
    Uniform(f64, f64),
    LogUniform(f64, f64),
    IntUniform(i64, i64),
    LogInt(i64, i64),
    Choice(Vec<toml::Value>),
}

/// The kinds of domain, as written in a space file.
const KINDS: &str = "log_uniform, uniform, int_uniform, log_int or choice";

impl Domain {
    /// Whether the domain is modelled in log space.
    pub(crate) fn is_log(&self) -> bool {
        matches!(self, Domain::LogUniform(..) | Domain::LogInt(..))
    }

    /// The internal interval of a numeric domain (log space for log domains; an integer's
    /// cell is ±0.5 around it), `None` for a choice.
    pub(crate) fn interval(&self) -> Option<(f64, f64)> {
        match *self {
            Domain::Uniform(a, b) => Some((a, b)),
            Domain::LogUniform(a, b) => Some((a.ln(), b.ln())),
            Domain::IntUniform(a, b) => Some((a as f64 - 0.5, b as f64 + 0.5)),
            Domain::LogInt(a, b) => Some(((a as f64 - 0.5).ln(), (b as f64 + 0.5).ln())),
            Domain::Choice(_) => None,
        }
    }

    /// The value at internal coordinate `u` (a numeric domain), or choice number `u`.
    pub(crate) fn value_at(&self, u: f64) -> toml::Value {
        let int = |x: f64, a: i64, b: i64| toml::Value::Integer((x.round() as i64).clamp(a, b));
        match self {
            Domain::Uniform(a, b) => toml::Value::Float(u.clamp(*a, *b)),
            Domain::LogUniform(a, b) => toml::Value::Float(u.exp().clamp(*a, *b)),
            Domain::IntUniform(a, b) => int(u, *a, *b),
            Domain::LogInt(a, b) => int(u.exp(), *a, *b),
            Domain::Choice(v) => v[(u as usize).min(v.len() - 1)].clone(),
        }
    }

    /// The internal coordinate of `value` (a choice's number), for the estimator.
    pub(crate) fn coordinate(&self, value: &toml::Value) -> f64 {
        let num = match value {
            toml::Value::Float(x) => *x,
            toml::Value::Integer(i) => *i as f64,
            _ => f64::NAN,
        };
        match self {
            Domain::Uniform(..) | Domain::IntUniform(..) => num,
            Domain::LogUniform(..) | Domain::LogInt(..) => num.ln(),
            Domain::Choice(v) => v.iter().position(|c| c == value).unwrap_or(0) as f64,
        }
    }

    /// One draw: uniform over the internal interval (so log-uniform for log domains, each
    /// integer equally likely for `int_uniform`), or a uniform choice.
    pub(crate) fn draw(&self, rng: &mut Rng) -> toml::Value {
        match self {
            Domain::IntUniform(a, b) => {
                toml::Value::Integer(a + rng.below((b - a) as u64 + 1) as i64)
            }
            Domain::Choice(v) => v[rng.below(v.len() as u64) as usize].clone(),
            _ => {
                let (lo, hi) = self.interval().expect("a numeric domain");
                self.value_at(rng.uniform_in(lo, hi))
            }
        }
    }

    /// The grid's values: every choice, or `n` evenly spaced points of the internal interval
    /// (an integer range's repeats removed).
    pub(crate) fn grid(&self, n: usize) -> Vec<toml::Value> {
        let (lo, hi) = match *self {
            Domain::Choice(ref v) => return v.clone(),
            Domain::Uniform(a, b) => (a, b),
            Domain::LogUniform(a, b) => (a.ln(), b.ln()),
            Domain::IntUniform(a, b) => (a as f64, b as f64),
            Domain::LogInt(a, b) => ((a as f64).ln(), (b as f64).ln()),
        };
        let mut out: Vec<toml::Value> = Vec::new();
        for i in 0..n {
            let t = if n == 1 {
                0.5
            } else {
                i as f64 / (n - 1) as f64
            };
            let u = lo + t * (hi - lo);
            let v = match *self {
                // The ends exactly, not exp(ln(x)).
                Domain::LogUniform(a, b) if i == 0 || i + 1 == n => {
                    toml::Value::Float(if i == 0 && n > 1 { a } else { b })
                }
                Domain::LogInt(a, b) => toml::Value::Integer((u.exp().round() as i64).clamp(a, b)),
                _ => self.value_at(u),
            };
            if !out.contains(&v) {
                out.push(v);
            }
        }
        out
    }

    /// A domain as written (`{ log_uniform = [1e-5, 1e-3] }`), checked on its own.
    fn parse(key: &str, value: &toml::Value) -> Result<Domain, String> {
        let table = value.as_table().filter(|t| t.len() == 1).ok_or_else(|| {
            format!("give one domain, e.g. {{ log_uniform = [1e-5, 1e-3] }} ({KINDS})")
        })?;
        let (kind, arg) = table.iter().next().expect("one entry");
        let list = arg
            .as_array()
            .ok_or_else(|| format!("{kind} takes a list, e.g. {kind} = [1, 10]"))?;
        let pair = || -> Result<(f64, f64), String> {
            let nums: Option<Vec<f64>> = list
                .iter()
                .map(|v| match v {
                    toml::Value::Float(x) => Some(*x),
                    toml::Value::Integer(i) => Some(*i as f64),
                    _ => None,
                })
                .collect();
            match nums.as_deref() {
                Some(&[lo, hi]) if lo.is_finite() && hi.is_finite() => {
                    if lo > hi {
                        Err(format!("{kind} = [{lo}, {hi}]: lo > hi; write [lo, hi]"))
                    } else {
                        Ok((lo, hi))
                    }
                }
                _ => Err(format!(
                    "{kind} takes two finite numbers [lo, hi], e.g. {kind} = [1, 10]"
                )),
            }
        };
        let ints = |(lo, hi): (f64, f64)| -> Result<(i64, i64), String> {
            let whole = |x: f64| x.fract() == 0.0 && x.abs() < 1e15;
            if whole(lo) && whole(hi) {
                Ok((lo as i64, hi as i64))
            } else {
                Err(format!("{kind} takes whole numbers, e.g. {kind} = [1, 64]"))
            }
        };
        let positive = |lo: f64| -> Result<(), String> {
            if lo > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "{kind} needs lo > 0 (it draws in log space, and the log of {lo} is not a \
                     number); use uniform for a range that reaches 0"
                ))
            }
        };
        let _ = key;
        match kind.as_str() {
            "uniform" => pair().map(|(a, b)| Domain::Uniform(a, b)),
            "log_uniform" => {
                let (a, b) = pair()?;
                positive(a)?;
                Ok(Domain::LogUniform(a, b))
            }
            "int_uniform" => pair().and_then(ints).map(|(a, b)| Domain::IntUniform(a, b)),
            "log_int" => {
                let (a, b) = pair().and_then(ints)?;
                positive(a as f64)?;
                Ok(Domain::LogInt(a, b))
            }
            "choice" => {
                if list.is_empty() {
                    return Err(
                        "choice = []: an empty choice has nothing to try; list at least \
                                one value"
                            .into(),
                    );
                }
                if list.len() > MAX_CHOICES {
                    return Err(format!(
                        "choice lists {} values; at most {MAX_CHOICES}",
                        list.len()
                    ));
                }
                let mut seen = Vec::new();
                for v in list {
                    if seen.contains(&v) {
                        return Err(format!("choice lists {v} twice; list each value once"));
                    }
                    seen.push(v);
                }
                Ok(Domain::Choice(list.clone()))
            }
            other => Err(format!("`{other}` is no domain; use {KINDS}")),
        }
    }
}

/// A parsed space file: its settings, and the keys in sorted order with their domains.
#[derive(Clone, Debug)]
pub(crate) struct Space {
    pub settings: Settings,
    pub keys: BTreeMap<String, Domain>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpaceFile {
    #[serde(default)]
    sweep: Settings,
    #[serde(default)]
    space: toml::Table,
}

/// The keys a sweep may not set, and why.
fn unsweepable(key: &str) -> Option<&'static str> {
    Some(match key {
        "run.seed" => "the seeds are the sweep's own (`seeds_per_trial` in [sweep])",
        "run.total_steps" => {
            "the budget is the scheduler's (the base config's total, rungs of halving)"
        }
        "run.name" | "run.out" => "each trial's directory is the sweep's (`--out`, `--name`)",
        "run.threads" => "results do not depend on the threads (`--threads`, `--jobs`)",
        "algo" => "one sweep trains one learner; sweep each learner apart",
        _ => return None,
    })
}

impl Space {
    /// Reads a space file's `text` (named `name` in messages), checking each domain, the
    /// settings and every key against `base`, the base config's resolved TOML.
    pub(crate) fn parse(text: &str, name: &str, base: &toml::Table) -> Result<Space, UsageError> {
        let fail = |why: String| UsageError(format!("space {name}: {why}"));
        let file: SpaceFile = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| {
                    let n = text[..s.start].matches('\n').count();
                    let shown = text.lines().nth(n).unwrap_or("").trim();
                    format!(" (line {}: `{shown}`)", n + 1)
                })
                .unwrap_or_default();
            fail(format!("{}{line}", e.message().trim()))
        })?;
        let mut keys = BTreeMap::new();
        flatten(&file.space, "", &mut keys).map_err(fail)?;
        if keys.is_empty() {
            return Err(fail(
                "no keys to sweep; add e.g. [space] \"ppo.lr\" = { log_uniform = [1e-5, 1e-3] }"
                    .into(),
            ));
        }
        if keys.len() > MAX_KEYS {
            return Err(fail(format!(
                "{} keys; a space sweeps at most {MAX_KEYS}",
                keys.len()
            )));
        }
        let mut domains = BTreeMap::new();
        for (key, value) in keys {
            let at = |why: String| fail(format!("key `{key}`: {why}"));
            if let Some(why) = unsweepable(&key) {
                return Err(at(format!("cannot be swept: {why}")));
            }
            let Some(current) = lookup(base, &key) else {
                return Err(at(format!(
                    "no such key in the base config (a {} config); see `walker config show` \
                     for its keys",
                    base.get("algo").and_then(|a| a.as_str()).unwrap_or("?")
                )));
            };
            if current.is_table() {
                return Err(at(
                    "is a section, not a key; sweep the keys inside it".into()
                ));
            }
            let domain = Domain::parse(&key, &value).map_err(&at)?;
            if matches!(current, toml::Value::Integer(_))
                && matches!(domain, Domain::Uniform(..) | Domain::LogUniform(..))
            {
                return Err(at(
                    "holds a whole number: use int_uniform or log_int, not a real range".into(),
                ));
            }
            if !matches!(current, toml::Value::Integer(_) | toml::Value::Float(_))
                && !matches!(domain, Domain::Choice(_))
            {
                return Err(at(format!(
                    "holds {}, not a number: use choice = [...]",
                    current.type_str()
                )));
            }
            domains.insert(key, domain);
        }
        let s = &file.sweep;
        let range = |what: &str, v: u64, lo: u64, hi: u64| {
            if v < lo || v > hi {
                Err(fail(format!(
                    "[sweep] {what} = {v}: give a whole number in [{lo}, {hi}]"
                )))
            } else {
                Ok(())
            }
        };
        if let Some(t) = s.trials {
            range("trials", t as u64, 1, MAX_TRIALS as u64)?;
        }
        range(
            "seeds_per_trial",
            s.seeds_per_trial as u64,
            1,
            MAX_SEEDS_PER_TRIAL as u64,
        )?;
        range("batch", s.batch as u64, 1, MAX_TRIALS as u64)?;
        range(
            "startup_trials",
            s.startup_trials as u64,
            1,
            MAX_TRIALS as u64,
        )?;
        range("candidates", s.candidates as u64, 1, 10_000)?;
        range("grid_points", s.grid_points as u64, 1, 1000)?;
        range("reduction_factor", s.reduction_factor, 2, 1000)?;
        range("min_steps", s.min_steps, 1, 1_000_000_000_000)?;
        if s.objective.is_empty() || s.objective.contains([',', '\n']) {
            return Err(fail(format!(
                "[sweep] objective = {:?} is no metrics.csv column name",
                s.objective
            )));
        }
        range("interval", s.interval, 1, 1_000_000_000_000)?;
        if !(s.quantile > 0.0 && s.quantile <= 0.5) {
            return Err(fail(format!(
                "[sweep] quantile = {}: give a fraction in (0, 0.5] (the bottom quantile copies \
                 the top one, so the two may not overlap)",
                s.quantile
            )));
        }
        if !(0.0..=1.0).contains(&s.resample_probability) {
            return Err(fail(format!(
                "[sweep] resample_probability = {}: give a probability in [0, 1]",
                s.resample_probability
            )));
        }
        if s.scheduler == SchedulerKind::Pbt {
            // Every key is changed mid-run, by `train --resume` with the key set.
            for key in domains.keys() {
                crate::config::resumable(key).map_err(|why| {
                    fail(format!(
                        "key `{key}`: scheduler = \"pbt\" changes its keys mid-run, and {why}; \
                         sweep `{key}` with \"halving\" or \"none\""
                    ))
                })?;
            }
        }
        Ok(Space {
            settings: file.sweep,
            keys: domains,
        })
    }

    /// The grid's size: the product of every key's number of values (saturating).
    pub(crate) fn grid_size(&self) -> usize {
        self.keys
            .values()
            .map(|d| d.grid(self.settings.grid_points).len())
            .fold(1usize, |a, n| a.saturating_mul(n))
    }

    /// Trial `i` of the grid: the keys' values in mixed radix, the last key fastest.
    pub(crate) fn grid_point(&self, mut i: usize) -> Params {
        let axes: Vec<(&String, Vec<toml::Value>)> = self
            .keys
            .iter()
            .map(|(k, d)| (k, d.grid(self.settings.grid_points)))
            .collect();
        let mut out = Params::new();
        for (k, values) in axes.iter().rev() {
            out.insert((*k).clone(), values[i % values.len()].clone());
            i /= values.len();
        }
        out
    }
}

/// One trial's values: key → TOML value.
pub(crate) type Params = BTreeMap<String, toml::Value>;

/// `table`'s domains by dotted key: a table that holds a table is a section whose keys
/// continue the path; any other value is a domain (checked by [`Domain::parse`]).
fn flatten(
    table: &toml::Table,
    prefix: &str,
    out: &mut BTreeMap<String, toml::Value>,
) -> Result<(), String> {
    for (k, v) in table {
        let key = format!("{prefix}{k}");
        match v {
            toml::Value::Table(t) if t.values().any(toml::Value::is_table) => {
                flatten(t, &format!("{key}."), out)?
            }
            _ => {
                if out.insert(key.clone(), v.clone()).is_some() {
                    return Err(format!("key `{key}` is given twice"));
                }
            }
        }
    }
    Ok(())
}

/// The value at a dotted key of a TOML table.
pub(crate) fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut parts = key.split('.');
    let mut here = table.get(parts.next()?)?;
    for p in parts {
        here = here.as_table()?.get(p)?;
    }
    Some(here)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> toml::Table {
        crate::config::Config::default()
            .to_toml()
            .parse::<toml::Table>()
            .unwrap()
    }

    fn space(text: &str) -> Result<Space, String> {
        Space::parse(text, "s.toml", &base()).map_err(|e| e.0)
    }

    /// Hostile spaces are refused with one line naming the key and the fix.
    #[test]
    fn hostile_spaces_are_refused_by_name() {
        let cases = [
            (
                "[space]\n\"ppo.epochs\" = { choice = [] }",
                "ppo.epochs",
                "empty choice",
            ),
            (
                "[space]\n\"ppo.lr\" = { uniform = [2, 1] }",
                "ppo.lr",
                "lo > hi",
            ),
            (
                "[space]\n\"ppo.lr\" = { log_uniform = [0, 1] }",
                "ppo.lr",
                "lo > 0",
            ),
            (
                "[space]\n\"ppo.lr\" = { log_uniform = [-1, 1] }",
                "ppo.lr",
                "log",
            ),
            (
                "[space]\n\"ppo.nope\" = { uniform = [0, 1] }",
                "ppo.nope",
                "no such key",
            ),
            (
                "[space]\n\"run.seed\" = { int_uniform = [1, 9] }",
                "run.seed",
                "cannot be swept",
            ),
            (
                "[space]\n\"run.total_steps\" = { int_uniform = [1, 9] }",
                "run.total_steps",
                "cannot be swept",
            ),
            (
                "[space]\n\"ppo\" = { uniform = [0, 1] }",
                "`ppo`",
                "section",
            ),
            (
                "[space]\n\"ppo.epochs\" = { uniform = [1, 9] }",
                "ppo.epochs",
                "int_uniform",
            ),
            (
                "[space]\n\"ppo.lr\" = { normal = [1, 9] }",
                "ppo.lr",
                "no domain",
            ),
            (
                "[space]\n\"ppo.lr\" = { uniform = [1] }",
                "ppo.lr",
                "two finite numbers",
            ),
            (
                "[space]\n\"ppo.epochs\" = { int_uniform = [1.5, 9] }",
                "ppo.epochs",
                "whole numbers",
            ),
            (
                "[space]\n\"ppo.epochs\" = { choice = [1, 1] }",
                "ppo.epochs",
                "twice",
            ),
            (
                "[space]\n\"ppo.anneal_lr\" = { uniform = [0, 1] }",
                "ppo.anneal_lr",
                "choice",
            ),
            ("[space]\n", "", "no keys"),
            (
                "[sweep]\nsampler = \"bayes\"\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "",
                "sampler",
            ),
            (
                "[sweep]\ntrials = 0\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "trials",
                "[1, 10000]",
            ),
            (
                "[sweep]\nscheduler = \"pbt\"\n[space]\n\"ppo.epochs\" = { choice = [1, 2] }",
                "`ppo.epochs` cannot change mid-run",
                "ppo.lr, ppo.clip, ppo.ent_coef, ppo.vf_coef, ppo.max_grad_norm",
            ),
            (
                "[sweep]\nquantile = 0.6\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "quantile = 0.6",
                "(0, 0.5]",
            ),
            (
                "[sweep]\nquantile = 0.0\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "quantile = 0",
                "(0, 0.5]",
            ),
            (
                "[sweep]\nquantile = nan\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "quantile = NaN",
                "(0, 0.5]",
            ),
            (
                "[sweep]\nresample_probability = 1.5\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "resample_probability = 1.5",
                "[0, 1]",
            ),
            (
                "[sweep]\ninterval = 0\n[space]\n\"ppo.lr\" = { choice = [1e-4] }",
                "interval = 0",
                "[1, 1000000000000]",
            ),
        ];
        for (text, key, why) in cases {
            let e = space(text).unwrap_err();
            assert!(e.contains(key) && e.contains(why), "{text}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    /// Dotted keys may be quoted or written as sections; both name the same key.
    #[test]
    fn keys_are_dotted_paths() {
        let a = space("[space]\n\"ppo.lr\" = { log_uniform = [1e-5, 1e-3] }").unwrap();
        let b = space("[space.ppo]\nlr = { log_uniform = [1e-5, 1e-3] }").unwrap();
        assert_eq!(a.keys, b.keys);
        assert_eq!(a.keys["ppo.lr"], Domain::LogUniform(1e-5, 1e-3));
    }

    /// The grid enumerates every combination once, the last key fastest.
    #[test]
    fn the_grid_covers_every_combination() {
        let s = space(
            "[sweep]\ngrid_points = 3\n[space]\n\"ppo.epochs\" = { choice = [5, 10] }\n\
             \"ppo.lr\" = { log_uniform = [1e-5, 1e-3] }",
        )
        .unwrap();
        assert_eq!(s.grid_size(), 6);
        let all: Vec<Params> = (0..6).map(|i| s.grid_point(i)).collect();
        let lr = |p: &Params| p["ppo.lr"].as_float().unwrap();
        assert_eq!(lr(&all[0]), 1e-5);
        assert!((lr(&all[1]) - 1e-4).abs() < 1e-15);
        assert_eq!(lr(&all[2]), 1e-3);
        assert_eq!(all[0]["ppo.epochs"], toml::Value::Integer(5));
        assert_eq!(all[3]["ppo.epochs"], toml::Value::Integer(10));
        for i in 0..6 {
            for j in 0..i {
                assert_ne!(all[i], all[j]);
            }
        }
    }
}
