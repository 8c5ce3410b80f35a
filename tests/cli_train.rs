//! Training, evaluation, resume and determinism through the real binary.

use crate::support::{assert_same_run, deterministic_metrics, tensors, trained, Walker, TINY};

#[test]
fn train_writes_a_complete_run_directory() {
    let (w, _, stderr) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    assert!(
        stderr.contains("walker eval runs/tiny/checkpoints/final.safetensors"),
        "{stderr}"
    );
    let run = w.path("runs/tiny");
    for f in [
        "config.toml",
        "metrics.csv",
        "curve.svg",
        "checkpoints/final.safetensors",
    ] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    // 512 steps / 128 per update = 4 updates; periodic checkpoint after update 2.
    assert!(run
        .join("checkpoints/step-000000000256.safetensors")
        .is_file());
    let rows = deterministic_metrics(&run.join("metrics.csv"));
    assert_eq!(rows.len(), 4);
    // The resolved config is a valid config that names every section.
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(cfg.contains("[ppo]") && cfg.contains("[env]") && cfg.contains("seed = 3"));
    // A second run with the same name gets its own directory.
    let (w, _, _) = w.status(0);
    assert!(w
        .path("runs/tiny-2/checkpoints/final.safetensors")
        .is_file());
}

#[test]
fn eval_reports_returns_and_draws_a_box_plot_for_several_checkpoints() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let (w, out, _) = w
        .again(&["eval", "runs/tiny/checkpoints/final.safetensors", "-n", "3"])
        .status(0);
    assert!(
        out.contains("deterministic") && out.contains("final.safetensors"),
        "{out}"
    );
    let (w, out, _) = w
        .again(&[
            "eval",
            "runs/tiny/checkpoints/step-000000000256.safetensors",
            "runs/tiny/checkpoints/final.safetensors",
            "-n",
            "3",
            "--json",
            "--stochastic",
            "--plot",
            "boxes.svg",
        ])
        .status(0);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let runs = v.as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["returns"].as_array().unwrap().len(), 3);
    assert_eq!(runs[0]["env_steps"], 256);
    let svg = std::fs::read_to_string(w.path("boxes.svg")).unwrap();
    assert!(svg.starts_with("<svg") || svg.contains("<svg"));
}

#[test]
fn eval_is_reproducible_for_a_seed() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let args = [
        "eval",
        "runs/tiny/checkpoints/final.safetensors",
        "-n",
        "4",
        "--json",
        "--seed",
        "5",
    ];
    let (w, a, _) = w.again(&args).status(0);
    let (_, b, _) = w.again(&args).status(0);
    assert_eq!(a, b);
}

