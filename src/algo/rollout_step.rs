//! The step of a learner of fixed rollouts (PPO, NAC): collect a `[T, N]` rollout of the
//! stochastic policy, gather the ranks' shares of it, move the observation normaliser, scale
//! the rewards, and update — timing each part for the metrics.

use std::time::Instant;

use super::agent::Agent;
use super::rollout::{Collector, Rollout};
use super::update::{Iteration, Update};
use crate::env::normalize::{ObsNormalizer, RewardScaler};
use crate::env::{EnvError, EnvPool};
use crate::sum::{Exchange, Split, Timed};

/// A learner of fixed rollouts (PPO, NAC).
pub(crate) trait RolloutLearner {
    /// One update from a rollout. `rewards` `[T·N]` are the (possibly scaled) rewards to learn
    /// from; `progress` is the fraction of the run's updates already done. `ranks`: the
    /// processes that share the run (one alone without MPI), with which a learner may share
    /// the parts of its sums (`[run] shards`, [`crate::sum`]).
    fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        ranks: &dyn Exchange,
    ) -> Update;
}

/// What a rollout step moves besides the learner: the agent and the statistics and random
/// streams that travel with it (all saved in a checkpoint).
pub(crate) struct Learning<'a> {
    pub(crate) agent: &'a mut Agent,
    pub(crate) obs_norm: &'a mut ObsNormalizer,
    pub(crate) reward_scaler: &'a mut RewardScaler,
    pub(crate) collector: &'a mut Collector,
}

/// How the run's rollouts are taken and prepared.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RolloutPlan {
    /// Steps each env takes per rollout.
    pub(crate) steps_per_env: usize,
    /// `[policy] normalize_obs`: the normaliser moves with every rollout.
    pub(crate) normalize_obs: bool,
    /// Rewards are divided by the running std of the discounted return.
    pub(crate) normalize_reward: bool,
    /// `[run] shards`: the parts the normaliser's and scaler's sums are cut into.
    pub(crate) shards: usize,
}

/// The buffers a run's rollout steps reuse, so that no step allocates them again.
#[derive(Default)]
pub(crate) struct RolloutStep {
    rollout: Rollout,
    scaled: Vec<f64>,
    dones: Vec<bool>,
}

impl RolloutStep {
    /// One collect-and-update step of `learner`, `progress` of the way through the run: this
    /// rank collects its share of the envs on `pool`, the ranks gather the whole rollout, and
    /// every rank updates alike. Communication is timed apart from simulation and learning.
    pub(crate) fn run(
        &mut self,
        learner: &mut dyn RolloutLearner,
        x: Learning<'_>,
        pool: &mut EnvPool<'_>,
        ranks: &dyn Exchange,
        plan: &RolloutPlan,
        progress: f64,
    ) -> Result<Iteration, EnvError> {
        let rollout = &mut self.rollout;
        let t0 = Instant::now();
        x.collector
            .collect(pool, x.agent, x.obs_norm, plan.steps_per_env, rollout)?;
        pool.rest()?;
        let sim_seconds = t0.elapsed().as_secs_f64();

        let t_comm = Instant::now();
        rollout.gather(pool.share(), ranks);
        let comm_seconds = t_comm.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let timed = Timed::new(ranks);
        let split = Split::over(&timed, plan.shards);
        if plan.normalize_obs {
            x.obs_norm.update_in_parts(&rollout.raw_obs, split);
        }
        let len = rollout.len();
        self.scaled.resize(len, 0.0);
        if plan.normalize_reward {
            self.dones.clear();
            self.dones
                .extend((0..len).map(|k| rollout.terminated[k] || rollout.truncated[k]));
            x.reward_scaler.process_in_parts(
                &rollout.rewards,
                &self.dones,
                &mut self.scaled,
                split,
            );
        } else {
            self.scaled.copy_from_slice(&rollout.rewards);
        }
        // GAE is inside the update: each learner estimates advantages its own way.
        let update = learner.update(x.agent, rollout, &self.scaled, progress, &timed);
        // The trades of shared sums count as communication, not learning.
        let sums = timed.seconds();
        Ok(Iteration {
            update,
            episodes: std::mem::take(&mut rollout.episodes),
            steps: len as u64,
            diverged: rollout.diverged as u64,
            sim_seconds,
            comm_seconds: comm_seconds + sums,
            learn_seconds: t1.elapsed().as_secs_f64() - sums,
        })
    }
}
