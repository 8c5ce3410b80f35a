//! `sweep.json`, the ranked table and `best.toml`: what a sweep tried, how each trial scored
//! at each rung, what each rung decided, and the ranking.
//!
//! The record holds nothing that depends on the machine or the clock (no wall times, no
//! absolute paths), so the same sweep gives the same bytes for any `--jobs` or ranks.

use serde::{Deserialize, Serialize};

use super::pbt::Exploit;
use super::space::{Direction, Params, SamplerKind, SchedulerKind, Settings};

/// A trial's objective at one rung: the mean over its seeds, and each seed's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Score {
    /// The rung's budget in env steps.
    pub steps: u64,
    /// The mean of `seeds` (NaN, written null, when a seed has none).
    pub objective: f64,
    pub seeds: Vec<f64>,
}

/// One trial: its directory (relative to the sweep's), its values and its scores by rung
/// (under PBT: a member, its current values, its scores by generation and its schedule).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Trial {
    pub trial: usize,
    pub dir: String,
    pub params: Params,
    pub scores: Vec<Score>,
    /// PBT: the values the member trained with from each env step on, and whom it copied
    /// there (none at step 0).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub schedule: Vec<Segment>,
}

/// PBT: from `steps` on, a member trained with `params`, on the checkpoint it copied from
/// member `copied` (if it copied).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Segment {
    pub steps: u64,
    pub copied: Option<usize>,
    pub params: Params,
}

/// PBT: one generation's end — the members ranked there, and who copied whom. Its presence in
/// `sweep.json` says the copies were made (a resumed sweep does not make them again).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Generation {
    pub generation: usize,
    pub steps: u64,
    /// Members best first by their objective at `steps`.
    pub ranking: Vec<usize>,
    pub exploits: Vec<Exploit>,
}

/// PBT's settings, as sweep.json records them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct PbtSettings {
    /// A generation's env steps (the interval rounded up to whole updates).
    pub generation_steps: u64,
    pub quantile: f64,
    pub resample_probability: f64,
}

/// What a rung of successive halving trained and whom it promoted.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Rung {
    pub steps: u64,
    pub trials: Vec<usize>,
    pub promoted: Vec<usize>,
}

/// `sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Record {
    pub name: String,
    /// "running" until the last rung has trained, then "done".
    pub status: &'static str,
    pub sampler: SamplerKind,
    pub scheduler: SchedulerKind,
    pub seed: u64,
    pub objective: String,
    pub direction: Direction,
    pub seeds_per_trial: usize,
    /// The `run.seed`s every trial trains.
    pub train_seeds: Vec<u64>,
    /// The rungs' budgets (one, the full budget, without halving; the generations' ends
    /// under PBT).
    pub budgets: Vec<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pbt: Option<PbtSettings>,
    pub trials: Vec<Trial>,
    pub rungs: Vec<Rung>,
    /// PBT: every generation's end but the last, in order.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub generations: Vec<Generation>,
    /// Trials best first: the furthest rung first, then by objective there, then trial order.
    pub ranking: Vec<usize>,
    pub best: Option<usize>,
}

impl Record {
    /// An empty record of a sweep with these settings.
    pub(crate) fn new(name: &str, s: &Settings, train_seeds: Vec<u64>, budgets: Vec<u64>) -> Self {
        Record {
            name: name.to_string(),
            status: "running",
            sampler: s.sampler,
            scheduler: s.scheduler,
            seed: s.seed,
            objective: s.objective.clone(),
            direction: s.direction,
            seeds_per_trial: s.seeds_per_trial,
            train_seeds,
            budgets,
            pbt: None,
            trials: Vec::new(),
            rungs: Vec::new(),
            generations: Vec::new(),
            ranking: Vec::new(),
            best: None,
        }
    }

    /// Ranks the trials (sets `ranking` and `best`).
    pub(crate) fn rank(&mut self) {
        let d = self.direction;
        let mut order: Vec<&Trial> = self
            .trials
            .iter()
            .filter(|t| !t.scores.is_empty())
            .collect();
        order.sort_by(|a, b| {
            let (sa, sb) = (a.scores.last().unwrap(), b.scores.last().unwrap());
            b.scores
                .len()
                .cmp(&a.scores.len())
                .then(d.loss(sa.objective).total_cmp(&d.loss(sb.objective)))
                .then(a.trial.cmp(&b.trial))
        });
        self.ranking = order.iter().map(|t| t.trial).collect();
        self.best = self.ranking.first().copied();
    }

