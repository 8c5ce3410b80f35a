//! The Natural Actor-Critic through the real binary: each variant trains, steps by its KL rule,
//! resumes exactly and gives the same bits on one thread or two.

use crate::support::{assert_same_run, tensors, trained, Walker};

/// NAC-CG on a small MLP: 2 envs × 128 steps per update, FVPs on the whole batch so the step's
/// measured KL can be compared with its target.
const TINY_CG: &str = r#"
algo = "nac"
[run]
name = "tiny"
seed = 3
total_steps = 1024
envs = 2
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
hidden = [16, 16]
value_hidden = [16, 16]
[nac]
variant = "cg"
steps_per_env = 128
kl_target = 0.002
[nac.cg]
fvp_subsample = 1.0
value_minibatches = 4
"#;

/// NAC-LSTD-Q(λ) on the linear policy with a small random-feature basis
/// (d = 114 + 1 + 17 + 3 + 32 = 167).
const TINY_LSTD: &str = r#"
algo = "nac"
[run]
name = "tiny"
seed = 4
total_steps = 1024
envs = 2
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
kind = "linear"
[nac]
variant = "lstd"
steps_per_env = 128
kl_target = 0.002
[nac.basis]
rff_features = 32
"#;

/// eNAC on the linear policy: 115 regressors, so several rollouts of short early episodes go
/// into each update.
const TINY_EPISODIC: &str = r#"
algo = "nac"
[run]
name = "tiny"
seed = 5
total_steps = 8192
envs = 4
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
kind = "linear"
[nac]
variant = "episodic"
steps_per_env = 256
kl_target = 0.002
[nac.episodic]
episodes = 120
"#;

#[test]
fn nac_cg_trains_steps_to_its_kl_target_and_evaluates() {
    let w = trained(TINY_CG, &[]);
    let run = w.path("runs/tiny");
    for f in [
        "config.toml",
        "metrics.csv",
        "curve.svg",
        "checkpoints/final.safetensors",
    ] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(cfg.contains("[nac]") && cfg.contains("[nac.cg]") && !cfg.contains("[ppo]"));
    // α = sqrt(2δ/wᵀ(F+ρI)w) with δ = 0.002: the exact mean KL of each step is δ up to the
    // quadratic model's error (measured 1-4% here; 15% allowed).
    let kl = w.metrics_column("kl");
    assert_eq!(kl.len(), 4);
    for k in &kl {
        assert!((k - 0.002).abs() < 0.15 * 0.002, "KL {k} vs target 0.002");
    }
    assert!(w.metrics_column("step_size").iter().all(|&a| a > 0.0));
    assert!(w.metrics_column("value_loss").iter().all(|v| v.is_finite()));
    let (_, out, _) = w
        .again(&["eval", "runs/tiny/checkpoints/final.safetensors", "-n", "2"])
        .status(0);
    assert!(out.contains("final.safetensors"), "{out}");
}

/// The other CG options run: the sampled Fisher, the LSTD(λ) critic, backtracking, a subsample.
#[test]
fn nac_cg_options_train() {
    let cfg = TINY_CG
        .replace("kl_target = 0.002", "kl_target = 0.05\nmax_backtracks = 3")
        .replace(
            "fvp_subsample = 1.0",
            "fvp_subsample = 0.5\nfisher = \"sampled\"\ncritic = \"lstd\"",
        )
        + "[nac.basis]\nkind = \"quadratic\"\n";
    let w = trained(&cfg, &[]);
    let kl = w.metrics_column("kl");
    // Backtracking keeps every step within 1.5 δ (or at the last halving).
    assert!(kl.iter().all(|&k| k > 0.0 && k <= 1.5 * 0.05), "{kl:?}");
    assert!(w
        .metrics_column("explained_variance")
        .iter()
        .all(|v| v.is_finite()));
}

#[test]
fn nac_lstd_trains_the_linear_policy() {
    let w = trained(TINY_LSTD, &[]);
    let kl = w.metrics_column("kl");
    assert_eq!(kl.len(), 4);
    for k in &kl {
        assert!((k - 0.002).abs() < 0.15 * 0.002, "KL {k} vs target 0.002");
    }
    // The linear policy has 6 × 17 weights, 6 biases and 6 log-stds, and no hidden layer.
    let t = tensors(&w.path("runs/tiny/checkpoints/final.safetensors"));
    let names: Vec<&str> = t.iter().map(|(n, _)| n.as_str()).collect();
    assert!(names.contains(&"policy.l0.weight") && !names.contains(&"policy.l1.weight"));
    let weight = &t.iter().find(|(n, _)| n == "policy.l0.weight").unwrap().1;
    assert_eq!(weight.len(), 6 * 17 * 8);
    // β = 0: nothing of LSTD-Q's statistics needs to survive an update.
    assert!(!names.contains(&"nac.lstdq.a"));
    assert!(names.contains(&"nac.basis.projections"));
}

