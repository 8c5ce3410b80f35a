//! The Python checks in tests/python/ (TensorBoard's reader, onnx and onnxruntime, Gymnasium),
//! run against this build's binary.
//!
//! The interpreter is `$WALKER_PYTHON` (CI: a venv with tensorboard, onnx, onnxruntime,
//! gymnasium[mujoco], numpy and pytest), else `python3`. Without those packages the test prints
//! why and passes, unless `WALKER_REQUIRE_PYTHON=1` (as in .ci/run), when it fails.

use std::process::Command;

const MODULES: &str = "tensorboard, onnx, onnxruntime, gymnasium, mujoco, numpy, pytest";

#[test]
fn python_bridges() {
    let python = std::env::var("WALKER_PYTHON").unwrap_or_else(|_| "python3".into());
    let required = std::env::var("WALKER_REQUIRE_PYTHON").is_ok_and(|v| v == "1");
    let probe = Command::new(&python)
        .args(["-c", &format!("import {MODULES}")])
        .output();
    let missing = match &probe {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Some(format!("cannot run {python}: {e}")),
    };
    if let Some(why) = missing {
        assert!(
            !required,
            "WALKER_REQUIRE_PYTHON=1 but {python} lacks {MODULES}: {why}"
        );
        eprintln!(
            "skipping the Python checks: {python} lacks {MODULES} ({why}); \
             set WALKER_PYTHON to a venv that has them"
        );
        return;
    }
    let root = env!("CARGO_MANIFEST_DIR");
    let status = Command::new(&python)
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "tests/python",
        ])
        .current_dir(root)
        .env("WALKER_BIN", env!("CARGO_BIN_EXE_walker"))
        .status()
        .expect("run pytest");
    assert!(
        status.success(),
        "the Python checks failed (see pytest's output above)"
    );
}
