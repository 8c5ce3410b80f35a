//! `walker watch`: the command line over [`crate::render::watch`].

use std::path::PathBuf;

use super::render::{gl_backend, CameraArg, GlArg, QualityArg};
use crate::mujoco::Quality;
use crate::render::watch::{watch, WatchEnd, WatchJob};
use crate::render::CameraKind;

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
    /// Seed of the episodes' reset noise (and actions with --stochastic), as in `walker eval`.
    #[arg(long, default_value_t = 0, value_parser = super::bounds::WATCH_SEED)]
    pub seed: u64,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// At most this many env steps per episode (default: until it ends; 1000 for Walker2d).
    #[arg(long, value_parser = super::bounds::WATCH_STEPS)]
    pub steps: Option<usize>,
    /// Playback speed: 1 is real time (0.008 s of simulation per env step for Walker2d).
    #[arg(long, default_value_t = 1.0, value_parser = super::bounds::WATCH_SPEED)]
    pub speed: f64,
    /// Width of the window, in pixels.
    #[arg(long, default_value_t = 640, value_parser = super::bounds::WATCH_WIDTH)]
    pub width: usize,
    /// Height of the window, in pixels.
    #[arg(long, default_value_t = 480, value_parser = super::bounds::WATCH_HEIGHT)]
    pub height: usize,
    /// Camera: `track` follows the torso from the side; `wide` follows it from further away.
    #[arg(long, value_enum, default_value_t = CameraArg::Track)]
    pub camera: CameraArg,
    /// `fast`: no reflections or multisampling; `full`: both.
    #[arg(long, value_enum, default_value_t = QualityArg::Fast)]
    pub quality: QualityArg,
    /// Headless OpenGL for drawing the frames (default: $MUJOCO_GL if set, else EGL, then
    /// OSMesa if libEGL is missing).
    #[arg(long, value_enum)]
    pub gl: Option<GlArg>,
}

/// The `walker watch` command.
pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let job = WatchJob {
        source: a.source,
        episodes: a.episodes,
        seed: a.seed,
        stochastic: a.stochastic,
        max_steps: a.steps,
        speed: a.speed,
        width: a.width,
        height: a.height,
        camera: match a.camera {
            CameraArg::Track => CameraKind::Track,
            CameraArg::Wide => CameraKind::Wide,
        },
        quality: match a.quality {
            QualityArg::Fast => Quality::Fast,
            QualityArg::Full => Quality::Full,
        },
        gl: gl_backend(a.gl)?,
        // Ctrl-C closes the window and ends the watch normally: nothing is lost.
        stop: super::interrupt::flag(),
    };
    let mut episodes = 0usize;
    let end = watch(&job, &mut |line: &str| {
        episodes += line.starts_with("episode ") as usize;
        println!("{line}");
    })?;
    let why = match end {
        WatchEnd::Done => "done",
        WatchEnd::Closed => "window closed",
        WatchEnd::Stopped => "stopped (Ctrl-C)",
    };
    println!(
        "{why} after {episodes} episode{}",
        if episodes == 1 { "" } else { "s" }
    );
    Ok(())
}
