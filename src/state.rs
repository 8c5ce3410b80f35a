//! Everything a training run carries between updates, and its checkpoint form.
//!
//! Tensor names (all little-endian; F64 unless marked U64):
//! - every parameter segment under its layout name: `policy.l{i}.weight` `[in, out]` (as
//!   NumPy reads it: a layer computes `x @ W + b`; walker stores `[out, in]` column-major, the
//!   same bytes), `policy.l{i}.bias` `[out]`, `policy.log_std` `[act_dim]`, `value.l{i}.weight`,
//!   `value.l{i}.bias`;
//! - `adam.m.<segment>`, `adam.v.<segment>`: Adam's moments, same shapes (PPO: every segment;
//!   NAC: the value network's segments only, the policy moves by natural-gradient steps);
//! - `obs_norm.mean`, `obs_norm.var` `[obs_dim]`, `obs_norm.count` `[1]`;
//! - `reward_scale.returns` `[envs]`, `reward_scale.mean`, `reward_scale.var`, `reward_scale.count` `[1]`;
//! - `rng.shuffle` U64 `[4]`, `rng.action` U64 `[envs, 4]`;
//! - `env.qpos` `[envs, nq]`, `env.qvel`, `env.qacc_warmstart` `[envs, nv]`, `env.ctrl`
//!   `[envs, nu]`, `env.time`, `env.episode_return` `[envs]`, `env.steps` U64 `[envs]`,
//!   `env.rng` U64 `[envs, 4]`;
//! - `recent.returns` `[k]`, `recent.lengths` U64 `[k]`: the episodes in the return window;
//! - NAC only: `rng.subsample` U64 `[4]` (the Fisher-vector products' subsample stream;
//!   `rng.shuffle` is the value network's minibatch stream); once a random-feature basis exists,
//!   `nac.basis.projections` `[k, obs_dim]` (row `i` = pᵢ), `nac.basis.phases` `[k]`,
//!   `nac.basis.bandwidth` `[1]`;
//! - NAC-LSTD-Q, while its statistics hold data (forget β > 0, or an angle test waiting):
//!   `nac.lstdq.a` `[d, d]` (A column-major, so NumPy reads Aᵀ; d = m + n_θ, `[v; w]` order),
//!   `nac.lstdq.b` `[d]`, `nac.lstdq.z` `[envs, d]` (each env's open trace), `nac.lstdq.rows`
//!   U64 `[1]`, `nac.lstdq.since_update` U64 `[1]` (env steps since the actor moved),
//!   `nac.lstdq.angle_history` `[h, n_θ]` (the previous estimates of w, oldest first);
//! - eNAC: `nac.enac.psi_sums` `[M, n_θ]`, `nac.enac.returns` `[M]`, `nac.enac.extra` `[M, k]`
//!   (the M finished episodes not yet used), `nac.enac.open_valid` U64 `[envs]`,
//!   `nac.enac.open_psi` `[envs, n_θ]`, `nac.enac.open_return`, `nac.enac.open_discount`
//!   `[envs]`, `nac.enac.open_extra` `[envs, k]` (each env's episode in progress).
//!
//! Metadata: `format`, `format_version`, `algo`, `config` (the resolved TOML), `walker_version`,
//! `mujoco_version`, `update`, `env_steps`, `episodes`, `diverged`, `wall_seconds`,
//! `best_return`, `adam_t` (NAC: the value network's Adam steps), `obs_dim`, `act_dim`, `envs`.

use std::collections::VecDeque;

use crate::algo::agent::Agent;
use crate::algo::rollout::Collector;
use crate::algo::Learner;
use crate::algo::UpdateStats;
use crate::checkpoint::{CheckpointError, TensorBag};
use crate::config::Plan;
use crate::env::normalize::{ObsNormalizer, RewardScaler, RunningMeanStd};
use crate::env::EnvState;
use crate::metrics::MetricsRow;
use crate::mujoco::SimState;
use crate::nn::{AdamState, ParamLayout};
use crate::rng::Rng;

