//! PPO's step for the shared network (`[policy] shared`, the consolidated actor-critic of Liu &
//! Arel 2007; `docs/shared.md`): one trunk, a mean head and a value head, trained by the
//! combined loss of Schulman et al. 2017, eq. 9,
//!
//! ```text
//! L = L_clip(θ) + vf_coef · L_V(θ) − ent_coef · H(π_θ)
//! ```
//!
//! with the same pieces as the separate networks' update (`loss`, the clipped value loss,
//! per-minibatch advantage normalisation, the global gradient-norm clip, Adam). Reverse mode
//! runs through both heads to the features, adds the two feature gradients, and runs the sum
//! through the trunk: `vf_coef` now decides how much the critic's fit moves the features the
//! actor reads. One gradient, one Adam step over the whole parameter vector, on one thread.

use std::ops::Range;

use faer::{MatMut, MatRef};

use super::config::PpoConfig;
use super::optim::{Optimiser, Segment};
use super::policy::{PartOf, PolicyLoss};
use super::steps::{Batch, Figures, Steps};
use crate::algo::advantage::normalize_advantages;
use crate::algo::agent::Agent;
use crate::algo::minibatch::Minibatch;
use crate::algo::value::ValueLoss;
use crate::nn::{adam, gaussian, AdamState, Mlp, MlpWorkspace};
use crate::sum::Split;

/// What one combined gradient reports.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SharedOut {
    /// Squared norm of the whole gradient.
    pub sum_sq: f64,
    /// The clipped surrogate loss (eq. 7, negated).
    pub policy_loss: f64,
    /// The value loss before `vf_coef`.
    pub value_loss: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
}

/// The shared network's parameters and Adam's moments, with the scratch of its passes.
pub(crate) struct SharedSide<'a> {
    trunk: Mlp,
    policy: Mlp,
    value: Mlp,
    log_std: Range<usize>,
    /// The whole parameter vector, Adam's moments for it, and its gradient.
    seg: Segment<'a>,
    ws_trunk: MlpWorkspace,
    ws_policy: MlpWorkspace,
    ws_value: MlpWorkspace,
    loss: PolicyLoss,
    pred: Vec<f64>,
    d_pred: Vec<f64>,
    /// `[n_features, B]`: the loss's gradient at the features, from the mean head then the sum.
    d_feat: Vec<f64>,
    /// `[n_features, B]`: the value head's part of it.
    d_feat_value: Vec<f64>,
}

impl<'a> SharedSide<'a> {
    /// The shared `agent`'s networks over its parameters and the moments `m`, `v` (whole
    /// vectors). Panics for an agent without a trunk.
    pub(crate) fn new(agent: &'a mut Agent, m: &'a mut [f64], v: &'a mut [f64]) -> Self {
        let trunk = agent
            .trunk
            .clone()
            .expect("SharedSide: an agent with a trunk");
        SharedSide {
            trunk,
            policy: agent.policy.clone(),
            value: agent.value.clone(),
            log_std: agent.log_std.clone(),
            seg: Segment::new(&mut agent.params, m, v),
            ws_trunk: MlpWorkspace::new(),
            ws_policy: MlpWorkspace::new(),
            ws_value: MlpWorkspace::new(),
            loss: PolicyLoss::default(),
            pred: Vec::new(),
            d_pred: Vec::new(),
            d_feat: Vec::new(),
            d_feat_value: Vec::new(),
        }
    }

    /// The gradient of the combined loss over the minibatch `mb` (all its columns, advantages
    /// already normalised if wanted), into the side's gradient buffer.
    pub(crate) fn gradient(&mut self, mb: &Minibatch, c: &PpoConfig) -> SharedOut {
        let out = self.part(mb, c, PartOf::whole(mb.len()));
        SharedOut {
            sum_sq: adam::sum_of_squares(&self.seg.grads),
            ..out
        }
    }

    /// [`gradient`](Self::gradient) as the tree sum of `split`'s parts of `mb` (`scratch` holds
    /// each part in turn), shared with the other ranks when `split` says so.
    pub(crate) fn gradient_in_parts(
        &mut self,
        mb: &Minibatch,
        c: &PpoConfig,
        split: Split<'_>,
        scratch: &mut Minibatch,
    ) -> SharedOut {
        if split.shards() == 1 && !split.shared() {
            return self.gradient(mb, c);
        }
        let (n, p) = (mb.len(), self.seg.grads.len());
        let total = mb.sum_in_parts(split, p + 4, scratch, |part, first| {
            let o = self.part(part, c, PartOf { total: n, first });
            let figures = [o.policy_loss, o.value_loss, o.approx_kl, o.clip_frac];
            [&self.seg.grads[..], &figures].concat()
        });
        self.seg.grads.copy_from_slice(&total[..p]);
        SharedOut {
            sum_sq: adam::sum_of_squares(&self.seg.grads),
            policy_loss: total[p],
            value_loss: total[p + 1],
            approx_kl: total[p + 2],
            clip_frac: total[p + 3],
        }
    }

