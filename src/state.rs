//! Everything a training run carries between updates, and its checkpoint form.
//!
//! [`TrainState::walk`] names every tensor and metadata key of a checkpoint once, for save and
//! load alike; the learner adds its own through [`crate::algo::Learner::walk`]. The format, with
//! every name, dtype and shape, is described in `docs/checkpoint.md`.

use std::collections::VecDeque;

use crate::algo::agent::Agent;
use crate::algo::rollout::Collector;
use crate::algo::{Iteration, Learner, Update};
use crate::checkpoint::{CheckpointError, Dim::Free, Dim::Is, TensorBag, Walk};
use crate::config::Plan;
use crate::env::normalize::{ObsNormalizer, RewardScaler};
use crate::env::EnvState;
use crate::metrics::MetricsRow;
use crate::mujoco::SimState;

/// Run counters, checkpointed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Counters {
    pub update: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub diverged: u64,
    pub wall_seconds: f64,
    pub best_return: f64,
    /// The best mean return of an evaluation so far (`[run] eval_every`).
    pub best_eval_return: f64,
}

impl Default for Counters {
    fn default() -> Self {
        Counters {
            update: 0,
            env_steps: 0,
            episodes: 0,
            diverged: 0,
            wall_seconds: 0.0,
            best_return: f64::NEG_INFINITY,
            best_eval_return: f64::NEG_INFINITY,
        }
    }
}

/// The learner's whole state.
pub(crate) struct TrainState {
    pub agent: Agent,
    pub learner: Box<dyn Learner>,
    pub obs_norm: ObsNormalizer,
    pub reward_scaler: RewardScaler,
    pub collector: Collector,
    pub counters: Counters,
    /// The last `return_window` finished episodes: (return, length).
    pub recent: VecDeque<(f64, usize)>,
}

impl TrainState {
    /// A run's state before its first update: an agent initialised from the run's seed.
    pub(crate) fn new(plan: &Plan, obs_dim: usize, act_dim: usize) -> TrainState {
        let (seed, n) = (plan.config.run.seed, plan.config.run.envs);
        let agent = Agent::new(&plan.config.policy, plan.precision, obs_dim, act_dim, seed);
        TrainState {
            learner: plan.learner(agent.params.len()),
            agent,
            obs_norm: ObsNormalizer::new(obs_dim),
            reward_scaler: RewardScaler::new(n, plan.gamma),
            collector: Collector::new(seed, n),
            counters: Counters::default(),
            recent: VecDeque::new(),
        }
    }

