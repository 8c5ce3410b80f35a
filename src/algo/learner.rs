//! What the training loop knows of a learner: [`Learner`], the two ways it takes experience
//! ([`Collect`]), and what its config section answers ([`LearnerConfig`]).

use super::agent::{Agent, PolicyConfig};
use super::episode_step::EpisodeLearner;
use super::rollout_step::RolloutLearner;
use crate::check::Invalid;
use crate::checkpoint::{CheckpointError, Walk};
use crate::nn::Precision;

/// The pluggable update step of the one training loop. A learner owns its config section
/// (see [`crate::config`]), its metrics columns, its checkpoint state and its update.
pub(crate) trait Learner: Send {
    /// How the learner takes its experience: the one place where the loop's two ways of
    /// collecting part.
    fn collect(&mut self) -> Collect<'_>;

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

/// The two ways a learner takes experience from the pool.
pub(crate) enum Collect<'a> {
    /// A fixed `[T, N]` rollout of the stochastic policy, then [`RolloutLearner::update`].
    Rollouts(&'a mut dyn RolloutLearner),
    /// Whole episodes of test policies ([`crate::env::EnvPool::run_episodes`]), then
    /// [`EpisodeLearner::learn`]; see [`super::episode_step::step`].
    Episodes(&'a mut dyn EpisodeLearner),
}

/// What every learner's config section answers: the sizes the training loop needs, its
/// checks, and the learner it builds. Registered once in `config` (the `learners!` list).
pub(crate) trait LearnerConfig {
    /// Steps each env takes per update.
    fn steps_per_env(&self) -> usize;
    /// Env steps the run takes, for `[run] total_steps`: by default whole updates of
    /// `batch` steps (rounded up); a learner whose iterations vary in length stops at the
    /// first iteration that reaches `total_steps`.
    fn step_budget(&self, total_steps: u64, batch: usize) -> u64 {
        total_steps.div_ceil(batch as u64) * batch as u64
    }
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
    /// Env steps per update, `envs × steps_per_env` (checked not to overflow).
    pub(crate) batch: usize,
    /// `[run] shards`: the parts every sum of an update is split into.
    pub(crate) shards: usize,
    pub(crate) policy: &'a PolicyConfig,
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
    /// `[run] shards`: the parts every sum of an update is split into ([`crate::sum`]).
    pub(crate) shards: usize,
    pub(crate) max_episode_steps: usize,
    /// The env's reward per healthy step (a policy search may score without it).
    pub(crate) healthy_reward: f64,
}
