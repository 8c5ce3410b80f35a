//! Population-based training (Jaderberg et al. 2017, "Population Based Training of Neural
//! Networks"), in its synchronous form (docs/sweep.md §7).
//!
//! The population trains in generations. At each generation's end the members are ranked by
//! their objective there; the bottom quantile each copy a top-quantile member's checkpoint
//! (*exploit*) and then perturb or redraw that member's values (*explore*). Every decision of
//! a generation comes from one random stream, `(seed, Sweep, GENERATION_STREAM + g)`, drawn
//! in member order, so it depends on the objectives and the sweep's seed alone, never on which
//! member finished first.

use serde::{Deserialize, Serialize};

use super::space::{Direction, Domain, Params, Space};
use crate::rng::{Rng, Stream};

/// The first index of the generations' streams in the sweep's stream: past every trial's own
/// stream (a trial's index is its number, below `MAX_TRIALS`).
const GENERATION_STREAM: u64 = 1 << 32;

/// The most generations one sweep trains (sweep.json, rewritten at each, grows with them).
pub(crate) const MAX_GENERATIONS: usize = 1000;

/// The generations' ends in env steps: every `interval` rounded up to whole updates of
/// `batch` steps, while below `total` (itself whole updates), then `total`.
pub(crate) fn boundaries(interval: u64, batch: u64, total: u64) -> Vec<u64> {
    let every = interval.div_ceil(batch).max(1).saturating_mul(batch);
    let mut out = Vec::new();
    let mut b = every;
    while b < total && out.len() < MAX_GENERATIONS {
        out.push(b);
        b = b.saturating_add(every);
    }
    out.push(total);
    out
}

/// How many members copy at a generation's end, and how many are copied from: `⌈n·q⌉`, at
/// most `⌊n/2⌋` (the two sets never overlap).
pub(crate) fn quantile_size(n: usize, quantile: f64) -> usize {
    ((n as f64 * quantile).ceil() as usize).min(n / 2)
}

/// One member's move at a generation's end: it copies `from`'s checkpoint and trains on with
/// `params` (`from`'s values, explored).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Exploit {
    pub member: usize,
    pub from: usize,
    pub params: Params,
}

/// Generation `generation`'s decisions. `objectives` are the members' objectives at its end
/// (member order, NaN for none) and `current` their values; the members ranked best first
/// (ties and NaN by member order, as halving ranks them) and each bottom member's move, in
/// member order.
///
/// With k = [`quantile_size`], the bottom k members take turns in member order; each draws,
/// from the generation's stream, the top-k member it copies (uniformly, the top k in member
/// order), then explores each key in key order: with probability `resample_probability` a
/// fresh draw from the key's domain, else `from`'s value times 0.8 or 1.2 (even odds;
/// [`perturb`]).
pub(crate) fn exploit_explore(
    space: &Space,
    generation: usize,
    objectives: &[f64],
    current: &[Params],
) -> (Vec<usize>, Vec<Exploit>) {
    let s = &space.settings;
    let ranking = rank(objectives, s.direction);
    let k = quantile_size(objectives.len(), s.quantile);
    let mut top = ranking[..k].to_vec();
    let mut bottom = ranking[ranking.len() - k..].to_vec();
    top.sort_unstable();
    bottom.sort_unstable();
    let mut rng = Rng::new(s.seed, Stream::Sweep, GENERATION_STREAM + generation as u64);
    let moves = bottom
        .into_iter()
        .map(|member| {
            let from = top[rng.below(k as u64) as usize];
            let params = space
                .keys
                .iter()
                .map(|(key, domain)| {
                    let value = if rng.uniform() < s.resample_probability {
                        domain.draw(&mut rng)
                    } else {
                        let factor = if rng.uniform() < 0.5 { 0.8 } else { 1.2 };
                        perturb(domain, &current[from][key], factor)
                    };
                    (key.clone(), value)
                })
                .collect();
            Exploit {
                member,
                from,
                params,
            }
        })
        .collect();
    (ranking, moves)
}

/// Members best first: by objective in `direction`, a missing (NaN) one last, ties by member.
fn rank(objectives: &[f64], direction: Direction) -> Vec<usize> {
    let mut order: Vec<usize> = (0..objectives.len()).collect();
    order.sort_by(|&a, &b| {
        direction
            .loss(objectives[a])
            .total_cmp(&direction.loss(objectives[b]))
            .then(a.cmp(&b))
    });
    order
}

