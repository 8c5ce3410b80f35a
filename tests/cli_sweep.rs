//! `walker sweep`: trials are ordinary runs; the record does not depend on --jobs; a promoted
//! trial is the run trained straight through; a killed sweep resumes to the same record; bad
//! spaces and objectives are refused before anything trains.

use crate::support::{deterministic_metrics, json, tensors, wait_for_lines, Walker};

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
    let record = same_sweep(&one, &two, "sw/s");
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
    wait_for_lines(&metrics, 3, 120, "the sweep never got to trial 2");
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

/// Population-based training (issue 31): four members, generations of 256 steps (two updates)
/// of a 512-step budget (`--steps 512`), so two generations and one copy at 256 steps.
pub(crate) const PBT: &str = r#"
[sweep]
sampler = "random"
scheduler = "pbt"
trials = 4
seed = 5
interval = 256
[space]
"ppo.lr" = { log_uniform = [1e-4, 1e-2] }
"ppo.clip" = { uniform = [0.1, 0.3] }
"ppo.ent_coef" = { choice = [0.0, 0.01] }
"#;

pub(crate) const PBT_ARGS: [&str; 9] = [
    "sweep",
    "-c",
    "base.toml",
    "--space",
    "p.toml",
    "--out",
    "sw",
    "--steps",
    "512",
];

/// `--set KEY=VALUE` for each of a member's values in sweep.json.
fn sets(params: &serde_json::Value) -> Vec<String> {
    params
        .as_object()
        .unwrap()
        .iter()
        .flat_map(|(k, v)| {
            [
                "--set".to_string(),
                format!("{k}={:?}", v.as_f64().unwrap()),
            ]
        })
        .collect()
}

