//! `[fd]`: the policy search's knobs, with the ARS paper's Walker2d (V2-t) defaults, and
//! their checks.

use serde::{Deserialize, Serialize};

use crate::algo::{Learner, LearnerConfig, LearnerContext, Setup};
use crate::check::{count, positive, Invalid};
use crate::nn::Precision;

/// Which finite-difference rule turns test scores into a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum FdMethod {
    /// Kohl & Stone (2004): every parameter moved by −ε, 0 or +ε at random.
    KohlStone,
    /// Augmented Random Search (Mania, Guy & Recht 2018): two-sided Gaussian directions.
    #[default]
    Ars,
}

/// `[fd]`: the policy search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct FdConfig {
    /// "ars" (default) or "kohl-stone".
    pub method: FdMethod,
    /// Test directions per iteration: ARS's N (2N test policies, θ ± νδ), Kohl–Stone's
    /// number of test policies. Default 40.
    pub directions: usize,
    /// ARS: the b best directions (by max(r⁺, r⁻)) that make the step; b = directions is
    /// ARS V1/V2, b < directions the "-t" forms. Not used by Kohl–Stone. Default 30.
    pub top_directions: usize,
    /// ARS's α (θ += α/(b σ_R) Σ (r⁺ − r⁻) δ); Kohl–Stone's η (the length of every step).
    /// Default 0.03.
    pub step_size: f64,
    /// ARS's ν (the test policies are θ ± ν δ, δ ~ N(0, I)); Kohl–Stone's ε (each parameter
    /// moves by −ε, 0 or +ε). Default 0.025.
    pub noise: f64,
    /// Episodes each test policy is run for; its score is their mean. Default 1.
    pub episodes_per_policy: usize,
    /// Steps after which a test episode is cut (the env's step limit applies too). Default 1000.
    pub horizon: usize,
    /// A shorter horizon to start with (a curriculum): while the run has taken fewer than
    /// `warmup_steps` env steps, test episodes are cut at `warmup_horizon` instead. 0 (the
    /// default) for no warm-up; set both or neither.
    pub warmup_horizon: usize,
    /// Env steps before the switch to `horizon`: an iteration that starts at fewer uses
    /// `warmup_horizon`. Default 0.
    pub warmup_steps: u64,
    /// Split the warm-up into this many hill climbs, each from the starting policy; the one
    /// whose θ scores best at the warm-up horizon continues (`climbs.rs`). Default 1: one
    /// climb, no restarts.
    pub warmup_climbs: usize,
    /// The warm-up's own `noise` (ε or ν): iterations that cut at `warmup_horizon` probe
    /// this far, later ones `noise`. 0 (the default) is `noise` throughout. Needs a warm-up.
    pub warmup_noise: f64,
    /// Score test episodes without the survival bonus: `[env] healthy_reward` is subtracted
    /// from every step's reward (the ARS code's `shift` for Walker2d). The returns reported
    /// in metrics.csv keep it. Default true.
    pub remove_survival_bonus: bool,
}

impl Default for FdConfig {
    fn default() -> Self {
        FdConfig {
            method: FdMethod::Ars,
            directions: 40,
            top_directions: 30,
            step_size: 0.03,
            noise: 0.025,
            episodes_per_policy: 1,
            horizon: 1000,
            warmup_horizon: 0,
            warmup_steps: 0,
            warmup_climbs: 1,
            warmup_noise: 0.0,
            remove_survival_bonus: true,
        }
    }
}

impl FdConfig {
    /// Test policies per iteration.
    pub(crate) fn policies(&self) -> usize {
        match self.method {
            FdMethod::Ars => 2 * self.directions,
            FdMethod::KohlStone => self.directions,
        }
    }

    /// Test episodes per iteration.
    pub(crate) fn episodes(&self) -> usize {
        self.policies() * self.episodes_per_policy
    }

    /// How far the test policies of an iteration probe: `warmup_noise` in the warm-up (when
    /// set), `noise` after it.
    pub(crate) fn probe(&self, in_warmup: bool) -> f64 {
        if in_warmup && self.warmup_noise != 0.0 {
            self.warmup_noise
        } else {
            self.noise
        }
    }

    /// The longest horizon of the run.
    fn longest_horizon(&self) -> usize {
        self.horizon.max(self.warmup_horizon)
    }

    /// The memory of an iteration's test policies for an agent of `params` parameters: each a
    /// full parameter vector and a copy of the agent, and the directions they are made from.
    pub(crate) fn test_policy_need(&self, params: usize) -> crate::budget::Need {
        let n = self.policies();
        crate::budget::Need {
            key: "fd.directions",
            what: format!("{n} test policies of {params} parameters each"),
            bytes: 8.0 * params as f64 * (2.0 * n as f64 + self.directions as f64),
        }
    }

