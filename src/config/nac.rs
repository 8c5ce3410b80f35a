//! `[nac]`: the Natural Actor-Critic's knobs (`notes/nac.md` §10), and their checks.
//!
//! Three estimators of the natural gradient share the section: `variant = "cg"` (NAC-CG, §5:
//! GAE advantages from a critic, the compatible least-squares problem solved by conjugate
//! gradient), `"lstd"` (NAC-LSTD-Q(λ), §3: Peters et al.'s critic on `[φ(x); ψ(x, u)]`) and
//! `"episodic"` (eNAC, §4: returns regressed on summed scores). Each subsection configures one of
//! them: `[nac.cg]`, `[nac.lstdq]`, `[nac.episodic]`; `[nac.basis]` is the state basis φ used by
//! `lstd`, by `cg` with `critic = "lstd"` and by `episodic` with `start_features = true`.

use serde::{Deserialize, Serialize};

/// Which estimator of the natural gradient `w = F⁻¹∇J`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NacVariant {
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
pub enum StepRuleKind {
    /// `α = sqrt(2·kl_target / wᵀFw)`.
    #[default]
    Kl,
    /// `α = lr`.
    Fixed,
}

/// Which Fisher matrix the CG solve multiplies by (§5.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FisherKind {
    /// The action expectation in closed form, `F̄ = mean Jᵀ diag(1/σ²) J ⊕ 2I`.
    #[default]
    Analytic,
    /// The literal compatible normal equations, `F̂ = mean ψψᵀ`.
    Sampled,
}

/// The state-value critic that NAC-CG's advantages come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriticKind {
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
pub enum LstdUpdate {
    /// After every batch.
    #[default]
    Batch,
    /// When successive estimates of `w` agree within `angle_deg` (§3.3), or at the cap.
    Angle,
}

/// The state basis family (§6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BasisKindConfig {
    /// `[1, x̄]` (plus time features).
    Linear,
    /// `[1, x̄, x̄_i x̄_j]` (plus time features).
    Quadratic,
    /// `[1, x̄, sin(pᵢᵀx̄/ν + cᵢ)]` (plus time features).
    #[default]
    Rff,
}

