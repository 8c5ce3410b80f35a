//! The TOML run configuration: parsed once, checked once into a [`Plan`], never mutated.
//!
//! Every key has a default, so an empty file is a valid config (the built-in default is
//! `configs/ppo.toml`, compiled in). Unknown keys are errors. Errors name the file, the line,
//! the key and the reason.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::env::{EnvConfig, EnvSpec};

mod nac;
pub use nac::{
    BasisKindConfig, CriticKind, FisherKind, LstdUpdate, NacBasisConfig, NacCgConfig, NacConfig,
    NacEpisodicConfig, NacLstdqConfig, NacVariant, RffBandwidth, StepRuleKind, MAX_LSTD_DIM,
};

/// The built-in default config: the same text as `configs/ppo.toml`.
pub const DEFAULT_CONFIG: &str = include_str!("../configs/ppo.toml");
/// How the built-in config is named in messages.
pub const DEFAULT_CONFIG_NAME: &str = "<built-in configs/ppo.toml>";
/// The NAC-CG config for the MLP policy: the same text as `configs/nac.toml`.
pub const NAC_CONFIG: &str = include_str!("../configs/nac.toml");
/// How [`NAC_CONFIG`] is named in messages.
pub const NAC_CONFIG_NAME: &str = "<built-in configs/nac.toml>";

/// A config that cannot be used, with where and why.
#[derive(Debug, thiserror::Error)]
pub struct ConfigError {
    pub file: String,
    pub line: Option<usize>,
    pub key: Option<String>,
    pub reason: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "config {}", self.file)?;
        if let Some(l) = self.line {
            write!(f, ", line {l}")?;
        }
        if let Some(k) = &self.key {
            write!(f, ", key `{k}`")?;
        }
        write!(f, ": {}", self.reason)
    }
}

/// Which learner updates the policy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// Proximal policy optimisation (Schulman et al. 2017).
    #[default]
    Ppo,
    /// The Natural Actor-Critic (Peters, Vijayakumar & Schaal 2003; Peters & Schaal 2008).
    Nac,
}

/// The whole file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The learner: "ppo" or "nac".
    #[serde(default)]
    pub algo: Algo,
    #[serde(default)]
    pub run: RunConfig,
    #[serde(default)]
    pub env: EnvConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    /// The PPO learner's section (only with `algo = "ppo"`).
    #[serde(default)]
    pub ppo: PpoConfig,
    /// The NAC learner's section (only with `algo = "nac"`).
    #[serde(default)]
    pub nac: NacConfig,
}

/// `[run]`: how long, how wide, where to write.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Run name; the run directory is `<out>/<name>`. Default "walker-ppo".
    pub name: String,
    /// Directory that holds run directories. Default "runs".
    pub out: PathBuf,
    /// Seed of every random stream. Default 1.
    pub seed: u64,
    /// Env steps to train for (rounded up to whole updates). Default 1_000_000.
    pub total_steps: u64,
    /// Envs stepped in parallel. Default 8.
    pub envs: usize,
    /// Worker threads; 0 means one per core. Results do not depend on it. Default 0.
    pub threads: usize,
    /// Write a checkpoint every this many updates (0: only final and best). Default 50.
    pub checkpoint_every: u64,
    /// Episodes over which the "recent return" of the progress bar and metrics is averaged. Default 20.
    pub return_window: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            name: "walker-ppo".into(),
            out: "runs".into(),
            seed: 1,
            total_steps: 1_000_000,
            envs: 8,
            threads: 0,
            checkpoint_every: 50,
            return_window: 20,
        }
    }
}

/// The policy's mean function.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// An MLP with the `hidden` layers.
    #[default]
    Mlp,
    /// `μ = W x̄ + b` on the normalised observation (an MLP with no hidden layer).
    Linear,
}

/// `[policy]`: the networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// The mean function: "mlp" (default) or "linear" (which ignores `hidden`).
    pub kind: PolicyKind,
    /// Hidden layer widths of the policy mean network. Default [64, 64].
    pub hidden: Vec<usize>,
    /// Hidden layer widths of the value network. Default [64, 64].
    pub value_hidden: Vec<usize>,
    /// Hidden activation: "tanh" (default) or "relu".
    pub activation: Activation,
    /// Initial log standard deviation of the Gaussian policy. Default 0.0.
    pub log_std_init: f64,
    /// Running mean/std observation normalisation (clipped to ±10), saved with the policy.
    /// Default true.
    pub normalize_obs: bool,
    /// What the networks compute in: "f32" or "f64" (parameters, optimiser state and
    /// checkpoints are f64 either way). Left out, [`Config::plan`] picks "f32" for PPO (what
    /// PyTorch trains in, twice as fast here) and "f64" for NAC (its solvers work with small
    /// differences of Fisher-vector products); a config without a plan reads as "f64".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision: Option<Precision>,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            kind: PolicyKind::Mlp,
            hidden: vec![64, 64],
            value_hidden: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
            normalize_obs: true,
            precision: None,
        }
    }
}

