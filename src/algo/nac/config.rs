//! `[nac]`: the Natural Actor-Critic's knobs (`docs/nac.md` §10), and their checks.
//!
//! Three estimators of the natural gradient share the section: `variant = "cg"` (NAC-CG, §5:
//! GAE advantages from a critic, the compatible least-squares problem solved by conjugate
//! gradient), `"lstd"` (NAC-LSTD-Q(λ), §3: Peters et al.'s critic on `[φ(x); ψ(x, u)]`) and
//! `"episodic"` (eNAC, §4: returns regressed on summed scores). Each subsection configures one of
//! them: `[nac.cg]`, `[nac.lstdq]`, `[nac.episodic]`; `[nac.basis]` is the state basis φ used by
//! `lstd`, by `cg` with `critic = "lstd"` and by `episodic` with `start_features = true`.

use serde::{Deserialize, Serialize};

use super::basis::{Bandwidth, BasisKind};
use super::policy::Fisher;
use crate::algo::agent::PolicyKind;
use crate::algo::LearnerContext;
use crate::check::{count, divides, non_negative, positive, shards_fit, unit, Invalid};

/// Which estimator of the natural gradient `w = F⁻¹∇J`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum NacVariant {
    /// NAC-CG: GAE advantages, `(F + ρI) w = ĝ` by conjugate gradient (§5). For the MLP.
    #[default]
    Cg,
    /// NAC-LSTD-Q(λ), the papers' algorithm (§3). For the linear policy and small MLPs.
    Lstd,
    /// Episodic NAC (§4). Needs more episodes per update than the policy has parameters.
    Episodic,
}

/// How the actor step length is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum StepRuleKind {
    /// `α = sqrt(2·kl_target / wᵀFw)`.
    #[default]
    Kl,
    /// `α = lr`.
    Fixed,
}

/// The state-value critic that NAC-CG's advantages come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum CriticKind {
    /// The value MLP of `[policy] value_hidden`, fitted to the λ-returns by minibatch Adam on
    /// the squared error (PPO's value code, without PPO's loss and gradient clipping).
    #[default]
    Mlp,
    /// LSTD(λ) on the `[nac.basis]` features, solved on each batch with `[nac.lstdq] ridge`.
    Lstd,
}

/// When NAC-LSTD-Q moves the actor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum LstdUpdate {
    /// After every batch.
    #[default]
    Batch,
    /// When successive estimates of `w` agree within `angle_deg` (§3.3), or at the cap.
    Angle,
}

/// `[nac]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct NacConfig {
    /// "cg" (default), "lstd" or "episodic".
    pub variant: NacVariant,
    /// Steps each env takes per update; the batch is `envs × steps_per_env`. Default 2048.
    pub steps_per_env: usize,
    /// Discount γ. Default 0.995.
    pub gamma: f64,
    /// Scale rewards by the running std of the discounted return (clipped ±10). Default true.
    pub normalize_reward: bool,
    /// "kl" (default): `α = sqrt(2·kl_target / wᵀFw)`; "fixed": `α = lr`.
    pub step_rule: StepRuleKind,
    /// Target mean KL of one step, δ. Default 0.03.
    pub kl_target: f64,
    /// The step size for `step_rule = "fixed"`. Default 0.05.
    pub lr: f64,
    /// Halve the step while the exact mean KL exceeds 1.5·kl_target, at most this often (0 keeps
    /// pure NPG). Default 0.
    pub max_backtracks: usize,
    /// Floor of the policy's log-std after each step. Default -3.0.
    pub log_std_min: f64,
    pub cg: NacCgConfig,
    pub lstdq: NacLstdqConfig,
    pub episodic: NacEpisodicConfig,
    pub basis: NacBasisConfig,
}

