//! The Natural Actor-Critic as a learner of the one training loop (`docs/nac.md` §3–§5).
//!
//! Each update estimates the natural gradient `w = F⁻¹∇J` of the policy's parameters θ (mean
//! network and log-std) from one rollout, then steps `θ ← θ + α w` with the KL-normalised
//! `α = sqrt(2δ / wᵀFw)` (or a fixed α), halving α while the exact mean KL exceeds 1.5δ if
//! `max_backtracks > 0`, and floors the log-std at `log_std_min` (§5.1):
//!
//! - `variant = "cg"`: GAE advantages from the value MLP (fitted to λ-returns with the PPO value
//!   code, on a second thread) or LSTD(λ); `ĝ = (1/N) Σ ψ_t Â_t` from one backward pass;
//!   `(F + ρI) w = ĝ` by CG with Fisher-vector products on a random subsample (§5.2–5.3).
//! - `variant = "lstd"`: Peters' LSTD-Q(λ) critic on `[φ(x); ψ(x, u)]`, solved for `[v; w]`
//!   after each batch or when the angle test fires (§3).
//! - `variant = "episodic"`: eNAC, the regression of discounted episode returns on summed scores,
//!   once enough complete episodes have been collected (§4).
//!
//! A solve that fails (a singular system, a broken curvature) skips the actor step: the update
//! reports it as a warning, the metrics show a zero step size and count it in
//! `solve_failures`, and the end-of-run summary says how many there were.

use faer::MatRef;

use crate::algo::Setup;
use crate::checkpoint::{CheckpointError, Dim::Free, Dim::Is, Walk};
use crate::nn::{gaussian, AdamConfig, AdamState, Mlp, Precision};
use crate::parallel;
use crate::rng::{Rng, Stream};

use super::basis::{Basis, BasisConfig, BasisKind};
use super::cg::conjugate_gradient;
use super::config::{CriticKind, LstdUpdate, NacConfig, NacVariant};
use super::episodic::EnacState;
use super::lstd_variant::{env_rows, lstd_v, LstdqState, RowBlock};
use super::lstdq::AngleTest;
use super::policy::{Fisher, PolicyBatch, Samples};
use super::segments::env_major;
use super::step::{fisher_norm_sq, StepRule};
use super::NacError;
use crate::algo::advantage::{explained_variance, normalize_advantages};
use crate::algo::agent::Agent;
use crate::algo::gae::{gae, Transitions};
use crate::algo::rollout::Rollout;
use crate::algo::value::{fit, FitOptions, ValueLoss, ValueSide};
use crate::algo::{Collect, Learner, LearnerConfig, LearnerContext, RolloutLearner, Update};
use crate::check::Invalid;
use crate::metrics::{learner_columns, Columns};
use crate::sum::Split;

/// NAC's state between updates.
#[derive(Clone, Debug)]
pub(crate) struct Nac {
    pub cfg: NacConfig,
    threads: usize,
    /// `[run] shards`: the parts the policy's sums are added from.
    shards: usize,
    envs: usize,
    /// Episode step limit, for the time features `τ = t / horizon`.
    horizon: usize,
    /// Samples per value-network minibatch.
    minibatch: usize,
    /// Adam over the value network's parameters only.
    pub value_adam: AdamState,
    /// Value-network minibatch shuffles, `(seed, Shuffle, 0)`.
    pub value_rng: Rng,
    /// Fisher-vector-product subsamples, `(seed, Shuffle, 1)`.
    pub subsample_rng: Rng,
    /// The state basis, fixed at the first update that needs it.
    pub basis: Option<Basis>,
    pub lstdq: Option<LstdqState>,
    pub enac: Option<EnacState>,
    /// Updates whose solve failed, over the whole run (checkpointed).
    solve_failures: u64,
}