/// Run counters, checkpointed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Counters {
    pub update: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub diverged: u64,
    pub wall_seconds: f64,
    pub best_return: f64,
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
        }
    }
}

/// The learner's whole state.
pub struct TrainState {
    pub agent: Agent,
    pub learner: Learner,
    pub obs_norm: ObsNormalizer,
    pub reward_scaler: RewardScaler,
    pub collector: Collector,
    pub counters: Counters,
    /// The last `return_window` finished episodes: (return, length).
    pub recent: VecDeque<(f64, usize)>,
}

fn put_rms(bag: &mut TensorBag, prefix: &str, r: &RunningMeanStd) {
    bag.put_f64(&format!("{prefix}.mean"), &[r.mean.len()], &r.mean);
    bag.put_f64(&format!("{prefix}.var"), &[r.var.len()], &r.var);
    bag.put_f64(&format!("{prefix}.count"), &[1], &[r.count]);
}

fn get_rms(bag: &TensorBag, prefix: &str, dim: usize) -> Result<RunningMeanStd, CheckpointError> {
    Ok(RunningMeanStd {
        mean: bag.f64s(&format!("{prefix}.mean"), &[dim])?,
        var: bag.f64s(&format!("{prefix}.var"), &[dim])?,
        count: bag.f64s(&format!("{prefix}.count"), &[1])?[0],
    })
}

/// Writes random streams as one U64 tensor `[n, 4]` (or `[4]` for a single stream).
pub fn put_rngs(bag: &mut TensorBag, name: &str, rngs: &[Rng]) {
    let flat: Vec<u64> = rngs.iter().flat_map(|r| r.state()).collect();
    bag.put_u64(name, &[rngs.len(), 4], &flat);
}

/// Reads `n` streams written by [`put_rngs`].
pub fn get_rngs(bag: &TensorBag, name: &str, n: usize) -> Result<Vec<Rng>, CheckpointError> {
    Ok(bag
        .u64s(name, &[n, 4])?
        .chunks_exact(4)
        .map(|c| Rng::from_state([c[0], c[1], c[2], c[3]]))
        .collect())
}

/// Writes one random stream as a U64 tensor `[4]`.
pub fn put_rng(bag: &mut TensorBag, name: &str, rng: &Rng) {
    bag.put_u64(name, &[4], &rng.state());
}

/// Reads a stream written by [`put_rng`].
pub fn get_rng(bag: &TensorBag, name: &str) -> Result<Rng, CheckpointError> {
    let s = bag.u64s(name, &[4])?;
    Ok(Rng::from_state([s[0], s[1], s[2], s[3]]))
}

/// Writes Adam's moments for the layout's segments from offset `base` on (`adam.m.<segment>`,
/// `adam.v.<segment>`, shaped as the segments in the file; moment `i` belongs to parameter
/// `base + i`) and its step count (`adam_t`). Moments of an optimiser that has never been
/// sized (an empty state) are not written.
pub fn put_adam(bag: &mut TensorBag, layout: &ParamLayout, base: usize, adam: &AdamState) {
    if !adam.m.is_empty() {
        for seg in layout.segments().filter(|s| s.offset >= base) {
            let (shape, range) = (
                file_shape(&seg.shape),
                seg.offset - base..seg.offset - base + seg.len,
            );
            bag.put_f64(
                &format!("adam.m.{}", seg.name),
                &shape,
                &adam.m[range.clone()],
            );
            bag.put_f64(&format!("adam.v.{}", seg.name), &shape, &adam.v[range]);
        }
    }
    bag.set_meta("adam_t", adam.t);
}