impl PolicyConfig {
    /// The networks' precision: as set, or as [`Config::plan`] resolved it; "f64" if neither.
    pub fn precision(&self) -> crate::nn::Precision {
        match self.precision {
            Some(Precision::F32) => crate::nn::Precision::F32,
            Some(Precision::F64) | None => crate::nn::Precision::F64,
        }
    }

    /// Hidden widths of the mean network as built: none for the linear policy.
    pub fn mean_hidden(&self) -> &[usize] {
        match self.kind {
            PolicyKind::Mlp => &self.hidden,
            PolicyKind::Linear => &[],
        }
    }

    /// Policy parameters `n_θ` (mean network and log-std) for these observation and action sizes.
    pub fn policy_params(&self, obs_dim: usize, act_dim: usize) -> usize {
        let sizes: Vec<usize> = std::iter::once(obs_dim)
            .chain(self.mean_hidden().iter().copied())
            .chain(std::iter::once(act_dim))
            .collect();
        sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum::<usize>() + act_dim
    }
}

/// Hidden-layer nonlinearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Tanh,
    Relu,
}

/// Floating-point type of the networks' forward and backward passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    F32,
    F64,
}

/// `[ppo]`: the learner's knobs, with CleanRL's MuJoCo defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Steps each env takes per update; the batch is `envs × steps_per_env`. Default 256 (2048 in all).
    pub steps_per_env: usize,
    /// Passes over the batch per update. Default 10.
    pub epochs: usize,
    /// Minibatches per epoch; must divide the batch. Default 32.
    pub minibatches: usize,
    /// Adam learning rate. Default 3e-4.
    pub lr: f64,
    /// Anneal the learning rate linearly to 0 over the run. Default true.
    pub anneal_lr: bool,
    /// Adam epsilon. Default 1e-5.
    pub adam_eps: f64,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f64,
    /// Surrogate clip range ε. Default 0.2.
    pub clip: f64,
    /// Clip the value loss with the same ε. Default true.
    pub clip_value: bool,
    /// Entropy bonus coefficient. Default 0.0.
    pub ent_coef: f64,
    /// Value loss coefficient. Default 0.5.
    pub vf_coef: f64,
    /// Global gradient-norm clip (0 disables). Default 0.5.
    pub max_grad_norm: f64,
    /// Normalise advantages within each minibatch. Default true.
    pub norm_adv: bool,
    /// Scale rewards by the running std of the discounted return, clipped to ±10. Default true.
    pub normalize_reward: bool,
    /// Stop an update's epochs early once approx-KL exceeds this (0 disables). Default 0.
    pub target_kl: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            steps_per_env: 256,
            epochs: 10,
            minibatches: 32,
            lr: 3e-4,
            anneal_lr: true,
            adam_eps: 1e-5,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            clip_value: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            norm_adv: true,
            normalize_reward: true,
            target_kl: 0.0,
        }
    }
}

/// Overrides from the command line, applied before the config is checked.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub seed: Option<u64>,
    pub threads: Option<usize>,
    pub total_steps: Option<u64>,
    pub out: Option<PathBuf>,
    pub name: Option<String>,
    pub model: Option<PathBuf>,
}

/// The checked config plus everything derived from it. Derived values live only here.
#[derive(Clone, Debug)]
pub struct Plan {
    pub config: Config,
    pub env: EnvSpec,
    pub threads: usize,
    /// Steps each env takes per update (the learner's `steps_per_env`).
    pub steps_per_env: usize,
    /// Env steps per update: `envs × steps_per_env`.
    pub batch: usize,
    /// The learner's discount (also used by the reward scaler).
    pub gamma: f64,
    /// Whether rewards are scaled by the running std of the discounted return.
    pub normalize_reward: bool,
    pub minibatch: usize,
    pub updates: u64,
    pub run_dir: PathBuf,
}

