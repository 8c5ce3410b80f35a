//! Learning: the actor-critic, rollouts, GAE, and the learners that turn a rollout into an
//! update. The training loop knows only [`Learner`]; each algorithm is one variant.

pub(crate) mod advantage;
pub(crate) mod agent;
pub(crate) mod fd;
pub(crate) mod gae;
pub(crate) mod gait;
pub(crate) mod minibatch;
pub(crate) mod nac;
pub(crate) mod ppo;
pub(crate) mod ppo_config;
pub(crate) mod ppo_loss;
pub(crate) mod ppo_shared;
pub(crate) mod rollout;
pub(crate) mod value;

use crate::check::Invalid;
use crate::checkpoint::{CheckpointError, Walk};
use crate::env::{EpisodePlan, EpisodeScore};
use crate::metrics::Columns;
use crate::nn::Precision;
use agent::Agent;
pub(crate) use nac::NacConfig;
pub(crate) use ppo_config::PpoConfig;
use rollout::Rollout;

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
    /// [`EpisodeLearner::learn`]; see [`fd::iterate`].
    Episodes(&'a mut dyn EpisodeLearner),
}

/// A learner of fixed rollouts (PPO, NAC).
pub(crate) trait RolloutLearner {
    /// One update from a rollout. `rewards` `[T·N]` are the (possibly scaled) rewards to learn
    /// from; `progress` is the fraction of the run's updates already done.
    /// `team`: the ranks that share the run (one process alone without MPI); a learner may
    /// share the parts of its sums with them (`[run] shards`, `team::tree`).
    fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        team: &crate::team::Team,
    ) -> Update;
}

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

/// What one collect-and-update step did, for the loop's report (either kind of learner).
pub(crate) struct Iteration {
    pub update: Update,
    /// The episodes that ended, in order: (return, length).
    pub episodes: Vec<(f64, usize)>,
    pub steps: u64,
    pub diverged: u64,
    pub sim_seconds: f64,
    /// Seconds spent exchanging the collected data between ranks (0 for one process).
    pub comm_seconds: f64,
    pub learn_seconds: f64,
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
    /// `[run] shards`: the parts every sum of an update is split into (`team::tree`).
    pub(crate) shards: usize,
    pub(crate) max_episode_steps: usize,
    /// The env's reward per healthy step (a policy search may score without it).
    pub(crate) healthy_reward: f64,
}

#[cfg(test)]
mod tests {
    use super::agent::Agent;
    use super::rollout::{Collector, Rollout};
    use super::{Collect, Learner, RolloutLearner};
    use crate::checkpoint::{TensorBag, Walk};
    use crate::config::{prepare, Plan, RunHome, Source};
    use crate::env::normalize::ObsNormalizer;
    use crate::env::EnvPool;

    /// A plan of `text` and a real two-rollout batch from its env, policy and normaliser.
    fn setup(text: &str) -> (Plan, Agent, Vec<Rollout>) {
        let source = Source::text(text, "t.toml");
        let (plan, model) = prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap();
        let n = plan.config.run.envs;
        let agent = Agent::new(&plan.config.policy, plan.precision, 17, 6, 3);
        let rollouts = std::thread::scope(|s| {
            let mut pool = EnvPool::new(s, &model, &plan.env, n, 1, 3).unwrap();
            let mut collector = Collector::new(3, n);
            let norm = ObsNormalizer::new(17);
            (0..2)
                .map(|_| {
                    let mut r = Rollout::default();
                    collector
                        .collect(&mut pool, &agent, &norm, plan.steps_per_env, &mut r)
                        .unwrap();
                    r
                })
                .collect()
        });
        (plan, agent, rollouts)
    }

    /// The rollout side of a learner that has one.
    fn rollouts_of(l: &mut dyn Learner) -> &mut dyn RolloutLearner {
        match l.collect() {
            Collect::Rollouts(r) => r,
            Collect::Episodes(_) => panic!("this learner collects episodes"),
        }
    }

