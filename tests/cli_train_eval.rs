//! Evaluation during training (`[run] eval_every`, issue 27): deterministic episodes on envs of
//! their own after every K-th update, written to metrics.csv, picking best.safetensors, and
//! changing no bit of training; a resume stays exact. The ranks' side is in `tests/mpi.rs`.

use std::path::{Path, PathBuf};

use crate::support::{deterministic_metrics, tensors, Walker, TINY};

/// The evaluation's columns, last in metrics.csv when it is on.
const EVAL_COLUMNS: [&str; 3] = ["eval_return_mean", "eval_return_std", "eval_length_mean"];

/// metrics.csv as its header and its rows of fields.
fn table(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let split = |l: &str| l.split(',').map(String::from).collect::<Vec<_>>();
    let header = split(lines.next().unwrap());
    (header, lines.map(split).collect())
}

/// The checkpoint files of a run, by name.
fn checkpoints(run: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

fn meta(path: &Path, key: &str) -> Option<String> {
    let bag = walker::checkpoint::TensorBag::load(path).unwrap();
    bag.meta_str(key).ok().map(String::from)
}

/// Trains `config` twice in one temp dir, as `runs/off` and, evaluating every `every` updates,
/// as `runs/on`, and checks what evaluation must and must not change: the same training
/// columns and checkpoint tensors; the evaluation's columns after every `every`-th update
/// only, empty elsewhere; best.safetensors the policy of the best evaluation. Returns the temp
/// dir and `on`'s stderr.
fn evaluated_and_not(config: &str, every: u64) -> (Walker, String) {
    let train = |name: &str, extra: &[&str]| {
        let mut args = vec!["train", "--config", "c.toml", "--name", name];
        args.extend_from_slice(extra);
        args.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let off = train("off", &[]);
    let off: Vec<&str> = off.iter().map(String::as_str).collect();
    let (w, _, off_err) = Walker::new(&off).file("c.toml", config).status(0);
    assert!(!off_err.contains("evaluating every"), "{off_err}");
    let every_set = format!("run.eval_every={every}");
    let on = train("on", &["--set", &every_set, "--set", "run.eval_episodes=3"]);
    let on: Vec<&str> = on.iter().map(String::as_str).collect();
    let (w, _, on_err) = w.again(&on).status(0);
    let unit = if config.contains("\"fd\"") {
        "iteration"
    } else {
        "update"
    };
    let when = match every {
        1 => format!("every {unit}"),
        k => format!("every {k} {unit}s"),
    };
    assert!(
        on_err.contains(&format!(
            "evaluating {when}: 3 deterministic episodes pick best.safetensors\n"
        )) && on_err.contains("best evaluation return "),
        "{on_err}"
    );
    // Issue 27 #10: the lines fit 80 columns.
    let ours = on_err
        .lines()
        .filter(|l| l.starts_with("evaluating") || l.starts_with("best evaluation"));
    assert!(ours.clone().count() == 2 && ours.clone().all(|l| l.chars().count() <= 80));
    let (off_run, on_run) = (w.path("runs/off"), w.path("runs/on"));

    // The training columns are the same, bit for bit; the evaluation's come last.
    let (off_head, off_rows) = table(&off_run.join("metrics.csv"));
    let (on_head, on_rows) = table(&on_run.join("metrics.csv"));
    assert!(
        !off_head.iter().any(|h| h.starts_with("eval_")),
        "{off_head:?}"
    );
    assert_eq!(on_head[..off_head.len()], off_head[..]);
    assert_eq!(on_head[off_head.len()..], EVAL_COLUMNS);
    assert_eq!(off_rows.len(), on_rows.len());
    let training = deterministic_metrics(&off_run.join("metrics.csv"));
    let on_training: Vec<String> = deterministic_metrics(&on_run.join("metrics.csv"))
        .iter()
        .map(|r| {
            let fields: Vec<&str> = r.split(',').collect();
            fields[..fields.len() - EVAL_COLUMNS.len()].join(",")
        })
        .collect();
    assert_eq!(training, on_training, "evaluation changed training");
    for f in checkpoints(&off_run) {
        let name = f.file_name().unwrap();
        if name == "best.safetensors" {
            assert_eq!(meta(&f, "best_eval_return"), None);
            continue;
        }
        assert_eq!(
            tensors(&f),
            tensors(&on_run.join("checkpoints").join(name)),
            "{name:?}: evaluation changed a checkpoint"
        );
    }

    // An evaluation after every `every`-th update, nowhere else.
    let n = off_head.len();
    let mut best: Option<(f64, &Vec<String>)> = None;
    for row in &on_rows {
        let update: u64 = row[0].parse().unwrap();
        let eval = &row[n..];
        if !update.is_multiple_of(every) {
            assert!(
                eval.iter().all(|v| v.is_empty()),
                "update {update}: {eval:?}"
            );
            continue;
        }
        let v: Vec<f64> = eval.iter().map(|v| v.parse().unwrap()).collect();
        assert!(v.iter().all(|x| x.is_finite()), "update {update}: {eval:?}");
        assert!(v[1] >= 0.0 && v[2] >= 1.0, "update {update}: {eval:?}");
        if best.is_none_or(|(b, _)| v[0] > b) {
            best = Some((v[0], row));
        }
    }
    // best.safetensors is the policy of the best evaluation (the first, on a tie): the
    // checkpoint of that update when one was written then, and says its return.
    let (_, row) = best.expect("the run evaluated");
    let best_file = on_run.join("checkpoints/best.safetensors");
    assert_eq!(
        meta(&best_file, "env_steps").as_deref(),
        Some(row[1].as_str())
    );
    assert_eq!(
        meta(&best_file, "best_eval_return").as_deref(),
        Some(row[n].as_str())
    );
    let same_update = checkpoints(&on_run)
        .into_iter()
        .filter(|f| f != &best_file)
        .find(|f| meta(f, "env_steps").as_deref() == Some(row[1].as_str()));
    if let Some(f) = same_update {
        assert_eq!(tensors(&f), tensors(&best_file), "{}", f.display());
    }
    (w, on_err)
}

/// PPO: the training bits do not depend on evaluation; every reader of metrics.csv reads the
/// evaluation's columns, empty cells and all.
#[test]
fn evaluation_during_training_changes_no_training_bit() {
    let (w, _) = evaluated_and_not(TINY, 2);
    let (w, out, _) = w
        .again(&["plot", "runs/on", "--y", "eval_return_mean", "-o", "e.svg"])
        .status(0);
    assert!(out.contains("wrote e.svg"), "{out}");
    let svg = std::fs::read_to_string(w.path("e.svg")).unwrap();
    assert!(svg.contains("eval_return_mean"), "{svg}");
    let (w, _, _) = w.again(&["plot", "runs/on", "-o", "c.png"]).status(0);
    w.again(&["eval", "runs/on", "-n", "2"]).status(0);
}

/// The policy search shares the loop: ARS, evaluating every iteration.
#[test]
fn evaluation_during_training_works_for_the_policy_search() {
    let ars = "algo = \"fd\"\n[run]\nseed = 3\ntotal_steps = 1200\nenvs = 4\nthreads = 1\n\
               checkpoint_every = 2\nreturn_window = 6\n[env]\nmax_episode_steps = 200\n\
               [policy]\nkind = \"linear\"\n[fd]\nmethod = \"ars\"\ndirections = 3\n\
               top_directions = 2\nhorizon = 60\n";
    evaluated_and_not(ars, 1);
}

/// A run that evaluates resumes exactly from a periodic checkpoint, on another thread count:
/// the same rows, evaluations included, and the same best.safetensors, whose choice after the
/// resume depends on the best evaluation before it (kept in the checkpoint).
#[test]
fn a_run_that_evaluates_resumes_exactly() {
    let (w, _, _) = Walker::new(&[
        "train",
        "--config",
        "tiny.toml",
        "--steps",
        "1024",
        "--set",
        "run.eval_every=1",
        "--set",
        "run.eval_episodes=3",
    ])
    .file("tiny.toml", TINY)
    .status(0);
    let run = w.path("runs/tiny");
    let metrics = deterministic_metrics(&run.join("metrics.csv"));
    let best = run.join("checkpoints/best.safetensors");
    let (best_tensors, best_return) = (tensors(&best), meta(&best, "best_eval_return"));
    let step = run.join("checkpoints/step-000000000512.safetensors");
    assert!(meta(&step, "best_eval_return").is_some_and(|r| r.parse::<f64>().unwrap().is_finite()));
    let final_tensors = tensors(&run.join("checkpoints/final.safetensors"));
    std::fs::remove_file(run.join("checkpoints/final.safetensors")).unwrap();
    let (w, _, err) = w
        .again(&[
            "train",
            "--resume",
            "runs/tiny/checkpoints/step-000000000512.safetensors",
            "--threads",
            "2",
        ])
        .status(0);
    assert!(err.contains("evaluating every update: 3"), "{err}");
    let run = w.path("runs/tiny");
    assert_eq!(metrics, deterministic_metrics(&run.join("metrics.csv")));
    assert_eq!(
        final_tensors,
        tensors(&run.join("checkpoints/final.safetensors"))
    );
    assert_eq!(best_tensors, tensors(&best));
    assert_eq!(best_return, meta(&best, "best_eval_return"));
}
