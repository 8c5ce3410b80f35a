//! `walker bench`: measure simulation and learning speed against raw MuJoCo.

use std::path::PathBuf;

use crate::bench::BenchOptions;
use crate::env::EnvSpec;

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Total time to spend measuring, in seconds, half for simulation and half for learning.
    /// Thread counts that do not fit in it are left out (and the report says so). The learning
    /// half has a floor that no budget shortens: three PPO updates, a two-update training run
    /// and three NAC-CG updates of a 6144-step batch, about 11 s on 2 cores (--no-learning
    /// skips it).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true, value_parser = super::bounds::BENCH_SECONDS)]
    pub seconds: f64,
    /// Largest thread count to measure (default: the number of cores).
    #[arg(long, value_parser = super::bounds::BENCH_THREADS)]
    pub threads: Option<usize>,
    /// Envs in the pool.
    #[arg(long, default_value_t = 8, value_parser = super::bounds::BENCH_ENVS)]
    pub envs: usize,
    /// MJCF model to benchmark (default: the built-in walker).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Seed of the random controls and reset noise.
    #[arg(long, default_value_t = 0, value_parser = super::bounds::BENCH_SEED)]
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
    /// Under `mpirun -np K` (a build with the `mpi` feature): time the exchanges between ranks
    /// and a short PPO run over them, split into simulation, communication and learning.
    #[arg(long)]
    pub mpi: bool,
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    if a.mpi {
        let team = crate::team::Team::join(crate::cmd::exit_code)?;
        let report = crate::bench::mpi::run(&team, a.seconds, a.threads);
        let report = match report {
            Ok(r) => r,
            Err(e) if team.size() > 1 => {
                crate::say::print_error(format_args!("{}: {e:#}", team.who()));
                team.abort(super::exit_code(&e))
            }
            Err(e) => return Err(e),
        };
        if team.is_root() {
            if a.json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                outln!("{report}");
            }
        }
        return Ok(());
    }
    let opts = BenchOptions {
        seconds: a.seconds,
        threads: crate::parallel::threads_or_cores(a.threads),
        envs: a.envs,
        spec: EnvSpec {
            model: a.model,
            ..EnvSpec::default()
        },
        seed: a.seed,
        learning: !a.no_learning,
        policy: a.policy,
    };
    let quiet = a.json;
    let report = crate::bench::run(&opts, |what| {
        if !quiet {
            errln!("measuring {what} ...");
        }
    })?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        outln!("{report}");
    }
    Ok(())
}
