//! The PPO update (Schulman et al. 2017, "Proximal Policy Optimization Algorithms", eq. 7 and 9)
//! with the MuJoCo details of Huang et al. 2022: per-minibatch advantage normalisation, clipped
//! value loss, global gradient-norm clipping, Adam with eps 1e-5 and a linearly annealed rate.
//!
//! [`Ppo::update`] runs the epochs, the minibatch order and the early stop ([`run_epochs`]), and
//! takes each minibatch step by one of three [`Steps`]:
//!
//! - [`separate`]: the policy and value networks are separate, so their gradients and Adam
//!   steps are independent but for the global gradient norm. With two or more threads the value
//!   network lives on a second lane for the whole update; with one the same jobs run in place.
//!   Either way the same bits.
//! - [`rank`]: the same two networks when MPI ranks share each minibatch's parts.
//! - [`shared`]: the shared network (`[policy] shared`), one gradient of the combined loss
//!   through its trunk, on one thread.
//!
//! Every strategy ends its step with the one optimiser step of [`optim`]: the global norm of
//! the gradient (the policy's squares, then the value's), the clip, and Adam.
//!
//! `[run] shards`: each minibatch's gradient is the tree sum of that many parts of it
//! ([`crate::sum`]), each part's losses divided by the whole minibatch's size and the
//! entropy bonus in part 0 only. One part is the plain gradient.
//!
//! The files: [`config`] (the knobs), [`loss`] (the loss pieces), [`policy`] (the policy's
//! loss and side), [`steps`] (what the strategies share), [`optim`], and one file per strategy.

pub(crate) mod config;
pub(crate) mod loss;
mod optim;
mod policy;
mod rank;
mod separate;
mod shared;
mod steps;

use std::sync::Arc;

use crate::algo::advantage::explained_variance;
use crate::algo::agent::Agent;
use crate::algo::gae::{gae, Transitions};
use crate::algo::rollout::Rollout;
use crate::algo::{Collect, Learner, LearnerConfig, LearnerContext, RolloutLearner, Setup, Update};
use crate::check::{count, divides, non_negative, positive, shards_fit, unit, Invalid};
use crate::checkpoint::{CheckpointError, Walk};
use crate::metrics::{learner_columns, Columns};
use crate::nn::{self, AdamState, Precision};
use crate::parallel::with_lane;
use crate::rng::{Rng, Stream};
use crate::sum::{Exchange, Split};

use config::PpoConfig;
use optim::Optimiser;
use policy::sides;
use rank::RankSteps;
use separate::{SeparateSteps, ValueLane};
use shared::SharedSteps;
pub(crate) use steps::Batch;
use steps::{Figures, Steps};

/// The value lane lets go of an epoch's order with its last minibatch, before that answer.
const LANE_HOLDS_ORDER: &str = "the value lane still holds the last epoch's order";

/// PPO's state between updates: the optimiser and the minibatch shuffle stream.
pub(crate) struct Ppo {
    pub cfg: PpoConfig,
    pub adam: AdamState,
    pub shuffle: Rng,
    threads: usize,
    /// Samples per minibatch.
    minibatch: usize,
    /// `[run] shards`: the parts each minibatch's gradient is added up from.
    shards: usize,
    /// The sample order of the current epoch, shared with the value network's lane.
    order: Arc<Vec<usize>>,
    adv: Vec<f64>,
    ret: Vec<f64>,
}

impl Ppo {
    /// `threads` only decides whether the value network trains on a second thread; results do
    /// not depend on it.
    pub(crate) fn new(cfg: &PpoConfig, n_params: usize, seed: u64, threads: usize) -> Ppo {
        Ppo {
            cfg: cfg.clone(),
            adam: AdamState::new(n_params),
            shuffle: Rng::new(seed, Stream::Shuffle, 0),
            threads: threads.max(1),
            minibatch: 1,
            shards: 1,
            order: Arc::default(),
            adv: Vec::new(),
            ret: Vec::new(),
        }
    }

