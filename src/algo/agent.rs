//! The actor-critic: a Gaussian policy with a state-independent log-std and a value function,
//! all parameters in one flat vector. The policy mean is an MLP, or for
//! `[policy] kind = "linear"` the same code with no hidden layer: `μ = W x̄ + b`.
//!
//! Both networks read the agent's *features* of the normalised observation. By default
//! (separate networks) the features are the observation itself, and the mean and value networks
//! each have their own hidden layers. With `[policy] shared = true` (the consolidated
//! actor-critic of Liu & Arel 2007, `docs/shared.md`) a trunk of the `hidden` layers computes
//! the features, and the mean and the value are one linear layer each on top of it.

use std::ops::Range;

use faer::MatRef;

use serde::{Deserialize, Serialize};

use crate::check::{finite, Invalid};
use crate::nn::{Activation, Mlp, MlpWorkspace, ParamLayout, Precision};
use crate::rng::{Rng, Stream};

use super::gait::Gait;

/// The policy's mean function.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum PolicyKind {
    /// An MLP with the `hidden` layers.
    #[default]
    Mlp,
    /// `μ = W x̄ + b` on the normalised observation (an MLP with no hidden layer).
    Linear,
    /// A periodic gait controller of 20 parameters ([`super::gait`]); learned by `algo = "fd"`
    /// only, with `normalize_obs = false`.
    Gait,
}

/// `[policy]`: the networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct PolicyConfig {
    /// The mean function: "mlp" (default), "linear" (which ignores `hidden`) or "gait" (a
    /// periodic gait controller for `algo = "fd"`, see docs/fd.md).
    pub kind: PolicyKind,
    /// Hidden layer widths of the policy mean network, or of the shared trunk. Default [64, 64].
    pub hidden: Vec<usize>,
    /// Hidden layer widths of the value network. Left out: [64, 64] for separate networks
    /// (a planned config of separate networks always has it set); refused with `shared`, whose
    /// value head reads the trunk.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value_hidden: Option<Vec<usize>>,
    /// One network for actor and critic (Liu & Arel 2007): a trunk of the `hidden` layers with a
    /// linear mean head and a linear value head, trained by PPO's combined loss. PPO only, needs
    /// `kind = "mlp"`. Default false (separate networks).
    pub shared: bool,
    /// Hidden activation: "tanh" (default) or "relu".
    pub activation: Activation,
    /// Initial log standard deviation of the Gaussian policy, in [-20, 5]. Default 0.0.
    pub log_std_init: f64,
    /// Running mean/std observation normalisation (clipped to ±10), saved with the policy.
    /// Default true.
    pub normalize_obs: bool,
    /// What the networks compute in: "f32" or "f64" (parameters, optimiser state and
    /// checkpoints are f64 either way). Left out, the learner chooses: "f32" for PPO (what
    /// PyTorch trains in, twice as fast here), "f64" for NAC (its solvers work with small
    /// differences of Fisher-vector products). A planned config always has it set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision: Option<Precision>,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            kind: PolicyKind::Mlp,
            hidden: vec![64, 64],
            value_hidden: None,
            shared: false,
            activation: Activation::Tanh,
            log_std_init: 0.0,
            normalize_obs: true,
            precision: None,
        }
    }
}

/// `[policy] value_hidden` when left out.
const DEFAULT_VALUE_HIDDEN: [usize; 2] = [64, 64];

impl PolicyConfig {
    /// Hidden widths of the separate value network (the default when left out).
    pub(crate) fn value_hidden(&self) -> &[usize] {
        self.value_hidden
            .as_deref()
            .unwrap_or(&DEFAULT_VALUE_HIDDEN)
    }

    /// Writes the default `value_hidden` into a config of separate networks that left it out,
    /// so that the resolved config records it.
    pub(crate) fn resolve(&mut self) {
        if !self.shared && self.value_hidden.is_none() {
            self.value_hidden = Some(DEFAULT_VALUE_HIDDEN.to_vec());
        }
    }

    /// Hidden widths of the mean network as built: none for the linear policy.
    pub(crate) fn mean_hidden(&self) -> &[usize] {
        match self.kind {
            PolicyKind::Mlp => &self.hidden,
            PolicyKind::Linear | PolicyKind::Gait => &[],
        }
    }

    /// Policy parameters `n_θ` (mean network and log-std) for these observation and action sizes.
    pub(crate) fn policy_params(&self, obs_dim: usize, act_dim: usize) -> usize {
        let sizes: Vec<usize> = std::iter::once(obs_dim)
            .chain(self.mean_hidden().iter().copied())
            .chain(std::iter::once(act_dim))
            .collect();
        sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum::<usize>() + act_dim
    }

