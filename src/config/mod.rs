//! The TOML run configuration: parsed once, checked once into a [`Plan`], never changed after.
//!
//! Every key has a default, so an empty file is a valid config (the built-in default is
//! `configs/ppo.toml`, compiled in). Unknown keys are errors, and so is a section of a learner
//! that `algo` does not select. Every check returns the one error shape of [`error`]: file,
//! line, key path, reason and a hint.
//!
//! The sections `[run]`, `[env]` and `[policy]` belong to every run; each learner owns its own
//! section, deserialized straight into the types it uses and registered once in
//! [`learners!`](self) below.

use std::path::PathBuf;

use serde::ser::SerializeStruct;
use serde::{Deserialize, Serialize};

use crate::algo::{Learner, LearnerConfig, LearnerContext, Setup};
use crate::checkpoint::{Steps, TensorBag};
use crate::env::{EnvConfig, EnvSpec, ModelText};
use crate::mujoco::Model;
use crate::nn::Precision;

pub(crate) mod error;

pub(crate) use crate::algo::agent::PolicyConfig;
use crate::check::{count, Invalid};
pub(crate) use error::ConfigError;
use error::{line_of, locate_section};

/// The built-in default config: the same text as `configs/ppo.toml`.
pub(crate) const DEFAULT_CONFIG: &str = include_str!("../../configs/ppo.toml");
/// How the built-in config is named in messages.
pub(crate) const DEFAULT_CONFIG_NAME: &str = "<built-in configs/ppo.toml>";
/// The NAC-CG config for the MLP policy: the same text as `configs/nac.toml`.
pub(crate) const NAC_CONFIG: &str = include_str!("../../configs/nac.toml");
/// How [`NAC_CONFIG`] is named in messages.
pub(crate) const NAC_CONFIG_NAME: &str = "<built-in configs/nac.toml>";
/// ARS V2-t on the linear policy: the same text as `configs/ars.toml`.
pub(crate) const ARS_CONFIG: &str = include_str!("../../configs/ars.toml");

/// Registers the learners: one line each, `Variant(section): ConfigType`, the first the
/// default. It generates the `algo` key's enum, [`AlgoConfig`] holding the selected section,
/// the file's shape with one optional section per learner, the check that only the selected
/// learner's section is present, and the resolved config's serialization.
macro_rules! learners {
    ($first:ident($first_key:ident): $first_ty:ty $(, $v:ident($key:ident): $ty:ty)* $(,)?) => {
        /// Which learner updates the policy: the `algo` key.
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
        #[serde(rename_all = "lowercase")]
        pub(crate) enum Algo {
            #[default]
            $first,
            $($v,)*
        }

        /// The selected learner's section.
        #[derive(Clone, Debug, PartialEq)]
        pub(crate) enum AlgoConfig {
            $first($first_ty),
            $($v($ty),)*
        }

        impl AlgoConfig {
            /// The learner's name as written in `algo` (and in checkpoints).
            pub(crate) fn name(&self) -> &'static str {
                match self {
                    AlgoConfig::$first(_) => stringify!($first_key),
                    $(AlgoConfig::$v(_) => stringify!($key),)*
                }
            }

            /// The `algo` key of this section.
            pub(crate) fn algo(&self) -> Algo {
                match self {
                    AlgoConfig::$first(_) => Algo::$first,
                    $(AlgoConfig::$v(_) => Algo::$v,)*
                }
            }

            /// What every learner's section answers.
            pub(crate) fn learner(&self) -> &dyn LearnerConfig {
                match self {
                    AlgoConfig::$first(c) => c,
                    $(AlgoConfig::$v(c) => c,)*
                }
            }

            /// Writes the section under its own name.
            fn serialize_into<S: SerializeStruct>(&self, s: &mut S) -> Result<(), S::Error> {
                match self {
                    AlgoConfig::$first(c) => s.serialize_field(stringify!($first_key), c),
                    $(AlgoConfig::$v(c) => s.serialize_field(stringify!($key), c),)*
                }
            }
        }

        impl Default for AlgoConfig {
            fn default() -> Self {
                AlgoConfig::$first(Default::default())
            }
        }

        /// The file as written: every section optional.
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct ConfigFile {
            #[serde(default)]
            algo: Algo,
            #[serde(default)]
            run: RunConfig,
            #[serde(default)]
            env: EnvConfig,
            #[serde(default)]
            policy: PolicyConfig,
            $first_key: Option<$first_ty>,
            $($key: Option<$ty>,)*
        }

        impl ConfigFile {
            /// The selected learner's section (its defaults if the file has none). Another
            /// learner's section is an error: it would be silently ignored.
            fn select(self, text: &str, file: &str) -> Result<Config, ConfigError> {
                let own = self.algo;
                let stray = |key: &str| ConfigError {
                    file: file.to_string(),
                    line: locate_section(text, key),
                    key: Some(key.to_string()),
                    reason: format!(
                        "a [{key}] section configures algo = \"{key}\", but algo is \"{}\"",
                        Config::name_of(own)
                    ),
                    hint: Some(format!("set algo = \"{key}\" or remove the section")),
                    by_flag: false,
                };
                if own != Algo::$first && self.$first_key.is_some() {
                    return Err(stray(stringify!($first_key)));
                }
                $(if own != Algo::$v && self.$key.is_some() {
                    return Err(stray(stringify!($key)));
                })*
                let algo = match own {
                    Algo::$first => AlgoConfig::$first(self.$first_key.unwrap_or_default()),
                    $(Algo::$v => AlgoConfig::$v(self.$key.unwrap_or_default()),)*
                };
                Ok(Config {
                    algo,
                    run: self.run,
                    env: self.env,
                    policy: self.policy,
                })
            }
        }

        impl Config {
            fn name_of(a: Algo) -> &'static str {
                match a {
                    Algo::$first => stringify!($first_key),
                    $(Algo::$v => stringify!($key),)*
                }
            }
        }
    };
}

