//! A corpus of hostile inputs (issue 9): malformed configs, models, checkpoints and command
//! lines, each with the exit code it must give (2 bad input, 1 runtime failure) and words its
//! one-line message must hold. None may panic, abort, hang, or write anything: a refused input
//! leaves its directory exactly as it was.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::support::{Walker, TINY};

/// One hostile input: files to place, the arguments, the exit code, the words.
pub(crate) struct Case {
    pub(crate) name: String,
    pub(crate) files: Vec<(String, Vec<u8>)>,
    pub(crate) args: Vec<String>,
    pub(crate) code: i32,
    pub(crate) words: Vec<String>,
    /// Symlinks to make: (link, target), relative to the temp dir.
    pub(crate) links: Vec<(String, String)>,
}

pub(crate) fn case(name: &str, args: &[&str], code: i32, words: &[&str]) -> Case {
    Case {
        name: name.into(),
        files: Vec::new(),
        args: args.iter().map(|s| s.to_string()).collect(),
        code,
        words: words.iter().map(|s| s.to_string()).collect(),
        links: Vec::new(),
    }
}

impl Case {
    pub(crate) fn with(mut self, file: &str, bytes: impl Into<Vec<u8>>) -> Case {
        self.files.push((file.into(), bytes.into()));
        self
    }
}

/// A config case: `text` as c.toml, trained into `runs/`.
fn config(name: &str, text: &str, words: &[&str]) -> Case {
    case(name, &["train", "--config", "c.toml"], 2, words).with("c.toml", text)
}

/// The walker's MJCF with `from` replaced by `to`.
fn model_edit(from: &str, to: &str) -> String {
    let xml = walker::env::BUILTIN_MODEL_XML;
    assert!(xml.contains(from), "{from}");
    xml.replacen(from, to, 1)
}

/// A model case: `xml` as m.xml, named by the config.
fn model(name: &str, xml: &str, code: i32, words: &[&str]) -> Case {
    let mut c = case(
        name,
        &["train", "--config", "c.toml", "--model", "m.xml"],
        code,
        words,
    )
    .with("c.toml", TINY)
    .with("m.xml", xml);
    if code == 1 {
        // Runtime failures are found by training: keep it short.
        c.args.extend(["--steps".into(), "1024".into()]);
    }
    c
}

