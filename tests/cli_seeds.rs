//! `walker train --seeds`: a group of ordinary runs, one per seed, extended and resumed.

use crate::support::{deterministic_metrics, tensors, Walker, TINY};

/// The deterministic metrics and final tensors of the run in `dir` of `w`.
fn run_of(w: &Walker, dir: &str) -> (Vec<String>, Vec<(String, Vec<u8>)>) {
    (
        deterministic_metrics(&w.path(&format!("{dir}/metrics.csv"))),
        tensors(&w.path(&format!("{dir}/checkpoints/final.safetensors"))),
    )
}

/// Each seed of a group is the run `--seed` alone gives, bit for bit, whether the seeds train
/// one after another or side by side.
#[test]
fn seeds_equal_separately_trained_runs() {
    let (alone, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--seed", "4"])
        .file("tiny.toml", TINY)
        .status(0);
    let (one_by_one, _, stderr) =
        Walker::new(&["train", "--config", "tiny.toml", "--seeds", "3-4"])
            .file("tiny.toml", TINY)
            .status(0);
    assert!(stderr.contains("group summary"), "{stderr}");
    let (side, _, _) = Walker::new(&[
        "train",
        "--config",
        "tiny.toml",
        "--seeds",
        "3,4",
        "--jobs",
        "2",
        "--threads",
        "2",
    ])
    .file("tiny.toml", TINY)
    .status(0);
    let want = run_of(&alone, "runs/tiny");
    assert_eq!(run_of(&one_by_one, "runs/tiny/seed-4"), want);
    assert_eq!(run_of(&side, "runs/tiny/seed-4"), want);
    assert_eq!(
        run_of(&side, "runs/tiny/seed-3"),
        run_of(&one_by_one, "runs/tiny/seed-3")
    );
    assert_ne!(run_of(&side, "runs/tiny/seed-3"), want);
    let cfg = std::fs::read_to_string(one_by_one.path("runs/tiny/seed-4/config.toml")).unwrap();
    assert!(cfg.contains("seed = 4"), "{cfg}");
}

/// Extending a group trains only the new seeds, leaves the old runs' files as they were, and
/// the summary lists them all; a stopped seed resumes to the same run.
#[test]
fn extending_a_group_keeps_its_runs() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--seeds", "1-2"])
        .file("tiny.toml", TINY)
        .status(0);
    let old = std::fs::read(w.path("runs/tiny/seed-1/checkpoints/final.safetensors")).unwrap();
    let two = run_of(&w, "runs/tiny/seed-2");
    std::fs::remove_file(w.path("runs/tiny/seed-2/checkpoints/final.safetensors")).unwrap();
    let (w, _, stderr) = w
        .again(&["train", "--config", "tiny.toml", "--seeds", "1-3"])
        .status(0);
    assert!(
        stderr.contains("seed 1: finished") && stderr.contains("skipped"),
        "{stderr}"
    );
    assert!(
        stderr.contains("seed 2: resuming from runs/tiny/seed-2/checkpoints/step-000000000256"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(w.path("runs/tiny/seed-1/checkpoints/final.safetensors")).unwrap(),
        old
    );
    assert_eq!(run_of(&w, "runs/tiny/seed-2"), two);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.path("runs/tiny/group.json")).unwrap())
            .unwrap();
    let seeds: Vec<u64> = summary["seeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds, [1, 2, 3]);
    assert_eq!(summary["seeds"][0]["env_steps"], 512);
    // A new seed with another config would mix two experiments in one group.
    let (_, _, stderr) = w
        .again(&[
            "train",
            "--config",
            "tiny.toml",
            "--seeds",
            "4",
            "--steps",
            "1024",
        ])
        .status(2);
    assert!(
        stderr.contains("`run.total_steps` differs") && stderr.contains("--name"),
        "{stderr}"
    );
}

/// Ctrl-C checkpoints the running seed and starts no other (exit 130); the same command
/// resumes it.
#[test]
fn ctrl_c_checkpoints_the_running_seed() {
    let cfg = TINY.replace("total_steps = 512", "total_steps = 100000000");
    let w = Walker::new(&["train", "--config", "c.toml", "--seeds", "1-2"]).file("c.toml", &cfg);
    let out = w.interrupted_once_training("runs/tiny/seed-1/metrics.csv");
    assert_eq!(out.status.code(), Some(130));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("run the same command again"), "{stderr}");
    let ckpt = w.path("runs/tiny/seed-1/checkpoints/interrupted.safetensors");
    let done: u64 = walker::checkpoint::TensorBag::load(&ckpt)
        .unwrap()
        .meta_num("env_steps")
        .unwrap();
    assert!(!w.path("runs/tiny/seed-2").exists());
    let more = (done + 256).to_string();
    let (w, _, stderr) = w
        .again(&[
            "train", "--config", "c.toml", "--seeds", "1", "--steps", &more,
        ])
        .status(0);
    assert!(stderr.contains("seed 1: resuming from"), "{stderr}");
    let bag = walker::checkpoint::TensorBag::load(
        &w.path("runs/tiny/seed-1/checkpoints/final.safetensors"),
    )
    .unwrap();
    assert_eq!(bag.meta_num::<u64>("env_steps").unwrap(), done + 256);
}

