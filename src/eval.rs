//! Evaluation: run checkpoints' policies for whole episodes and compare them (`walker eval`).
//!
//! A checkpoint alone rebuilds everything: the config (and so the env and the networks), the
//! weights and the observation normaliser. Episodes run in parallel, one env each, with reset
//! noise from `(seed, Env, episode)`; by default the policy's mean action is taken.

use std::path::{Path, PathBuf};

use faer::MatRef;
use serde::Serialize;

use crate::algo::agent::{ActScratch, Agent};
use crate::checkpoint::TensorBag;
use crate::config::{Config, Overrides, RunHome};
use crate::env::normalize::ObsNormalizer;
use crate::env::{EnvPool, EnvSpec, ModelText};
use crate::mujoco::Model;
use crate::nn::gaussian;
use crate::rng::{Rng, Stream};
use crate::state::TrainState;

/// One checkpoint's results.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct EvalResult {
    pub checkpoint: PathBuf,
    pub env_steps: u64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub mean_length: f64,
}

/// A policy rebuilt from a checkpoint.
pub(crate) struct LoadedPolicy {
    pub config: Config,
    /// The task the policy was trained on.
    pub env: EnvSpec,
    /// The MJCF it was trained on (the checkpoint's copy when it has one) and its compiled form.
    pub model_text: ModelText,
    pub model: Model,
    pub agent: Agent,
    pub obs_norm: ObsNormalizer,
    pub env_steps: u64,
}

/// Rebuilds the policy a checkpoint holds, after checking the whole checkpoint against its
/// embedded config and model (see [`TrainState::load`]). Notes about the model (its file
/// changed since training) go to stderr.
pub(crate) fn load_policy(path: &Path) -> anyhow::Result<LoadedPolicy> {
    let bag = TensorBag::load(path)?;
    let home = RunHome::Existing(crate::run_dir::of_checkpoint(path));
    let (plan, model) = crate::config::from_checkpoint(&bag, &Overrides::default(), home)?;
    let (st, _) = TrainState::load(&bag, &plan, plan.obs_dim, plan.act_dim)?;
    for note in &plan.notes {
        errln!("{note}");
    }
    Ok(LoadedPolicy {
        config: plan.config,
        env: plan.env,
        model_text: plan.model,
        model,
        agent: st.agent,
        obs_norm: st.obs_norm,
        env_steps: st.counters.env_steps,
    })
}

/// Runs `episodes` episodes of a checkpoint's policy on `threads` threads.
pub(crate) fn evaluate(
    path: &Path,
    episodes: usize,
    stochastic: bool,
    seed: u64,
    threads: usize,
) -> anyhow::Result<EvalResult> {
    let p = load_policy(path)?;
    let model = &p.model;
    let (od, ad) = (p.agent.obs_dim(), p.agent.act_dim());
    let mut returns = vec![f64::NAN; episodes];
    let mut lengths = vec![0usize; episodes];
    std::thread::scope(|s| -> anyhow::Result<()> {
        let mut pool = EnvPool::new(s, model, &p.env, episodes, threads, seed)?;
        let mut rngs: Vec<Rng> = (0..episodes)
            .map(|i| Rng::new(seed, Stream::Eval, i as u64))
            .collect();
        let mut scratch = ActScratch::default();
        let (mut norm, mut mean, mut values) = (
            vec![0.0; episodes * od],
            vec![0.0; episodes * ad],
            vec![0.0; episodes],
        );
        let mut actions = vec![0.0; episodes * ad];
        let log_std = p.agent.log_std().to_vec();
        let mut left = episodes;
        while left > 0 {
            p.obs_norm.normalize(&pool.batch().obs, &mut norm);
            let m = MatRef::from_column_major_slice(&norm, od, episodes);
            let steps = &pool.batch().episode_steps;
            p.agent
                .act_batch(m, steps, &mut scratch, &mut mean, &mut values);
            for e in 0..episodes {
                let mu = &mean[e * ad..(e + 1) * ad];
                let a = &mut actions[e * ad..(e + 1) * ad];
                if stochastic {
                    gaussian::sample(mu, &log_std, &mut rngs[e], a);
                } else {
                    a.copy_from_slice(mu);
                }
            }
            let b = pool.step(&actions)?;
            for e in 0..episodes {
                if b.outcome[e].done() && returns[e].is_nan() {
                    returns[e] = b.episode_return[e];
                    lengths[e] = b.episode_length[e];
                    left -= 1;
                }
            }
        }
        Ok(())
    })?;
    let n = episodes as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalResult {
        checkpoint: path.to_path_buf(),
        env_steps: p.env_steps,
        mean,
        std: var.sqrt(),
        min: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        mean_length: lengths.iter().sum::<usize>() as f64 / n,
        returns,
        lengths,
    })
}