    /// The same learner with `minibatch` samples per minibatch.
    pub(crate) fn with_minibatch(self, minibatch: usize) -> Ppo {
        Ppo { minibatch, ..self }
    }

    /// The same learner adding each minibatch's gradient from `shards` parts.
    pub(crate) fn with_shards(self, shards: usize) -> Ppo {
        Ppo {
            shards: shards.max(1),
            ..self
        }
    }

    /// GAE on `rewards`, then [`Ppo::update`] at the annealed learning rate.
    pub(crate) fn learn(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        minibatch: usize,
        ranks: &dyn Exchange,
    ) -> PpoStats {
        let (mut adv, mut ret) = (std::mem::take(&mut self.adv), std::mem::take(&mut self.ret));
        adv.resize(r.len(), 0.0);
        ret.resize(r.len(), 0.0);
        let steps = Transitions {
            rewards,
            values: &r.values,
            next_values: &r.next_values,
            terminated: &r.terminated,
            truncated: &r.truncated,
            envs: r.envs,
        };
        gae(
            &steps,
            self.cfg.gamma,
            self.cfg.gae_lambda,
            &mut adv,
            &mut ret,
        );
        let frac = if self.cfg.anneal_lr {
            1.0 - progress
        } else {
            1.0
        };
        let split = Split::over(ranks, self.shards);
        let batch = Batch {
            rollout: r,
            adv: &adv,
            ret: &ret,
        };
        let stats = self.update(agent, batch, self.cfg.lr * frac, minibatch, split);
        (self.adv, self.ret) = (adv, ret);
        stats
    }

    /// Adam's moments and step count, and the shuffle stream (`rng.shuffle`).
    pub(crate) fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        w.adam(&agent.layout, 0, &mut self.adam)?;
        w.rng("rng.shuffle", &mut self.shuffle)
    }

    /// One update: `epochs` passes of shuffled minibatches of `minibatch` samples over `batch`
    /// (the rollout with its GAE advantages and λ-returns), at learning rate `lr`. Each
    /// minibatch's gradient is added up from `split`'s parts, shared with the other ranks when
    /// it says so.
    pub(crate) fn update(
        &mut self,
        agent: &mut Agent,
        batch: Batch<'_>,
        lr: f64,
        minibatch: usize,
        split: Split<'_>,
    ) -> PpoStats {
        let c = self.cfg.clone();
        let optim = Optimiser::of_ppo(&c, lr);
        let (r, ret) = (batch.rollout, batch.ret);
        let mut t = self.adam.t;
        let order = Arc::get_mut(&mut self.order).expect(LANE_HOLDS_ORDER);
        order.clear();
        order.extend(0..r.len());
        let (shuffle, order) = (&mut self.shuffle, &mut self.order);
        let shards = split.shards();
        let (sums, epochs) = if agent.trunk.is_some() {
            let mut steps = SharedSteps::new(agent, &mut self.adam, &c, optim, batch, split);
            run_epochs(&c, shuffle, order, minibatch, &mut t, &mut steps)
        } else if split.shared() {
            // The ranks trade both networks' parts in one exchange per minibatch, from this
            // thread (the only one that talks to the other ranks).
            let (policy, value) = sides(agent, &mut self.adam);
            let mut steps = RankSteps::new(policy, value, &c, optim, batch, split);
            run_epochs(&c, shuffle, order, minibatch, &mut t, &mut steps)
        } else {
            let (policy, value) = sides(agent, &mut self.adam);
            let value = ValueLane::new(value, &c, optim, batch, minibatch, shards);
            with_lane(self.threads >= 2, value, |value| {
                let mut steps = SeparateSteps::new(policy, value, &c, optim, batch, shards);
                run_epochs(&c, shuffle, order, minibatch, &mut t, &mut steps)
            })
        };
        self.adam.t = t;
        nn::clear_upper_simd_state();
        let mut stats = sums.mean();
        stats.explained_variance = explained_variance(&r.values, ret);
        stats.epochs = epochs as f64;
        stats.lr = lr;
        stats.log_std_mean = agent.log_std().iter().sum::<f64>() / agent.act_dim() as f64;
        stats
    }
}

