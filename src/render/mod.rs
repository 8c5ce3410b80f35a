//! Videos of policies walking: `walker render` and `walker eval --video`.
//!
//! One thread owns the GL context. For each frame it steps every checkpoint's episode
//! ([`episode`]), draws each into its tile of one offscreen buffer ([`tile`]) with MuJoCo's
//! renderer and its text overlay, and reads the frame back. The frame then goes through a
//! two-slot channel to an encoder thread ([`encode`]), which hands the buffer back when done,
//! so drawing the next frame overlaps encoding this one and memory stays flat however long
//! the video is. Nothing here is used by `train`: GL is loaded only when a render starts.
//!
//! Frame timing: a video plays in real time at `fps` frames per second. Frame `j` of an
//! episode shows the state after env step `round((j + 1) · s)`, where `s = 1 / (fps · dt)` is
//! the number of env steps per frame (`dt` = 0.008 s for Walker2d); when the episode ends
//! between two frames, one last frame shows its final state.

pub(crate) mod encode;
mod episode;
pub(crate) mod overlay;
pub(crate) mod scene;
pub(crate) mod tile;
pub(crate) mod watch;
mod window;

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::Instant;

use crate::error::UsageError;
use crate::eval::{load_policy, LoadedPolicy};
use crate::mujoco::{GlBackend, GlContext, Quality, Renderer};

pub(crate) use encode::Format;
pub(crate) use episode::Episode;
pub(crate) use scene::CameraKind;
pub(crate) use tile::Layout;

/// What to render.
#[derive(Clone, Debug)]
pub(crate) struct RenderJob {
    /// One tile per checkpoint, in order.
    pub checkpoints: Vec<PathBuf>,
    /// `.mp4`, `.gif`, or a directory for numbered PNGs.
    pub out: PathBuf,
    /// Episodes per checkpoint, one after another.
    pub episodes: usize,
    /// The episodes' seed, as `walker eval --seed`.
    pub seed: u64,
    /// Sample actions instead of taking the policy's mean.
    pub stochastic: bool,
    /// At most this many env steps per episode (default: until the episode ends).
    pub max_steps: Option<usize>,
    /// One tile's size in pixels.
    pub width: usize,
    pub height: usize,
    /// Frames per second (default: real time, see [`Format::default_fps`]).
    pub fps: Option<f64>,
    pub camera: CameraKind,
    pub quality: Quality,
    /// The GL backend (default: EGL, then OSMesa).
    pub gl: Option<GlBackend>,
    /// The flag that named `out`, for messages (`--out`, `--video`).
    pub out_flag: &'static str,
    /// Set (by Ctrl-C) to stop: the partial output is removed and the render fails with
    /// [`crate::error::Interrupted`].
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// The most checkpoints one video shows side by side.
pub(crate) const MAX_TILES: usize = 100;
/// The most frames one video may have: over an hour at 125 frames per second.
pub(crate) const MAX_FRAMES: f64 = 500_000.0;
/// The largest frame side GL's offscreen buffers hold on common drivers.
pub(crate) const MAX_FRAME_SIDE: usize = 16_384;

/// One checkpoint's episodes as rendered.
#[derive(Clone, Debug)]
pub(crate) struct TileResult {
    pub label: String,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

/// Seconds spent in each part of the frame loop.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Timing {
    /// GL context and MuJoCo render context creation.
    pub setup: f64,
    /// Physics and policy.
    pub simulate: f64,
    /// `mjv_updateScene`, `mjr_render`, the overlay, and `glFinish`.
    pub render: f64,
    /// `mjr_readPixels` and the row flip.
    pub readback: f64,
    /// Encoding and writing, on the encoder thread (overlaps the three above).
    pub encode: f64,
    /// The frame loop from first step to finished file.
    pub wall: f64,
}

/// What a render produced.
#[derive(Clone, Debug)]
pub(crate) struct RenderReport {
    pub out: PathBuf,
    /// Frames of an earlier render that were in the PNG directory and have been replaced.
    pub replaced_frames: usize,
    pub backend: GlBackend,
    pub width: usize,
    pub height: usize,
    pub fps: f64,
    pub frames: u64,
    pub tiles: Vec<TileResult>,
    pub timing: Timing,
}

impl RenderReport {
    /// Frames rendered and encoded per second of wall time.
    pub(crate) fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.timing.wall.max(1e-9)
    }
}