learner_columns! {
    /// NAC's columns of `metrics.csv`. A column a variant does not compute is NaN.
    pub(crate) struct NacStats {
        /// α of the actor step; 0 when the actor did not move (eNAC waiting for episodes, the
        /// angle test not yet agreeing, or a failed solve).
        step_size,
        /// The exact mean KL between the policy before and after the step (0 without a step).
        kl,
        /// NAC-CG: the predicted surrogate gain α ĝᵀw.
        predicted_gain,
        /// NAC-CG: conjugate-gradient iterations of the solve.
        cg_iters,
        /// NAC-CG: ‖ĝ‖, the norm of the vanilla policy gradient.
        grad_norm,
        /// ‖w‖, the norm of the natural gradient the step followed.
        natural_grad_norm,
        /// NAC-CG with the MLP critic: the value network's mean minibatch loss.
        value_loss,
        /// NAC-CG: explained variance of the critic's values for the λ-returns.
        explained_variance,
        /// eNAC: the RMS residual of the regression of returns on summed scores.
        enac_residual,
        /// The Gaussian policy's entropy after the update.
        entropy,
        /// The mean log standard deviation after the update.
        log_std_mean,
        /// Updates whose solve failed so far; each left the actor where it was.
        solve_failures,
    }
}

impl RolloutLearner for Nac {
    fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        _: f64,
        ranks: &dyn crate::sum::Exchange,
    ) -> Update {
        let split = Split::over(ranks, self.shards);
        let (stats, failure) = self.learn(agent, r, rewards, split);
        Update {
            metrics: stats.values(),
            warning: failure.map(|e| {
                format!(
                    "the NAC solve failed ({e}); the actor did not move ({} failed so far)",
                    self.solve_failures
                )
            }),
        }
    }
}

impl Learner for Nac {
    fn collect(&mut self) -> Collect<'_> {
        Collect::Rollouts(self)
    }

    fn columns(&self) -> &'static [&'static str] {
        NacStats::NAMES
    }

    fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        Nac::walk(self, w, agent)
    }

    fn summary(&self) -> Option<String> {
        (self.solve_failures > 0).then(|| {
            format!(
                "{} NAC updates failed to solve for the natural gradient and left the actor \
                 where it was (column solve_failures of metrics.csv)",
                self.solve_failures
            )
        })
    }
}

/// The result of one actor step.
struct Step {
    alpha: f64,
    kl: f64,
}

/// What the CG natural gradient is estimated from: the advantages `adv` `[T·N]` of the samples
/// `all` of the rollout `r`, with the Fisher-vector products on the subsample `fvp` when there
/// is one (`cg.fvp_subsample`).
struct CgBatch<'a> {
    r: &'a Rollout,
    adv: &'a [f64],
    all: &'a [usize],
    fvp: Option<&'a [usize]>,
}

impl Nac {
    pub(crate) fn new(cfg: &NacConfig, setup: &Setup) -> Nac {
        let seed = setup.seed;
        let batch = setup.batch;
        Nac {
            cfg: cfg.clone(),
            threads: setup.threads.max(1),
            shards: setup.shards,
            envs: setup.envs,
            horizon: setup.max_episode_steps,
            minibatch: (batch / cfg.cg.value_minibatches).max(1),
            value_adam: AdamState::new(0),
            value_rng: Rng::new(seed, Stream::Shuffle, 0),
            subsample_rng: Rng::new(seed, Stream::Shuffle, 1),
            basis: None,
            lstdq: None,
            enac: None,
            solve_failures: 0,
        }
    }

    fn parallel(&self) -> bool {
        self.threads >= 2
    }

    /// One update from a rollout; `rewards` `[T·N]` are the rewards to learn from. A solve
    /// that failed is returned beside the stats: the actor stayed where it was.
    /// One update on the rollout `r`; the policy's sums (gradient, Fisher-vector products,
    /// KL) are added from `split`'s parts.
    pub(crate) fn learn(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        split: Split<'_>,
    ) -> (NacStats, Option<NacError>) {
        let value_len = agent.value.param_range().len();
        if self.value_adam.m.len() != value_len {
            self.value_adam = AdamState::new(value_len);
        }
        let mut stats = NacStats {
            step_size: 0.0,
            kl: 0.0,
            ..NacStats::default()
        };
        let outcome = match self.cfg.variant {
            NacVariant::Cg => self.learn_cg(agent, r, rewards, &mut stats, split),
            NacVariant::Lstd => self.learn_lstd(agent, r, rewards, &mut stats, split),
            NacVariant::Episodic => self.learn_episodic(agent, r, rewards, &mut stats, split),
        };
        crate::nn::clear_upper_simd_state();
        let failure = outcome.err();
        if failure.is_some() {
            // A failed solve leaves the actor where it was.
            (stats.step_size, stats.kl) = (0.0, 0.0);
            self.solve_failures += 1;
        }
        stats.solve_failures = self.solve_failures as f64;
        stats.entropy = gaussian::entropy(agent.log_std());
        stats.log_std_mean = agent.log_std().iter().sum::<f64>() / agent.act_dim() as f64;
        (stats, failure)
    }