/// The epochs of one update: each shuffles `order` (the samples `0..len`), walks it in
/// minibatches of `minibatch` through `steps` with Adam steps numbered on from `*t` (`*t` is
/// advanced), and the update stops early once an epoch's mean approx-KL passes `target_kl`.
/// Returns the figures' sums and the epochs run.
fn run_epochs(
    c: &PpoConfig,
    shuffle: &mut Rng,
    order: &mut Arc<Vec<usize>>,
    minibatch: usize,
    t: &mut u64,
    steps: &mut impl Steps,
) -> (Sums, usize) {
    let (mut sums, mut epochs) = (Sums::default(), 0);
    for _ in 0..c.epochs {
        epochs += 1;
        shuffle.shuffle(Arc::get_mut(order).expect(LANE_HOLDS_ORDER));
        steps.epoch(order);
        let (mut epoch_kl, mut batches) = (0.0, 0.0);
        for idx in order.chunks_exact(minibatch) {
            *t += 1;
            let f = steps.step(idx, *t);
            sums.add(f);
            epoch_kl += f.approx_kl;
            batches += 1.0;
        }
        if c.target_kl > 0.0 && epoch_kl / batches > c.target_kl {
            break;
        }
    }
    (sums, epochs)
}

/// The update's running sums of [`Figures`].
#[derive(Default)]
struct Sums {
    n: f64,
    total: Figures,
}

impl Sums {
    fn add(&mut self, f: Figures) {
        self.n += 1.0;
        let t = &mut self.total;
        t.policy_loss += f.policy_loss;
        t.value_loss += f.value_loss;
        t.entropy += f.entropy;
        t.approx_kl += f.approx_kl;
        t.clip_frac += f.clip_frac;
        t.grad_norm += f.grad_norm;
    }

    /// The means, in PPO's columns (the others NaN until the update fills them).
    fn mean(&self) -> PpoStats {
        let (n, t) = (self.n.max(1.0), &self.total);
        PpoStats {
            policy_loss: t.policy_loss / n,
            value_loss: t.value_loss / n,
            entropy: t.entropy / n,
            approx_kl: t.approx_kl / n,
            clip_frac: t.clip_frac / n,
            grad_norm: t.grad_norm / n,
            ..PpoStats::default()
        }
    }
}

learner_columns! {
    /// PPO's columns of `metrics.csv`: means over the update's minibatches unless noted.
    pub(crate) struct PpoStats {
        /// The clipped surrogate loss (eq. 7, negated: lower is better).
        policy_loss,
        /// The value loss (clipped when `clip_value`), before `vf_coef`.
        value_loss,
        /// The Gaussian policy's entropy after each minibatch step.
        entropy,
        /// The k3 estimate of KL(acting policy ‖ updated policy).
        approx_kl,
        /// The fraction of samples whose probability ratio left [1 − ε, 1 + ε].
        clip_frac,
        /// Of the value predictions for the λ-returns, over the batch, before the update.
        explained_variance,
        /// The global gradient norm (policy and value) before clipping.
        grad_norm,
        /// The learning rate of this update (annealed).
        lr,
        /// The mean log standard deviation after the update.
        log_std_mean,
        /// Epochs run (fewer than `epochs` when `target_kl` stopped the update early).
        epochs,
    }
}

impl RolloutLearner for Ppo {
    fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        ranks: &dyn Exchange,
    ) -> Update {
        Update::of(&self.learn(agent, r, rewards, progress, self.minibatch, ranks))
    }
}

impl Learner for Ppo {
    fn collect(&mut self) -> Collect<'_> {
        Collect::Rollouts(self)
    }

    fn columns(&self) -> &'static [&'static str] {
        PpoStats::NAMES
    }

    fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        Ppo::walk(self, w, agent)
    }
}