    /// The record as pretty JSON, ended by a newline.
    pub(crate) fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("a record serialises");
        s.push('\n');
        s
    }

    /// The ranked table: rank, trial, objective at its furthest rung, that rung's steps, and
    /// every key's value. Plain text is short enough for a terminal: each key named by its last
    /// part where no other key shares it, values to three significant digits, a return to one
    /// decimal. Markdown is the complete table: full key names and [`number`]'s four digits.
    pub(crate) fn table(&self, markdown: bool) -> String {
        let keys: Vec<&String> = self
            .trials
            .first()
            .map(|t| t.params.keys().collect())
            .unwrap_or_default();
        let names: Vec<String> = if markdown {
            keys.iter().map(|k| k.to_string()).collect()
        } else {
            short_names(&keys)
        };
        let objective = |x: f64| match markdown {
            true => number(x),
            false if self.objective.contains("return") && x.is_finite() => format!("{x:.1}"),
            false => short_number(x),
        };
        let value = |v: &toml::Value| match (markdown, v) {
            (false, toml::Value::Float(x)) => short_number(*x),
            _ => value_text(v),
        };
        let mut rows = vec![{
            let mut h = vec![
                "rank".to_string(),
                "trial".to_string(),
                self.objective.clone(),
                "steps".to_string(),
            ];
            h.extend(names);
            h
        }];
        for (rank, &i) in self.ranking.iter().enumerate() {
            let t = &self.trials[i];
            let s = t.scores.last().expect("a ranked trial has a score");
            let mut r = vec![
                (rank + 1).to_string(),
                t.dir.clone(),
                objective(s.objective),
                s.steps.to_string(),
            ];
            r.extend(keys.iter().map(|k| value(&t.params[*k])));
            rows.push(r);
        }
        let widths: Vec<usize> = (0..rows[0].len())
            .map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
            .collect();
        let mut out = String::new();
        for (n, r) in rows.iter().enumerate() {
            let cells: Vec<String> = r
                .iter()
                .zip(&widths)
                .map(|(c, w)| format!("{c:<w$}"))
                .collect();
            if markdown {
                out.push_str(&format!("| {} |\n", cells.join(" | ")));
                if n == 0 {
                    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
                    out.push_str(&format!("| {} |\n", rule.join(" | ")));
                }
            } else {
                out.push_str(cells.join("  ").trim_end());
                out.push('\n');
            }
        }
        out
    }
}

/// Each key by the part after its last `.` (`ppo.lr` is `lr`), or whole where another key
/// ends the same way (`ppo.lr` and `nac.lr` stay so).
fn short_names(keys: &[&String]) -> Vec<String> {
    let last = |k: &str| k.rsplit('.').next().unwrap_or(k).to_string();
    keys.iter()
        .map(|k| {
            let l = last(k);
            let shared = keys.iter().filter(|o| last(o) == l).count() > 1;
            if shared {
                k.to_string()
            } else {
                l
            }
        })
        .collect()
}