    /// A learner's checkpoint state walks both ways: after an update, saved, loaded into a
    /// fresh learner and saved again, it is the same bag; and the loaded learner's next update
    /// is the original's, bit for bit.
    fn round_trip(text: &str) {
        let (plan, mut agent, rollouts) = setup(text);
        let solo = crate::team::Team::solo();
        let n_params = agent.params.len();
        let mut a = plan.learner(n_params);
        rollouts_of(&mut *a).update(&mut agent, &rollouts[0], &rollouts[0].rewards, 0.0, &solo);
        let mut saved = TensorBag::new();
        a.walk(&mut Walk::saving(&mut saved), &agent).unwrap();
        let mut b = plan.learner(n_params);
        b.walk(&mut Walk::loading(&saved), &agent).unwrap();
        let mut again = TensorBag::new();
        b.walk(&mut Walk::saving(&mut again), &agent).unwrap();
        assert_eq!(saved, again, "the bag saved after loading differs");
        let (mut agent_a, mut agent_b) = (agent.clone(), agent);
        let r = &rollouts[1];
        let ua = rollouts_of(&mut *a).update(&mut agent_a, r, &r.rewards, 0.5, &solo);
        let ub = rollouts_of(&mut *b).update(&mut agent_b, r, &r.rewards, 0.5, &solo);
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&ua.metrics), bits(&ub.metrics));
        assert_eq!(bits(&agent_a.params), bits(&agent_b.params));
    }

    const RUN: &str = "[run]\nenvs = 2\n[policy]\nhidden = [16]\nvalue_hidden = [16]\n";

    #[test]
    fn ppo_state_round_trips() {
        round_trip(&format!(
            "algo = \"ppo\"\n{RUN}[ppo]\nsteps_per_env = 64\nepochs = 2\nminibatches = 4\n"
        ));
    }

    /// The shared network (trunk, two heads) under the combined loss: its Adam state over the
    /// whole vector walks both ways and the next update is the same.
    #[test]
    fn ppo_shared_state_round_trips() {
        round_trip(
            "algo = \"ppo\"\n[run]\nenvs = 2\n[policy]\nhidden = [16, 8]\nshared = true\n\
             [ppo]\nsteps_per_env = 64\nepochs = 2\nminibatches = 4\n",
        );
    }

    #[test]
    fn nac_cg_state_round_trips() {
        round_trip(&format!(
            "algo = \"nac\"\n{RUN}[nac]\nsteps_per_env = 128\n[nac.cg]\nvalue_minibatches = 4\n"
        ));
    }

    /// Forgetting β > 0 keeps LSTD-Q's statistics and traces across updates.
    #[test]
    fn nac_lstd_state_round_trips() {
        round_trip(&format!(
            "algo = \"nac\"\n{RUN}[nac]\nvariant = \"lstd\"\nsteps_per_env = 128\n\
             [nac.lstdq]\nforget = 0.5\n[nac.basis]\nrff_features = 16\n"
        ));
    }

    /// eNAC carries its finished and open episodes across updates.
    #[test]
    fn nac_episodic_state_round_trips() {
        round_trip(
            "algo = \"nac\"\n[run]\nenvs = 2\n[policy]\nkind = \"linear\"\n[nac]\n\
             variant = \"episodic\"\nsteps_per_env = 128\n[nac.episodic]\nepisodes = 120\n",
        );
    }

    /// One iteration of a policy search learner.
    fn search(
        l: &mut dyn Learner,
        agent: &mut Agent,
        norm: &mut ObsNormalizer,
        normalize: bool,
        pool: &mut EnvPool<'_>,
    ) -> super::Iteration {
        match l.collect() {
            Collect::Episodes(e) => super::fd::iterate(
                e,
                agent,
                norm,
                normalize,
                pool,
                &crate::team::Team::solo(),
                0,
            )
            .unwrap(),
            Collect::Rollouts(_) => panic!("fd collects episodes"),
        }
    }

    /// The policy search's state walks both ways: after an iteration, saved and loaded into a
    /// fresh learner (the pool's envs copied across, one thread instead of two), the next
    /// iteration is the same bits.
    fn fd_round_trip(text: &str) {
        let source = Source::text(text, "t.toml");
        let (plan, model) = prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap();
        let (n, seed) = (plan.config.run.envs, plan.config.run.seed);
        let normalize = plan.config.policy.normalize_obs;
        let mut agent = Agent::new(&plan.config.policy, plan.precision, 17, 6, seed);
        std::thread::scope(|s| {
            let mut pool_a = EnvPool::new(s, &model, &plan.env, n, 2, seed).unwrap();
            let mut a = plan.learner(agent.params.len());
            let mut norm = ObsNormalizer::new(17);
            let first = search(&mut *a, &mut agent, &mut norm, normalize, &mut pool_a);
            assert!(first.update.metrics.iter().all(|x| x.is_finite()));
            let mut saved = TensorBag::new();
            a.walk(&mut Walk::saving(&mut saved), &agent).unwrap();
            let mut b = plan.learner(agent.params.len());
            b.walk(&mut Walk::loading(&saved), &agent).unwrap();
            let mut again = TensorBag::new();
            b.walk(&mut Walk::saving(&mut again), &agent).unwrap();
            assert_eq!(saved, again, "the bag saved after loading differs");
            let mut pool_b = EnvPool::new(s, &model, &plan.env, n, 1, seed + 1).unwrap();
            pool_b.restore(&pool_a.states().unwrap()).unwrap();
            let (mut agent_b, mut norm_b) = (agent.clone(), norm.clone());
            let ua = search(&mut *a, &mut agent, &mut norm, normalize, &mut pool_a);
            let ub = search(&mut *b, &mut agent_b, &mut norm_b, normalize, &mut pool_b);
            let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&ua.update.metrics), bits(&ub.update.metrics));
            assert_eq!(bits(&agent.params), bits(&agent_b.params));
            assert_eq!(norm, norm_b);
            assert!(ua.update.metrics[2] > 0.0, "the step should move θ");
        });
    }

    /// ARS V2-t: the normaliser moves with the test episodes' states.
    #[test]
    fn fd_ars_state_round_trips() {
        fd_round_trip(
            "algo = \"fd\"\n[run]\nenvs = 3\n[policy]\nkind = \"linear\"\n[fd]\n\
             directions = 4\ntop_directions = 3\nhorizon = 80\n",
        );
    }

    #[test]
    fn fd_kohl_stone_gait_state_round_trips() {
        fd_round_trip(
            "algo = \"fd\"\n[run]\nenvs = 3\n[policy]\nkind = \"gait\"\nnormalize_obs = false\n\
             [fd]\nmethod = \"kohl-stone\"\ndirections = 5\nhorizon = 80\nstep_size = 0.05\nnoise = 0.05\n",
        );
    }
}
