//! Built-in configs by name (issue 14): `--config ppo.toml` with no such file, `walker config`.

use crate::support::{deterministic_metrics, tensors, Walker};

/// From an empty directory, `--config ppo.toml` trains the built-in ppo config and says so;
/// `walker config show ppo` written to a file trains the same bits.
#[test]
fn issue_14_builtin_config_by_name_and_its_shown_text_train_alike() {
    let args = |config: &str, name: &str| {
        [
            "train",
            "--config",
            config,
            "--steps",
            "2048",
            "--threads",
            "1",
            "--name",
            name,
        ]
        .map(String::from)
    };
    let a = args("ppo.toml", "builtin");
    let (w, _, err) = Walker::new(&a.iter().map(String::as_str).collect::<Vec<_>>()).status(0);
    assert!(
        err.lines()
            .next()
            .unwrap()
            .contains("using the built-in config `ppo`"),
        "{err}"
    );
    let (w, shown, _) = w.again(&["config", "show", "ppo"]).status(0);
    let w = w.file("my.toml", &shown);
    let b = args("my.toml", "shown");
    let (w, _, err) = w
        .again(&b.iter().map(String::as_str).collect::<Vec<_>>())
        .status(0);
    assert!(!err.contains("built-in"), "{err}");
    assert_eq!(
        deterministic_metrics(&w.path("runs/builtin/metrics.csv")),
        deterministic_metrics(&w.path("runs/shown/metrics.csv"))
    );
    assert_eq!(
        tensors(&w.path("runs/builtin/checkpoints/final.safetensors")),
        tensors(&w.path("runs/shown/checkpoints/final.safetensors"))
    );
}

#[test]
fn config_list_names_every_builtin_and_show_rejects_others() {
    let (w, out, _) = Walker::new(&["config", "list"]).status(0);
    // Long descriptions continue on indented lines.
    let names: Vec<&str> = out
        .lines()
        .filter(|l| !l.starts_with(' '))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert_eq!(
        names,
        ["ppo", "nac", "nac-linear", "ppo-shared", "ars", "fd-gait"]
    );
    for name in ["nac", "nac-linear.toml"] {
        let (_, text, _) = Walker::new(&["config", "show", name]).status(0);
        assert!(text.contains("algo = \"nac\""), "{name}");
    }
    let (w, _, err) = w.again(&["config", "show", "sac"]).status(2);
    assert_eq!(err.lines().count(), 1, "{err}");
    let (_, _, err) = w.again(&["train", "--config", "sac.toml"]).status(2);
    assert!(
        err.contains("no such file")
            && err.contains("ppo, nac, nac-linear, ppo-shared, ars, fd-gait"),
        "{err}"
    );
}
