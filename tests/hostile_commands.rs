//! A corpus of hostile inputs for the commands besides `train` (issue 28): every numeric flag
//! of bench, eval, plot, render and export and `--seeds` out of its range, every write path
//! aimed at an input, malformed metrics and checkpoints whose counters are impossible, and
//! finite but absurd config values. Each is held to `tests/hostile.rs`'s rules (its harness
//! runs them): the exit code, one `error` line holding the words, no panic or abort, nothing
//! written, a time limit.

use crate::hostile::{assert_all_handled, case, good_checkpoint, Case};
use crate::support::{Walker, TINY};

/// The good checkpoint, as it sits in a run directory `runs/x` and as a loose file `c.st`.
fn with_run(c: Case, ckpt: &[u8]) -> Case {
    c.with("runs/x/.walker-run", "a run directory written by walker\n")
        .with("runs/x/config.toml", TINY)
        .with("runs/x/metrics.csv", METRICS)
        .with("runs/x/checkpoints/final.safetensors", ckpt.to_vec())
        .with("c.safetensors", ckpt.to_vec())
}

/// A group `g` of two finished seeds, each with `metrics` as its metrics.csv.
fn with_group(c: Case, ckpt: &[u8], metrics: &str) -> Case {
    let mut c = c;
    for s in ["seed-1", "seed-2"] {
        c = c
            .with(
                &format!("g/{s}/.walker-run"),
                "a run directory written by walker\n",
            )
            .with(&format!("g/{s}/metrics.csv"), metrics)
            .with(
                &format!("g/{s}/checkpoints/final.safetensors"),
                ckpt.to_vec(),
            );
    }
    c
}

const METRICS: &str = "update,env_steps,wall_seconds,return_mean\n1,128,0.1,3.5\n2,256,0.2,4.0\n";