#[test]
fn one_and_two_threads_train_identical_bits() {
    let (a, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--threads", "1"])
        .file("tiny.toml", TINY)
        .status(0);
    let (b, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--threads", "2"])
        .file("tiny.toml", TINY)
        .status(0);
    assert_same_run(&a, &b);
}

/// N steps, resume, N more steps equals 2N steps in one go (learning rate not annealed, so the
/// two schedules agree).
#[test]
fn resume_continues_exactly() {
    let cfg = TINY.replace("[ppo]", "[ppo]\nanneal_lr = false");
    let (once, _, _) = Walker::new(&["train", "--config", "c.toml", "--steps", "512"])
        .file("c.toml", &cfg)
        .status(0);
    let (split, _, _) = Walker::new(&["train", "--config", "c.toml", "--steps", "256"])
        .file("c.toml", &cfg)
        .status(0);
    let split = split.resume_final("512");
    assert_same_run(&once, &split);
}

/// Resuming from a periodic checkpoint of an annealed run reproduces the rest of that run.
#[test]
fn resume_from_a_periodic_checkpoint_reproduces_the_run() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let full = tensors(&w.path("runs/tiny/checkpoints/final.safetensors"));
    let full_metrics = deterministic_metrics(&w.path("runs/tiny/metrics.csv"));
    std::fs::remove_file(w.path("runs/tiny/checkpoints/final.safetensors")).unwrap();
    let (w, _, _) = w
        .again(&[
            "train",
            "--resume",
            "runs/tiny/checkpoints/step-000000000256.safetensors",
        ])
        .status(0);
    assert_eq!(
        full,
        tensors(&w.path("runs/tiny/checkpoints/final.safetensors"))
    );
    assert_eq!(
        full_metrics,
        deterministic_metrics(&w.path("runs/tiny/metrics.csv"))
    );
}

/// Issue 31: `train --resume --set` changes each key a resumed run reads afresh, and the value
/// is used from the next update on: the rows to the checkpoint stay the run's, the policy and
/// value weights after it differ from a plain resume's, `config.toml` and the later
/// checkpoints record the value (a plain resume from one of them ends where the changed run
/// ends), and `ppo.lr` is seen exactly: the annealed rate of update u of U is lr · (1 − (u−1)/U).
/// A key that cannot change mid-run is refused, naming it and the keys that can, before the
/// checkpoint is read.
#[test]
fn resume_takes_each_changeable_key() {
    // 4 updates of 128 steps, a step checkpoint after each but the last.
    let cfg = TINY.replace("checkpoint_every = 2", "checkpoint_every = 1");
    let (mut w, _, _) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", &cfg)
        .status(0);
    let run = "runs/tiny";
    let (plain_rows, plain_final) = (
        deterministic_metrics(&w.path(&format!("{run}/metrics.csv"))),
        tensors(&w.path(&format!("{run}/checkpoints/final.safetensors"))),
    );
    let half = format!("{run}/checkpoints/step-000000000256.safetensors");
    let later = format!("{run}/checkpoints/step-000000000384.safetensors");
    for (key, value) in [
        ("ppo.lr", 1e-3),
        // Small enough to bind in a tiny run's few minibatch steps.
        ("ppo.clip", 1e-4),
        ("ppo.ent_coef", 0.1),
        ("ppo.vf_coef", 2.0),
        ("ppo.max_grad_norm", 0.05),
    ] {
        let set = format!("{key}={value:?}");
        w = w
            .again(&["train", "--resume", &half, "--set", &set])
            .status(0)
            .0;
        let rows = deterministic_metrics(&w.path(&format!("{run}/metrics.csv")));
        assert_eq!(rows[..2], plain_rows[..2], "{key}");
        let changed = tensors(&w.path(&format!("{run}/checkpoints/final.safetensors")));
        let weights = |t: &[(String, Vec<u8>)]| -> Vec<Vec<u8>> {
            t.iter()
                .filter(|(n, _)| n.starts_with("policy.") || n.starts_with("value."))
                .map(|(_, b)| b.clone())
                .collect()
        };
        assert!(!weights(&changed).is_empty());
        assert!(
            weights(&changed) != weights(&plain_final),
            "{key} had no effect"
        );
        let config: toml::Table = std::fs::read_to_string(w.path(&format!("{run}/config.toml")))
            .unwrap()
            .parse()
            .unwrap();
        let (section, name) = key.split_once('.').unwrap();
        assert_eq!(config[section][name].as_float(), Some(value), "{key}");
        if key == "ppo.lr" {
            let lr = w.metrics_column("lr");
            assert_eq!(lr[2..], [value * 0.5, value * 0.25]);
        }
        // The later checkpoint carries the value: resumed plainly it ends the same.
        std::fs::remove_file(w.path(&format!("{run}/checkpoints/final.safetensors"))).unwrap();
        w = w.again(&["train", "--resume", &later]).status(0).0;
        assert_eq!(
            tensors(&w.path(&format!("{run}/checkpoints/final.safetensors"))),
            changed,
            "{key}"
        );
    }
    for set in ["run.envs=4", "ppo.epochs=3", "policy.hidden=[4]"] {
        let (again, _, err) = w
            .again(&["train", "--resume", "missing.safetensors", "--set", set])
            .status(2);
        w = again;
        let key = set.split('=').next().unwrap();
        assert!(
            err.contains(&format!("`{key}` cannot change mid-run"))
                && err.contains("ppo.lr, ppo.clip, ppo.ent_coef, ppo.vf_coef, ppo.max_grad_norm"),
            "{set}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    let (_, _, err) = w
        .again(&["train", "--resume", &half, "--seed", "4"])
        .status(2);
    assert!(
        err.contains("only --steps, --threads and --set of ppo.lr"),
        "{err}"
    );
}

#[test]
fn ctrl_c_writes_a_checkpoint_and_exits_130() {
    let cfg = TINY.replace("total_steps = 512", "total_steps = 100000000");
    let w = Walker::new(&["train", "--config", "c.toml"]).file("c.toml", &cfg);
    let out = w.interrupted_once_training("runs/tiny/metrics.csv");
    assert_eq!(out.status.code(), Some(130));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("interrupted") && stderr.contains("--resume"),
        "{stderr}"
    );
    // A stop the user asked for is not an error (issue 27 #18).
    assert!(
        stderr.contains("stopped by Ctrl-C: checkpoint written to"),
        "{stderr}"
    );
    assert!(!stderr.contains("error:"), "{stderr}");
    let ckpt = w.path("runs/tiny/checkpoints/interrupted.safetensors");
    assert!(!tensors(&ckpt).is_empty());
    // And it resumes.
    let bag = walker::checkpoint::TensorBag::load(&ckpt).unwrap();
    let done: u64 = bag.meta_num("env_steps").unwrap();
    let more = (done + 256).to_string();
    let (w, _, _) = w
        .again(&[
            "train",
            "--resume",
            "runs/tiny/checkpoints/interrupted.safetensors",
            "--steps",
            &more,
        ])
        .status(0);
    assert!(w.path("runs/tiny/checkpoints/final.safetensors").is_file());
}

#[test]
fn plot_draws_several_runs_and_rejects_a_non_run() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let (w, _, _) = w.status(0);
    let (w, out, _) = w
        .again(&["plot", "runs/tiny", "runs/tiny-2", "-o", "both.svg"])
        .status(0);
    assert!(out.contains("both.svg"));
    let svg = std::fs::read_to_string(w.path("both.svg")).unwrap();
    assert!(svg.contains("tiny-2") && svg.contains("<svg"));
    // Any column, by name; a missing one is named, with the columns there are.
    let (w, _, _) = w
        .again(&["plot", "runs/tiny", "--y", "approx_kl", "-o", "kl.svg"])
        .status(0);
    let kl = std::fs::read_to_string(w.path("kl.svg")).unwrap();
    assert!(
        kl.contains("approx_kl") && !kl.contains("mean return"),
        "{kl}"
    );
    // Bad input exits 2, as everywhere (issue 27 #14).
    let (w, _, stderr) = w.again(&["plot", "runs/tiny", "--y", "speed"]).status(2);
    assert!(
        stderr.contains("no `speed` column") && stderr.contains("approx_kl"),
        "{stderr}"
    );
    let (_, _, stderr) = w.again(&["plot", "nowhere"]).status(2);
    assert!(stderr.contains("nowhere/metrics.csv"), "{stderr}");
}

/// `walker bench --policy` times the pool under a trained policy next to random controls; a
/// policy for another model's sizes is refused with a message that names the fix.
#[test]
fn bench_times_the_pool_under_a_policy() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let args = [
        "bench",
        "--no-learning",
        "--seconds",
        "0.6",
        "--threads",
        "1",
    ];
    let (w, out, _) = w
        .again(&[&args[..], &["--json", "--policy", ckpt]].concat())
        .status(0);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let p = &v["policy_pool"];
    let (under, random) = (
        p["env_steps_per_s"].as_f64(),
        p["random_env_steps_per_s"].as_f64(),
    );
    assert!(under.unwrap() > 0.0 && random.unwrap() > 0.0, "{p}");
    // (serde_json's float parsing may differ from the printed value in the last bit)
    let ratio = p["ratio"].as_f64().unwrap();
    assert!(
        (ratio - under.unwrap() / random.unwrap()).abs() < 1e-12 * ratio,
        "{p}"
    );
    let (w, out, _) = w.again(&args).status(0);
    assert!(
        out.contains("one env, one thread") && !out.contains("pool under"),
        "{out}"
    );
    // The built-in walker without its last motor: 5 actions instead of 6.
    let walker = include_str!("../models/walker2d.xml");
    let five = walker
        .lines()
        .filter(|l| !l.contains("<motor name=\"foot_left_joint\""))
        .collect::<Vec<_>>()
        .join("\n");
    let (_, _, err) = w
        .file("other.xml", &five)
        .again(&[&args[..], &["--policy", ckpt, "--model", "other.xml"]].concat())
        .status(1);
    assert!(err.contains("pass the --model it was trained on"), "{err}");
}