impl Default for NacConfig {
    fn default() -> Self {
        NacConfig {
            variant: NacVariant::Cg,
            steps_per_env: 2048,
            gamma: 0.995,
            normalize_reward: true,
            step_rule: StepRuleKind::Kl,
            kl_target: 0.03,
            lr: 0.05,
            max_backtracks: 0,
            log_std_min: -3.0,
            cg: NacCgConfig::default(),
            lstdq: NacLstdqConfig::default(),
            episodic: NacEpisodicConfig::default(),
            basis: NacBasisConfig::default(),
        }
    }
}

/// `[nac.cg]`: NAC-CG (§5), also the critic and advantages of the other variants' reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct NacCgConfig {
    /// "analytic" (default) or "sampled".
    pub fisher: Fisher,
    /// CG iterations at most. Default 10.
    pub iters: usize,
    /// ρ in `(F + ρI) w = ĝ`, absolute. Default 1e-3.
    pub damping: f64,
    /// Stop CG when `rᵀr < tol·ĝᵀĝ`. Default 1e-10.
    pub tol: f64,
    /// Fraction of the batch the Fisher-vector products average over (a fresh random subset
    /// each update). Default 0.25.
    pub fvp_subsample: f64,
    /// GAE λ. Default 0.97.
    pub gae_lambda: f64,
    /// Standardise the advantages over the batch. Default true.
    pub norm_adv: bool,
    /// "mlp" (default) or "lstd".
    pub critic: CriticKind,
    /// Passes of the value MLP over each batch. Default 3.
    pub value_epochs: usize,
    /// Minibatches per value epoch; must divide the batch (when the value network is fitted).
    /// Default 64.
    pub value_minibatches: usize,
    /// Adam learning rate of the value MLP. Default 1e-3.
    pub value_lr: f64,
}

impl Default for NacCgConfig {
    fn default() -> Self {
        NacCgConfig {
            fisher: Fisher::Analytic,
            iters: 10,
            damping: 1e-3,
            tol: 1e-10,
            fvp_subsample: 0.25,
            gae_lambda: 0.97,
            norm_adv: true,
            critic: CriticKind::Mlp,
            value_epochs: 3,
            value_minibatches: 64,
            value_lr: 1e-3,
        }
    }
}

/// `[nac.lstdq]`: NAC-LSTD-Q(λ) (§3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct NacLstdqConfig {
    /// Peters' trace decay λ_P, with no γ factor (Sutton's λ times γ). Default 0.94.
    pub trace_decay: f64,
    /// β: the statistics are multiplied by it after each actor update (0 forgets all). Default 0.
    pub forget: f64,
    /// "batch" (default): update after every batch; "angle": when w has converged in angle.
    pub update: LstdUpdate,
    /// ε of the angle test, degrees. Default 5.
    pub angle_deg: f64,
    /// h: w must agree with this many previous estimates and one more. Default 2.
    pub angle_window: usize,
    /// Env steps between solves of the angle test (a multiple of run.envs). Default 5000.
    pub check_every: usize,
    /// The actor moves at the latest after this many steps. Default 50000.
    pub max_steps_between_updates: usize,
    /// Ridge on A, relative to trace(|A|)/d. Default 1e-6.
    pub ridge: f64,
}

impl Default for NacLstdqConfig {
    fn default() -> Self {
        NacLstdqConfig {
            trace_decay: 0.94,
            forget: 0.0,
            update: LstdUpdate::Batch,
            angle_deg: 5.0,
            angle_window: 2,
            check_every: 5000,
            max_steps_between_updates: 50000,
            ridge: 1e-6,
        }
    }
}

/// `[nac.episodic]`: eNAC (§4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct NacEpisodicConfig {
    /// Complete episodes per actor update; at least one per regressor. Default 300.
    pub episodes: usize,
    /// Regress on φ(x₀) too (a state-dependent baseline; without the time features). Default false.
    pub start_features: bool,
}

impl Default for NacEpisodicConfig {
    fn default() -> Self {
        NacEpisodicConfig {
            episodes: 300,
            start_features: false,
        }
    }
}