/// How a checkpoint is named in its tile: `<run> <checkpoint>`, the checkpoint named as in
/// eval's box plots ([`crate::metrics::checkpoint_label`]: `final (1M)`, or `102k` for a
/// periodic one); the checkpoint alone outside a run directory. ASCII only: the overlay is
/// drawn in MuJoCo's font.
pub(crate) fn label(path: &Path, env_steps: u64) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let checkpoint = crate::metrics::checkpoint_label(&stem, env_steps);
    let run = path
        .parent()
        .filter(|p| p.file_name().is_some_and(|n| n == "checkpoints"))
        .and_then(Path::parent)
        .and_then(Path::file_name);
    match run {
        Some(run) => format!("{} {checkpoint}", run.to_string_lossy()),
        None => checkpoint,
    }
}

/// Renders the job's episodes to its output.
pub(crate) fn render(job: &RenderJob) -> anyhow::Result<RenderReport> {
    let format = Format::from_path(&job.out)?;
    if job.checkpoints.is_empty() {
        return Err(UsageError("give at least one checkpoint to render".into()).into());
    }
    if job.checkpoints.len() > MAX_TILES {
        return Err(UsageError(format!(
            "{} checkpoints: one video shows at most {MAX_TILES} side by side; render them in \
             several videos",
            job.checkpoints.len()
        ))
        .into());
    }
    let inputs: Vec<&Path> = job.checkpoints.iter().map(PathBuf::as_path).collect();
    crate::checkpoint::refuse_clobber(&job.out, job.out_flag, &inputs)?;
    if job.episodes == 0 {
        return Err(UsageError("--episodes must be at least 1".into()).into());
    }
    if job.max_steps == Some(0) {
        return Err(UsageError("--steps must be at least 1".into()).into());
    }
    if job.width < 16 || job.height < 16 {
        return Err(UsageError(format!(
            "a frame of {}×{} is too small to see; use at least --width 16 --height 16",
            job.width, job.height
        ))
        .into());
    }
    let policies: Vec<LoadedPolicy> = job
        .checkpoints
        .iter()
        .map(|c| load_policy(c))
        .collect::<anyhow::Result<_>>()?;
    let specs: Vec<_> = policies.iter().map(|p| p.env.clone()).collect();
    for (c, p) in job.checkpoints.iter().zip(&policies).skip(1) {
        if p.model_text.xml != policies[0].model_text.xml || p.env.frame_skip != specs[0].frame_skip
        {
            return Err(UsageError(format!(
                "{} simulates another model or frame skip than {}: render them separately",
                c.display(),
                job.checkpoints[0].display()
            ))
            .into());
        }
    }
    let mut model = scene::render_model(&policies[0].model_text)?;
    let dt = specs[0].frame_skip as f64 * model.timestep();
    let fps = job.fps.unwrap_or_else(|| format.default_fps(dt));
    let layout = Layout::for_tiles(policies.len(), job.width, job.height);
    let (fw, fh) = layout.frame_size();
    format.check(fw, fh, fps)?;
    check_size(job, (fw, fh), fps, dt, specs[0].max_episode_steps)?;
    let replaced_frames = match format {
        Format::PngDir => encode::clear_frames(&job.out, job.out_flag)?,
        _ => 0,
    };
    let labels: Vec<String> = job
        .checkpoints
        .iter()
        .zip(&policies)
        .map(|(c, p)| label(c, p.env_steps))
        .collect();

    let t_setup = Instant::now();
    model.prepare_offscreen(fw, fh, job.quality)?;
    let model = model;
    let gl = GlContext::new(job.gl)?;
    let font = overlay::font_scale(job.width, job.height);
    let mut renderer = Renderer::new(&model, &gl, job.quality, font)?;
    let encoder = encode::open(format, &job.out, fw, fh, fps)?;
    let mut timing = Timing {
        setup: t_setup.elapsed().as_secs_f64(),
        ..Timing::default()
    };

    let steps_per_frame = 1.0 / (fps * dt);
    let mut tiles: Vec<TileResult> = labels
        .iter()
        .map(|l| TileResult {
            label: l.clone(),
            returns: Vec::new(),
            lengths: Vec::new(),
        })
        .collect();
    let mut frames = 0u64;
    let t_wall = Instant::now();
    let (out, encode_seconds) = std::thread::scope(|s| -> anyhow::Result<(PathBuf, f64)> {
        let (frame_tx, frame_rx) = sync_channel::<Frame>(2);
        let (spare_tx, spare_rx) = sync_channel::<Vec<u8>>(3);
        let out_path = job.out.clone();
        let encoding = s.spawn(move || encode_all(encoder, frame_rx, spare_tx, &out_path));
        // Draws every tile, reads the frame back and sends it; false if the encoder has
        // stopped (its error is collected when it is joined).
        let mut emit = |eps: &mut [Episode<'_, '_>], e: usize, timing: &mut Timing| {
            let t = Instant::now();
            for (i, ep) in eps.iter_mut().enumerate() {
                let view = job.camera.view(ep.data());
                let counter = (job.episodes > 1).then_some((e, job.episodes));
                let status = ep.status(&labels[i], counter);
                let (l, r) =
                    overlay::lay_out(&status, job.width, &|t: &str| renderer.text_width(t));
                renderer.draw(ep.data_mut(), view, layout.rect(i), Some((&l, &r)))?;
            }
            renderer.finish();
            let t2 = Instant::now();
            timing.render += (t2 - t).as_secs_f64();
            let mut buf = spare_rx.try_recv().unwrap_or_else(|_| vec![0; 3 * fw * fh]);
            renderer.read_rgb(&mut buf)?;
            layout.draw_dividers(&mut buf);
            timing.readback += t2.elapsed().as_secs_f64();
            frames += 1;
            anyhow::Ok(frame_tx.send(Frame::Rgb(buf)).is_ok())
        };
        let result = (|| -> anyhow::Result<()> {
            for e in 0..job.episodes {
                let mut eps = Vec::with_capacity(policies.len());
                for (p, spec) in policies.iter().zip(&specs) {
                    eps.push(Episode::new(&model, spec, p, job.seed, e, job.stochastic)?);
                }
                let (mut k, mut j, mut shown) = (0usize, 0usize, 0usize);
                loop {
                    if job
                        .stop
                        .as_ref()
                        .is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst))
                    {
                        return Err(crate::error::Interrupted(format!(
                            "stopped at episode {} of {}; the partial {} was removed",
                            e + 1,
                            job.episodes,
                            job.out.display()
                        ))
                        .into());
                    }
                    let running = eps.iter().any(|ep| ep.end().is_none());
                    if !running || job.max_steps.is_some_and(|m| k >= m) {
                        break;
                    }
                    let t = Instant::now();
                    for ep in &mut eps {
                        ep.step()?;
                    }
                    timing.simulate += t.elapsed().as_secs_f64();
                    k += 1;
                    while ((j + 1) as f64 * steps_per_frame).round() as usize <= k {
                        if !emit(&mut eps, e, &mut timing)? {
                            return Ok(());
                        }
                        (j, shown) = (j + 1, k);
                    }
                }
                if shown < k && !emit(&mut eps, e, &mut timing)? {
                    return Ok(());
                }
                for (t, ep) in tiles.iter_mut().zip(&eps) {
                    t.returns.push(ep.episode_return());
                    t.lengths.push(ep.steps());
                }
            }
            Ok(())
        })();
        // Finish the file only if every frame was made; otherwise the encoder drops it.
        if result.is_ok() {
            let _ = frame_tx.send(Frame::End);
        }
        drop(frame_tx);
        let encoded = encoding.join().expect("the encoder thread does not panic");
        result?;
        encoded
    })?;
    timing.encode = encode_seconds;
    timing.wall = t_wall.elapsed().as_secs_f64();
    Ok(RenderReport {
        out,
        replaced_frames,
        backend: gl.backend(),
        width: fw,
        height: fh,
        fps,
        frames,
        tiles,
        timing,
    })
}

