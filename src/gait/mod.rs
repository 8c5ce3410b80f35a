//! Gait figures measured in the simulation (`walker gait`; definitions in `docs/gait.md`).
//!
//! A checkpoint's policy walks `walker eval`'s deterministic episodes: episode `e` is env `e`
//! of an eval pool (reset noise from `(seed, Env, e)`) driven by the policy's mean action, so
//! its return and length are the ones eval prints. After every env step the state is sampled
//! ([`trace`]): which feet touch the floor and with what normal force, from MuJoCo's own
//! contact list, and the legs' joint angles. Each episode's samples are reduced to sums
//! ([`figures::Tally`]) that are added in episode order, so the figures are the same bits for
//! any thread count; the figures and the gait's class ([`class`]) come from the sums.

pub(crate) mod class;
pub(crate) mod figures;
pub(crate) mod trace;

use std::path::{Path, PathBuf};

use faer::MatRef;
use serde::Serialize;

use crate::algo::agent::ActScratch;
use crate::env::{EnvSpec, WalkerEnv};
use crate::eval::LoadedPolicy;
use crate::mujoco::Model;

pub(crate) use class::GaitClass;
pub(crate) use figures::{Figures, Tally};
pub(crate) use trace::{Legs, Sample};

/// An actor for [`run_episodes`]: `act(obs, step, last sample, action)`.
pub(crate) type Act<'a> = dyn FnMut(&[f64], usize, &Sample, &mut [f64]) + 'a;

/// One checkpoint's gait.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct GaitResult {
    pub checkpoint: PathBuf,
    pub env_steps: u64,
    pub seed: u64,
    pub class: GaitClass,
    pub figures: Figures,
    /// Per episode, as `walker eval` reports them.
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

/// Runs episodes `0..episodes` of `model` under `spec` on up to `threads` threads, each
/// thread acting through its own actor from `actor()`, and returns each episode's sums and
/// (return, length), in episode order.
pub(crate) fn run_episodes<'a>(
    model: &Model,
    spec: &EnvSpec,
    legs: &Legs,
    seed: u64,
    episodes: usize,
    threads: usize,
    actor: &(dyn Fn() -> Box<Act<'a>> + Sync),
) -> anyhow::Result<Vec<(Tally, f64, usize)>> {
    let threads = threads.clamp(1, episodes.max(1));
    let chunks: Vec<std::ops::Range<usize>> = (0..threads)
        .map(|w| w * episodes / threads..(w + 1) * episodes / threads)
        .collect();
    let results = std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|range| {
                s.spawn(move || -> anyhow::Result<Vec<(Tally, f64, usize)>> {
                    let mut act = actor();
                    let mut out = Vec::new();
                    for e in range {
                        let mut env = WalkerEnv::new(model, spec, seed, e)?;
                        let t = trace::record(&mut env, legs, &mut *act)?;
                        out.push((Tally::of(&t), t.ret, t.samples.len()));
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a gait worker panicked"))
            .collect::<Vec<_>>()
    });
    let mut all = Vec::with_capacity(episodes);
    for r in results {
        all.extend(r?);
    }
    Ok(all)
}

/// An actor that takes the policy's mean action, as `walker eval` does by default.
fn policy_actor(p: &LoadedPolicy) -> Box<Act<'_>> {
    let od = p.agent.obs_dim();
    let mut scratch = ActScratch::default();
    let (mut norm, mut value) = (vec![0.0; od], vec![0.0; 1]);
    Box::new(
        move |obs: &[f64], step: usize, _: &Sample, action: &mut [f64]| {
            p.obs_norm.normalize(obs, &mut norm);
            let m = MatRef::from_column_major_slice(&norm, od, 1);
            p.agent
                .act_batch(m, &[step], &mut scratch, action, &mut value);
        },
    )
}

/// Measures the gait of a checkpoint's policy (its mean action) over `episodes` episodes.
pub(crate) fn measure(
    path: &Path,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> anyhow::Result<GaitResult> {
    let p = crate::eval::load_policy(path)?;
    let legs = Legs::of(&p.model, &p.model_text.name).map_err(crate::error::UsageError)?;
    let actor = || policy_actor(&p);
    let per_episode = run_episodes(&p.model, &p.env, &legs, seed, episodes, threads, &actor)?;
    let mut tally = Tally::default();
    for (t, _, _) in &per_episode {
        tally.merge(t);
    }
    let figures = tally.figures();
    Ok(GaitResult {
        checkpoint: path.to_path_buf(),
        env_steps: p.env_steps,
        seed,
        class: GaitClass::of(&figures),
        figures,
        returns: per_episode.iter().map(|e| e.1).collect(),
        lengths: per_episode.iter().map(|e| e.2).collect(),
    })
}

#[cfg(test)]
mod tests;
