//! `walker gait`: the table, JSON and plot over a run's checkpoints, the same episodes as
//! `walker eval`, and clear refusals.

use crate::support::{Walker, TINY};

const CLASSES: [&str; 10] = [
    "fall",
    "stand",
    "shuffle",
    "one-leg-hop",
    "one-leg-scoot",
    "two-leg-hop",
    "two-leg-scoot",
    "walk",
    "run",
    "irregular",
];

fn trained() -> Walker {
    Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0)
        .0
}

/// Every checkpoint of a run, in order, labelled as eval labels them; its episodes are eval's
/// (the same returns and lengths for the same seed); the figures are the same for 1 and 2
/// threads; the plot is written in either format and says so.
#[test]
fn gait_over_a_runs_checkpoints_matches_eval() {
    let w = trained();
    let args = ["runs/tiny", "--checkpoints", "-n", "3", "--seed", "4"];
    let (w, json, _) = w
        .again(&[&["gait"][..], &args, &["--json", "--threads", "1"]].concat())
        .status(0);
    let gait: serde_json::Value = serde_json::from_str(&json).expect("gait json");
    let (w, json2, _) = w
        .again(&[&["gait"][..], &args, &["--json", "--threads", "2"]].concat())
        .status(0);
    assert_eq!(json, json2, "figures depend on the thread count");
    let (w, eval, _) = w
        .again(&[&["eval"][..], &args, &["--json"]].concat())
        .status(0);
    let eval: serde_json::Value = serde_json::from_str(&eval).expect("eval json");
    let (gait, eval) = (gait.as_array().unwrap(), eval.as_array().unwrap());
    // TINY checkpoints every 2 updates of 128 steps (256, …), then final.
    assert!(gait.len() >= 2, "{gait:?}");
    assert_eq!(gait.len(), eval.len());
    for (g, e) in gait.iter().zip(eval) {
        assert_eq!(g["checkpoint"], e["checkpoint"]);
        assert_eq!(g["returns"], e["returns"], "{}", g["checkpoint"]);
        assert_eq!(g["lengths"], e["lengths"]);
        let class = g["class"].as_str().unwrap();
        assert!(CLASSES.contains(&class), "{class}");
        let f = &g["figures"];
        assert_eq!(f["episodes"], 3);
        for foot in f["feet"].as_array().unwrap() {
            let c = foot["contact_fraction"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&c), "{foot}");
        }
    }
    let (w, out, _) = w
        .again(&[
            "gait",
            "runs/tiny",
            "--checkpoints",
            "-n",
            "2",
            "--plot",
            "gait.svg",
        ])
        .status(0);
    for want in [
        "tiny 256",
        "tiny final (512)",
        "contact fraction",
        "weight share",
        "phase lag",
        "wrote gait.svg: contact fraction and weight share per leg over ",
    ] {
        assert!(out.contains(want), "{want}:\n{out}");
    }
    assert!(
        CLASSES.iter().any(|c| out.contains(&format!("): {c}, "))),
        "{out}"
    );
    let svg = std::fs::read_to_string(w.path("gait.svg")).unwrap();
    for want in [
        "gait of tiny over training",
        "contact fraction, right leg",
        "weight share, left leg",
    ] {
        assert!(svg.contains(want), "{want}");
    }
    let (w, _, _) = w
        .again(&["gait", "runs/tiny", "-n", "1", "--plot", "g.png"])
        .status(0);
    let png = std::fs::read(w.path("g.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
}

/// Bad input exits 2 with one line that says what to do, before any episode runs, and writes
/// nothing; the man page and completions know the command.
#[test]
fn gait_refuses_bad_input_and_is_documented() {
    let w = trained();
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let before = std::fs::read(w.path(ckpt)).unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["gait", ckpt, "--plot", "x.jpg"], ".svg or .png"),
        (&["gait", ckpt, "--plot", ckpt], "would overwrite"),
        (&["gait", ckpt, "-n", "0"], "--episodes"),
        (&["gait", ckpt, "-n", "5000"], "1000"),
        (&["gait", ckpt, "--threads", "0"], "--threads"),
        (&["gait", "nowhere.safetensors"], "nowhere.safetensors"),
        (&["gait", "."], "neither a run directory nor a group"),
    ];
    let mut w = w;
    for (args, want) in cases {
        let (next, out, err) = w.again(args).status(2);
        w = next;
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: {out}");
    }
    assert_eq!(std::fs::read(w.path(ckpt)).unwrap(), before);
    assert!(!w.path("x.jpg").exists());
    let (w, man, _) = w.again(&["man", "gait"]).status(0);
    assert!(
        man.contains("contact") && man.contains("\\-\\-plot"),
        "{man}"
    );
    let (_, bash, _) = w.again(&["completions", "bash"]).status(0);
    assert!(bash.contains("gait"), "completions lack gait");
}