learners! {
    Ppo(ppo): crate::algo::PpoConfig,
    Nac(nac): crate::algo::NacConfig,
    Fd(fd): crate::algo::fd::FdConfig,
}

/// A whole config: the shared sections and the selected learner's.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Config {
    /// The learner and its section (`algo` plus `[ppo]`, `[nac]` or `[fd]`).
    pub algo: AlgoConfig,
    pub run: RunConfig,
    pub env: EnvConfig,
    pub policy: PolicyConfig,
}

/// The resolved config's TOML: `algo`, the shared sections, then the learner's.
impl Serialize for Config {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut s = ser.serialize_struct("Config", 5)?;
        s.serialize_field("algo", &self.algo.algo())?;
        s.serialize_field("run", &self.run)?;
        s.serialize_field("env", &self.env)?;
        s.serialize_field("policy", &self.policy)?;
        self.algo.serialize_into(&mut s)?;
        s.end()
    }
}

/// `[run]`: how long, how wide, where to write.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct RunConfig {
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
    /// Evaluate the policy after every this many updates (0: never): `eval_episodes`
    /// deterministic episodes on envs of their own, which keep `best.safetensors` by their mean
    /// return. Training never depends on it. Default 0.
    pub eval_every: u64,
    /// Episodes of each evaluation (one env each, at most `envs` side by side). Default 10.
    pub eval_episodes: usize,
    /// Parts every sum of an update is split into and added along a fixed tree; MPI ranks
    /// share the parts. Results depend on it (as on the minibatch size), never on the ranks
    /// or threads. Default 1: one part.
    pub shards: usize,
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
            eval_every: 0,
            eval_episodes: 10,
            shards: 1,
        }
    }
}

impl RunConfig {
    /// The envs an evaluation runs its episodes on: one per episode, at most `envs` (episode
    /// `e` on env `e mod` this, [`crate::env::EnvPool::run_episodes`]).
    pub(crate) fn eval_envs(&self) -> usize {
        self.eval_episodes.min(self.envs)
    }
}

/// Overrides from the command line, applied before the config is checked.
#[derive(Clone, Debug, Default)]
pub(crate) struct Overrides {
    pub seed: Option<u64>,
    pub threads: Option<usize>,
    pub total_steps: Option<u64>,
    pub out: Option<PathBuf>,
    pub name: Option<String>,
    pub model: Option<PathBuf>,
}

impl Overrides {
    /// The key each override sets and the flag as written, for errors about that key.
    fn flags(&self) -> Vec<Flag> {
        let flag = |key: &str, text: String| Flag {
            key: key.to_string(),
            text,
            value: None,
        };
        let mut v = Vec::new();
        if let Some(s) = self.seed {
            v.push(flag("run.seed", format!("--seed {s}")));
        }
        if let Some(t) = self.threads {
            v.push(flag("run.threads", format!("--threads {t}")));
        }
        if let Some(n) = self.total_steps {
            v.push(flag("run.total_steps", format!("--steps {n}")));
        }
        if let Some(o) = &self.out {
            v.push(flag("run.out", format!("--out {}", o.display())));
        }
        if let Some(n) = &self.name {
            v.push(flag("run.name", format!("--name {n}")));
        }
        if let Some(m) = &self.model {
            v.push(flag("env.model", format!("--model {}", m.display())));
        }
        v
    }
}

