//! The PPO update (Schulman et al. 2017, "Proximal Policy Optimization Algorithms", eq. 7 and 9)
//! with the MuJoCo details of Huang et al. 2022: per-minibatch advantage normalisation, clipped
//! value loss, global gradient-norm clipping, Adam with eps 1e-5 and a linearly annealed rate.
//!
//! Two threads without changing a bit: the policy and value networks are separate, so their
//! gradients and Adam steps are independent but for the global gradient norm, which each side
//! adds in one order (policy + value). With two or more threads the value network lives on a
//! second lane ([`crate::parallel::with_lane`]) for the whole update: asked each epoch's order,
//! it answers with each minibatch's gradient and steps once told the policy's squared norm, so
//! the two sides meet once per minibatch. With one thread the same jobs run in place.
//!
//! The shared network (`[policy] shared`, [`shared`]) has one gradient of the
//! combined loss through its trunk, so it takes its steps on one thread. Either way the epochs,
//! the minibatch order and the early stop are [`run_epochs`]'s, and a minibatch step is a
//! [`Steps`].
//!
//! `[run] shards`: each minibatch's gradient is the tree sum of that many parts of it
//! ([`crate::sum`]), each part's losses divided by the whole minibatch's size and the
//! entropy bonus in part 0 only. One part is the plain gradient. When MPI ranks share the
//! parts, [`RankSteps`] takes both networks' parts on this thread (the one that talks to the
//! other ranks) and trades them in one exchange per step.

use std::ops::Range;
use std::sync::Arc;

use faer::{MatMut, MatRef};

pub(crate) mod config;
pub(crate) mod loss;
mod shared;

use crate::nn::{self, adam, gaussian, AdamConfig, AdamState, Mlp, MlpWorkspace};
use crate::parallel::{with_lane, Lane, Worker};
use crate::rng::{Rng, Stream};
use crate::sum::Exchange;
use crate::sum::Split;
pub(crate) use config::PpoConfig;

use crate::checkpoint::{CheckpointError, Walk};

use super::advantage::{explained_variance, normalize_advantages};
use super::agent::Agent;
use super::gae::gae;
use super::minibatch::Minibatch;
use super::rollout::Rollout;
use super::value::{ValueLoss, ValueOut, ValueSide};
use super::{Collect, Learner, RolloutLearner, Update};
use crate::metrics::{learner_columns, Columns};
use loss::{clipped_surrogate_part, Surrogate};
use shared::SharedSteps;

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

/// What the policy side reports per minibatch.
#[derive(Clone, Copy, Default)]
struct PolicyOut {
    sum_sq: f64,
    loss: f64,
    approx_kl: f64,
    clip_frac: f64,
}

/// Adam step `t` for the value network, given the policy's squared gradient norm: the global
/// norm is `sqrt(policy + value)`, added in that order on both sides.
#[derive(Clone, Copy)]
struct PolicyNorm {
    t: u64,
    sum_sq: f64,
}

/// The policy network (mean MLP and log-std), which starts the parameter vector.
struct PolicySide<'a> {
    mlp: Mlp,
    log_std: Range<usize>,
    params: &'a mut [f64],
    m: &'a mut [f64],
    v: &'a mut [f64],
    adam: AdamConfig,
    max_norm: f64,
    grads: Vec<f64>,
    ws: MlpWorkspace,
    loss: PolicyLoss,
}

/// The policy's part of PPO's loss, `surrogate − ent_coef·entropy`, from the policy means: its
/// gradient with respect to the means and the log-std. Owns only scratch.
#[derive(Default)]
pub(super) struct PolicyLoss {
    new_logp: Vec<f64>,
    d_logp: Vec<f64>,
    /// `[act_dim, B]`: `dL/dmean` of the last [`gradient`](Self::gradient).
    pub(super) d_mean: Vec<f64>,
}

