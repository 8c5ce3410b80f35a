//! The memory a run will need, estimated from its sizes before anything is allocated, and
//! refused past what the machine has — with the amount and the key to change.
//!
//! The estimate is deliberately rough (within a small factor of what walker allocates) and
//! only guards against configs that cannot fit: a width of 10⁸ or a billion envs is refused
//! in a millisecond instead of aborting minutes later in an allocator.

use crate::check::Invalid;

/// A failed check of a command-line flag (its `key` is the flag, e.g. `--resamples`), as the
/// one-line usage error a command returns: what, where, how to fix.
pub(crate) fn flag_error(e: Invalid) -> crate::error::UsageError {
    let hint = e.hint.map(|h| format!("; {h}")).unwrap_or_default();
    crate::error::UsageError(format!("{}: {}{hint}", e.key, e.reason))
}

/// One part of a run's memory, charged to the key that sizes it.
pub(crate) struct Need {
    pub(crate) key: &'static str,
    pub(crate) what: String,
    pub(crate) bytes: f64,
}

/// The bytes of physical memory a run may use: 90% of the machine's (`MemTotal` of
/// `/proc/meminfo`) or of the container's limit (cgroup v2 `memory.max`, v1
/// `memory.limit_in_bytes`) if that is lower, or 16 GiB where neither can be read.
pub(crate) fn machine_bytes() -> f64 {
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map(|kb| kb * 1024.0)
    });
    // "max" (v2) or a huge number (v1) mean no limit: they do not parse, or are above the total.
    let limit = [
        "/sys/fs/cgroup/memory.max",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes",
    ]
    .iter()
    .filter_map(|p| std::fs::read_to_string(p).ok()?.trim().parse::<f64>().ok())
    .fold(f64::INFINITY, f64::min);
    0.9 * total.unwrap_or(16.0 * GIB).min(limit)
}

const GIB: f64 = (1u64 << 30) as f64;

/// `Err` naming the largest part when the parts together need more than `limit` bytes.
pub(crate) fn fits(needs: &[Need], limit: f64) -> Result<(), Invalid> {
    let total: f64 = needs.iter().map(|n| n.bytes).sum();
    if total <= limit {
        return Ok(());
    }
    let worst = needs
        .iter()
        .max_by(|a, b| a.bytes.total_cmp(&b.bytes))
        .expect("a run needs memory for something");
    Err(Invalid::new(
        worst.key,
        format!(
            "this run would need about {} of memory ({} for {}), more than the {} walker may \
             use on this machine",
            size(total),
            size(worst.bytes),
            worst.what,
            size(limit)
        ),
    )
    .hint(format!("lower {}", worst.key)))
}

/// A byte count for people.
pub(crate) fn size(bytes: f64) -> String {
    if bytes >= GIB {
        format!("{:.1} GiB", bytes / GIB)
    } else {
        format!("{:.0} MiB", bytes / (1u64 << 20) as f64)
    }
}

/// The memory of a training run or an evaluation of `envs` simulations of `data_bytes` each,
/// batches of `batch` steps, networks of `params` parameters and `widths` summed layer
/// widths (every network of the agent).
pub(crate) fn run_needs(
    envs: usize,
    data_bytes: u64,
    batch: usize,
    (obs_dim, act_dim): (usize, usize),
    params: usize,
    widths: usize,
) -> Vec<Need> {
    let f = |x: usize| x as f64;
    vec![
        Need {
            key: "run.envs",
            what: format!("{envs} simulations"),
            bytes: f(envs) * (data_bytes as f64 + 8.0 * f(4 * obs_dim + 4 * act_dim)),
        },
        Need {
            key: "run.envs",
            what: format!("rollouts of {batch} steps"),
            bytes: 8.0 * f(batch) * f(3 * obs_dim + 3 * act_dim + 12),
        },
        Need {
            key: "policy.hidden",
            what: format!("{params} network parameters with their gradients and optimiser"),
            bytes: 8.0 * 8.0 * f(params),
        },
        Need {
            key: "policy.hidden",
            what: format!("activations of {batch} samples through layers {widths} wide"),
            bytes: 8.0 * 4.0 * f(batch) * f(widths),
        },
    ]
}

/// The most elementary steps (a score drawn, compared or summed) a bootstrap may take: some
/// ten seconds to a minute of one core. More is refused, naming the flag, rather than left to
/// run for hours.
pub(crate) const MAX_BOOTSTRAP_WORK: f64 = 1e10;