/// `[nac.basis]`: the state basis `φ(x̄, τ)` (§6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct NacBasisConfig {
    /// "linear", "quadratic" or "rff" (default).
    pub kind: BasisKind,
    /// Random Fourier features for kind = "rff". Default 256.
    pub rff_features: usize,
    /// ν: "auto" (default) or a number > 0.
    pub rff_bandwidth: Bandwidth,
    /// Append τ, τ², τ³ with τ = t / max_episode_steps. Default true.
    pub time_features: bool,
    /// Seed of the random features. Default 12345.
    pub seed: u64,
}

impl Default for NacBasisConfig {
    fn default() -> Self {
        NacBasisConfig {
            kind: BasisKind::Rff,
            rff_features: 256,
            rff_bandwidth: Bandwidth::Auto,
            time_features: true,
            seed: 12345,
        }
    }
}

impl NacBasisConfig {
    /// Number of features `m` for observations of length `obs_dim`.
    pub(crate) fn dim(&self, obs_dim: usize) -> usize {
        let base = 1 + obs_dim + if self.time_features { 3 } else { 0 };
        base + match self.kind {
            BasisKind::Linear => 0,
            BasisKind::Quadratic => obs_dim * (obs_dim + 1) / 2,
            BasisKind::Rff => self.rff_features,
        }
    }
}

/// The largest `d = n_θ + m` dense LSTD-Q is allowed (§3.8, §10): A is `d × d`.
pub(crate) const MAX_LSTD_DIM: usize = 2000;

impl NacConfig {
    /// The step rule the `step_rule`, `kl_target` and `lr` keys describe.
    pub(crate) fn step_rule(&self) -> super::step::StepRule {
        use super::step::StepRule;
        match self.step_rule {
            StepRuleKind::Kl => StepRule::Kl {
                kl_target: self.kl_target,
            },
            StepRuleKind::Fixed => StepRule::Fixed { lr: self.lr },
        }
    }

    /// Checks every key once; a failure names its key and says what to use instead.
    pub(crate) fn check(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        if cx.policy.shared {
            // The natural gradient is over the policy's own parameters; a trunk shared with
            // the critic would put the critic's fit inside the Fisher metric.
            return Err(Invalid::new(
                "policy.shared",
                "NAC needs separate policy and value networks: its natural gradient and Fisher \
                 solve are over the policy's own parameters",
            )
            .hint("set shared = false, or algo = \"ppo\" for the shared network"));
        }
        count("nac.steps_per_env", self.steps_per_env as u64, 1_000_000)?;
        unit("nac.gamma", self.gamma)?;
        if !(self.kl_target > 0.0 && self.kl_target.is_finite()) {
            return Err(Invalid::new(
                "nac.kl_target",
                format!(
                    "must be a finite number > 0 (the mean KL of one step; 0.01–0.05 is usual), \
                     got {}",
                    self.kl_target
                ),
            ));
        }
        positive("nac.lr", self.lr)?;
        if self.max_backtracks > 60 {
            return Err(Invalid::new(
                "nac.max_backtracks",
                format!(
                    "must be at most 60 (each halves the step), got {}",
                    self.max_backtracks
                ),
            ));
        }
        if !self.log_std_min.is_finite() {
            return Err(Invalid::new("nac.log_std_min", "must be finite"));
        }
        if cx.policy.log_std_init < self.log_std_min {
            return Err(Invalid::new(
                "nac.log_std_min",
                format!(
                    "is {} but policy.log_std_init is {}: the floor must not be above the start",
                    self.log_std_min, cx.policy.log_std_init
                ),
            ));
        }
        self.check_cg(cx)?;
        self.check_lstdq(cx)?;
        self.check_basis()?;
        self.check_variant(cx)
    }