impl Config {
    /// Reads and parses a config file.
    pub fn load(path: &Path) -> Result<(Config, String), ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: name.clone(),
            line: None,
            key: None,
            reason: format!("cannot read it: {e}"),
        })?;
        Ok((Config::parse(&text, &name)?, text))
    }

    /// Parses config text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of(text, s.start));
            ConfigError {
                file: file.to_string(),
                line,
                key: None,
                reason: e.message().trim().to_string(),
            }
        })
    }

    /// The learner's name as written in `algo`.
    pub fn algo_name(&self) -> &'static str {
        match self.algo {
            Algo::Ppo => "ppo",
            Algo::Nac => "nac",
        }
    }

    /// The config as TOML, every key of the selected learner written out, the other learner's
    /// section left out (the run directory's `config.toml`).
    pub fn to_toml(&self) -> String {
        /// The config in field order with only the selected learner's section.
        #[derive(Serialize)]
        struct Resolved<'a> {
            algo: Algo,
            run: &'a RunConfig,
            env: &'a EnvConfig,
            policy: &'a PolicyConfig,
            #[serde(skip_serializing_if = "Option::is_none")]
            ppo: Option<&'a PpoConfig>,
            #[serde(skip_serializing_if = "Option::is_none")]
            nac: Option<&'a NacConfig>,
        }
        let r = Resolved {
            algo: self.algo,
            run: &self.run,
            env: &self.env,
            policy: &self.policy,
            ppo: (self.algo == Algo::Ppo).then_some(&self.ppo),
            nac: (self.algo == Algo::Nac).then_some(&self.nac),
        };
        toml::to_string(&r).expect("a config always serialises")
    }

    /// Applies overrides, checks every value and derives the sizes.
    pub fn plan(mut self, o: &Overrides, text: &str, file: &str) -> Result<Plan, ConfigError> {
        let r = &mut self.run;
        if let Some(s) = o.seed {
            r.seed = s;
        }
        if let Some(t) = o.threads {
            r.threads = t;
        }
        if let Some(n) = o.total_steps {
            r.total_steps = n;
        }
        if let Some(out) = &o.out {
            r.out = out.clone();
        }
        if let Some(n) = &o.name {
            r.name = n.clone();
        }
        if let Some(m) = &o.model {
            self.env.model = Some(m.clone());
        }
        let fail = |section: &str, key: &str, reason: String| ConfigError {
            file: file.to_string(),
            line: locate(text, section, key),
            key: Some(if section.is_empty() {
                key.to_string()
            } else {
                format!("{section}.{key}")
            }),
            reason,
        };
        let env = EnvSpec::resolve(&self.env).map_err(|(k, why)| fail("env", k, why))?;
        if let Some(m) = &env.model {
            if !m.is_file() {
                return Err(fail(
                    "env",
                    "model",
                    format!(
                        "no model file at {} (leave the key out to use the built-in walker)",
                        m.display()
                    ),
                ));
            }
        }
        let r = &self.run;
        if r.name.is_empty() || r.name.contains(['/', '\\']) {
            return Err(fail(
                "run",
                "name",
                "must be a non-empty name without slashes".into(),
            ));
        }
        if r.envs == 0 {
            return Err(fail("run", "envs", "must be at least 1".into()));
        }
        if r.total_steps == 0 {
            return Err(fail("run", "total_steps", "must be at least 1".into()));
        }
        if r.return_window == 0 {
            return Err(fail("run", "return_window", "must be at least 1".into()));
        }
        self.policy.precision.get_or_insert(match self.algo {
            Algo::Ppo => Precision::F32,
            Algo::Nac => Precision::F64,
        });
        let p = &self.policy;
        if p.hidden.contains(&0) || p.value_hidden.contains(&0) {
            return Err(fail(
                "policy",
                "hidden",
                "layer widths must be at least 1".into(),
            ));
        }
        if !p.log_std_init.is_finite() {
            return Err(fail("policy", "log_std_init", "must be finite".into()));
        }
        // Each learner's section belongs to that learner only.
        let table: toml::Table = text.parse().unwrap_or_default();
        let (own, other) = match self.algo {
            Algo::Ppo => ("ppo", "nac"),
            Algo::Nac => ("nac", "ppo"),
        };
        if table.contains_key(other) {
            return Err(ConfigError {
                file: file.to_string(),
                line: locate_section(text, other),
                key: Some(other.to_string()),
                reason: format!(
                    "a [{other}] section configures algo = \"{other}\", but algo is \"{own}\": \
                     set algo = \"{other}\" or remove the section"
                ),
            });
        }
        let (steps_per_env, gamma, normalize_reward, minibatches) = match self.algo {
            Algo::Ppo => {
                let q = &self.ppo;
                let positive = |key: &str, v: f64| {
                    if v > 0.0 && v.is_finite() {
                        Ok(())
                    } else {
                        Err(fail(
                            "ppo",
                            key,
                            format!("must be a finite number > 0, got {v}"),
                        ))
                    }
                };
                positive("lr", q.lr)?;
                positive("adam_eps", q.adam_eps)?;
                positive("clip", q.clip)?;
                for (key, v) in [("gamma", q.gamma), ("gae_lambda", q.gae_lambda)] {
                    if !(0.0..=1.0).contains(&v) {
                        return Err(fail("ppo", key, format!("must be in [0, 1], got {v}")));
                    }
                }
                for (key, v) in [
                    ("ent_coef", q.ent_coef),
                    ("vf_coef", q.vf_coef),
                    ("max_grad_norm", q.max_grad_norm),
                    ("target_kl", q.target_kl),
                ] {
                    if !(v >= 0.0 && v.is_finite()) {
                        return Err(fail(
                            "ppo",
                            key,
                            format!("must be a finite number ≥ 0, got {v}"),
                        ));
                    }
                }
                if q.steps_per_env == 0 {
                    return Err(fail("ppo", "steps_per_env", "must be at least 1".into()));
                }
                if q.epochs == 0 {
                    return Err(fail("ppo", "epochs", "must be at least 1".into()));
                }
                let batch = r.envs * q.steps_per_env;
                if q.minibatches == 0 || !batch.is_multiple_of(q.minibatches) {
                    return Err(fail(
                    "ppo",
                    "minibatches",
                    format!(
                        "must divide the batch of {batch} steps (run.envs {} × ppo.steps_per_env {}); \
                         try a divisor such as {}",
                        r.envs,
                        q.steps_per_env,
                        nearest_divisor(batch, q.minibatches)
                    ),
                ));
                }
                (q.steps_per_env, q.gamma, q.normalize_reward, q.minibatches)
            }
            Algo::Nac => {
                let q = &self.nac;
                // Sizes that depend on the env (the parameter count) come from its model; if it
                // does not load, training reports why.
                let dims = match q.variant {
                    NacVariant::Cg => None,
                    _ => crate::env::load_model(&env)
                        .ok()
                        .map(|m| (m.nq() - 1 + m.nv(), m.nu())),
                };
                let cx = nac::NacContext {
                    envs: r.envs,
                    policy_params: dims.map(|(o, a)| p.policy_params(o, a)),
                    obs_dim: dims.map(|d| d.0),
                    log_std_init: p.log_std_init,
                    linear: p.kind == PolicyKind::Linear,
                };
                q.check(&cx)
                    .map_err(|(section, key, why)| fail(section, key, why))?;
                (
                    q.steps_per_env,
                    q.gamma,
                    q.normalize_reward,
                    q.cg.value_minibatches,
                )
            }
        };
        let batch = r.envs * steps_per_env;
        let threads = if r.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            r.threads
        };
        let updates = r.total_steps.div_ceil(batch as u64);
        let run_dir = r.out.join(&r.name);
        Ok(Plan {
            minibatch: (batch / minibatches).max(1),
            steps_per_env,
            gamma,
            normalize_reward,
            batch,
            updates,
            threads,
            env,
            run_dir,
            config: self,
        })
    }
}

