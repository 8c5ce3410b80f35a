//! One bound per number: every numeric flag of a command has its range here, once.
//!
//! Each [`Bound`] is the flag's clap value parser (so an out-of-range value is refused while
//! the command line is parsed, before anything is loaded, allocated or started) and its
//! documentation: [`document`] appends every range to its flag's `--help` line and man page
//! entry. A flag added without a bound fails `every_numeric_flag_has_a_bound`.
//!
//! The ranges are wide enough for any real use and narrow enough that the work or memory a
//! value implies is what a machine has; what a value implies together with others (frames of a
//! video, bootstrap draws, a bench's time per measurement) is checked by the command with the
//! memory budget (`crate::budget`).

use std::ffi::OsStr;
use std::fmt::Display;
use std::str::FromStr;

use clap::builder::TypedValueParser;

/// A number a flag accepts.
pub(crate) trait Number:
    Copy + PartialOrd + Display + FromStr + Send + Sync + 'static
{
    /// "a whole number" or "a number".
    const KIND: &'static str;
    fn ok(self) -> bool;
    /// Whether `text` names a value in `[min, max]`, decided without `T`'s own parser (the
    /// property tests' oracle): whole numbers through u128, reals through f64.
    #[cfg(test)]
    fn within(text: &str, min: Self, max: Self) -> bool;
}

#[cfg(test)]
fn whole_within(text: &str, min: u128, max: u128) -> bool {
    text.trim()
        .parse::<u128>()
        .is_ok_and(|v| (min..=max).contains(&v))
}

impl Number for u64 {
    const KIND: &'static str = "a whole number";
    fn ok(self) -> bool {
        true
    }
    #[cfg(test)]
    fn within(text: &str, min: Self, max: Self) -> bool {
        whole_within(text, min.into(), max.into())
    }
}

impl Number for usize {
    const KIND: &'static str = "a whole number";
    fn ok(self) -> bool {
        true
    }
    #[cfg(test)]
    fn within(text: &str, min: Self, max: Self) -> bool {
        whole_within(text, min as u128, max as u128)
    }
}

impl Number for f64 {
    const KIND: &'static str = "a number";
    fn ok(self) -> bool {
        self.is_finite()
    }
    #[cfg(test)]
    fn within(text: &str, min: Self, max: Self) -> bool {
        text.trim()
            .parse::<f64>()
            .is_ok_and(|v| v.is_finite() && (min..=max).contains(&v))
    }
}

/// The range of one flag of one command: `min ≤ value ≤ max`, and why it ends there.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bound<T> {
    /// The commands (`bench`; several for a flag they share) and the flag's id (`seconds`,
    /// written `--seconds`).
    pub(crate) cmds: &'static [&'static str],
    pub(crate) flag: &'static str,
    pub(crate) min: T,
    pub(crate) max: T,
    /// What the value sizes, and so why the range ends where it does.
    pub(crate) why: &'static str,
}

impl<T: Number> Bound<T> {
    /// `--flag`, as written on the command line.
    fn name(&self) -> String {
        format!("--{}", self.flag.replace('_', "-"))
    }

    /// `[min, max]`, with the whole u64 range written as such.
    fn range(&self) -> String {
        format!("[{}, {}]", self.min, self.max)
    }

    /// The value of `text`, or why it is refused: what, the flag, the range and its reason.
    pub(crate) fn parse(&self, text: &str) -> Result<T, String> {
        let refuse = |what: String| {
            format!(
                "{} {text}: {what}; give {} in {} ({})",
                self.name(),
                T::KIND,
                self.range(),
                self.why
            )
        };
        let v: T = text
            .trim()
            .parse()
            .map_err(|_| refuse(format!("not {}", T::KIND)))?;
        if !v.ok() {
            return Err(refuse("not a finite number".into()));
        }
        if !(v >= self.min && v <= self.max) {
            return Err(refuse("out of range".into()));
        }
        Ok(v)
    }
}

impl<T: Number> TypedValueParser for Bound<T> {
    type Value = T;

    fn parse_ref(
        &self,
        _cmd: &clap::Command,
        _arg: Option<&clap::Arg>,
        value: &OsStr,
    ) -> Result<T, clap::Error> {
        let text = value.to_string_lossy();
        // One line, as walker's own errors: the message says what to give.
        self.parse(&text).map_err(|why| {
            clap::Error::raw(clap::error::ErrorKind::ValueValidation, format!("{why}\n"))
        })
    }
}