impl PolicyLoss {
    /// For the means `mean` `[A, B]` of the minibatch `mb` (its advantages already normalised
    /// if wanted): writes `dL/dmean` into [`d_mean`](Self::d_mean) and ADDS `dL/dlog_std` into
    /// `d_log_std` `[A]`.
    ///
    /// `mb` may be a part of a minibatch of `total` samples: the surrogate's means and
    /// gradients are then the part's share, and only the `first` part carries the entropy term.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn gradient(
        &mut self,
        mean: MatRef<'_, f64>,
        log_std: &[f64],
        mb: &Minibatch,
        c: &PpoConfig,
        d_log_std: &mut [f64],
        total: usize,
        first: bool,
    ) -> Surrogate {
        let (ad, n) = (mean.nrows(), mb.len());
        for v in [&mut self.new_logp, &mut self.d_logp] {
            v.resize(n, 0.0);
        }
        let acts = MatRef::from_column_major_slice(&mb.actions, ad, n);
        gaussian::log_prob_into(mean, log_std, acts, &mut self.new_logp);
        let sur = clipped_surrogate_part(
            &self.new_logp,
            &mb.logp,
            &mb.adv,
            c.clip,
            &mut self.d_logp,
            total,
        );
        self.d_mean.clear();
        self.d_mean.resize(ad * n, 0.0);
        let d_mean = MatMut::from_column_major_slice_mut(&mut self.d_mean, ad, n);
        gaussian::log_prob_grad(mean, log_std, acts, &self.d_logp, d_mean, d_log_std);
        if first {
            gaussian::entropy_grad(log_std, -c.ent_coef, d_log_std);
        }
        sur
    }
}

/// How an update takes its minibatch steps: the separate networks on their two sides, or the
/// shared network's one combined step.
pub(super) trait Steps {
    /// An epoch starts; its minibatches are `order` in chunks.
    fn epoch(&mut self, order: &Arc<Vec<usize>>);
    /// The gradient on the samples `idx` and Adam step `t`; returns the minibatch's figures.
    fn step(&mut self, idx: &[usize], t: u64) -> Figures;
}

/// The separate networks' step: the policy side here, the value network on its lane.
struct SeparateSteps<'a, 'l> {
    policy: PolicySide<'a>,
    value: &'l mut Lane<ValueLane<'a>>,
    r: &'a Rollout,
    adv: &'a [f64],
    c: &'a PpoConfig,
    mb: Minibatch,
    /// `[run] shards`: each side adds its parts here.
    shards: usize,
    part: Minibatch,
}

impl Steps for SeparateSteps<'_, '_> {
    fn epoch(&mut self, order: &Arc<Vec<usize>>) {
        // The value network walks the same minibatches, on its own lane.
        self.value.ask(Arc::clone(order));
    }

    fn step(&mut self, idx: &[usize], t: u64) -> Figures {
        let mb = &mut self.mb;
        mb.gather_policy(self.r, idx, self.adv);
        if self.c.norm_adv {
            normalize_advantages(&mut mb.adv);
        }
        let split = Split::here(self.shards);
        let p = self.policy.gradient(mb, self.c, split, &mut self.part);
        // The value network steps as soon as it has both squared norms.
        let sum_sq = p.sum_sq;
        self.value.tell(PolicyNorm { t, sum_sq });
        let v = self.value.answer();
        let norm = (p.sum_sq + v.sum_sq).sqrt();
        self.policy.apply(t, norm);
        Figures {
            policy_loss: p.loss,
            value_loss: v.loss,
            entropy: gaussian::entropy(self.policy.log_std()),
            approx_kl: p.approx_kl,
            clip_frac: p.clip_frac,
            grad_norm: norm,
        }
    }
}

/// The separate networks' step when the ranks share each minibatch's parts: this rank takes
/// the gradients of its parts of both networks, the ranks trade them in one exchange, and
/// every rank steps both networks with the same sums, on this thread.
struct RankSteps<'a, 't> {
    policy: PolicySide<'a>,
    value: ValueLane<'a>,
    split: Split<'t>,
    r: &'a Rollout,
    adv: &'a [f64],
    c: &'a PpoConfig,
    mb: Minibatch,
    part: Minibatch,
}

impl Steps for RankSteps<'_, '_> {
    fn epoch(&mut self, _order: &Arc<Vec<usize>>) {}