    fn step_rule(&self) -> StepRule {
        self.cfg.step_rule()
    }

    fn fisher(&self) -> Fisher {
        self.cfg.cg.fisher
    }

    /// `θ ← θ + α w` on the policy's parameters `pp` (`[n_μ + A]`), with `α` from `wfw = wᵀFw`,
    /// backtracking on the exact mean KL over `kl_batch`, and the log-std floor.
    fn actor_step(
        &self,
        kl_batch: &mut PolicyBatch<'_>,
        pp: &mut [f64],
        w: &[f64],
        wfw: f64,
    ) -> Result<Step, NacError> {
        let mut alpha = self.step_rule().step_size(wfw)?;
        if !w.iter().all(|x| x.is_finite()) {
            return Err(NacError::NonFinite {
                what: "natural gradient w",
            });
        }
        let nm = kl_batch.n_mean();
        let floor = self.cfg.log_std_min;
        let old = pp.to_vec();
        let candidate = |alpha: f64| -> Vec<f64> {
            let mut p: Vec<f64> = old.iter().zip(w).map(|(p, w)| p + alpha * w).collect();
            p[nm..].iter_mut().for_each(|s| *s = s.max(floor));
            p
        };
        let mut p = candidate(alpha);
        let mut kl = kl_batch.mean_kl(&p[..nm], &p[nm..]);
        let mut backtracks = 0;
        while backtracks < self.cfg.max_backtracks && kl > 1.5 * self.cfg.kl_target {
            alpha *= 0.5;
            p = candidate(alpha);
            kl = kl_batch.mean_kl(&p[..nm], &p[nm..]);
            backtracks += 1;
        }
        pp.copy_from_slice(&p);
        Ok(Step { alpha, kl })
    }

    /// The basis of `[nac.basis]`, built on the first call from `r`'s observations.
    fn ensure_basis(&mut self, r: &Rollout, obs_dim: usize) -> Result<&Basis, NacError> {
        if self.basis.is_none() {
            let sample = MatRef::from_row_major_slice(&r.obs, r.len(), obs_dim);
            self.basis = Some(Basis::new(&self.basis_config(obs_dim), Some(sample))?);
        }
        Ok(self.basis.as_ref().expect("just built"))
    }

    fn basis_config(&self, obs_dim: usize) -> BasisConfig {
        let b = &self.cfg.basis;
        BasisConfig {
            kind: b.kind,
            obs_dim,
            rff_features: b.rff_features,
            rff_bandwidth: b.rff_bandwidth,
            time_features: b.time_features,
            seed: b.seed,
        }
    }

    // ---------------------------------------------------------------------------------------
    // NAC-CG

