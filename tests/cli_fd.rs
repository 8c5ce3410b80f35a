//! The policy search (`algo = "fd"`) through the real binary: both methods train, give the
//! same bits on one thread or two, resume exactly, and a gait checkpoint evaluates, renders and
//! refuses to export like any other.

use crate::support::{assert_same_run, deterministic_metrics, tensors, Walker};

/// ARS V2-t on the linear policy: 3 directions (6 test policies over 4 envs, so envs run
/// different numbers of episodes), episodes cut at 60 steps.
const TINY_ARS: &str = r#"
algo = "fd"
[run]
name = "tiny"
seed = 3
total_steps = 1200
envs = 4
threads = 1
checkpoint_every = 2
return_window = 6
[policy]
kind = "linear"
[fd]
method = "ars"
directions = 3
top_directions = 2
horizon = 60
"#;

/// Kohl–Stone on the gait: 5 test policies of 2 episodes each (the starting gait walks past
/// the 100-step horizon, so an iteration is 1000 steps).
const TINY_GAIT: &str = r#"
algo = "fd"
[run]
name = "tiny"
seed = 5
total_steps = 3000
envs = 3
threads = 1
checkpoint_every = 2
return_window = 10
[policy]
kind = "gait"
normalize_obs = false
[fd]
method = "kohl-stone"
directions = 5
episodes_per_policy = 2
step_size = 0.05
noise = 0.05
horizon = 100
remove_survival_bonus = false
"#;

/// The gait with a warm-up: episodes cut at 40 steps until the run has taken 1000 steps, then
/// at 100 (an iteration is 10 episodes: 400 steps, then 1000).
fn tiny_gait_warmup() -> String {
    TINY_GAIT.replace(
        "horizon = 100\n",
        "horizon = 100\nwarmup_horizon = 40\nwarmup_steps = 1000\n",
    )
}

/// The warmed-up gait split into two climbs of 600 steps. A warm-up iteration is 400 steps
/// (10 episodes of 40), so climb 1 steps at 0 and 400 and is judged at 800, climb 2 steps at
/// 1200 and 1600 and is judged at 2000, and from 2400 the iterations are 1000 steps.
fn tiny_gait_climbs() -> String {
    tiny_gait_warmup()
        .replace(
            "warmup_steps = 1000",
            "warmup_steps = 1200\nwarmup_climbs = 2",
        )
        .replace("checkpoint_every = 2", "checkpoint_every = 1")
        .replace("total_steps = 3000", "total_steps = 3600")
}

/// The warmed-up gait probing with ε = 0.05 in the warm-up and 0.02 after it.
fn tiny_gait_warmup_noise() -> String {
    tiny_gait_warmup()
        .replace("noise = 0.05", "noise = 0.02")
        .replace(
            "warmup_steps = 1000",
            "warmup_steps = 1000\nwarmup_noise = 0.05",
        )
}

/// A run of `config` trained to the end in a fresh directory.
fn trained(config: &str) -> Walker {
    let (w, _, _) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", config)
        .status(0);
    w
}

