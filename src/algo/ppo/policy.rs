//! The policy's half of PPO's loss, `surrogate − ent_coef·entropy` (Schulman et al. 2017,
//! eq. 7), and the policy network's side of the separate networks' update: the mean MLP and the
//! log-std, which start the parameter vector, with the gradient added up from parts when asked.

use std::ops::Range;

use faer::{MatMut, MatRef};

use super::config::PpoConfig;
use super::loss::{clipped_surrogate_part, Surrogate};
use super::optim::Segment;
use crate::algo::agent::Agent;
use crate::algo::minibatch::Minibatch;
use crate::algo::value::ValueSide;
use crate::nn::{adam, gaussian, AdamState, Mlp, MlpWorkspace};
use crate::sum::Split;

/// Which part of a minibatch a gradient is taken over: every mean and gradient is divided by
/// the whole minibatch's `total` samples, so that the parts add up to the whole, and only the
/// `first` part carries the entropy term.
#[derive(Clone, Copy, Debug)]
pub(super) struct PartOf {
    pub(super) total: usize,
    pub(super) first: bool,
}

impl PartOf {
    /// The whole minibatch of `total` samples, as its only part.
    pub(super) fn whole(total: usize) -> PartOf {
        PartOf { total, first: true }
    }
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
    /// `mb` may be a part of a minibatch (`of`): the surrogate's means and gradients are then
    /// the part's share, and only the first part carries the entropy term.
    pub(super) fn gradient(
        &mut self,
        mean: MatRef<'_, f64>,
        log_std: &[f64],
        mb: &Minibatch,
        c: &PpoConfig,
        d_log_std: &mut [f64],
        of: PartOf,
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
            of.total,
        );
        self.d_mean.clear();
        self.d_mean.resize(ad * n, 0.0);
        let d_mean = MatMut::from_column_major_slice_mut(&mut self.d_mean, ad, n);
        gaussian::log_prob_grad(mean, log_std, acts, &self.d_logp, d_mean, d_log_std);
        if of.first {
            gaussian::entropy_grad(log_std, -c.ent_coef, d_log_std);
        }
        sur
    }
}

/// What the policy side reports per minibatch.
#[derive(Clone, Copy, Default)]
pub(super) struct PolicyOut {
    pub(super) sum_sq: f64,
    pub(super) loss: f64,
    pub(super) approx_kl: f64,
    pub(super) clip_frac: f64,
}

/// The policy network (mean MLP and log-std), which starts the parameter vector.
pub(super) struct PolicySide<'a> {
    mlp: Mlp,
    log_std: Range<usize>,
    /// The policy's parameters, Adam's moments for them, and its gradient.
    pub(super) seg: Segment<'a>,
    ws: MlpWorkspace,
    loss: PolicyLoss,
}

/// The agent's parameters and Adam's moments split between the policy network (first) and the
/// value network, for the two sides of an update.
pub(super) fn sides<'a>(
    agent: &'a mut Agent,
    state: &'a mut AdamState,
) -> (PolicySide<'a>, ValueSide<'a>) {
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
        mlp: agent.policy.clone(),
        log_std: agent.log_std.clone(),
        seg: Segment::new(pp, pm, pv),
        ws: MlpWorkspace::new(),
        loss: PolicyLoss::default(),
    };
    (policy, ValueSide::new(value_mlp, vp, vm, vv))
}

impl PolicySide<'_> {
    /// Gradient of `surrogate − ent_coef·entropy` over the minibatch `mb` (its advantages
    /// already normalised if wanted), added up from `split`'s parts (`scratch` holds each part
    /// in turn).
    pub(super) fn gradient(
        &mut self,
        mb: &Minibatch,
        c: &PpoConfig,
        split: Split<'_>,
        scratch: &mut Minibatch,
    ) -> PolicyOut {
        let n = mb.len();
        let s = if split.shards() == 1 && !split.shared() {
            self.part(mb, c, PartOf::whole(n))
        } else {
            let p = self.seg.grads.len();
            let total = mb.sum_in_parts(split, p + 3, scratch, |part, first| {
                let s = self.part(part, c, PartOf { total: n, first });
                [&self.seg.grads[..], &[s.loss, s.approx_kl, s.clip_frac]].concat()
            });
            self.seg.grads.copy_from_slice(&total[..p]);
            Surrogate {
                loss: total[p],
                approx_kl: total[p + 1],
                clip_frac: total[p + 2],
                ..Surrogate::default()
            }
        };
        PolicyOut {
            sum_sq: adam::sum_of_squares(&self.seg.grads),
            loss: s.loss,
            approx_kl: s.approx_kl,
            clip_frac: s.clip_frac,
        }
    }

    /// The gradient of the part `mb` of a minibatch (`of`) into the side's buffer
    /// (overwritten). Returns the part's share of the surrogate's figures.
    pub(super) fn part(&mut self, mb: &Minibatch, c: &PpoConfig, of: PartOf) -> Surrogate {
        let (od, n) = (self.mlp.n_in(), mb.len());
        self.seg.grads.fill(0.0);
        let obs = MatRef::from_column_major_slice(&mb.obs, od, n);
        let log_std = &self.seg.params[self.log_std.clone()];
        let mean = self.mlp.forward(self.seg.params, obs, &mut self.ws);
        // The log-std gradient goes straight into its (zeroed) segment of the gradient.
        let d_log_std = &mut self.seg.grads[self.log_std.clone()];
        let sur = self.loss.gradient(mean, log_std, mb, c, d_log_std, of);
        let d_mean = MatRef::from_column_major_slice(&self.loss.d_mean, self.mlp.n_out(), n);
        self.mlp
            .backward(self.seg.params, &mut self.ws, d_mean, &mut self.seg.grads);
        sur
    }

    pub(super) fn log_std(&self) -> &[f64] {
        &self.seg.params[self.log_std.clone()]
    }
}

#[cfg(test)]
mod parts_tests {
    use super::*;
    use crate::algo::advantage::normalize_advantages;
    use crate::algo::rollout::Rollout;
    use crate::algo::value::ValueLoss;
    use crate::config::PolicyConfig;
    use crate::nn::Precision;
    use crate::rng::{Rng, Stream};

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
            let (mut policy, mut value) = sides(&mut agent, &mut state);
            let (mut mb, mut vmb, mut part) = Default::default();
            Minibatch::gather_policy(&mut mb, &r, &idx, &adv);
            normalize_advantages(&mut mb.adv);
            Minibatch::gather_value(&mut vmb, &r, &idx, &ret);
            let split = Split::here(shards);
            let p = policy.gradient(&mb, &c, split, &mut part);
            let v = value.gradient_in_parts(&vmb, ValueLoss::of_ppo(&c), split, &mut part);
            let figures = vec![p.loss, p.approx_kl, p.clip_frac, v.loss, p.sum_sq, v.sum_sq];
            (policy.seg.grads.clone(), value.grads().to_vec(), figures)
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
