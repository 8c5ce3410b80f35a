//! Config keys from the command line (issue 27): `--set KEY=VALUE`, checked as the file is, and
//! errors that blame the flag that set a key rather than the file.

use crate::support::{Walker, TINY};

/// `--set` reaches any key, is recorded in the run's config.toml, and trains the same bits as
/// the same keys written in the file.
#[test]
fn set_overrides_any_key_and_the_run_records_it() {
    let (w, _, _) = Walker::new(&[
        "train",
        "--config",
        "tiny.toml",
        "--set",
        "ppo.epochs=1",
        "--set",
        "ppo.lr = 1e-4",
        "--set",
        "run.name=over",
    ])
    .file("tiny.toml", TINY)
    .status(0);
    let resolved = std::fs::read_to_string(w.path("runs/over/config.toml")).unwrap();
    assert!(resolved.contains("epochs = 1\n"), "{resolved}");
    assert!(resolved.contains("lr = 0.0001\n"), "{resolved}");
    let edited = TINY
        .replace("epochs = 2", "epochs = 1\nlr = 1e-4")
        .replace("name = \"tiny\"", "name = \"over\"");
    let (v, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", &edited)
        .status(0);
    assert_eq!(
        crate::support::tensors(&w.path("runs/over/checkpoints/final.safetensors")),
        crate::support::tensors(&v.path("runs/over/checkpoints/final.safetensors")),
    );
}

/// A bad `--set` is refused before anything runs, naming the flag: a typo gets the nearest key,
/// a wrong type plain words, a bad value the config's own check.
#[test]
fn set_errors_name_the_flag() {
    for (set, fragments) in [
        (
            "ppo.lrr=1e-4",
            &["error: --set ppo.lrr=1e-4: unknown key `lrr` in [ppo]; did you mean `lr`?"][..],
        ),
        (
            "run.envs=ten",
            &["--set run.envs=ten", "expected a whole number", "\"ten\""],
        ),
        ("ppo.lr=-1", &["--set ppo.lr=-1", "> 0"]),
        ("run.envs.x=1", &["--set run.envs.x=1", "not a section"]),
        ("nac.gamma=0.9", &["--set nac.gamma=0.9", "algo"]),
        ("noequals", &["--set noequals", "KEY=VALUE"]),
    ] {
        let (w, _, err) = Walker::new(&["train", "--set", set]).status(2);
        for f in fragments {
            assert!(err.contains(f), "{set}: expected {f:?} in {err}");
        }
        assert!(!err.contains("config <built-in"), "{set}: {err}");
        assert!(!w.path("runs").exists(), "{set}");
    }
    // With --resume only the keys a resumed run reads afresh may change (issue 31).
    let (_, _, err) =
        Walker::new(&["train", "--resume", "x.safetensors", "--set", "run.envs=4"]).status(2);
    assert!(
        err.contains("--resume") && err.contains("`run.envs` cannot change mid-run"),
        "{err}"
    );
}

/// Issue 27 #5: `--steps 0` was blamed on line 11 of the built-in config.
#[test]
fn issue_27_5_a_flags_error_blames_the_flag() {
    let (_, _, err) = Walker::new(&["train", "--steps", "0"]).status(2);
    assert!(
        err.starts_with("error: --steps 0 (`run.total_steps`): "),
        "{err}"
    );
    assert!(!err.contains("line 11"), "{err}");
    let (_, _, err) = Walker::new(&["train", "--name", "a/b"]).status(2);
    assert!(err.starts_with("error: --name a/b (`run.name`)"), "{err}");
}

/// Issue 27 #16: the configs write `1_000_000`, and so may the flag; `1e6` too.
#[test]
fn issue_27_16_steps_accept_underscores_and_exponents() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml", "--steps", "1_0_2_4"])
        .file("tiny.toml", TINY)
        .status(0);
    let resolved = std::fs::read_to_string(w.path("runs/tiny/config.toml")).unwrap();
    assert!(resolved.contains("total_steps = 1024\n"), "{resolved}");
    let (_, _, err) = Walker::new(&["train", "--steps", "1.5"]).status(2);
    assert!(err.contains("1e6"), "{err}");
}

/// Issue 27 #15: a typo in the file gets the nearest key, not the list of all.
#[test]
fn issue_27_15_a_typo_in_the_file_suggests_the_key() {
    let (_, _, err) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", "[ppo]\nlrr = 1e-4\n")
        .status(2);
    assert!(
        err.contains("line 2, key `ppo.lrr`: unknown key `lrr` in [ppo]; did you mean `lr`?"),
        "{err}"
    );
    let (_, _, err) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", "[run]\nenvs = \"ten\"\n")
        .status(2);
    assert!(
        err.contains("expected a whole number ≥ 0, got string \"ten\""),
        "{err}"
    );
}