/// The shared network (`[policy] shared = true`): 1 and 2 threads train the same bits, a run
/// resumed halfway equals the run in one go, and eval and export read its checkpoint.
#[test]
fn shared_network_trains_resumes_and_evaluates() {
    let cfg = TINY
        .replace("value_hidden = [16, 16]", "shared = true")
        .replace("[ppo]", "[ppo]\nanneal_lr = false");
    let (once, _, _) = Walker::new(&["train", "--config", "c.toml", "--threads", "2"])
        .file("c.toml", &cfg)
        .status(0);
    let names: Vec<String> = tensors(&once.path("runs/tiny/checkpoints/final.safetensors"))
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    assert!(names.iter().any(|n| n == "trunk.l1.weight"), "{names:?}");
    let (split, _, _) = Walker::new(&["train", "--config", "c.toml", "--steps", "256"])
        .file("c.toml", &cfg)
        .status(0);
    let split = split.resume_final("512");
    assert_same_run(&once, &split);
    let (once, stdout, _) = once
        .again(&[
            "eval",
            "runs/tiny/checkpoints/final.safetensors",
            "-n",
            "2",
            "--json",
        ])
        .status(0);
    assert!(stdout.contains("\"returns\""), "{stdout}");
    let (w, _, _) = once
        .again(&[
            "export",
            "runs/tiny/checkpoints/final.safetensors",
            "-o",
            "p.onnx",
        ])
        .status(0);
    assert!(w.path("p.onnx").is_file());
}