/// `walker eval` on groups: the paper's table with intervals, P(improvement) of a group over
/// itself 0.5, every figure in the JSON, a performance profile; a run directory is its final
/// checkpoint, with the checkpoint's own output.
#[test]
fn eval_reports_groups_with_intervals() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--seeds", "1-3"])
        .file("tiny.toml", TINY)
        .status(0);
    let (w, out, _) = w
        .again(&["eval", "runs/tiny", "-n", "3", "--resamples", "200"])
        .status(0);
    assert!(
        out.contains("IQM") && out.contains("optimality gap") && out.contains("tiny     3  "),
        "{out}"
    );
    // Nothing is written unasked (issue 27 #18); the table says how to ask.
    assert!(!w.path("eval-profile.svg").exists());
    assert!(out.contains("--profile FILE.svg"), "{out}");
    let (w, json, _) = w
        .again(&[
            "eval",
            "runs/tiny",
            "runs/tiny",
            "-n",
            "3",
            "--resamples",
            "200",
            "--json",
            "--profile",
            "p.svg",
        ])
        .status(0);
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    let g = &v["groups"][0];
    assert_eq!(g["runs"].as_array().unwrap().len(), 3);
    assert_eq!(g["runs"][2]["returns"].as_array().unwrap().len(), 3);
    for key in ["mean", "median", "iqm", "optimality_gap"] {
        let (lo, x, hi) = (
            g[key]["lo"].as_f64().unwrap(),
            g[key]["value"].as_f64().unwrap(),
            g[key]["hi"].as_f64().unwrap(),
        );
        assert!(lo <= x && x <= hi, "{key}: {}", g[key]);
    }
    assert_eq!(v["improvement"][0]["probability"]["value"], 0.5);
    assert_eq!(v["resamples"], 200);
    assert!(std::fs::read_to_string(w.path("p.svg"))
        .unwrap()
        .contains("<polygon"));
    let (w, by_dir, _) = w.again(&["eval", "runs/tiny/seed-2", "-n", "2"]).status(0);
    let (w, by_file, _) = w
        .again(&[
            "eval",
            "runs/tiny/seed-2/checkpoints/final.safetensors",
            "-n",
            "2",
        ])
        .status(0);
    assert_eq!(by_dir, by_file);
    std::fs::remove_file(w.path("runs/tiny/seed-3/checkpoints/final.safetensors")).unwrap();
    let (w, _, stderr) = w.again(&["eval", "runs/tiny/seed-3"]).status(2);
    assert!(stderr.contains("no final checkpoint"), "{stderr}");
    let (w, out, stderr) = w
        .again(&["eval", "runs/tiny", "-n", "2", "--resamples", "50"])
        .status(0);
    assert!(
        stderr.contains("seed-3: not finished, left out"),
        "{stderr}"
    );
    assert!(out.contains("tiny     2  "), "{out}");
    let (_, out, _) = w
        .again(&[
            "eval",
            "runs/tiny/seed-1",
            "--checkpoints",
            "-n",
            "2",
            "--plot",
            "b.svg",
        ])
        .status(0);
    assert!(
        out.contains("step-000000000256") && out.contains("final") && out.contains("box plot"),
        "{out}"
    );
}

/// `walker plot` on groups: one banded line per group; runs of unequal length aggregate only
/// where they have data, and the legend says so; `--x time` plots against wall time.
#[test]
fn plot_draws_groups_with_bands() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--seeds", "1-2"])
        .file("tiny.toml", TINY)
        .status(0);
    let (w, _, _) = w
        .again(&[
            "train",
            "--config",
            "tiny.toml",
            "--seeds",
            "1-2",
            "--name",
            "b",
        ])
        .status(0);
    let (w, out, _) = w
        .again(&[
            "plot",
            "runs/tiny",
            "runs/b",
            "-o",
            "g.svg",
            "--resamples",
            "100",
        ])
        .status(0);
    assert!(out.contains("g.svg"), "{out}");
    let svg = std::fs::read_to_string(w.path("g.svg")).unwrap();
    assert_eq!(svg.matches("<polygon").count(), 2, "{svg}");
    assert!(
        svg.contains("tiny: IQM of 2 runs") && svg.contains("b: IQM of 2 runs"),
        "{svg}"
    );
    assert!(!svg.contains("fewer"), "{svg}");
    let (w, _, _) = w
        .again(&[
            "train",
            "--resume",
            "runs/b/seed-2/checkpoints/final.safetensors",
            "--steps",
            "1024",
        ])
        .status(0);
    let (w, _, _) = w
        .again(&[
            "plot", "runs/b", "-o", "u.svg", "--stat", "mean", "--x", "time",
        ])
        .status(0);
    let svg = std::fs::read_to_string(w.path("u.svg")).unwrap();
    assert!(svg.contains("b: mean of 2 runs (all 2 from"), "{svg}");
    assert!(svg.contains("wall time (s)"), "{svg}");
    // Run directories alone keep the plain plot: no bands.
    let (w, _, _) = w
        .again(&["plot", "runs/b/seed-1", "runs/b/seed-2", "-o", "r.svg"])
        .status(0);
    let svg = std::fs::read_to_string(w.path("r.svg")).unwrap();
    assert!(!svg.contains("<polygon") && svg.contains("seed-2"), "{svg}");
}

/// configs/charaja.toml is Charaja et al.'s task (50° fall, reward 1 + |speed|, no control
/// cost) with PPO, checkpointing about every 10M steps.
#[test]
fn the_charaja_config_trains_their_task() {
    let (w, _, _) = Walker::new(&[
        "train",
        "--config",
        "charaja.toml",
        "--steps",
        "2048",
        "--threads",
        "1",
        "--out",
        "r",
    ])
    .file("charaja.toml", include_str!("../configs/charaja.toml"))
    .status(0);
    let cfg = std::fs::read_to_string(w.path("r/charaja/config.toml")).unwrap();
    for line in [
        "algo = \"ppo\"",
        "progress_reward = \"linear-speed\"",
        "healthy_angle_range = [-0.8726646259971648, 0.8726646259971648]",
        "ctrl_cost_weight = 0.0",
        "healthy_reward_on_fall = false",
        "checkpoint_every = 4883",
    ] {
        assert!(cfg.contains(line), "{line}: {cfg}");
    }
}
