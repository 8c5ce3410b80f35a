//! `walker watch`: a policy walking in a window, in real time, episode after episode.
//!
//! Frames are drawn as [`super::render`] draws a video's (the same scene, camera, overlay and
//! offscreen buffer) and shown in a [`Window`] instead of encoded. The simulation keeps to the
//! wall clock: before each frame the episode is stepped to `elapsed · speed / dt` steps
//! (`dt` = frame skip × timestep, 0.008 s for Walker2d), so a slow renderer shows fewer
//! frames, not slower walking. Episodes are `walker eval`'s for the same seed: episode `e` has
//! eval's reset noise `e`, and the policy's mean action unless `--stochastic`.
//!
//! Given a run directory, the newest checkpoint in its `checkpoints/` folder (the one written
//! last) is looked up between episodes, so a run being trained is watched as it learns.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use super::window::Window;
use super::{label, overlay, scene, CameraKind, Episode};
use crate::error::UsageError;
use crate::eval::{load_policy, LoadedPolicy};
use crate::mujoco::{GlBackend, GlContext, Quality, Rect, Renderer};

/// What to watch, and how.
#[derive(Clone, Debug)]
pub(crate) struct WatchJob {
    /// A checkpoint, or a run directory (or its `checkpoints/` folder) to follow.
    pub source: PathBuf,
    /// Stop after this many episodes (default: until the window is closed).
    pub episodes: Option<usize>,
    pub seed: u64,
    pub stochastic: bool,
    /// At most this many env steps per episode.
    pub max_steps: Option<usize>,
    /// Simulated seconds per wall-clock second.
    pub speed: f64,
    pub width: usize,
    pub height: usize,
    pub camera: CameraKind,
    pub quality: Quality,
    pub gl: Option<GlBackend>,
    /// Set by Ctrl-C: the viewer closes its window and returns.
    pub stop: Arc<AtomicBool>,
}

/// How a watch ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum WatchEnd {
    /// `--episodes` were shown.
    Done,
    /// The window was closed (or Escape pressed).
    Closed,
    /// Ctrl-C.
    Stopped,
}

/// The most frames per second the window is sent; a screen shows no more.
const MAX_FPS: f64 = 60.0;
/// How long the last frame of an episode stays up before the next begins.
const HOLD: Duration = Duration::from_millis(800);
/// How often a run with no checkpoint yet is looked at again.
const POLL: Duration = Duration::from_millis(250);

/// Where a watch gets its checkpoints.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Source {
    Checkpoint(PathBuf),
    /// A run's `checkpoints/` folder.
    Run(PathBuf),
}

impl Source {
    /// What `path` names: a checkpoint file, a run directory or its `checkpoints/` folder.
    pub(crate) fn of(path: &Path) -> Result<Source, UsageError> {
        if path.is_file() {
            return Ok(Source::Checkpoint(path.to_path_buf()));
        }
        if !path.is_dir() {
            return Err(UsageError(format!(
                "{}: no such checkpoint or run directory; give a checkpoint \
                 (runs/NAME/checkpoints/final.safetensors) or a run directory (runs/NAME)",
                path.display()
            )));
        }
        if path.file_name().is_some_and(|n| n == "checkpoints") {
            return Ok(Source::Run(path.to_path_buf()));
        }
        let folder = path.join("checkpoints");
        if folder.is_dir() {
            return Ok(Source::Run(folder));
        }
        Err(UsageError(format!(
            "{} is a directory without a checkpoints/ folder, so not a run directory; give a \
             run directory (runs/NAME, as `walker train` writes) or a checkpoint",
            path.display()
        )))
    }

    /// The checkpoint to show now: the file itself, or the run's newest checkpoint.
    fn current(&self) -> Option<(PathBuf, SystemTime)> {
        match self {
            Source::Checkpoint(p) => Some((p.clone(), modified(p)?)),
            Source::Run(dir) => newest_checkpoint(dir),
        }
    }
}