/// `value` times `factor`, kept in `domain`: a real clamped to `[lo, hi]`, a whole number
/// rounded, then clamped; a choice moves one value down the list for a factor below 1 and
/// one up for a factor above (staying at the ends).
pub(crate) fn perturb(domain: &Domain, value: &toml::Value, factor: f64) -> toml::Value {
    let x = match value {
        toml::Value::Float(x) => *x,
        toml::Value::Integer(i) => *i as f64,
        _ => f64::NAN,
    };
    match *domain {
        Domain::Uniform(lo, hi) | Domain::LogUniform(lo, hi) => {
            toml::Value::Float((x * factor).clamp(lo, hi))
        }
        Domain::IntUniform(lo, hi) | Domain::LogInt(lo, hi) => {
            toml::Value::Integer(((x * factor).round() as i64).clamp(lo, hi))
        }
        Domain::Choice(ref values) => {
            let i = values.iter().position(|v| v == value).unwrap_or(0);
            let j = if factor < 1.0 {
                i.saturating_sub(1)
            } else {
                (i + 1).min(values.len() - 1)
            };
            values[j].clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space(settings: &str) -> Space {
        let text = format!(
            "[sweep]\nscheduler = \"pbt\"\nseed = 7\n{settings}\n[space]\n\
             \"ppo.lr\" = {{ log_uniform = [1e-4, 1e-3] }}\n\
             \"ppo.clip\" = {{ choice = [0.1, 0.2, 0.3] }}\n"
        );
        let base = crate::config::Config::default()
            .to_toml()
            .parse::<toml::Table>()
            .unwrap();
        Space::parse(&text, "s.toml", &base).unwrap()
    }

    fn params(lr: f64, clip: f64) -> Params {
        [
            ("ppo.clip".to_string(), toml::Value::Float(clip)),
            ("ppo.lr".to_string(), toml::Value::Float(lr)),
        ]
        .into_iter()
        .collect()
    }

    /// Generations end every interval rounded up to whole updates, the last at the budget.
    #[test]
    fn generations_end_at_whole_updates() {
        assert_eq!(boundaries(256, 128, 1024), [256, 512, 768, 1024]);
        // 300 steps are rounded up to 3 updates of 128.
        assert_eq!(boundaries(300, 128, 1024), [384, 768, 1024]);
        assert_eq!(boundaries(5000, 128, 1024), [1024]);
        assert_eq!(boundaries(1, 128, 256), [128, 256]);
        assert_eq!(quantile_size(4, 0.25), 1);
        assert_eq!(quantile_size(8, 0.25), 2);
        assert_eq!(quantile_size(10, 0.25), 3);
        assert_eq!(quantile_size(3, 0.5), 1);
        assert_eq!(quantile_size(2, 0.1), 1);
    }

    /// A value times 0.8 or 1.2 stays in its domain; a choice steps to its neighbour.
    #[test]
    fn perturbations_stay_in_the_domain() {
        let f = toml::Value::Float;
        let lr = Domain::LogUniform(1e-4, 1e-3);
        assert_eq!(perturb(&lr, &f(5e-4), 0.8), f(5e-4 * 0.8));
        assert_eq!(perturb(&lr, &f(5e-4), 1.2), f(5e-4 * 1.2));
        assert_eq!(perturb(&lr, &f(9e-4), 1.2), f(1e-3));
        assert_eq!(perturb(&lr, &f(1.1e-4), 0.8), f(1e-4));
        let n = Domain::IntUniform(1, 10);
        let i = toml::Value::Integer;
        // 7·0.8 = 5.6 → 6; 7·1.2 = 8.4 → 8; 9·1.2 = 10.8 → 11 → 10; 1·0.8 = 0.8 → 1.
        assert_eq!(perturb(&n, &i(7), 0.8), i(6));
        assert_eq!(perturb(&n, &i(7), 1.2), i(8));
        assert_eq!(perturb(&n, &i(9), 1.2), i(10));
        assert_eq!(perturb(&n, &i(1), 0.8), i(1));
        let c = Domain::Choice(vec![f(0.1), f(0.2), f(0.3)]);
        assert_eq!(perturb(&c, &f(0.2), 0.8), f(0.1));
        assert_eq!(perturb(&c, &f(0.2), 1.2), f(0.3));
        assert_eq!(perturb(&c, &f(0.3), 1.2), f(0.3));
        assert_eq!(perturb(&c, &f(0.1), 0.8), f(0.1));
    }

    /// By hand: four members scoring 5, 9, 1 and 7 (maximised), quantile 0.25 — one copies,
    /// one is copied: member 2 (the worst, 1) copies member 1 (the best, 9). With no resampling
    /// member 2 takes member 1's values, each times 0.8 or 1.2 as the generation's stream says:
    /// after the draw of whom to copy (one of one), each key in key order (ppo.clip, then
    /// ppo.lr) spends a draw on "resample?" (never, at probability 0) and one on the factor
    /// (0.8 below ½). Minimising turns the ranking round: member 1 copies member 2.
    #[test]
    fn exploit_and_explore_by_hand() {
        let sp = space("resample_probability = 0.0");
        let current = vec![
            params(2e-4, 0.1),
            params(5e-4, 0.2),
            params(9e-4, 0.3),
            params(3e-4, 0.1),
        ];
        let (ranking, moves) = exploit_explore(&sp, 0, &[5.0, 9.0, 1.0, 7.0], &current);
        assert_eq!(ranking, [1, 3, 0, 2]);
        assert_eq!(moves.len(), 1);
        assert_eq!((moves[0].member, moves[0].from), (2, 1));
        // The generation's draws, in the documented order.
        let mut rng = Rng::new(7, Stream::Sweep, GENERATION_STREAM);
        assert_eq!(rng.below(1), 0);
        let mut factor = || {
            assert!(rng.uniform() >= 0.0); // the resample draw, never below 0
            if rng.uniform() < 0.5 {
                0.8
            } else {
                1.2
            }
        };
        let (f_clip, f_lr) = (factor(), factor());
        let clip = if f_clip < 1.0 { 0.1 } else { 0.3 };
        assert_eq!(moves[0].params, params(5e-4 * f_lr, clip));
        // Minimised: 1 is now the worst and 2 the best.
        let (ranking, moves) = exploit_explore(
            &space("resample_probability = 0.0\ndirection = \"minimize\""),
            0,
            &[5.0, 9.0, 1.0, 7.0],
            &current,
        );
        assert_eq!(ranking, [2, 0, 3, 1]);
        assert_eq!((moves[0].member, moves[0].from), (1, 2));
        let lr = moves[0].params["ppo.lr"].as_float().unwrap();
        // 9e-4 · 1.2 is clamped to the domain's 1e-3.
        assert!(lr == 9e-4 * 0.8 || lr == 1e-3, "{lr}");
    }

    /// Eight members, quantile 0.25: the two worst copy the two best, each its own draw of
    /// whom (in member order); a missing objective is the worst; resampling always draws
    /// afresh from the domain; the same inputs decide the same, another generation may not.
    #[test]
    fn the_bottom_quantile_copies_the_top() {
        let sp = space("quantile = 0.25\nresample_probability = 1.0");
        let current: Vec<Params> = (0..8).map(|i| params(1e-4 * (i + 1) as f64, 0.2)).collect();
        let y = [3.0, f64::NAN, 8.0, 2.0, 5.0, 9.0, 4.0, 6.0];
        let (ranking, moves) = exploit_explore(&sp, 3, &y, &current);
        assert_eq!(ranking, [5, 2, 7, 4, 6, 0, 3, 1]);
        let who: Vec<usize> = moves.iter().map(|m| m.member).collect();
        assert_eq!(who, [1, 3]);
        // Member 1 draws first, then member 3; each resamples both keys, clip then lr.
        let mut rng = Rng::new(7, Stream::Sweep, GENERATION_STREAM + 3);
        for m in &moves {
            assert_eq!(m.from, [2, 5][rng.below(2) as usize]);
            for key in ["ppo.clip", "ppo.lr"] {
                assert!(rng.uniform() < 1.0);
                assert_eq!(m.params[key], sp.keys[key].draw(&mut rng), "{key}");
            }
        }
        assert_eq!(exploit_explore(&sp, 3, &y, &current).1, moves);
        let lr = |g: usize| {
            exploit_explore(&sp, g, &y, &current).1[0].params["ppo.lr"]
                .as_float()
                .unwrap()
        };
        assert!((0..8).any(|g| lr(g) != lr(3)));
        for g in 0..8 {
            assert!((1e-4..=1e-3).contains(&lr(g)));
        }
    }
}