/// The same PBT sweep with `--jobs 1` and `--jobs 2` writes the same sweep.json and best.toml;
/// the worst member at the generation's end copies the best and explores; and the copy is
/// exactly `train --resume` of the best member's checkpoint with the copier's new values: a
/// run of the best member's first values to 256 steps, resumed with those values, ends on the
/// copier's bits. A member that never copied is its values trained straight through.
#[test]
fn pbt_jobs_do_not_change_the_population_and_a_copy_is_an_exact_resume() {
    let (one, table, err) = Walker::new(&PBT_ARGS)
        .file("base.toml", BASE)
        .file("p.toml", PBT)
        .status(0);
    assert!(
        err.contains("population-based training in 2 generations of 256 steps"),
        "{err}"
    );
    assert!(err.contains("generation 0 (256 steps): trial "), "{err}");
    let mut two_args = PBT_ARGS.to_vec();
    two_args.extend(["--jobs", "2", "--threads", "2"]);
    let (two, _, _) = Walker::new(&two_args)
        .file("base.toml", BASE)
        .file("p.toml", PBT)
        .status(0);
    let record = same_sweep(&one, &two, "sw/p");
    let r = json(&one, "sw/p/sweep.json");
    assert_eq!(r["status"], "done");
    assert_eq!(r["budgets"], serde_json::json!([256, 512]));
    assert_eq!(r["pbt"]["generation_steps"], 256);
    let generations = r["generations"].as_array().unwrap();
    assert_eq!(generations.len(), 1);
    let g = &generations[0];
    let ranking: Vec<usize> = g["ranking"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_u64().unwrap() as usize)
        .collect();
    // The ranking is by the objective at 256 steps, best first.
    let at = |m: usize, k: usize| r["trials"][m]["scores"][k]["objective"].as_f64().unwrap();
    assert!(
        ranking.windows(2).all(|w| at(w[0], 0) >= at(w[1], 0)),
        "{record}"
    );
    // Four members at quantile 0.25: the worst copies the best (the only top member).
    let exploits = g["exploits"].as_array().unwrap();
    assert_eq!(exploits.len(), 1);
    let (best, worst) = (ranking[0], ranking[3]);
    assert_eq!(exploits[0]["member"], worst);
    assert_eq!(exploits[0]["from"], best);
    let copier = &r["trials"][worst];
    assert_eq!(copier["params"], exploits[0]["params"]);
    let schedule = copier["schedule"].as_array().unwrap();
    assert_eq!(schedule.len(), 2);
    assert_eq!(schedule[1]["steps"], 256);
    assert_eq!(schedule[1]["copied"], best);
    assert_ne!(schedule[1]["params"], schedule[0]["params"]);
    // Every value explored is in its domain.
    let new = &exploits[0]["params"];
    assert!(
        (1e-4..=1e-2).contains(&new["ppo.lr"].as_f64().unwrap()),
        "{new}"
    );
    assert!(
        (0.1..=0.3).contains(&new["ppo.clip"].as_f64().unwrap()),
        "{new}"
    );
    assert!(
        [0.0, 0.01].contains(&new["ppo.ent_coef"].as_f64().unwrap()),
        "{new}"
    );
    assert!(table.lines().count() == 5, "{table}");
    for plot in [
        "lineage.svg",
        "generations.svg",
        "schedule-ppo-lr.svg",
        "schedule-ppo-clip.svg",
        "objective-ppo-lr.svg",
    ] {
        assert!(one.path(&format!("sw/p/plots/{plot}")).is_file(), "{plot}");
    }
    assert!(!one.path("sw/p/plots/rungs.svg").exists());
    // The copy, by hand: the best member's first values to 256 steps of a 512-step run (its
    // step checkpoint), resumed with the copier's new values.
    let first = sets(&r["trials"][best]["schedule"][0]["params"]);
    let mut train: Vec<String> = [
        "train",
        "-c",
        "base.toml",
        "--steps",
        "512",
        "--out",
        "by-hand",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    train.extend(first.iter().cloned());
    let train: Vec<&str> = train.iter().map(String::as_str).collect();
    let (one, _, _) = one.again(&train).status(0);
    let mut resume = vec![
        "train".to_string(),
        "--resume".to_string(),
        "by-hand/tiny/checkpoints/step-000000000256.safetensors".to_string(),
    ];
    resume.extend(sets(new));
    let resume: Vec<&str> = resume.iter().map(String::as_str).collect();
    let (one, _, _) = one.again(&resume).status(0);
    let member = format!("sw/p/trial-{worst:03}");
    assert_eq!(
        tensors(&one.path(&format!("{member}/checkpoints/final.safetensors"))),
        tensors(&one.path("by-hand/tiny/checkpoints/final.safetensors"))
    );
    let rows = |p: &str| deterministic_metrics(&one.path(p));
    assert_eq!(
        rows(&format!("{member}/metrics.csv"))[2..],
        rows("by-hand/tiny/metrics.csv")[2..]
    );
    // The best member never copied: it is its first values trained straight through.
    let mut straight: Vec<String> = [
        "train",
        "-c",
        "base.toml",
        "--steps",
        "512",
        "--out",
        "straight",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    straight.extend(first);
    let straight: Vec<&str> = straight.iter().map(String::as_str).collect();
    let (one, _, _) = one.again(&straight).status(0);
    assert_eq!(
        tensors(&one.path(&format!(
            "sw/p/trial-{best:03}/checkpoints/final.safetensors"
        ))),
        tensors(&one.path("straight/tiny/checkpoints/final.safetensors"))
    );
}

/// A PBT sweep killed at any of the writes around the generation's end — the last trainings
/// of the generation, the copy, the record of the copy, the first trainings after it — and
/// run again with the same command ends with the record and the bits of an uninterrupted one.
/// The kill is `WALKER_FAULT`'s abort, as sudden as SIGKILL, before the n-th atomic write's
/// rename.
#[test]
fn a_killed_pbt_sweep_resumes_to_the_same_record() {
    let (whole, _, _) = Walker::new(&PBT_ARGS)
        .file("base.toml", BASE)
        .file("p.toml", PBT)
        .status(0);
    let record = std::fs::read_to_string(whole.path("sw/p/sweep.json")).unwrap();
    let r: serde_json::Value = serde_json::from_str(&record).unwrap();
    let copier = r["generations"][0]["exploits"][0]["member"]
        .as_u64()
        .unwrap();
    let copier_final = format!("sw/p/trial-{copier:03}/checkpoints/final.safetensors");
    let (mut copy_killed, mut record_killed) = (false, false);
    for n in 20..=30 {
        let w = Walker::new(&PBT_ARGS)
            .file("base.toml", BASE)
            .file("p.toml", PBT);
        let out = w
            .command()
            .env("WALKER_FAULT", format!("before-rename:{n}"))
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            None,
            "write {n}: the sweep was not killed"
        );
        let temps: Vec<String> = walk(&w.path("sw/p"))
            .into_iter()
            .filter(|p| p.ends_with(".tmp"))
            .collect();
        assert_eq!(temps.len(), 1, "write {n}: {temps:?}");
        let rows = |m: usize| {
            std::fs::read_to_string(w.path(&format!("sw/p/trial-{m:03}/metrics.csv")))
                .map_or(0, |t| t.lines().count() - 1)
        };
        let generation_done = (0..4).all(|m| rows(m) == 2);
        if generation_done && temps[0].contains(&format!("trial-{copier:03}/checkpoints/.final")) {
            copy_killed = true;
        }
        if temps[0].contains(".sweep.json") && !w.path("sw/p/sweep.json").exists() {
            record_killed = true;
        }
        let (w, _, _) = w.status(0);
        assert_eq!(
            std::fs::read_to_string(w.path("sw/p/sweep.json")).unwrap(),
            record,
            "killed at write {n} ({})",
            temps[0]
        );
        assert_eq!(
            tensors(&w.path(&copier_final)),
            tensors(&whole.path(&copier_final)),
            "killed at write {n} ({})",
            temps[0]
        );
    }
    assert!(
        copy_killed && record_killed,
        "the writes 20-30 no longer hold the copy and its record"
    );
}

/// Every file under `dir`, as paths.
fn walk(dir: &std::path::Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.to_string_lossy().into_owned());
        }
    }
    out
}

