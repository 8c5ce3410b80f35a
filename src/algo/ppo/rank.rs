//! The separate networks' step when MPI ranks share each minibatch's parts (`[run] shards`
//! over the team): this rank takes the gradients of its parts of both networks, the ranks trade
//! them in one exchange, and every rank steps both networks with the same sums, on this thread
//! (the only one that talks to the other ranks).

use std::sync::Arc;

use super::config::PpoConfig;
use super::optim::Optimiser;
use super::policy::{PartOf, PolicySide};
use super::steps::{Batch, Figures, Steps};
use crate::algo::advantage::normalize_advantages;
use crate::algo::minibatch::Minibatch;
use crate::algo::value::{ValueLoss, ValueSide};
use crate::nn::{adam, gaussian};
use crate::sum::Split;

/// Both networks' minibatch step, their parts shared with the other ranks by `split`.
pub(super) struct RankSteps<'a, 't> {
    policy: PolicySide<'a>,
    value: ValueSide<'a>,
    value_loss: ValueLoss,
    split: Split<'t>,
    c: &'a PpoConfig,
    optim: Optimiser,
    batch: Batch<'a>,
    mb: Minibatch,
    part: Minibatch,
}

impl<'a, 't> RankSteps<'a, 't> {
    /// The two sides of the agent, each minibatch's gradient added from `split`'s parts.
    pub(super) fn new(
        policy: PolicySide<'a>,
        value: ValueSide<'a>,
        c: &'a PpoConfig,
        optim: Optimiser,
        batch: Batch<'a>,
        split: Split<'t>,
    ) -> Self {
        RankSteps {
            policy,
            value,
            value_loss: ValueLoss::of_ppo(c),
            split,
            c,
            optim,
            batch,
            mb: Minibatch::default(),
            part: Minibatch::default(),
        }
    }
}

impl Steps for RankSteps<'_, '_> {
    fn epoch(&mut self, _order: &Arc<Vec<usize>>) {}

    fn step(&mut self, idx: &[usize], t: u64) -> Figures {
        // Both networks' columns in one minibatch, cut into parts once.
        let mb = &mut self.mb;
        let b = self.batch;
        mb.gather_all(b.rollout, idx, b.adv, b.ret);
        if self.c.norm_adv {
            normalize_advantages(&mut mb.adv);
        }
        let n = idx.len();
        let (pp, vp) = (self.policy.seg.grads.len(), self.value.grads().len());
        let (policy, value, c, loss) = (&mut self.policy, &mut self.value, self.c, self.value_loss);
        let total = mb.sum_in_parts(self.split, pp + vp + 4, &mut self.part, |part, first| {
            let s = policy.part(part, c, PartOf { total: n, first });
            let v = value.part(part, loss, n);
            let figures = [s.loss, s.approx_kl, s.clip_frac, v];
            [&policy.seg.grads[..], value.grads(), &figures].concat()
        });
        self.policy.seg.grads.copy_from_slice(&total[..pp]);
        self.value.set_gradient(&total[pp..pp + vp]);
        let f = &total[pp + vp..];
        let sum_sq = [
            adam::sum_of_squares(&self.policy.seg.grads),
            adam::sum_of_squares(self.value.grads()),
        ];
        // As on two lanes: the global norm adds the policy's squares, then the value's.
        let norm = self
            .optim
            .step(t, &sum_sq, &mut [&mut self.policy.seg, &mut self.value]);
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
