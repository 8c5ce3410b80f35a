//! Collecting a `[T, N]` batch of on-policy experience from the env pool.
//!
//! Layout: sample `k = t·N + n` is step `t` of env `n` (time-major). Per-sample vectors are
//! indexed by `k`; observations and actions are column-major matrices with one column per
//! sample (`[obs_dim, T·N]`, `[act_dim, T·N]`).
//!
//! The observation normaliser is frozen during a rollout and updated once afterwards from the
//! raw observations in sample order, so no statistic depends on thread timing.

mod gather;

use faer::MatRef;

use crate::env::{EnvError, EnvPool, Outcome};
use crate::nn::gaussian;
use crate::rng::{Rng, Stream};

use super::agent::{ActScratch, Agent};
use crate::env::normalize::ObsNormalizer;

/// One rollout's experience.
#[derive(Clone, Debug, Default)]
pub(crate) struct Rollout {
    pub steps: usize,
    pub envs: usize,
    /// `[obs_dim, T·N]`: normalised observations the policy acted on.
    pub obs: Vec<f64>,
    /// `[obs_dim, T·N]`: the same observations, raw (for the normaliser's update).
    pub raw_obs: Vec<f64>,
    /// `[obs_dim, T·N]`: the normalised true next observation `s_{t+1}` of each step: the next
    /// row's observation where the episode goes on, the final observation where it was
    /// truncated or terminated, the observation the next rollout starts from in the last row.
    pub next_obs: Vec<f64>,
    /// `[T·N]`: steps the episode had taken before `obs` (0 at a reset), for time features.
    pub time: Vec<usize>,
    /// `[act_dim, T·N]`: sampled actions before clipping.
    pub actions: Vec<f64>,
    /// `[T·N]`: log π(a|s) under the acting policy.
    pub logp: Vec<f64>,
    /// `[T·N]`: V(s_t).
    pub values: Vec<f64>,
    /// `[T·N]`: V(s_{t+1}) of the true next state (the final observation where the episode was
    /// truncated); 0 where it terminated.
    pub next_values: Vec<f64>,
    /// `[T·N]`: raw rewards.
    pub rewards: Vec<f64>,
    /// `[T·N]`: the walker fell or diverged (terminal, no bootstrap).
    pub terminated: Vec<bool>,
    /// `[T·N]`: the step limit cut the episode (bootstrap from `next_values`).
    pub truncated: Vec<bool>,
    /// Episodes that ended during the rollout, in sample order: (return, length).
    pub episodes: Vec<(f64, usize)>,
    /// The sample `k` at which each of `episodes` ended.
    pub episode_ends: Vec<usize>,
    /// Of those, how many ended because the simulation diverged.
    pub diverged: usize,
}

impl Rollout {
    /// Total samples `T·N`.
    pub(crate) fn len(&self) -> usize {
        self.steps * self.envs
    }
}

/// The acting side of training: per-env action streams and reusable buffers.
pub(crate) struct Collector {
    /// One action stream per env of the run, `(seed, Action, env)`; a pool that steps a share
    /// of the envs draws from its share's streams.
    pub action_rngs: Vec<Rng>,
    scratch: ActScratch,
    norm_obs: Vec<f64>,
    mean: Vec<f64>,
    values: Vec<f64>,
}

impl Collector {
    pub(crate) fn new(seed: u64, envs: usize) -> Collector {
        Collector {
            action_rngs: (0..envs)
                .map(|i| Rng::new(seed, Stream::Action, i as u64))
                .collect(),
            scratch: ActScratch::default(),
            norm_obs: Vec::new(),
            mean: Vec::new(),
            values: Vec::new(),
        }
    }