/// Every numeric flag out of its range: (args, the flag and its range's end).
fn flag_cases() -> Vec<Case> {
    let bad: &[(&[&str], &[&str])] = &[
        (&["bench", "--seconds", "1e20"], &["--seconds", "3600"]),
        (&["bench", "--seconds", "nan"], &["--seconds", "finite"]),
        (&["bench", "--seconds", "-inf"], &["--seconds"]),
        (&["bench", "--seconds", "0.1"], &["--seconds", "0.3"]),
        (&["bench", "--threads", "2147483647"], &["--threads", "256"]),
        (
            &["bench", "--threads", "100000", "--seconds", "1"],
            &["--threads", "256"],
        ),
        (&["bench", "--threads", "0"], &["--threads"]),
        (&["bench", "--envs", "100000000"], &["--envs", "1024"]),
        (&["bench", "--envs", "0"], &["--envs"]),
        (&["bench", "--seed", "-1"], &["--seed"]),
        (&["bench", "--seed", "18446744073709551616"], &["--seed"]),
        (
            &["eval", "c.st", "--resamples", "1000000000000"],
            &["--resamples", "100000"],
        ),
        (&["eval", "c.st", "--resamples", "0"], &["--resamples"]),
        (
            &["eval", "c.st", "--target", "-inf"],
            &["--target", "finite"],
        ),
        (&["eval", "c.st", "--target", "nan"], &["--target"]),
        (
            &["eval", "c.st", "--target", "1e300"],
            &["--target", "1000000000"],
        ),
        (&["eval", "c.st", "--threads", "0"], &["--threads"]),
        (
            &["eval", "c.st", "--threads", "100000"],
            &["--threads", "1024"],
        ),
        (&["eval", "c.st", "-n", "10001"], &["--episodes", "10000"]),
        (&["eval", "c.st", "--seed", "1.5"], &["--seed"]),
        (&["plot", "runs/x", "--resamples", "0"], &["--resamples"]),
        (&["plot", "runs/x", "--resamples", "1e12"], &["--resamples"]),
        (&["plot", "runs/x", "--seed", "-5"], &["--seed"]),
        (
            &["render", "c.st", "-o", "v.mp4", "--fps", "1e9"],
            &["--fps", "240"],
        ),
        (
            &["render", "c.st", "-o", "v.gif", "--fps", "0.001"],
            &["--fps", "0.1"],
        ),
        (
            &["render", "c.st", "-o", "v.gif", "--fps", "-25"],
            &["--fps"],
        ),
        (
            &["render", "c.st", "-o", "v.gif", "--fps", "inf"],
            &["--fps"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--width", "0"],
            &["--width", "16"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--width", "100000"],
            &["--width", "4096"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--height", "5"],
            &["--height"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--steps", "0"],
            &["--steps"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--steps", "1000000000"],
            &["--steps", "100000"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--seconds", "1e9"],
            &["--seconds", "800"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "--seconds", "-1"],
            &["--seconds"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "-n", "0"],
            &["--episodes"],
        ),
        (
            &["render", "c.st", "-o", "v.mp4", "-n", "1000"],
            &["--episodes", "100"],
        ),
        (
            &[
                "render",
                "c.st",
                "-o",
                "v.mp4",
                "--seed",
                "18446744073709551616",
            ],
            &["--seed"],
        ),
        (&["train", "--seeds", "1,2", "--jobs", "0"], &["--jobs"]),
        (
            &["train", "--seeds", "1,2", "--jobs", "100000"],
            &["--jobs", "256"],
        ),
    ];
    bad.iter()
        .map(|(args, words)| case(&format!("flag: {}", args.join(" ")), args, 2, words))
        .collect()
}

/// `--seeds` whose total is past the cap, however it is split.
fn seed_cases() -> Vec<Case> {
    let ten: Vec<String> = (0..10)
        .map(|i| format!("{}-{}", i * 10_000, i * 10_000 + 9_999))
        .collect();
    let ten = ten.join(",");
    let many: Vec<String> = (0..15_000).map(|i| i.to_string()).collect();
    let many = many.join(",");
    [
        (ten.as_str(), "in all"),
        ("0-18446744073709551615", "in all"),
        ("1-6000,7000-13000", "in all"),
        (many.as_str(), "in all"),
        ("9-3", "backwards"),
    ]
    .iter()
    .map(|(spec, word)| {
        case(
            &format!("seeds {}", &spec[..spec.len().min(30)]),
            &["train", "--seeds", spec],
            2,
            &["--seeds", word],
        )
    })
    .collect()
}

/// Outputs aimed at inputs, directly, through `..` or a symlink, and at a run's own files.
fn write_cases(ckpt: &[u8]) -> Vec<Case> {
    let run_ckpt = "runs/x/checkpoints/final.safetensors";
    let mut v = vec![
        case(
            "export -o its input",
            &["export", run_ckpt, "-o", run_ckpt],
            2,
            &["--output", "the input"],
        ),
        case(
            "export -o the input through ..",
            &["export", "c.safetensors", "-o", "runs/../c.safetensors"],
            2,
            &["--output", "the input"],
        ),
        case(
            "export -o a symlink to the input",
            &["export", "c.safetensors", "-o", "l.safetensors"],
            2,
            &["--output", "both are"],
        ),
        case(
            "export into a run's checkpoints",
            &["export", "c.safetensors", "-o", "runs/x/checkpoints/p.onnx"],
            2,
            &["--output", "run directory"],
        ),
        case(
            "export over a run's metrics",
            &["export", "c.safetensors", "-o", "runs/x/metrics.csv"],
            2,
            &["--output", "metrics.csv"],
        ),
        case(
            "export --mean-actions over its observations",
            &[
                "export",
                "c.safetensors",
                "--mean-actions",
                "o.npy",
                "-o",
                "o.npy",
            ],
            2,
            &["--output", "o.npy"],
        ),
        case(
            "plot -o its metrics",
            &["plot", "runs/x", "-o", "runs/x/metrics.csv"],
            2,
            &["--out", "the input"],
        ),
        case(
            "plot -o a symlink to its metrics",
            &["plot", "runs/x", "-o", "m.svg"],
            2,
            &["--out", "the input"],
        ),
        case(
            "plot -o a run's config",
            &["plot", "runs/x", "-o", "runs/x/config.toml"],
            2,
            &["--out", "config.toml"],
        ),
        case(
            "eval --plot over a checkpoint",
            &["eval", "c.safetensors", run_ckpt, "--plot", "c.safetensors"],
            2,
            &["--plot", "the input"],
        ),
        case(
            "eval --profile into a run",
            &["eval", "g", "--profile", "g/seed-1/metrics.csv"],
            2,
            &["--profile", "run directory"],
        ),
        case(
            "render over a checkpoint through a symlink",
            &["render", "c.safetensors", "-o", "v.gif"],
            2,
            &["--out", "the input"],
        ),
        case(
            "render into a run's checkpoints",
            &["render", "c.safetensors", "-o", "runs/x/checkpoints/v.mp4"],
            2,
            &["--out", "run directory"],
        ),
        case(
            "render into a folder of other files",
            &["render", "c.safetensors", "-o", "frames"],
            2,
            &["--out", "notes.txt"],
        ),
        case(
            "render into a run directory",
            &["render", "c.safetensors", "-o", "runs/x", "--steps", "2"],
            2,
            &["--out", "runs/x"],
        ),
    ];
    for c in &mut v {
        let mut with = with_group(with_run(case("", &[], 0, &[]), ckpt), ckpt, METRICS);
        with.files.push(("o.npy".into(), b"\x93NUMPY".to_vec()));
        with.files
            .push(("frames/notes.txt".into(), b"mine".to_vec()));
        c.files = with.files;
    }
    v[2].links
        .push(("l.safetensors".into(), "c.safetensors".into()));
    v[7].links
        .push(("m.svg".into(), "runs/x/metrics.csv".into()));
    v[11].links.push(("v.gif".into(), "c.safetensors".into()));
    v
}

/// metrics.csv that a run could not have written, each plotted.
fn metrics_cases() -> Vec<Case> {
    let full = METRICS;
    let bad: &[(&str, String, &[&str])] = &[
        (
            "cut mid-number",
            full[..full.len() - 2].to_string(),
            &["line 3", "cut short"],
        ),
        (
            "cut mid-row",
            full[..full.len() - 6].to_string(),
            &["line 3", "cut short"],
        ),
        (
            "header only, cut",
            "update,env_st".to_string(),
            &["line 1", "header"],
        ),
        (
            "a stray field",
            format!("{full}3,384,0.3,4.5,9\n"),
            &["line 4", "5 fields"],
        ),
        (
            "a missing field",
            format!("{full}3,384,0.3\n"),
            &["line 4", "3 fields"],
        ),
        (
            "a word for a number",
            format!("{full}3,384,0.3,lots\n"),
            &["line 4", "return_mean"],
        ),
        (
            "steps going back",
            format!("{full}3,128,0.3,4.5\n"),
            &["line 4", "count up"],
        ),
        (
            "an update repeated",
            format!("{full}2,384,0.3,4.5\n"),
            &["line 4", "count up"],
        ),
        (
            "fractional steps",
            format!("{full}3,384.5,0.3,4.5\n"),
            &["line 4", "whole"],
        ),
        (
            "a blank line",
            format!("{full}\n3,384,0.3,4.5\n"),
            &["line 4"],
        ),
        (
            "not walker's",
            "a,b\n1,2\n".to_string(),
            &["line 1", "not a walker metrics"],
        ),
        (
            "a column twice",
            "update,env_steps,update\n1,2,3\n".to_string(),
            &["twice"],
        ),
        ("binary", "\u{0}\u{1}\u{2}\n".to_string(), &["metrics.csv"]),
    ];
    let mut v: Vec<Case> = bad
        .iter()
        .map(|(name, text, words)| {
            let mut words = words.to_vec();
            words.push("runs/r/metrics.csv");
            case(&format!("metrics: {name}"), &["plot", "runs/r"], 2, &words)
                .with("runs/r/metrics.csv", text.as_str())
        })
        .collect();
    v.push(
        case(
            "metrics.csv a directory",
            &["plot", "runs/r"],
            2,
            &["metrics.csv", "not a regular file"],
        )
        .with("runs/r/metrics.csv/x", "")
        .with("runs/r/checkpoints/x", ""),
    );
    v
}

/// Checkpoints whose counters are impossible, evaluated and resumed; work the bootstrap or a
/// render cannot do in reasonable time or memory; finite but absurd config values.
fn plan_cases(bag: &walker::checkpoint::TensorBag, ckpt: &[u8]) -> Vec<Case> {
    type Edit<'a> = &'a [(&'a str, &'a str)];
    let counters: &[(&str, Edit, &str)] = &[
        (
            "env_steps u64::MAX",
            &[("env_steps", "18446744073709551615")],
            "env_steps",
        ),
        (
            "steps beyond the total",
            &[("env_steps", "1024"), ("update", "8")],
            "env_steps",
        ),
        ("update disagrees with steps", &[("update", "3")], "update"),
        (
            "update u64::MAX",
            &[("update", "18446744073709551615")],
            "update",
        ),
        (
            "more episodes than steps",
            &[("episodes", "100000")],
            "episodes",
        ),
        (
            "more diverged than episodes",
            &[("diverged", "100000")],
            "diverged",
        ),
        ("wall time NaN", &[("wall_seconds", "NaN")], "wall_seconds"),
        ("best return NaN", &[("best_return", "NaN")], "best_return"),
    ];
    let mut v = Vec::new();
    for (name, meta, field) in counters {
        let mut b = bag.clone();
        for (k, val) in *meta {
            b.set_meta(k, val);
        }
        let bytes = b.to_bytes();
        let words = [format!("`{field}`"), "ckpt.safetensors".to_string()];
        let words: Vec<&str> = words.iter().map(String::as_str).collect();
        v.push(
            case(
                &format!("counters: {name}"),
                &["eval", "runs/x/checkpoints/ckpt.safetensors", "-n", "1"],
                2,
                &words,
            )
            .with("runs/x/checkpoints/ckpt.safetensors", bytes.clone()),
        );
        v.push(
            case(
                &format!("resume counters: {name}"),
                &["train", "--resume", "runs/x/checkpoints/ckpt.safetensors"],
                2,
                &words,
            )
            .with("runs/x/checkpoints/ckpt.safetensors", bytes)
            .with("runs/x/.walker-run", "a run directory written by walker\n")
            .with("runs/x/metrics.csv", METRICS),
        );
    }
    let long: String = std::iter::once("update,env_steps,wall_seconds,return_mean\n".to_string())
        .chain((1..=100_000).map(|i| format!("{i},{},0.1,1.5\n", i * 128)))
        .collect();
    v.push(
        case(
            "resume to fewer steps than done",
            &[
                "train",
                "--resume",
                "runs/x/checkpoints/final.safetensors",
                "--steps",
                "256",
            ],
            2,
            &["--steps 256", "512 env steps"],
        )
        .with("runs/x/checkpoints/final.safetensors", ckpt.to_vec())
        .with("runs/x/.walker-run", "a run directory written by walker\n")
        .with("runs/x/metrics.csv", METRICS),
    );
    v.push(with_group(
        case(
            "eval: bootstrap of hours",
            &["eval", "g", "-n", "10000", "--resamples", "100000"],
            2,
            &["--resamples", "resamples"],
        ),
        ckpt,
        METRICS,
    ));
    v.push(with_group(
        case(
            "plot: bands of hours",
            &["plot", "g", "--resamples", "100000"],
            2,
            &["--resamples", "resamples"],
        ),
        ckpt,
        &long,
    ));
    let many: Vec<&str> = std::iter::once("render")
        .chain(std::iter::repeat_n("c.safetensors", 101))
        .chain(["-o", "v.mp4"])
        .collect();
    v.push(
        case(
            "render: 101 tiles",
            &many,
            2,
            &["101 checkpoints", "at most 100"],
        )
        .with("c.safetensors", ckpt.to_vec()),
    );
    v.push(
        case(
            "render: too many frames",
            &[
                "render",
                "c.safetensors",
                "-o",
                "v.mp4",
                "-n",
                "100",
                "--steps",
                "100000",
                "--fps",
                "240",
            ],
            2,
            &["frames", "--episodes"],
        )
        .with("c.safetensors", ckpt.to_vec()),
    );
    v.push(
        case(
            "eval a config",
            &["eval", "good.toml"],
            2,
            &[
                "good.toml",
                "not a safetensors checkpoint",
                "walker train --config",
            ],
        )
        .with("good.toml", TINY),
    );
    v.push(
        case(
            "export a config",
            &["export", "good.toml", "-o", "p.onnx"],
            2,
            &["not a safetensors checkpoint"],
        )
        .with("good.toml", TINY),
    );
    v.push(
        case(
            "bench a config as its policy",
            &[
                "bench",
                "--policy",
                "good.toml",
                "--no-learning",
                "--seconds",
                "0.3",
            ],
            2,
            &["not a safetensors checkpoint"],
        )
        .with("good.toml", TINY),
    );
    let configs: &[(&str, &str, &[&str])] = &[
        ("log_std_init 1e300", "[policy]\nlog_std_init = 1e300\n", &["policy.log_std_init", "[-20, 5]"]),
        ("log_std_init -1e300", "[policy]\nlog_std_init = -1e300\n", &["policy.log_std_init"]),
        ("log_std_init 710", "[policy]\nlog_std_init = 710.0\n", &["policy.log_std_init"]),
        ("forward reward weight 1e300", "[env]\nforward_reward_weight = 1e300\n", &["env.forward_reward_weight", "1e6"]),
        ("healthy reward -1e300", "[env]\nhealthy_reward = -1e300\n", &["env.healthy_reward", "1e6"]),
        ("ctrl cost weight 1e7", "[env]\nctrl_cost_weight = 1e7\n", &["env.ctrl_cost_weight", "1e6"]),
        (
            "fd test policies past memory",
            "algo = \"fd\"\n[policy]\nkind = \"mlp\"\nhidden = [4096, 4096]\n[fd]\ndirections = 100000\ntop_directions = 100\n",
            &["fd.directions", "test policies"],
        ),
    ];
    for (name, text, words) in configs {
        v.push(
            case(
                &format!("config: {name}"),
                &["train", "--config", "c.toml"],
                2,
                words,
            )
            .with("c.toml", *text),
        );
    }
    v
}

/// The whole corpus, at least 40 inputs; all failures are reported together.
#[test]
fn issue_28_hostile_command_inputs_are_refused_cleanly() {
    let (bag, ckpt) = good_checkpoint();
    let mut flags = flag_cases();
    for c in &mut flags {
        // Flags are refused while parsing, before any file is read; a real file anyway, so
        // that no case passes by failing to find its input.
        c.files = with_run(case("", &[], 0, &[]), &ckpt).files;
        for a in &mut c.args {
            if a == "c.st" {
                *a = "c.safetensors".into();
            }
        }
    }
    let parts = [
        flags,
        seed_cases(),
        write_cases(&ckpt),
        metrics_cases(),
        plan_cases(&bag, &ckpt),
    ];
    eprintln!(
        "hostile command corpus: {} flags, {} seed lists, {} write paths, {} metrics files, {} plans",
        parts[0].len(),
        parts[1].len(),
        parts[2].len(),
        parts[3].len(),
        parts[4].len()
    );
    let cases: Vec<Case> = parts.into_iter().flatten().collect();
    assert!(cases.len() >= 100, "only {} cases", cases.len());
    let t = std::time::Instant::now();
    assert_all_handled(&cases);
    eprintln!(
        "{} cases in {:.1} s",
        cases.len(),
        t.elapsed().as_secs_f64()
    );
}

/// Issue 28: `bench --threads N` keeps to `--seconds` whatever N: the thread counts that do
/// not fit are left out and the report says so (before, 64 threads took minutes).
#[test]
fn issue_28_bench_keeps_to_its_seconds() {
    let t = std::time::Instant::now();
    let (_, stdout, _) = Walker::new(&[
        "bench",
        "--threads",
        "64",
        "--seconds",
        "0.3",
        "--no-learning",
    ])
    .status(0);
    let took = t.elapsed().as_secs_f64();
    assert!(took < 10.0, "took {took:.1} s:\n{stdout}");
    assert!(stdout.contains("threads not measured"), "{stdout}");
}

/// Issue 27 #3 and 28: PNG frames rendered into a folder of an earlier render's frames
/// replace them (and say so); a render stopped by Ctrl-C leaves no partial video behind.
#[test]
fn issue_28_renders_replace_their_own_frames_and_leave_no_part() {
    let (w, _, _) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", TINY)
        .status(0);
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let frames = |w: &Walker| std::fs::read_dir(w.path("f")).unwrap().count();
    let args = |steps: &'static str| {
        [
            "render", ckpt, "-o", "f", "--steps", steps, "--width", "32", "--height", "32",
        ]
    };
    let (w, _, _) = w.again(&args("6")).status(0);
    assert_eq!(frames(&w), 6);
    let (w, stdout, _) = w.again(&args("2")).status(0);
    assert_eq!(frames(&w), 2, "old frames stayed");
    assert!(stdout.contains("replaced the 6 frames"), "{stdout}");
    let w = w.again(&["render", ckpt, ckpt, "-o", "v.mp4", "-n", "20"]);
    let child = w
        .command()
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let part = w.path("v.mp4.part");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while !part.exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "the render never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(!part.exists() && !w.path("v.mp4").exists(), "{stderr}");
}
