//! What a new user tripped on (issue 27), each rough edge pinned where a test can see it.

use crate::support::{Walker, TINY};

/// Two finished tiny runs, `runs/tiny` and `runs/other`, in one temp dir.
fn two_runs() -> Walker {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    w.again(&["train", "--config", "tiny.toml", "--name", "other"])
        .status(0)
        .0
}

/// #1 and #2: boxes are labelled by run and checkpoint with a legend; one checkpoint draws one
/// box; PNG beside SVG; #18: nothing is written unasked, and the confirmation reads as the
/// others do.
#[test]
fn issue_27_1_2_18_eval_plots_are_labelled_asked_for_and_confirmed() {
    let w = two_runs();
    let (w, out, _) = w
        .again(&[
            "eval",
            "runs/tiny",
            "runs/other",
            "-n",
            "2",
            "--plot",
            "cmp.svg",
        ])
        .status(0);
    let svg = std::fs::read_to_string(w.path("cmp.svg")).unwrap();
    for label in ["tiny · final (512)", "other · final (512)", "mean return"] {
        assert!(svg.contains(label), "{label}: {svg}");
    }
    assert!(
        out.contains("wrote cmp.svg: box plot of 2 checkpoints"),
        "{out}"
    );
    let (w, out, _) = w
        .again(&["eval", "runs/tiny", "-n", "2", "--plot", "one.png"])
        .status(0);
    let png = std::fs::read(w.path("one.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    assert!(
        out.contains("wrote one.png: box plot of 1 checkpoint\n"),
        "{out}"
    );
    let (w, _, _) = w
        .again(&["eval", "runs/tiny", "runs/other", "-n", "1"])
        .status(0);
    let left: Vec<_> = std::fs::read_dir(w.dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg") && n.starts_with("eval-"))
        .collect();
    assert!(left.is_empty(), "written unasked: {left:?}");
    let (_, _, err) = w
        .again(&["eval", "runs/tiny", "--plot", "box.jpg"])
        .status(2);
    assert!(err.contains(".svg or .png"), "{err}");
}

/// #14 and PNG: plot writes SVG or PNG by the extension, says so as eval does, and bad input
/// exits 2 like every other command; its help is as compact as the others'.
#[test]
fn issue_27_14_plot_png_exit_codes_and_compact_help() {
    let w = two_runs();
    let (w, out, _) = w
        .again(&["plot", "runs/tiny", "runs/other", "--output", "c.png"])
        .status(0);
    assert!(std::fs::read(w.path("c.png"))
        .unwrap()
        .starts_with(b"\x89PNG"));
    assert_eq!(out, "wrote c.png: curves of 2 runs\n");
    let (w, _, _) = w.again(&["plot", "runs/tiny", "--out", "c.svg"]).status(0);
    assert!(w.path("c.svg").is_file(), "--out stays an alias");
    for bad in [
        vec!["plot", "nowhere"],
        vec!["plot", "runs/tiny", "--y", "no_such_column"],
        vec!["plot", "runs/tiny", "-o", "c.gif"],
    ] {
        let (_, _, err) = Walker::new(&bad).status(2);
        assert!(err.starts_with("error: "), "{bad:?}: {err}");
    }
    let (_, help, _) = Walker::new(&["plot", "--help"]).status(0);
    assert!(
        help.lines()
            .any(|l| l.starts_with("  -o, --output <FILE>") && l.contains("SVG or PNG")),
        "{help}"
    );
    assert!(!help.contains("Possible values:"), "{help}");
}

/// #8: one spelling for a file of output, `-o/--output`, with `--out` kept as an alias.
#[test]
fn issue_27_8_output_is_spelled_alike() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let (w, _, _) = w
        .again(&["export", ckpt, "--out", "p.safetensors"])
        .status(0);
    assert!(w.path("p.safetensors").is_file());
    for cmd in ["render", "plot", "export"] {
        let (_, help, _) = Walker::new(&[cmd, "--help"]).status(0);
        assert!(help.contains("-o, --output"), "{cmd}: {help}");
    }
}

/// #6: a run without checkpoints says so in one clean sentence.
#[test]
fn issue_27_6_a_run_without_checkpoints_says_so() {
    let w = Walker::new(&["eval", "fakerun"]);
    std::fs::create_dir_all(w.path("fakerun")).unwrap();
    std::fs::write(w.path("fakerun/metrics.csv"), "env_steps,return_mean\n").unwrap();
    let (_, _, err) = w.status(2);
    assert!(!err.contains("  "), "a run of spaces: {err}");
    assert!(err.contains("has no checkpoints"), "{err}");
    assert!(!err.contains("evaluate one of its checkpoints"), "{err}");
}

/// #13 and #17: the help and man page name all three learners; `walker man help` works; the
/// page has EXIT STATUS, ENVIRONMENT and EXAMPLES.
#[test]
fn issue_27_13_17_help_and_man_page() {
    let (_, help, _) = Walker::new(&["--help"]).status(0);
    assert!(help.contains("policy search"), "{help}");
    let (_, man, _) = Walker::new(&["man"]).status(0);
    for section in [
        ".SH \"EXIT STATUS\"",
        ".SH ENVIRONMENT",
        ".SH EXAMPLES",
        "NO_COLOR",
        "MUJOCO_GL",
    ] {
        assert!(man.contains(section), "{section}");
    }
    assert!(man.contains("policy search"));
    let (_, page, _) = Walker::new(&["man", "help"]).status(0);
    assert!(page.contains("walker\\-help"), "{page}");
}

/// #10 and #12: the lines that open and close a run are accurate and fit 80 columns.
#[test]
fn issue_27_10_12_start_and_done_lines() {
    let (w, _, err) = Walker::new(&["train", "--config", "tiny.toml", "--steps", "500"])
        .file("tiny.toml", TINY)
        .status(0);
    assert!(
        err.contains("training ppo for 4 updates of 128 steps (2 envs, 1 thread) into runs/tiny\n"),
        "{err}"
    );
    assert!(
        err.contains("note: total_steps 500 rounded up to 512"),
        "{err}"
    );
    for line in err.lines() {
        assert!(
            line.chars().count() <= 80,
            "{} columns: {line}",
            line.chars().count()
        );
    }
    let (_, _, err) = w
        .again(&[
            "train",
            "--resume",
            "runs/tiny/checkpoints/final.safetensors",
            "--steps",
            "1024",
        ])
        .status(0);
    assert!(
        err.contains("for 4 updates of 128 steps, from 512 to 1024 env steps"),
        "{err}"
    );
}

/// #4 and #19: a group says each seed's end as it happens, and a lone run beside the group is
/// not an "IQM of 1 run".
#[test]
fn issue_27_4_19_group_order_and_lone_run_label() {
    let (w, _, err) = Walker::new(&[
        "train",
        "--config",
        "tiny.toml",
        "--seeds",
        "1,2",
        "--name",
        "g",
    ])
    .file("tiny.toml", TINY)
    .status(0);
    let done1 = err.find("seed 1: done").expect("seed 1 done");
    let start2 = err.find("seed 2: training").expect("seed 2 starts");
    assert!(done1 < start2, "{err}");
    let (w, _, _) = w.again(&["train", "--config", "tiny.toml"]).status(0);
    let (w, _, _) = w
        .again(&[
            "plot",
            "runs/g",
            "runs/tiny",
            "--resamples",
            "10",
            "-o",
            "g.svg",
        ])
        .status(0);
    let svg = std::fs::read_to_string(w.path("g.svg")).unwrap();
    assert!(svg.contains("tiny: one run (no band)"), "{svg}");
    assert!(!svg.contains("of 1 run"), "{svg}");
}

/// PNG for `eval --profile`, as for `--plot` and `walker plot` (it insisted on .svg); a bad
/// name is refused before any episode runs; and `--profile` on runs compares them as groups of
/// one instead of being silently ignored.
#[test]
fn issue_27_eval_profile_writes_png() {
    let w = two_runs();
    let args = |out: &'static str| {
        let runs = ["eval", "runs/tiny", "runs/other", "-n", "2"];
        [&runs[..], &["--resamples", "20", "--profile", out]].concat()
    };
    let (w, out, _) = w.again(&args("prof.png")).status(0);
    let png = std::fs::read(w.path("prof.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    assert!(
        out.contains("IQM") && out.contains("wrote prof.png: performance profiles\n"),
        "{out}"
    );
    let (w, _, _) = w.again(&args("prof.svg")).status(0);
    let svg = std::fs::read_to_string(w.path("prof.svg")).unwrap();
    assert!(svg.contains("<polygon") && svg.contains("performance profile"));
    let (w, out, err) = w.again(&args("prof.jpg")).status(2);
    assert!(
        err.contains("--profile") && err.contains(".svg or .png"),
        "{err}"
    );
    assert!(
        out.is_empty(),
        "episodes ran before the name was checked: {out}"
    );
    assert!(!w.path("prof.jpg").exists());
}

/// The README tour again (session 13), each rough edge pinned.
///
/// Help on an 80-column terminal wraps to it (clap printed lines of up to 190 columns); piped
/// help keeps each paragraph on one line, for `grep`. The terminal is `script`'s pty
/// (util-linux, in every Debian).
#[test]
fn issue_27_tour_help_fits_the_terminal() {
    let bin = env!("CARGO_BIN_EXE_walker");
    for cmd in ["", "train", "eval", "render", "bench"] {
        let line = format!("stty cols 80 rows 40; {bin} {cmd} --help");
        let out = std::process::Command::new("script")
            .args(["-qec", &line, "/dev/null"])
            .env("NO_COLOR", "1")
            .output()
            .expect("run script(1)");
        assert!(out.status.success(), "{out:?}");
        let text = String::from_utf8_lossy(&out.stdout);
        let plain = strip_ansi(&text);
        assert!(plain.contains("Usage: walker"), "{plain}");
        for l in plain.lines() {
            let l = l.trim_end_matches('\r');
            assert!(
                l.chars().count() <= 80,
                "walker {cmd} --help on 80 columns: {l}"
            );
        }
    }
    let (_, help, _) = Walker::new(&["train", "--help"]).status(0);
    assert!(
        help.contains("writes a run directory with config, metrics, curve and checkpoints\n"),
        "{help}"
    );
}

/// Drops the terminal's escape sequences (`ESC [ … letter`).
fn strip_ansi(s: &str) -> String {
    let mut out = String::new();
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The rounding note fits 80 columns even with long numbers (it was 85–87 for the tour's
/// `--steps 20000` and NAC's), and a group prints it too, its start in two short lines.
#[test]
fn issue_27_tour_rounding_note_fits_80_columns() {
    let big = TINY.replace("steps_per_env = 64", "steps_per_env = 8192");
    let (w, _, err) = Walker::new(&["train", "--config", "big.toml", "--steps", "16383"])
        .file("big.toml", &big)
        .status(0);
    assert!(
        err.contains(
            "note: total_steps 16383 rounded up to 16384 (whole updates of 16384 steps)\n"
        ),
        "{err}"
    );
    for line in err.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
    let (_, _, err) = w
        .again(&[
            "train",
            "--config",
            "tiny.toml",
            "--seeds",
            "1,2",
            "--name",
            "g",
            "--steps",
            "200",
        ])
        .file("tiny.toml", TINY)
        .status(0);
    assert!(
        err.starts_with(
            "training 2 seeds of ppo into runs/g, 1 at a time\n\
             each seed trains for 2 updates of 128 steps, on 1 thread\n\
             note: total_steps 200 rounded up to 256 (whole updates of 128 steps)\n"
        ),
        "{err}"
    );
    // Every line, the seeds' `done` lines too: their paths go below them (they were 94).
    for line in err.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
    assert!(
        err.contains("; final checkpoint:\n  runs/g/seed-1/checkpoints/final.safetensors\n"),
        "{err}"
    );
}

/// A run directory where a checkpoint file is wanted (`render`, `export`, `train --resume`)
/// names the file to give (it said "not a regular file"); render's errors spell its flag as
/// its help does (`--output`, not `--out`); export confirms as the others do, briefly.
#[test]
fn issue_27_tour_run_directories_flags_and_confirmations() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let want = "a directory, not a checkpoint file; give one of its checkpoints, e.g. \
                runs/tiny/checkpoints/final.safetensors";
    let (w, _, err) = w.again(&["train", "--resume", "runs/tiny"]).status(2);
    assert!(err.contains(want), "{err}");
    std::fs::create_dir(w.path("junk")).unwrap();
    std::fs::write(w.path("junk/notes.txt"), "mine").unwrap();
    let ckpt = "runs/tiny/checkpoints/final.safetensors";
    let (w, _, err) = w
        .again(&["render", ckpt, "-o", "junk", "--steps", "2"])
        .status(2);
    assert!(err.starts_with("error: --output junk: "), "{err}");
    // Its report fits 80 columns, but for the tiles' labels (the `speed:` line was 150).
    let (w, out, _) = w
        .again(&[
            "render", ckpt, "-o", "tour.mp4", "--steps", "3", "--width", "32",
        ])
        .status(0);
    assert!(
        out.starts_with("wrote tour.mp4: 3 frames of 32×480 at 125 fps"),
        "{out}"
    );
    assert!(
        out.contains("\nspeed: ") && out.contains("\n  physics+policy "),
        "{out}"
    );
    for line in out.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
    let (_, _, err) = w.again(&["export", ckpt, "-o", "p.onnx"]).status(0);
    assert!(
        err.starts_with("wrote p.onnx: the 17 -> 16 -> 16 -> 6 policy, ")
            && err.ends_with(" bytes\n"),
        "{err}"
    );
}

/// `walker gait`'s table fits 80 columns, but for the lines that show a checkpoint's path
/// (its header was 148 columns, its last line 136), and has no trailing blanks.
#[test]
fn issue_27_tour_gait_table_fits_80_columns() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let (_, out, _) = w.again(&["gait", "runs/tiny", "-n", "2"]).status(0);
    assert!(out.contains("phase lag"), "{out}");
    for line in out.lines().filter(|l| !l.contains("safetensors")) {
        assert!(line.chars().count() <= 80, "{line}");
        assert_eq!(line, line.trim_end(), "trailing blanks");
    }
}

/// docs/commands.md's synopsis names every flag of every command (it lacked train's `--set`).
#[test]
fn issue_27_tour_commands_page_lists_every_flag() {
    let page =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/commands.md")).unwrap();
    let synopsis: Vec<&str> = page
        .lines()
        .skip_while(|l| !l.starts_with("    walker "))
        .take_while(|l| l.starts_with("    "))
        .collect();
    assert!(synopsis.len() > 10, "{synopsis:?}");
    let mut lines_of: std::collections::BTreeMap<&str, String> = Default::default();
    let mut current = "";
    for l in &synopsis {
        let words: Vec<&str> = l.split_whitespace().collect();
        if words.first() == Some(&"walker") {
            current = words[1];
        } else if words.first() == Some(&"mpirun") {
            current = "";
        }
        lines_of.entry(current).or_default().push_str(l);
    }
    for cmd in [
        "train", "eval", "gait", "render", "watch", "plot", "export", "sweep", "bench",
    ] {
        let (_, help, _) = Walker::new(&[cmd, "--help"]).status(0);
        let text = &lines_of[cmd];
        for l in help
            .lines()
            .map(str::trim_start)
            .filter(|l| l.starts_with('-'))
        {
            let head = l.split("  ").next().unwrap_or(l);
            let mut flags = head.split([',', ' ']).filter(|w| w.starts_with('-'));
            let (first, second) = (flags.next().unwrap(), flags.next());
            let long = second.unwrap_or(first);
            if ["--help", "--version", "--mpi"].contains(&long) {
                continue;
            }
            let short = second.map(|_| first);
            let named = |f: &str| {
                text.split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
                    .any(|w| w == f)
            };
            assert!(
                named(long) || short.is_some_and(named),
                "docs/commands.md's synopsis of walker {cmd} lacks {long}"
            );
        }
    }
}

/// `walker eval`'s table fits 80 columns: each checkpoint is named as its box is, and the full
/// paths follow, one a line (the table was 97 to 110 columns of paths); `--json` keeps them.
#[test]
fn issue_27_tour_eval_table_fits_80_columns() {
    let w = two_runs();
    let (w, out, _) = w
        .again(&["eval", "runs/tiny", "runs/other", "-n", "1"])
        .status(0);
    for line in out.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
    let rows: Vec<&str> = out.lines().skip(2).take(2).collect();
    assert!(rows[0].starts_with("tiny · final (512) "), "{out}");
    assert!(rows[1].starts_with("other · final (512) "), "{out}");
    assert!(
        out.contains(
            "files, in the table's order:\n  runs/tiny/checkpoints/final.safetensors\n  \
             runs/other/checkpoints/final.safetensors\n"
        ),
        "{out}"
    );
    let (w, out, _) = w.again(&["eval", "runs/tiny", "-n", "1"]).status(0);
    assert!(out
        .lines()
        .nth(2)
        .unwrap()
        .starts_with("tiny · final (512) "));
    assert!(out.ends_with("file:\n  runs/tiny/checkpoints/final.safetensors\n"));
    let (_, out, _) = w
        .again(&["eval", "runs/tiny", "-n", "1", "--json"])
        .status(0);
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        json[0]["checkpoint"],
        "runs/tiny/checkpoints/final.safetensors"
    );
}