    fn learn_cg(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        stats: &mut NacStats,
        split: Split<'_>,
    ) -> Result<(), NacError> {
        let len = r.len();
        let c = self.cfg.cg.clone();
        let gamma = self.cfg.gamma;
        // critic
        let lstd_values = match c.critic {
            CriticKind::Mlp => None,
            CriticKind::Lstd => Some(self.lstd_values(agent, r, rewards, split)?),
        };
        let (values, next_values) = match &lstd_values {
            Some((v, nv)) => (&v[..], &nv[..]),
            None => (&r.values[..], &r.next_values[..]),
        };
        let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
        let steps = Transitions {
            rewards,
            values,
            next_values,
            terminated: &r.terminated,
            truncated: &r.truncated,
            envs: r.envs,
        };
        gae(&steps, gamma, c.gae_lambda, &mut adv, &mut ret);
        stats.explained_variance = explained_variance(values, &ret);
        let mut a = adv.clone();
        if c.norm_adv {
            normalize_advantages(&mut a);
        }
        // Fisher-vector products on a random subsample.
        let all: Vec<usize> = (0..len).collect();
        let sub = if c.fvp_subsample < 1.0 {
            let keep = ((c.fvp_subsample * len as f64).ceil() as usize).clamp(1, len);
            let mut order = all.clone();
            self.subsample_rng.shuffle(&mut order);
            order.truncate(keep);
            order.sort_unstable();
            Some(order)
        } else {
            None
        };

        let value_start = agent.value.param_range().start;
        let policy_mlp = agent.policy.clone();
        let value_mlp = agent.value.standalone();
        let (pp, vp) = agent.params.split_at_mut(value_start);
        let fit_value = c.critic == CriticKind::Mlp;
        let opts = FitOptions {
            loss: ValueLoss {
                clip: None,
                coef: 1.0,
            },
            epochs: c.value_epochs,
            minibatch: self.minibatch,
            adam: AdamConfig::new(c.value_lr),
            lr: c.value_lr,
            max_grad_norm: 0.0,
        };
        // The value fit writes the value network's Adam state and stream while the policy step
        // reads `self`: take them out for the duration.
        let mut value_adam = std::mem::replace(&mut self.value_adam, AdamState::new(0));
        let mut value_rng = self.value_rng.clone();
        let two = self.parallel();
        // The value fit runs on a second thread beside the policy step, unless the ranks share
        // its gradients: only this thread talks to them.
        let beside = two && fit_value && !split.shared();
        let mut policy_step = || {
            let parallel = two && !beside; // the policy's halves get the threads left
            let batch = CgBatch {
                r,
                adv: &a,
                all: &all,
                fvp: sub.as_deref(),
            };
            self.cg_policy_step(&policy_mlp, pp, batch, parallel, split)
        };
        let fit_with = |split: Split<'_>| {
            fit_value.then(|| {
                let AdamState { m, v, t } = &mut value_adam;
                let mut side = ValueSide::new(value_mlp, vp, m, v);
                fit(&mut side, r, &ret, &opts, &mut value_rng, t, split)
            })
        };
        let (step, value_loss) = if split.shared() {
            let step = policy_step();
            (step, fit_with(split))
        } else {
            let shards = split.shards();
            parallel::join(beside, policy_step, || fit_with(Split::here(shards)))
        };
        self.value_adam = value_adam;
        self.value_rng = value_rng;
        stats.value_loss = value_loss.unwrap_or(f64::NAN);
        let (s, g_norm, iters, predicted, w_norm) = step?;
        stats.step_size = s.alpha;
        stats.kl = s.kl;
        stats.grad_norm = g_norm;
        stats.natural_grad_norm = w_norm;
        stats.cg_iters = iters as f64;
        stats.predicted_gain = predicted;
        Ok(())
    }

    /// The CG natural gradient from `batch` and the actor step on the policy's parameters `pp`.
    /// Returns the step, `‖ĝ‖`, the CG iterations, the predicted surrogate gain `α ĝᵀw` and
    /// `‖w‖`.
    fn cg_policy_step(
        &self,
        mlp: &Mlp,
        pp: &mut [f64],
        batch: CgBatch<'_>,
        parallel: bool,
        split: Split<'_>,
    ) -> Result<(Step, f64, usize, f64, f64), NacError> {
        let CgBatch {
            r,
            adv,
            all,
            fvp: sub,
        } = batch;
        let c = &self.cfg.cg;
        let nm = mlp.param_range().end;
        let ad = mlp.n_out();
        let log_std = pp[nm..nm + ad].to_vec();
        let (obs, actions) = (&r.obs, &r.actions);
        let on = |idx| Samples { obs, actions, idx };
        let mut full = PolicyBatch::new(mlp, pp, &log_std, on(all), parallel, split);
        let inv_n = 1.0 / all.len() as f64;
        let g: Vec<f64> = full
            .weighted_score_sum(adv)
            .into_iter()
            .map(|x| x * inv_n)
            .collect();
        let g_norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
        let kind = self.fisher();
        let (w, iters, wfw) = {
            let mut sub_batch =
                sub.map(|s| PolicyBatch::new(mlp, pp, &log_std, on(s), parallel, split));
            let fb = match &mut sub_batch {
                Some(b) => b,
                None => &mut full,
            };
            let res = conjugate_gradient(
                |v, out| fb.fisher_product(kind, v, out),
                &g,
                c.damping,
                c.iters,
                c.tol,
            );
            let wfw = fisher_norm_sq(|v, out| fb.fisher_product(kind, v, out), &res.x)
                + c.damping * res.x.iter().map(|x| x * x).sum::<f64>();
            (res.x, res.iterations, wfw)
        };
        let step = self.actor_step(&mut full, &mut pp[..nm + ad], &w, wfw)?;
        let gw: f64 = g.iter().zip(&w).map(|(a, b)| a * b).sum();
        let predicted = step.alpha * gw;
        let w_norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        Ok((step, g_norm, iters, predicted, w_norm))
    }

    /// `critic = "lstd"`: LSTD(λ) on the basis, fitted to this rollout; returns `V(s_t)` and
    /// `V(s_{t+1})` `[T·N]`.
    fn lstd_values(
        &mut self,
        agent: &Agent,
        r: &Rollout,
        rewards: &[f64],
        split: Split<'_>,
    ) -> Result<(Vec<f64>, Vec<f64>), NacError> {
        let (gamma, lambda, ridge) = (self.cfg.gamma, self.cfg.cg.gae_lambda, self.cfg.lstdq.ridge);
        let (horizon, parallel) = (self.horizon, self.parallel());
        let basis = self.ensure_basis(r, agent.obs_dim())?;
        let m = basis.dim();
        let rows = env_rows(basis, r, rewards, horizon, parallel);
        let acc = lstd_v(&rows, m, gamma, lambda, parallel, split)?;
        let (v, _) = acc.solve(ridge)?;
        let (mut values, mut next) = (vec![0.0; r.len()], vec![0.0; r.len()]);
        for (e, rw) in rows.iter().enumerate() {
            for t in 0..r.steps {
                let k = t * r.envs + e;
                let dot = |mat: &faer::Mat<f64>| (0..m).map(|j| mat[(t, j)] * v[j]).sum::<f64>();
                values[k] = dot(&rw.phi);
                next[k] = if r.terminated[k] {
                    0.0
                } else {
                    dot(&rw.next_phi)
                };
            }
        }
        Ok((values, next))
    }

    // ---------------------------------------------------------------------------------------
    // NAC-LSTD-Q(λ)

    fn learn_lstd(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        stats: &mut NacStats,
        split: Split<'_>,
    ) -> Result<(), NacError> {
        let (parallel, horizon) = (self.parallel(), self.horizon);
        let l = self.cfg.lstdq.clone();
        let gamma = self.cfg.gamma;
        let basis = self.ensure_basis(r, agent.obs_dim())?.clone();
        let m = basis.dim();
        let mlp = agent.policy.clone();
        let nm = mlp.param_range().end;
        let n = nm + agent.act_dim();
        let idx = env_major(r.steps, r.envs);
        let log_std = agent.log_std().to_vec();
        let samples = Samples {
            obs: &r.obs,
            actions: &r.actions,
            idx: &idx,
        };
        let mut pb = PolicyBatch::new(&mlp, &agent.params, &log_std, samples, parallel, split);
        let psi = pb.scores();
        let rows = env_rows(&basis, r, rewards, horizon, parallel);
        if self.lstdq.is_none() {
            let angle = AngleTest::new(l.angle_deg, l.angle_window)?;
            self.lstdq = Some(LstdqState::new(m, n, r.envs, angle));
        }
        let block = match l.update {
            LstdUpdate::Batch => r.steps,
            LstdUpdate::Angle => (l.check_every / r.envs).max(1),
        };
        let mut t0 = 0;
        while t0 < r.steps {
            let t1 = (t0 + block).min(r.steps);
            let st = self.lstdq.as_mut().expect("built above");
            let block = RowBlock {
                rows: &rows,
                psi: psi.as_ref(),
                steps: r.steps,
                t: t0..t1,
            };
            st.accumulate(&block, gamma, l.trace_decay, parallel, split)?;
            t0 = t1;
            let (_, w) = st.acc.solve(l.ridge)?;
            let fire = match l.update {
                LstdUpdate::Batch => true,
                LstdUpdate::Angle => {
                    let agreed = st.angle.push(&w);
                    agreed || st.since_update >= l.max_steps_between_updates as u64
                }
            };
            if !fire {
                continue;
            }
            let kind = self.fisher();
            let wfw = fisher_norm_sq(|v, out| pb.fisher_product(kind, v, out), &w);
            let step = self.actor_step(&mut pb, &mut agent.params[..n], &w, wfw)?;
            stats.step_size = step.alpha;
            stats.kl = step.kl;
            stats.natural_grad_norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            let st = self.lstdq.as_mut().expect("built above");
            st.forget(l.forget)?;
            // The rest of this rollout was collected by the old policy.
            break;
        }
        Ok(())
    }

    // ---------------------------------------------------------------------------------------
    // eNAC

    fn learn_episodic(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        stats: &mut NacStats,
        split: Split<'_>,
    ) -> Result<(), NacError> {
        let parallel = self.parallel();
        let gamma = self.cfg.gamma;
        let od = agent.obs_dim();
        let e = self.cfg.episodic.clone();
        let basis = if e.start_features {
            Some(self.ensure_basis(r, od)?.clone())
        } else {
            None
        };
        let k = basis.as_ref().map_or(0, start_dim);
        let mlp = agent.policy.clone();
        let n = mlp.param_range().end + agent.act_dim();
        let idx = env_major(r.steps, r.envs);
        let log_std = agent.log_std().to_vec();
        let samples = Samples {
            obs: &r.obs,
            actions: &r.actions,
            idx: &idx,
        };
        let mut pb = PolicyBatch::new(&mlp, &agent.params, &log_std, samples, parallel, split);
        let psi = pb.scores();
        let state = self
            .enac
            .get_or_insert_with(|| EnacState::new(n, k, r.envs));
        let mut phi = vec![0.0; basis.as_ref().map_or(0, |b| b.dim())];
        state.push_rollout(r, rewards, psi.as_ref(), gamma, |s, out| {
            if let Some(b) = &basis {
                b.eval(&r.obs[s * od..(s + 1) * od], 0.0, &mut phi);
                start_features(b, &phi, out);
            }
        });
        if state.episodes() < e.episodes {
            return Ok(());
        }
        let sol = state.solve();
        state.clear();
        let sol = sol?;
        let kind = self.fisher();
        let wfw = fisher_norm_sq(|v, out| pb.fisher_product(kind, v, out), &sol.w);
        let step = self.actor_step(&mut pb, &mut agent.params[..n], &sol.w, wfw)?;
        stats.step_size = step.alpha;
        stats.kl = step.kl;
        stats.natural_grad_norm = sol.w.iter().map(|x| x * x).sum::<f64>().sqrt();
        stats.enac_residual = sol.rms_residual;
        Ok(())
    }

    // ---------------------------------------------------------------------------------------
    // checkpoints

    /// The value network's Adam moments (`adam.m.value.*`, `adam.v.value.*`, `adam_t`; only
    /// once an MLP critic has been fitted), the random streams (`rng.shuffle`,
    /// `rng.subsample`), the random-feature basis once built (`nac.basis.*`; the other bases
    /// follow from the config) and the LSTD-Q or eNAC statistics that carry over between
    /// updates (`nac.lstdq.*`, `nac.enac.*`).
    pub(crate) fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        w.adam(
            &agent.layout,
            agent.value.param_range().start,
            &mut self.value_adam,
        )?;
        w.rng("rng.shuffle", &mut self.value_rng)?;
        w.rng("rng.subsample", &mut self.subsample_rng)?;
        let od = agent.obs_dim();
        let bad = |w: &Walk<'_>, e: NacError| w.error(format!("NAC state: {e}"));
        let cfg = self.basis_config(od);
        let rff = self.basis.as_ref().filter(|b| !b.phases().is_empty());
        if w.has("nac.basis.projections", rff.is_some()) {
            let (mut p, mut c, mut nu) = rff.map_or((Vec::new(), Vec::new(), 0.0), |b| {
                (b.projections().to_vec(), b.phases().to_vec(), b.bandwidth())
            });
            w.f64s("nac.basis.projections", &[Free, Is(od)], &mut p)?;
            w.f64s("nac.basis.phases", &[Is(p.len() / od.max(1))], &mut c)?;
            w.scalar("nac.basis.bandwidth", &mut nu)?;
            if w.is_loading() {
                let b = Basis::from_parts(cfg.kind, od, cfg.time_features, p, c, nu);
                self.basis = Some(b.map_err(|e| bad(w, e))?);
            }
        } else if w.is_loading() && cfg.kind != BasisKind::Rff {
            self.basis = Some(Basis::new(&cfg, None).map_err(|e| bad(w, e))?);
        }
        let lstdq = self.lstdq.as_ref().filter(|l| l.holds_data());
        if w.has("nac.lstdq.a", lstdq.is_some()) {
            let m = self.basis.as_ref().map_or(0, |b| b.dim());
            let n = agent.policy_range().len();
            let d = m + n;
            let (mut a, mut b, mut z, mut rows, mut since, mut hist) = match lstdq {
                Some(l) => (
                    l.acc.a_flat(),
                    l.acc.b().to_vec(),
                    l.traces.clone(),
                    l.acc.rows(),
                    l.since_update,
                    l.angle.history().flatten().copied().collect(),
                ),
                None => Default::default(),
            };
            w.f64s("nac.lstdq.a", &[Is(d), Is(d)], &mut a)?;
            w.f64s("nac.lstdq.b", &[Is(d)], &mut b)?;
            w.f64s("nac.lstdq.z", &[Is(self.envs), Is(d)], &mut z)?;
            w.count("nac.lstdq.rows", &mut rows)?;
            w.count("nac.lstdq.since_update", &mut since)?;
            w.f64s("nac.lstdq.angle_history", &[Free, Is(n)], &mut hist)?;
            if w.is_loading() {
                let l = &self.cfg.lstdq;
                let mut angle =
                    AngleTest::new(l.angle_deg, l.angle_window).map_err(|e| bad(w, e))?;
                for h in hist.chunks_exact(n.max(1)) {
                    angle.push(h);
                }
                let acc = super::lstdq::LstdQ::from_flat(m, n, &a, &b, &vec![0.0; d], rows)
                    .map_err(|e| bad(w, e))?;
                self.lstdq = Some(LstdqState {
                    acc,
                    traces: z,
                    angle,
                    since_update: since,
                });
            }
        }
        // Checkpoints from before the failure count existed start it from 0.
        if w.has("nac.solve_failures", true) {
            w.count("nac.solve_failures", &mut self.solve_failures)?;
        }
        let envs = self.envs;
        if w.has("nac.enac.psi_sums", self.enac.is_some()) {
            let n = agent.policy_range().len();
            let e = self.enac.get_or_insert_with(|| EnacState::new(n, 0, envs));
            let mut valid: Vec<u64> = e.open_valid.iter().map(|&v| u64::from(v)).collect();
            w.f64s("nac.enac.psi_sums", &[Free, Is(n)], &mut e.psi_sums)?;
            let m = e.psi_sums.len() / n.max(1);
            w.f64s("nac.enac.returns", &[Is(m)], &mut e.returns)?;
            w.f64s("nac.enac.open_extra", &[Is(envs), Free], &mut e.open_extra)?;
            e.k = e.open_extra.len() / envs.max(1);
            w.f64s("nac.enac.extra", &[Is(m), Is(e.k)], &mut e.extra)?;
            w.u64s("nac.enac.open_valid", &[Is(envs)], &mut valid)?;
            w.f64s("nac.enac.open_psi", &[Is(envs), Is(n)], &mut e.open_psi)?;
            w.f64s("nac.enac.open_return", &[Is(envs)], &mut e.open_return)?;
            w.f64s("nac.enac.open_discount", &[Is(envs)], &mut e.open_discount)?;
            e.open_valid = valid.iter().map(|&v| v != 0).collect();
        }
        Ok(())
    }
}