/// A checkpoint's f64 tensor `name`.
fn f64s_of(w: &Walker, ckpt: &str, name: &str) -> Vec<f64> {
    let (_, bytes) = tensors(&w.path(ckpt))
        .into_iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("{ckpt} has no {name}"));
    bytes
        .chunks(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

/// A checkpoint's gait, in the order of its parameter layout (amplitude, phase, offset,
/// frequency, torso gain).
fn gait_of(w: &Walker, ckpt: &str) -> Vec<f64> {
    ["amplitude", "phase", "offset", "frequency", "torso_gain"]
        .iter()
        .flat_map(|part| f64s_of(w, ckpt, &format!("policy.gait.{part}")))
        .collect()
}

/// Each climb is judged by an iteration of θ itself at the warm-up horizon (0 directions);
/// the next climb starts from the starting gait, and after the last judgement the climb with
/// the better score continues with the θ it ended with.
#[test]
fn fd_warmup_climbs_restart_and_the_best_continues() {
    let w = trained(&tiny_gait_climbs());
    let metrics = std::fs::read_to_string(w.path("runs/tiny/metrics.csv")).unwrap();
    let col = |name| w.metrics_column(name);
    let (steps, dirs, climb, score, length) = (
        col("env_steps"),
        col("directions"),
        col("climb"),
        col("score_mean"),
        col("length_mean"),
    );
    let want = [400.0, 800.0, 1200.0, 1600.0, 2000.0, 2400.0, 3400.0, 4400.0];
    assert_eq!(steps, want, "{metrics}");
    assert_eq!(dirs, [5.0, 5.0, 0.0, 5.0, 5.0, 0.0, 5.0, 5.0], "{metrics}");
    assert_eq!(
        length[..6],
        [40.0; 6],
        "judged at the warm-up horizon: {metrics}"
    );
    let best = if score[5] > score[2] { 2.0 } else { 1.0 };
    let want = [1.0, 1.0, 1.0, 2.0, 2.0, 2.0, best, best];
    assert_eq!(climb, want, "{metrics}");
    let ckpt = |steps: f64| {
        format!(
            "runs/tiny/checkpoints/step-{:012}.safetensors",
            steps as u64
        )
    };
    let gait = |steps| gait_of(&w, &ckpt(steps));
    // Judging climb 1 restarted from the starting gait (frequency 0.8, torso gain 1.2), which
    // the checkpoint keeps for the climbs to come.
    let start = f64s_of(&w, &ckpt(1200.0), "fd.climbs.start");
    assert_eq!(gait(1200.0), start);
    assert_eq!(start[18..], [0.8, 1.2], "{start:?}");
    assert_ne!(gait(800.0), start, "climb 1 moved");
    // After the last judgement the run holds the best climb's end.
    let end_of_best = if best == 2.0 { 2000.0 } else { 800.0 };
    assert_eq!(gait(2400.0), gait(end_of_best));
    assert_ne!(gait(2000.0), gait(800.0), "the climbs ended apart");
    // Climb 1 is the one-climb run's warm-up, iteration for iteration.
    let plain = trained(&tiny_gait_warmup());
    let rows = |w: &Walker| deterministic_metrics(&w.path("runs/tiny/metrics.csv"));
    assert_eq!(rows(&w)[..2], rows(&plain)[..2]);
}

/// The warm-up cuts the episodes of every iteration that starts before `warmup_steps` at
/// `warmup_horizon`, and the rest at `horizon` (the starting gait outlasts both).
#[test]
fn fd_warmup_horizon_cuts_the_early_iterations() {
    let w = trained(&tiny_gait_warmup());
    let metrics = std::fs::read_to_string(w.path("runs/tiny/metrics.csv")).unwrap();
    let (steps, lengths) = (
        w.metrics_column("env_steps"),
        w.metrics_column("length_mean"),
    );
    assert_eq!(steps[..4], [400.0, 800.0, 1200.0, 2200.0], "{metrics}");
    assert_eq!(lengths[..4], [40.0, 40.0, 40.0, 100.0], "{metrics}");
    assert_eq!(*steps.last().unwrap(), 3200.0, "{metrics}");
}

/// `warmup_noise` is the ε of the warm-up only: until the switch (three iterations), the run
/// is the one whose `noise` is that ε throughout, bit for bit (metrics and θ); from the switch
/// on, its test policies probe with `noise`, so it parts from that run, and its warm-up is not
/// the run's that probes with `noise` throughout.
#[test]
fn fd_warmup_noise_probes_the_warmup_only() {
    let own = trained(&tiny_gait_warmup_noise());
    let wide = trained(&tiny_gait_warmup());
    let narrow = trained(&tiny_gait_warmup().replace("noise = 0.05", "noise = 0.02"));
    let rows = |w: &Walker| deterministic_metrics(&w.path("runs/tiny/metrics.csv"));
    let (own_rows, wide_rows, narrow_rows) = (rows(&own), rows(&wide), rows(&narrow));
    assert_eq!(own_rows[..3], wide_rows[..3]);
    assert_ne!(own_rows[3], wide_rows[3]);
    assert_ne!(own_rows[..3], narrow_rows[..3]);
    let warm = "runs/tiny/checkpoints/step-000000000800.safetensors";
    assert_eq!(gait_of(&own, warm), gait_of(&wide, warm));
    let last = "runs/tiny/checkpoints/final.safetensors";
    assert_ne!(gait_of(&own, last), gait_of(&wide, last));
}

#[test]
fn fd_one_and_two_threads_train_identical_bits() {
    let climbs = tiny_gait_climbs();
    for cfg in [TINY_ARS, TINY_GAIT, climbs.as_str()] {
        let (a, _, _) = Walker::new(&["train", "--config", "c.toml", "--threads", "1"])
            .file("c.toml", cfg)
            .status(0);
        let (b, _, _) = Walker::new(&["train", "--config", "c.toml", "--threads", "2"])
            .file("c.toml", cfg)
            .status(0);
        assert_same_run(&a, &b);
        let rows = deterministic_metrics(&a.path("runs/tiny/metrics.csv"));
        assert!(rows.len() >= 3, "{rows:?}");
    }
}

/// Half the steps, resume, the rest equals the whole run in one go; the warm-up's switch of
/// horizon falls after the resume, and so do the climbs' judgements.
#[test]
fn fd_resume_continues_exactly() {
    let warmup = tiny_gait_warmup();
    let warm_noise = tiny_gait_warmup_noise();
    let climbs = tiny_gait_climbs();
    let cases = [
        (TINY_ARS, "1200", "600"),
        (TINY_GAIT, "3000", "1500"),
        (warmup.as_str(), "3000", "800"),
        // The warm-up's own noise: resumed before the switch to `noise`.
        (warm_noise.as_str(), "3000", "800"),
        // Resumed between the two climbs, and again after both were judged.
        (climbs.as_str(), "3600", "1500"),
        (climbs.as_str(), "3600", "2200"),
    ];
    for (cfg, total, half) in cases {
        let once = trained(cfg);
        let (split, _, _) = Walker::new(&["train", "--config", "c.toml", "--steps", half])
            .file("c.toml", cfg)
            .status(0);
        let split = split.resume_final(total);
        assert_same_run(&once, &split);
    }
}

/// A gait checkpoint is a checkpoint: `eval` runs it, `export` says why it cannot.
#[test]
fn a_gait_checkpoint_evaluates_and_refuses_export() {
    let w = trained(TINY_GAIT);
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let t = tensors(&w.path(ckpt));
    assert!(t.iter().any(|(name, _)| name == "policy.gait.frequency"));
    let (w, out, _) = w.again(&["eval", ckpt, "-n", "3", "--json"]).status(0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mean = v[0]["mean"].as_f64().unwrap();
    // The starting gait walks for a while: more than 100 steps' worth of survival bonus.
    assert!(mean > 100.0, "{out}");
    let (_, _, err) = w.again(&["export", ckpt, "--output", "p.onnx"]).status(2);
    assert!(err.contains("gait controller"), "{err}");
}

/// The config checks: the gait needs the policy search and raw observations; top-b within N.
#[test]
fn fd_config_errors_name_the_key() {
    let cases = [
        (
            TINY_GAIT.replace("algo = \"fd\"", "algo = \"ppo\"").replace(
                "[fd]\nmethod = \"kohl-stone\"\ndirections = 5\nepisodes_per_policy = 2\nstep_size = 0.05\nnoise = 0.05\nhorizon = 100\nremove_survival_bonus = false\n",
                "",
            ),
            "policy.kind",
        ),
        (
            TINY_GAIT.replace("normalize_obs = false", "normalize_obs = true"),
            "policy.normalize_obs",
        ),
        (
            TINY_ARS.replace("top_directions = 2", "top_directions = 4"),
            "fd.top_directions",
        ),
        (TINY_ARS.replace("horizon = 60", "horizon = 0"), "fd.horizon"),
        (
            TINY_ARS.replace("horizon = 60", "horizon = 60\nwarmup_horizon = 30"),
            "fd.warmup_steps",
        ),
        (
            TINY_ARS.replace("horizon = 60", "horizon = 60\nwarmup_steps = 300"),
            "fd.warmup_horizon",
        ),
        (
            TINY_ARS.replace("horizon = 60", "horizon = 60\nwarmup_climbs = 2"),
            "fd.warmup_climbs",
        ),
        (
            TINY_ARS.replace("horizon = 60", "horizon = 60\nwarmup_climbs = 0"),
            "fd.warmup_climbs",
        ),
        (
            TINY_ARS.replace("horizon = 60", "horizon = 60\nwarmup_noise = 0.05"),
            "fd.warmup_noise",
        ),
        (
            tiny_gait_warmup_noise().replace("warmup_noise = 0.05", "warmup_noise = -0.1"),
            "fd.warmup_noise",
        ),
    ];
    for (cfg, key) in cases {
        let (_, _, err) = Walker::new(&["train", "--config", "c.toml"])
            .file("c.toml", &cfg)
            .status(2);
        assert!(err.contains(&format!("key `{key}`")), "{key}: {err}");
    }
}
