//! The command line: `walker bench`, `walker train`, `walker eval`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Teach a simulated biped to walk: MuJoCo physics, PPO and the Natural Actor-Critic.
#[derive(Debug, Parser)]
#[command(name = "walker", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train a policy; writes a run directory with config, metrics, curve and checkpoints.
    Train(TrainArgs),
    /// Evaluate one or more checkpoints: return statistics and, for several, a box plot.
    Eval(EvalArgs),
    /// Draw the reward curves of several runs in one plot (from their metrics.csv).
    Plot(PlotArgs),
    /// Measure simulation and learning speed against raw MuJoCo on this machine.
    Bench(BenchArgs),
    /// Render checkpoints walking to an MP4, a GIF or PNG frames, headless.
    Render(crate::render::command::RenderArgs),
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Total time to spend measuring, in seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Largest thread count to measure (default: the number of cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Envs in the pool.
    #[arg(long, default_value_t = 8)]
    pub envs: usize,
    /// MJCF model to benchmark (default: the built-in walker).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Seed of the random controls and reset noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Measure simulation only (skip acting, the PPO update and the short training run).
    #[arg(long)]
    pub no_learning: bool,
    /// Also time the pool stepped by this checkpoint's policy (mean actions), next to random
    /// controls: a trained walker's contacts cost more physics per step than falling does.
    #[arg(long, value_name = "CHECKPOINT")]
    pub policy: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// TOML config (default: the built-in configs/ppo.toml).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
    /// Continue a run exactly from one of its checkpoints (its config is used).
    #[arg(long, conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Override `run.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override `run.threads` (0 = one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Override `run.total_steps` (with --resume: the new total to train to).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override `run.out`, the directory that holds run directories.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override `run.name`.
    #[arg(long)]
    pub name: Option<String>,
    /// Override `env.model` with an MJCF file.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Checkpoints to evaluate.
    #[arg(required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// Episodes per checkpoint.
    #[arg(long, short = 'n', default_value_t = 10)]
    pub episodes: usize,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Seed of the evaluation episodes' reset noise (and actions with --stochastic).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Where to write the box plot of several checkpoints (default: eval-boxplot.svg).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Also render each checkpoint's first episode to DIR/<run>-<checkpoint>.mp4.
    #[arg(long, value_name = "DIR")]
    pub video: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Run directories (each holding a metrics.csv).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output SVG file.
    #[arg(long, short, default_value = "curves.svg")]
    pub out: PathBuf,
    /// Plot title.
    #[arg(long, default_value = "training return")]
    pub title: String,
}
