//! `--steps` as the configs write a count of env steps.

/// A count of env steps as the configs write it: `1000000`, `1_000_000` or `1e6` (issue 27
/// #16: only the first was accepted).
pub(super) fn parse_steps(s: &str) -> Result<u64, String> {
    let plain = s.trim().replace('_', "");
    let fail = || {
        format!("`{s}` is not a whole number of env steps; write e.g. 1000000, 1_000_000 or 1e6")
    };
    if !plain.is_empty() && plain.chars().all(|c| c.is_ascii_digit()) {
        return plain.parse().map_err(|_| fail());
    }
    // Scientific notation, taken only when it names a whole number exactly.
    let x: f64 = plain.parse().map_err(|_| fail())?;
    if x.is_finite()
        && x >= 0.0
        && x.fract() == 0.0
        && x < 2f64.powi(53)
        && plain.contains(['e', 'E'])
    {
        Ok(x as u64)
    } else {
        Err(fail())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 27 #16: `--steps 1e6` and `--steps 1_000_000` were refused.
    #[test]
    fn issue_27_16_steps_as_the_configs_write_them() {
        assert_eq!(parse_steps("1000000"), Ok(1_000_000));
        assert_eq!(parse_steps("1_000_000"), Ok(1_000_000));
        assert_eq!(parse_steps("1e6"), Ok(1_000_000));
        assert_eq!(parse_steps("2.5E5"), Ok(250_000));
        for bad in ["1.5", "-3", "1e-3", "ten", "", "1e30", "nan"] {
            assert!(parse_steps(bad).is_err(), "{bad}");
        }
    }
}