fn nearest_divisor(n: usize, want: usize) -> usize {
    (1..=n)
        .filter(|d| n.is_multiple_of(*d))
        .min_by_key(|&d| d.abs_diff(want))
        .unwrap_or(1)
}

/// The line of the first header of `[section]` or of one of its subsections (`[section.sub]`).
fn locate_section(text: &str, section: &str) -> Option<usize> {
    text.lines()
        .position(|raw| {
            let line = raw.trim();
            line.strip_prefix('[').is_some_and(|h| {
                let name = h.trim_end_matches(']').trim();
                name == section || name.starts_with(&format!("{section}."))
            }) || line.split_once('=').is_some_and(|(k, _)| {
                let k = k.trim();
                k == section || k.starts_with(&format!("{section}."))
            })
        })
        .map(|i| i + 1)
}

/// 1-based line of byte offset `at`.
fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].matches('\n').count() + 1
}

/// The line where `key` is set inside `[section]` (or at top level when `section` is empty).
fn locate(text: &str, section: &str, key: &str) -> Option<usize> {
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(h) = line.strip_prefix('[') {
            current = h.trim_end_matches(']').trim().to_string();
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        if current == section && k.trim() == key {
            return Some(i + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `[policy] precision` left out resolves per learner (f32 for PPO, f64 for NAC) and is
    /// then written into the resolved config; set, it is kept; an unplanned config reads f64.
    #[test]
    fn precision_resolves_per_learner() {
        let resolved = |text: &str| {
            let cfg = Config::parse(text, "t.toml").unwrap();
            let plan = cfg.plan(&Overrides::default(), text, "t.toml").unwrap();
            (plan.config.policy.precision(), plan.config.to_toml())
        };
        use crate::nn::Precision as P;
        let (ppo, toml) = resolved("algo = \"ppo\"\n");
        assert_eq!(ppo, P::F32);
        assert!(toml.contains("precision = \"f32\""), "{toml}");
        assert_eq!(resolved("algo = \"nac\"\n").0, P::F64);
        assert_eq!(resolved("[policy]\nprecision = \"f64\"\n").0, P::F64);
        assert_eq!(
            resolved("algo = \"nac\"\n[policy]\nprecision = \"f32\"\n").0,
            P::F32
        );
        assert_eq!(PolicyConfig::default().precision(), P::F64);
    }
}