/// A key set on the command line: by `--set KEY=VALUE` (inserted into the file's table before
/// it is deserialised, so it is checked exactly as the file is), or by a dedicated flag such as
/// `--steps` (applied by [`Config::with`]). An error about its key names the flag.
#[derive(Clone, Debug)]
pub(crate) struct Flag {
    /// The key path, e.g. `ppo.lr`.
    key: String,
    /// The flag as the user wrote it, e.g. `--set ppo.lr=1e-4` or `--steps 0`.
    text: String,
    /// `--set`'s value; `None` for a flag that [`Config::with`] applies.
    value: Option<toml::Value>,
}

impl Flag {
    /// `--set KEY=VALUE`: VALUE is a TOML value (`1e-4`, `true`, `[64, 64]`, `"text"`); one that
    /// is not TOML is taken as a string, so `--set run.name=ppo-big` needs no quotes.
    pub(crate) fn set(spec: &str) -> Result<Flag, crate::error::UsageError> {
        let text = format!("--set {spec}");
        let fail = |why: &str| {
            crate::error::UsageError(format!(
                "{text}: {why}; write --set KEY=VALUE with a dotted key, e.g. --set ppo.lr=1e-4"
            ))
        };
        let (key, value) = spec.split_once('=').ok_or_else(|| fail("no `=`"))?;
        let key = key.trim();
        let bare = |s: &str| {
            !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        };
        if !key.split('.').all(bare) {
            return Err(fail(&format!("`{key}` is not a key path")));
        }
        let value = value.trim();
        let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        Ok(Flag {
            key: key.to_string(),
            text,
            value: Some(value),
        })
    }

    /// `value` at `key`, set as `--set` sets it, its errors blamed on `origin` (e.g. `trial 3
    /// of space s.toml`).
    pub(crate) fn value(key: &str, value: &toml::Value, origin: &str) -> Flag {
        Flag {
            key: key.to_string(),
            text: format!("{origin}: {key} = {value}"),
            value: Some(value.clone()),
        }
    }

    /// The key path it sets.
    pub(crate) fn key(&self) -> &str {
        &self.key
    }

    /// The flag as the user wrote it, e.g. `--set ppo.lr=1e-4`.
    pub(crate) fn text(&self) -> &str {
        &self.text
    }

    /// Whether an error about `key` is this flag's: the same key, or one inside or around it.
    fn covers(&self, key: &str) -> bool {
        self.key == key
            || key.starts_with(&format!("{}.", self.key))
            || self.key.starts_with(&format!("{key}."))
    }

    /// Inserts the value at the key path into `table`, making sections as needed.
    fn insert(&self, table: &mut toml::Table) -> Result<(), ConfigError> {
        let Some(value) = &self.value else {
            return Ok(());
        };
        let mut here = table;
        let mut path: Vec<&str> = self.key.split('.').collect();
        let last = path.pop().expect("a key path has a key");
        for (i, section) in path.iter().enumerate() {
            let entry = here
                .entry(section.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            here = match entry {
                toml::Value::Table(t) => t,
                _ => {
                    return Err(self.error(
                        format!("`{}` is a value, not a section", path[..=i].join(".")),
                        None,
                    ))
                }
            };
        }
        here.insert(last.to_string(), value.clone());
        Ok(())
    }

    fn error(&self, reason: String, hint: Option<String>) -> ConfigError {
        ConfigError {
            file: self.text.clone(),
            line: None,
            key: Some(self.key.clone()),
            reason,
            hint,
            by_flag: true,
        }
    }
}

/// Config text, the name it goes by in messages (a path, or a built-in's name), and the keys
/// the command line sets.
#[derive(Clone, Debug)]
pub(crate) struct Source {
    pub text: String,
    pub name: String,
    /// `--set` and the other overriding flags, in command-line order (a later one wins).
    flags: Vec<Flag>,
}

impl Source {
    /// The built-in default config (`configs/ppo.toml`).
    pub(crate) fn default_config() -> Source {
        Source::text(DEFAULT_CONFIG, DEFAULT_CONFIG_NAME)
    }

    /// In-memory text named `name`.
    pub(crate) fn text(text: &str, name: &str) -> Source {
        Source {
            text: text.to_string(),
            name: name.to_string(),
            flags: Vec::new(),
        }
    }

