//! The command line: `walker train`, `walker eval`, `walker gait`, `walker plot`,
//! `walker bench`, `walker render`, `walker watch`, `walker sweep`, `walker mpirun`.
//!
//! Each command is one file here: its clap `Args` and a `run(args)` that holds everything only
//! the command line needs (argument checks, printing, Ctrl-C); the library does the work. A new
//! command is a new file, its `mod` line and its variant in [`Command`].

mod bench;
mod bounds;
mod completions;
mod config;
mod eval;
mod exit;
mod export;
mod gait;
mod interrupt;
mod man;
mod mpirun;
mod plot;
mod progress;
mod render;
mod steps;
mod sweep;
mod train;
mod train_group;
mod watch;

use clap::{Parser, Subcommand};

pub use exit::exit_code;

/// Teach a simulated biped to walk: MuJoCo physics; PPO, the Natural Actor-Critic and
/// finite-difference policy search (ARS, Kohl & Stone).
#[derive(Debug, Parser)]
#[command(name = "walker", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train a policy (or one per seed with --seeds); writes a run directory with config,
    /// metrics, curve and checkpoints.
    Train(train::Args),
    /// Evaluate checkpoints (return statistics; a box plot for several) or groups of seeds
    /// (IQM, mean, median, optimality gap with 95% CIs, P(improvement), performance profiles).
    Eval(eval::Args),
    /// Measure checkpoints' gaits from the simulation's contacts: per foot contact, weight,
    /// stance and swing; strides, speed, duty factor, symmetry, phase lag; a one-word class.
    Gait(gait::Args),
    /// Export a checkpoint's policy for deployment: safetensors or ONNX.
    Export(export::Args),
    /// Draw the reward curves of several runs in one plot (from their metrics.csv), or of groups
    /// of seeds with 95% bootstrap bands.
    Plot(plot::Args),
    /// Search hyperparameters: grid, random or TPE trials, optionally by successive halving;
    /// each trial an ordinary run, ranked, with the best config written out.
    Sweep(sweep::Args),
    /// Measure simulation and learning speed against raw MuJoCo on this machine.
    Bench(bench::Args),
    /// Start an MPI job of this walker (`walker mpirun -np 4 -- train …`) that a SIGTERM,
    /// SIGINT or SIGHUP stops cleanly: after the update in progress, checkpointed, exit 130.
    Mpirun(mpirun::Args),
    /// Render checkpoints walking to an MP4, a GIF or PNG frames, headless.
    Render(render::Args),
    /// Watch a policy walk in a window, in real time; follows a run's newest checkpoint.
    Watch(watch::Args),
    /// List or print the built-in configs (`walker config show ppo > my.toml`).
    Config(config::Args),
    /// Print a shell completion script (bash, zsh, fish, ...).
    Completions(completions::Args),
    /// Print the man page (roff).
    Man(man::Args),
}

/// walker's version and the MuJoCo library's, e.g. `0.1.0 (MuJoCo 2.2.2)`.
pub fn version() -> &'static str {
    static VERSION: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    VERSION.get_or_init(|| {
        let v = crate::mujoco::library_version();
        format!(
            "{} (MuJoCo {}.{}.{})",
            env!("CARGO_PKG_VERSION"),
            v / 100,
            v / 10 % 10,
            v % 10
        )
    })
}

/// The command line's definition, with [`version`] for `--version` and every flag's range in
/// its help ([`bounds::document`]). Help on a terminal wraps to its width (at most 100
/// columns); piped help keeps each paragraph on one line, for `grep` (issue 27 #10).
fn cli() -> clap::Command {
    use clap::CommandFactory;
    use std::io::IsTerminal;
    let cli = Cli::command().version(version());
    let cli = if std::io::stdout().is_terminal() {
        cli
    } else {
        cli.term_width(0)
    };
    bounds::document(cli)
}

/// Parses the command line.
pub fn parse() -> Cli {
    use clap::FromArgMatches;
    let matches = cli().get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

/// Runs one command.
pub(crate) fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Gait(a) => gait::run(a),
        Command::Export(a) => export::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Render(a) => render::run(a),
        Command::Watch(a) => watch::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Mpirun(a) => mpirun::run(a, cli()),
        Command::Sweep(a) => sweep::run(a),
        Command::Completions(a) => completions::run(a, cli()),
        Command::Config(a) => config::run(a),
        Command::Man(a) => man::run(a, cli()),
    }
}