/// Checks what the job's sizes imply together, before anything is drawn: the frame's sides,
/// the memory of the frames in flight, and the number of frames (`fps` frames per second of
/// episodes of `dt`-second steps, each at most `--steps` or the env's `max_episode_steps`).
fn check_size(
    job: &RenderJob,
    (fw, fh): (usize, usize),
    fps: f64,
    dt: f64,
    max_episode_steps: usize,
) -> Result<(), UsageError> {
    if fw > MAX_FRAME_SIDE || fh > MAX_FRAME_SIDE {
        return Err(UsageError(format!(
            "a frame of {fw}×{fh} ({} checkpoints of {}×{}) is larger than GL's offscreen \
             buffers hold ({MAX_FRAME_SIDE} on a side); use a smaller --width/--height or fewer \
             checkpoints",
            job.checkpoints.len(),
            job.width,
            job.height
        )));
    }
    crate::budget::fits(
        &crate::budget::render_needs(fw, fh),
        crate::budget::machine_bytes(),
    )
    .map_err(crate::budget::flag_error)?;
    let steps = job.max_steps.unwrap_or(max_episode_steps) as f64;
    let frames = job.episodes as f64 * ((steps * fps * dt).ceil() + 1.0);
    if frames > MAX_FRAMES {
        return Err(UsageError(format!(
            "--episodes {} of up to {steps} steps at --fps {fps} make up to {frames:.0} frames, \
             more than the {MAX_FRAMES} one video may have; lower --episodes, --steps or --fps",
            job.episodes
        )));
    }
    Ok(())
}