/// Reads what [`put_adam`] wrote into `adam`, which must already cover the segments.
pub fn get_adam(
    bag: &TensorBag,
    layout: &ParamLayout,
    base: usize,
    adam: &mut AdamState,
) -> Result<(), CheckpointError> {
    for seg in layout.segments().filter(|s| s.offset >= base) {
        let (shape, range) = (
            file_shape(&seg.shape),
            seg.offset - base..seg.offset - base + seg.len,
        );
        adam.m[range.clone()].copy_from_slice(&bag.f64s(&format!("adam.m.{}", seg.name), &shape)?);
        adam.v[range].copy_from_slice(&bag.f64s(&format!("adam.v.{}", seg.name), &shape)?);
    }
    adam.t = bag.meta_num("adam_t")?;
    Ok(())
}

/// A segment's shape as stored in the file: 2-D weights `[out, in]` column-major are the same
/// bytes as `[in, out]` row-major, which is how safetensors readers see them.
pub fn file_shape(shape: &[usize]) -> Vec<usize> {
    shape.iter().rev().copied().collect()
}

/// Writes the agent's parameters (and only them): enough for `walker eval`.
pub fn put_params(bag: &mut TensorBag, agent: &Agent) {
    for seg in agent.layout.segments() {
        bag.put_f64(
            &seg.name,
            &file_shape(&seg.shape),
            &agent.params[seg.range()],
        );
    }
}

/// Reads parameters into `agent` (whose architecture must match).
pub fn get_params(bag: &TensorBag, agent: &mut Agent) -> Result<(), CheckpointError> {
    for seg in agent.layout.segments() {
        let v = bag.f64s(&seg.name, &file_shape(&seg.shape))?;
        agent.params[seg.range()].copy_from_slice(&v);
    }
    Ok(())
}

/// Reads the observation normaliser.
pub fn get_obs_norm(bag: &TensorBag, dim: usize) -> Result<ObsNormalizer, CheckpointError> {
    let mut n = ObsNormalizer::new(dim);
    n.rms = get_rms(bag, "obs_norm", dim)?;
    Ok(n)
}

impl TrainState {
    /// The checkpoint of this state plus the envs' states.
    pub fn to_bag(&self, plan: &Plan, envs: &[EnvState]) -> TensorBag {
        let mut bag = TensorBag::new();
        put_params(&mut bag, &self.agent);
        self.learner.save(&mut bag, &self.agent);
        put_rms(&mut bag, "obs_norm", &self.obs_norm.rms);
        let rs = &self.reward_scaler;
        bag.put_f64("reward_scale.returns", &[rs.returns.len()], &rs.returns);
        put_rms(&mut bag, "reward_scale", &rs.rms);
        let n = envs.len();
        put_rngs(&mut bag, "rng.action", &self.collector.action_rngs);
        let cat = |f: &dyn Fn(&SimState) -> &[f64]| -> Vec<f64> {
            envs.iter()
                .flat_map(|e| f(&e.sim).iter().copied())
                .collect()
        };
        let (nq, nv, nu) = (
            envs[0].sim.qpos.len(),
            envs[0].sim.qvel.len(),
            envs[0].sim.ctrl.len(),
        );
        bag.put_f64("env.qpos", &[n, nq], &cat(&|s| &s.qpos));
        bag.put_f64("env.qvel", &[n, nv], &cat(&|s| &s.qvel));
        bag.put_f64("env.ctrl", &[n, nu], &cat(&|s| &s.ctrl));
        bag.put_f64("env.qacc_warmstart", &[n, nv], &cat(&|s| &s.qacc_warmstart));
        let time: Vec<f64> = envs.iter().map(|e| e.sim.time).collect();
        bag.put_f64("env.time", &[n], &time);
        let ret: Vec<f64> = envs.iter().map(|e| e.episode_return).collect();
        bag.put_f64("env.episode_return", &[n], &ret);
        let steps: Vec<u64> = envs.iter().map(|e| e.steps as u64).collect();
        bag.put_u64("env.steps", &[n], &steps);
        let rng: Vec<u64> = envs.iter().flat_map(|e| e.rng).collect();
        bag.put_u64("env.rng", &[n, 4], &rng);
        let (rr, rl): (Vec<f64>, Vec<u64>) =
            self.recent.iter().map(|&(r, l)| (r, l as u64)).unzip();
        bag.put_f64("recent.returns", &[rr.len()], &rr);
        bag.put_u64("recent.lengths", &[rl.len()], &rl);

        let c = &self.counters;
        bag.set_meta("algo", self.learner.name());
        bag.set_meta("config", plan.config.to_toml());
        bag.set_meta("walker_version", env!("CARGO_PKG_VERSION"));
        bag.set_meta("mujoco_version", crate::mujoco::library_version());
        bag.set_meta("update", c.update);
        bag.set_meta("env_steps", c.env_steps);
        bag.set_meta("episodes", c.episodes);
        bag.set_meta("diverged", c.diverged);
        bag.set_meta("wall_seconds", c.wall_seconds);
        bag.set_meta("best_return", c.best_return);
        bag.set_meta("obs_dim", self.agent.obs_dim());
        bag.set_meta("act_dim", self.agent.act_dim());
        bag.set_meta("envs", n);
        bag
    }