    /// The most env steps one iteration can take: every test episode to the longest horizon.
    pub(crate) fn most_steps_per_iteration(&self) -> u64 {
        (self.episodes() as u64).saturating_mul(self.longest_horizon() as u64)
    }
}

impl LearnerConfig for FdConfig {
    /// The most steps an env can take in one iteration: its share of the episodes, each cut
    /// at the longer of the two horizons.
    fn steps_per_env(&self) -> usize {
        self.longest_horizon()
    }

    /// Iterations vary in length (episodes end when the walker falls): the run stops at the
    /// first iteration that reaches `total_steps`.
    fn step_budget(&self, total_steps: u64, _batch: usize) -> u64 {
        total_steps
    }

    fn gamma(&self) -> f64 {
        1.0
    }

    fn normalize_reward(&self) -> bool {
        false
    }

    fn default_precision(&self) -> Precision {
        Precision::F64
    }

    fn check(&self, _cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        count("fd.directions", self.directions as u64, 100_000)?;
        count(
            "fd.episodes_per_policy",
            self.episodes_per_policy as u64,
            1_000,
        )?;
        count("fd.horizon", self.horizon as u64, 10_000_000)?;
        if (self.warmup_horizon == 0) != (self.warmup_steps == 0) {
            let missing = if self.warmup_horizon == 0 {
                "fd.warmup_horizon"
            } else {
                "fd.warmup_steps"
            };
            return Err(Invalid::new(
                missing,
                format!(
                    "a warm-up needs both keys, got warmup_horizon = {} and warmup_steps = {}",
                    self.warmup_horizon, self.warmup_steps
                ),
            )
            .hint("set both (for example 500 and 5_000_000), or leave both out for none"));
        }
        if self.warmup_horizon > 0 {
            count("fd.warmup_horizon", self.warmup_horizon as u64, 10_000_000)?;
        }
        count("fd.warmup_climbs", self.warmup_climbs as u64, 1_000)?;
        if self.warmup_climbs > 1 && self.warmup_steps < self.warmup_climbs as u64 {
            return Err(Invalid::new(
                "fd.warmup_climbs",
                format!(
                    "{} climbs share a warm-up of {} env steps: each needs at least one",
                    self.warmup_climbs, self.warmup_steps
                ),
            )
            .hint("set warmup_horizon and warmup_steps for a warm-up, or warmup_climbs = 1"));
        }
        positive("fd.step_size", self.step_size)?;
        positive("fd.noise", self.noise)?;
        if self.warmup_noise != 0.0 {
            positive("fd.warmup_noise", self.warmup_noise)?;
            if self.warmup_steps == 0 {
                return Err(Invalid::new(
                    "fd.warmup_noise",
                    "a warm-up noise needs a warm-up, and this run has none",
                )
                .hint("set warmup_horizon and warmup_steps, or leave warmup_noise out"));
            }
        }
        if self.method == FdMethod::Ars
            && (self.top_directions == 0 || self.top_directions > self.directions)
        {
            return Err(Invalid::new(
                "fd.top_directions",
                format!(
                    "must be between 1 and directions ({}), got {}",
                    self.directions, self.top_directions
                ),
            )
            .hint(format!(
                "use {} for plain ARS, fewer for its top-b form",
                self.directions
            )));
        }
        if self
            .episodes()
            .checked_mul(self.longest_horizon())
            .is_none()
        {
            return Err(Invalid::new(
                "fd.directions",
                "directions × episodes_per_policy × horizon is more env steps than this machine can count",
            ));
        }
        Ok(())
    }

    fn build(&self, setup: &Setup, _n_params: usize) -> Box<dyn Learner> {
        Box::new(super::Fd::new(self, setup))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The warm-up probes with `warmup_noise` when it is set, the rest of the run with
    /// `noise`; left at 0, `noise` is used throughout.
    #[test]
    fn the_warmup_probes_with_its_own_noise() {
        let mut cfg = FdConfig {
            noise: 0.02,
            warmup_horizon: 500,
            warmup_steps: 5_000_000,
            ..FdConfig::default()
        };
        assert_eq!((cfg.probe(true), cfg.probe(false)), (0.02, 0.02));
        cfg.warmup_noise = 0.05;
        assert_eq!((cfg.probe(true), cfg.probe(false)), (0.05, 0.02));
    }
}