/// eNAC with constant start features (no reset noise, so every φ(x₀) is the same and its
/// columns repeat the constant one): every solve is singular. That is not hidden: each failure
/// prints a warning naming its update, the actor stays where it was (step size 0), the
/// `solve_failures` column counts them and the run's last lines say how many.
const SINGULAR_EPISODIC: &str = r#"
algo = "nac"
[run]
name = "tiny"
seed = 5
total_steps = 8192
envs = 4
threads = 1
return_window = 5
[env]
reset_noise_scale = 0.0
[policy]
kind = "linear"
[nac]
variant = "episodic"
steps_per_env = 256
[nac.episodic]
episodes = 140
start_features = true
[nac.basis]
kind = "linear"
time_features = false
"#;

#[test]
fn nac_failed_solves_are_visible() {
    let (w, _, err) = Walker::new(&["train", "--config", "c.toml"])
        .file("c.toml", SINGULAR_EPISODIC)
        .status(0);
    let failures = w.metrics_column("solve_failures");
    assert!(w.metrics_column("step_size").iter().all(|&a| a == 0.0));
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    // One warning per update whose count went up, naming that update.
    let failed: Vec<String> = (0..failures.len())
        .filter(|&i| failures[i] > if i == 0 { 0.0 } else { failures[i - 1] })
        .map(|i| format!("warning: update {}: ", i + 1))
        .collect();
    assert!(!failed.is_empty(), "{err}");
    assert_eq!(warnings.len(), failed.len(), "{err}");
    for (line, start) in warnings.iter().zip(&failed) {
        assert!(
            line.starts_with(start.as_str()) && line.contains("singular"),
            "{line}"
        );
    }
    let total = failures.last().copied().unwrap();
    assert!(
        err.contains(&format!("note: {total} NAC updates failed to solve")),
        "{err}"
    );
}

/// The angle test moves the actor only when successive estimates agree or at the cap.
#[test]
fn nac_lstd_angle_updates_wait_for_agreement_or_the_cap() {
    let cfg = TINY_LSTD.replace(
        "[nac.basis]",
        "[nac.lstdq]\nupdate = \"angle\"\nangle_deg = 1.0\ncheck_every = 64\n\
         max_steps_between_updates = 512\n[nac.basis]",
    );
    let w = trained(&cfg, &[]);
    let lr = w.metrics_column("step_size");
    // 1° is strict: the cap (every second rollout of 256 steps) decides.
    assert_eq!(lr.len(), 4);
    assert!(
        lr[0] == 0.0 && lr[1] > 0.0 && lr[2] == 0.0 && lr[3] > 0.0,
        "{lr:?}"
    );
}

#[test]
fn nac_episodic_collects_episodes_then_steps() {
    let w = trained(TINY_EPISODIC, &[]);
    let lr = w.metrics_column("step_size");
    let kl = w.metrics_column("kl");
    assert_eq!(lr.len(), 8);
    // Until 120 episodes are in, the actor waits; then it steps by its KL rule.
    assert_eq!(lr[0], 0.0);
    let steps: Vec<usize> = (0..lr.len()).filter(|&i| lr[i] > 0.0).collect();
    assert!(!steps.is_empty() && steps.len() < lr.len(), "{lr:?}");
    for &i in &steps {
        assert!((kl[i] - 0.002).abs() < 0.15 * 0.002, "KL {} at {i}", kl[i]);
    }
}

/// One and two threads: the same metrics and checkpoints, bit for bit, for every variant.
#[test]
fn nac_one_and_two_threads_train_identical_bits() {
    for cfg in [TINY_CG, TINY_LSTD, TINY_EPISODIC] {
        let a = trained(cfg, &["--threads", "1"]);
        let b = trained(cfg, &["--threads", "2"]);
        assert_same_run(&a, &b);
    }
}

/// N steps, resume, N more equals 2N in one go: the value network's Adam state and streams for
/// CG, A, b and the traces for LSTD-Q with β > 0, and the open episodes for eNAC.
#[test]
fn nac_resume_continues_exactly() {
    let lstd_forget = TINY_LSTD.replace("[nac.basis]", "[nac.lstdq]\nforget = 0.5\n[nac.basis]");
    for (cfg, half, full) in [
        (TINY_CG, "512", "1024"),
        (lstd_forget.as_str(), "512", "1024"),
        (TINY_EPISODIC, "4096", "8192"),
    ] {
        let once = trained(cfg, &["--steps", full]);
        let split = trained(cfg, &["--steps", half]);
        let ckpt = tensors(&split.path("runs/tiny/checkpoints/final.safetensors"));
        if cfg.contains("forget = 0.5") {
            assert!(
                ckpt.iter().any(|(n, _)| n == "nac.lstdq.a"),
                "β > 0 keeps A"
            );
        }
        if cfg.contains("episodic") {
            assert!(ckpt.iter().any(|(n, _)| n == "nac.enac.open_psi"));
        }
        let split = split.resume_final(full);
        assert_same_run(&once, &split);
    }
}

/// PPO trains the linear policy too (it is only the mean network).
#[test]
fn ppo_trains_the_linear_policy() {
    let cfg = crate::support::TINY.replace("[policy]", "[policy]\nkind = \"linear\"");
    let w = trained(&cfg, &[]);
    let t = tensors(&w.path("runs/tiny/checkpoints/final.safetensors"));
    assert!(t.iter().any(|(n, _)| n == "policy.l0.weight"));
    assert!(!t.iter().any(|(n, _)| n == "policy.l1.weight"));
    assert!(t.iter().any(|(n, _)| n == "value.l2.weight"));
}
