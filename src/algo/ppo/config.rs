//! `[ppo]`: PPO's knobs (CleanRL's MuJoCo defaults), and their checks.

use serde::{Deserialize, Serialize};

use crate::algo::{Learner, LearnerConfig, LearnerContext, Setup};
use crate::check::{count, divides, non_negative, positive, shards_fit, unit, Invalid};
use crate::nn::Precision;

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

impl LearnerConfig for PpoConfig {
    fn steps_per_env(&self) -> usize {
        self.steps_per_env
    }
    fn gamma(&self) -> f64 {
        self.gamma
    }
    fn normalize_reward(&self) -> bool {
        self.normalize_reward
    }
    /// f32, what PyTorch (so SB3 and CleanRL) trains in: the update runs 1.5× faster.
    fn default_precision(&self) -> Precision {
        Precision::F32
    }
    fn check(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        positive("ppo.lr", self.lr)?;
        positive("ppo.adam_eps", self.adam_eps)?;
        positive("ppo.clip", self.clip)?;
        unit("ppo.gamma", self.gamma)?;
        unit("ppo.gae_lambda", self.gae_lambda)?;
        for (key, v) in [
            ("ppo.ent_coef", self.ent_coef),
            ("ppo.vf_coef", self.vf_coef),
            ("ppo.max_grad_norm", self.max_grad_norm),
            ("ppo.target_kl", self.target_kl),
        ] {
            non_negative(key, v)?;
        }
        count("ppo.steps_per_env", self.steps_per_env as u64, 1_000_000)?;
        count("ppo.epochs", self.epochs as u64, 1_000)?;
        divides(
            "ppo.minibatches",
            self.minibatches,
            cx.batch,
            &format!(
                "run.envs {} × ppo.steps_per_env {}",
                cx.envs, self.steps_per_env
            ),
        )?;
        let minibatch = cx.batch / self.minibatches;
        shards_fit(cx.shards, minibatch, "a minibatch", "ppo.minibatches")
    }
    fn build(&self, setup: &Setup, n_params: usize) -> Box<dyn Learner> {
        let minibatch = setup.batch / self.minibatches;
        Box::new(
            super::Ppo::new(self, n_params, setup.seed, setup.threads)
                .with_minibatch(minibatch)
                .with_shards(setup.shards),
        )
    }
}
