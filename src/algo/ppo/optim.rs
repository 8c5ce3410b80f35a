//! PPO's one optimiser step, taken by every step strategy: the global gradient-norm clip of
//! Huang et al. 2022 (`torch.nn.utils.clip_grad_norm_` over the policy and value networks
//! together), then Adam at the update's learning rate with `adam_eps`.
//!
//! A gradient may be held in segments: the policy network's and the value network's, or the
//! shared network's whole vector. The global norm adds the segments' squared norms in one order
//! (policy, then value) on whichever thread computes it, so the policy side and the value lane
//! clip with the same bits.

use super::config::PpoConfig;
use crate::algo::value::ValueSide;
use crate::nn::{adam, AdamConfig};

/// The clip and Adam's settings of one update.
#[derive(Clone, Copy, Debug)]
pub(super) struct Optimiser {
    pub(super) adam: AdamConfig,
    /// `max_grad_norm`: the global norm is clipped to it (0 disables).
    pub(super) max_norm: f64,
}

impl Optimiser {
    /// PPO's optimiser at learning rate `lr`: Adam with `adam_eps`, clipped to `max_grad_norm`.
    pub(super) fn of_ppo(c: &PpoConfig, lr: f64) -> Optimiser {
        Optimiser {
            adam: AdamConfig {
                eps: c.adam_eps,
                ..AdamConfig::new(lr)
            },
            max_norm: c.max_grad_norm,
        }
    }

    /// One optimiser step. `sum_sq` are the squared norms of every segment of the gradient,
    /// policy first; `here` are the segments this thread moves (all of them, or one side's).
    /// Each is clipped for the global norm `sqrt(Σ sum_sq)` and takes Adam step `t`. Returns
    /// the global norm, before clipping.
    pub(super) fn step(&self, t: u64, sum_sq: &[f64], here: &mut [&mut dyn Stepped]) -> f64 {
        let (first, rest) = sum_sq
            .split_first()
            .expect("a gradient in one segment or more");
        let norm = rest.iter().fold(*first, |sum, s| sum + s).sqrt();
        for segment in here {
            segment.clip_and_step(self, t, norm);
        }
        norm
    }
}

/// A segment of the parameters that [`Optimiser::step`] moves, holding its last gradient.
pub(super) trait Stepped {
    /// Scales the last gradient for the global norm `norm` (to at most `o.max_norm`), then takes
    /// Adam step `t` of `o` with it.
    fn clip_and_step(&mut self, o: &Optimiser, t: u64, norm: f64);
}

/// A slice of the flat parameter vector and Adam's moments for it, with its gradient: the
/// policy network's, or the shared network's whole vector.
pub(super) struct Segment<'a> {
    pub(super) params: &'a mut [f64],
    m: &'a mut [f64],
    v: &'a mut [f64],
    /// The last gradient; the step clips it in place.
    pub(super) grads: Vec<f64>,
}

impl<'a> Segment<'a> {
    /// `params` and Adam's moments `m`, `v` for them (one length), with a zero gradient.
    pub(super) fn new(params: &'a mut [f64], m: &'a mut [f64], v: &'a mut [f64]) -> Self {
        Segment {
            grads: vec![0.0; params.len()],
            params,
            m,
            v,
        }
    }
}

impl Stepped for Segment<'_> {
    fn clip_and_step(&mut self, o: &Optimiser, t: u64, norm: f64) {
        adam::scale_to_norm(&mut self.grads, norm, o.max_norm);
        adam::step_part(
            &o.adam,
            t,
            self.params,
            &self.grads,
            self.m,
            self.v,
            o.adam.lr,
        );
    }
}

/// The value network steps by [`ValueSide::apply`], the same clip and Adam step, which NAC's
/// critic fit also takes.
impl Stepped for ValueSide<'_> {
    fn clip_and_step(&mut self, o: &Optimiser, t: u64, norm: f64) {
        self.apply(norm, o.max_norm, &o.adam, t, o.adam.lr);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two segments stepped in one call, or each on its own side given both squared norms (as
    /// the policy side and the value lane do), move the same bits; the gradient is clipped by
    /// `max_norm / (norm + 1e-6)` for the global norm `sqrt(9 + 16) = 5`.
    #[test]
    fn segments_step_alike_together_or_apart() {
        let o = Optimiser {
            adam: AdamConfig::new(0.1),
            max_norm: 0.5,
        };
        let run = |together: bool| {
            let (mut p, mut pm, mut pv) = (vec![1.0, -2.0], vec![0.0; 2], vec![0.0; 2]);
            let (mut q, mut qm, mut qv) = (vec![0.5], vec![0.0], vec![0.0]);
            let mut a = Segment::new(&mut p, &mut pm, &mut pv);
            let mut b = Segment::new(&mut q, &mut qm, &mut qv);
            a.grads.copy_from_slice(&[3.0, 0.0]);
            b.grads.copy_from_slice(&[-4.0]);
            let sum_sq = [9.0, 16.0];
            let norm = if together {
                o.step(1, &sum_sq, &mut [&mut a, &mut b])
            } else {
                o.step(1, &sum_sq, &mut [&mut a]);
                o.step(1, &sum_sq, &mut [&mut b])
            };
            let coef = 0.5 / (5.0 + 1e-6);
            assert_eq!(a.grads, [3.0 * coef, 0.0]);
            assert_eq!(b.grads, [-4.0 * coef]);
            (norm, p, q)
        };
        let (norm, p, q) = run(true);
        assert_eq!(norm, 5.0);
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let (norm2, p2, q2) = run(false);
        assert_eq!(norm.to_bits(), norm2.to_bits());
        assert_eq!((bits(&p), bits(&q)), (bits(&p2), bits(&q2)));
        // Adam's first step moves each parameter with a gradient by about lr.
        assert!((p[0] - 0.9).abs() < 1e-4 && p[1] == -2.0 && (q[0] - 0.6).abs() < 1e-4);
    }
}