/// `Err` naming `flag` (`--resamples`) when `resamples` resamples of `work_per_resample` steps
/// each (see [`MAX_BOOTSTRAP_WORK`]), or their draws kept in memory (`kept_per_resample`
/// numbers each), are more than a machine should be asked for.
pub(crate) fn bootstrap_fits(
    flag: &'static str,
    resamples: usize,
    work_per_resample: f64,
    kept_per_resample: f64,
) -> Result<(), Invalid> {
    let r = resamples as f64;
    let work = r * work_per_resample;
    if work > MAX_BOOTSTRAP_WORK {
        let fit = (MAX_BOOTSTRAP_WORK / work_per_resample.max(1.0))
            .floor()
            .max(1.0);
        return Err(Invalid::new(
            flag,
            format!(
                "{resamples} bootstrap resamples of these scores would take about {work:.1e} \
                 steps (hours of work), more than the {MAX_BOOTSTRAP_WORK:.0e} walker allows"
            ),
        )
        .hint(format!(
            "use at most {fit:.0} resamples (2000 give intervals to a few percent), or fewer \
             runs, episodes or points"
        )));
    }
    fits(
        &[Need {
            key: flag,
            what: format!("the draws of {resamples} resamples"),
            bytes: 8.0 * r * kept_per_resample,
        }],
        machine_bytes(),
    )
}

/// The memory of `walker bench`: a pool of `envs` simulations of `data_bytes` each (made anew
/// for each measurement, one at a time), and one simulation per measuring thread.
pub(crate) fn bench_needs(envs: usize, data_bytes: u64, threads: usize) -> Vec<Need> {
    let f = |x: usize| x as f64;
    vec![
        Need {
            key: "--envs",
            what: format!("{envs} simulations in the pool"),
            bytes: f(envs) * (data_bytes as f64 + 8.0 * 64.0),
        },
        Need {
            key: "--threads",
            what: format!("a simulation for each of {threads} threads"),
            bytes: f(threads) * data_bytes as f64,
        },
    ]
}

/// The memory of a render of frames `width` × `height` pixels: the RGB frames in flight between
/// the drawing and the encoding thread (two queued, three spare, one being drawn, one being
/// encoded), GL's offscreen buffers (colour and depth, multisampled four times at most) and
/// the encoder's own copy (palette indices, or YUV planes).
pub(crate) fn render_needs(width: usize, height: usize) -> Vec<Need> {
    let px = width as f64 * height as f64;
    vec![
        Need {
            key: "--width",
            what: format!("frames of {width}×{height} pixels in flight"),
            bytes: 7.0 * 3.0 * px,
        },
        Need {
            key: "--width",
            what: format!("offscreen GL buffers of {width}×{height}"),
            bytes: 4.0 * 8.0 * px,
        },
        Need {
            key: "--width",
            what: "the encoder's copy of a frame".into(),
            bytes: 2.0 * px,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 28: a policy search keeps no rollout, so a long horizon is not charged as one
    /// (it was refused as "lower policy.hidden"), and its test policies, a parameter vector
    /// each, are charged to `fd.directions`.
    #[test]
    fn issue_28_a_policy_search_is_charged_for_its_test_policies() {
        use crate::config::{prepare, RunHome, Source, ARS_CONFIG};
        let plan = |text: &str| {
            let source = Source::text(text, "ars");
            prepare(source.parse().unwrap(), &source, RunHome::Fresh).map(|_| ())
        };
        let long = ARS_CONFIG.replace("horizon = 1000 ", "horizon = 1000000 ");
        assert!(long.contains("horizon = 1000000 "));
        plan(&long).unwrap();
        let wide = ARS_CONFIG
            .replace("kind = \"linear\"", "kind = \"mlp\"")
            .replace("hidden = [64, 64] ", "hidden = [4096, 4096] ")
            .replace("directions = 40 ", "directions = 100000 ");
        let e = plan(&wide).unwrap_err().to_string();
        assert!(
            e.contains("fd.directions") && e.contains("test policies"),
            "{e}"
        );
        let need = crate::algo::fd::FdConfig {
            directions: 100_000,
            ..Default::default()
        }
        .test_policy_need(5_000);
        // ARS: 2N test policies, a vector and a copy each, and N directions.
        assert_eq!(need.bytes, 8.0 * 5000.0 * (2.0 * 200_000.0 + 100_000.0));
    }

    /// The default run fits in a few MiB; a billion envs or a 10⁸-wide layer is refused,
    /// naming the key and the amount.
    #[test]
    fn absurd_sizes_are_refused_with_the_key_to_change() {
        let limit = 8.0 * GIB;
        let default = run_needs(8, 400_000, 16_384, (17, 6), 10_000, 256);
        let total: f64 = default.iter().map(|n| n.bytes).sum();
        assert!(total < 200.0 * 1024.0 * 1024.0, "{}", size(total));
        assert!(fits(&default, limit).is_ok());
        let e = fits(
            &run_needs(1_000_000_000, 400_000, 16, (17, 6), 10_000, 256),
            limit,
        )
        .unwrap_err();
        assert_eq!(e.key, "run.envs");
        assert!(e.reason.contains("GiB") && e.reason.contains("1000000000 simulations"));
        let wide = 17 * 100_000_000 + 100_000_000 * 6;
        let e = fits(
            &run_needs(8, 400_000, 2048, (17, 6), wide, 100_000_000),
            limit,
        )
        .unwrap_err();
        assert_eq!(e.key, "policy.hidden");
        assert_eq!(e.hint.as_deref(), Some("lower policy.hidden"));
    }
}
