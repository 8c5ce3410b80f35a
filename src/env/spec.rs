//! The task definition: the `[env]` config section and the resolved [`EnvSpec`].
//!
//! Defaults follow Gymnasium's Walker2d-v4, so returns compare with published tables. The
//! `charaja` preset reproduces the seed paper (Charaja et al., "Bipedal walking using deep RL
//! and PPO"): the walker falls when its trunk tilts past 50°, and is paid +1 per balanced step
//! plus the magnitude of its linear speed.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::check::{bounded, count, Invalid};

/// The largest reward weight or healthy reward a config may ask for, in magnitude.
const MAX_REWARD_WEIGHT: f64 = 1e6;

/// Named starting points for the `[env]` section; explicit keys override them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Gymnasium Walker2d-v4.
    #[default]
    Walker2dV4,
    /// Charaja et al.: fall at a 50° trunk angle, reward 1 + |linear speed|.
    Charaja,
}

/// What the progress term of the reward measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProgressReward {
    /// Forward velocity of the root, Δx / dt (Walker2d).
    ForwardVelocity,
    /// Magnitude of the root's linear velocity in the x-z plane, |(Δx, Δz)| / dt (Charaja).
    LinearSpeed,
}

/// The `[env]` section as written: every key optional, filled from the preset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Which defaults to start from: "walker2d-v4" (default) or "charaja".
    pub preset: Option<Preset>,
    /// MJCF file of the walker; default: the model built into the binary (models/walker2d.xml).
    pub model: Option<PathBuf>,
    /// Physics steps per env step. Default 4 (dt = 0.008 s).
    pub frame_skip: Option<usize>,
    /// Env steps after which an episode is truncated (bootstrapped). Default 1000.
    pub max_episode_steps: Option<usize>,
    /// Weight of the progress term. Default 1.0.
    pub forward_reward_weight: Option<f64>,
    /// What the progress term measures: "forward-velocity" (default) or "linear-speed".
    pub progress_reward: Option<ProgressReward>,
    /// Reward for every step the walker is healthy. Default 1.0.
    pub healthy_reward: Option<f64>,
    /// Whether the step on which the walker falls still earns the healthy reward (v4: true).
    pub healthy_reward_on_fall: Option<bool>,
    /// Weight of the control cost Σ action². Default 0.001.
    pub ctrl_cost_weight: Option<f64>,
    /// Torso height range (m), exclusive, in which the walker is healthy. Default [0.8, 2.0].
    #[serde(default, deserialize_with = "pair")]
    pub healthy_z_range: Option<[f64; 2]>,
    /// Torso angle range (rad), exclusive, in which the walker is healthy. Default [-1.0, 1.0].
    #[serde(default, deserialize_with = "pair")]
    pub healthy_angle_range: Option<[f64; 2]>,
    /// End the episode when unhealthy. Default true.
    pub terminate_when_unhealthy: Option<bool>,
    /// Half-width of the uniform noise added to qpos0 and zero velocity at reset. Default 0.005.
    pub reset_noise_scale: Option<f64>,
    /// Velocities in the observation are clipped to ±this. Default 10.0.
    pub obs_velocity_clip: Option<f64>,
}

/// The resolved task: every number fixed, checked once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    pub preset: Preset,
    pub model: Option<PathBuf>,
    pub frame_skip: usize,
    pub max_episode_steps: usize,
    pub forward_reward_weight: f64,
    pub progress_reward: ProgressReward,
    pub healthy_reward: f64,
    pub healthy_reward_on_fall: bool,
    pub ctrl_cost_weight: f64,
    pub healthy_z_range: [f64; 2],
    pub healthy_angle_range: [f64; 2],
    pub terminate_when_unhealthy: bool,
    pub reset_noise_scale: f64,
    pub obs_velocity_clip: f64,
}

impl EnvSpec {
    /// The preset's values, before any key of the config overrides them.
    pub fn preset(p: Preset) -> EnvSpec {
        let v4 = EnvSpec {
            preset: p,
            model: None,
            frame_skip: 4,
            max_episode_steps: 1000,
            forward_reward_weight: 1.0,
            progress_reward: ProgressReward::ForwardVelocity,
            healthy_reward: 1.0,
            healthy_reward_on_fall: true,
            ctrl_cost_weight: 1e-3,
            healthy_z_range: [0.8, 2.0],
            healthy_angle_range: [-1.0, 1.0],
            terminate_when_unhealthy: true,
            reset_noise_scale: 5e-3,
            obs_velocity_clip: 10.0,
        };
        match p {
            Preset::Walker2dV4 => v4,
            Preset::Charaja => {
                let fall = 50f64.to_radians();
                EnvSpec {
                    progress_reward: ProgressReward::LinearSpeed,
                    ctrl_cost_weight: 0.0,
                    healthy_reward_on_fall: false,
                    healthy_angle_range: [-fall, fall],
                    ..v4
                }
            }
        }
    }

