//! The separate networks' step on two lanes: the policy side on this thread, the value network
//! on a second lane ([`crate::parallel::with_lane`]) for the whole update, or in place with one
//! thread. Asked each epoch's order, the value lane answers with each minibatch's gradient and
//! steps once told the policy's squared norm, so the two sides meet once per minibatch.

use std::sync::Arc;

use super::config::PpoConfig;
use super::optim::Optimiser;
use super::policy::PolicySide;
use super::steps::{Batch, Figures, Steps};
use crate::algo::advantage::normalize_advantages;
use crate::algo::minibatch::Minibatch;
use crate::algo::value::{ValueLoss, ValueOut, ValueSide};
use crate::nn::gaussian;
use crate::parallel::{Lane, Worker};
use crate::sum::Split;

/// Adam step `t` for the value network, given the policy's squared gradient norm: the global
/// norm is `sqrt(policy + value)`, added in that order on both sides.
#[derive(Clone, Copy)]
pub(super) struct PolicyNorm {
    t: u64,
    sum_sq: f64,
}

/// The separate networks' step: the policy side here, the value network on its lane.
pub(super) struct SeparateSteps<'a, 'l> {
    policy: PolicySide<'a>,
    value: &'l mut Lane<ValueLane<'a>>,
    c: &'a PpoConfig,
    optim: Optimiser,
    batch: Batch<'a>,
    mb: Minibatch,
    /// `[run] shards`: each side adds its parts here.
    shards: usize,
    part: Minibatch,
}

impl<'a, 'l> SeparateSteps<'a, 'l> {
    /// The policy side, with the value network on `value`; each side adds each minibatch's
    /// gradient from `shards` parts.
    pub(super) fn new(
        policy: PolicySide<'a>,
        value: &'l mut Lane<ValueLane<'a>>,
        c: &'a PpoConfig,
        optim: Optimiser,
        batch: Batch<'a>,
        shards: usize,
    ) -> Self {
        SeparateSteps {
            policy,
            value,
            c,
            optim,
            batch,
            mb: Minibatch::default(),
            shards,
            part: Minibatch::default(),
        }
    }
}

impl Steps for SeparateSteps<'_, '_> {
    fn epoch(&mut self, order: &Arc<Vec<usize>>) {
        // The value network walks the same minibatches, on its own lane.
        self.value.ask(Arc::clone(order));
    }

    fn step(&mut self, idx: &[usize], t: u64) -> Figures {
        let mb = &mut self.mb;
        mb.gather_policy(self.batch.rollout, idx, self.batch.adv);
        if self.c.norm_adv {
            normalize_advantages(&mut mb.adv);
        }
        let split = Split::here(self.shards);
        let p = self.policy.gradient(mb, self.c, split, &mut self.part);
        // The value network steps as soon as it has both squared norms.
        let sum_sq = p.sum_sq;
        self.value.tell(PolicyNorm { t, sum_sq });
        let v = self.value.answer();
        let norm = self
            .optim
            .step(t, &[p.sum_sq, v.sum_sq], &mut [&mut self.policy.seg]);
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

/// The value network as the [`Worker`] of the second lane: asked an epoch's sample order, it
/// answers with each minibatch's gradient in turn, and steps once told the policy's norm.
pub(super) struct ValueLane<'a> {
    side: ValueSide<'a>,
    loss: ValueLoss,
    optim: Optimiser,
    batch: Batch<'a>,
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

impl<'a> ValueLane<'a> {
    /// The value network `side` under PPO's value loss, walking minibatches of `minibatch`
    /// samples of `batch` and adding each one's gradient from `shards` parts.
    pub(super) fn new(
        side: ValueSide<'a>,
        c: &PpoConfig,
        optim: Optimiser,
        batch: Batch<'a>,
        minibatch: usize,
        shards: usize,
    ) -> Self {
        ValueLane {
            side,
            loss: ValueLoss::of_ppo(c),
            optim,
            batch,
            minibatch,
            mb: Minibatch::default(),
            shards,
            part: Minibatch::default(),
            sum_sq: 0.0,
            order: None,
            next: 0,
        }
    }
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
        let (r, ret) = (self.batch.rollout, self.batch.ret);
        self.mb.gather_value(r, &order[self.next..end], ret);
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
        let sum_sq = [p.sum_sq, self.sum_sq];
        self.optim.step(p.t, &sum_sq, &mut [&mut self.side]);
    }
}