/// A bound, whatever its number type, for [`document`] and the tests.
pub(crate) trait Documented: Sync {
    fn cmds(&self) -> &'static [&'static str];
    fn flag(&self) -> &'static str;
    /// `range 1..10000: why`, for the help text.
    fn text(&self) -> String;
    /// The parser, on text (for the property tests).
    #[cfg(test)]
    fn accepts(&self, text: &str) -> Result<(), String>;
    /// The oracle the parser is tested against.
    #[cfg(test)]
    fn within(&self, text: &str) -> bool;
}

impl<T: Number> Documented for Bound<T> {
    fn cmds(&self) -> &'static [&'static str] {
        self.cmds
    }
    fn flag(&self) -> &'static str {
        self.flag
    }
    fn text(&self) -> String {
        format!("range {} to {}: {}", self.min, self.max, self.why)
    }
    #[cfg(test)]
    fn accepts(&self, text: &str) -> Result<(), String> {
        self.parse(text).map(|_| ())
    }
    #[cfg(test)]
    fn within(&self, text: &str) -> bool {
        T::within(text, self.min, self.max)
    }
}

const fn bound<T>(
    cmds: &'static [&'static str],
    flag: &'static str,
    min: T,
    max: T,
    why: &'static str,
) -> Bound<T> {
    Bound {
        cmds,
        flag,
        min,
        max,
        why,
    }
}

const SEED: &str = "any 64-bit seed";

pub(crate) const BENCH_SECONDS: Bound<f64> = bound(
    &["bench"],
    "seconds",
    0.3,
    3600.0,
    "the whole measurement's wall time: three repetitions of each part need 0.3 s, an hour is \
     plenty for any machine",
);
pub(crate) const BENCH_THREADS: Bound<usize> = bound(
    &["bench"],
    "threads",
    1,
    256,
    "every count from 1 up is measured in turn, each with its share of --seconds",
);
pub(crate) const BENCH_ENVS: Bound<usize> = bound(
    &["bench"],
    "envs",
    1,
    1024,
    "one simulation each, stepped in every measurement; more than a machine's pool needs",
);
pub(crate) const BENCH_SEED: Bound<u64> = bound(&["bench"], "seed", 0, u64::MAX, SEED);

pub(crate) const EVAL_EPISODES: Bound<usize> = bound(
    &["eval"],
    "episodes",
    1,
    10_000,
    "each episode is a simulation run side by side",
);
pub(crate) const EVAL_SEED: Bound<u64> = bound(&["eval"], "seed", 0, u64::MAX, SEED);
pub(crate) const EVAL_RESAMPLES: Bound<usize> = bound(
    &["eval"],
    "resamples",
    1,
    100_000,
    "each resample redraws every score; 2000 give intervals to a few percent",
);
pub(crate) const EVAL_TARGET: Bound<f64> = bound(
    &["eval"],
    "target",
    -1e9,
    1e9,
    "a return; no episode of 10⁹ steps exists",
);
pub(crate) const EVAL_THREADS: Bound<usize> = bound(
    &["eval"],
    "threads",
    1,
    1024,
    "worker threads; more than the cores only wait",
);

pub(crate) const GAIT_EPISODES: Bound<usize> = bound(
    &["gait"],
    "episodes",
    1,
    1000,
    "each episode runs whole and is sampled every env step; 1000 pin a gait's figures to well \
     under a percent",
);
pub(crate) const GAIT_SEED: Bound<u64> = bound(&["gait"], "seed", 0, u64::MAX, SEED);
pub(crate) const GAIT_THREADS: Bound<usize> = bound(
    &["gait"],
    "threads",
    1,
    1024,
    "worker threads; more than the cores only wait",
);

pub(crate) const PLOT_RESAMPLES: Bound<usize> = bound(
    &["plot"],
    "resamples",
    1,
    100_000,
    "each resample redraws every run at every point; 2000 give bands to a few percent",
);
pub(crate) const PLOT_SEED: Bound<u64> = bound(&["plot"], "seed", 0, u64::MAX, SEED);

