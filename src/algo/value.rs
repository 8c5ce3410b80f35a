//! Fitting the value network to λ-returns by minibatch Adam: the value half of PPO's update
//! (Schulman et al. 2017, eq. 9, with the clipped loss of the reference implementations), and
//! NAC-CG's critic (`docs/nac.md` §6: "shared with PPO").
//!
//! [`ValueSide`] owns nothing but scratch: it borrows the value network's slice of the flat
//! parameter vector and the matching slices of Adam's moments, so that PPO can run it on a
//! second lane beside the policy side, and NAC beside its natural-gradient solve
//! ([`crate::parallel`]).

use faer::MatRef;

use super::PpoConfig;
use crate::nn::{adam, AdamConfig, Mlp, MlpWorkspace};
use crate::rng::Rng;

use super::minibatch::Minibatch;
use super::ppo::loss::{clipped_value_loss_part, value_loss_part};
use super::rollout::Rollout;
use crate::sum::Split;

/// Which loss the value side minimises, times what.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ValueLoss {
    /// `Some(ε)`: PPO2's clipped loss around the rollout's values; `None`: `0.5·mean((v − R)²)`.
    pub clip: Option<f64>,
    /// Coefficient of the loss (PPO's `vf_coef`).
    pub coef: f64,
}

impl ValueLoss {
    /// PPO's value loss: clipped with the surrogate's ε when `clip_value`, times `vf_coef`.
    pub(crate) fn of_ppo(c: &PpoConfig) -> ValueLoss {
        ValueLoss {
            clip: c.clip_value.then_some(c.clip),
            coef: c.vf_coef,
        }
    }

    /// The loss (before `coef`) of the predictions `pred` `[B]` for the part `mb` of a
    /// minibatch of `total` samples (its targets and, for the clipped loss, collection-time
    /// values), as its share of the whole minibatch's mean; writes the gradient of that share
    /// times `coef` with respect to each prediction into `d_pred` `[B]`.
    pub(crate) fn eval_part(
        &self,
        pred: &[f64],
        mb: &Minibatch,
        d_pred: &mut [f64],
        total: usize,
    ) -> f64 {
        let value = match self.clip {
            Some(eps) => clipped_value_loss_part(pred, &mb.values, &mb.ret, eps, d_pred, total),
            None => value_loss_part(pred, &mb.ret, d_pred, total),
        };
        d_pred.iter_mut().for_each(|d| *d *= self.coef);
        value
    }
}

/// What the value side reports per minibatch.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ValueOut {
    /// Squared norm of the minibatch gradient.
    pub sum_sq: f64,
    pub loss: f64,
}

/// The value network with ranges local to its own slice of the parameter vector.
pub(crate) struct ValueSide<'a> {
    mlp: Mlp,
    params: &'a mut [f64],
    m: &'a mut [f64],
    v: &'a mut [f64],
    grads: Vec<f64>,
    ws: MlpWorkspace,
    pred: Vec<f64>,
    d_out: Vec<f64>,
}

impl<'a> ValueSide<'a> {
    /// `mlp` must be laid out from 0 (its own layout); `params`, `m`, `v` are its parameters and
    /// Adam's moments for them.
    pub(crate) fn new(mlp: Mlp, params: &'a mut [f64], m: &'a mut [f64], v: &'a mut [f64]) -> Self {
        ValueSide {
            grads: vec![0.0; params.len()],
            mlp,
            params,
            m,
            v,
            ws: MlpWorkspace::new(),
            pred: Vec::new(),
            d_out: Vec::new(),
        }
    }

    /// Gradient of `loss.coef · loss` over the minibatch `mb` (its observations, targets and,
    /// for the clipped loss, collection-time values).
    pub(crate) fn gradient(&mut self, mb: &Minibatch, loss: ValueLoss) -> ValueOut {
        let value = self.part(mb, loss, mb.len());
        ValueOut {
            sum_sq: adam::sum_of_squares(&self.grads),
            loss: value,
        }
    }

    /// [`gradient`](Self::gradient) as the tree sum of `split`'s parts of `mb` (`scratch`
    /// holds each part in turn).
    pub(crate) fn gradient_in_parts(
        &mut self,
        mb: &Minibatch,
        loss: ValueLoss,
        split: Split<'_>,
        scratch: &mut Minibatch,
    ) -> ValueOut {
        if split.shards() == 1 && !split.shared() {
            return self.gradient(mb, loss);
        }
        let (n, p) = (mb.len(), self.grads.len());
        let total = mb.sum_in_parts(split, p + 1, scratch, |part, _| {
            let value = self.part(part, loss, n);
            [&self.grads[..], &[value]].concat()
        });
        self.set_gradient(&total[..p]);
        ValueOut {
            sum_sq: adam::sum_of_squares(&self.grads),
            loss: total[p],
        }
    }

    /// The last gradient (the part's, or the whole minibatch's once set).
    pub(crate) fn grads(&self) -> &[f64] {
        &self.grads
    }

    /// Makes `grads` the gradient that [`apply`](Self::apply) steps with.
    pub(crate) fn set_gradient(&mut self, grads: &[f64]) {
        self.grads.copy_from_slice(grads);
    }