    /// The same text with `--set` flags applied when it is parsed.
    pub(crate) fn with_sets(mut self, sets: &[String]) -> Result<Source, crate::error::UsageError> {
        for s in sets {
            self.flags.push(Flag::set(s)?);
        }
        Ok(self)
    }

    /// The same text with `values` set at their keys exactly as `--set` sets them (checked as
    /// the file is), errors about them blamed on `origin`, e.g. `trial 3 of sweep s.toml`.
    pub(crate) fn with_values(mut self, values: &[(String, toml::Value)], origin: &str) -> Source {
        for (key, value) in values {
            self.flags.push(Flag::value(key, value, origin));
        }
        self
    }

    /// The same text with `flags` applied when it is parsed.
    fn with_flags(mut self, flags: &[Flag]) -> Source {
        self.flags.extend(flags.iter().cloned());
        self
    }

    /// The same source, told which keys `overrides` sets, so that their errors blame the flag
    /// and not the file (issue 27 #5: `--steps 0` was blamed on line 11 of the built-in config).
    pub(crate) fn overridden(mut self, overrides: &Overrides) -> Source {
        self.flags.extend(overrides.flags());
        self
    }

    /// Parses the text, then applies the `--set` flags one by one, each checked as the file is.
    pub(crate) fn parse(&self) -> Result<Config, ConfigError> {
        let mut file: ConfigFile = toml::from_str(&self.text).map_err(|e| {
            let line = e.span().map(|s| line_of(&self.text, s.start));
            let key = line.and_then(|l| error::key_on_line(&self.text, l));
            let (reason, hint) = error::humanize(e.message(), key.as_deref());
            ConfigError {
                file: self.name.clone(),
                line,
                key,
                reason,
                hint,
                by_flag: false,
            }
        })?;
        let sets: Vec<&Flag> = self.flags.iter().filter(|f| f.value.is_some()).collect();
        if !sets.is_empty() {
            let mut table: toml::Table =
                toml::from_str(&self.text).expect("the text parsed as a config just now");
            for f in sets {
                f.insert(&mut table)?;
                file = ConfigFile::deserialize(toml::Value::Table(table.clone())).map_err(|e| {
                    let (reason, hint) = error::humanize(e.message(), Some(&f.key));
                    f.error(reason, hint)
                })?;
            }
        }
        file.select(&self.text, &self.name)
            .map_err(|e| self.blame(e))
    }

    fn error(&self, e: Invalid) -> ConfigError {
        self.blame(error::locate(e, &self.text, &self.name))
    }

    /// `e` as the error of the last flag that set its key, if one did.
    fn blame(&self, e: ConfigError) -> ConfigError {
        let flag = e
            .key
            .as_deref()
            .and_then(|k| self.flags.iter().rev().find(|f| f.covers(k)));
        match flag {
            Some(f) => ConfigError {
                file: f.text.clone(),
                line: None,
                by_flag: true,
                ..e
            },
            None => e,
        }
    }
}

/// Where a planned run writes.
#[derive(Clone, Debug)]
pub(crate) enum RunHome {
    /// A new directory: `<out>/<name>`, or `<name>-2`, `<name>-3`, … if that exists.
    Fresh,
    /// An existing run directory (resuming).
    Existing(PathBuf),
}

/// The checked config plus everything derived from it. Built once by [`Config::plan`] and
/// never changed afterwards; derived values live only here.
#[derive(Clone, Debug)]
pub(crate) struct Plan {
    /// The config as checked, with `[policy] precision` resolved and every `[env]` key written
    /// out (presets expanded).
    pub config: Config,
    pub env: EnvSpec,
    /// What the networks compute in.
    pub precision: Precision,
    pub threads: usize,
    /// Steps each env takes per update (the learner's `steps_per_env`).
    pub steps_per_env: usize,
    /// Env steps per update: `envs × steps_per_env`.
    pub batch: usize,
    /// The learner's discount (also used by the reward scaler).
    pub gamma: f64,
    /// Whether rewards are scaled by the running std of the discounted return.
    pub normalize_reward: bool,
    /// Updates of `batch` steps in `total_steps` (rounded up); a learner of whole episodes
    /// ([`LearnerConfig::step_budget`]) may take more, shorter ones.
    pub updates: u64,
    /// Env steps the run takes: it stops after the first update that reaches them.
    pub step_budget: u64,
    pub run_dir: PathBuf,
    /// The MJCF the run trains on, written into every checkpoint.
    pub model: ModelText,
    /// The observation and action sizes of the model.
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Lines the user should read before the run starts (threads capped, a model file that
    /// changed since a checkpoint was written).
    pub notes: Vec<String>,
    /// For a plan read from a checkpoint: how its env steps follow from its updates and the
    /// steps its run stops at, which its counters are checked against when it is loaded
    /// (issue 28).
    pub counters: Option<(Steps, u64)>,
}

impl Config {
    /// The learner's name as written in `algo`.
    pub(crate) fn algo_name(&self) -> &'static str {
        self.algo.name()
    }