    /// The combined loss's gradient over the part `mb` of a minibatch (`of`) into the side's
    /// buffer (overwritten); the first part carries the entropy term. Its figures are the
    /// part's shares (`sum_sq` is left 0).
    fn part(&mut self, mb: &Minibatch, c: &PpoConfig, of: PartOf) -> SharedOut {
        let (od, n) = (self.trunk.n_in(), mb.len());
        let (nf, ad) = (self.trunk.n_out(), self.policy.n_out());
        self.seg.grads.fill(0.0);
        let obs = MatRef::from_column_major_slice(&mb.obs, od, n);
        let feat = self.trunk.forward(self.seg.params, obs, &mut self.ws_trunk);
        // The policy's part, down to the features.
        let log_std = &self.seg.params[self.log_std.clone()];
        let mean = self
            .policy
            .forward(self.seg.params, feat, &mut self.ws_policy);
        let d_log_std = &mut self.seg.grads[self.log_std.clone()];
        let sur = self.loss.gradient(mean, log_std, mb, c, d_log_std, of);
        self.d_feat.resize(nf * n, 0.0);
        let d_mean = MatRef::from_column_major_slice(&self.loss.d_mean, ad, n);
        self.policy.backward_with_input(
            self.seg.params,
            &mut self.ws_policy,
            d_mean,
            &mut self.seg.grads,
            MatMut::from_column_major_slice_mut(&mut self.d_feat, nf, n),
        );
        // The value's part, vf_coef included, down to the features.
        let pred = self
            .value
            .forward(self.seg.params, feat, &mut self.ws_value);
        self.pred.clear();
        self.pred.extend((0..n).map(|j| pred[(0, j)]));
        self.d_pred.resize(n, 0.0);
        let value_loss = ValueLoss::of_ppo(c).eval_part(&self.pred, mb, &mut self.d_pred, of.total);
        self.d_feat_value.resize(nf * n, 0.0);
        self.value.backward_with_input(
            self.seg.params,
            &mut self.ws_value,
            MatRef::from_column_major_slice(&self.d_pred, 1, n),
            &mut self.seg.grads,
            MatMut::from_column_major_slice_mut(&mut self.d_feat_value, nf, n),
        );
        // Both through the trunk.
        for (d, dv) in self.d_feat.iter_mut().zip(&self.d_feat_value) {
            *d += dv;
        }
        self.trunk.backward(
            self.seg.params,
            &mut self.ws_trunk,
            MatRef::from_column_major_slice(&self.d_feat, nf, n),
            &mut self.seg.grads,
        );
        SharedOut {
            sum_sq: 0.0,
            policy_loss: sur.loss,
            value_loss,
            approx_kl: sur.approx_kl,
            clip_frac: sur.clip_frac,
        }
    }

    fn log_std(&self) -> &[f64] {
        &self.seg.params[self.log_std.clone()]
    }
}

/// The shared network's minibatch step: one gradient of the combined loss, added from
/// `split`'s parts, and one optimiser step over the whole vector.
pub(super) struct SharedSteps<'a, 't> {
    side: SharedSide<'a>,
    c: &'a PpoConfig,
    optim: Optimiser,
    batch: Batch<'a>,
    mb: Minibatch,
    split: Split<'t>,
    part: Minibatch,
}

impl<'a, 't> SharedSteps<'a, 't> {
    /// The shared `agent` with Adam's `state` over its whole vector.
    pub(super) fn new(
        agent: &'a mut Agent,
        state: &'a mut AdamState,
        c: &'a PpoConfig,
        optim: Optimiser,
        batch: Batch<'a>,
        split: Split<'t>,
    ) -> Self {
        SharedSteps {
            side: SharedSide::new(agent, &mut state.m, &mut state.v),
            c,
            optim,
            batch,
            mb: Minibatch::default(),
            split,
            part: Minibatch::default(),
        }
    }
}

impl Steps for SharedSteps<'_, '_> {
    fn epoch(&mut self, _order: &std::sync::Arc<Vec<usize>>) {}