/// `rff_bandwidth`: `"auto"` or a number.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "BandwidthRepr", into = "BandwidthRepr")]
pub enum RffBandwidth {
    /// The mean pairwise distance of the first batch's normalised observations.
    #[default]
    Auto,
    /// A fixed ν.
    Fixed(f64),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum BandwidthRepr {
    Number(f64),
    Name(String),
}

impl TryFrom<BandwidthRepr> for RffBandwidth {
    type Error = String;
    fn try_from(r: BandwidthRepr) -> Result<Self, String> {
        match r {
            BandwidthRepr::Number(v) => Ok(RffBandwidth::Fixed(v)),
            BandwidthRepr::Name(s) if s == "auto" => Ok(RffBandwidth::Auto),
            BandwidthRepr::Name(s) => Err(format!(
                "rff_bandwidth must be \"auto\" or a number > 0, got {s:?}"
            )),
        }
    }
}

impl From<RffBandwidth> for BandwidthRepr {
    fn from(b: RffBandwidth) -> Self {
        match b {
            RffBandwidth::Auto => BandwidthRepr::Name("auto".into()),
            RffBandwidth::Fixed(v) => BandwidthRepr::Number(v),
        }
    }
}

/// `[nac]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NacConfig {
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
pub struct NacCgConfig {
    /// "analytic" (default) or "sampled".
    pub fisher: FisherKind,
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
            fisher: FisherKind::Analytic,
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
pub struct NacLstdqConfig {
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
pub struct NacEpisodicConfig {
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
pub struct NacBasisConfig {
    /// "linear", "quadratic" or "rff" (default).
    pub kind: BasisKindConfig,
    /// Random Fourier features for kind = "rff". Default 256.
    pub rff_features: usize,
    /// ν: "auto" (default) or a number > 0.
    pub rff_bandwidth: RffBandwidth,
    /// Append τ, τ², τ³ with τ = t / max_episode_steps. Default true.
    pub time_features: bool,
    /// Seed of the random features. Default 12345.
    pub seed: u64,
}

impl Default for NacBasisConfig {
    fn default() -> Self {
        NacBasisConfig {
            kind: BasisKindConfig::Rff,
            rff_features: 256,
            rff_bandwidth: RffBandwidth::Auto,
            time_features: true,
            seed: 12345,
        }
    }
}

impl NacBasisConfig {
    /// Number of features `m` for observations of length `obs_dim`.
    pub fn dim(&self, obs_dim: usize) -> usize {
        let base = 1 + obs_dim + if self.time_features { 3 } else { 0 };
        base + match self.kind {
            BasisKindConfig::Linear => 0,
            BasisKindConfig::Quadratic => obs_dim * (obs_dim + 1) / 2,
            BasisKindConfig::Rff => self.rff_features,
        }
    }
}

/// The largest `d = n_θ + m` dense LSTD-Q is allowed (§3.8, §10): A is `d × d`.
pub const MAX_LSTD_DIM: usize = 2000;

/// A failed check: `(section, key, reason)`.
pub type Failure = (&'static str, &'static str, String);

fn positive(section: &'static str, key: &'static str, v: f64) -> Result<(), Failure> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err((
            section,
            key,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

fn non_negative(section: &'static str, key: &'static str, v: f64) -> Result<(), Failure> {
    if v >= 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err((
            section,
            key,
            format!("must be a finite number ≥ 0, got {v}"),
        ))
    }
}

fn unit(section: &'static str, key: &'static str, v: f64) -> Result<(), Failure> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err((section, key, format!("must be in [0, 1], got {v}")))
    }
}

fn at_least_one(section: &'static str, key: &'static str, v: usize) -> Result<(), Failure> {
    if v >= 1 {
        Ok(())
    } else {
        Err((section, key, "must be at least 1".into()))
    }
}

/// What the checks need to know beyond `[nac]`.
pub struct NacContext {
    pub envs: usize,
    /// Policy parameters `n_θ` (mean network and log-std), when the env's sizes are known.
    pub policy_params: Option<usize>,
    pub obs_dim: Option<usize>,
    pub log_std_init: f64,
    /// Whether the policy is linear (for the suggestions in messages).
    pub linear: bool,
}

impl NacConfig {
    /// Checks every key once; a failure names its section and key and says what to use instead.
    pub fn check(&self, cx: &NacContext) -> Result<(), Failure> {
        at_least_one("nac", "steps_per_env", self.steps_per_env)?;
        unit("nac", "gamma", self.gamma)?;
        if !(self.kl_target > 0.0 && self.kl_target.is_finite()) {
            return Err((
                "nac",
                "kl_target",
                format!(
                    "must be a finite number > 0 (the mean KL of one step; 0.01–0.05 is usual), \
                     got {}",
                    self.kl_target
                ),
            ));
        }
        positive("nac", "lr", self.lr)?;
        if self.max_backtracks > 60 {
            return Err((
                "nac",
                "max_backtracks",
                format!(
                    "must be at most 60 (each halves the step), got {}",
                    self.max_backtracks
                ),
            ));
        }
        if !self.log_std_min.is_finite() {
            return Err(("nac", "log_std_min", "must be finite".into()));
        }
        if cx.log_std_init < self.log_std_min {
            return Err((
                "nac",
                "log_std_min",
                format!(
                    "is {} but policy.log_std_init is {}: the floor must not be above the start",
                    self.log_std_min, cx.log_std_init
                ),
            ));
        }
        self.check_cg(cx)?;
        self.check_lstdq(cx)?;
        self.check_basis()?;
        self.check_variant(cx)
    }

    fn check_cg(&self, cx: &NacContext) -> Result<(), Failure> {
        let c = &self.cg;
        const S: &str = "nac.cg";
        if !(1..=200).contains(&c.iters) {
            return Err((S, "iters", format!("must be in 1..=200, got {}", c.iters)));
        }
        non_negative(S, "damping", c.damping)?;
        non_negative(S, "tol", c.tol)?;
        if !(c.fvp_subsample > 0.0 && c.fvp_subsample <= 1.0) {
            return Err((
                S,
                "fvp_subsample",
                format!("must be in (0, 1], got {}", c.fvp_subsample),
            ));
        }
        unit(S, "gae_lambda", c.gae_lambda)?;
        at_least_one(S, "value_epochs", c.value_epochs)?;
        positive(S, "value_lr", c.value_lr)?;
        at_least_one(S, "value_minibatches", c.value_minibatches)?;
        // Only NAC-CG with the value network cuts the batch into minibatches.
        let fits_value = self.variant == NacVariant::Cg && c.critic == CriticKind::Mlp;
        let batch = cx.envs * self.steps_per_env;
        if fits_value && !batch.is_multiple_of(c.value_minibatches) {
            return Err((
                S,
                "value_minibatches",
                format!(
                    "must divide the batch of {batch} steps (run.envs {} × nac.steps_per_env {}); \
                     try a divisor such as {}",
                    cx.envs,
                    self.steps_per_env,
                    super::nearest_divisor(batch, c.value_minibatches.max(1))
                ),
            ));
        }
        Ok(())
    }

