//! The step of a learner that scores whole test policies (finite-difference policy search,
//! `docs/fd.md` §4): propose test policies, run each for whole episodes on the pool (one call,
//! results in a fixed order), gather the ranks' scores, and learn from them.

use std::sync::Arc;
use std::time::Instant;

use faer::MatRef;

use super::agent::{ActScratch, Agent};
use super::update::{Iteration, Update};
use crate::env::normalize::ObsNormalizer;
use crate::env::{gather_scores, Act, Controller, EnvError, EnvPool, EpisodePlan, EpisodeScore};
use crate::sum::Exchange;

/// A learner that scores whole test policies (finite-difference policy search).
pub(crate) trait EpisodeLearner {
    /// The next iteration's test policies, when the run has taken `env_steps` env steps:
    /// parameter vectors laid out as [`Agent::params`], and how to run them.
    fn propose(&mut self, agent: &Agent, env_steps: u64) -> TestPolicies;
    /// Moves the agent from its test policies' episodes, in [`crate::env::EpisodePlan`]'s
    /// order (episode `e` belongs to test policy `e / per_policy`).
    fn learn(&mut self, agent: &mut Agent, scores: &[EpisodeScore]) -> Update;
}

/// An iteration's test policies.
#[derive(Clone, Debug)]
pub(crate) struct TestPolicies {
    /// One full parameter vector per test policy.
    pub(crate) params: Vec<Vec<f64>>,
    pub(crate) plan: EpisodePlan,
}

/// One iteration of `learner` in a run that has taken `env_steps` env steps: propose test
/// policies, run them on `pool` with the frozen normaliser `norm`, merge their observations
/// into `norm` in episode order when `normalize` (ARS V2), and learn from the scores.
pub(crate) fn step(
    learner: &mut dyn EpisodeLearner,
    agent: &mut Agent,
    norm: &mut ObsNormalizer,
    normalize: bool,
    pool: &mut EnvPool<'_>,
    ranks: &dyn Exchange,
    env_steps: u64,
) -> Result<Iteration, EnvError> {
    let t0 = Instant::now();
    let mut tests = learner.propose(agent, env_steps);
    tests.plan.obs_moments = normalize && !norm.frozen;
    let episodes = tests.plan.episodes();
    let controller = TestController::new(agent, norm, tests.params);
    let mine = pool.run_episodes_of_share(Arc::new(controller), tests.plan)?;
    pool.rest()?;
    let t_comm = Instant::now();
    let scores = gather_scores(ranks, mine, episodes);
    let comm_seconds = t_comm.elapsed().as_secs_f64();
    for s in &scores {
        if let Some((mean, var)) = &s.obs_moments {
            norm.rms.update_from_moments(mean, var, s.length as f64);
        }
    }
    let sim_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let update = learner.learn(agent, &scores);
    Ok(Iteration {
        update,
        episodes: scores.iter().map(|s| (s.ret, s.length)).collect(),
        steps: scores.iter().map(|s| s.length as u64).sum(),
        diverged: scores.iter().filter(|s| s.diverged).count() as u64,
        sim_seconds: sim_seconds - comm_seconds,
        comm_seconds,
        learn_seconds: t1.elapsed().as_secs_f64(),
    })
}

/// The agent's architecture, the frozen observation normaliser and one parameter vector per
/// test policy. Each test policy acts with its mean action (no sampling: a policy search's
/// exploration is in parameter space).
pub(crate) struct TestController {
    agent: Agent,
    norm: ObsNormalizer,
    params: Vec<Vec<f64>>,
}

impl TestController {
    pub(crate) fn new(agent: &Agent, norm: &ObsNormalizer, params: Vec<Vec<f64>>) -> Self {
        TestController {
            agent: agent.clone(),
            norm: norm.clone(),
            params,
        }
    }
}

impl Controller for TestController {
    fn actor(&self) -> Box<Act<'_>> {
        let mut scratch = ActScratch::default();
        let mut x = vec![0.0; self.agent.obs_dim()];
        Box::new(move |policy, obs, step, action| {
            self.norm.normalize(obs, &mut x);
            let m = MatRef::from_column_major_slice(&x, x.len(), 1);
            self.agent
                .means(&self.params[policy], m, &[step], &mut scratch, action);
        })
    }
}