    fn step(&mut self, idx: &[usize], t: u64) -> Figures {
        let (mb, b) = (&mut self.mb, self.batch);
        mb.gather_all(b.rollout, idx, b.adv, b.ret);
        if self.c.norm_adv {
            normalize_advantages(&mut mb.adv);
        }
        let out = self
            .side
            .gradient_in_parts(mb, self.c, self.split, &mut self.part);
        let norm = self.optim.step(t, &[out.sum_sq], &mut [&mut self.side.seg]);
        Figures {
            policy_loss: out.policy_loss,
            value_loss: out.value_loss,
            entropy: gaussian::entropy(self.side.log_std()),
            approx_kl: out.approx_kl,
            clip_frac: out.clip_frac,
            grad_norm: norm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::{ActScratch, PolicyConfig};
    use crate::algo::ppo::loss::{clipped_surrogate, clipped_value_loss, value_loss};
    use crate::algo::rollout::Rollout;
    use crate::nn::Precision;
    use crate::rng::{Rng, Stream};

    /// A shared 3 → [5, 4] → 2 agent in f64 with random parameters (log-std near 0.3), and a
    /// 7-sample minibatch whose old log-probabilities and values are the agent's own moved by
    /// noise, so that some samples fall in the clipped branches of both losses.
    fn setup(seed: u64) -> (Agent, Minibatch) {
        let cfg = PolicyConfig {
            shared: true,
            hidden: vec![5, 4],
            ..PolicyConfig::default()
        };
        let (od, ad, n) = (3, 2, 7);
        let mut agent = Agent::new(&cfg, Precision::F64, od, ad, seed);
        let mut rng = Rng::new(seed, Stream::Init, 7);
        for p in agent.params.iter_mut() {
            *p = 0.6 * rng.normal();
        }
        for p in &mut agent.params[agent.log_std.clone()] {
            *p = 0.3 + 0.1 * rng.normal();
        }
        let mut normals = |k: usize, s: f64| (0..k).map(|_| s * rng.normal()).collect::<Vec<_>>();
        let obs = normals(od * n, 1.0);
        let actions = normals(ad * n, 1.0);
        let (adv, ret) = (normals(n, 1.0), normals(n, 1.0));
        let (noise_logp, noise_v) = (normals(n, 0.3), normals(n, 0.3));
        let (mean, values) = act(&agent, &agent.params, &obs);
        let logp: Vec<f64> = (0..n)
            .map(|j| {
                let m = &mean[j * ad..(j + 1) * ad];
                gaussian::log_prob_one(m, agent.log_std(), &actions[j * ad..(j + 1) * ad])
                    + noise_logp[j]
            })
            .collect();
        let r = Rollout {
            steps: n,
            envs: 1,
            obs,
            actions,
            logp,
            values: values.iter().zip(&noise_v).map(|(v, e)| v + e).collect(),
            ..Rollout::default()
        };
        let mut mb = Minibatch::default();
        mb.gather_all(&r, &(0..n).collect::<Vec<_>>(), &adv, &ret);
        (agent, mb)
    }

    /// Means `[A·B]` and values `[B]` of `obs` under `params`, through `Agent::act_batch`.
    fn act(agent: &Agent, params: &[f64], obs: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut a = agent.clone();
        a.params.copy_from_slice(params);
        let n = obs.len() / a.obs_dim();
        let (mut mean, mut values) = (vec![0.0; n * a.act_dim()], vec![0.0; n]);
        let x = MatRef::from_column_major_slice(obs, a.obs_dim(), n);
        a.act_batch(
            x,
            &vec![0; n],
            &mut ActScratch::default(),
            &mut mean,
            &mut values,
        );
        (mean, values)
    }

    /// The combined loss `L_clip + vf_coef·L_V − ent_coef·H`, computed from the agent's acting
    /// path (trunk, heads) and the loss functions, not from the side's passes.
    fn combined_loss(agent: &Agent, params: &[f64], mb: &Minibatch, c: &PpoConfig) -> f64 {
        let (ad, n) = (agent.act_dim(), mb.len());
        let (mean, values) = act(agent, params, &mb.obs);
        let log_std = &params[agent.log_std.clone()];
        let logp: Vec<f64> = (0..n)
            .map(|j| {
                let a = &mb.actions[j * ad..(j + 1) * ad];
                gaussian::log_prob_one(&mean[j * ad..(j + 1) * ad], log_std, a)
            })
            .collect();
        let mut g = vec![0.0; n];
        let sur = clipped_surrogate(&logp, &mb.logp, &mb.adv, c.clip, &mut g);
        let v = if c.clip_value {
            clipped_value_loss(&values, &mb.values, &mb.ret, c.clip, &mut g)
        } else {
            value_loss(&values, &mb.ret, &mut g)
        };
        sur.loss + c.vf_coef * v - c.ent_coef * gaussian::entropy(log_std)
    }

    /// The combined-loss gradient through the shared trunk against central differences of
    /// [`combined_loss`] for every parameter (trunk, both heads, log-std), with the clipped and
    /// the plain value loss and an entropy bonus. Step h = 1e-6; tolerance
    /// |fd − an| / max(|fd|, |an|, 1e-2) < 1e-6, as the MLP's own check. The minibatch has
    /// samples in both branches of the surrogate and of the clipped value loss.
    #[test]
    fn combined_gradient_matches_finite_differences() {
        for clip_value in [true, false] {
            let c = PpoConfig {
                clip_value,
                ent_coef: 0.01,
                vf_coef: 0.5,
                ..PpoConfig::default()
            };
            let (mut agent, mb) = setup(4);
            let params = agent.params.clone();
            let n_params = params.len();
            let (mut m, mut v) = (vec![0.0; n_params], vec![0.0; n_params]);
            let snapshot = agent.clone();
            let mut side = SharedSide::new(&mut agent, &mut m, &mut v);
            let out = side.gradient(&mb, &c);
            assert!(out.clip_frac > 0.0 && out.clip_frac < 1.0, "both branches");
            let grads = side.seg.grads.clone();
            let loss = combined_loss(&snapshot, &params, &mb, &c);
            let want = out.policy_loss + c.vf_coef * out.value_loss
                - c.ent_coef * gaussian::entropy(snapshot.log_std());
            assert!((loss - want).abs() < 1e-12, "loss {loss} vs {want}");
            let h = 1e-6;
            let rel = |fd: f64, an: f64| (fd - an).abs() / fd.abs().max(an.abs()).max(1e-2);
            for p in 0..n_params {
                let (mut plus, mut minus) = (params.clone(), params.clone());
                plus[p] += h;
                minus[p] -= h;
                let fd = (combined_loss(&snapshot, &plus, &mb, &c)
                    - combined_loss(&snapshot, &minus, &mb, &c))
                    / (2.0 * h);
                let seg = snapshot.layout.segments().find(|s| s.range().contains(&p));
                assert!(
                    rel(fd, grads[p]) < 1e-6,
                    "clip_value {clip_value}, param {p} ({}): fd {fd} vs {}",
                    seg.unwrap().name,
                    grads[p]
                );
            }
            // The trunk learns from both heads: without the value loss its gradient changes.
            let trunk = snapshot.trunk.as_ref().unwrap().param_range();
            let (mut m, mut v) = (vec![0.0; n_params], vec![0.0; n_params]);
            let mut agent = snapshot.clone();
            let mut side = SharedSide::new(&mut agent, &mut m, &mut v);
            side.gradient(&mb, &PpoConfig { vf_coef: 0.0, ..c });
            assert!(trunk.clone().any(|i| side.seg.grads[i] != grads[i]));
            assert!(grads[trunk].iter().all(|g| g.is_finite()));
        }
    }

    /// The combined gradient added up from 2 or 3 parts of the 7-sample minibatch (`[run]
    /// shards`) is the whole minibatch's, to rounding, entropy bonus counted once.
    #[test]
    fn a_gradient_in_parts_is_the_whole_minibatch_gradient() {
        let c = PpoConfig {
            ent_coef: 0.01,
            ..PpoConfig::default()
        };
        let (agent, mb) = setup(5);
        let n_params = agent.params.len();
        let gradient = |shards: usize| {
            let mut agent = agent.clone();
            let (mut m, mut v) = (vec![0.0; n_params], vec![0.0; n_params]);
            let mut side = SharedSide::new(&mut agent, &mut m, &mut v);
            let o = side.gradient_in_parts(&mb, &c, Split::here(shards), &mut Minibatch::default());
            let figures = [
                o.sum_sq,
                o.policy_loss,
                o.value_loss,
                o.approx_kl,
                o.clip_frac,
            ];
            (side.seg.grads.clone(), figures)
        };
        let (whole, f1) = gradient(1);
        for shards in [2, 3] {
            let (g, f) = gradient(shards);
            for (i, (x, y)) in whole.iter().chain(&f1).zip(g.iter().chain(&f)).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-12 * (1.0 + x.abs()),
                    "{shards} parts, [{i}]: {x} vs {y}"
                );
            }
        }
    }
}