pub(crate) const RENDER_EPISODES: Bound<usize> = bound(
    &["render"],
    "episodes",
    1,
    100,
    "played one after another in one video",
);
/// `--seed` of the episodes `walker render` films and `walker watch` shows.
pub(crate) const PLAY_SEED: Bound<u64> = bound(&["render", "watch"], "seed", 0, u64::MAX, SEED);
/// `--steps` of those episodes.
pub(crate) const PLAY_STEPS: Bound<usize> = bound(
    &["render", "watch"],
    "steps",
    1,
    100_000,
    "env steps per episode; 100000 is over 13 minutes of Walker2d",
);
pub(crate) const RENDER_SECONDS: Bound<f64> = bound(
    &["render"],
    "seconds",
    0.01,
    800.0,
    "simulated seconds per episode, as --steps 100000 at 0.008 s a step",
);
pub(crate) const RENDER_WIDTH: Bound<usize> = bound(
    &["render"],
    "width",
    16,
    4096,
    "pixels of one checkpoint's picture; 16 is the least that shows anything",
);
pub(crate) const RENDER_HEIGHT: Bound<usize> = bound(
    &["render"],
    "height",
    16,
    4096,
    "pixels of one checkpoint's picture; 16 is the least that shows anything",
);
pub(crate) const RENDER_FPS: Bound<f64> = bound(
    &["render"],
    "fps",
    0.1,
    240.0,
    "frames per second of video; no screen shows more than 240, and Walker2d takes 125 env \
     steps a second",
);

pub(crate) const WATCH_EPISODES: Bound<usize> = bound(
    &["watch"],
    "episodes",
    1,
    1_000_000,
    "shown one after another; without it, until the window is closed",
);
pub(crate) const WATCH_SPEED: Bound<f64> = bound(
    &["watch"],
    "speed",
    0.05,
    20.0,
    "simulated seconds per second: 0.05 is a twentieth of real time, 20 as fast as a \
     renderer keeps up with",
);
pub(crate) const WATCH_WIDTH: Bound<usize> = bound(
    &["watch"],
    "width",
    16,
    4096,
    "pixels of the window; 16 is the least that shows anything",
);
pub(crate) const WATCH_HEIGHT: Bound<usize> = bound(
    &["watch"],
    "height",
    16,
    4096,
    "pixels of the window; 16 is the least that shows anything",
);

pub(crate) const TRAIN_JOBS: Bound<usize> = bound(
    &["train"],
    "jobs",
    1,
    256,
    "seeds training side by side, sharing the threads",
);

pub(crate) const SWEEP_TRIALS: Bound<usize> = bound(
    &["sweep"],
    "trials",
    1,
    crate::sweep::space::MAX_TRIALS,
    "trials of one sweep, each a training run",
);
pub(crate) const SWEEP_JOBS: Bound<usize> = bound(
    &["sweep"],
    "jobs",
    1,
    256,
    "trainings side by side, sharing the threads",
);

/// Every bound, for [`document`] and the tests.
pub(crate) const ALL: &[&dyn Documented] = &[
    &BENCH_SECONDS,
    &BENCH_THREADS,
    &BENCH_ENVS,
    &BENCH_SEED,
    &EVAL_EPISODES,
    &EVAL_SEED,
    &EVAL_RESAMPLES,
    &EVAL_TARGET,
    &EVAL_THREADS,
    &GAIT_EPISODES,
    &GAIT_SEED,
    &GAIT_THREADS,
    &PLOT_RESAMPLES,
    &PLOT_SEED,
    &RENDER_EPISODES,
    &PLAY_SEED,
    &PLAY_STEPS,
    &RENDER_SECONDS,
    &RENDER_WIDTH,
    &RENDER_HEIGHT,
    &RENDER_FPS,
    &WATCH_EPISODES,
    &WATCH_SPEED,
    &WATCH_WIDTH,
    &WATCH_HEIGHT,
    &TRAIN_JOBS,
    &SWEEP_TRIALS,
    &SWEEP_JOBS,
];

/// The numeric flags whose range is a config key's, checked where the config is (the train
/// overrides `--seed`, `--threads` and `--steps` of `run.seed`, `run.threads` and
/// `run.total_steps`).
#[cfg(test)]
const CONFIG_CHECKED: &[(&str, &str)] = &[
    ("train", "seed"),
    ("train", "threads"),
    ("train", "steps"),
    ("sweep", "threads"),
    ("sweep", "steps"),
];

