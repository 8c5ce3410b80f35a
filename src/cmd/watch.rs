//! `walker watch`: the command line over [`crate::render::watch`].

use std::path::PathBuf;

use super::render::{Episode, Look};
use crate::render::watch::{watch, WatchEnd, WatchJob};

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A checkpoint, or a run directory: its newest checkpoint, looked up again between
    /// episodes, so a run in training is watched as it learns.
    #[arg(value_name = "CKPT|RUNDIR")]
    pub source: PathBuf,
    /// Stop after this many episodes (default: until the window is closed or Ctrl-C).
    #[arg(long, short = 'n', value_parser = super::bounds::WATCH_EPISODES)]
    pub episodes: Option<usize>,
    #[command(flatten)]
    pub episode: Episode,
    /// Playback speed: 1 is real time (0.008 s of simulation per env step for Walker2d).
    #[arg(long, default_value_t = 1.0, value_parser = super::bounds::WATCH_SPEED)]
    pub speed: f64,
    /// Width of the window, in pixels.
    #[arg(long, default_value_t = 640, value_parser = super::bounds::WATCH_WIDTH)]
    pub width: usize,
    /// Height of the window, in pixels.
    #[arg(long, default_value_t = 480, value_parser = super::bounds::WATCH_HEIGHT)]
    pub height: usize,
    #[command(flatten)]
    pub look: Look,
}

/// The `walker watch` command.
pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let (camera, quality, gl) = a.look.resolve()?;
    let job = WatchJob {
        source: a.source,
        episodes: a.episodes,
        seed: a.episode.seed,
        stochastic: a.episode.stochastic,
        max_steps: a.episode.steps,
        speed: a.speed,
        width: a.width,
        height: a.height,
        camera,
        quality,
        gl,
        // Ctrl-C closes the window and ends the watch normally: nothing is lost.
        stop: super::interrupt::flag(),
    };
    let mut episodes = 0usize;
    let end = watch(&job, &mut |line: &str| {
        episodes += line.starts_with("episode ") as usize;
        outln!("{line}");
    })?;
    let why = match end {
        WatchEnd::Done => "done",
        WatchEnd::Closed => "window closed",
        WatchEnd::Stopped => "stopped (Ctrl-C)",
    };
    outln!(
        "{why} after {episodes} episode{}",
        if episodes == 1 { "" } else { "s" }
    );
    Ok(())
}
