//! `walker render`: the command line over [`crate::render::render`].

use std::path::{Path, PathBuf};

use clap::ValueEnum;

use crate::error::UsageError;
use crate::mujoco::{GlBackend, Quality};
use crate::render::{render, CameraKind, RenderJob, RenderReport};

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// Checkpoints to render, or run directories (each its final checkpoint, else its newest);
    /// several play side by side in one video, each labelled.
    #[arg(required = true, value_name = "CKPT|RUNDIR")]
    pub checkpoints: Vec<PathBuf>,
    /// Output: OUT.mp4 (H.264), OUT.gif, or a directory for numbered PNGs.
    #[arg(long = "output", short, alias = "out", value_name = "OUT")]
    pub out: PathBuf,
    /// Episodes per checkpoint, one after another.
    #[arg(long, short = 'n', default_value_t = 1, value_parser = super::bounds::RENDER_EPISODES)]
    pub episodes: usize,
    #[command(flatten)]
    pub episode: Episode,
    /// At most this many simulated seconds per episode (0.008 s per env step for Walker2d).
    #[arg(
        long,
        allow_hyphen_values = true,
        conflicts_with = "steps",
        value_parser = super::bounds::RENDER_SECONDS
    )]
    pub seconds: Option<f64>,
    /// Width of one checkpoint's picture, in pixels.
    #[arg(long, default_value_t = 480, value_parser = super::bounds::RENDER_WIDTH)]
    pub width: usize,
    /// Height of one checkpoint's picture, in pixels.
    #[arg(long, default_value_t = 480, value_parser = super::bounds::RENDER_HEIGHT)]
    pub height: usize,
    /// Frames per second (default: real time; one frame per env step for MP4 and PNG, 25 for GIF).
    #[arg(long, allow_hyphen_values = true, value_parser = super::bounds::RENDER_FPS)]
    pub fps: Option<f64>,
    #[command(flatten)]
    pub look: Look,
}

/// Which episode plays: the flags `walker render` and `walker watch` share.
#[derive(Debug, clap::Args)]
pub struct Episode {
    /// Seed of the episodes' reset noise (and actions with --stochastic), as in `walker eval`.
    #[arg(long, default_value_t = 0, value_parser = super::bounds::PLAY_SEED)]
    pub seed: u64,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// At most this many env steps per episode (default: until it ends; 1000 for Walker2d).
    #[arg(long, value_parser = super::bounds::PLAY_STEPS)]
    pub steps: Option<usize>,
}

/// How the frames are drawn: the flags `walker render` and `walker watch` share.
#[derive(Debug, clap::Args)]
pub struct Look {
    /// Camera: `track` follows the torso from the side; `wide` follows it from further away.
    #[arg(long, value_enum, default_value_t = CameraArg::Track)]
    pub camera: CameraArg,
    /// `fast`: no shadows, reflections, skybox or multisampling; `full`: all of them.
    #[arg(long, value_enum, default_value_t = QualityArg::Fast)]
    pub quality: QualityArg,
    /// Headless OpenGL for drawing the frames (default: $MUJOCO_GL if set, else EGL, then
    /// OSMesa if libEGL is missing).
    #[arg(long, value_enum)]
    pub gl: Option<GlArg>,
}