/// eNAC's start features: `φ(x̄₀)` without the constant and without the time features (all zero
/// at `τ = 0`, so they would make the regression singular).
fn start_dim(b: &Basis) -> usize {
    b.dim() - 1 - if b.time_features() { 3 } else { 0 }
}

fn start_features(b: &Basis, phi: &[f64], out: &mut [f64]) {
    let o = b.obs_dim();
    out[..o].copy_from_slice(&phi[1..=o]);
    let rest = 1 + o + if b.time_features() { 3 } else { 0 };
    out[o..].copy_from_slice(&phi[rest..]);
}

/// What the `[nac]` section answers the training loop; its checks are [`NacConfig::check`]'s.
impl LearnerConfig for NacConfig {
    fn steps_per_env(&self) -> usize {
        self.steps_per_env
    }
    fn gamma(&self) -> f64 {
        self.gamma
    }
    fn normalize_reward(&self) -> bool {
        self.normalize_reward
    }
    /// f64: the solvers work with small differences of Fisher-vector products.
    fn default_precision(&self) -> Precision {
        Precision::F64
    }
    fn check(&self, cx: &LearnerContext<'_>) -> Result<(), Invalid> {
        NacConfig::check(self, cx)
    }
    fn build(&self, setup: &Setup, _n_params: usize) -> Box<dyn Learner> {
        Box::new(Nac::new(self, setup))
    }
}