    fn step(&mut self, idx: &[usize], t: u64) -> Figures {
        // Both networks' columns in one minibatch, cut into parts once.
        let mb = &mut self.mb;
        mb.gather_all(self.r, idx, self.adv, self.value.ret);
        if self.c.norm_adv {
            normalize_advantages(&mut mb.adv);
        }
        let n = idx.len();
        let (pp, vp) = (self.policy.grads.len(), self.value.side.grads().len());
        let (policy, value, c) = (&mut self.policy, &mut self.value, self.c);
        let total = mb.sum_in_parts(self.split, pp + vp + 4, &mut self.part, |part, first| {
            let s = policy.part(part, c, n, first);
            let v = value.side.part(part, value.loss, n);
            let figures = [s.loss, s.approx_kl, s.clip_frac, v];
            [&policy.grads[..], value.side.grads(), &figures].concat()
        });
        self.policy.grads.copy_from_slice(&total[..pp]);
        self.value.side.set_gradient(&total[pp..pp + vp]);
        let f = &total[pp + vp..];
        let (p_sq, v_sq) = (
            adam::sum_of_squares(&self.policy.grads),
            adam::sum_of_squares(self.value.side.grads()),
        );
        // As on two lanes: the global norm adds the policy's squares, then the value's.
        let norm = (p_sq + v_sq).sqrt();
        self.policy.apply(t, norm);
        let (adam, max_norm) = (self.value.adam, self.value.max_norm);
        self.value.side.apply(norm, max_norm, &adam, t, adam.lr);
        Figures {
            policy_loss: f[0],
            value_loss: f[3],
            entropy: gaussian::entropy(self.policy.log_std()),
            approx_kl: f[1],
            clip_frac: f[2],
            grad_norm: norm,
        }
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

/// The value network as the [`Worker`] of the second lane: asked an epoch's sample order, it
/// answers with each minibatch's gradient in turn, and steps once told the policy's norm.
struct ValueLane<'a> {
    side: ValueSide<'a>,
    loss: ValueLoss,
    adam: AdamConfig,
    max_norm: f64,
    r: &'a Rollout,
    ret: &'a [f64],
    minibatch: usize,
    mb: Minibatch,
    /// `[run] shards`, and the scratch of one part.
    shards: usize,
    part: Minibatch,
    /// The squared norm of the last gradient.
    sum_sq: f64,
    /// The epoch's order until its last minibatch is gathered, and where the next one starts.
    order: Option<Arc<Vec<usize>>>,
    next: usize,
}

impl Worker for ValueLane<'_> {
    type Question = Arc<Vec<usize>>;
    type Answer = ValueOut;
    type Order = PolicyNorm;
    fn ask(&mut self, order: Arc<Vec<usize>>) {
        self.next = 0;
        self.order = (order.len() >= self.minibatch).then_some(order);
    }
    fn answer(&mut self) -> Option<ValueOut> {
        let order = self.order.as_ref()?;
        let end = self.next + self.minibatch;
        self.mb
            .gather_value(self.r, &order[self.next..end], self.ret);
        self.next = end;
        if end + self.minibatch > order.len() {
            self.order = None;
        }
        let split = Split::here(self.shards);
        let out = self
            .side
            .gradient_in_parts(&self.mb, self.loss, split, &mut self.part);
        self.sum_sq = out.sum_sq;
        Some(out)
    }
    fn obey(&mut self, p: PolicyNorm) {
        let (norm, lr) = ((p.sum_sq + self.sum_sq).sqrt(), self.adam.lr);
        self.side.apply(norm, self.max_norm, &self.adam, p.t, lr);
    }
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
        gae(
            rewards,
            &r.values,
            &r.next_values,
            &r.terminated,
            &r.truncated,
            r.envs,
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
        let stats = self.update(agent, r, &adv, &ret, self.cfg.lr * frac, minibatch, split);
        (self.adv, self.ret) = (adv, ret);
        stats
    }