    /// The config as TOML, every key of the selected learner written out, no other learner's
    /// section (the run directory's `config.toml`, and a checkpoint's `config`).
    pub(crate) fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// The same config with the command line's overrides applied.
    pub(crate) fn with(mut self, o: &Overrides) -> Config {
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
        self
    }

    /// The task `[env]` describes, checked; `source` is the text the config came from.
    pub(crate) fn env_spec(&self, source: &Source) -> Result<EnvSpec, ConfigError> {
        let env = EnvSpec::resolve(&self.env).map_err(|e| source.error(e))?;
        if let Some(m) = &env.model {
            if !m.is_file() {
                return Err(source.error(
                    Invalid::new("env.model", format!("no model file at {}", m.display()))
                        .hint("leave the key out to use the built-in walker"),
                ));
            }
        }
        Ok(env)
    }

    /// Checks every value against the loaded `model` and derives the sizes.
    pub(crate) fn plan(
        mut self,
        source: &Source,
        env: EnvSpec,
        (text, model): (ModelText, &Model),
        home: RunHome,
    ) -> Result<Plan, ConfigError> {
        let fail = |e: Invalid| source.error(e);
        let r = &self.run;
        let plain = !r.name.is_empty()
            && r.name != "."
            && r.name != ".."
            && !r
                .name
                .chars()
                .any(|c| c == '/' || c == '\\' || c.is_control() || invisible(c));
        if !plain {
            return Err(fail(
                Invalid::new(
                    "run.name",
                    format!(
                        "{:?} is not a plain directory name (it must not be empty, `.` or `..`, \
                         nor hold slashes, control or invisible characters)",
                        r.name
                    ),
                )
                .hint("use a name such as \"ppo-seed1\""),
            ));
        }
        count("run.envs", r.envs as u64, MAX_ENVS).map_err(fail)?;
        count("run.total_steps", r.total_steps, 1_000_000_000_000).map_err(fail)?;
        count("run.return_window", r.return_window as u64, 1_000_000).map_err(fail)?;
        count("run.shards", r.shards as u64, MAX_SHARDS).map_err(fail)?;
        if r.eval_every > 0 {
            count("run.eval_every", r.eval_every, MAX_EVAL_EVERY)
                .map_err(|e| fail(e.hint("0 turns evaluation off")))?;
        }
        count(
            "run.eval_episodes",
            r.eval_episodes as u64,
            MAX_EVAL_EPISODES,
        )
        .map_err(fail)?;
        self.policy.check().map_err(fail)?;
        let learner = self.algo.learner();
        let (obs_dim, act_dim) = (model.nq() - 1 + model.nv(), model.nu());
        let steps_per_env = learner.steps_per_env();
        let batch = r.envs.checked_mul(steps_per_env).ok_or_else(|| {
            fail(Invalid::new(
                "run.envs",
                format!(
                    "{} envs × {steps_per_env} steps per env is more env steps per update than \
                     this machine can count",
                    r.envs
                ),
            ))
        })?;
        let cx = LearnerContext {
            envs: r.envs,
            batch,
            shards: r.shards,
            policy: &self.policy,
            obs_dim,
            act_dim,
        };
        learner.check(&cx).map_err(fail)?;
        let fd = self.algo.algo() == Algo::Fd;
        self.policy.check_gait(fd, obs_dim, act_dim).map_err(fail)?;
        let precision = *self
            .policy
            .precision
            .get_or_insert(learner.default_precision());
        self.policy.resolve();
        let (params, widths) = self.policy.agent_size(obs_dim, act_dim);
        // A policy search keeps no rollout (its episodes are scored as they run) but a copy
        // of the agent per test policy; the others keep a batch of `batch` steps.
        let search = match &self.algo {
            AlgoConfig::Fd(fd) => Some(fd),
            _ => None,
        };
        let mut needs = crate::budget::run_needs(
            r.envs,
            model.data_bytes(),
            if search.is_some() { r.envs } else { batch },
            (obs_dim, act_dim),
            params,
            widths,
        );
        needs.extend(search.map(|fd| fd.test_policy_need(params)));
        if r.eval_every > 0 {
            let n = r.eval_envs();
            needs.push(crate::budget::Need {
                key: "run.eval_episodes",
                what: format!("{n} evaluation simulations"),
                bytes: n as f64 * (model.data_bytes() as f64 + 16.0 * (obs_dim + act_dim) as f64),
            });
        }
        crate::budget::fits(&needs, crate::budget::machine_bytes()).map_err(fail)?;
        // The resolved config records every key of the task, presets expanded.
        self.env = EnvConfig::from(&env);
        let r = &self.run;
        let (threads, notes) = capped_threads(r.threads, r.envs);
        let run_dir = match home {
            RunHome::Fresh => crate::run_dir::fresh(&r.out.join(&r.name)),
            RunHome::Existing(dir) => dir,
        };
        Ok(Plan {
            env,
            precision,
            threads,
            steps_per_env,
            batch,
            gamma: learner.gamma(),
            normalize_reward: learner.normalize_reward(),
            updates: r.total_steps.div_ceil(batch as u64),
            step_budget: learner.step_budget(r.total_steps, batch),
            run_dir,
            model: text,
            obs_dim,
            act_dim,
            notes,
            counters: None,
            config: self,
        })
    }
}

impl Plan {
    /// The learner this plan asks for, for an agent with `n_params` parameters.
    pub(crate) fn learner(&self, n_params: usize) -> Box<dyn Learner> {
        self.config.algo.learner().build(&self.setup(), n_params)
    }