    /// Loads a checkpoint into this freshly built state; returns the envs' states to restore.
    pub fn restore(
        &mut self,
        bag: &TensorBag,
        plan: &Plan,
    ) -> Result<Vec<EnvState>, CheckpointError> {
        get_params(bag, &mut self.agent)?;
        self.learner.restore(bag, &self.agent)?;
        let od = self.agent.obs_dim();
        self.obs_norm.rms = get_rms(bag, "obs_norm", od)?;
        let n = plan.config.run.envs;
        self.reward_scaler.returns = bag.f64s("reward_scale.returns", &[n])?;
        self.reward_scaler.rms = get_rms(bag, "reward_scale", 1)?;
        self.collector.action_rngs = get_rngs(bag, "rng.action", n)?;
        let nq = bag
            .shape("env.qpos")
            .map_or(0, |s| s.get(1).copied().unwrap_or(0));
        let nv = bag
            .shape("env.qvel")
            .map_or(0, |s| s.get(1).copied().unwrap_or(0));
        let nu = bag
            .shape("env.ctrl")
            .map_or(0, |s| s.get(1).copied().unwrap_or(0));
        let qpos = bag.f64s("env.qpos", &[n, nq])?;
        let qvel = bag.f64s("env.qvel", &[n, nv])?;
        let ctrl = bag.f64s("env.ctrl", &[n, nu])?;
        let warm = bag.f64s("env.qacc_warmstart", &[n, nv])?;
        let time = bag.f64s("env.time", &[n])?;
        let ret = bag.f64s("env.episode_return", &[n])?;
        let steps = bag.u64s("env.steps", &[n])?;
        let rng = bag.u64s("env.rng", &[n, 4])?;
        let envs = (0..n)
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
        let k = bag
            .shape("recent.returns")
            .map_or(0, |s| s.first().copied().unwrap_or(0));
        let rr = bag.f64s("recent.returns", &[k])?;
        let rl = bag.u64s("recent.lengths", &[k])?;
        self.recent = rr
            .into_iter()
            .zip(rl.into_iter().map(|l| l as usize))
            .collect();
        self.counters = Counters {
            update: bag.meta_num("update")?,
            env_steps: bag.meta_num("env_steps")?,
            episodes: bag.meta_num("episodes")?,
            diverged: bag.meta_num("diverged")?,
            wall_seconds: bag.meta_num("wall_seconds")?,
            best_return: bag.meta_num("best_return")?,
        };
        Ok(envs)
    }

    /// The metrics row after an update.
    pub fn metrics_row(&self, s: &UpdateStats, batch: usize, sim: f64, learn: f64) -> MetricsRow {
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
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clip_frac: s.clip_frac,
            explained_variance: s.explained_variance,
            grad_norm: s.grad_norm,
            lr: s.lr,
            log_std_mean: s.log_std_mean,
            diverged: c.diverged,
            steps_per_s: batch as f64 / (sim + learn),
            sim_seconds: sim,
            learn_seconds: learn,
        }
    }
}
