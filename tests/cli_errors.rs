//! Bad input gives one clear message and a non-zero exit, never a panic.

use crate::support::{Walker, TINY};

/// (config text, exit code, fragments the message must contain)
const BAD_CONFIGS: &[(&str, i32, &[&str])] = &[
    (
        "[run]\nseeed = 3\n",
        2,
        &["line 2", "unknown key `seeed` in [run]"],
    ),
    ("[ppo]\nlr = -0.1\n", 2, &["line 2", "ppo.lr", "> 0"]),
    ("[ppo]\nlr = 0\n", 2, &["ppo.lr"]),
    (
        "[run]\nenvs = 3\n[ppo]\nsteps_per_env = 10\nminibatches = 4\n",
        2,
        &["line 5", "ppo.minibatches", "divide the batch of 30"],
    ),
    (
        "[env]\nmodel = \"nope.xml\"\n",
        2,
        &["line 2", "env.model", "nope.xml"],
    ),
    ("algo = \"sac\"\n", 2, &["line 1", "unknown variant `sac`"]),
    ("[ppo]\ngamma = 1.5\n", 2, &["ppo.gamma", "[0, 1]"]),
    (
        "[env]\nhealthy_z_range = [2.0, 0.8]\n",
        2,
        &["env.healthy_z_range", "low < high"],
    ),
    ("[env]\nframe_skip = 0\n", 2, &["env.frame_skip"]),
    ("[run]\nenvs = 0\n", 2, &["run.envs"]),
    ("[policy]\nhidden = [64, 0]\n", 2, &["policy.hidden"]),
    (
        "[policy]\nprecision = \"f16\"\n",
        2,
        &["line 2", "unknown variant `f16`", "expected `f32` or `f64`"],
    ),
    ("this is not toml", 2, &["line 1"]),
    (
        "algo = \"nac\"\n[ppo]\nlr = 0.1\n",
        2,
        &[
            "line 2",
            "key `ppo`",
            "algo is \"nac\"",
            "remove the section",
        ],
    ),
    (
        "[run]\nseed = 2\n[nac.cg]\niters = 5\n",
        2,
        &["line 3", "key `nac`", "set algo = \"nac\""],
    ),
    (
        "algo = \"nac\"\n[nac]\nvariant = \"lstd\"\n",
        2,
        &[
            "line 3",
            "nac.variant",
            "5708 + 277",
            "use variant = \"cg\"",
        ],
    ),
    (
        "algo = \"nac\"\n[policy]\nkind = \"linear\"\n[nac]\nvariant = \"episodic\"\n\
         [nac.episodic]\nepisodes = 50\n",
        2,
        &["line 7", "nac.episodic.episodes", "115", "variant = \"cg\""],
    ),
    (
        "algo = \"nac\"\n[nac]\nkl_target = 0\n",
        2,
        &["line 3", "nac.kl_target", "> 0"],
    ),
    (
        "algo = \"nac\"\n[nac.lstdq]\ntrace_decay = 1.5\n",
        2,
        &["line 3", "nac.lstdq.trace_decay", "[0, 1]"],
    ),
    (
        "algo = \"nac\"\n[nac.basis]\nrff_bandwidth = \"wide\"\n",
        2,
        &["line 3", "\"auto\" or a number"],
    ),
    (
        "algo = \"nac\"\n[nac.basis]\nrff_bandwidth = -1.0\n",
        2,
        &["line 3", "nac.basis.rff_bandwidth", "> 0"],
    ),
    (
        "algo = \"nac\"\n[nac.cg]\nvalue_minibatches = 7\n",
        2,
        &[
            "line 3",
            "nac.cg.value_minibatches",
            "divide the batch of 16384",
        ],
    ),
    (
        "algo = \"nac\"\n[nac.cg]\nfvp_subsample = 0\n",
        2,
        &["nac.cg.fvp_subsample", "(0, 1]"],
    ),
    (
        "algo = \"nac\"\n[nac.lstdq]\ncheck_every = 5001\n",
        2,
        &["nac.lstdq.check_every", "multiple of run.envs (8)"],
    ),
    (
        "algo = \"nac\"\n[policy]\nlog_std_init = -4.0\n",
        2,
        &["nac.log_std_min", "policy.log_std_init"],
    ),
    (
        "algo = \"nac\"\n[nac]\nstep_rule = \"adaptive\"\n",
        2,
        &["line 3", "unknown variant `adaptive`"],
    ),
    (
        "algo = \"nac\"\n[policy]\nshared = true\n",
        2,
        &[
            "line 3",
            "policy.shared",
            "NAC needs separate policy and value networks",
        ],
    ),
    (
        "[policy]\nshared = true\nvalue_hidden = [64, 64]\n",
        2,
        &["line 3", "policy.value_hidden", "remove value_hidden"],
    ),
    (
        "[policy]\nshared = true\nkind = \"linear\"\n",
        2,
        &["policy.shared", "needs a trunk"],
    ),
    (
        "[policy]\nkind = \"rbf\"\n",
        2,
        &["line 2", "unknown variant `rbf`"],
    ),
];