fn config_cases() -> Vec<Case> {
    let mut v = Vec::new();
    // (key line, section, words): every count out of its range, every real out of its domain.
    let bad: &[(&str, &str, &[&str])] = &[
        ("[run]", "envs = 0", &["run.envs", "[1, 65536]"]),
        ("[run]", "envs = 1000000000", &["run.envs", "[1, 65536]"]),
        ("[run]", "envs = 4611686018427387904", &["run.envs"]),
        ("[run]", "envs = -3", &["envs"]),
        ("[run]", "envs = 2.5", &["envs"]),
        ("[run]", "envs = \"8\"", &["envs"]),
        ("[run]", "total_steps = 0", &["run.total_steps"]),
        (
            "[run]",
            "total_steps = 18446744073709551615",
            &["total_steps"],
        ),
        ("[run]", "return_window = 0", &["run.return_window"]),
        (
            "[run]",
            "return_window = 1000000000",
            &["run.return_window"],
        ),
        (
            "[run]",
            "eval_every = 1000000001",
            &[
                "run.eval_every",
                "[1, 1000000000]",
                "0 turns evaluation off",
            ],
        ),
        ("[run]", "eval_every = -1", &["eval_every"]),
        (
            "[run]",
            "eval_episodes = 0",
            &["run.eval_episodes", "[1, 10000]"],
        ),
        (
            "[run]",
            "eval_episodes = 10001",
            &["run.eval_episodes", "[1, 10000]"],
        ),
        ("[run]", "shards = 0", &["run.shards", "[1, 4096]"]),
        ("[run]", "shards = 100000", &["run.shards", "[1, 4096]"]),
        (
            "[run]",
            "shards = 100",
            &["run.shards", "minibatch of 64 samples"],
        ),
        ("[run]", "seed = -1", &["seed"]),
        ("[run]", "seed = 1e3", &["seed"]),
        ("[run]", "threads = -1", &["threads"]),
        ("[run]", "checkpoint_every = -5", &["checkpoint_every"]),
        ("[run]", "name = \"..\"", &["run.name", "plain directory"]),
        ("[run]", "name = \".\"", &["run.name"]),
        ("[run]", "name = \"\"", &["run.name"]),
        ("[run]", "name = \"a/b\"", &["run.name"]),
        ("[run]", "name = \"../escape\"", &["run.name"]),
        ("[run]", "name = \"/etc\"", &["run.name"]),
        ("[run]", "name = \"a\\\\b\"", &["run.name"]),
        ("[run]", "name = \"tab\\there\"", &["run.name"]),
        ("[run]", "name = \"nl\\nhere\"", &["run.name"]),
        ("[run]", "name = 5", &["name"]),
        (
            "[run]",
            "colour = \"red\"",
            &["unknown key `colour` in [run]"],
        ),
        ("[env]", "frame_skip = 0", &["env.frame_skip"]),
        (
            "[env]",
            "frame_skip = 100000000",
            &["env.frame_skip", "1000"],
        ),
        ("[env]", "max_episode_steps = 0", &["env.max_episode_steps"]),
        (
            "[env]",
            "max_episode_steps = 100000000000",
            &["env.max_episode_steps"],
        ),
        (
            "[env]",
            "forward_reward_weight = nan",
            &["env.forward_reward_weight"],
        ),
        ("[env]", "healthy_reward = inf", &["env.healthy_reward"]),
        (
            "[env]",
            "ctrl_cost_weight = -inf",
            &["env.ctrl_cost_weight"],
        ),
        (
            "[env]",
            "healthy_z_range = [2.0, 0.8]",
            &["env.healthy_z_range"],
        ),
        (
            "[env]",
            "healthy_z_range = [nan, 1.0]",
            &["env.healthy_z_range"],
        ),
        ("[env]", "healthy_z_range = [1.0]", &["healthy_z_range"]),
        (
            "[env]",
            "healthy_angle_range = [1, -1]",
            &["env.healthy_angle_range"],
        ),
        (
            "[env]",
            "reset_noise_scale = -0.1",
            &["env.reset_noise_scale"],
        ),
        (
            "[env]",
            "reset_noise_scale = nan",
            &["env.reset_noise_scale"],
        ),
        ("[env]", "obs_velocity_clip = 0", &["env.obs_velocity_clip"]),
        (
            "[env]",
            "obs_velocity_clip = nan",
            &["env.obs_velocity_clip"],
        ),
        ("[env]", "preset = \"mars\"", &["unknown variant `mars`"]),
        ("[env]", "model = \"nope.xml\"", &["env.model", "nope.xml"]),
        ("[env]", "model = \"/dev/null/x.xml\"", &["env.model"]),
        ("[env]", "progress_reward = \"teleport\"", &["teleport"]),
        ("[policy]", "hidden = [0]", &["policy.hidden"]),
        ("[policy]", "hidden = [64, 0]", &["policy.hidden"]),
        (
            "[policy]",
            "hidden = [100000000]",
            &["policy.hidden", "65536"],
        ),
        (
            "[policy]",
            "hidden = [60000, 60000, 60000]",
            &["policy.hidden", "GiB"],
        ),
        (
            "[policy]",
            "hidden = [8,8,8,8,8,8,8,8,8,8,8,8,8,8,8,8,8]",
            &["policy.hidden", "at most 16"],
        ),
        ("[policy]", "value_hidden = [0]", &["policy.value_hidden"]),
        (
            "[policy]",
            "value_hidden = [1000000]",
            &["policy.value_hidden"],
        ),
        ("[policy]", "hidden = [-4]", &["hidden"]),
        ("[policy]", "hidden = 64", &["hidden"]),
        ("[policy]", "log_std_init = nan", &["policy.log_std_init"]),
        ("[policy]", "log_std_init = inf", &["policy.log_std_init"]),
        ("[policy]", "kind = \"rbf\"", &["unknown variant `rbf`"]),
        ("[policy]", "activation = \"sigmoid\"", &["sigmoid"]),
        (
            "[policy]",
            "precision = \"f16\"",
            &["unknown variant `f16`"],
        ),
        ("[ppo]", "lr = 0", &["ppo.lr"]),
        ("[ppo]", "lr = -0.1", &["ppo.lr"]),
        ("[ppo]", "lr = nan", &["ppo.lr"]),
        ("[ppo]", "lr = inf", &["ppo.lr"]),
        ("[ppo]", "adam_eps = 0", &["ppo.adam_eps"]),
        ("[ppo]", "clip = 0", &["ppo.clip"]),
        ("[ppo]", "gamma = 1.5", &["ppo.gamma", "[0, 1]"]),
        ("[ppo]", "gamma = -0.1", &["ppo.gamma"]),
        ("[ppo]", "gae_lambda = 2", &["ppo.gae_lambda"]),
        ("[ppo]", "steps_per_env = 0", &["ppo.steps_per_env"]),
        ("[ppo]", "steps_per_env = 100000000", &["ppo.steps_per_env"]),
        ("[ppo]", "epochs = 0", &["ppo.epochs"]),
        ("[ppo]", "epochs = 1000000000", &["ppo.epochs", "1000"]),
        ("[ppo]", "minibatches = 0", &["ppo.minibatches"]),
        ("[ppo]", "minibatches = 3", &["ppo.minibatches", "divide"]),
        ("[ppo]", "minibatches = 1000000", &["ppo.minibatches"]),
        (
            "[ppo]",
            "optimizer = \"sgd\"",
            &["unknown key `optimizer` in [ppo]"],
        ),
    ];
    for (i, (section, line, words)) in bad.iter().enumerate() {
        v.push(config(
            &format!("config {i}: {section} {line}"),
            &format!("{section}\n{line}\n"),
            words,
        ));
    }
    let nac: &[(&str, &[&str])] = &[
        ("[nac]\nkl_target = 0", &["nac.kl_target"]),
        ("[nac]\nkl_target = nan", &["nac.kl_target"]),
        ("[nac]\ngamma = 7", &["nac.gamma"]),
        ("[nac]\nsteps_per_env = 0", &["nac.steps_per_env"]),
        ("[nac]\nsteps_per_env = 100000000", &["nac.steps_per_env"]),
        ("[nac]\nvariant = \"qr\"", &["unknown variant `qr`"]),
        ("[nac]\nstep_rule = \"adaptive\"", &["adaptive"]),
        (
            "[nac.cg]\nvalue_minibatches = 7",
            &["nac.cg.value_minibatches"],
        ),
        (
            "[run]\nshards = 300",
            &["run.shards", "value minibatch of 256 samples"],
        ),
        ("[nac.cg]\nvalue_epochs = 0", &["nac.cg.value_epochs"]),
        ("[nac.cg]\nvalue_epochs = 100000", &["nac.cg.value_epochs"]),
        ("[nac.cg]\nfvp_subsample = 0", &["nac.cg.fvp_subsample"]),
        ("[nac.cg]\nfvp_subsample = 2", &["nac.cg.fvp_subsample"]),
        ("[nac.lstdq]\ntrace_decay = 1.5", &["nac.lstdq.trace_decay"]),
        (
            "[nac.lstdq]\ncheck_every = 5001",
            &["nac.lstdq.check_every"],
        ),
        (
            "[nac.basis]\nrff_bandwidth = -1.0",
            &["nac.basis.rff_bandwidth"],
        ),
        (
            "[nac.basis]\nrff_bandwidth = \"wide\"",
            &["\"auto\" or a number"],
        ),
        ("[policy]\nlog_std_init = -4.0", &["policy.log_std_init"]),
        ("[ppo]\nlr = 0.1", &["key `ppo`", "algo is \"nac\""]),
    ];
    for (i, (text, words)) in nac.iter().enumerate() {
        v.push(config(
            &format!("nac {i}"),
            &format!("algo = \"nac\"\n{text}\n"),
            words,
        ));
    }
    let whole: &[(&str, &str, &[&str])] = &[
        ("not toml", "this is not toml", &["line 1"]),
        ("binary", "\u{0}\u{1}\u{2}garbage", &["c.toml"]),
        ("unknown algo", "algo = \"sac\"", &["unknown variant `sac`"]),
        ("algo number", "algo = 3", &["algo"]),
        ("stray nac section", "[nac.cg]\niters = 5", &["key `nac`"]),
        ("unknown section", "[turbo]\nx = 1", &["turbo"]),
        ("duplicate key", "[run]\nenvs = 2\nenvs = 3", &["envs"]),
        (
            "duplicate section",
            "[run]\nenvs = 2\n[run]\nseed = 1",
            &["run"],
        ),
        ("unclosed string", "[run]\nname = \"abc", &["line 2"]),
        ("unclosed table", "[run\nenvs = 2", &["line 1"]),
    ];
    for (name, text, words) in whole {
        v.push(config(&format!("config file: {name}"), text, words));
    }
    v.push(case(
        "config /dev/zero",
        &["train", "--config", "/dev/zero"],
        2,
        &["/dev/zero", "larger than any config"],
    ));
    v.push(
        case(
            "config not UTF-8",
            &["train", "--config", "c.toml"],
            2,
            &["c.toml", "UTF-8"],
        )
        .with("c.toml", vec![0xff, 0xfe, 0x00, 0x41]),
    );
    v.push(case(
        "config file absent",
        &["train", "--config", "absent.toml"],
        2,
        &["absent.toml"],
    ));
    v.push(
        case(
            "config is a directory",
            &["train", "--config", "d"],
            2,
            &["d"],
        )
        .with("d/keep", "x"),
    );
    v
}

