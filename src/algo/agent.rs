//! The actor-critic: a Gaussian policy with a state-independent log-std and a separate value
//! network, all parameters in one flat vector. The policy mean is an MLP, or for
//! `[policy] kind = "linear"` the same code with no hidden layer: `μ = W x̄ + b`.

use std::ops::Range;

use faer::MatRef;

use crate::config::PolicyConfig;
use crate::nn::{Mlp, MlpScratch, MlpWorkspace, ParamLayout, Precision};
use crate::rng::{Rng, Stream};

/// Architecture and parameter locations; the parameters themselves are `Agent::params`.
#[derive(Clone, Debug)]
pub struct Agent {
    pub layout: ParamLayout,
    pub policy: Mlp,
    pub value: Mlp,
    /// Where the log-std vector `[act_dim]` lives.
    pub log_std: Range<usize>,
    /// The flat parameter vector: policy mean network, log-std, value network.
    pub params: Vec<f64>,
}

impl Agent {
    /// Builds the networks for `obs_dim → act_dim` and initialises them from `(seed, Init)`:
    /// orthogonal weights with gain √2 on hidden layers, 0.01 on the policy head, 1 on the
    /// value head, zero biases, log-std at `cfg.log_std_init`. Both networks compute in
    /// `precision`.
    pub fn new(
        cfg: &PolicyConfig,
        precision: Precision,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
    ) -> Agent {
        let act = cfg.activation;
        let mut layout = ParamLayout::new();
        let sizes = |hidden: &[usize], out: usize| {
            std::iter::once(obs_dim)
                .chain(hidden.iter().copied())
                .chain(std::iter::once(out))
                .collect::<Vec<_>>()
        };
        let policy = Mlp::new(
            "policy",
            &sizes(cfg.mean_hidden(), act_dim),
            act,
            &mut layout,
        )
        .with_precision(precision);
        let log_std = layout.push("policy.log_std", &[act_dim]);
        let value = Mlp::new("value", &sizes(&cfg.value_hidden, 1), act, &mut layout)
            .with_precision(precision);
        let mut params = layout.zeros();
        let mut rng = Rng::new(seed, Stream::Init, 0);
        let root2 = std::f64::consts::SQRT_2;
        policy.init_orthogonal(&mut params, &mut rng, root2, 0.01);
        value.init_orthogonal(&mut params, &mut rng, root2, 1.0);
        params[log_std.clone()].fill(cfg.log_std_init);
        Agent {
            layout,
            policy,
            value,
            log_std,
            params,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.policy.n_in()
    }
    pub fn act_dim(&self) -> usize {
        self.policy.n_out()
    }
    /// The log-std vector `[act_dim]`.
    pub fn log_std(&self) -> &[f64] {
        &self.params[self.log_std.clone()]
    }
    /// The range of the policy's parameters (mean network and log-std, contiguous).
    pub fn policy_range(&self) -> Range<usize> {
        self.policy.param_range().start..self.log_std.end
    }
}

/// Reusable buffers for acting: one workspace per network.
#[derive(Default)]
pub struct ActScratch {
    pub policy: MlpWorkspace,
    pub value: MlpWorkspace,
    pub one: MlpScratch,
}

impl Agent {
    /// Policy means `[act_dim, B]` into `mean` (column-major) and values `[B]` into `values`,
    /// for normalised observations `obs` `[obs_dim, B]`.
    pub fn act_batch(
        &self,
        obs: MatRef<'_, f64>,
        s: &mut ActScratch,
        mean: &mut [f64],
        values: &mut [f64],
    ) {
        let m = self.policy.forward(&self.params, obs, &mut s.policy);
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                mean[j * m.nrows() + i] = m[(i, j)];
            }
        }
        let v = self.value.forward(&self.params, obs, &mut s.value);
        for (j, out) in values.iter_mut().enumerate().take(v.ncols()) {
            *out = v[(0, j)];
        }
    }

    /// Values `[B]` of normalised observations `[obs_dim, B]`.
    pub fn values(&self, obs: MatRef<'_, f64>, s: &mut ActScratch, values: &mut [f64]) {
        let v = self.value.forward(&self.params, obs, &mut s.value);
        for (j, out) in values.iter_mut().enumerate().take(v.ncols()) {
            *out = v[(0, j)];
        }
    }

    /// The deterministic action (the policy mean) for one normalised observation.
    pub fn mean_action(&self, obs: &[f64], s: &mut ActScratch, out: &mut [f64]) {
        self.policy.forward_one(&self.params, obs, out, &mut s.one);
    }
}