    /// Parameters of the whole agent (policy, log-std and value network) and the summed
    /// widths of its layers, inputs and outputs included: what its memory scales with.
    pub(crate) fn agent_size(&self, obs_dim: usize, act_dim: usize) -> (usize, usize) {
        let layers =
            |sizes: Vec<usize>| -> usize { sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum() };
        let (value, value_widths) = if self.shared {
            // One linear value head on the trunk's last layer.
            (layers(vec![*self.hidden.last().unwrap_or(&obs_dim), 1]), 1)
        } else {
            let sizes: Vec<usize> = std::iter::once(obs_dim)
                .chain(self.value_hidden().iter().copied())
                .chain(std::iter::once(1))
                .collect();
            (
                layers(sizes),
                self.value_hidden().iter().sum::<usize>() + obs_dim + 1,
            )
        };
        let widths = self.mean_hidden().iter().sum::<usize>() + value_widths + obs_dim + act_dim;
        (self.policy_params(obs_dim, act_dim) + value, widths)
    }

    /// A gait policy's requirements, if this config asks for one: a policy search to learn it
    /// (`fd`: `algo = "fd"`), raw observations, and the planar walker's observation layout.
    pub(crate) fn check_gait(
        &self,
        fd: bool,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<(), Invalid> {
        if self.kind != PolicyKind::Gait {
            return Ok(());
        }
        if !fd {
            return Err(Invalid::new(
                "policy.kind",
                "the gait controller has no gradient: only the policy search learns it",
            )
            .hint(
                "set algo = \"fd\" (see configs/fd-gait.toml), or kind = \"linear\" or \"mlp\"",
            ));
        }
        if self.normalize_obs {
            return Err(Invalid::new(
                "policy.normalize_obs",
                "the gait controller tracks joint angles in radians, so it needs raw observations",
            )
            .hint("set normalize_obs = false"));
        }
        if obs_dim != 2 * act_dim + 5 {
            return Err(Invalid::new(
                "policy.kind",
                format!(
                    "the gait controller needs a planar walker with one hinge per actuator \
                     (2 × {act_dim} + 5 observations), this model gives {obs_dim}"
                ),
            )
            .hint("use the built-in walker, or kind = \"linear\""));
        }
        Ok(())
    }

    pub(crate) fn check(&self) -> Result<(), Invalid> {
        for (key, layers) in [
            ("policy.hidden", self.hidden.as_slice()),
            ("policy.value_hidden", self.value_hidden()),
        ] {
            if layers.len() > MAX_LAYERS {
                return Err(Invalid::new(
                    key,
                    format!("{} hidden layers; at most {MAX_LAYERS}", layers.len()),
                ));
            }
            if let Some(w) = layers.iter().find(|&&w| w == 0 || w > MAX_WIDTH) {
                return Err(Invalid::new(
                    key,
                    format!("layer widths must be in [1, {MAX_WIDTH}], got {w}"),
                ));
            }
        }
        if self.shared {
            if self.value_hidden.is_some() {
                return Err(Invalid::new(
                    "policy.value_hidden",
                    "a shared network has no value layers of its own: its value head is one \
                     linear layer on the trunk of policy.hidden",
                )
                .hint("remove value_hidden, or set shared = false for a separate value network"));
            }
            if self.kind != PolicyKind::Mlp || self.hidden.is_empty() {
                return Err(Invalid::new(
                    "policy.shared",
                    "a shared network needs a trunk to share: kind = \"mlp\" with at least \
                     one hidden layer",
                )
                .hint("set kind = \"mlp\" and hidden = [64, 64], or shared = false"));
            }
        }
        finite("policy.log_std_init", self.log_std_init)
            .map_err(|e| Invalid::new(e.key, "must be finite"))?;
        // Finite is not enough: e^1e300 is infinite at the first action (issue 28).
        if !(LOG_STD_INIT.0..=LOG_STD_INIT.1).contains(&self.log_std_init) {
            return Err(Invalid::new(
                "policy.log_std_init",
                format!(
                    "must be in [{}, {}] (a standard deviation of e^{} to e^{} ≈ 148 action \
                     units), got {:?}",
                    LOG_STD_INIT.0,
                    LOG_STD_INIT.1,
                    LOG_STD_INIT.0,
                    LOG_STD_INIT.1,
                    self.log_std_init
                ),
            )
            .hint("0.0 (a standard deviation of 1) is the usual start"));
        }
        Ok(())
    }
}

/// The range of `[policy] log_std_init`: wider than any policy needs, and every standard
/// deviation in it, its square and its inverse finite.
const LOG_STD_INIT: (f64, f64) = (-20.0, 5.0);

/// The most hidden layers a network may have.
const MAX_LAYERS: usize = 16;
/// The widest hidden layer.
const MAX_WIDTH: usize = 65_536;

/// Architecture and parameter locations; the parameters themselves are `Agent::params`.
#[derive(Clone, Debug)]
pub(crate) struct Agent {
    pub layout: ParamLayout,
    /// The shared trunk (`[policy] shared`): observation → features, every layer activated.
    /// `None` for separate networks, whose features are the observation itself.
    pub trunk: Option<Mlp>,
    /// The mean network on the features: the whole mean MLP, or the shared network's head.
    pub policy: Mlp,
    /// The value network on the features: the whole value MLP, or the shared network's head.
    pub value: Mlp,
    /// Where the log-std vector `[act_dim]` lives.
    pub log_std: Range<usize>,
    /// The flat parameter vector: [trunk,] policy mean network, log-std, value network (and
    /// the gait).
    pub params: Vec<f64>,
    /// `kind = "gait"`: the gait controller that replaces the mean network (which is then
    /// built but never read, as the value network is by a policy search).
    pub gait: Option<Gait>,
}

impl Agent {
    /// Builds the networks for `obs_dim → act_dim` and initialises them from `(seed, Init)`:
    /// orthogonal weights with gain √2 on hidden (and trunk) layers, 0.01 on the policy head, 1
    /// on the value head, zero biases, log-std at `cfg.log_std_init`. Layers draw in the order
    /// of the layout. Every network computes in `precision`.
    pub(crate) fn new(
        cfg: &PolicyConfig,
        precision: Precision,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
    ) -> Agent {
        let act = cfg.activation;
        let mut layout = ParamLayout::new();
        let chain = |n_in: usize, hidden: &[usize], out: usize| {
            std::iter::once(n_in)
                .chain(hidden.iter().copied())
                .chain(std::iter::once(out))
                .collect::<Vec<_>>()
        };
        let (trunk, features, mean_hidden, value_hidden) = if cfg.shared {
            let (&width, inner) = cfg.hidden.split_last().expect("checked: a shared trunk");
            let trunk = Mlp::new("trunk", &chain(obs_dim, inner, width), act, &mut layout)
                .with_precision(precision)
                .activated_output();
            (Some(trunk), width, &[][..], &[][..])
        } else {
            (None, obs_dim, cfg.mean_hidden(), cfg.value_hidden())
        };
        let policy = Mlp::new(
            "policy",
            &chain(features, mean_hidden, act_dim),
            act,
            &mut layout,
        )
        .with_precision(precision);
        let log_std = layout.push("policy.log_std", &[act_dim]);
        let value = Mlp::new("value", &chain(features, value_hidden, 1), act, &mut layout)
            .with_precision(precision);
        let mut params = layout.zeros();
        let mut rng = Rng::new(seed, Stream::Init, 0);
        let root2 = std::f64::consts::SQRT_2;
        if let Some(trunk) = &trunk {
            trunk.init_orthogonal(&mut params, &mut rng, root2, root2);
        }
        policy.init_orthogonal(&mut params, &mut rng, root2, 0.01);
        value.init_orthogonal(&mut params, &mut rng, root2, 1.0);
        params[log_std.clone()].fill(cfg.log_std_init);
        let gait = (cfg.kind == PolicyKind::Gait).then(|| Gait::new(act_dim, &mut layout));
        if let Some(g) = &gait {
            params.resize(layout.len(), 0.0);
            g.init(&mut params);
        }
        Agent {
            layout,
            trunk,
            policy,
            value,
            log_std,
            params,
            gait,
        }
    }

