//! A run's newest checkpoint: one scan of its `checkpoints/` folder, under the rule the caller
//! needs — the most env steps among the files a run continues from (a group's stopped seed,
//! a sweep's trial), or the file written last (`walker watch` following a run as it trains).

use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// What makes one checkpoint newer than another, and which files count.
pub(crate) trait Newest {
    /// The ordering key.
    type Key: Ord;
    /// The key of the file at `path` (named `name`), or `None` if it does not count.
    fn key(&self, path: &Path, name: &str) -> anyhow::Result<Option<Self::Key>>;
}

/// The most env steps, among the checkpoints a run continues from: `step-N` (N from the
/// name), `interrupted` and, `with_final`, `final` (from their `env_steps`). `best` never
/// counts: it is a copy of an earlier point of the run.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MostSteps {
    /// Whether `final.safetensors` counts (a sweep continues a trial from it to a longer
    /// budget; a group calls a seed with one finished).
    pub(crate) with_final: bool,
}

impl Newest for MostSteps {
    type Key = u64;
    fn key(&self, path: &Path, name: &str) -> anyhow::Result<Option<u64>> {
        if let Some(n) = name
            .strip_prefix("step-")
            .and_then(|n| n.strip_suffix(".safetensors"))
        {
            return Ok(n.parse::<u64>().ok());
        }
        if name == "interrupted.safetensors" || (self.with_final && name == "final.safetensors") {
            return Ok(Some(
                super::TensorBag::load(path)?.meta_num::<u64>("env_steps")?,
            ));
        }
        Ok(None)
    }
}

/// Written last (modification time; ties to the later name, so `step-N` files in order and
/// `final` after `best`), among every `*.safetensors` file but the hidden temporary files of
/// a write in progress; a file whose time cannot be read does not count.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WrittenLast;

impl Newest for WrittenLast {
    type Key = (SystemTime, PathBuf);
    fn key(&self, path: &Path, name: &str) -> anyhow::Result<Option<Self::Key>> {
        if !name.ends_with(".safetensors") || name.starts_with('.') {
            return Ok(None);
        }
        let written = std::fs::metadata(path).and_then(|m| m.modified()).ok();
        Ok(written.map(|t| (t, path.to_path_buf())))
    }
}

/// The newest checkpoint in `dir` (a run's `checkpoints/`) by `rule`, with its key; `None` if
/// `dir` holds none or does not exist. Files are taken in name order, so equal keys give the
/// same file every time (the last name).
pub(crate) fn newest<R: Newest>(dir: &Path, rule: R) -> anyhow::Result<Option<(R::Key, PathBuf)>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(None);
    };
    let mut paths = Vec::new();
    for entry in entries {
        paths.push(entry?.path());
    }
    paths.sort();
    let mut best: Option<(R::Key, PathBuf)> = None;
    for path in paths {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(key) = rule.key(&path, name)? {
            if best.as_ref().is_none_or(|(b, _)| key >= *b) {
                best = Some((key, path));
            }
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checkpoint(path: &Path, env_steps: u64) {
        let mut bag = super::super::TensorBag::new();
        bag.put_f64("x", &[1], &[0.0]);
        bag.meta.insert("env_steps".into(), env_steps.to_string());
        bag.save(path).unwrap();
    }

    /// By env steps: step files by their names, `interrupted` and `final` by their metadata,
    /// `final` only when asked; `best` and other files never; no folder, no checkpoint.
    #[test]
    fn the_most_steps_among_the_checkpoints_a_run_continues_from() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let most = |with_final| newest(d, MostSteps { with_final }).unwrap();
        assert_eq!(
            newest(&d.join("nope"), MostSteps { with_final: true }).unwrap(),
            None
        );
        assert_eq!(most(true), None);
        std::fs::write(d.join("best.safetensors"), b"not read").unwrap();
        std::fs::write(d.join("notes.txt"), b"x").unwrap();
        assert_eq!(most(true), None);
        for n in [256, 1024, 512] {
            std::fs::write(d.join(format!("step-{n:012}.safetensors")), b"not read").unwrap();
        }
        let step = d.join("step-000000001024.safetensors");
        assert_eq!(most(false), Some((1024, step.clone())));
        checkpoint(&d.join("interrupted.safetensors"), 1280);
        assert_eq!(most(false), Some((1280, d.join("interrupted.safetensors"))));
        checkpoint(&d.join("final.safetensors"), 2048);
        assert_eq!(most(false), Some((1280, d.join("interrupted.safetensors"))));
        assert_eq!(most(true), Some((2048, d.join("final.safetensors"))));
    }
}
