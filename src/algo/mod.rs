//! Learning: the actor-critic, rollouts, GAE, and the learners that turn a rollout into an
//! update. The training loop knows only [`Learner`]; each algorithm is one variant.

pub(crate) mod advantage;
pub(crate) mod agent;
pub(crate) mod gae;
pub(crate) mod minibatch;
pub(crate) mod nac;
pub(crate) mod ppo;
pub(crate) mod ppo_config;
pub(crate) mod ppo_loss;
pub(crate) mod rollout;
pub(crate) mod value;

use crate::check::Invalid;
use crate::checkpoint::{CheckpointError, Walk};
use crate::metrics::Columns;
use crate::nn::Precision;
use agent::Agent;
pub(crate) use nac::NacConfig;
pub(crate) use ppo_config::PpoConfig;
use rollout::Rollout;

/// The pluggable update step of the one training loop. A learner owns its config section
/// (see [`crate::config`]), its metrics columns, its checkpoint state and its update.
pub(crate) trait Learner: Send {
    /// One update from a rollout. `rewards` `[T·N]` are the (possibly scaled) rewards to learn
    /// from; `progress` is the fraction of the run's updates already done.
    fn update(&mut self, agent: &mut Agent, r: &Rollout, rewards: &[f64], progress: f64) -> Update;

    /// The names of the `metrics.csv` columns that [`Update::metrics`] fills, in order.
    fn columns(&self) -> &'static [&'static str];

    /// The learner's own state (optimiser, random streams, statistics) in a checkpoint: saved
    /// or loaded by one walk over its fields.
    fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError>;

    /// A line for the end-of-run summary, if the learner has something to say.
    fn summary(&self) -> Option<String> {
        None
    }
}

/// What one update reports.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Update {
    /// One value per column of [`Learner::columns`].
    pub(crate) metrics: Vec<f64>,
    /// A failure the user should hear about (the update went on without it), or `None`.
    pub(crate) warning: Option<String>,
}

impl Update {
    /// The columns of `stats`, with no warning.
    pub(crate) fn of(stats: &impl Columns) -> Update {
        Update {
            metrics: stats.values(),
            warning: None,
        }
    }
}

/// What every learner's config section answers: the sizes the training loop needs, its
/// checks, and the learner it builds. Registered once in `config` (the `learners!` list).
pub(crate) trait LearnerConfig {
    /// Steps each env takes per update.
    fn steps_per_env(&self) -> usize;
    /// The discount, also used by the reward scaler.
    fn gamma(&self) -> f64;
    /// Whether rewards are scaled by the running std of the discounted return.
    fn normalize_reward(&self) -> bool;
    /// What the networks compute in when `[policy] precision` is left out.
    fn default_precision(&self) -> Precision;
    /// Checks every key of the section once, knowing the run's other sections and the model.
    fn check(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid>;
    /// The learner, for a run set up as `setup` and an agent of `n_params` parameters.
    fn build(&self, setup: &Setup, n_params: usize) -> Box<dyn Learner>;
}

/// What a learner's checks know beyond its own section.
pub(crate) struct LearnerContext<'a> {
    pub(crate) envs: usize,
    pub(crate) policy: &'a agent::PolicyConfig,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
}

/// What a learner is built for: the run's sizes and seed, from its plan.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Setup {
    pub(crate) seed: u64,
    /// Threads the learner may use besides the caller's (results never depend on it).
    pub(crate) threads: usize,
    pub(crate) envs: usize,
    /// Env steps per update.
    pub(crate) batch: usize,
    pub(crate) max_episode_steps: usize,
}

/// What PPO's update computes. Fields that it does not compute are NaN.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct UpdateStats {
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
