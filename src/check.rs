//! The one shape of a failed check, and the checks every config section shares.
//!
//! A check deep in a section knows the key path and the reason, but not the file or the line;
//! the config loader turns an [`Invalid`] into a located `config::ConfigError`.

/// A value that fails a check: the key path (`section.sub.key`), why, and a hint.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Invalid {
    pub(crate) key: String,
    pub(crate) reason: String,
    pub(crate) hint: Option<String>,
}

impl Invalid {
    pub(crate) fn new(key: impl Into<String>, reason: impl Into<String>) -> Invalid {
        Invalid {
            key: key.into(),
            reason: reason.into(),
            hint: None,
        }
    }

    /// The same failure with a suggestion of what to use instead.
    pub(crate) fn hint(self, hint: impl Into<String>) -> Invalid {
        Invalid {
            hint: Some(hint.into()),
            ..self
        }
    }
}

/// `Err` unless `v` is a finite number > 0.
pub(crate) fn positive(key: &str, v: f64) -> Result<(), Invalid> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

/// `Err` unless `v` is a finite number ≥ 0.
pub(crate) fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
    if v >= 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("must be a finite number ≥ 0, got {v}"),
        ))
    }
}

/// `Err` unless `v` is finite.
pub(crate) fn finite(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("must be a finite number, got {v}"),
        ))
    }
}

/// `Err` unless `v` is a number no larger than `max` in magnitude: finite, and not so large
/// that the sums it enters overflow (a reward weight of 1e300 makes every return infinite).
pub(crate) fn bounded(key: &str, v: f64, max: f64) -> Result<(), Invalid> {
    finite(key, v)?;
    if v.abs() <= max {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("must be between -{max:e} and {max:e}, got {v:e}"),
        ))
    }
}

/// `Err` unless `v ∈ [0, 1]`.
pub(crate) fn unit(key: &str, v: f64) -> Result<(), Invalid> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("must be in [0, 1], got {v}")))
    }
}

/// `Err` unless the count `v` is in `[1, max]`: every count has an upper bound, so no config
/// asks for more work or memory than a machine has before anything is allocated.
pub(crate) fn count(key: &str, v: u64, max: u64) -> Result<(), Invalid> {
    if (1..=max).contains(&v) {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("must be a whole number in [1, {max}], got {v}"),
        ))
    }
}

/// `Err` unless `parts` divides `batch`, suggesting the nearest divisor.
pub(crate) fn divides(key: &str, parts: usize, batch: usize, of: &str) -> Result<(), Invalid> {
    if parts > 0 && batch.is_multiple_of(parts) {
        return Ok(());
    }
    Err(Invalid::new(
        key,
        format!("must divide the batch of {batch} steps ({of})"),
    )
    .hint(format!(
        "try a divisor such as {}",
        nearest_divisor(batch, parts)
    )))
}

/// `Err` unless `[run] shards` parts of a minibatch of `minibatch` samples (`what`, e.g.
/// "a minibatch") leave none empty; `count_key` is the key whose lowering grows the minibatch.
pub(crate) fn shards_fit(
    shards: usize,
    minibatch: usize,
    what: &str,
    count_key: &str,
) -> Result<(), Invalid> {
    if shards <= minibatch {
        return Ok(());
    }
    Err(Invalid::new(
        "run.shards",
        format!("{shards} shards of {what} of {minibatch} samples would leave some empty"),
    )
    .hint(format!(
        "use at most {minibatch} shards, or fewer {count_key}"
    )))
}

/// The divisor of `n` nearest to `want` (the smaller on a tie), found in O(√n) steps, so a
/// huge batch gets its suggestion at once.
pub(crate) fn nearest_divisor(n: usize, want: usize) -> usize {
    let mut best = 1usize;
    let mut d = 1usize;
    while d <= n / d {
        if n.is_multiple_of(d) {
            for c in [d, n / d] {
                let (dc, db) = (c.abs_diff(want), best.abs_diff(want));
                if dc < db || (dc == db && c < best) {
                    best = c;
                }
            }
        }
        d += 1;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_divisor_prefers_the_closest() {
        assert_eq!(nearest_divisor(30, 7), 6);
        assert_eq!(nearest_divisor(2048, 32), 32);
        assert_eq!(nearest_divisor(7, 3), 1);
        assert_eq!(nearest_divisor(12, 5), 4);
        assert_eq!(nearest_divisor(1, 9), 1);
        // 8e9 steps per update: answered in about 90 000 trials, not 8e9.
        assert_eq!(nearest_divisor(8_000_000_000, 3), 2);
    }
}
