//! Run directories: where a run writes its config, metrics, curve and checkpoints.

use std::path::{Path, PathBuf};

/// A run directory that does not exist yet: `dir`, else `dir-2`, `dir-3`, ...
pub(crate) fn fresh(dir: &Path) -> PathBuf {
    if !dir.exists() {
        return dir.to_path_buf();
    }
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    (2..)
        .map(|i| dir.with_file_name(format!("{name}-{i}")))
        .find(|d| !d.exists())
        .expect("some suffix is free")
}

/// The run directory a checkpoint belongs to: checkpoints live in `<run>/checkpoints/`.
pub(crate) fn of_checkpoint(checkpoint: &Path) -> PathBuf {
    checkpoint
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fresh_run_dir_takes_the_first_free_suffix() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("tiny");
        assert_eq!(fresh(&run), run);
        std::fs::create_dir(&run).unwrap();
        assert_eq!(fresh(&run), tmp.path().join("tiny-2"));
        std::fs::create_dir(tmp.path().join("tiny-3")).unwrap();
        assert_eq!(fresh(&run), tmp.path().join("tiny-2"));
        std::fs::create_dir(tmp.path().join("tiny-2")).unwrap();
        assert_eq!(fresh(&run), tmp.path().join("tiny-4"));
    }
}
