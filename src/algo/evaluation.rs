//! Evaluation during training (`[run] eval_every`, as SB3's `EvalCallback`): deterministic
//! episodes of the policy as an update left it, on envs of their own.
//!
//! Nothing of the run's state is read but the agent and the observation normaliser, and both
//! are copied: the episodes run on a fresh pool built for each evaluation, seeded by
//! [`seed`] from `run.seed` alone, acting with the policy's mean action under the normaliser
//! as it stands ([`TestController`], the policy search's own). So training gives the same bits
//! with evaluation on or off, every evaluation of a run starts its episodes from the same
//! states (policies are compared on equal terms), and nothing about evaluation is checkpointed
//! for a resume to be exact but the best return so far.
//!
//! Determinism: episode `e` runs on eval env `e mod M` (M = [`crate::config::RunConfig::eval_envs`]),
//! each action from its own observation alone; MPI ranks split the M envs as they split the
//! run's, and every rank gathers all the scores in episode order ([`gather_scores`]), so every
//! rank holds the same bits for any thread or rank count, and all take the same decisions.

use std::sync::Arc;

use super::agent::Agent;
use super::episode_step::TestController;
use crate::env::normalize::ObsNormalizer;
use crate::env::{gather_scores, EnvError, EnvPool, EnvSpec, EpisodePlan, Share};
use crate::metrics::Evaluation;
use crate::mujoco::Model;
use crate::rng::{Rng, Stream};
use crate::sum::Exchange;

/// What an evaluation runs: `episodes` episodes on `envs` envs of `spec` on `model`, stepped by
/// up to `threads` threads, for the run seeded `run_seed`.
pub(crate) struct EvalPlan<'a> {
    pub(crate) model: &'a Model,
    pub(crate) spec: &'a EnvSpec,
    pub(crate) run_seed: u64,
    pub(crate) episodes: usize,
    pub(crate) envs: usize,
    pub(crate) threads: usize,
}

/// The seed of the evaluation envs of a run seeded `run_seed`: its own stream, so their reset
/// noise is none of the run's envs' (streams `(run_seed, Env, i)`).
pub(crate) fn seed(run_seed: u64) -> u64 {
    Rng::new(run_seed, Stream::TrainingEval, 0).next_u64()
}

/// Runs `how`'s episodes of `agent`'s mean action under `norm` (this rank's share of the envs)
/// and gathers every rank's: the same [`Evaluation`] on every rank.
pub(crate) fn evaluate(
    agent: &Agent,
    norm: &ObsNormalizer,
    how: &EvalPlan<'_>,
    ranks: &dyn Exchange,
) -> Result<Evaluation, EnvError> {
    let share = Share::of(ranks.rank(), ranks.size(), how.envs);
    let plan = EpisodePlan {
        policies: 1,
        per_policy: how.episodes,
        horizon: how.spec.max_episode_steps,
        obs_moments: false,
    };
    // A rank with no eval env (more ranks than envs) runs nothing but still gathers.
    let mine = if share.len == 0 {
        Vec::new()
    } else {
        std::thread::scope(|scope| {
            let seed = seed(how.run_seed);
            let mut pool = EnvPool::of_share(scope, how.model, how.spec, share, how.threads, seed)?;
            let controller = TestController::new(agent, norm, vec![agent.params.clone()]);
            pool.run_episodes_of_share(Arc::new(controller), plan)
        })?
    };
    let scores = gather_scores(ranks, mine, how.episodes);
    let n = scores.len() as f64;
    let mean = scores.iter().map(|s| s.ret).sum::<f64>() / n;
    let var = scores.iter().map(|s| (s.ret - mean).powi(2)).sum::<f64>() / n;
    Ok(Evaluation {
        return_mean: mean,
        return_std: var.sqrt(),
        length_mean: scores.iter().map(|s| s.length as f64).sum::<f64>() / n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Precision;
    use crate::test_util::builtin_model;

    /// One evaluation is the same bits on one thread or three; its episodes start from
    /// different states (so their returns differ), the same ones every time.
    #[test]
    fn an_evaluation_is_the_same_on_any_threads() {
        let model = builtin_model();
        let spec = EnvSpec::default();
        let policy = crate::algo::agent::PolicyConfig::default();
        let agent = Agent::new(&policy, Precision::F64, 17, 6, 4);
        let norm = ObsNormalizer::new(17);
        let run = |threads| {
            let how = EvalPlan {
                model: &model,
                spec: &spec,
                run_seed: 4,
                episodes: 5,
                envs: 3,
                threads,
            };
            evaluate(&agent, &norm, &how, &crate::sum::Alone).unwrap()
        };
        let one = run(1);
        assert!(one.return_std > 0.0 && one.length_mean >= 1.0, "{one:?}");
        assert_eq!(one, run(3));
        assert_eq!(one, run(1));
        assert_ne!(seed(4), 4);
    }
}
