//! Video outputs behind one small trait: frames go in one at a time and nothing keeps them.
//!
//! - `.mp4`: H.264 (OpenH264, Cisco's encoder compiled from its bundled source by the
//!   `openh264` crate) in an MP4 file (`mp4` crate). Plays in browsers.
//! - `.gif`: the `gif` crate, one 256-colour palette for the whole clip (NeuQuant on the first
//!   frame) so each frame is a table look-up.
//! - any other path without an extension: a directory of numbered PNGs (`png` crate).
//!
//! MP4 and GIF are written to `OUT.part` and renamed into place when finished, so a failed
//! render never leaves a truncated video under the asked-for name; the `.part` is removed on
//! every failure (at the start, a frame, the finish, or Ctrl-C). A PNG render that fails
//! removes the frames it wrote.

mod encoder;
mod gif;
mod mp4;
mod png;

use std::path::Path;

use crate::error::UsageError;
pub(crate) use encoder::{remove_part, Encoder};

/// The kind of output a path asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Format {
    Mp4,
    Gif,
    PngDir,
}

/// GIF delays count hundredths of a second, and browsers slow any delay under 2/100 s to 1/10 s.
pub(crate) const GIF_MAX_FPS: f64 = 50.0;

impl Format {
    /// `.mp4`, `.gif`, or a directory (a path with no extension, or one that is a directory).
    pub(crate) fn from_path(path: &Path) -> Result<Format, UsageError> {
        if path.is_dir() {
            return Ok(Format::PngDir);
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("mp4") => Ok(Format::Mp4),
            Some(e) if e.eq_ignore_ascii_case("gif") => Ok(Format::Gif),
            None => Ok(Format::PngDir),
            Some(e) => Err(UsageError(format!(
                "cannot write {}: an output ending in .{e} is not a video walker writes; \
                 use OUT.mp4, OUT.gif, or a directory for numbered PNGs",
                path.display()
            ))),
        }
    }

    /// The frame rate that plays `dt`-second env steps in real time in this format: one frame
    /// per step, except GIF, which gets one frame per 0.04 s (a step of 0.008 s, every fifth).
    pub(crate) fn default_fps(self, dt: f64) -> f64 {
        match self {
            Format::Gif => 25.0,
            Format::Mp4 | Format::PngDir => 1.0 / dt,
        }
    }

    /// Checks what this format can hold before any work is done.
    pub(crate) fn check(self, width: usize, height: usize, fps: f64) -> Result<(), UsageError> {
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(UsageError(format!("--fps must be > 0, got {fps}")));
        }
        match self {
            Format::Mp4 if width % 2 == 1 || height % 2 == 1 => Err(UsageError(format!(
                "an MP4 (H.264, 4:2:0) frame needs an even width and height, got {width}×{height}; \
                 use --width {} --height {}",
                width + width % 2,
                height + height % 2
            ))),
            Format::Mp4 if width > 4096 || height > 2304 => Err(UsageError(format!(
                "an MP4 frame of {width}×{height} is larger than H.264 level 5.1 allows (4096×2304); \
                 use a smaller --width/--height or fewer checkpoints"
            ))),
            Format::Gif if width > 65535 || height > 65535 => Err(UsageError(format!(
                "a GIF frame of {width}×{height} is too large (at most 65535 on a side)"
            ))),
            Format::Gif if fps > GIF_MAX_FPS => Err(UsageError(format!(
                "--fps {fps} is too fast for a GIF: its delays count 1/100 s and browsers slow \
                 anything under 2/100 s; use --fps {GIF_MAX_FPS} or less (the default 25 is real time)"
            ))),
            _ => Ok(()),
        }
    }
}

/// Opens the output `path` for frames of `width` × `height` at `fps`.
pub(crate) fn open(
    format: Format,
    path: &Path,
    width: usize,
    height: usize,
    fps: f64,
) -> anyhow::Result<Box<dyn Encoder>> {
    format.check(width, height, fps)?;
    let opened: anyhow::Result<Box<dyn Encoder>> = match format {
        Format::Mp4 => mp4::Mp4Encoder::create(path, width, height, fps).map(|e| Box::new(e) as _),
        Format::Gif => gif::GifEncoder::create(path, width, height, fps).map(|e| Box::new(e) as _),
        Format::PngDir => png::PngDirEncoder::create(path, width, height).map(|e| Box::new(e) as _),
    };
    // An encoder that fails to start after making its `.part` leaves none.
    opened.inspect_err(|_| {
        if format != Format::PngDir {
            remove_part(path)
        }
    })
}

/// Whether `name` is a frame walker writes into a PNG directory: `frame-NNNNNN.png`.
fn is_frame(name: &str) -> bool {
    name.strip_prefix("frame-")
        .and_then(|n| n.strip_suffix(".png"))
        .is_some_and(|n| n.len() == 6 && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Readies `dir` for a PNG render: a new or empty directory is used as it is; one holding
/// only walker's frames has them removed, and their count returned, so that old frames never
/// mix with new ones; one holding anything else is refused, naming `flag` (issue 27, #3).
pub(crate) fn clear_frames(dir: &Path, flag: &str) -> Result<usize, UsageError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut frames = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !is_frame(&name) || !e.file_type().is_ok_and(|t| t.is_file()) {
            return Err(UsageError(format!(
                "{flag} {}: the folder holds {name:?}, which is not a frame walker wrote; \
                 render PNG frames into a new or empty folder, or one holding only an earlier \
                 render's frame-NNNNNN.png (they are then replaced)",
                dir.display()
            )));
        }
        frames.push(e.path());
    }
    for f in &frames {
        std::fs::remove_file(f).map_err(|e| {
            UsageError(format!(
                "{flag} {}: cannot replace {}: {e}",
                dir.display(),
                f.display()
            ))
        })?;
    }
    Ok(frames.len())
}