    /// What the learner is built for.
    pub(crate) fn setup(&self) -> Setup {
        Setup {
            seed: self.config.run.seed,
            threads: self.threads,
            envs: self.config.run.envs,
            batch: self.batch,
            shards: self.config.run.shards,
            max_episode_steps: self.env.max_episode_steps,
            healthy_reward: self.env.healthy_reward,
        }
    }
}

/// The config a checkpoint was trained with, as the text it embeds (named after the file in
/// messages) and parsed.
///
/// Compatibility: checkpoints from before `[policy] precision` existed were trained in f64,
/// so a missing precision reads as f64 here (where a user's config leaves it to the learner).
pub(crate) fn embedded(bag: &TensorBag) -> anyhow::Result<(Config, Source)> {
    let text = bag.meta_str("config")?;
    let source = Source::text(text, &format!("{} (embedded config)", bag.origin.display()));
    let mut config = source.parse()?;
    config.policy.precision.get_or_insert(Precision::F64);
    Ok((config, source))
}

/// Loads the model `config`'s `[env]` names (once: its errors are the user's to see) and
/// plans the run. `source` is the text `config` was parsed from, for messages.
pub(crate) fn prepare(
    config: Config,
    source: &Source,
    home: RunHome,
) -> anyhow::Result<(Plan, Model)> {
    let env = config.env_spec(source)?;
    let text = ModelText::of(&env)?;
    let model = text.compile()?;
    let plan = config.plan(source, env, (text, &model), home)?;
    Ok((plan, model))
}

/// Plans the run a checkpoint was written by (its embedded config with `overrides`), on the
/// model it trained on: the checkpoint's own copy of the MJCF when it has one, so a moved or
/// edited model file neither crashes nor silently changes the task (a note says which was
/// used). Checkpoints from before walker stored the model read the file the config names.
pub(crate) fn from_checkpoint(
    bag: &TensorBag,
    overrides: &Overrides,
    home: RunHome,
) -> anyhow::Result<(Plan, Model)> {
    resumed_with(bag, overrides, &[], home)
}

/// The keys a resumed run may change (`walker train --resume --set`, and population-based
/// training's explore step, docs/sweep.md §7). A resumed run builds its learner afresh from
/// its config and loads only the learner's state (Adam's moments, the shuffle stream) from
/// the checkpoint, and each of these is read from the learner's config at every update, so
/// the next update after the resume uses the new value: `ppo.lr` is the rate before
/// annealing (with `anneal_lr` the update at progress p uses `lr · (1 − p)` of the whole
/// run), `ppo.clip` the surrogate's and the value loss's ε, `ppo.ent_coef` and
/// `ppo.vf_coef` the loss's coefficients, `ppo.max_grad_norm` the gradient clip.
/// `tests/cli_train.rs` (`resume_takes_each_changeable_key`) checks each. Every other key is
/// refused: shapes and counters the checkpoint fixes (`run.envs`, `ppo.steps_per_env`,
/// `[policy]`, `[env]`), and keys not checked to take effect mid-run.
pub(crate) const RESUMABLE: &[&str] = &[
    "ppo.lr",
    "ppo.clip",
    "ppo.ent_coef",
    "ppo.vf_coef",
    "ppo.max_grad_norm",
];

/// Why `key` cannot change when a run resumes, if it cannot ([`RESUMABLE`]).
pub(crate) fn resumable(key: &str) -> Result<(), String> {
    if RESUMABLE.contains(&key) {
        return Ok(());
    }
    Err(format!(
        "`{key}` cannot change mid-run; a resumed run may change only {} (the keys it reads \
         afresh from its config)",
        RESUMABLE.join(", ")
    ))
}

/// [`from_checkpoint`], with `changes` set on the embedded config as `--set` sets them, each
/// one of the [`RESUMABLE`] keys (any other is refused, naming it and the allowed ones).
/// Without changes the plan is the checkpoint's own run, bit for bit.
pub(crate) fn resumed_with(
    bag: &TensorBag,
    overrides: &Overrides,
    changes: &[Flag],
    home: RunHome,
) -> anyhow::Result<(Plan, Model)> {
    for f in changes {
        resumable(f.key())
            .map_err(|why| crate::error::UsageError(format!("{}: {why}", f.text())))?;
    }
    let (mut config, mut source) = embedded(bag)?;
    if !changes.is_empty() {
        source = source.with_flags(changes);
        config = source.parse()?;
        config.policy.precision.get_or_insert(Precision::F64);
    }
    let written_total = config.run.total_steps;
    // A total below what the run has done would train nothing and rewrite its checkpoints
    // with a total their counters are past (issue 28).
    if let Some(total) = overrides.total_steps {
        let done: u64 = bag.meta_num("env_steps")?;
        if total < done {
            return Err(crate::error::UsageError(format!(
                "--steps {total} is fewer than the {done} env steps {} has already taken; give \
                 the larger total to train to, or evaluate it with `walker eval`",
                bag.origin.display()
            ))
            .into());
        }
    }
    let source = source.overridden(overrides);
    let config = config.with(overrides);
    let env = EnvSpec::resolve(&config.env).map_err(|e| source.error(e))?;
    let mut notes = Vec::new();
    let text = match bag.meta.get(MODEL_META) {
        None => config.env_spec(&source).map(|env| ModelText::of(&env))??,
        Some(xml) => {
            let copy = ModelText::embedded(xml, &bag.origin);
            match &env.model {
                None if *xml == crate::env::BUILTIN_MODEL_XML => ModelText::builtin(),
                None => copy,
                Some(path) => match ModelText::of(&env) {
                    Ok(file) if file.xml == *xml => file,
                    Ok(_) => {
                        notes.push(format!(
                            "note: {} changed since this checkpoint was written; using the \
                             model the run trained on, embedded in the checkpoint",
                            path.display()
                        ));
                        copy
                    }
                    Err(_) => {
                        notes.push(format!(
                            "note: {} cannot be read; using the model the run trained on, \
                             embedded in the checkpoint",
                            path.display()
                        ));
                        copy
                    }
                },
            }
        }
    };
    let model = text.compile()?;
    let mut plan = config.plan(&source, env, (text, &model), home)?;
    // The counters must be ones this run could have written (issue 28): checked with the
    // rest of the state, once its sizes are known to be this plan's.
    let steps = match &plan.config.algo {
        AlgoConfig::Fd(fd) => Steps::AtMost(fd.most_steps_per_iteration()),
        _ => Steps::Every(plan.batch as u64),
    };
    let budget = plan
        .config
        .algo
        .learner()
        .step_budget(written_total, plan.batch);
    plan.counters = Some((steps, budget));
    plan.notes.splice(0..0, notes);
    Ok((plan, model))
}

/// Whether `c` is a zero-width or text-direction character, which would make a run name
/// display as another (a bidi override can make `evil` read as `live`).
fn invisible(c: char) -> bool {
    matches!(c, '\u{200B}'..='\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2060}'..='\u{2069}' | '\u{FEFF}')
}

/// The most envs a run may step.
const MAX_ENVS: u64 = 65_536;
/// The most parts an update's sums may be split into.
const MAX_SHARDS: u64 = 4096;
/// The most updates between evaluations (past any run's updates: a run of 10¹² steps in
/// batches of 1000 has 10⁹).
const MAX_EVAL_EVERY: u64 = 1_000_000_000;
/// The most episodes of one evaluation, as `walker eval --episodes`.
const MAX_EVAL_EPISODES: u64 = 10_000;

/// The checkpoint metadata key holding the MJCF text the run trained on.
pub(crate) const MODEL_META: &str = "model_xml";

/// The threads to use for `requested` (0: one per core) and `envs` envs, capped at the envs
/// and the cores, with a line saying so when a cap applies.
fn capped_threads(requested: usize, envs: usize) -> (usize, Vec<String>) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let want = if requested == 0 { cores } else { requested };
    let threads = want.min(envs).min(cores.max(1)).max(1);
    let mut notes = Vec::new();
    if requested > threads {
        notes.push(format!(
            "note: {requested} threads capped at {threads} ({envs} envs, {cores} cores; \
             results do not depend on the thread count)"
        ));
    }
    (threads, notes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planned(text: &str) -> Plan {
        let source = Source::text(text, "t.toml");
        prepare(source.parse().unwrap(), &source, RunHome::Fresh)
            .unwrap()
            .0
    }

    /// A preset is expanded in the resolved config: its 50° fall and its reward are written
    /// out, and the resolved text plans to the same task.
    #[test]
    fn presets_are_expanded_in_the_resolved_config() {
        let plan = planned("[env]\npreset = \"charaja\"\n");
        let toml = plan.config.to_toml();
        assert!(
            toml.contains("progress_reward = \"linear-speed\""),
            "{toml}"
        );
        assert!(
            toml.contains("healthy_angle_range = [-0.8726646259971648, 0.8726646259971648]"),
            "{toml}"
        );
        assert_eq!(planned(&toml).env, plan.env);
    }

    /// `[policy] precision` left out resolves per learner (f32 for PPO, f64 for NAC) and is
    /// then written into the resolved config; set, it is kept.
    #[test]
    fn precision_resolves_per_learner() {
        let ppo = planned("algo = \"ppo\"\n");
        assert_eq!(ppo.precision, Precision::F32);
        assert!(
            ppo.config.to_toml().contains("precision = \"f32\""),
            "{}",
            ppo.config.to_toml()
        );
        assert_eq!(planned("algo = \"nac\"\n").precision, Precision::F64);
        assert_eq!(
            planned("[policy]\nprecision = \"f64\"\n").precision,
            Precision::F64
        );
        assert_eq!(
            planned("algo = \"nac\"\n[policy]\nprecision = \"f32\"\n").precision,
            Precision::F32
        );
    }

    /// The error `text` plans to, as the user reads it.
    fn refused(text: &str) -> String {
        let source = Source::text(text, "t.toml");
        prepare(source.parse().unwrap(), &source, RunHome::Fresh)
            .unwrap_err()
            .to_string()
    }

    /// A run name is one plain directory name: `.`, `..`, separators and control characters
    /// would put the run somewhere else than `<out>/<name>` (issue 9).
    #[test]
    fn run_names_stay_one_plain_directory() {
        for name in ["", ".", "..", "a/b", "..\\x", "tab\there"] {
            let e = refused(&format!("[run]\nname = '{name}'\n"));
            assert!(
                e.contains("key `run.name`") && e.contains("not a plain directory name"),
                "{name:?}: {e}"
            );
        }
        assert_eq!(
            planned("[run]\nname = \"ppo-seed1.v2\"\n").run_dir,
            PathBuf::from("runs/ppo-seed1.v2")
        );
    }

    /// envs that would make envs × steps_per_env wrap (issue 9) are refused by their range
    /// before any product is formed.
    #[test]
    fn batch_overflow_is_refused() {
        let e = refused("[run]\nenvs = 4611686018427387904\n");
        assert!(
            e.contains("key `run.envs`") && e.contains("[1, 65536]"),
            "{e}"
        );
    }

    /// Only the selected learner's section may appear; the error names it and its line.
    #[test]
    fn another_learners_section_is_refused() {
        let text = "algo = \"ppo\"\n[run]\nseed = 2\n[nac.cg]\niters = 3\n";
        let e = Source::text(text, "t.toml").parse().unwrap_err();
        assert_eq!(e.line, Some(4));
        assert_eq!(e.key.as_deref(), Some("nac"));
        assert!(e.to_string().contains("set algo = \"nac\""), "{e}");
    }

    /// The resolved TOML parses back to the same config, and holds only the selected
    /// learner's section.
    #[test]
    fn resolved_toml_round_trips() {
        for text in [DEFAULT_CONFIG, NAC_CONFIG, "algo = \"nac\"\n"] {
            let plan = planned(text);
            let toml = plan.config.to_toml();
            let back = Source::text(&toml, "resolved").parse().unwrap();
            assert_eq!(back, plan.config);
            let other = if plan.config.algo_name() == "ppo" {
                "[nac"
            } else {
                "[ppo"
            };
            assert!(!toml.contains(other), "{toml}");
        }
    }
}