fn model_cases() -> Vec<Case> {
    let root_hinge = model_edit(
        r#"<joint name="rootx" type="slide" axis="1 0 0""#,
        r#"<joint name="rootx" type="hinge" axis="1 0 0""#,
    );
    let arm = r#"<mujoco><worldbody><body name="a"><joint name="j1" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 1" size="0.05"/><body name="b" pos="0 0 1">
        <joint name="j2" type="hinge" axis="0 1 0"/><geom type="capsule" fromto="0 0 0 0 0 1" size="0.05"/>
        <body name="c" pos="0 0 1"><joint name="j3" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 1" size="0.05"/></body></body></body></worldbody>
        <actuator><motor joint="j1" ctrllimited="true" ctrlrange="-1 1"/></actuator></mujoco>"#;
    let free = r#"<mujoco><worldbody><body name="a"><freejoint/><geom type="sphere" size="0.1"/>
        <body name="b"><joint name="j" type="hinge"/><geom type="sphere" size="0.1"/></body></body>
        </worldbody><actuator><motor joint="j" ctrllimited="true" ctrlrange="-1 1"/></actuator></mujoco>"#;
    let mut v = vec![
        model(
            "timestep 0",
            &model_edit(r#"timestep="0.002""#, r#"timestep="0""#),
            2,
            &["m.xml", "timestep", "0.002"],
        ),
        model(
            "timestep negative",
            &model_edit(r#"timestep="0.002""#, r#"timestep="-0.002""#),
            2,
            &["m.xml", "timestep"],
        ),
        model(
            "timestep 1 s",
            &model_edit(r#"timestep="0.002""#, r#"timestep="1""#),
            2,
            &["m.xml", "timestep"],
        ),
        model(
            "timestep nan",
            &model_edit(r#"timestep="0.002""#, r#"timestep="nan""#),
            2,
            &["m.xml"],
        ),
        model("fixed-base arm", arm, 2, &["m.xml", "joint 0", "rootx"]),
        model("free joint", free, 2, &["m.xml", "rootx"]),
        model(
            "root is a hinge",
            &root_hinge,
            2,
            &["m.xml", "joint 0", "slide along x"],
        ),
        model(
            "rooty along x",
            &model_edit(
                r#"name="rooty" type="hinge" axis="0 1 0""#,
                r#"name="rooty" type="hinge" axis="1 0 0""#,
            ),
            2,
            &["m.xml", "joint 2", "hinge about y"],
        ),
        model(
            "no control range",
            &model_edit(
                r#"gear="100" ctrllimited="true" ctrlrange="-1 1""#,
                r#"gear="100""#,
            ),
            2,
            &["m.xml", "actuator 0", "control range"],
        ),
        model(
            "empty control range",
            &model_edit(
                r#"gear="100" ctrllimited="true" ctrlrange="-1 1""#,
                r#"gear="100" ctrllimited="true" ctrlrange="1 -1""#,
            ),
            2,
            &["m.xml"],
        ),
        model(
            "actuator on the root",
            &model_edit(
                r#"<motor name="thigh_joint" joint="thigh_joint""#,
                r#"<motor name="thigh_joint" joint="rootx""#,
            ),
            2,
            &["m.xml", "root joint 0"],
        ),
        model(
            "no actuators",
            &{
                let xml = walker::env::BUILTIN_MODEL_XML;
                let (a, b) = (
                    xml.find("<actuator>").unwrap(),
                    xml.find("</actuator>").unwrap(),
                );
                format!("{}{}", &xml[..a], &xml[b + "</actuator>".len()..])
            },
            2,
            &["m.xml", "no actuators"],
        ),
        model(
            "malformed XML",
            "<mujoco><worldbody><body></mujoco>",
            2,
            &["m.xml", "XML"],
        ),
        model("empty file", "", 2, &["m.xml"]),
        model(
            "binary garbage",
            "\u{0}\u{ff}\u{7}PK\u{3}\u{4}",
            2,
            &["m.xml"],
        ),
        model("not MJCF", "<html><body>hi</body></html>", 2, &["m.xml"]),
        model(
            "unknown joint",
            "<mujoco><actuator><motor joint=\"nope\"/></actuator></mujoco>",
            2,
            &["m.xml", "nope"],
        ),
        model(
            "absurd gear diverges",
            &model_edit(r#"gear="100""#, r#"gear="1e12""#)
                .replace(r#"gear="100""#, r#"gear="1e12""#),
            1,
            &["diverged", "gears or timestep"],
        ),
    ];
    v.push(case(
        "model absent",
        &["train", "--model", "absent.xml"],
        2,
        &["absent.xml"],
    ));
    v.push(
        case(
            "model is a directory",
            &["train", "--model", "d"],
            2,
            &["d"],
        )
        .with("d/keep", "x"),
    );
    v
}

/// A real tiny run's final checkpoint, read once.
pub(crate) fn good_checkpoint() -> (walker::checkpoint::TensorBag, Vec<u8>) {
    let (w, _, _) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", TINY)
        .status(0);
    let path = w.path("runs/tiny/checkpoints/final.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    (walker::checkpoint::TensorBag::load(&path).unwrap(), bytes)
}

/// `bag` with metadata `key` set to `value`.
fn with_meta(bag: &walker::checkpoint::TensorBag, key: &str, value: &str) -> Vec<u8> {
    let mut b = bag.clone();
    b.set_meta(key, value);
    b.to_bytes()
}

/// `bag` with tensor `name` replaced.
fn with_tensor(
    bag: &walker::checkpoint::TensorBag,
    name: &str,
    shape: &[usize],
    data: &[f64],
) -> Vec<u8> {
    let mut b = bag.clone();
    b.put_f64(name, shape, data);
    b.to_bytes()
}

fn checkpoint_cases() -> Vec<Case> {
    let (bag, good) = good_checkpoint();
    let first = bag
        .names()
        .into_iter()
        .find(|n| n.starts_with("policy.") && bag.shape(n).is_some_and(|s| s.len() == 2))
        .unwrap()
        .to_string();
    let shape = bag.shape(&first).unwrap().to_vec();
    let len: usize = shape.iter().product();
    let config = bag.meta_str("config").unwrap().to_string();
    let (nan_words, inf_words, shape_words) = (
        [first.as_str(), "NaN"],
        [first.as_str(), "inf"],
        [first.as_str(), "expected"],
    );
    let files: Vec<(String, Vec<u8>, &[&str])> = vec![
        ("empty".into(), Vec::new(), &["truncated or corrupt"]),
        ("seven bytes".into(), b"1234567".to_vec(), &["truncated or corrupt"]),
        ("text".into(), b"not a checkpoint at all".to_vec(), &["truncated or corrupt"]),
        ("half".into(), good[..good.len() / 2].to_vec(), &["truncated or corrupt"]),
        ("all but one byte".into(), good[..good.len() - 1].to_vec(), &["truncated or corrupt"]),
        ("header only".into(), good[..64].to_vec(), &["truncated or corrupt"]),
        ("huge header length".into(), {
            let mut b = good.clone();
            b[..8].copy_from_slice(&u64::MAX.to_le_bytes());
            b
        }, &["header claims"]),
        ("header length 0".into(), {
            let mut b = good.clone();
            b[..8].copy_from_slice(&0u64.to_le_bytes());
            b
        }, &["not a readable safetensors"]),
        ("header length off by one".into(), {
            let mut b = good.clone();
            let n = u64::from_le_bytes(b[..8].try_into().unwrap()) + 1;
            b[..8].copy_from_slice(&n.to_le_bytes());
            b
        }, &["not a readable"]),
        ("trailing junk".into(), [good.clone(), b"junk".to_vec()].concat(), &["not a readable"]),
        ("act_dim 0".into(), with_meta(&bag, "act_dim", "0"), &["act_dim", "0"]),
        ("obs_dim 10^12".into(), with_meta(&bag, "obs_dim", "1000000000000"), &["obs_dim"]),
        ("obs_dim text".into(), with_meta(&bag, "obs_dim", "seventeen"), &["obs_dim"]),
        ("envs 3".into(), with_meta(&bag, "envs", "3"), &["envs"]),
        ("algo nac".into(), with_meta(&bag, "algo", "nac"), &["algo"]),
        ("algo empty".into(), with_meta(&bag, "algo", ""), &["algo"]),
        ("no format".into(), with_meta(&bag, "format", "pytorch"), &["not a walker checkpoint"]),
        ("format version 99".into(), with_meta(&bag, "format_version", "99"), &["format"]),
        ("config garbage".into(), with_meta(&bag, "config", "[[[ not toml"), &["embedded config"]),
        ("config empty envs".into(), with_meta(&bag, "config", &config.replace("envs = 2", "envs = 0")), &["run.envs"]),
        ("config other envs".into(), with_meta(&bag, "config", &config.replace("envs = 2", "envs = 4")), &["envs"]),
        ("config huge hidden".into(), with_meta(&bag, "config", &config.replace("hidden = [16, 16]", "hidden = [100000000]")), &["policy.hidden"]),
        ("config other hidden".into(), with_meta(&bag, "config", &config.replace("hidden = [16, 16]", "hidden = [8, 8]")), &["policy."]),
        ("config other algo".into(), with_meta(&bag, "config", &config.replace("algo = \"ppo\"", "algo = \"nac\"")), &["algo"]),
        ("config shared without a trunk".into(), with_meta(&bag, "config", &config.replace("shared = false", "shared = true").replace("hidden = [16, 16]", "hidden = []")), &["policy."]),
        ("model text garbage".into(), with_meta(&bag, "model_xml", "<mujoco><oops"), &["embedded model"]),
        ("model arm".into(), with_meta(&bag, "model_xml", "<mujoco><worldbody><body><joint type=\"hinge\"/><geom size=\"0.1\"/></body></worldbody></mujoco>"), &["embedded model"]),
        ("update text".into(), with_meta(&bag, "update", "many"), &["update"]),
        ("NaN weight".into(), with_tensor(&bag, &first, &shape, &vec![f64::NAN; len]), &nan_words),
        ("inf weight".into(), with_tensor(&bag, &first, &shape, &vec![f64::INFINITY; len]), &inf_words),
        ("wrong shape".into(), with_tensor(&bag, &first, &[len], &vec![0.0; len]), &shape_words),
        ("negative variance".into(), with_tensor(&bag, "obs_norm.var", &[17], &[-1.0; 17]), &["obs_norm.var", "negative"]),
        ("NaN mean".into(), with_tensor(&bag, "obs_norm.mean", &[17], &[f64::NAN; 17]), &["obs_norm.mean"]),
        ("negative count".into(), with_tensor(&bag, "obs_norm.count", &[1], &[-5.0]), &["obs_norm.count"]),
        ("obs_norm too long".into(), with_tensor(&bag, "obs_norm.mean", &[18], &[0.0; 18]), &["obs_norm.mean"]),
        ("extra tensor".into(), with_tensor(&bag, "nac.fisher", &[2], &[1.0, 2.0]), &["nac.fisher", "not part of"]),
        ("u64 as f64".into(), with_tensor(&bag, "env.steps", &[2], &[1.0, 2.0]), &["env.steps"]),
    ];
    // Random bit flips and truncations are the property test's (src/hostile_props.rs).
    let mut v = Vec::new();
    for (name, bytes, words) in files {
        let mut words: Vec<&str> = words.to_vec();
        words.push("ckpt.safetensors");
        let c = case(
            &format!("checkpoint: {name}"),
            &["eval", "runs/x/checkpoints/ckpt.safetensors", "-n", "1"],
            2,
            &words,
        )
        .with("runs/x/checkpoints/ckpt.safetensors", bytes);
        // Each also as a resume: it must fail the same way, before writing anything.
        let mut r = case(
            &format!("resume: {name}"),
            &["train", "--resume", "runs/x/checkpoints/ckpt.safetensors"],
            2,
            &words,
        );
        r.files = c.files.clone();
        r.files.push((
            "runs/x/.walker-run".into(),
            b"a run directory written by walker\n".to_vec(),
        ));
        r.files
            .push(("runs/x/metrics.csv".into(), b"update,env_steps,\n".to_vec()));
        v.push(c);
        v.push(r);
    }
    v.push(case(
        "eval /dev/zero",
        &["eval", "/dev/zero"],
        2,
        &["/dev/zero", "not a regular file"],
    ));
    v.push(case("eval a directory", &["eval", "d"], 2, &["d"]).with("d/keep", "x"));
    v.push(case(
        "eval absent",
        &["eval", "absent.safetensors"],
        2,
        &["absent.safetensors", "cannot read"],
    ));
    v.push(
        case(
            "resume outside a run",
            &["train", "--resume", "some/dir/c.safetensors"],
            2,
            &["not in a `checkpoints` directory"],
        )
        .with("some/dir/c.safetensors", good.clone())
        .with("some/config.toml", "mine")
        .with("some/metrics.csv", "mine"),
    );
    v.push(
        case(
            "resume into an unmarked dir",
            &["train", "--resume", "some/checkpoints/c.safetensors"],
            2,
            &["not a run directory walker wrote"],
        )
        .with("some/checkpoints/c.safetensors", good)
        .with("some/metrics.csv", "my,own,data"),
    );
    v
}

fn cli_cases() -> Vec<Case> {
    vec![
        case("seed -1", &["train", "--seed", "-1"], 2, &["--seed", "-1"]),
        case("seed text", &["train", "--seed", "one"], 2, &["--seed"]),
        case(
            "seed too big",
            &["train", "--seed", "18446744073709551616"],
            2,
            &["--seed"],
        ),
        case(
            "threads text",
            &["train", "--threads", "many"],
            2,
            &["--threads"],
        ),
        case(
            "threads negative",
            &["train", "--threads", "-2"],
            2,
            &["--threads"],
        ),
        case(
            "steps 0",
            &["train", "--steps", "0"],
            2,
            &["run.total_steps"],
        ),
        case(
            "steps negative",
            &["train", "--steps", "-5"],
            2,
            &["--steps"],
        ),
        case("name ..", &["train", "--name", ".."], 2, &["run.name"]),
        case("name .", &["train", "--name", "."], 2, &["run.name"]),
        case(
            "name with slash",
            &["train", "--name", "a/b"],
            2,
            &["run.name"],
        ),
        case("name empty", &["train", "--name", ""], 2, &["run.name"]),
        case(
            "resume and config",
            &["train", "--resume", "x", "--config", "y"],
            2,
            &["--resume"],
        ),
        case(
            "resume and seed",
            &["train", "--resume", "x", "--seed", "3"],
            2,
            &["--resume"],
        ),
        case(
            "unknown flag",
            &["train", "--frobnicate"],
            2,
            &["--frobnicate"],
        ),
        case("unknown command", &["fly"], 2, &["fly"]),
        case("eval nothing", &["eval"], 2, &["<PATH>"]),
        case(
            "eval -n 0",
            &["eval", "x.safetensors", "-n", "0"],
            2,
            &["--episodes"],
        ),
        case(
            "eval -n 10^9",
            &["eval", "x.safetensors", "-n", "1000000000"],
            2,
            &["--episodes", "10000"],
        ),
        case(
            "eval -n text",
            &["eval", "x.safetensors", "-n", "ten"],
            2,
            &["--episodes"],
        ),
        case(
            "eval seed -1",
            &["eval", "x.safetensors", "--seed", "-1"],
            2,
            &["--seed"],
        ),
        case(
            "bench seconds 0",
            &["bench", "--seconds", "0"],
            2,
            &["--seconds"],
        ),
        case(
            "render no checkpoint",
            &["render"],
            2,
            &["<CKPT|RUNDIR>..."],
        ),
        case(
            "plot into a missing directory",
            &["plot", "runs/r", "-o", "missing/dir/p.svg"],
            1,
            &["cannot write missing/dir/p.svg"],
        )
        .with(
            "runs/r/metrics.csv",
            "update,env_steps,return_mean\n1,2048,3.5\n",
        ),
        case(
            "config show absent",
            &["config", "show", "nope"],
            2,
            &["nope"],
        ),
        case(
            "completions bad shell",
            &["completions", "tcsh-9"],
            2,
            &["tcsh-9"],
        ),
    ]
}

/// Every file under `dir`, relative.
fn listing(dir: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p.clone());
            }
            out.insert(p.strip_prefix(dir).unwrap().display().to_string());
        }
    }
    out
}

pub(crate) fn run(c: &Case) -> Result<(), String> {
    let w = Walker::new(&c.args.iter().map(String::as_str).collect::<Vec<_>>());
    for (name, bytes) in &c.files {
        let p = w.path(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, bytes).unwrap();
    }
    for (link, target) in &c.links {
        std::os::unix::fs::symlink(w.path(target), w.path(link)).unwrap();
    }
    let before = listing(w.dir.path());
    let mut child = w
        .command()
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let limit = Duration::from_secs(if c.code == 1 { 120 } else { 20 });
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > limit {
            child.kill().ok();
            return Err(format!("{}: hung for {limit:?}", c.name));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let code = out.status.code();
    if code != Some(c.code) {
        return Err(format!(
            "{}: exit {code:?}, expected {}\n{stderr}",
            c.name, c.code
        ));
    }
    if stderr.contains("panicked") || stderr.contains("memory allocation") {
        return Err(format!("{}: {stderr}", c.name));
    }
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error")).collect();
    if lines.len() != 1 {
        return Err(format!("{}: expected one error line\n{stderr}", c.name));
    }
    for word in &c.words {
        if !stderr.contains(word.as_str()) {
            return Err(format!("{}: no {word:?} in\n{stderr}", c.name));
        }
    }
    if c.code == 2 {
        let after = listing(w.dir.path());
        let new: Vec<_> = after.difference(&before).collect();
        // A resume that marks a 0.1.0 run directory is the one write a refusal may make.
        if !new.is_empty() {
            return Err(format!("{}: a refused input wrote {new:?}", c.name));
        }
    }
    Ok(())
}

/// The whole corpus, at least 150 inputs; all failures are reported together.
#[test]
fn hostile_inputs_are_refused_cleanly() {
    let parts = [
        config_cases(),
        model_cases(),
        checkpoint_cases(),
        cli_cases(),
    ];
    eprintln!(
        "hostile corpus: {} configs, {} models, {} checkpoint cases, {} command lines",
        parts[0].len(),
        parts[1].len(),
        parts[2].len(),
        parts[3].len()
    );
    let cases: Vec<Case> = parts.into_iter().flatten().collect();
    assert!(cases.len() >= 150, "only {} cases", cases.len());
    assert_all_handled(&cases);
}

/// Runs every case ([`run_all`]) and fails naming each one that was mishandled.
pub(crate) fn assert_all_handled(cases: &[Case]) {
    let failures = run_all(cases);
    assert!(
        failures.is_empty(),
        "{} of {} hostile inputs were mishandled:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n---\n")
    );
}

/// Runs `cases` on four threads; the failures, all together.
fn run_all(cases: &[Case]) -> Vec<String> {
    std::thread::scope(|s| {
        let chunks: Vec<_> = cases.chunks(cases.len().div_ceil(4)).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                s.spawn(move || {
                    chunk
                        .iter()
                        .filter_map(|c| run(c).err())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    })
}

/// Crash safety by injection: a writer killed after its temp write, after the fsync, or just
/// before the rename leaves every checkpoint readable and only a stale temp file, which the
/// resume removes; the resumed run ends exactly where an uninterrupted one does.
#[test]
fn a_write_killed_at_any_point_loses_nothing() {
    let (whole, _, _) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", TINY)
        .status(0);
    for point in ["after-temp-write", "after-fsync", "before-rename"] {
        let w = Walker::new(&["train", "--config", "c.toml"]).file("c.toml", TINY);
        // Write 5 of a tiny run is its first step checkpoint (after the marker, the config,
        // the metrics and the best checkpoint).
        let out = w
            .command()
            .env("WALKER_FAULT", format!("{point}:5"))
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            None,
            "{point}: the writer was not killed"
        );
        let ckpts = w.path("runs/tiny/checkpoints");
        let names: Vec<String> = std::fs::read_dir(&ckpts)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        let temps: Vec<&String> = names.iter().filter(|n| n.ends_with(".tmp")).collect();
        assert_eq!(temps.len(), 1, "{point}: {names:?}");
        assert!(temps[0].starts_with(".step-"), "{point}: {names:?}");
        for n in names.iter().filter(|n| n.ends_with(".safetensors")) {
            walker::checkpoint::TensorBag::load(&ckpts.join(n)).expect("a complete checkpoint");
        }
        let (w, _, stderr) = w
            .again(&[
                "train",
                "--resume",
                "runs/tiny/checkpoints/best.safetensors",
            ])
            .status(0);
        assert!(
            stderr.contains("left by a write that was killed"),
            "{stderr}"
        );
        assert!(
            !ckpts.join(temps[0]).exists(),
            "{point}: the stale temp stayed"
        );
        crate::support::assert_same_run(&whole, &w);
    }
}