#[test]
fn bad_configs_name_the_file_line_key_and_reason() {
    for (text, code, fragments) in BAD_CONFIGS {
        let (_, _, stderr) = Walker::new(&["train", "--config", "bad.toml"])
            .file("bad.toml", text)
            .status(*code);
        assert!(
            stderr.starts_with("error: config bad.toml"),
            "{text:?}: {stderr}"
        );
        for f in *fragments {
            assert!(stderr.contains(f), "{text:?}: expected {f:?} in {stderr}");
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}

#[test]
fn missing_config_file_is_reported() {
    let (_, _, stderr) = Walker::new(&["train", "--config", "absent.toml"]).status(2);
    assert!(
        stderr.contains("absent.toml") && stderr.contains("cannot read"),
        "{stderr}"
    );
}

#[test]
fn malformed_model_carries_mujocos_message() {
    let cfg = TINY.replace("[policy]", "[env]\nmodel = \"bad.xml\"\n[policy]");
    let (w, _, stderr) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", &cfg)
        .file("bad.xml", "<mujoco><worldbody><body></mujoco>")
        .status(2);
    assert!(
        stderr.contains("bad.xml") && stderr.contains("XML"),
        "{stderr}"
    );
    assert!(!w.path("MUJOCO_LOG.TXT").exists());
}

#[test]
fn corrupt_truncated_and_foreign_checkpoints_are_clear_errors() {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    let good = std::fs::read(w.path("runs/tiny/checkpoints/final.safetensors")).unwrap();
    let w = w
        .file("junk.safetensors", "not a checkpoint at all")
        .file("empty.safetensors", "");
    std::fs::write(w.path("cut.safetensors"), &good[..good.len() / 2]).unwrap();
    for (file, fragment) in [
        ("junk.safetensors", "truncated or corrupt"),
        ("empty.safetensors", "truncated or corrupt"),
        ("cut.safetensors", "truncated or corrupt"),
        ("absent.safetensors", "cannot read"),
    ] {
        let path = w.path(file);
        let path = path.to_str().unwrap();
        for cmd in [vec!["eval", path], vec!["train", "--resume", path]] {
            let (_, _, stderr) = Walker::new(&cmd).status(2);
            assert!(
                stderr.contains(file) && stderr.contains(fragment),
                "{cmd:?}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{stderr}");
        }
    }
}

#[test]
fn bad_arguments_exit_2() {
    let (_, _, stderr) = Walker::new(&["train", "--frobnicate"]).status(2);
    assert!(stderr.contains("--frobnicate"), "{stderr}");
    let (_, _, stderr) = Walker::new(&["bench", "--seconds", "0"]).status(2);
    assert!(stderr.contains("--seconds"), "{stderr}");
    let (_, _, stderr) =
        Walker::new(&["train", "--resume", "x.safetensors", "--seed", "3"]).status(2);
    assert!(stderr.contains("resume"), "{stderr}");
}