/// A PBT space is refused before anything trains when it holds a key that cannot change
/// mid-run or a domain with a value the config refuses (exploring may reach any), has one
/// member, or an interval that gives one generation or too many; one line each, naming the
/// key or setting and the fix.
#[test]
fn bad_pbt_spaces_are_refused_before_training() {
    // (a line added to [space], the interval, flags, the words of the one error line)
    let cases: [(&str, u64, &[&str], &[&str]); 7] = [
        (
            "\"ppo.vf_coef\" = { uniform = [-1.0, 1.0] }",
            256,
            &[],
            &["may try any value", "ppo.vf_coef = -1.0", "must be"],
        ),
        (
            "\"ppo.epochs\" = { choice = [1, 2] }",
            256,
            &[],
            &[
                "key `ppo.epochs`",
                "`ppo.epochs` cannot change mid-run",
                "ppo.lr, ppo.clip, ppo.ent_coef, ppo.vf_coef, ppo.max_grad_norm",
            ],
        ),
        (
            "\"run.envs\" = { choice = [2, 4] }",
            256,
            &[],
            &["`run.envs` cannot change mid-run"],
        ),
        ("", 256, &["--trials", "1"], &["at least 2 members"]),
        (
            "",
            256,
            &["--steps", "256"],
            &["interval = 256", "no member would ever copy"],
        ),
        ("", 1, &["--steps", "2e6"], &["more than 1000 generations"]),
        (
            "",
            256,
            &["--trials", "500", "--steps", "128000"],
            &[
                "500 members × 1 seeds × 500 generations",
                "more than 100000",
            ],
        ),
    ];
    for (extra, interval, args, words) in cases {
        let space = PBT.replace("interval = 256", &format!("interval = {interval}")) + extra + "\n";
        let mut all = vec!["sweep", "-c", "base.toml", "--space", "p.toml"];
        all.extend(args);
        let (w, _, err) = Walker::new(&all)
            .file("base.toml", BASE)
            .file("p.toml", &space)
            .status(2);
        for word in words {
            assert!(err.contains(word), "{extra} {args:?}: no {word:?} in {err}");
        }
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(!w.path("runs/p").exists(), "{extra} {args:?}");
    }
}

