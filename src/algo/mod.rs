//! Learning: the actor-critic, rollouts, GAE, and the learners that turn a rollout into an
//! update. The training loop knows only [`Learner`]; each algorithm is one variant.

pub mod advantage;
pub mod agent;
pub mod gae;
pub mod minibatch;
pub mod nac;
pub mod ppo;
pub mod ppo_loss;
pub mod rollout;
pub mod value;

use crate::checkpoint::{CheckpointError, TensorBag};
use crate::config::{Algo, Plan};
use agent::Agent;
use nac::Nac;
use ppo::Ppo;
use rollout::Rollout;

/// The pluggable update step of the one training loop.
pub enum Learner {
    Ppo(Box<Ppo>),
    Nac(Box<Nac>),
}

impl Learner {
    /// The learner the plan asks for, for an agent with `n_params` parameters.
    pub fn new(plan: &Plan, n_params: usize) -> Learner {
        let cfg = &plan.config;
        match cfg.algo {
            Algo::Ppo => Learner::Ppo(Box::new(Ppo::new(
                &cfg.ppo,
                n_params,
                cfg.run.seed,
                plan.threads,
            ))),
            Algo::Nac => Learner::Nac(Box::new(Nac::new(plan))),
        }
    }

    /// The name written to checkpoints' `algo` metadata.
    pub fn name(&self) -> &'static str {
        match self {
            Learner::Ppo(_) => "ppo",
            Learner::Nac(_) => "nac",
        }
    }

    /// One update from a rollout. `rewards` `[T·N]` are the (possibly scaled) rewards to learn
    /// from; `progress` is the fraction of the run's updates already done.
    pub fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        plan: &Plan,
    ) -> UpdateStats {
        match self {
            Learner::Ppo(p) => p.learn(agent, r, rewards, progress, plan.minibatch),
            Learner::Nac(n) => n.learn(agent, r, rewards),
        }
    }

    /// Adds the learner's own state (optimiser, random streams) to a checkpoint.
    pub fn save(&self, bag: &mut TensorBag, agent: &Agent) {
        match self {
            Learner::Ppo(p) => p.save(bag, agent),
            Learner::Nac(n) => n.save(bag, agent),
        }
    }

    /// Restores what [`Learner::save`] wrote.
    pub fn restore(&mut self, bag: &TensorBag, agent: &Agent) -> Result<(), CheckpointError> {
        match self {
            Learner::Ppo(p) => p.restore(bag, agent),
            Learner::Nac(n) => n.restore(bag, agent),
        }
    }
}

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
