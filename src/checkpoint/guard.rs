//! Outputs never overwrite inputs: a command's output path is refused, before any work, when
//! it is (or resolves to, through symlinks and `..`) one of the command's inputs, or one of the
//! files a run directory's training owns (its checkpoints, metrics, config and marker).

use std::path::{Path, PathBuf};

use crate::error::UsageError;

/// The file that marks a directory as a run walker created (`run_dir` names it by this).
pub(crate) const RUN_MARKER: &str = ".walker-run";

/// The files of a run directory that its training wrote and reads back on resume.
const RUN_FILES: &[&str] = &["metrics.csv", "config.toml", RUN_MARKER];

/// Where `path` would be written: the file it resolves to if it exists (a symlink's
/// target), else its resolved parent joined with its name.
fn resolve(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    Some(std::fs::canonicalize(parent).ok()?.join(name))
}

/// Whether `dir` is a run directory: marked, or (runs from before the marker) holding both a
/// metrics.csv and a checkpoints/ directory.
fn is_run(dir: &Path) -> bool {
    dir.join(RUN_MARKER).is_file()
        || (dir.join("metrics.csv").is_file() && dir.join("checkpoints").is_dir())
}

/// What of a run `resolved` is, if it is one of a run's own files: (the run, what).
fn run_file(resolved: &Path) -> Option<(PathBuf, String)> {
    let dir = resolved.parent()?;
    let name = resolved.file_name()?.to_string_lossy().into_owned();
    if dir.file_name().is_some_and(|n| n == "checkpoints") {
        let run = dir.parent()?;
        if is_run(run) {
            return Some((run.to_path_buf(), format!("its checkpoints/{name}")));
        }
    }
    let owned = RUN_FILES.contains(&name.as_str()) || name.starts_with("events.out.tfevents");
    (owned && is_run(dir)).then(|| (dir.to_path_buf(), format!("its {name}")))
}

/// `Err` naming `flag` when writing `out` would overwrite one of `inputs` or a run's own file.
/// `inputs` may be files or directories (a directory is an input through its files, which the
/// run rule covers when it is a run).
pub(crate) fn refuse_clobber(out: &Path, flag: &str, inputs: &[&Path]) -> Result<(), UsageError> {
    let Some(target) = resolve(out) else {
        return Ok(());
    };
    for input in inputs {
        if resolve(input).as_deref() == Some(target.as_path()) {
            let same = if *input == out {
                String::new()
            } else {
                format!(" (both are {})", target.display())
            };
            return Err(UsageError(format!(
                "{flag} {}: that is the input {}{same}, which the output would overwrite; \
                 write the output to another path",
                out.display(),
                input.display()
            )));
        }
    }
    if let Some((run, what)) = run_file(&target) {
        return Err(UsageError(format!(
            "{flag} {}: that is {what} in the run directory {}, which its training wrote and \
             reads back; write the output outside the run's checkpoints/, metrics.csv and \
             config.toml (e.g. beside the run directory)",
            out.display(),
            run.display()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 28: an output that is an input (by its own path, through `..`, or through a
    /// symlink) or a run's own file is refused naming the flag; anything else is fine.
    #[test]
    fn issue_28_outputs_never_clobber_inputs() {
        let d = tempfile::tempdir().unwrap();
        let run = d.path().join("runs/x");
        std::fs::create_dir_all(run.join("checkpoints")).unwrap();
        std::fs::write(run.join(RUN_MARKER), "x").unwrap();
        std::fs::write(run.join("metrics.csv"), "update\n").unwrap();
        let ckpt = run.join("checkpoints/final.safetensors");
        std::fs::write(&ckpt, "c").unwrap();
        let loose = d.path().join("c.safetensors");
        std::fs::write(&loose, "c").unwrap();
        let e = refuse_clobber(&loose, "--output", &[&loose]).unwrap_err().0;
        assert!(e.starts_with("--output") && e.contains("the input"), "{e}");
        let dotted = d.path().join("runs/../c.safetensors");
        assert!(refuse_clobber(&dotted, "--output", &[&loose]).is_err());
        let link = d.path().join("link.safetensors");
        std::os::unix::fs::symlink(&loose, &link).unwrap();
        let e = refuse_clobber(&link, "-o", &[&loose]).unwrap_err().0;
        assert!(e.contains("both are"), "{e}");
        // A run's files, even when the input was the run directory.
        for f in [
            "checkpoints/final.safetensors",
            "checkpoints/new.safetensors",
            "metrics.csv",
        ] {
            let e = refuse_clobber(&run.join(f), "--out", &[&run])
                .unwrap_err()
                .0;
            assert!(e.contains("run directory"), "{f}: {e}");
        }
        // Through a symlinked directory.
        let dlink = d.path().join("ck");
        std::os::unix::fs::symlink(run.join("checkpoints"), &dlink).unwrap();
        assert!(refuse_clobber(&dlink.join("x.onnx"), "--output", &[]).is_err());
        // Elsewhere is fine: beside the run, inside it under another name, a new file.
        for ok in [
            "policy.onnx",
            "runs/x/plot.svg",
            "runs/x-export.safetensors",
        ] {
            refuse_clobber(&d.path().join(ok), "--output", &[&loose, &ckpt]).unwrap();
        }
    }
}