    fn check_lstdq(&self, cx: &NacContext) -> Result<(), Failure> {
        let l = &self.lstdq;
        const S: &str = "nac.lstdq";
        if !(0.0..=1.0).contains(&l.trace_decay) {
            return Err((
                S,
                "trace_decay",
                format!(
                    "must be in [0, 1], got {} (it is Peters' λ_P = γ·λ, no γ factor applied)",
                    l.trace_decay
                ),
            ));
        }
        unit(S, "forget", l.forget)?;
        if !(l.angle_deg > 0.0 && l.angle_deg <= 180.0) {
            return Err((
                S,
                "angle_deg",
                format!("must be in (0, 180] degrees, got {}", l.angle_deg),
            ));
        }
        if l.check_every == 0 || !l.check_every.is_multiple_of(cx.envs) {
            return Err((
                S,
                "check_every",
                format!(
                    "must be a positive multiple of run.envs ({}), got {}",
                    cx.envs, l.check_every
                ),
            ));
        }
        if l.max_steps_between_updates < l.check_every {
            return Err((
                S,
                "max_steps_between_updates",
                format!(
                    "must be at least check_every ({}), got {}",
                    l.check_every, l.max_steps_between_updates
                ),
            ));
        }
        non_negative(S, "ridge", l.ridge)
    }

    fn check_basis(&self) -> Result<(), Failure> {
        let b = &self.basis;
        const S: &str = "nac.basis";
        if b.kind == BasisKindConfig::Rff && b.rff_features == 0 {
            return Err((
                S,
                "rff_features",
                "must be at least 1 for kind = \"rff\"".into(),
            ));
        }
        if let RffBandwidth::Fixed(v) = b.rff_bandwidth {
            positive(S, "rff_bandwidth", v)
                .map_err(|(s, k, r)| (s, k, format!("{r} (or \"auto\")")))?;
        }
        Ok(())
    }

    fn check_variant(&self, cx: &NacContext) -> Result<(), Failure> {
        let (Some(n), Some(o)) = (cx.policy_params, cx.obs_dim) else {
            return Ok(());
        };
        match self.variant {
            NacVariant::Cg => Ok(()),
            NacVariant::Lstd => {
                let m = self.basis.dim(o);
                let d = n + m;
                if d <= MAX_LSTD_DIM {
                    return Ok(());
                }
                let hint = if cx.linear {
                    "use a smaller [nac.basis] (fewer rff_features, or kind = \"linear\")"
                } else {
                    "use variant = \"cg\" (the same natural gradient, solved matrix-free), or \
                     [policy] kind = \"linear\" or smaller hidden layers"
                };
                Err((
                    "nac",
                    "variant",
                    format!(
                        "dense LSTD-Q solves for d = n_θ + m = {n} + {m} = {d} unknowns, more \
                         than the {MAX_LSTD_DIM} it allows (A alone would be {:.0} MB); {hint}",
                        (d * d * 8) as f64 / 1e6
                    ),
                ))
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
                Err((
                    "nac.episodic",
                    "episodes",
                    format!(
                        "is {} but eNAC regresses on n_θ + 1{} = {need} unknowns and needs at \
                         least that many episodes per update (2–5× in practice); raise it, or \
                         use variant = \"cg\"{}",
                        self.episodic.episodes,
                        if k > 0 { " + start features" } else { "" },
                        if cx.linear {
                            ""
                        } else {
                            " (or [policy] kind = \"linear\")"
                        }
                    ),
                ))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, Overrides, PolicyKind, NAC_CONFIG};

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

    /// `configs/nac.toml` writes out every key the resolved config has, and its `[nac]`
    /// values are the defaults documented on the structs.
    #[test]
    fn nac_toml_lists_every_key_and_the_defaults() {
        let cfg = Config::parse(NAC_CONFIG, "nac.toml").unwrap();
        assert_eq!(key_set(NAC_CONFIG), key_set(&cfg.to_toml()));
        assert_eq!(cfg.nac, NacConfig::default());
        let plan = cfg
            .plan(&Overrides::default(), NAC_CONFIG, "nac.toml")
            .unwrap();
        assert_eq!((plan.batch, plan.minibatch), (16384, 256));
        assert_eq!((plan.gamma, plan.steps_per_env), (0.995, 2048));
    }

    /// `configs/nac-linear.toml` is a valid plan: LSTD-Q on the linear policy, d = 114 + 277.
    #[test]
    fn nac_linear_toml_plans() {
        let text = include_str!("../../configs/nac-linear.toml");
        let cfg = Config::parse(text, "nac-linear.toml").unwrap();
        assert_eq!(cfg.policy.kind, PolicyKind::Linear);
        assert_eq!(cfg.policy.policy_params(17, 6), 114);
        assert_eq!(cfg.nac.basis.dim(17), 277);
        assert_eq!(cfg.nac.variant, NacVariant::Lstd);
        cfg.plan(&Overrides::default(), text, "nac-linear.toml")
            .unwrap();
    }

    /// Parameter counts of §1: 5 708 for the 64-64 MLP, 396 for 17-16-6, 114 for linear.
    #[test]
    fn policy_parameter_counts_match_the_note() {
        let mut p = crate::config::PolicyConfig::default();
        assert_eq!(p.policy_params(17, 6), 5708);
        p.hidden = vec![16];
        assert_eq!(p.policy_params(17, 6), 396);
        p.kind = PolicyKind::Linear;
        assert_eq!(p.policy_params(17, 6), 114);
    }
}
