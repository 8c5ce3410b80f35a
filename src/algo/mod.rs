//! Learning: the actor-critic, rollouts, GAE, and the learners that turn experience into an
//! update. The training loop knows only [`Learner`]; each algorithm is one variant, and each
//! way of collecting is one step function beside the trait it drives
//! ([`rollout_step::RolloutStep`], [`episode_step::step`]).

pub(crate) mod advantage;
pub(crate) mod agent;
pub(crate) mod episode_step;
pub(crate) mod evaluation;
pub(crate) mod fd;
pub(crate) mod gae;
pub(crate) mod gait;
mod learner;
pub(crate) mod minibatch;
pub(crate) mod nac;
pub(crate) mod ppo;
pub(crate) mod rollout;
pub(crate) mod rollout_step;
mod update;
pub(crate) mod value;

pub(crate) use episode_step::{EpisodeLearner, TestPolicies};
pub(crate) use learner::{Collect, Learner, LearnerConfig, LearnerContext, Setup};
pub(crate) use nac::NacConfig;
pub(crate) use ppo::config::PpoConfig;
pub(crate) use rollout_step::RolloutLearner;
pub(crate) use update::{Iteration, Update};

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
        let solo = crate::sum::Alone;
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
            Collect::Episodes(e) => {
                super::episode_step::step(e, agent, norm, normalize, pool, &crate::sum::Alone, 0)
                    .unwrap()
            }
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
