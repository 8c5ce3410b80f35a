//! Learning: the actor-critic, rollouts, GAE, and the learners that turn a rollout into an
//! update. The training loop knows only [`Learner`]; each algorithm is one variant.

pub mod agent;
pub mod gae;
pub mod nac;
pub mod ppo;
pub mod ppo_loss;
pub mod rollout;
pub mod value;

use crate::checkpoint::{CheckpointError, Walk};
use crate::config::{Algo, Plan};
use crate::metrics::Columns;
use agent::Agent;
use nac::Nac;
use ppo::Ppo;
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

/// The learner the plan asks for, for an agent with `n_params` parameters.
pub(crate) fn learner(plan: &Plan, n_params: usize) -> Box<dyn Learner> {
    let cfg = &plan.config;
    match cfg.algo {
        Algo::Ppo => Box::new(
            Ppo::new(&cfg.ppo, n_params, cfg.run.seed, plan.threads).with_minibatch(plan.minibatch),
        ),
        Algo::Nac => Box::new(Nac::new(plan)),
    }
}

/// What PPO's update computes. Fields that it does not compute are NaN.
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