/// What the frame loop sends the encoder thread.
enum Frame {
    Rgb(Vec<u8>),
    /// Every frame has been sent: complete the file.
    End,
}

/// The encoder thread: encodes frames until told to finish, handing each buffer back. If the
/// channel closes without [`Frame::End`] the render failed, and the partial output is removed.
fn encode_all(
    mut encoder: Box<dyn encode::Encoder>,
    frames: Receiver<Frame>,
    spare: SyncSender<Vec<u8>>,
    out: &Path,
) -> anyhow::Result<(PathBuf, f64)> {
    let mut busy = 0.0;
    for frame in frames {
        match frame {
            Frame::Rgb(rgb) => {
                let t = Instant::now();
                if let Err(e) = encoder.push(&rgb) {
                    encoder.abort();
                    return Err(e);
                }
                busy += t.elapsed().as_secs_f64();
                let _ = spare.try_send(rgb);
            }
            Frame::End => {
                let t = Instant::now();
                // A file that cannot be completed leaves no `.part` behind either.
                let done = encoder.finish().inspect_err(|_| encode::remove_part(out))?;
                return Ok((done, busy + t.elapsed().as_secs_f64()));
            }
        }
    }
    encoder.abort();
    Err(anyhow::anyhow!(
        "the render stopped before the video was complete"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_name_the_run_the_checkpoint_and_its_steps() {
        let p = Path::new("runs/ppo-seed1/checkpoints/final.safetensors");
        assert_eq!(label(p, 1_000_448), "ppo-seed1 final (1M)");
        assert_eq!(
            label(Path::new("x/best.safetensors"), 300_000),
            "best (300k)"
        );
        // Issue 27 #19: a periodic checkpoint reads as eval's box plots name it.
        let p = Path::new("runs/nac/checkpoints/step-000000102400.safetensors");
        assert_eq!(label(p, 102_400), "nac 102k");
    }
}

#[cfg(test)]
mod gl_tests;
