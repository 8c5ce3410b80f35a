//! `[ppo]`: PPO's knobs (CleanRL's MuJoCo defaults). Their checks and the learner they build
//! are the section's `LearnerConfig`, beside `Ppo` in `mod.rs`, so that this file imports
//! nothing of the learner's.

use serde::{Deserialize, Serialize};

/// `[ppo]`: the learner's knobs, with CleanRL's MuJoCo defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct PpoConfig {
    /// Steps each env takes per update; the batch is `envs × steps_per_env`. Default 256 (2048 in all).
    pub steps_per_env: usize,
    /// Passes over the batch per update. Default 10.
    pub epochs: usize,
    /// Minibatches per epoch; must divide the batch. Default 32.
    pub minibatches: usize,
    /// Adam learning rate. Default 3e-4.
    pub lr: f64,
    /// Anneal the learning rate linearly to 0 over the run. Default true.
    pub anneal_lr: bool,
    /// Adam epsilon. Default 1e-5.
    pub adam_eps: f64,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f64,
    /// Surrogate clip range ε. Default 0.2.
    pub clip: f64,
    /// Clip the value loss with the same ε. Default true.
    pub clip_value: bool,
    /// Entropy bonus coefficient. Default 0.0.
    pub ent_coef: f64,
    /// Value loss coefficient. Default 0.5.
    pub vf_coef: f64,
    /// Global gradient-norm clip (0 disables). Default 0.5.
    pub max_grad_norm: f64,
    /// Normalise advantages within each minibatch. Default true.
    pub norm_adv: bool,
    /// Scale rewards by the running std of the discounted return, clipped to ±10. Default true.
    pub normalize_reward: bool,
    /// Stop an update's epochs early once approx-KL exceeds this (0 disables). Default 0.
    pub target_kl: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            steps_per_env: 256,
            epochs: 10,
            minibatches: 32,
            lr: 3e-4,
            anneal_lr: true,
            adam_eps: 1e-5,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            clip_value: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            norm_adv: true,
            normalize_reward: true,
            target_kl: 0.0,
        }
    }
}