/// `[ppo]`'s side of the training loop: its sizes, the checks of its keys, and the learner.
impl LearnerConfig for PpoConfig {
    fn steps_per_env(&self) -> usize {
        self.steps_per_env
    }
    fn gamma(&self) -> f64 {
        self.gamma
    }
    fn normalize_reward(&self) -> bool {
        self.normalize_reward
    }
    /// f32, what PyTorch (so SB3 and CleanRL) trains in: the update runs 1.5× faster.
    fn default_precision(&self) -> Precision {
        Precision::F32
    }
    fn check(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        positive("ppo.lr", self.lr)?;
        positive("ppo.adam_eps", self.adam_eps)?;
        positive("ppo.clip", self.clip)?;
        unit("ppo.gamma", self.gamma)?;
        unit("ppo.gae_lambda", self.gae_lambda)?;
        for (key, v) in [
            ("ppo.ent_coef", self.ent_coef),
            ("ppo.vf_coef", self.vf_coef),
            ("ppo.max_grad_norm", self.max_grad_norm),
            ("ppo.target_kl", self.target_kl),
        ] {
            non_negative(key, v)?;
        }
        count("ppo.steps_per_env", self.steps_per_env as u64, 1_000_000)?;
        count("ppo.epochs", self.epochs as u64, 1_000)?;
        divides(
            "ppo.minibatches",
            self.minibatches,
            cx.batch,
            &format!(
                "run.envs {} × ppo.steps_per_env {}",
                cx.envs, self.steps_per_env
            ),
        )?;
        let minibatch = cx.batch / self.minibatches;
        shards_fit(cx.shards, minibatch, "a minibatch", "ppo.minibatches")
    }
    fn build(&self, setup: &Setup, n_params: usize) -> Box<dyn Learner> {
        let minibatch = setup.batch / self.minibatches;
        Box::new(
            Ppo::new(self, n_params, setup.seed, setup.threads)
                .with_minibatch(minibatch)
                .with_shards(setup.shards),
        )
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::config::PolicyConfig;
    use crate::nn::Precision;

    /// Timing, not a test: `cargo test --release -- --ignored --nocapture ppo_update_time`.
    /// Prints the median and best of 30 default-sized PPO updates (2048 samples, 10 epochs of
    /// 32 minibatches, 17-64-64-6 networks) on a synthetic batch, for one and two threads and
    /// both precisions.
    #[test]
    #[ignore]
    fn ppo_update_time() {
        let (t, n, od, ad) = (256, 8, 17, 6);
        let mut rng = Rng::new(7, Stream::Init, 1);
        let len = t * n;
        let mut normals = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f64>>();
        let r = Rollout {
            steps: t,
            envs: n,
            obs: normals(len * od),
            actions: normals(len * ad),
            logp: normals(len).iter().map(|v| -8.0 + 0.1 * v).collect(),
            values: normals(len),
            ..Rollout::default()
        };
        let (adv, ret) = (normals(len), normals(len));
        for precision in [Precision::F32, Precision::F64] {
            for threads in [1, 2] {
                let cfg = PolicyConfig {
                    precision: Some(precision),
                    ..PolicyConfig::default()
                };
                let mut agent = Agent::new(&cfg, precision, od, ad, 0);
                let mut ppo = Ppo::new(&PpoConfig::default(), agent.params.len(), 1, threads);
                let mut times: Vec<f64> = (0..30)
                    .map(|_| {
                        let start = std::time::Instant::now();
                        let batch = Batch {
                            rollout: &r,
                            adv: &adv,
                            ret: &ret,
                        };
                        ppo.update(&mut agent, batch, 3e-4, 64, Split::here(1));
                        start.elapsed().as_secs_f64()
                    })
                    .collect();
                times.sort_by(f64::total_cmp);
                println!(
                    "{precision:?}, {threads} thread(s): median {:.1} ms, best {:.1} ms",
                    times[15] * 1e3,
                    times[0] * 1e3
                );
            }
        }
    }
}