    fn check_cg(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        let c = &self.cg;
        if !(1..=200).contains(&c.iters) {
            return Err(Invalid::new(
                "nac.cg.iters",
                format!("must be in 1..=200, got {}", c.iters),
            ));
        }
        non_negative("nac.cg.damping", c.damping)?;
        non_negative("nac.cg.tol", c.tol)?;
        if !(c.fvp_subsample > 0.0 && c.fvp_subsample <= 1.0) {
            return Err(Invalid::new(
                "nac.cg.fvp_subsample",
                format!("must be in (0, 1], got {}", c.fvp_subsample),
            ));
        }
        unit("nac.cg.gae_lambda", c.gae_lambda)?;
        count("nac.cg.value_epochs", c.value_epochs as u64, 1_000)?;
        positive("nac.cg.value_lr", c.value_lr)?;
        count(
            "nac.cg.value_minibatches",
            c.value_minibatches as u64,
            1_000_000,
        )?;
        // Only NAC-CG with the value network cuts the batch into minibatches.
        if self.variant == NacVariant::Cg && c.critic == CriticKind::Mlp {
            divides(
                "nac.cg.value_minibatches",
                c.value_minibatches,
                cx.batch,
                &format!(
                    "run.envs {} × nac.steps_per_env {}",
                    cx.envs, self.steps_per_env
                ),
            )?;
            let minibatch = cx.batch / c.value_minibatches;
            shards_fit(
                cx.shards,
                minibatch,
                "a value minibatch",
                "nac.cg.value_minibatches",
            )?;
        }
        Ok(())
    }

    fn check_lstdq(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        let l = &self.lstdq;
        if !(0.0..=1.0).contains(&l.trace_decay) {
            return Err(Invalid::new(
                "nac.lstdq.trace_decay",
                format!(
                    "must be in [0, 1], got {} (it is Peters' λ_P = γ·λ, no γ factor applied)",
                    l.trace_decay
                ),
            ));
        }
        unit("nac.lstdq.forget", l.forget)?;
        if !(l.angle_deg > 0.0 && l.angle_deg <= 180.0) {
            return Err(Invalid::new(
                "nac.lstdq.angle_deg",
                format!("must be in (0, 180] degrees, got {}", l.angle_deg),
            ));
        }
        if l.check_every == 0 || !l.check_every.is_multiple_of(cx.envs) {
            return Err(Invalid::new(
                "nac.lstdq.check_every",
                format!(
                    "must be a positive multiple of run.envs ({}), got {}",
                    cx.envs, l.check_every
                ),
            ));
        }
        if l.max_steps_between_updates < l.check_every {
            return Err(Invalid::new(
                "nac.lstdq.max_steps_between_updates",
                format!(
                    "must be at least check_every ({}), got {}",
                    l.check_every, l.max_steps_between_updates
                ),
            ));
        }
        non_negative("nac.lstdq.ridge", l.ridge)
    }

    fn check_basis(&self) -> Result<(), Invalid> {
        let b = &self.basis;
        if b.kind == BasisKind::Rff && b.rff_features == 0 {
            return Err(Invalid::new(
                "nac.basis.rff_features",
                "must be at least 1 for kind = \"rff\"",
            ));
        }
        if let Bandwidth::Fixed(v) = b.rff_bandwidth {
            positive("nac.basis.rff_bandwidth", v)
                .map_err(|e| Invalid::new(e.key, format!("{} (or \"auto\")", e.reason)))?;
        }
        Ok(())
    }