    /// The gradient of the part `mb` of a minibatch of `total` samples into the side's buffer
    /// (overwritten); returns the part's share of the loss.
    pub(crate) fn part(&mut self, mb: &Minibatch, loss: ValueLoss, total: usize) -> f64 {
        let (od, n) = (self.mlp.n_in(), mb.len());
        for v in [&mut self.pred, &mut self.d_out] {
            v.resize(n, 0.0);
        }
        self.grads.fill(0.0);
        let obs = MatRef::from_column_major_slice(&mb.obs, od, n);
        let pred = self.mlp.forward(self.params, obs, &mut self.ws);
        for j in 0..n {
            self.pred[j] = pred[(0, j)];
        }
        let value = loss.eval_part(&self.pred, mb, &mut self.d_out, total);
        let d_out = MatRef::from_column_major_slice(&self.d_out, 1, n);
        self.mlp
            .backward(self.params, &mut self.ws, d_out, &mut self.grads);
        value
    }

    /// Scales the last gradient to at most `max_norm` given its (global) `norm`, then takes Adam
    /// step `t` at rate `lr`.
    pub(crate) fn apply(&mut self, norm: f64, max_norm: f64, cfg: &AdamConfig, t: u64, lr: f64) {
        adam::scale_to_norm(&mut self.grads, norm, max_norm);
        adam::step_part(cfg, t, self.params, &self.grads, self.m, self.v, lr);
    }
}

/// How [`fit`] runs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FitOptions {
    pub loss: ValueLoss,
    pub epochs: usize,
    /// Samples per minibatch (must divide the batch).
    pub minibatch: usize,
    pub adam: AdamConfig,
    pub lr: f64,
    /// Gradient-norm clip per minibatch (0 disables).
    pub max_grad_norm: f64,
}

/// The value network on its own: `epochs` passes of minibatches shuffled by `shuffle`, one Adam
/// step each (numbered from `*t + 1`; `*t` is advanced), each gradient added from `split`'s
/// parts. Returns the mean minibatch loss.
pub(crate) fn fit(
    value: &mut ValueSide<'_>,
    r: &Rollout,
    ret: &[f64],
    o: &FitOptions,
    shuffle: &mut Rng,
    t: &mut u64,
    split: Split<'_>,
) -> f64 {
    let mut order: Vec<usize> = (0..r.len()).collect();
    let (mut mb, mut part) = (Minibatch::default(), Minibatch::default());
    let (mut sum, mut count) = (0.0, 0.0);
    for _ in 0..o.epochs {
        shuffle.shuffle(&mut order);
        for idx in order.chunks_exact(o.minibatch) {
            *t += 1;
            mb.gather_value(r, idx, ret);
            let out = value.gradient_in_parts(&mb, o.loss, split, &mut part);
            value.apply(out.sum_sq.sqrt(), o.max_grad_norm, &o.adam, *t, o.lr);
            sum += out.loss;
            count += 1.0;
        }
    }
    sum / f64::max(count, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    /// NAC-CG's value fit with each minibatch's gradient in 1 or 5 parts (`[run] shards`):
    /// the same fit, to rounding, after two epochs of Adam steps.
    #[test]
    fn a_fit_in_parts_is_the_fit_of_whole_minibatches() {
        let (od, len) = (5, 60);
        let mut rng = Rng::new(8, Stream::Init, 3);
        let mut normals = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f64>>();
        let r = Rollout {
            steps: len,
            envs: 1,
            obs: normals(od * len),
            values: normals(len),
            ..Rollout::default()
        };
        let ret = normals(len);
        let mlp = Mlp::new(
            "value",
            &[od, 8, 1],
            crate::nn::Activation::Tanh,
            &mut crate::nn::ParamLayout::new(),
        );
        let init = normals(mlp.param_range().len());
        let o = FitOptions {
            loss: ValueLoss {
                clip: None,
                coef: 1.0,
            },
            epochs: 2,
            minibatch: 20,
            adam: AdamConfig::new(1e-2),
            lr: 1e-2,
            max_grad_norm: 0.0,
        };
        let fitted = |shards: usize| {
            let mut params = init.clone();
            let (mut m, mut v) = (vec![0.0; params.len()], vec![0.0; params.len()]);
            let mut side = ValueSide::new(mlp.clone(), &mut params, &mut m, &mut v);
            let (mut shuffle, mut t) = (Rng::new(1, Stream::Shuffle, 0), 0);
            let loss = fit(
                &mut side,
                &r,
                &ret,
                &o,
                &mut shuffle,
                &mut t,
                Split::here(shards),
            );
            (params, loss)
        };
        let (whole, l1) = fitted(1);
        let (parts, l5) = fitted(5);
        assert!((l1 - l5).abs() < 1e-12 * l1.abs(), "{l1} vs {l5}");
        for (i, (a, b)) in whole.iter().zip(&parts).enumerate() {
            assert!((a - b).abs() < 1e-10, "param {i}: {a} vs {b}");
        }
        assert!(
            whole.iter().zip(&init).any(|(a, b)| a != b),
            "the fit moved"
        );
    }
}