fn modified(p: &Path) -> Option<SystemTime> {
    std::fs::metadata(p).and_then(|m| m.modified()).ok()
}

/// The checkpoint in `dir` written last (`checkpoint::WrittenLast`: any `*.safetensors` but
/// the hidden temporary files of a write in progress; ties to the later name, so `step-N`
/// files in order and `final` after them), with its modification time.
pub(crate) fn newest_checkpoint(dir: &Path) -> Option<(PathBuf, SystemTime)> {
    let newest = crate::checkpoint::newest(dir, crate::checkpoint::WrittenLast).ok()?;
    newest.map(|((t, _), p)| (p, t))
}

/// One loaded checkpoint and how it is named.
struct Shown {
    path: PathBuf,
    stamp: SystemTime,
    policy: LoadedPolicy,
    label: String,
}

fn load(path: PathBuf, stamp: SystemTime) -> anyhow::Result<Shown> {
    let policy = load_policy(&path)?;
    let label = label(&path, policy.env_steps);
    Ok(Shown {
        path,
        stamp,
        policy,
        label,
    })
}

/// Runs the viewer until `--episodes` are shown, the window is closed, or Ctrl-C. Progress
/// lines (what is shown, each episode's return) go to `say`.
pub(crate) fn watch(job: &WatchJob, say: &mut dyn FnMut(&str)) -> anyhow::Result<WatchEnd> {
    if job.episodes == Some(0) {
        return Err(UsageError("--episodes must be at least 1".into()).into());
    }
    if !(job.speed.is_finite() && job.speed > 0.0) {
        return Err(UsageError("--speed must be a positive number".into()).into());
    }
    let source = Source::of(&job.source)?;
    // No display: say so before loading anything or waiting for a checkpoint.
    super::window::display()?;
    let stopped = || job.stop.load(Ordering::SeqCst);
    let mut waited = false;
    let (path, stamp) = loop {
        if let Some(found) = source.current() {
            break found;
        }
        if !waited {
            if let Source::Run(dir) = &source {
                say(&format!(
                    "waiting for the run's first checkpoint in {}",
                    dir.display()
                ));
            }
            waited = true;
        }
        if stopped() {
            return Ok(WatchEnd::Stopped);
        }
        std::thread::sleep(POLL);
    };
    let mut shown = load(path, stamp)?;
    let model_xml = shown.policy.model_text.xml.clone();
    let mut model = scene::render_model(&shown.policy.model_text)?;
    let dt = shown.policy.env.frame_skip as f64 * model.timestep();
    model.prepare_offscreen(job.width, job.height, job.quality)?;
    let model = model;
    let gl = GlContext::new(job.gl)?;
    let font = overlay::font_scale(job.width, job.height);
    let mut renderer = Renderer::new(&model, &gl, job.quality, font)?;
    let title = |s: &Shown| format!("walker watch: {}", s.label);
    let mut window = Window::open(&title(&shown), job.width, job.height)?;
    say(&format!(
        "showing {} ({}) in a {}×{} window at {}× real time; close it, press Escape or Ctrl-C \
         to stop",
        shown.path.display(),
        shown.label,
        job.width,
        job.height,
        job.speed
    ));
    let rect = Rect {
        left: 0,
        bottom: 0,
        width: job.width,
        height: job.height,
    };
    let mut rgb = vec![0u8; 3 * job.width * job.height];
    let frame_time = Duration::from_secs_f64(1.0 / MAX_FPS);
    let mut e = 0usize;
    loop {
        if job.episodes.is_some_and(|n| e >= n) {
            return Ok(WatchEnd::Done);
        }
        // A newer checkpoint of the run replaces the one shown, between episodes.
        if let Some((path, stamp)) = source.current() {
            if path != shown.path || stamp != shown.stamp {
                match load(path.clone(), stamp) {
                    Ok(next) if next.policy.model_text.xml != model_xml => say(&format!(
                        "note: {} simulates another model than the one shown; still showing {}",
                        path.display(),
                        shown.label
                    )),
                    Ok(next) => {
                        shown = next;
                        window.set_title(&title(&shown));
                        say(&format!(
                            "showing {} ({})",
                            shown.path.display(),
                            shown.label
                        ));
                    }
                    Err(err) => say(&format!(
                        "note: cannot load {} ({err:#}); still showing {}",
                        path.display(),
                        shown.label
                    )),
                }
            }
        }
        let counter = job.episodes.filter(|&n| n > 1).map(|n| (e, n));
        let policy = &shown.policy;
        let mut ep = Episode::new(&model, &policy.env, policy, job.seed, e, job.stochastic)?;
        let start = Instant::now();
        loop {
            if stopped() {
                return Ok(WatchEnd::Stopped);
            }
            if !window.is_open() {
                return Ok(WatchEnd::Closed);
            }
            let t = Instant::now();
            let due = (start.elapsed().as_secs_f64() * job.speed / dt) as usize;
            let due = job.max_steps.map_or(due, |m| due.min(m));
            while ep.steps() < due && ep.end().is_none() {
                ep.step()?;
            }
            let view = job.camera.view(ep.data());
            let (l, r) =
                overlay::lay_out(&ep.status(&shown.label, counter), job.width, &|s: &str| {
                    renderer.text_width(s)
                });
            renderer.draw(ep.data_mut(), view, rect, Some((&l, &r)))?;
            renderer.read_rgb(&mut rgb)?;
            window.show(&rgb)?;
            if ep.end().is_some() || job.max_steps.is_some_and(|m| ep.steps() >= m) {
                break;
            }
            if let Some(rest) = frame_time.checked_sub(t.elapsed()) {
                std::thread::sleep(rest);
            }
        }
        say(&format!(
            "episode {}: return {:.1} over {} steps ({})",
            e + 1,
            ep.episode_return(),
            ep.steps(),
            shown.label
        ));
        drop(ep);
        e += 1;
        let held = Instant::now();
        while held.elapsed() < HOLD {
            if stopped() {
                return Ok(WatchEnd::Stopped);
            }
            if !window.is_open() {
                return Ok(WatchEnd::Closed);
            }
            window.poll();
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_checkpoint_is_the_one_written_last() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(newest_checkpoint(dir.path()), None);
        let at = |name: &str, secs: u64| {
            let p = dir.path().join(name);
            std::fs::write(&p, b"x").unwrap();
            let t = SystemTime::UNIX_EPOCH + Duration::from_secs(secs);
            std::fs::File::options()
                .write(true)
                .open(&p)
                .unwrap()
                .set_modified(t)
                .unwrap();
            p
        };
        at("step-000000000256.safetensors", 100);
        let best = at("best.safetensors", 200);
        at(".final.safetensors.123.tmp", 300);
        at("notes.txt", 400);
        assert_eq!(newest_checkpoint(dir.path()).unwrap().0, best);
        let fin = at("final.safetensors", 200);
        // Same time: the later name (final after best).
        assert_eq!(newest_checkpoint(dir.path()).unwrap().0, fin);
    }

    #[test]
    fn a_source_is_a_checkpoint_a_run_or_its_checkpoints_folder() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir_all(run.join("checkpoints")).unwrap();
        let ck = run.join("checkpoints/final.safetensors");
        std::fs::write(&ck, b"x").unwrap();
        assert_eq!(Source::of(&ck).unwrap(), Source::Checkpoint(ck.clone()));
        assert_eq!(
            Source::of(&run).unwrap(),
            Source::Run(run.join("checkpoints"))
        );
        assert_eq!(
            Source::of(&run.join("checkpoints")).unwrap(),
            Source::Run(run.join("checkpoints"))
        );
        let e = Source::of(dir.path()).unwrap_err().0;
        assert!(e.contains("without a checkpoints/ folder"), "{e}");
        let e = Source::of(&dir.path().join("nope")).unwrap_err().0;
        assert!(e.contains("no such checkpoint or run directory"), "{e}");
    }
}