impl Look {
    /// The camera, quality and OpenGL backend these flags ask for.
    pub(super) fn resolve(&self) -> Result<(CameraKind, Quality, Option<GlBackend>), UsageError> {
        let camera = match self.camera {
            CameraArg::Track => CameraKind::Track,
            CameraArg::Wide => CameraKind::Wide,
        };
        let quality = match self.quality {
            QualityArg::Fast => Quality::Fast,
            QualityArg::Full => Quality::Full,
        };
        Ok((camera, quality, gl_backend(self.gl)?))
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CameraArg {
    Track,
    Wide,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum QualityArg {
    Fast,
    Full,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GlArg {
    Egl,
    Osmesa,
}

/// `--gl`, else `MUJOCO_GL` (`egl` or `osmesa`; other values are for windowed renderers).
pub(super) fn gl_backend(arg: Option<GlArg>) -> Result<Option<GlBackend>, UsageError> {
    if let Some(g) = arg {
        return Ok(Some(match g {
            GlArg::Egl => GlBackend::Egl,
            GlArg::Osmesa => GlBackend::OsMesa,
        }));
    }
    match std::env::var("MUJOCO_GL") {
        Ok(v) if v.is_empty() => Ok(None),
        Ok(v) => GlBackend::parse(&v).map(Some).ok_or_else(|| {
            UsageError(format!(
                "MUJOCO_GL={v} is not a headless backend; walker renders with MUJOCO_GL=egl or \
                 MUJOCO_GL=osmesa (or unset it, or pass --gl)"
            ))
        }),
        Err(_) => Ok(None),
    }
}

/// The `walker render` command.
pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    // Walker2d's env step; a checkpoint with another frame skip still plays `seconds` of its
    // own steps approximately, which is what a length limit needs.
    const WALKER_DT: f64 = 0.008;
    let max_steps = match a.seconds {
        Some(s) => Some(((s / WALKER_DT).round() as usize).max(1)),
        None => a.episode.steps,
    };
    let (camera, quality, gl) = a.look.resolve()?;
    let mut checkpoints = Vec::new();
    for p in &a.checkpoints {
        checkpoints.push(checkpoint_of(p)?);
    }
    let job = RenderJob {
        checkpoints,
        out: a.out,
        episodes: a.episodes,
        seed: a.episode.seed,
        stochastic: a.episode.stochastic,
        max_steps,
        width: a.width,
        height: a.height,
        fps: a.fps,
        camera,
        quality,
        gl,
        out_flag: "--output",
        // Ctrl-C stops the render and removes its partial output (exit 130).
        stop: Some(super::interrupt::flag()),
    };
    let report = render(&job)?;
    print_report(&report);
    Ok(())
}

/// The checkpoint a path given to `walker render` or `walker export` stands for: a run
/// directory its final checkpoint, or, before it has one, its newest (the most env steps, by
/// the scan a group resumes with), said on stderr; anything else itself, for the checkpoint's
/// loader to check. They took only files, where `eval`, `gait` and `watch` took a run too
/// (issue 27).
pub(super) fn checkpoint_of(path: &Path) -> anyhow::Result<PathBuf> {
    use crate::experiment::group::{self, Progress};
    if !path.is_dir() || !group::is_run(path) {
        return Ok(path.to_path_buf());
    }
    let (head, file) = match group::progress(path)? {
        Progress::Finished(f) => (
            format!("using the final checkpoint of {}:", path.display()),
            f,
        ),
        Progress::Stopped(f) => (
            format!(
                "using the newest checkpoint of {} (it has no final one yet):",
                path.display()
            ),
            f,
        ),
        Progress::Fresh => {
            return Err(UsageError(format!(
                "{} has no checkpoints yet (nothing in {}): a run writes them as it trains",
                path.display(),
                crate::train::checkpoint_dir(path).display()
            ))
            .into())
        }
    };
    errln!(
        "{}",
        super::progress::beside_or_below(&head, &file.display().to_string())
    );
    Ok(file)
}

/// The summary `walker render` prints.
pub(super) fn print_report(r: &RenderReport) {
    let t = &r.timing;
    if r.replaced_frames > 0 {
        outln!(
            "replaced the {} frames of an earlier render in {}",
            r.replaced_frames,
            r.out.display()
        );
    }
    outln!(
        "wrote {}: {} frames of {}×{} at {} fps ({:.2} s of video) with {}",
        r.out.display(),
        r.frames,
        r.width,
        r.height,
        trim(r.fps),
        r.frames as f64 / r.fps,
        r.backend.name()
    );
    for tile in &r.tiles {
        for (e, (ret, len)) in tile.returns.iter().zip(&tile.lengths).enumerate() {
            outln!(
                "  {}: episode {} return {:.1} over {} steps",
                tile.label,
                e + 1,
                ret,
                len
            );
        }
    }
    // Three short lines, not one of 150 columns (issue 27 #10).
    outln!(
        "speed: {:.0} frames/s ({} frames in {:.2} s; setup {:.2} s)\n  \
         physics+policy {:.2} s, render {:.2} s, readback {:.2} s\n  \
         encode {:.2} s, on its own thread beside them",
        r.frames_per_second(),
        r.frames,
        t.wall,
        t.setup,
        t.simulate,
        t.render,
        t.readback,
        t.encode,
    );
}

fn trim(x: f64) -> String {
    let s = format!("{x:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// `walker eval --video DIR`: checkpoint `c`'s first evaluation episode as `DIR/<run>-<name>.mp4`.
pub(super) fn eval_video(
    c: &Path,
    dir: &Path,
    seed: u64,
    stochastic: bool,
) -> anyhow::Result<PathBuf> {
    let run = c
        .parent()
        .filter(|p| p.file_name().is_some_and(|n| n == "checkpoints"))
        .and_then(Path::parent)
        .and_then(Path::file_name)
        .map(|n| format!("{}-", n.to_string_lossy()))
        .unwrap_or_default();
    let stem = c.file_stem().unwrap_or_default().to_string_lossy();
    let job = RenderJob {
        checkpoints: vec![c.to_path_buf()],
        out: dir.join(format!("{run}{stem}.mp4")),
        episodes: 1,
        seed,
        stochastic,
        max_steps: None,
        width: 480,
        height: 480,
        fps: None,
        camera: CameraKind::Track,
        quality: Quality::Fast,
        gl: gl_backend(None)?,
        out_flag: "--video",
        stop: None,
    };
    Ok(render(&job)?.out)
}
