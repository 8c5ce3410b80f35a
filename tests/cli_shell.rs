//! Shell conventions (issue 14): completions, the man page, `--version`, and eval's table.

use crate::support::{Walker, TINY};

#[test]
fn completions_generate_for_bash_zsh_and_fish() {
    for (shell, marker) in [
        ("bash", "_walker()"),
        ("zsh", "#compdef walker"),
        ("fish", "complete -c walker"),
    ] {
        let (_, out, _) = Walker::new(&["completions", shell]).status(0);
        assert!(out.contains(marker), "{shell}:\n{out}");
        assert!(out.contains("export") && out.contains("resume"), "{shell}");
    }
    let (_, _, err) = Walker::new(&["completions", "tcsh"]).status(2);
    assert!(err.contains("tcsh"), "{err}");
}

#[test]
fn man_pages_generate() {
    let (w, out, _) = Walker::new(&["man"]).status(0);
    assert!(
        out.starts_with(".ie") && out.contains(".TH walker 1"),
        "{out}"
    );
    assert!(out.contains("MuJoCo 2.2.2") && out.contains("export"));
    let (w, out, _) = w.again(&["man", "train"]).status(0);
    assert!(
        out.contains(".TH walker-train 1") && out.contains("resume"),
        "{out}"
    );
    let (_, _, err) = w.again(&["man", "nope"]).status(2);
    assert_eq!(err.lines().count(), 1, "{err}");
}

#[test]
fn version_names_mujoco() {
    let (_, out, _) = Walker::new(&["--version"]).status(0);
    assert_eq!(
        out.trim(),
        format!("walker {} (MuJoCo 2.2.2)", env!("CARGO_PKG_VERSION"))
    );
}

/// Issue 14: a checkpoint path longer than 50 characters pushed its row's numbers right of the
/// header's columns.
#[test]
fn issue_14_eval_table_aligns_long_paths() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let long = "a-directory-name-that-is-quite-long/and-another-one-below-it";
    std::fs::create_dir_all(w.path(long)).unwrap();
    let ckpt = format!("{long}/final.safetensors");
    std::fs::copy(
        w.path("runs/tiny/checkpoints/final.safetensors"),
        w.path(&ckpt),
    )
    .unwrap();
    let short = "runs/tiny/checkpoints/final.safetensors";
    let (_, out, _) = w
        .again(&["eval", short, &ckpt, "-n", "2", "--plot", "box.svg"])
        .status(0);
    let lines: Vec<&str> = out.lines().skip(1).take(3).collect();
    // In columns, not bytes: the rows name checkpoints as `tiny · final (512)`.
    let end = |l: &str, word: &str| {
        l.find(word)
            .map(|i| (l[..i].to_owned() + word).chars().count())
    };
    let header_end = end(lines[0], "env steps").unwrap();
    for row in &lines[1..] {
        assert_eq!(end(row, " 512"), Some(header_end), "{out}");
    }
}