/// `cli` with every bounded flag's range in its help: `[range …]` on the short line, the
/// reason too with `--help` and in the man page.
pub(crate) fn document(mut cli: clap::Command) -> clap::Command {
    for (b, cmd) in ALL
        .iter()
        .flat_map(|b| b.cmds().iter().map(move |c| (b, c)))
    {
        let text = b.text();
        cli = cli.mut_subcommand(cmd, |sub| {
            sub.mut_arg(b.flag(), |arg| {
                // The range goes on the one-line help; a flag with a long help gets it there
                // too. A flag without one keeps `--help` compact (issue 27 #14).
                let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
                let long = arg.get_long_help().map(|h| h.to_string());
                let arg = arg.help(format!("{help} [{text}]"));
                match long {
                    Some(long) => arg.long_help(format!("{long}\n\n[{text}]")),
                    None => arg,
                }
            })
        });
    }
    cli
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Every flag of every command that takes a number has exactly one bound, and every bound
    /// names a real flag: a new numeric flag cannot be added unbounded.
    #[test]
    fn every_numeric_flag_has_a_bound() {
        use std::any::TypeId;
        let cli = super::super::Cli::command();
        let numeric = [
            TypeId::of::<u64>(),
            TypeId::of::<usize>(),
            TypeId::of::<f64>(),
        ];
        let mut found = Vec::new();
        for sub in cli.get_subcommands() {
            for arg in sub.get_arguments() {
                let id = arg.get_value_parser().type_id();
                if numeric.iter().any(|t| id == *t) {
                    found.push((sub.get_name().to_string(), arg.get_id().to_string()));
                }
            }
        }
        for (cmd, flag) in &found {
            let n = ALL
                .iter()
                .filter(|b| b.cmds().contains(&cmd.as_str()) && b.flag() == flag)
                .count();
            let config = CONFIG_CHECKED.contains(&(cmd.as_str(), flag.as_str()));
            assert!(
                n == 1 || (n == 0 && config),
                "walker {cmd} --{flag}: {n} bounds"
            );
        }
        for b in ALL {
            for cmd in b.cmds() {
                assert!(
                    found.iter().any(|(c, f)| c == cmd && f == b.flag()),
                    "bound for walker {cmd} --{} names no numeric flag",
                    b.flag()
                );
            }
        }
    }

    /// The help text shows each range, from this table.
    #[test]
    fn help_shows_every_range() {
        // Unwrapped, as piped help is (`cmd::cli`): a range must not be split across lines.
        let mut cli = document(super::super::Cli::command().term_width(0));
        cli.build();
        for b in ALL {
            for cmd in b.cmds() {
                let sub = cli.find_subcommand_mut(cmd).unwrap();
                let help = sub.render_long_help().to_string();
                assert!(help.contains(&b.text()), "{cmd} --{}:\n{help}", b.flag());
            }
        }
    }

    /// Property: for generated text (numbers in and around every range, in several spellings,
    /// and junk), a bound never panics, accepts exactly the finite numbers in its range, and
    /// every refusal names the flag and the range.
    #[test]
    fn parsers_accept_exactly_their_range() {
        use crate::rng::{Rng, Stream};
        let mut rng = Rng::new(28, Stream::Eval, 0);
        let specials = [
            "",
            " ",
            "-",
            "--",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "+inf",
            "1e400",
            "-1e400",
            "0x10",
            "1_000",
            "1,5",
            "٣",
            "\u{0}",
            "18446744073709551616",
            "-0",
            "+3",
            "1e3",
            "0.5",
            "-1",
        ];
        for b in ALL {
            let mut cases: Vec<String> = specials.iter().map(|s| s.to_string()).collect();
            for _ in 0..400 {
                let x = match rng.below(4) {
                    0 => (rng.uniform() - 0.5) * 10f64.powi(rng.below(25) as i32),
                    1 => rng.below(u64::MAX) as f64,
                    2 => rng.below(300_000) as f64 - 1000.0,
                    _ => rng.uniform() * 5.0,
                };
                cases.push(format!("{x}"));
                cases.push(format!("{}", x as i64));
                cases.push(format!("{x:e}"));
            }
            for text in cases {
                let want = b.within(&text);
                match b.accepts(&text) {
                    Ok(()) => assert!(want, "--{} accepted {text:?}", b.flag()),
                    Err(e) => {
                        assert!(!want, "--{} refused {text:?}: {e}", b.flag());
                        let flag = format!("--{}", b.flag().replace('_', "-"));
                        assert!(e.contains(&flag) && e.contains('['), "{e}");
                    }
                }
            }
        }
    }
}