    /// Applies the config's keys over its preset and checks the result. Errors name the key.
    pub(crate) fn resolve(c: &EnvConfig) -> Result<EnvSpec, Invalid> {
        let base = EnvSpec::preset(c.preset.unwrap_or_default());
        let s = EnvSpec {
            preset: base.preset,
            model: c.model.clone().or(base.model),
            frame_skip: c.frame_skip.unwrap_or(base.frame_skip),
            max_episode_steps: c.max_episode_steps.unwrap_or(base.max_episode_steps),
            forward_reward_weight: c
                .forward_reward_weight
                .unwrap_or(base.forward_reward_weight),
            progress_reward: c.progress_reward.unwrap_or(base.progress_reward),
            healthy_reward: c.healthy_reward.unwrap_or(base.healthy_reward),
            healthy_reward_on_fall: c
                .healthy_reward_on_fall
                .unwrap_or(base.healthy_reward_on_fall),
            ctrl_cost_weight: c.ctrl_cost_weight.unwrap_or(base.ctrl_cost_weight),
            healthy_z_range: c.healthy_z_range.unwrap_or(base.healthy_z_range),
            healthy_angle_range: c.healthy_angle_range.unwrap_or(base.healthy_angle_range),
            terminate_when_unhealthy: c
                .terminate_when_unhealthy
                .unwrap_or(base.terminate_when_unhealthy),
            reset_noise_scale: c.reset_noise_scale.unwrap_or(base.reset_noise_scale),
            obs_velocity_clip: c.obs_velocity_clip.unwrap_or(base.obs_velocity_clip),
        };
        s.check()?;
        Ok(s)
    }

    fn check(&self) -> Result<(), Invalid> {
        count("env.frame_skip", self.frame_skip as u64, 1_000)?;
        count(
            "env.max_episode_steps",
            self.max_episode_steps as u64,
            10_000_000,
        )?;
        // A step's reward terms stay far from overflow: Walker2d's are 1 and about 1e-3.
        for (key, weight) in [
            ("env.forward_reward_weight", self.forward_reward_weight),
            ("env.healthy_reward", self.healthy_reward),
            ("env.ctrl_cost_weight", self.ctrl_cost_weight),
        ] {
            bounded(key, weight, MAX_REWARD_WEIGHT)?;
        }
        for (key, [lo, hi]) in [
            ("env.healthy_z_range", self.healthy_z_range),
            ("env.healthy_angle_range", self.healthy_angle_range),
        ] {
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(Invalid::new(
                    key,
                    format!("needs [low, high] with low < high, got [{lo}, {hi}]"),
                ));
            }
        }
        if !(self.reset_noise_scale >= 0.0 && self.reset_noise_scale.is_finite()) {
            return Err(Invalid::new(
                "env.reset_noise_scale",
                "must be a finite number ≥ 0",
            ));
        }
        if self.obs_velocity_clip.is_nan() || self.obs_velocity_clip <= 0.0 {
            return Err(Invalid::new("env.obs_velocity_clip", "must be > 0"));
        }
        Ok(())
    }
}

/// Every key written out: the resolved task as a config section (a run's `config.toml` records
/// what the preset expanded to, not only its name).
impl From<&EnvSpec> for EnvConfig {
    fn from(s: &EnvSpec) -> EnvConfig {
        EnvConfig {
            preset: Some(s.preset),
            model: s.model.clone(),
            frame_skip: Some(s.frame_skip),
            max_episode_steps: Some(s.max_episode_steps),
            forward_reward_weight: Some(s.forward_reward_weight),
            progress_reward: Some(s.progress_reward),
            healthy_reward: Some(s.healthy_reward),
            healthy_reward_on_fall: Some(s.healthy_reward_on_fall),
            ctrl_cost_weight: Some(s.ctrl_cost_weight),
            healthy_z_range: Some(s.healthy_z_range),
            healthy_angle_range: Some(s.healthy_angle_range),
            terminate_when_unhealthy: Some(s.terminate_when_unhealthy),
            reset_noise_scale: Some(s.reset_noise_scale),
            obs_velocity_clip: Some(s.obs_velocity_clip),
        }
    }
}

impl Default for EnvSpec {
    fn default() -> Self {
        EnvSpec::preset(Preset::Walker2dV4)
    }
}

/// `[low, high]`, exactly two numbers (serde's fixed arrays ignore extra elements).
fn pair<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f64; 2]>, D::Error> {
    let v: Vec<f64> = serde::Deserialize::deserialize(d)?;
    match v[..] {
        [lo, hi] => Ok(Some([lo, hi])),
        _ => Err(serde::de::Error::custom(format!(
            "expected [low, high], two numbers, got {}",
            v.len()
        ))),
    }
}
