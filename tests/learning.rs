//! A seeded short PPO run must clearly beat a random policy. Deterministic by its seed: the
//! same bits every run, for any thread count, so this cannot flake.

use walker::env::{load_model, EnvSpec, WalkerEnv};
use walker::rng::{Rng, Stream};

use crate::support::Walker;

/// Mean return of uniform random actions in [-1, 1] over `episodes` episodes.
fn random_policy_return(episodes: usize) -> f64 {
    let spec = EnvSpec::default();
    let model = load_model(&spec).unwrap();
    let mut total = 0.0;
    for e in 0..episodes {
        let mut env = WalkerEnv::new(&model, &spec, 99, e).unwrap();
        let mut rng = Rng::new(99, Stream::Action, e as u64);
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(&mut obs);
        loop {
            let a: Vec<f64> = (0..6).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
            let s = env.step(&a, &mut obs, e).unwrap();
            total += s.reward;
            if s.outcome.done() {
                break;
            }
        }
    }
    total / episodes as f64
}

#[test]
fn short_ppo_run_beats_the_random_policy_by_a_clear_margin() {
    let cfg = "algo = \"ppo\"\n[run]\nname = \"learn\"\nseed = 7\ntotal_steps = 32768\ncheckpoint_every = 0\n";
    let (w, _, _) = Walker::new(&["train", "--config", "learn.toml"])
        .file("learn.toml", cfg)
        .status(0);
    let (_, out, _) = w
        .again(&[
            "eval",
            "runs/learn/checkpoints/final.safetensors",
            "-n",
            "5",
            "--json",
        ])
        .status(0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let trained = v[0]["mean"].as_f64().unwrap();
    let random = random_policy_return(20);
    // Random actions fall within ~20 steps for a return near 0-20; 32k steps of PPO walk
    // several hundred. The margin is far above either's spread (random std < 15).
    assert!(random < 50.0, "random policy return {random}");
    assert!(
        trained > random + 150.0,
        "trained {trained} vs random {random}"
    );
}
