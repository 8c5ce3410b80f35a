//! What every video output is: an [`Encoder`] that takes frames one at a time, and the
//! `OUT.part` file it writes until it is finished.

use std::path::{Path, PathBuf};

/// A video being written. Frames are RGB, `[height, width, 3]`, rows from the top.
pub(crate) trait Encoder: Send {
    /// Appends one frame.
    fn push(&mut self, rgb: &[u8]) -> anyhow::Result<()>;
    /// Completes the file (or directory) and returns where it is.
    fn finish(self: Box<Self>) -> anyhow::Result<PathBuf>;
    /// Gives up: removes a partial file (a PNG directory's frames written so far).
    fn abort(self: Box<Self>) {}
}

/// `OUT.part` beside `OUT`.
pub(super) fn part_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".part");
    path.with_file_name(name)
}

/// Removes `path`'s `.part` file, if there is one.
pub(crate) fn remove_part(path: &Path) {
    let _ = std::fs::remove_file(part_path(path));
}

/// Creates `path`'s `.part` file, with an error that names the path.
pub(super) fn create_part(path: &Path) -> anyhow::Result<(std::fs::File, PathBuf)> {
    let part = part_path(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create directory {}: {e}", dir.display()))?;
    }
    let f = std::fs::File::create(&part)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
    Ok((f, part))
}

/// Moves a finished `.part` file into place.
pub(super) fn commit(part: &Path, path: &Path) -> anyhow::Result<PathBuf> {
    std::fs::rename(part, path).map_err(|e| {
        anyhow::anyhow!("cannot move {} to {}: {e}", part.display(), path.display())
    })?;
    Ok(path.to_path_buf())
}

/// Frame `i`'s start in ticks of `1 / timescale` s, rounded so durations add up exactly.
pub(super) fn tick(i: u64, fps: f64, timescale: f64) -> u64 {
    (i as f64 * timescale / fps).round() as u64
}
