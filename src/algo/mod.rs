//! Learning: the actor-critic, rollouts, GAE, and the PPO update.

pub mod agent;
pub mod gae;
pub mod ppo;
pub mod ppo_loss;
pub mod rollout;

/// What one update reports. Fields that an algorithm does not compute are NaN.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// Mean approx-KL (k3 estimator) between the acting and the updated policy.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left [1−ε, 1+ε].
    pub clip_frac: f64,
    /// Explained variance of the value predictions for the λ-returns.
    pub explained_variance: f64,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    pub lr: f64,
    pub epochs: usize,
    pub log_std_mean: f64,
}

impl Default for UpdateStats {
    fn default() -> Self {
        UpdateStats {
            policy_loss: f64::NAN,
            value_loss: f64::NAN,
            entropy: f64::NAN,
            approx_kl: f64::NAN,
            clip_frac: f64::NAN,
            explained_variance: f64::NAN,
            grad_norm: f64::NAN,
            lr: f64::NAN,
            epochs: 0,
            log_std_mean: f64::NAN,
        }
    }
}