/// A run's opening and closing lines fit 80 columns for a longer run name: its directory, and
/// the command to evaluate it, go on a line of their own, whole, when they would pass (they
/// were 87 and 82).
#[test]
fn issue_27_tour_evaluate_line_fits_80_columns() {
    let tiny = TINY.replace("name = \"tiny\"", "name = \"walker2d-ppo-tour\"");
    let (w, _, err) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", &tiny)
        .status(0);
    for line in err.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
    assert!(
        err.starts_with(
            "training ppo for 4 updates of 128 steps (2 envs, 1 thread) into\n  \
             runs/walker2d-ppo-tour\n"
        ),
        "{err}"
    );
    assert!(
        err.ends_with(
            "evaluate it with:\n  walker eval runs/walker2d-ppo-tour/checkpoints/final.safetensors\n"
        ),
        "{err}"
    );
    // Its gait, too, paths and all.
    let (_, out, _) = w
        .again(&["gait", "runs/walker2d-ppo-tour", "-n", "1"])
        .status(0);
    assert!(out.contains("\n  runs/walker2d-ppo-tour/checkpoints/final.safetensors\n"));
    for line in out.lines() {
        assert!(line.chars().count() <= 80, "{line}");
    }
}

/// `walker render` and `walker export` take a run directory as `eval`, `gait` and `watch` do:
/// its final checkpoint, else its newest, said on stderr; a run with none is refused (they
/// refused every directory).
#[test]
fn issue_27_tour_render_and_export_take_a_run_directory() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let used = "using the final checkpoint of runs/tiny: runs/tiny/checkpoints/final.safetensors\n";
    let (w, out, err) = w
        .again(&[
            "render",
            "runs/tiny",
            "-o",
            "v.gif",
            "--steps",
            "2",
            "--width",
            "32",
        ])
        .status(0);
    assert!(err.starts_with(used), "{err}");
    assert!(out.contains("  tiny final (512): episode 1"), "{out}");
    let (w, _, err) = w
        .again(&["export", "runs/tiny", "-o", "run.onnx"])
        .status(0);
    assert!(err.starts_with(used), "{err}");
    let final_ckpt = "runs/tiny/checkpoints/final.safetensors";
    let (w, _, _) = w
        .again(&["export", final_ckpt, "-o", "file.onnx"])
        .status(0);
    // ONNX, whose bytes are the same every time (a .safetensors export's metadata order
    // is not).
    let bytes = |w: &Walker, f: &str| std::fs::read(w.path(f)).unwrap();
    assert!(bytes(&w, "run.onnx") == bytes(&w, "file.onnx"));
    // A run stopped before its end: its newest checkpoint (the most env steps), not `best`.
    std::fs::remove_file(w.path(final_ckpt)).unwrap();
    let step = "runs/tiny/checkpoints/step-000000000256.safetensors";
    let (w, _, err) = w
        .again(&["export", "runs/tiny", "-o", "newest.onnx"])
        .status(0);
    assert!(
        err.starts_with(&format!(
            "using the newest checkpoint of runs/tiny (it has no final one yet):\n  {step}\n"
        )),
        "{err}"
    );
    let (w, _, _) = w.again(&["export", step, "-o", "step.onnx"]).status(0);
    assert_eq!(bytes(&w, "newest.onnx"), bytes(&w, "step.onnx"));
    // A run with no checkpoint yet, and a directory that is no run.
    std::fs::create_dir_all(w.path("fresh")).unwrap();
    std::fs::write(w.path("fresh/metrics.csv"), "env_steps,return_mean\n").unwrap();
    let (w, _, err) = w.again(&["export", "fresh", "-o", "f.onnx"]).status(2);
    assert!(err.contains("fresh has no checkpoints yet"), "{err}");
    std::fs::create_dir_all(w.path("junk")).unwrap();
    let (_, _, err) = w.again(&["render", "junk", "-o", "j.gif"]).status(2);
    assert!(err.contains("a directory, not a checkpoint file"), "{err}");
    let (_, help, _) = Walker::new(&["export", "--help"]).status(0);
    assert!(
        help.contains("<CKPT|RUNDIR>") && help.contains("run directory"),
        "{help}"
    );
}