/// `walker train … 2>&1 | head -1`: once the reader of the pipe is gone, every line walker
/// prints meets a closed pipe. The run must still finish (exit 0) as the same run, bit for bit,
/// as one whose output was read (`src/say.rs`). Here the pipe's reader is closed before walker
/// starts, so every write fails, whatever the timing.
#[test]
fn a_closed_output_pipe_does_not_end_the_run() {
    let closed = || {
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        std::process::Stdio::from(writer)
    };
    let w = Walker::new(&["train", "--config", "c.toml"]).file("c.toml", TINY);
    let status = w
        .command()
        .stdout(closed())
        .stderr(closed())
        .status()
        .expect("run walker");
    assert_eq!(status.code(), Some(0), "{status:?}");
    assert_same_run(&w, &trained(TINY, &[]));
    // Commands whose output is the product (`walker eval runs/tiny | head -1`) end cleanly too,
    // and still write what they write.
    for args in [
        &["config", "show", "ppo"][..],
        &["eval", "runs/tiny", "-n", "2"],
        &[
            "eval",
            "runs/tiny",
            "--checkpoints",
            "-n",
            "1",
            "--plot",
            "box.svg",
        ],
        &["gait", "runs/tiny", "-n", "1"],
        &["export", "runs/tiny", "-o", "p.onnx"],
    ] {
        let status = Walker::new(args)
            .command()
            .current_dir(w.dir.path())
            .stdout(closed())
            .stderr(closed())
            .status()
            .expect("run walker");
        assert_eq!(status.code(), Some(0), "{args:?}: {status:?}");
    }
    assert!(w.path("box.svg").is_file() && w.path("p.onnx").is_file());
}
