//! The one shape of a config error, and the checks every section shares.
//!
//! A check deep in a learner's section knows the key path and the reason; only the config
//! loader knows the file and can find the line. So checks return [`Invalid`] (key path, reason,
//! hint), and [`Invalid::locate`] turns it into a [`ConfigError`] that names the file and line.

/// A config that cannot be used: which file, which line, which key, why, and what to do.
#[derive(Debug, thiserror::Error)]
pub struct ConfigError {
    pub file: String,
    pub line: Option<usize>,
    /// The key path, e.g. `nac.cg.iters`.
    pub key: Option<String>,
    pub reason: String,
    /// How to fix it, when the reason alone does not say.
    pub hint: Option<String>,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "config {}", self.file)?;
        if let Some(l) = self.line {
            write!(f, ", line {l}")?;
        }
        if let Some(k) = &self.key {
            write!(f, ", key `{k}`")?;
        }
        write!(f, ": {}", self.reason)?;
        if let Some(h) = &self.hint {
            write!(f, "; {h}")?;
        }
        Ok(())
    }
}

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

    /// The error for the config `text` read from `file`, with the line where the key is set
    /// (or where its section starts).
    pub(crate) fn locate(self, text: &str, file: &str) -> ConfigError {
        let (section, key) = self.key.rsplit_once('.').unwrap_or(("", &self.key));
        let line = locate(text, section, key).or_else(|| locate_section(text, &self.key));
        ConfigError {
            file: file.to_string(),
            line,
            key: Some(self.key),
            reason: self.reason,
            hint: self.hint,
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

/// `Err` unless `v ∈ [0, 1]`.
pub(crate) fn unit(key: &str, v: f64) -> Result<(), Invalid> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("must be in [0, 1], got {v}")))
    }
}

/// `Err` unless `v ≥ 1`.
pub(crate) fn at_least_one(key: &str, v: impl Into<u64>) -> Result<(), Invalid> {
    if v.into() >= 1 {
        Ok(())
    } else {
        Err(Invalid::new(key, "must be at least 1"))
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

/// The divisor of `n` nearest to `want`.
pub(crate) fn nearest_divisor(n: usize, want: usize) -> usize {
    (1..=n)
        .filter(|d| n.is_multiple_of(*d))
        .min_by_key(|&d| d.abs_diff(want))
        .unwrap_or(1)
}

/// The line of the first header of `[section]` or of one of its subsections (`[section.sub]`),
/// or of a dotted key that sets it.
pub(crate) fn locate_section(text: &str, section: &str) -> Option<usize> {
    text.lines()
        .position(|raw| {
            let line = raw.trim();
            line.strip_prefix('[').is_some_and(|h| {
                let name = h.trim_end_matches(']').trim();
                name == section || name.starts_with(&format!("{section}."))
            }) || line.split_once('=').is_some_and(|(k, _)| {
                let k = k.trim();
                k == section || k.starts_with(&format!("{section}."))
            })
        })
        .map(|i| i + 1)
}

/// 1-based line of byte offset `at`.
pub(crate) fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].matches('\n').count() + 1
}

/// The line where `key` is set inside `[section]` (or at top level when `section` is empty).
fn locate(text: &str, section: &str, key: &str) -> Option<usize> {
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(h) = line.strip_prefix('[') {
            current = h.trim_end_matches(']').trim().to_string();
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        if current == section && k.trim() == key {
            return Some(i + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A key path finds its line inside its (sub)section; a section without the key finds the
    /// section's header; the hint follows the reason.
    #[test]
    fn invalid_locates_key_and_section() {
        let text = "algo = \"nac\"\n[nac]\ngamma = 2\n[nac.cg]\niters = 0\n";
        let e = Invalid::new("nac.cg.iters", "must be in 1..=200, got 0").locate(text, "c.toml");
        assert_eq!(e.line, Some(5));
        assert_eq!(
            e.to_string(),
            "config c.toml, line 5, key `nac.cg.iters`: must be in 1..=200, got 0"
        );
        let e = Invalid::new("nac.gamma", "must be in [0, 1], got 2").locate(text, "c.toml");
        assert_eq!(e.line, Some(3));
        let e = Invalid::new("algo", "bad").locate(text, "c.toml");
        assert_eq!(e.line, Some(1));
        let e = divides("ppo.minibatches", 7, 30, "3 × 10")
            .unwrap_err()
            .locate("", "x");
        assert_eq!(
            e.to_string(),
            "config x, key `ppo.minibatches`: must divide the batch of 30 steps (3 × 10); \
             try a divisor such as 6"
        );
    }

    #[test]
    fn nearest_divisor_prefers_the_closest() {
        assert_eq!(nearest_divisor(30, 7), 6);
        assert_eq!(nearest_divisor(2048, 32), 32);
        assert_eq!(nearest_divisor(7, 3), 1);
    }
}
