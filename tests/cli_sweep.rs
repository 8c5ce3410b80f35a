//! `walker sweep`: trials are ordinary runs; the record does not depend on --jobs; a promoted
//! trial is the run trained straight through; a killed sweep resumes to the same record; bad
//! spaces and objectives are refused before anything trains.

use crate::support::{deterministic_metrics, tensors, Walker};

/// A tiny base config: 2 envs × 64 steps per update (128 steps), 8 updates.
pub(crate) const BASE: &str = r#"
algo = "ppo"
[run]
name = "tiny"
seed = 3
total_steps = 1024
envs = 2
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
hidden = [8, 8]
value_hidden = [8, 8]
[ppo]
steps_per_env = 64
epochs = 2
minibatches = 4
"#;

/// TPE (two random, then batches of two) with halving: rungs of 256, 512 and 1024 steps.
pub(crate) const SPACE: &str = r#"
[sweep]
sampler = "tpe"
scheduler = "halving"
trials = 5
seed = 11
startup_trials = 2
batch = 2
min_steps = 256
reduction_factor = 2
[space]
"ppo.lr" = { log_uniform = [1e-4, 1e-2] }
"ppo.epochs" = { int_uniform = [1, 3] }
"policy.log_std_init" = { uniform = [-1.0, 0.0] }
"ppo.minibatches" = { choice = [2, 4] }
"#;

fn json(w: &Walker, path: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(w.path(path)).unwrap()).unwrap()
}

/// `--jobs 1` and `--jobs 2` write the same sweep.json and best.toml; rungs promote ⌊n/η⌋
/// of the trials; best.toml trained straight through is the best trial's run, bit for bit
/// (the promoted trial was resumed from rung to rung); the table is on stdout.
#[test]
fn jobs_do_not_change_a_sweep() {
    let args = [
        "sweep",
        "-c",
        "base.toml",
        "--space",
        "s.toml",
        "--out",
        "sw",
    ];
    let (one, table, err) = Walker::new(&args)
        .file("base.toml", BASE)
        .file("s.toml", SPACE)
        .status(0);
    assert!(err.contains("best: trial-"), "{err}");
    let mut two_args = args.to_vec();
    two_args.extend(["--jobs", "2", "--threads", "2", "--markdown"]);
    let (two, md, _) = Walker::new(&two_args)
        .file("base.toml", BASE)
        .file("s.toml", SPACE)
        .status(0);
    let record = std::fs::read_to_string(one.path("sw/s/sweep.json")).unwrap();
    assert_eq!(
        record,
        std::fs::read_to_string(two.path("sw/s/sweep.json")).unwrap()
    );
    assert_eq!(
        std::fs::read_to_string(one.path("sw/s/best.toml")).unwrap(),
        std::fs::read_to_string(two.path("sw/s/best.toml")).unwrap()
    );
    let r = json(&one, "sw/s/sweep.json");
    assert_eq!(r["status"], "done");
    assert_eq!(r["budgets"], serde_json::json!([256, 512, 1024]));
    let rungs = r["rungs"].as_array().unwrap();
    let counts: Vec<usize> = rungs
        .iter()
        .map(|g| g["trials"].as_array().unwrap().len())
        .collect();
    assert_eq!(counts, [5, 2, 1]);
    // Each rung promotes its best ⌊n/2⌋ by the objective there.
    for k in 0..2 {
        let steps = rungs[k]["steps"].as_u64().unwrap();
        let score = |t: u64| {
            r["trials"][t as usize]["scores"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s["steps"] == steps)
                .unwrap()["objective"]
                .as_f64()
                .unwrap_or(f64::NEG_INFINITY)
        };
        let promoted: Vec<u64> = rungs[k]["promoted"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_u64().unwrap())
            .collect();
        assert_eq!(
            promoted,
            rungs[k + 1]["trials"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_u64().unwrap())
                .collect::<Vec<_>>()
        );
        for t in rungs[k]["trials"].as_array().unwrap() {
            let t = t.as_u64().unwrap();
            if !promoted.contains(&t) {
                assert!(promoted.iter().all(|&p| score(p) >= score(t)), "{record}");
            }
        }
    }
    let best = r["best"].as_u64().unwrap();
    assert_eq!(rungs[2]["trials"][0].as_u64().unwrap(), best);
    assert!(
        table
            .lines()
            .nth(1)
            .unwrap()
            .contains(&format!("trial-{best:03}")),
        "{table}"
    );
    assert!(md.starts_with("| rank | trial"), "{md}");
    // The trials are ordinary runs, and the best one's config trains to the same bits.
    let trial = format!("sw/s/trial-{best:03}");
    let (one, _, _) = one
        .again(&["train", "-c", "sw/s/best.toml", "--out", "again"])
        .status(0);
    assert_eq!(
        deterministic_metrics(&one.path(&format!("{trial}/metrics.csv"))),
        deterministic_metrics(&one.path("again/s-best/metrics.csv"))
    );
    assert_eq!(
        tensors(&one.path(&format!("{trial}/checkpoints/final.safetensors"))),
        tensors(&one.path("again/s-best/checkpoints/final.safetensors"))
    );
    for plot in [
        "rungs.svg",
        "objective-ppo-lr.svg",
        "objective-ppo-minibatches.svg",
    ] {
        assert!(one.path(&format!("sw/s/plots/{plot}")).is_file(), "{plot}");
    }
}