/// A number for the plain table: three significant digits, scientific when small or large.
fn short_number(x: f64) -> String {
    if !x.is_finite() {
        return "–".into();
    }
    if x != 0.0 && (x.abs() < 1e-2 || x.abs() >= 1e5) {
        return format!("{x:.2e}");
    }
    let magnitude = if x == 0.0 {
        0
    } else {
        x.abs().log10().floor() as i32
    };
    let decimals = (2 - magnitude).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A number for the table: four significant digits, scientific when small or large.
pub(crate) fn number(x: f64) -> String {
    if !x.is_finite() {
        return "–".into();
    }
    if x != 0.0 && (x.abs() < 1e-2 || x.abs() >= 1e5) {
        format!("{x:.3e}")
    } else {
        let s = format!("{x:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

/// A key's value for the table and the plots.
pub(crate) fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) => number(*x),
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(i: usize, scores: &[(u64, f64)]) -> Trial {
        Trial {
            trial: i,
            dir: format!("trial-{i:03}"),
            params: [(
                "ppo.lr".to_string(),
                toml::Value::Float(1e-4 * (i + 1) as f64),
            )]
            .into_iter()
            .collect(),
            scores: scores
                .iter()
                .map(|&(steps, objective)| Score {
                    steps,
                    objective,
                    seeds: vec![objective],
                })
                .collect(),
            schedule: Vec::new(),
        }
    }

    /// The furthest rung ranks first, then the objective there, then trial order; the table
    /// lists them so, in both spellings.
    #[test]
    fn the_ranking_puts_the_furthest_rung_first() {
        let mut r = Record::new("s", &Settings::default(), vec![1], vec![10, 30]);
        r.trials = vec![
            trial(0, &[(10, 50.0)]),
            trial(1, &[(10, 20.0), (30, 5.0)]),
            trial(2, &[(10, 40.0), (30, 7.0)]),
            trial(3, &[(10, f64::NAN)]),
        ];
        r.rank();
        assert_eq!(r.ranking, [2, 1, 0, 3]);
        assert_eq!(r.best, Some(2));
        let plain = r.table(false);
        let lines: Vec<&str> = plain.lines().collect();
        assert!(lines[0].starts_with("rank  trial"), "{plain}");
        assert!(lines[1].starts_with("1     trial-002  7"), "{plain}");
        let md = r.table(true);
        assert!(md.lines().nth(1).unwrap().starts_with("| ----"), "{md}");
        assert_eq!(md.lines().count(), 6);
        assert!(r.to_json().contains("\"objective\": null"));
    }

    /// A typical space of four keys fits 100 columns in plain text: keys by their last part,
    /// values to three digits, the return to one decimal; markdown keeps every name and digit.
    /// Keys that end alike keep their whole names.
    #[test]
    fn the_plain_table_is_short_and_the_markdown_complete() {
        let mut r = Record::new("s", &Settings::default(), vec![1], vec![1_000_000]);
        let params = |lr: f64, clip: f64| -> Params {
            [
                ("ppo.lr", toml::Value::Float(lr)),
                ("ppo.clip", toml::Value::Float(clip)),
                ("policy.log_std_init", toml::Value::Float(-0.123456)),
                ("ppo.minibatches", toml::Value::Integer(32)),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect()
        };
        r.trials = (0..12)
            .map(|i| {
                let mut t = trial(i, &[(1_000_000, 1234.56789 - i as f64 * 7.8846)]);
                t.params = params(3.16227766e-4 * (i + 1) as f64, 0.123456 + i as f64 * 0.01);
                t
            })
            .collect();
        r.rank();
        let plain = r.table(false);
        assert!(plain.lines().all(|l| l.chars().count() <= 100), "{plain}");
        let head: Vec<&str> = plain.lines().next().unwrap().split_whitespace().collect();
        assert_eq!(
            head,
            [
                "rank",
                "trial",
                "return_mean",
                "steps",
                "log_std_init",
                "clip",
                "lr",
                "minibatches"
            ]
        );
        let first: Vec<&str> = plain.lines().nth(1).unwrap().split_whitespace().collect();
        assert_eq!(
            first,
            [
                "1",
                "trial-000",
                "1234.6",
                "1000000",
                "-0.123",
                "0.123",
                "3.16e-4",
                "32"
            ]
        );
        let md = r.table(true);
        let md_head = md.lines().next().unwrap();
        for key in [
            "ppo.clip",
            "ppo.lr",
            "ppo.minibatches",
            "policy.log_std_init",
        ] {
            assert!(md_head.contains(key), "{md}");
        }
        assert!(md.lines().nth(2).unwrap().contains("| 1234.5679 "), "{md}");
        assert!(md.lines().nth(2).unwrap().contains("| 3.162e-4 "), "{md}");

        r.trials[0]
            .params
            .insert("nac.lr".into(), toml::Value::Float(0.5));
        for t in &mut r.trials[1..] {
            t.params.insert("nac.lr".into(), toml::Value::Float(0.5));
        }
        let head = r.table(false).lines().next().unwrap().to_string();
        assert!(
            head.contains(" nac.lr ") && head.contains(" ppo.lr "),
            "{head}"
        );
        assert!(head.contains(" clip "), "{head}");
    }
}
