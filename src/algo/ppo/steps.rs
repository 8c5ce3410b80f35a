//! What PPO's step strategies share: the [`Batch`] an update learns from, the [`Steps`] that
//! the epochs drive, and the [`Figures`] each minibatch step reports.

use std::sync::Arc;

use crate::algo::rollout::Rollout;

/// The batch one update learns from: the rollout with its GAE advantages and λ-returns, each
/// `[T·N]` in the rollout's order.
#[derive(Clone, Copy)]
pub(crate) struct Batch<'a> {
    pub(crate) rollout: &'a Rollout,
    pub(crate) adv: &'a [f64],
    pub(crate) ret: &'a [f64],
}

/// How an update takes its minibatch steps: the separate networks on their two sides, or the
/// shared network's one combined step.
pub(super) trait Steps {
    /// An epoch starts; its minibatches are `order` in chunks.
    fn epoch(&mut self, order: &Arc<Vec<usize>>);
    /// The gradient on the samples `idx` and Adam step `t`; returns the minibatch's figures.
    fn step(&mut self, idx: &[usize], t: u64) -> Figures;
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
