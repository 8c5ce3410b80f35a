//! The `--seeds` list: `1,2,3`, `1-5`, or both mixed (`1-3,7`).

use crate::error::UsageError;

/// The most seeds one `--seeds` names in all, over every list entry and range: each is a
/// training run of its own.
pub(crate) const MAX_SEEDS: u64 = 10_000;

/// The seeds a spec names, in the order written, each once.
pub(crate) fn parse(spec: &str) -> Result<Vec<u64>, UsageError> {
    let bad = |part: &str, why: &str| {
        UsageError(format!(
            "--seeds {spec:?}: {part:?} {why}; write seeds as a list and ranges, e.g. `1,2,3` or `1-5`"
        ))
    };
    let number = |part: &str, s: &str| {
        s.trim()
            .parse::<u64>()
            .map_err(|_| bad(part, "is not a seed"))
    };
    let mut seeds = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for part in spec.split(',') {
        let (lo, hi) = match part.split_once('-') {
            Some((a, b)) => (number(part, a)?, number(part, b)?),
            None => {
                let s = number(part, part)?;
                (s, s)
            }
        };
        if lo > hi {
            return Err(bad(part, "runs backwards"));
        }
        // The total is checked before any range is expanded, so no spec costs more than
        // MAX_SEEDS steps however its ranges add up.
        if hi - lo >= MAX_SEEDS || seeds.len() as u64 + (hi - lo) >= MAX_SEEDS {
            return Err(UsageError(format!(
                "--seeds {}: names more than {MAX_SEEDS} seeds in all (each is a training run); \
                 write at most {MAX_SEEDS} as a list and ranges, e.g. `1,2,3` or `1-5`",
                short(spec)
            )));
        }
        for s in lo..=hi {
            if seen.insert(s) {
                seeds.push(s);
            }
        }
    }
    Ok(seeds)
}

/// `spec`, cut to 60 characters for a message.
fn short(spec: &str) -> String {
    match spec.char_indices().nth(60) {
        Some((i, _)) => format!("{:?}…", &spec[..i]),
        None => format!("{spec:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_and_ranges_mix_and_repeat_once() {
        assert_eq!(parse("1,2,3").unwrap(), [1, 2, 3]);
        assert_eq!(parse("1-5").unwrap(), [1, 2, 3, 4, 5]);
        assert_eq!(parse("7, 1-3,2").unwrap(), [7, 1, 2, 3]);
        assert_eq!(parse("4-4").unwrap(), [4]);
    }

    /// Issue 28: the cap is on the total, not per range: ten ranges of 10 000 seeds are
    /// refused at once, as is one range past the cap; 10 000 in all are fine.
    #[test]
    fn issue_28_the_seed_cap_counts_every_range() {
        let ten: Vec<String> = (0..10)
            .map(|i| format!("{}-{}", i * 10_000, i * 10_000 + 9_999))
            .collect();
        let t = std::time::Instant::now();
        let e = parse(&ten.join(",")).unwrap_err().to_string();
        assert!(t.elapsed().as_secs_f64() < 1.0);
        assert!(
            e.contains("--seeds") && e.contains("10000 seeds in all"),
            "{e}"
        );
        let e = parse("1-5000,6000-11000").unwrap_err().to_string();
        assert!(e.contains("in all"), "{e}");
        assert_eq!(parse("0-4999,5000-9999").unwrap().len(), 10_000);
        assert!(parse("0-4999,5000-10000").is_err());
        // Repeats count once.
        assert_eq!(parse("1-3,1-3,2").unwrap(), [1, 2, 3]);
    }

    #[test]
    fn bad_specs_say_how_to_write_one() {
        for spec in ["", "1,,2", "a", "5-1", "1-", "-3", "0-99999"] {
            let e = parse(spec).unwrap_err().to_string();
            assert!(e.contains("e.g. `1,2,3` or `1-5`"), "{spec}: {e}");
        }
    }
}
