//! A checkpoint's run counters, checked against each other and the run's plan before a resume
//! or an evaluation trusts them: a file whose counters cannot have come from its own run
//! (edited, corrupted, or another run's) is refused naming the field.

use super::{CheckpointError, TensorBag};

/// How a run's env steps follow from its updates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Steps {
    /// Every update takes exactly this many env steps (a rollout learner's batch).
    Every(u64),
    /// An iteration takes from 1 to this many (a policy search's episodes, which end early
    /// when the walker falls).
    AtMost(u64),
}

/// `Err` naming the metadata field unless the counters of `bag` can be those of a run whose
/// updates take `steps` env steps and which stops at `budget` env steps (the config's
/// `run.total_steps`, rounded up to whole updates; a policy search may overshoot it by one
/// iteration).
pub(crate) fn check_counters(
    bag: &TensorBag,
    steps: Steps,
    budget: u64,
) -> Result<(), CheckpointError> {
    let update: u64 = bag.meta_num("update")?;
    let env_steps: u64 = bag.meta_num("env_steps")?;
    let episodes: u64 = bag.meta_num("episodes")?;
    let diverged: u64 = bag.meta_num("diverged")?;
    let wall: f64 = bag.meta_num("wall_seconds")?;
    let best: f64 = bag.meta_num("best_return")?;
    let refuse = |field: &str, why: String| {
        bag.error(format!(
            "metadata `{field}` {why}: no run writes that, so the file was edited or corrupted — \
             use another checkpoint from the same run"
        ))
    };
    let (limit, per) = match steps {
        Steps::Every(b) => (budget, b),
        Steps::AtMost(b) => (budget.saturating_add(b), b),
    };
    if env_steps > limit {
        return Err(refuse(
            "env_steps",
            format!("= {env_steps} is beyond the run's {limit} env steps (its run.total_steps)"),
        ));
    }
    match steps {
        Steps::Every(b) if update.checked_mul(b) != Some(env_steps) => {
            return Err(refuse(
                "update",
                format!(
                    "= {update} disagrees with env_steps = {env_steps}: every update of this run \
                     takes {b} env steps"
                ),
            ))
        }
        Steps::AtMost(b)
            if env_steps < update || update.checked_mul(b).is_some_and(|m| env_steps > m) =>
        {
            return Err(refuse(
                "update",
                format!(
                    "= {update} disagrees with env_steps = {env_steps}: an iteration of this run \
                     takes from 1 to {per} env steps"
                ),
            ))
        }
        _ => {}
    }
    if episodes > env_steps {
        return Err(refuse(
            "episodes",
            format!("= {episodes} is more than its {env_steps} env steps"),
        ));
    }
    if diverged > episodes {
        return Err(refuse(
            "diverged",
            format!("= {diverged} is more than its {episodes} episodes"),
        ));
    }
    if !(wall.is_finite() && wall >= 0.0) {
        return Err(refuse("wall_seconds", format!("= {wall} is not a time")));
    }
    if best.is_nan() || best == f64::INFINITY {
        return Err(refuse("best_return", format!("= {best} is not a return")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bag(meta: &[(&str, &str)]) -> TensorBag {
        let mut b = TensorBag::new();
        for (k, v) in [
            ("update", "4"),
            ("env_steps", "512"),
            ("episodes", "3"),
            ("diverged", "0"),
            ("wall_seconds", "1.5"),
            ("best_return", "-inf"),
        ] {
            b.set_meta(k, v);
        }
        for (k, v) in meta {
            b.set_meta(k, v);
        }
        b
    }

    /// Issue 28: impossible counters are refused naming the field; a run's own are fine.
    #[test]
    fn issue_28_impossible_counters_are_refused_by_field() {
        let every = Steps::Every(128);
        check_counters(&bag(&[]), every, 512).unwrap();
        check_counters(
            &bag(&[("update", "0"), ("env_steps", "0"), ("episodes", "0")]),
            every,
            512,
        )
        .unwrap();
        let bad: &[(&[(&str, &str)], &str)] = &[
            (&[("env_steps", "18446744073709551615")], "env_steps"),
            (&[("env_steps", "640"), ("update", "5")], "env_steps"),
            (&[("update", "3")], "update"),
            (&[("update", "18446744073709551615")], "update"),
            (&[("episodes", "513")], "episodes"),
            (&[("diverged", "4")], "diverged"),
            (&[("wall_seconds", "nan")], "wall_seconds"),
            (&[("wall_seconds", "-1")], "wall_seconds"),
            (&[("best_return", "NaN")], "best_return"),
            (&[("env_steps", "-1")], "env_steps"),
        ];
        for (meta, field) in bad {
            let e = check_counters(&bag(meta), every, 512)
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{field}`")), "{meta:?}: {e}");
        }
        // A policy search: iterations of 1 to 100 steps, and one may overshoot the total.
        let search = Steps::AtMost(100);
        check_counters(&bag(&[("env_steps", "390")]), search, 300).unwrap();
        for (steps, field) in [("401", "env_steps"), ("3", "update")] {
            let meta: &[(&str, &str)] = &[("env_steps", steps), ("episodes", "1")];
            let e = check_counters(&bag(meta), search, 300)
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{field}`")), "{steps}: {e}");
        }
    }
}