/// A sweep killed with SIGKILL mid-training resumes with the same command to the record an
/// uninterrupted sweep writes; a finished sweep run again trains nothing.
#[test]
fn a_killed_sweep_resumes_to_the_same_record() {
    let space = SPACE
        .replace("trials = 5", "trials = 6")
        .replace("sampler = \"tpe\"", "sampler = \"random\"");
    let args = [
        "sweep",
        "-c",
        "base.toml",
        "--space",
        "s.toml",
        "--out",
        "sw",
    ];
    let (whole, _, _) = Walker::new(&args)
        .file("base.toml", BASE)
        .file("s.toml", &space)
        .status(0);
    let w = Walker::new(&args)
        .file("base.toml", BASE)
        .file("s.toml", &space);
    let mut child = w
        .command()
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let metrics = w.path("sw/s/trial-002/metrics.csv");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 3 {
        assert!(
            std::time::Instant::now() < deadline,
            "the sweep never got to trial 2"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !w.path("sw/s/best.toml").exists(),
        "killed too late to test a resume"
    );
    let (w, _, err) = w.status(0);
    assert!(err.contains("training to"), "{err}");
    assert_eq!(
        std::fs::read_to_string(w.path("sw/s/sweep.json")).unwrap(),
        std::fs::read_to_string(whole.path("sw/s/sweep.json")).unwrap()
    );
    let (w, _, err) = w.status(0);
    assert!(!err.contains("training to"), "{err}");
    // Another space in the same directory is refused.
    let (_, _, err) = w.file("s.toml", SPACE).status(2);
    assert!(err.contains("was started with another space"), "{err}");
}

/// Bad spaces, combinations and objectives stop the sweep with one line, before any trial
/// trains.
#[test]
fn bad_spaces_are_refused_before_training() {
    let cases = [
        ("[space]\n\"ppo.nope\" = { uniform = [0, 1] }\n", "key `ppo.nope`: no such key"),
        ("[space]\n\"ppo.epochs\" = { choice = [] }\n", "empty choice"),
        ("[space]\n\"ppo.lr\" = { log_uniform = [0.0, 1e-3] }\n", "lo > 0"),
        ("[space]\n\"run.seed\" = { choice = [1, 2] }\n", "cannot be swept"),
        (
            "[sweep]\nsampler = \"random\"\ntrials = 3\n[space]\n\"ppo.minibatches\" = { choice = [3, 5] }\n",
            "trial 0 of space s.toml: ppo.minibatches = ",
        ),
        (
            "[sweep]\nsampler = \"grid\"\ntrials = 9\n[space]\n\"ppo.epochs\" = { choice = [1, 2] }\n",
            "at most 2",
        ),
    ];
    for (space, want) in cases {
        let (w, _, err) = Walker::new(&["sweep", "-c", "base.toml", "--space", "s.toml"])
            .file("base.toml", BASE)
            .file("s.toml", space)
            .status(2);
        assert!(err.contains(want), "{space}: {err}");
        if !want.starts_with("trial") {
            assert_eq!(err.trim().lines().count(), 1, "{err}");
        }
        assert!(!w.path("runs/s/trial-000").exists(), "{space}");
    }
    let (_, _, err) = Walker::new(&[
        "sweep",
        "-c",
        "base.toml",
        "--space",
        "s.toml",
        "--trials",
        "1",
    ])
    .file("base.toml", BASE)
    .file(
        "s.toml",
        "[sweep]\nobjective = \"eval_return_mean\"\n[space]\n\"ppo.lr\" = { choice = [1e-3] }\n",
    )
    .status(2);
    assert!(
        err.contains("no column `eval_return_mean`") && err.contains("return_mean"),
        "{err}"
    );
}
