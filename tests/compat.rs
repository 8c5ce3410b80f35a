//! Held to walker 0.1.0 (`tests/fixtures/v0.1.0/`, written at commit 28e6d7e): the same config
//! trains to the same numbers, and that version's checkpoints evaluate to the same returns and
//! resume to the same rest of the run. These pin a short run of every learner: a change that
//! moves a bit of PPO, NAC-CG, LSTD-Q or eNAC fails here.

use std::path::{Path, PathBuf};

use crate::support::Walker;

/// The fixture directory of one learner.
fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/v0.1.0")
        .join(name)
}

/// The one `step-*.safetensors` of a fixture.
fn step_checkpoint(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_str()
                .unwrap()
                .starts_with("step-")
        })
        .expect("a step checkpoint")
}

/// Metrics columns as numbers by name, with NaN for NaN.
fn columns(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect();
    (header, rows)
}

/// 0.1.0's NAC columns that were renamed for what they hold, as (old, new, sign).
const NAC_RENAMES: [(&str, &str, f64); 3] = [
    ("lr", "step_size", 1.0),
    ("approx_kl", "kl", 1.0),
    ("policy_loss", "predicted_gain", -1.0),
];

/// Every deterministic column of the old metrics equals today's, bit for bit, by name (NAC's
/// renamed columns under their new names; `grad_norm` and `value_loss` of the variants that
/// filled them with ‖w‖ and eNAC's residual, under `natural_grad_norm` and `enac_residual`).
/// A column may only be gone if it never held a number.
fn assert_same_metrics(learner: &str, old: &Path, new: &Path, from_row: usize) {
    let (old_h, old_rows) = columns(old);
    let (new_h, new_rows) = columns(new);
    assert_eq!(old_rows.len(), new_rows.len(), "{learner}: rows");
    let timing = [
        "wall_seconds",
        "steps_per_s",
        "sim_seconds",
        "learn_seconds",
    ];
    let mut pairs: Vec<(String, String, f64)> = Vec::new();
    for name in &old_h {
        if timing.contains(&name.as_str()) {
            continue;
        }
        let renamed = NAC_RENAMES.iter().find(|r| r.0 == name);
        let (to, sign) = match (learner, renamed, name.as_str()) {
            ("ppo", _, _) => (name.as_str(), 1.0),
            (_, Some(&(_, to, sign)), _) => (to, sign),
            ("lstd" | "episodic", _, "grad_norm") => ("natural_grad_norm", 1.0),
            ("episodic", _, "value_loss") => ("enac_residual", 1.0),
            _ => (name.as_str(), 1.0),
        };
        pairs.push((name.clone(), to.to_string(), sign));
    }
    for (from, to, sign) in pairs {
        let i = old_h.iter().position(|h| *h == from).unwrap();
        let Some(j) = new_h.iter().position(|h| *h == to) else {
            // Only a column that never held a number for this learner may go (NAC's clip_frac).
            assert!(
                old_rows.iter().all(|r| r[i].is_nan()),
                "{learner}: column {from} is gone"
            );
            continue;
        };
        for (k, (a, b)) in old_rows.iter().zip(&new_rows).enumerate().skip(from_row) {
            let (a, b) = (a[i], sign * b[j]);
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{learner}: row {}, {from} = {a} then, {to} = {b} now",
                k + 1
            );
        }
    }
}

/// Trains the fixture's config from scratch.
fn train(learner: &str) -> Walker {
    let dir = fixture(learner);
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", &cfg)
        .status(0)
        .0
}

fn same_training(learner: &str) {
    let w = train(learner);
    assert_same_metrics(
        learner,
        &fixture(learner).join("metrics.csv"),
        &w.path("runs/tiny/metrics.csv"),
        0,
    );
}

/// The old checkpoint, in a run directory laid out as 0.1.0 left it (its metrics.csv beside
/// it), resumes to the old run's end with the same numbers, and the old rows before it stay.
fn same_resume(learner: &str) {
    let dir = fixture(learner);
    let ckpt = step_checkpoint(&dir);
    let total = columns(&dir.join("metrics.csv")).1.last().unwrap()[1];
    let w = Walker::new(&[]);
    let run = w.path("runs/tiny");
    std::fs::create_dir_all(run.join("checkpoints")).unwrap();
    std::fs::copy(dir.join("metrics.csv"), run.join("metrics.csv")).unwrap();
    let name = ckpt.file_name().unwrap().to_str().unwrap().to_string();
    std::fs::copy(&ckpt, run.join("checkpoints").join(&name)).unwrap();
    let resume = format!("runs/tiny/checkpoints/{name}");
    let steps = (total as u64).to_string();
    let (w, _, _) = w
        .again(&["train", "--resume", &resume, "--steps", &steps])
        .status(0);
    // The rows up to the checkpoint are 0.1.0's, kept by column name (NaN in the columns it
    // named otherwise); the rows after it are today's, and must be the old run's.
    let (_, old_rows) = columns(&dir.join("metrics.csv"));
    let step: f64 = name[5..17].parse().unwrap();
    let kept = old_rows.iter().filter(|r| r[1] <= step).count();
    assert!(
        kept > 0 && kept < old_rows.len(),
        "{learner}: {kept} rows kept"
    );
    assert_same_metrics(
        learner,
        &dir.join("metrics.csv"),
        &w.path("runs/tiny/metrics.csv"),
        kept,
    );
}

/// The old checkpoint evaluates to the returns 0.1.0 printed for it.
fn same_eval(learner: &str) {
    let dir = fixture(learner);
    let ckpt = step_checkpoint(&dir);
    let (_, out, _) = Walker::new(&["eval", ckpt.to_str().unwrap(), "-n", "3", "--json"]).status(0);
    let returns = |json: &str| -> Vec<String> {
        let start = json.find("\"returns\"").unwrap();
        let list = &json[start..];
        list[list.find('[').unwrap() + 1..list.find(']').unwrap()]
            .split(',')
            .map(|v| v.trim().to_string())
            .collect()
    };
    let old = std::fs::read_to_string(dir.join("eval.json")).unwrap();
    assert_eq!(returns(&out), returns(&old), "{learner}: eval returns");
}

#[test]
fn ppo_matches_v0_1() {
    same_training("ppo");
    same_resume("ppo");
    same_eval("ppo");
}

#[test]
fn nac_cg_matches_v0_1() {
    same_training("cg");
    same_resume("cg");
    same_eval("cg");
}

#[test]
fn nac_lstd_matches_v0_1() {
    same_training("lstd");
    same_resume("lstd");
    same_eval("lstd");
}

#[test]
fn nac_episodic_matches_v0_1() {
    same_training("episodic");
    same_resume("episodic");
    same_eval("episodic");
}