    /// Runs every env of `pool` for `steps` steps with the stochastic policy, filling `out`.
    pub(crate) fn collect(
        &mut self,
        pool: &mut EnvPool<'_>,
        agent: &Agent,
        norm: &ObsNormalizer,
        steps: usize,
        out: &mut Rollout,
    ) -> Result<(), EnvError> {
        let (n, od, ad) = (pool.n_envs(), pool.obs_dim(), pool.act_dim());
        let len = steps * n;
        out.steps = steps;
        out.envs = n;
        for v in [
            &mut out.logp,
            &mut out.values,
            &mut out.next_values,
            &mut out.rewards,
        ] {
            v.resize(len, 0.0);
        }
        out.obs.resize(len * od, 0.0);
        out.raw_obs.resize(len * od, 0.0);
        out.next_obs.resize(len * od, 0.0);
        out.time.resize(len, 0);
        out.actions.resize(len * ad, 0.0);
        out.terminated.resize(len, false);
        out.truncated.resize(len, false);
        out.episodes.clear();
        out.episode_ends.clear();
        out.diverged = 0;
        let share = pool.share().range();
        assert_eq!(
            self.action_rngs.len(),
            pool.share().total,
            "one action stream per env"
        );
        self.mean.resize(n * ad, 0.0);
        self.values.resize(n, 0.0);
        let log_std = agent.log_std().to_vec();
        for t in 0..steps {
            let rows = t * n..(t + 1) * n;
            let raw = &pool.batch().obs;
            out.raw_obs[rows.start * od..rows.end * od].copy_from_slice(raw);
            out.time[rows.clone()].copy_from_slice(&pool.batch().episode_steps);
            let obs = &mut out.obs[rows.start * od..rows.end * od];
            norm.normalize(raw, obs);
            let obs_m = MatRef::from_column_major_slice(obs, od, n);
            let steps = &out.time[rows.clone()];
            agent.act_batch(
                obs_m,
                steps,
                &mut self.scratch,
                &mut self.mean,
                &mut self.values,
            );
            out.values[rows.clone()].copy_from_slice(&self.values);
            let acts = &mut out.actions[rows.start * ad..rows.end * ad];
            for (e, rng) in self.action_rngs[share.clone()].iter_mut().enumerate() {
                let a = &mut acts[e * ad..(e + 1) * ad];
                gaussian::sample(&self.mean[e * ad..(e + 1) * ad], &log_std, rng, a);
                out.logp[rows.start + e] =
                    gaussian::log_prob_one(&self.mean[e * ad..(e + 1) * ad], &log_std, a);
            }
            let b = pool.step(acts)?;
            norm.normalize(
                &b.final_obs,
                &mut out.next_obs[rows.start * od..rows.end * od],
            );
            for e in 0..n {
                let k = rows.start + e;
                out.rewards[k] = b.reward[e];
                out.terminated[k] = b.outcome[e].terminal();
                out.truncated[k] = b.outcome[e] == Outcome::Truncated;
                if b.outcome[e].done() {
                    out.episodes
                        .push((b.episode_return[e], b.episode_length[e]));
                    out.episode_ends.push(k);
                    out.diverged += usize::from(b.outcome[e] == Outcome::Diverged);
                }
            }
            // Next-state values: the next row's values where the episode goes on (filled below),
            // the final observation's where it was truncated, nothing where it terminated.
            let truncated: Vec<usize> = (0..n).filter(|&e| out.truncated[rows.start + e]).collect();
            if !truncated.is_empty() {
                let b = pool.batch();
                self.norm_obs.resize(truncated.len() * od, 0.0);
                for (j, &e) in truncated.iter().enumerate() {
                    norm.normalize(
                        &b.final_obs[e * od..(e + 1) * od],
                        &mut self.norm_obs[j * od..(j + 1) * od],
                    );
                }
                let m = MatRef::from_column_major_slice(&self.norm_obs, od, truncated.len());
                let mut v = vec![0.0; truncated.len()];
                agent.values(m, &mut self.scratch, &mut v);
                for (&e, v) in truncated.iter().zip(v) {
                    out.next_values[rows.start + e] = v;
                }
            }
        }
        // Bootstrap values of the observations after the last step.
        self.norm_obs.resize(n * od, 0.0);
        norm.normalize(&pool.batch().obs, &mut self.norm_obs);
        let m = MatRef::from_column_major_slice(&self.norm_obs, od, n);
        agent.values(m, &mut self.scratch, &mut self.values);
        for t in 0..steps {
            for e in 0..n {
                let k = t * n + e;
                if out.terminated[k] {
                    out.next_values[k] = 0.0;
                } else if !out.truncated[k] {
                    out.next_values[k] = if t + 1 < steps {
                        out.values[k + n]
                    } else {
                        self.values[e]
                    };
                }
            }
        }
        Ok(())
    }
}
