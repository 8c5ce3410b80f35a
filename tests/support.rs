//! `Walker`: a builder that runs the binary in a temp dir and checks its status and output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A small, fast config: 2 envs × 64 steps per update, 2 epochs of 4 minibatches.
pub(crate) const TINY: &str = r#"
algo = "ppo"
[run]
name = "tiny"
seed = 3
total_steps = 512
envs = 2
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
hidden = [16, 16]
value_hidden = [16, 16]
[ppo]
steps_per_env = 64
epochs = 2
minibatches = 4
"#;

pub(crate) struct Walker {
    pub dir: tempfile::TempDir,
    args: Vec<String>,
}

impl Walker {
    /// A fresh temp dir; `args` follow the binary name.
    pub(crate) fn new(args: &[&str]) -> Walker {
        Walker {
            dir: tempfile::tempdir().expect("temp dir"),
            args: args.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// The same temp dir with other arguments.
    pub(crate) fn again(mut self, args: &[&str]) -> Walker {
        self.args = args.iter().map(|s| s.to_string()).collect();
        self
    }

    /// Writes a file in the temp dir.
    pub(crate) fn file(self, name: &str, text: &str) -> Walker {
        std::fs::write(self.dir.path().join(name), text).expect("write test file");
        self
    }

    pub(crate) fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    pub(crate) fn command(&self) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_walker"));
        c.args(&self.args).current_dir(self.dir.path());
        c
    }

    /// Runs and returns the output.
    pub(crate) fn output(&self) -> Output {
        self.command().output().expect("run walker")
    }

    /// Starts the command, waits until the run directory's `metrics` (relative to the temp
    /// dir) has its first row, sends SIGINT as Ctrl-C does, and returns the output.
    pub(crate) fn interrupted_once_training(&self, metrics: &str) -> Output {
        let child = self
            .command()
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn walker");
        wait_for_lines(&self.path(metrics), 2, 60, "training never started");
        let status = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(status.success());
        child.wait_with_output().expect("wait for walker")
    }

    /// Continues the run `tiny` from its final checkpoint to `steps` env steps in all, in the
    /// same temp dir, and asserts that it succeeded.
    pub(crate) fn resume_final(self, steps: &str) -> Walker {
        let ckpt = "runs/tiny/checkpoints/final.safetensors";
        self.again(&["train", "--resume", ckpt, "--steps", steps])
            .status(0)
            .0
    }

    /// Column `name` of the run `tiny`'s metrics.csv, as numbers.
    pub(crate) fn metrics_column(&self, name: &str) -> Vec<f64> {
        let text = std::fs::read_to_string(self.path("runs/tiny/metrics.csv")).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let i = header.iter().position(|h| *h == name).expect("column");
        text.lines()
            .skip(1)
            .map(|l| l.split(',').nth(i).unwrap().parse().unwrap())
            .collect()
    }

    /// Runs, asserts the exit code, returns (stdout, stderr).
    pub(crate) fn status(self, code: i32) -> (Walker, String, String) {
        let out = self.output();
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(
            out.status.code(),
            Some(code),
            "walker {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
            self.args
        );
        (self, stdout, stderr)
    }
}

/// A run of `config` (written to `c.toml`) trained with `walker train --config c.toml` and
/// `extra` flags in a fresh temp dir; asserts that it succeeded.
pub(crate) fn trained(config: &str, extra: &[&str]) -> Walker {
    let mut args = vec!["train", "--config", "c.toml"];
    args.extend_from_slice(extra);
    Walker::new(&args).file("c.toml", config).status(0).0
}

/// The JSON file at `path` in `w`'s temp dir.
pub(crate) fn json(w: &Walker, path: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(w.path(path)).expect("read JSON file");
    serde_json::from_str(&text).expect("parse JSON file")
}

/// Waits until the file at `path` has at least `lines` lines, failing after `secs` seconds
/// with `what`.
pub(crate) fn wait_for_lines(path: &Path, lines: usize, secs: u64, what: &str) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    while std::fs::read_to_string(path).map_or(0, |t| t.lines().count()) < lines {
        assert!(std::time::Instant::now() < deadline, "{what}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// The deterministic columns of metrics.csv (everything but wall time and speeds).
pub(crate) fn deterministic_metrics(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).expect("metrics.csv");
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let timing = [
        "wall_seconds",
        "steps_per_s",
        "sim_seconds",
        "learn_seconds",
        "comm_seconds",
    ];
    text.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .zip(&header)
                .filter(|(_, h)| !timing.contains(h))
                .map(|(v, _)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Every tensor of a checkpoint as (name, bytes).
pub(crate) fn tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bag = walker::checkpoint::TensorBag::load(path).expect("checkpoint loads");
    bag.names()
        .into_iter()
        .map(|n| (n.to_string(), bag.bytes(n).unwrap().to_vec()))
        .collect()
}

/// Asserts that two runs named `tiny` in two temp dirs are the same run: identical deterministic
/// metrics and identical final checkpoint tensors, bit for bit.
pub(crate) fn assert_same_run(a: &Walker, b: &Walker) {
    assert_eq!(
        deterministic_metrics(&a.path("runs/tiny/metrics.csv")),
        deterministic_metrics(&b.path("runs/tiny/metrics.csv")),
        "metrics differ"
    );
    assert_eq!(
        tensors(&a.path("runs/tiny/checkpoints/final.safetensors")),
        tensors(&b.path("runs/tiny/checkpoints/final.safetensors")),
        "final checkpoints differ"
    );
}