    /// The state a checkpoint holds, checked whole before anything uses it: its metadata
    /// against `plan` (learner, sizes), every tensor's dtype and shape, every number finite,
    /// and no tensor left that the state does not own. Returns the envs' states too.
    pub(crate) fn load(
        bag: &TensorBag,
        plan: &Plan,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<(TrainState, Vec<EnvState>), CheckpointError> {
        let mut st = TrainState::new(plan, obs_dim, act_dim);
        let mut envs = Vec::new();
        let mut w = Walk::loading(bag);
        st.walk(&mut w, plan, &mut envs)?;
        w.finish(&format!(
            "a {} checkpoint of this config",
            plan.config.algo_name()
        ))?;
        if let Some((steps, budget)) = plan.counters {
            crate::checkpoint::check_counters(bag, steps, budget)?;
        }
        Ok((st, envs))
    }

    /// Every field of the run's state, walked in one order to save or to load a checkpoint.
    /// `envs` are the pool's env states: saved from, or (on load) replaced by the file's.
    /// Header metadata (`algo`, `config`, versions) is written on save; on load the sizes
    /// (`obs_dim`, `act_dim`, `envs`) are checked against the state built from the config.
    pub(crate) fn walk(
        &mut self,
        w: &mut Walk<'_>,
        plan: &Plan,
        envs: &mut Vec<EnvState>,
    ) -> Result<(), CheckpointError> {
        w.meta_is("algo", plan.config.algo_name().to_string())?;
        if !w.is_loading() {
            w.meta("config", &mut plan.config.to_toml())?;
            w.meta(crate::config::MODEL_META, &mut plan.model.xml.clone())?;
            w.meta("walker_version", &mut env!("CARGO_PKG_VERSION").to_string())?;
            w.meta("mujoco_version", &mut crate::mujoco::library_version())?;
        }
        let (od, ad, n) = (
            self.agent.obs_dim(),
            self.agent.act_dim(),
            plan.config.run.envs,
        );
        w.meta_is("obs_dim", od)?;
        w.meta_is("act_dim", ad)?;
        w.meta_is("envs", n)?;
        w.params(&self.agent.layout, &mut self.agent.params)?;
        self.learner.walk(w, &self.agent)?;
        w.running_stats("obs_norm", od, &mut self.obs_norm.rms)?;
        let rs = &mut self.reward_scaler;
        w.f64s("reward_scale.returns", &[Is(n)], &mut rs.returns)?;
        w.running_stats("reward_scale", 1, &mut rs.rms)?;
        w.rngs("rng.action", n, &mut self.collector.action_rngs)?;
        walk_envs(w, n, envs)?;
        let (mut returns, mut lengths): (Vec<f64>, Vec<u64>) =
            self.recent.iter().map(|&(r, l)| (r, l as u64)).unzip();
        w.f64s("recent.returns", &[Free], &mut returns)?;
        w.u64s("recent.lengths", &[Is(returns.len())], &mut lengths)?;
        self.recent = returns
            .into_iter()
            .zip(lengths.into_iter().map(|l| l as usize))
            .collect();
        let c = &mut self.counters;
        w.meta("update", &mut c.update)?;
        w.meta("env_steps", &mut c.env_steps)?;
        w.meta("episodes", &mut c.episodes)?;
        w.meta("diverged", &mut c.diverged)?;
        w.meta("wall_seconds", &mut c.wall_seconds)?;
        w.meta("best_return", &mut c.best_return)?;
        // Only a run that evaluates writes it: the checkpoints of the others keep their keys.
        if plan.config.run.eval_every > 0 {
            w.meta("best_eval_return", &mut c.best_eval_return)?;
        }
        Ok(())
    }

    /// Counts the step `it` into the run's counters and its finished episodes into the recent
    /// window of `window` episodes; `wall_seconds` is the run's wall time so far.
    pub(crate) fn record(&mut self, it: &Iteration, window: usize, wall_seconds: f64) {
        let c = &mut self.counters;
        c.update += 1;
        c.env_steps += it.steps;
        c.episodes += it.episodes.len() as u64;
        c.diverged += it.diverged;
        c.wall_seconds = wall_seconds;
        for &e in &it.episodes {
            self.recent.push_back(e);
            if self.recent.len() > window {
                self.recent.pop_front();
            }
        }
    }

    /// The metrics row after an update.
    pub(crate) fn metrics_row(
        &self,
        u: &Update,
        batch: usize,
        sim: f64,
        comm: f64,
        learn: f64,
    ) -> MetricsRow {
        let c = &self.counters;
        let k = self.recent.len() as f64;
        let (mut mean, mut min, mut max, mut len) = (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
        if k > 0.0 {
            mean = self.recent.iter().map(|e| e.0).sum::<f64>() / k;
            min = self
                .recent
                .iter()
                .map(|e| e.0)
                .fold(f64::INFINITY, f64::min);
            max = self
                .recent
                .iter()
                .map(|e| e.0)
                .fold(f64::NEG_INFINITY, f64::max);
            len = self.recent.iter().map(|e| e.1 as f64).sum::<f64>() / k;
        }
        MetricsRow {
            update: c.update,
            env_steps: c.env_steps,
            wall_seconds: c.wall_seconds,
            episodes: c.episodes,
            return_mean: mean,
            return_min: min,
            return_max: max,
            length_mean: len,
            learner: u.metrics.clone(),
            diverged: c.diverged,
            steps_per_s: batch as f64 / (sim + comm + learn),
            sim_seconds: sim,
            comm_seconds: comm,
            learn_seconds: learn,
            eval: None,
        }
    }
}

/// Every env's simulation state and episode progress: `env.qpos` `[envs, nq]`, `env.qvel`,
/// `env.qacc_warmstart` `[envs, nv]`, `env.ctrl` `[envs, nu]`, `env.time`,
/// `env.episode_return` `[envs]`, `env.steps` U64 `[envs]`, `env.rng` U64 `[envs, 4]`.
fn walk_envs(w: &mut Walk<'_>, n: usize, envs: &mut Vec<EnvState>) -> Result<(), CheckpointError> {
    let cat = |f: &dyn Fn(&SimState) -> &[f64]| -> Vec<f64> {
        envs.iter()
            .flat_map(|e| f(&e.sim).iter().copied())
            .collect()
    };
    let (mut qpos, mut qvel, mut ctrl, mut warm) = (
        cat(&|s| &s.qpos),
        cat(&|s| &s.qvel),
        cat(&|s| &s.ctrl),
        cat(&|s| &s.qacc_warmstart),
    );
    let mut time: Vec<f64> = envs.iter().map(|e| e.sim.time).collect();
    let mut ret: Vec<f64> = envs.iter().map(|e| e.episode_return).collect();
    let mut steps: Vec<u64> = envs.iter().map(|e| e.steps as u64).collect();
    let mut rng: Vec<u64> = envs.iter().flat_map(|e| e.rng).collect();
    w.f64s("env.qpos", &[Is(n), Free], &mut qpos)?;
    w.f64s("env.qvel", &[Is(n), Free], &mut qvel)?;
    let nv = qvel.len() / n.max(1);
    w.f64s("env.ctrl", &[Is(n), Free], &mut ctrl)?;
    w.f64s("env.qacc_warmstart", &[Is(n), Is(nv)], &mut warm)?;
    w.f64s("env.time", &[Is(n)], &mut time)?;
    w.f64s("env.episode_return", &[Is(n)], &mut ret)?;
    w.u64s("env.steps", &[Is(n)], &mut steps)?;
    w.u64s("env.rng", &[Is(n), Is(4)], &mut rng)?;
    if w.is_loading() {
        let (nq, nu) = (qpos.len() / n.max(1), ctrl.len() / n.max(1));
        *envs = (0..n)
            .map(|i| EnvState {
                sim: SimState {
                    time: time[i],
                    qpos: qpos[i * nq..(i + 1) * nq].to_vec(),
                    qvel: qvel[i * nv..(i + 1) * nv].to_vec(),
                    ctrl: ctrl[i * nu..(i + 1) * nu].to_vec(),
                    qacc_warmstart: warm[i * nv..(i + 1) * nv].to_vec(),
                },
                steps: steps[i] as usize,
                episode_return: ret[i],
                rng: [rng[4 * i], rng[4 * i + 1], rng[4 * i + 2], rng[4 * i + 3]],
            })
            .collect();
    }
    Ok(())
}
