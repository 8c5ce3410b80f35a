//! walker: teach a simulated biped to walk with MuJoCo, PPO and the Natural Actor-Critic.
//!
//! The crate is the `walker` binary's library. `run` dispatches a parsed command line; the
//! modules below are usable on their own (the integration tests and benchmarks do).
#![deny(unsafe_code)]

pub mod algo;
pub mod bench;
pub mod bench_learning;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod metrics;
pub mod mujoco;
pub mod nn;
pub mod parallel;
pub mod progress;
pub mod rng;
pub mod state;
pub mod train;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use cli::{BenchArgs, Cli, Command, TrainArgs};

/// Runs one command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    mujoco::check_version()?;
    match cli.command {
        Command::Train(a) => train_command(a),
        Command::Eval(a) => eval::command(a),
        Command::Plot(a) => metrics::plot_command(a),
        Command::Bench(a) => bench_command(a),
    }
}

fn bench_command(a: BenchArgs) -> anyhow::Result<()> {
    if !(a.seconds > 0.0 && a.seconds.is_finite()) {
        return Err(error::UsageError(format!("--seconds must be > 0, got {}", a.seconds)).into());
    }
    if a.envs == 0 {
        return Err(error::UsageError("--envs must be at least 1".into()).into());
    }
    let spec = env::EnvSpec {
        model: a.model,
        ..env::EnvSpec::default()
    };
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let opts = bench::BenchOptions {
        seconds: a.seconds,
        threads,
        envs: a.envs,
        spec,
        seed: a.seed,
        learning: !a.no_learning,
        policy: a.policy,
    };
    let quiet = a.json;
    let report = bench::run(&opts, |what| {
        if !quiet {
            eprintln!("measuring {what} ...");
        }
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}

/// Set by Ctrl-C; the training loop checkpoints and stops when it sees it.
fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        // If a handler cannot be installed, Ctrl-C just kills the process as usual; periodic
        // checkpoints still bound the loss.
        let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
        flag
    })
    .clone()
}

/// A run directory that does not exist yet: `dir`, else `dir-2`, `dir-3`, ...
fn fresh_run_dir(dir: &Path) -> PathBuf {
    if !dir.exists() {
        return dir.to_path_buf();
    }
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    (2..)
        .map(|i| dir.with_file_name(format!("{name}-{i}")))
        .find(|d| !d.exists())
        .expect("some suffix is free")
}

fn train_command(a: TrainArgs) -> anyhow::Result<()> {
    let overrides = config::Overrides {
        seed: a.seed,
        threads: a.threads,
        total_steps: a.steps,
        out: a.out.clone(),
        name: a.name.clone(),
        model: a.model.clone(),
    };
    let (plan, resume) = match &a.resume {
        Some(ckpt) => {
            if a.seed.is_some() || a.out.is_some() || a.name.is_some() || a.model.is_some() {
                return Err(error::UsageError(
                    "--resume continues the checkpoint's own run: only --steps and --threads may change".into(),
                )
                .into());
            }
            let bag = checkpoint::TensorBag::load(ckpt)?;
            let text = bag.meta_str("config")?.to_string();
            let file = format!("{} (embedded config)", ckpt.display());
            let mut cfg = config::Config::parse(&text, &file)?;
            // Checkpoints from before `[policy] precision` existed were trained in f64 (eval
            // reads them so too).
            cfg.policy.precision.get_or_insert(config::Precision::F64);
            let mut plan = cfg.plan(&overrides, &text, &file)?;
            // The checkpoint lives in <run>/checkpoints/: continue in that run directory.
            plan.run_dir = ckpt
                .parent()
                .and_then(Path::parent)
                .map(Path::to_path_buf)
                .unwrap_or_else(|| PathBuf::from("."));
            (plan, Some(bag))
        }
        None => {
            let (cfg, text, file) = match &a.config {
                Some(p) => {
                    let (cfg, text) = config::Config::load(p)?;
                    (cfg, text, p.display().to_string())
                }
                None => (
                    config::Config::parse(config::DEFAULT_CONFIG, config::DEFAULT_CONFIG_NAME)?,
                    config::DEFAULT_CONFIG.to_string(),
                    config::DEFAULT_CONFIG_NAME.to_string(),
                ),
            };
            let mut plan = cfg.plan(&overrides, &text, &file)?;
            plan.run_dir = fresh_run_dir(&plan.run_dir);
            (plan, None)
        }
    };
    let start = resume
        .as_ref()
        .and_then(|b| b.meta_num::<u64>("env_steps").ok())
        .unwrap_or(0);
    eprintln!(
        "training {} for {} updates of {} steps ({} envs, {} threads) into {}",
        plan.config.algo_name(),
        plan.updates,
        plan.batch,
        plan.config.run.envs,
        plan.threads,
        plan.run_dir.display()
    );
    let mut bar = progress::ProgressReporter::new(&plan, start);
    let stop = interrupt_flag();
    let result = train::run(&plan, resume.as_ref(), &mut bar, &stop);
    bar.finish();
    let summary = result?;
    let last = summary.rows.last();
    eprintln!(
        "done: {} env steps, recent return {:.1}; final checkpoint {}",
        last.map_or(0, |r| r.env_steps),
        last.map_or(f64::NAN, |r| r.return_mean),
        summary.final_checkpoint.display()
    );
    eprintln!(
        "evaluate it with: walker eval {}",
        summary.final_checkpoint.display()
    );
    Ok(())
}
