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

/// The file that marks a directory as a run walker created: resume writes only into those.
pub(crate) const MARKER: &str = crate::checkpoint::RUN_MARKER;

/// Creates a new run directory `dir` (which must not exist yet) and marks it as walker's.
pub(crate) fn create(dir: &Path) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create directory {}", parent.display()))?;
    }
    std::fs::create_dir(dir).with_context(|| {
        format!(
            "cannot create run directory {} (it must not exist yet)",
            dir.display()
        )
    })?;
    mark(dir)
}

fn mark(dir: &Path) -> anyhow::Result<()> {
    use anyhow::Context;
    let path = dir.join(MARKER);
    let text = format!(
        "a run directory written by walker {}\n",
        env!("CARGO_PKG_VERSION")
    );
    crate::checkpoint::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The run directory to resume `checkpoint` in: `<run>/checkpoints/<file>`, where `<run>` is
/// a directory walker made — marked, or (runs from before the marker) holding a
/// `metrics.csv` with walker's header. Anything else is refused, so a resume never
/// writes over files walker did not create.
pub(crate) fn of_resumed(checkpoint: &Path) -> Result<PathBuf, crate::error::UsageError> {
    let refuse = |why: String| {
        crate::error::UsageError(format!(
            "cannot resume {}: {why}; resume only from a checkpoint in a run directory's \
             checkpoints/ (start a new run with --config instead)",
            checkpoint.display()
        ))
    };
    let parent = checkpoint.parent().filter(|p| !p.as_os_str().is_empty());
    let in_checkpoints = parent.and_then(Path::file_name) == Some("checkpoints".as_ref());
    if !in_checkpoints {
        return Err(refuse("it is not in a `checkpoints` directory".into()));
    }
    let run = of_checkpoint(checkpoint);
    if run.join(MARKER).is_file() {
        return Ok(run);
    }
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    let walker_metrics = metrics.starts_with("update,env_steps,");
    if !walker_metrics {
        return Err(refuse(format!(
            "{} is not a run directory walker wrote (neither {MARKER} nor walker's metrics.csv)",
            run.display()
        )));
    }
    mark(&run).map_err(|e| refuse(format!("{e:#}")))?;
    Ok(run)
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