    fn check_variant(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        let n = cx.policy.policy_params(cx.obs_dim, cx.act_dim);
        let o = cx.obs_dim;
        let linear = cx.policy.kind == PolicyKind::Linear;
        match self.variant {
            NacVariant::Cg => Ok(()),
            NacVariant::Lstd => {
                let m = self.basis.dim(o);
                let d = n + m;
                if d <= MAX_LSTD_DIM {
                    return Ok(());
                }
                let hint = if linear {
                    "use a smaller [nac.basis] (fewer rff_features, or kind = \"linear\")"
                } else {
                    "use variant = \"cg\" (the same natural gradient, solved matrix-free), or \
                     [policy] kind = \"linear\" or smaller hidden layers"
                };
                Err(Invalid::new(
                    "nac.variant",
                    format!(
                        "dense LSTD-Q solves for d = n_θ + m = {n} + {m} = {d} unknowns, more \
                         than the {MAX_LSTD_DIM} it allows (A alone would be {:.0} MB)",
                        (d * d * 8) as f64 / 1e6
                    ),
                )
                .hint(hint))
            }
            NacVariant::Episodic => {
                let k = if self.episodic.start_features {
                    self.basis.dim(o) - 1 - if self.basis.time_features { 3 } else { 0 }
                } else {
                    0
                };
                let need = n + 1 + k;
                if self.episodic.episodes >= need {
                    return Ok(());
                }
                Err(Invalid::new(
                    "nac.episodic.episodes",
                    format!(
                        "is {} but eNAC regresses on n_θ + 1{} = {need} unknowns and needs at \
                         least that many episodes per update (2–5× in practice)",
                        self.episodic.episodes,
                        if k > 0 { " + start features" } else { "" },
                    ),
                )
                .hint(format!(
                    "raise it, or use variant = \"cg\"{}",
                    if linear {
                        ""
                    } else {
                        " (or [policy] kind = \"linear\")"
                    }
                )))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{prepare, AlgoConfig, Config, Plan, RunHome, Source, NAC_CONFIG};

    /// Every key path of a TOML table, `section.sub.key`.
    fn keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
        for (k, v) in t {
            let path = format!("{prefix}{k}");
            match v {
                toml::Value::Table(sub) => keys(sub, &format!("{path}."), out),
                _ => out.push(path),
            }
        }
    }

    fn key_set(text: &str) -> Vec<String> {
        let mut out = Vec::new();
        keys(&text.parse().unwrap(), "", &mut out);
        out.sort();
        out
    }

    fn plan(text: &str, name: &str) -> Plan {
        let source = Source::text(text, name);
        prepare(source.parse().unwrap(), &source, RunHome::Fresh)
            .unwrap()
            .0
    }

    fn nac(c: &Config) -> &NacConfig {
        match &c.algo {
            AlgoConfig::Nac(n) => n,
            other => panic!("not NAC: {other:?}"),
        }
    }

    /// `configs/nac.toml` writes out every key the resolved config has, and its `[nac]`
    /// values are the defaults documented on the structs.
    #[test]
    fn nac_toml_lists_every_key_and_the_defaults() {
        let cfg = Source::text(NAC_CONFIG, "nac.toml").parse().unwrap();
        assert_eq!(key_set(NAC_CONFIG), key_set(&cfg.to_toml()));
        assert_eq!(nac(&cfg), &NacConfig::default());
        let plan = plan(NAC_CONFIG, "nac.toml");
        assert_eq!(plan.batch, 16384);
        assert_eq!((plan.gamma, plan.steps_per_env), (0.995, 2048));
    }

    /// `configs/nac-linear.toml` is a valid plan: LSTD-Q on the linear policy, d = 114 + 277.
    #[test]
    fn nac_linear_toml_plans() {
        let text = include_str!("../../../configs/nac-linear.toml");
        let plan = plan(text, "nac-linear.toml");
        let cfg = &plan.config;
        assert_eq!(cfg.policy.kind, PolicyKind::Linear);
        assert_eq!(cfg.policy.policy_params(17, 6), 114);
        assert_eq!(nac(cfg).basis.dim(17), 277);
        assert_eq!(nac(cfg).variant, NacVariant::Lstd);
    }

    /// Parameter counts of §1: 5 708 for the 64-64 MLP, 396 for 17-16-6, 114 for linear.
    #[test]
    fn policy_parameter_counts_match_the_docs() {
        let mut p = crate::config::PolicyConfig::default();
        assert_eq!(p.policy_params(17, 6), 5708);
        p.hidden = vec![16];
        assert_eq!(p.policy_params(17, 6), 396);
        p.kind = PolicyKind::Linear;
        assert_eq!(p.policy_params(17, 6), 114);
    }
}