    /// Adam's moments and step count, and the shuffle stream (`rng.shuffle`).
    pub(crate) fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        w.adam(&agent.layout, 0, &mut self.adam)?;
        w.rng("rng.shuffle", &mut self.shuffle)
    }

    /// One update: `epochs` passes of shuffled minibatches over the rollout, at learning rate `lr`.
    /// `adv` and `ret` are the rollout's GAE advantages and λ-returns `[T·N]`. Each minibatch's
    /// gradient is added up from `split`'s parts, shared with the other ranks when it says so.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        adv: &[f64],
        ret: &[f64],
        lr: f64,
        minibatch: usize,
        split: Split<'_>,
    ) -> PpoStats {
        let c = self.cfg.clone();
        let adam = AdamConfig {
            eps: c.adam_eps,
            ..AdamConfig::new(lr)
        };
        let mut t = self.adam.t;
        let order = Arc::get_mut(&mut self.order).expect(LANE_HOLDS_ORDER);
        order.clear();
        order.extend(0..r.len());
        let (shuffle, order) = (&mut self.shuffle, &mut self.order);
        let shards = split.shards();
        let (sums, epochs) = if agent.trunk.is_some() {
            let mut steps = SharedSteps::new(agent, &mut self.adam, adam, &c, r, adv, ret, split);
            run_epochs(&c, shuffle, order, minibatch, &mut t, &mut steps)
        } else if split.shared() {
            // The ranks trade both networks' parts in one exchange per minibatch, from this
            // thread (the only one that talks to the other ranks).
            let (policy, value) = sides(agent, &mut self.adam, adam, &c, r, ret, minibatch, 1);
            let mut steps = RankSteps {
                policy,
                value,
                split,
                r,
                adv,
                c: &c,
                mb: Minibatch::default(),
                part: Minibatch::default(),
            };
            run_epochs(&c, shuffle, order, minibatch, &mut t, &mut steps)
        } else {
            let (policy, value) = sides(agent, &mut self.adam, adam, &c, r, ret, minibatch, shards);
            with_lane(self.threads >= 2, value, |value| {
                let mut steps = SeparateSteps {
                    policy,
                    value,
                    r,
                    adv,
                    c: &c,
                    mb: Minibatch::default(),
                    shards,
                    part: Minibatch::default(),
                };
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

/// The agent's parameters and Adam's moments split between the policy network (first) and the
/// value network, for the two sides of an update; the value side adds its gradient from
/// `shards` parts.
#[allow(clippy::too_many_arguments)]
fn sides<'a>(
    agent: &'a mut Agent,
    state: &'a mut AdamState,
    adam: AdamConfig,
    c: &PpoConfig,
    r: &'a Rollout,
    ret: &'a [f64],
    minibatch: usize,
    shards: usize,
) -> (PolicySide<'a>, ValueLane<'a>) {
    let split = agent.value.param_range().start;
    assert_eq!(
        agent.policy_range(),
        0..split,
        "policy parameters come first"
    );
    let value_mlp = agent.value.standalone();
    let (pp, vp) = agent.params.split_at_mut(split);
    let (pm, vm) = state.m.split_at_mut(split);
    let (pv, vv) = state.v.split_at_mut(split);
    let policy = PolicySide {
        grads: vec![0.0; pp.len()],
        mlp: agent.policy.clone(),
        log_std: agent.log_std.clone(),
        params: pp,
        m: pm,
        v: pv,
        adam,
        max_norm: c.max_grad_norm,
        ws: MlpWorkspace::new(),
        loss: PolicyLoss::default(),
    };
    let value = ValueLane {
        side: ValueSide::new(value_mlp, vp, vm, vv),
        loss: ValueLoss::of_ppo(c),
        adam,
        max_norm: c.max_grad_norm,
        r,
        ret,
        minibatch,
        mb: Minibatch::default(),
        shards,
        part: Minibatch::default(),
        sum_sq: 0.0,
        order: None,
        next: 0,
    };
    (policy, value)
}

impl PolicySide<'_> {
    /// Gradient of `surrogate − ent_coef·entropy` over the minibatch `mb` (its advantages
    /// already normalised if wanted), added up from `split`'s parts (`scratch` holds each part
    /// in turn).
    fn gradient(
        &mut self,
        mb: &Minibatch,
        c: &PpoConfig,
        split: Split<'_>,
        scratch: &mut Minibatch,
    ) -> PolicyOut {
        let n = mb.len();
        let s = if split.shards() == 1 && !split.shared() {
            self.part(mb, c, n, true)
        } else {
            let p = self.grads.len();
            let total = mb.sum_in_parts(split, p + 3, scratch, |part, first| {
                let s = self.part(part, c, n, first);
                [&self.grads[..], &[s.loss, s.approx_kl, s.clip_frac]].concat()
            });
            self.grads.copy_from_slice(&total[..p]);
            Surrogate {
                loss: total[p],
                approx_kl: total[p + 1],
                clip_frac: total[p + 2],
                ..Surrogate::default()
            }
        };
        PolicyOut {
            sum_sq: adam::sum_of_squares(&self.grads),
            loss: s.loss,
            approx_kl: s.approx_kl,
            clip_frac: s.clip_frac,
        }
    }

    /// The gradient of the part `mb` of a minibatch of `total` samples into the side's buffer
    /// (overwritten); the `first` part carries the entropy term. Returns the part's share of
    /// the surrogate's figures.
    fn part(&mut self, mb: &Minibatch, c: &PpoConfig, total: usize, first: bool) -> Surrogate {
        let (od, n) = (self.mlp.n_in(), mb.len());
        self.grads.fill(0.0);
        let obs = MatRef::from_column_major_slice(&mb.obs, od, n);
        let log_std = &self.params[self.log_std.clone()];
        let mean = self.mlp.forward(self.params, obs, &mut self.ws);
        // The log-std gradient goes straight into its (zeroed) segment of the gradient.
        let d_log_std = &mut self.grads[self.log_std.clone()];
        let sur = self
            .loss
            .gradient(mean, log_std, mb, c, d_log_std, total, first);
        let d_mean = MatRef::from_column_major_slice(&self.loss.d_mean, self.mlp.n_out(), n);
        self.mlp
            .backward(self.params, &mut self.ws, d_mean, &mut self.grads);
        sur
    }

    fn log_std(&self) -> &[f64] {
        &self.params[self.log_std.clone()]
    }

    /// Adam step `t` with the gradient scaled for the global norm `norm`.
    fn apply(&mut self, t: u64, norm: f64) {
        let lr = self.adam.lr;
        adam::scale_to_norm(&mut self.grads, norm, self.max_norm);
        adam::step_part(&self.adam, t, self.params, &self.grads, self.m, self.v, lr);
    }
}

/// One minibatch's figures, summed over an update for their means.
#[derive(Clone, Copy, Default)]
pub(super) struct Figures {
    pub(super) policy_loss: f64,
    pub(super) value_loss: f64,
    pub(super) entropy: f64,
    pub(super) approx_kl: f64,
    pub(super) clip_frac: f64,
    pub(super) grad_norm: f64,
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
                        ppo.update(&mut agent, &r, &adv, &ret, 3e-4, 64, Split::here(1));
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

#[cfg(test)]
mod parts_tests {
    use super::*;
    use crate::config::PolicyConfig;
    use crate::nn::Precision;

    fn close(a: &[f64], b: &[f64], what: &str) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-12 * (1.0 + x.abs()),
                "{what}[{i}]: {x} vs {y}"
            );
        }
    }

    /// A minibatch's gradient added up from 2, 3 or 5 parts (`[run] shards`) is the whole
    /// minibatch's, to rounding: each part's means divide by the whole minibatch's size, and
    /// the entropy bonus is counted once.
    #[test]
    fn a_gradient_in_parts_is_the_whole_minibatch_gradient() {
        let (t, n, od, ad) = (8, 2, 17, 6);
        let mut rng = Rng::new(3, Stream::Init, 1);
        let len = t * n;
        let mut normals = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f64>>();
        let (obs, actions, noise) = (normals(len * od), normals(len * ad), normals(len));
        let (adv, ret, values) = (normals(len), normals(len), normals(len));
        let cfg = PolicyConfig {
            hidden: vec![8],
            value_hidden: Some(vec![8]),
            ..PolicyConfig::default()
        };
        let agent = Agent::new(&cfg, Precision::F64, od, ad, 0);
        // The acting policy's log-probabilities, moved by noise so that some ratios clip.
        let mut ws = MlpWorkspace::new();
        let mean = agent.policy.forward(
            &agent.params,
            MatRef::from_column_major_slice(&obs, od, len),
            &mut ws,
        );
        let logp = (0..len)
            .map(|j| {
                let m: Vec<f64> = (0..ad).map(|i| mean[(i, j)]).collect();
                gaussian::log_prob_one(&m, agent.log_std(), &actions[j * ad..(j + 1) * ad])
                    + 0.3 * noise[j]
            })
            .collect();
        let r = Rollout {
            steps: t,
            envs: n,
            obs,
            actions,
            logp,
            values,
            ..Rollout::default()
        };
        let c = PpoConfig {
            ent_coef: 0.01,
            ..PpoConfig::default()
        };
        // 13 samples: the parts are uneven.
        let idx: Vec<usize> = (0..13).map(|j| (j * 5) % len).collect();
        let gradient = |shards: usize| {
            let mut agent = agent.clone();
            let mut state = AdamState::new(agent.params.len());
            let adam = AdamConfig::new(1e-3);
            let (mut policy, mut value) =
                sides(&mut agent, &mut state, adam, &c, &r, &ret, 13, shards);
            let (mut mb, mut vmb, mut part) = Default::default();
            Minibatch::gather_policy(&mut mb, &r, &idx, &adv);
            normalize_advantages(&mut mb.adv);
            Minibatch::gather_value(&mut vmb, &r, &idx, &ret);
            let split = Split::here(shards);
            let p = policy.gradient(&mb, &c, split, &mut part);
            let v = value
                .side
                .gradient_in_parts(&vmb, value.loss, split, &mut part);
            let figures = vec![p.loss, p.approx_kl, p.clip_frac, v.loss, p.sum_sq, v.sum_sq];
            (policy.grads.clone(), value.side.grads().to_vec(), figures)
        };
        let (p1, v1, f1) = gradient(1);
        assert!(f1[2] > 0.0 && f1[2] < 1.0, "some samples clip: {f1:?}");
        for shards in [2, 3, 5] {
            let (p, v, f) = gradient(shards);
            close(&p1, &p, "policy gradient");
            close(&v1, &v, "value gradient");
            close(&f1, &f, "figures");
        }
    }
}