    pub(crate) fn obs_dim(&self) -> usize {
        self.trunk.as_ref().unwrap_or(&self.policy).n_in()
    }
    pub(crate) fn act_dim(&self) -> usize {
        self.policy.n_out()
    }
    /// The log-std vector `[act_dim]`.
    pub(crate) fn log_std(&self) -> &[f64] {
        &self.params[self.log_std.clone()]
    }
    /// The range of the policy's parameters (mean network and log-std, contiguous; with a
    /// shared trunk, the trunk too).
    pub(crate) fn policy_range(&self) -> Range<usize> {
        0..self.log_std.end
    }

    /// The layers from the observation to the mean action, as `(n_in, n_out, weight range,
    /// bias range)`: the trunk's then the head's when shared. Every layer but the last is
    /// activated.
    pub(crate) fn mean_layers(&self) -> Vec<(usize, usize, Range<usize>, Range<usize>)> {
        self.trunk
            .iter()
            .flat_map(Mlp::layer_ranges)
            .chain(self.policy.layer_ranges())
            .collect()
    }
    /// The parameters of the policy's mean (the mean network, or the gait): what a policy
    /// search moves.
    pub(crate) fn mean_range(&self) -> Range<usize> {
        match &self.gait {
            Some(g) => g.param_range(),
            None => self.policy.param_range(),
        }
    }
}

/// Reusable buffers for acting: one workspace per network.
#[derive(Default)]
pub(crate) struct ActScratch {
    pub trunk: MlpWorkspace,
    pub policy: MlpWorkspace,
    pub value: MlpWorkspace,
}

impl Agent {
    /// The features both networks read `[n_features, B]`: the trunk's output for a shared
    /// network (a view into `ws`), else `obs` itself.
    pub(crate) fn features<'a>(
        &self,
        obs: MatRef<'a, f64>,
        ws: &'a mut MlpWorkspace,
    ) -> MatRef<'a, f64> {
        match &self.trunk {
            Some(trunk) => trunk.forward(&self.params, obs, ws),
            None => obs,
        }
    }

    /// Policy means `[act_dim, B]` into `mean` (column-major) and values `[B]` into `values`,
    /// for normalised observations `obs` `[obs_dim, B]` that are `steps` `[B]` env steps into
    /// their episodes.
    pub(crate) fn act_batch(
        &self,
        obs: MatRef<'_, f64>,
        steps: &[usize],
        s: &mut ActScratch,
        mean: &mut [f64],
        values: &mut [f64],
    ) {
        if self.trunk.is_none() {
            self.means(&self.params, obs, steps, s, mean);
            let v = self.value.forward(&self.params, obs, &mut s.value);
            for (j, out) in values.iter_mut().enumerate().take(v.ncols()) {
                *out = v[(0, j)];
            }
            return;
        }
        // Shared: the trunk once, both heads on its output.
        let x = self.features(obs, &mut s.trunk);
        let m = self.policy.forward(&self.params, x, &mut s.policy);
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                mean[j * m.nrows() + i] = m[(i, j)];
            }
        }
        let v = self.value.forward(&self.params, x, &mut s.value);
        for (j, out) in values.iter_mut().enumerate().take(v.ncols()) {
            *out = v[(0, j)];
        }
    }

    /// The policy means `[act_dim, B]` (column-major) under the parameter vector `params`
    /// (laid out as [`Agent::params`]), for normalised observations `obs` `[obs_dim, B]` that
    /// are `steps` `[B]` env steps into their episodes.
    pub(crate) fn means(
        &self,
        params: &[f64],
        obs: MatRef<'_, f64>,
        steps: &[usize],
        s: &mut ActScratch,
        mean: &mut [f64],
    ) {
        if let Some(g) = &self.gait {
            let (od, ad) = (obs.nrows(), self.act_dim());
            let mut x = vec![0.0; od];
            for j in 0..obs.ncols() {
                x.iter_mut().enumerate().for_each(|(i, v)| *v = obs[(i, j)]);
                g.act(params, &x, steps[j], &mut mean[j * ad..(j + 1) * ad]);
            }
            return;
        }
        let m = match &self.trunk {
            Some(trunk) => {
                let x = trunk.forward(params, obs, &mut s.trunk);
                self.policy.forward(params, x, &mut s.policy)
            }
            None => self.policy.forward(params, obs, &mut s.policy),
        };
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                mean[j * m.nrows() + i] = m[(i, j)];
            }
        }
    }

    /// Values `[B]` of normalised observations `[obs_dim, B]`.
    pub(crate) fn values(&self, obs: MatRef<'_, f64>, s: &mut ActScratch, values: &mut [f64]) {
        let x = self.features(obs, &mut s.trunk);
        let v = self.value.forward(&self.params, x, &mut s.value);
        for (j, out) in values.iter_mut().enumerate().take(v.ncols()) {
            *out = v[(0, j)];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    fn shared(hidden: &[usize]) -> PolicyConfig {
        PolicyConfig {
            shared: true,
            hidden: hidden.to_vec(),
            ..PolicyConfig::default()
        }
    }

    /// A shared agent's layout is the trunk, then the mean head, the log-std and the value
    /// head, each head one layer on the last trunk width; its parameter count is that sum.
    #[test]
    fn shared_layout_is_a_trunk_and_two_heads() {
        let agent = Agent::new(&shared(&[64, 32]), Precision::F32, 17, 6, 1);
        let names: Vec<(&str, Vec<usize>)> = agent
            .layout
            .segments()
            .map(|s| (s.name.as_str(), s.shape.clone()))
            .collect();
        assert_eq!(
            names,
            [
                ("trunk.l0.weight", vec![64, 17]),
                ("trunk.l0.bias", vec![64]),
                ("trunk.l1.weight", vec![32, 64]),
                ("trunk.l1.bias", vec![32]),
                ("policy.l0.weight", vec![6, 32]),
                ("policy.l0.bias", vec![6]),
                ("policy.log_std", vec![6]),
                ("value.l0.weight", vec![1, 32]),
                ("value.l0.bias", vec![1]),
            ]
        );
        assert_eq!(agent.params.len(), 18 * 64 + 65 * 32 + 33 * 6 + 6 + 33);
        assert_eq!((agent.obs_dim(), agent.act_dim()), (17, 6));
        // Separate networks keep their layout: no trunk, policy from 0.
        let sep = Agent::new(&PolicyConfig::default(), Precision::F32, 17, 6, 1);
        assert!(sep.trunk.is_none());
        assert_eq!(
            sep.layout.segments().next().unwrap().name,
            "policy.l0.weight"
        );
        assert_eq!(sep.params.len(), 5708 + 5377);
    }

    /// The shared network's mean is the plain MLP of its `mean_layers` (what `walker export`
    /// writes): the same layer chain as one 17-64-32-6 network gives the same bits as acting,
    /// in both precisions; its values are the value head on the trunk's features.
    #[test]
    fn shared_mean_is_the_mlp_of_its_mean_layers() {
        for precision in [Precision::F32, Precision::F64] {
            let agent = Agent::new(&shared(&[64, 32]), precision, 17, 6, 2);
            let mut layout = ParamLayout::new();
            let plain = Mlp::new("p", &[17, 64, 32, 6], Activation::Tanh, &mut layout)
                .with_precision(precision);
            let mut flat = Vec::new();
            for (_, _, w, b) in agent.mean_layers() {
                flat.extend_from_slice(&agent.params[w]);
                flat.extend_from_slice(&agent.params[b]);
            }
            assert_eq!(flat.len(), layout.len());
            let mut rng = Rng::new(5, Stream::Init, 3);
            let n = 9;
            let obs = Mat::from_fn(17, n, |_, _| rng.normal());
            let (mut mean, mut values) = (vec![0.0; 6 * n], vec![0.0; n]);
            let mut s = ActScratch::default();
            agent.act_batch(obs.as_ref(), &[0; 9], &mut s, &mut mean, &mut values);
            let mut ws = MlpWorkspace::new();
            let want = plain.forward(&flat, obs.as_ref(), &mut ws);
            for j in 0..n {
                for i in 0..6 {
                    assert_eq!(mean[j * 6 + i].to_bits(), want[(i, j)].to_bits());
                }
            }
            assert!(mean.iter().any(|&m| m != 0.0));
            let feat = agent
                .trunk
                .as_ref()
                .unwrap()
                .forward(&agent.params, obs.as_ref(), &mut ws);
            let v = agent
                .value
                .forward(&agent.params, feat, &mut s.value)
                .to_owned();
            let mut only = vec![0.0; n];
            agent.values(obs.as_ref(), &mut ActScratch::default(), &mut only);
            for j in 0..n {
                assert_eq!(values[j].to_bits(), v[(0, j)].to_bits());
                assert_eq!(only[j].to_bits(), values[j].to_bits());
            }
        }
    }

    /// `shared` refuses a value network of its own and a policy without a trunk, naming the
    /// key; `value_hidden` left out resolves to 64-64 for separate networks only.
    #[test]
    fn shared_config_checks() {
        assert!(shared(&[64, 64]).check().is_ok());
        let e = PolicyConfig {
            value_hidden: Some(vec![64, 64]),
            ..shared(&[64, 64])
        }
        .check()
        .unwrap_err();
        assert_eq!(e.key, "policy.value_hidden");
        for cfg in [
            shared(&[]),
            PolicyConfig {
                kind: PolicyKind::Linear,
                ..shared(&[64])
            },
        ] {
            assert_eq!(cfg.check().unwrap_err().key, "policy.shared");
        }
        let (mut sep, mut sh) = (PolicyConfig::default(), shared(&[8]));
        sep.resolve();
        sh.resolve();
        assert_eq!(sep.value_hidden, Some(vec![64, 64]));
        assert_eq!(sh.value_hidden, None);
    }
}