/// Issue 31: hostile sweep flags and space settings, held to tests/hostile.rs's rules: exit 2,
/// one error line naming the flag or key and its range, nothing written, no panic.
#[test]
fn hostile_sweep_inputs_are_refused_cleanly() {
    use crate::hostile::{assert_all_handled, case, Case};
    let sweep = |args: &[&str]| -> Vec<String> {
        ["sweep", "-c", "base.toml", "--space", "s.toml"]
            .iter()
            .chain(args)
            .map(|s| s.to_string())
            .collect()
    };
    let ok_space = "[space]\n\"ppo.lr\" = { log_uniform = [1e-4, 1e-2] }\n";
    let flags: &[(&[&str], &[&str])] = &[
        (&["--trials", "1e12"], &["--trials", "10000"]),
        (&["--trials", "1000000000000"], &["--trials", "10000"]),
        (&["--trials", "0"], &["--trials", "[1, 10000]"]),
        (&["--trials", "-3"], &["--trials"]),
        (&["--jobs", "0"], &["--jobs", "[1, 256]"]),
        (&["--jobs", "100000"], &["--jobs", "256"]),
        (&["--jobs", "nan"], &["--jobs"]),
        (&["--steps", "0"], &["--steps 0", "run.total_steps"]),
        (&["--steps", "1e30"], &["--steps", "whole number"]),
        (&["--steps", "-5"], &["--steps"]),
    ];
    let settings: &[(&str, &[&str])] = &[
        ("trials = 0", &["trials = 0", "[1, 10000]"]),
        ("trials = 100000", &["trials = 100000", "[1, 10000]"]),
        ("trials = -1", &["line 2"]),
        ("seeds_per_trial = 0", &["seeds_per_trial", "[1, 100]"]),
        ("seeds_per_trial = 1000", &["seeds_per_trial", "[1, 100]"]),
        ("batch = 0", &["batch = 0"]),
        ("startup_trials = 0", &["startup_trials = 0"]),
        ("candidates = 0", &["candidates = 0"]),
        ("candidates = 1000000000", &["candidates", "[1, 10000]"]),
        ("grid_points = 0", &["grid_points = 0"]),
        ("grid_points = 5000", &["grid_points", "[1, 1000]"]),
        (
            "reduction_factor = 1",
            &["reduction_factor = 1", "[2, 1000]"],
        ),
        (
            "reduction_factor = 1000000",
            &["reduction_factor", "[2, 1000]"],
        ),
        ("reduction_factor = 1e9", &["line 2", "reduction_factor"]),
        ("reduction_factor = -3", &["line 2", "reduction_factor"]),
        ("min_steps = 0", &["min_steps = 0"]),
        (
            "min_steps = 10000000000000",
            &["min_steps", "1000000000000"],
        ),
        ("quantile = 0.6", &["quantile = 0.6", "(0, 0.5]"]),
        ("quantile = 0", &["quantile = 0", "(0, 0.5]"]),
        ("quantile = 0.0", &["quantile = 0", "(0, 0.5]"]),
        ("quantile = -0.25", &["quantile = -0.25", "(0, 0.5]"]),
        ("quantile = nan", &["quantile = NaN", "(0, 0.5]"]),
        ("quantile = inf", &["quantile = inf", "(0, 0.5]"]),
        (
            "resample_probability = 1.5",
            &["resample_probability = 1.5", "[0, 1]"],
        ),
        (
            "resample_probability = -0.1",
            &["resample_probability", "[0, 1]"],
        ),
        (
            "resample_probability = nan",
            &["resample_probability", "[0, 1]"],
        ),
        ("interval = 0", &["interval = 0", "[1, 1000000000000]"]),
        (
            "interval = 10000000000000",
            &["interval", "[1, 1000000000000]"],
        ),
        ("interval = -256", &["line 2", "interval"]),
        ("sampler = \"bayes\"", &["line 2", "bayes"]),
        ("scheduler = \"asha\"", &["line 2", "asha"]),
        ("direction = \"up\"", &["line 2", "up"]),
        ("objective = \"\"", &["objective", "no metrics.csv column"]),
        ("seed = -1", &["line 2", "seed"]),
        ("seed = 1.5", &["line 2", "seed"]),
        ("turbo = true", &["line 2", "turbo"]),
    ];
    let mut cases: Vec<Case> = Vec::new();
    for (args, words) in flags {
        let args = sweep(args);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        cases.push(
            case(&format!("sweep {}", args[5..].join(" ")), &args, 2, words)
                .with("base.toml", BASE)
                .with("s.toml", ok_space),
        );
    }
    for (line, words) in settings {
        let args = sweep(&[]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        cases.push(
            case(&format!("[sweep] {line}"), &args, 2, words)
                .with("base.toml", BASE)
                .with("s.toml", format!("[sweep]\n{line}\n{ok_space}")),
        );
    }
    assert_all_handled(&cases);
}

/// Asserts that two sweeps wrote the same `sweep.json` and `best.toml` under `dir`, byte for
/// byte, and returns the record.
fn same_sweep(one: &Walker, two: &Walker, dir: &str) -> String {
    let read =
        |w: &Walker, f: &str| std::fs::read_to_string(w.path(&format!("{dir}/{f}"))).unwrap();
    let record = read(one, "sweep.json");
    assert_eq!(record, read(two, "sweep.json"));
    assert_eq!(read(one, "best.toml"), read(two, "best.toml"));
    record
}
