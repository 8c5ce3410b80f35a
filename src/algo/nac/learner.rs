//! The Natural Actor-Critic as a learner of the one training loop (`notes/nac.md` §3–§5).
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
//! A solve that fails (a singular system, a broken curvature) skips the actor step; the metrics
//! show it as a zero step size (`lr = 0`).

use faer::MatRef;

use crate::checkpoint::{CheckpointError, TensorBag};
use crate::config::{
    BasisKindConfig, CriticKind, FisherKind, LstdUpdate, NacConfig, NacVariant, Plan, RffBandwidth,
    StepRuleKind,
};
use crate::nn::{gaussian, AdamConfig, AdamState, Mlp};
use crate::parallel;
use crate::rng::{Rng, Stream};
use crate::state::{get_adam, get_rng, put_adam, put_rng};

use super::basis::{Bandwidth, Basis, BasisConfig, BasisKind};
use super::cg::conjugate_gradient;
use super::episodic::EnacState;
use super::lstd_variant::{env_rows, lstd_v, LstdqState};
use super::lstdq::AngleTest;
use super::policy::{Fisher, PolicyBatch};
use super::segments::env_major;
use super::step::{fisher_norm_sq, StepRule};
use super::NacError;
use crate::algo::advantage::{explained_variance, normalize_advantages};
use crate::algo::agent::Agent;
use crate::algo::gae::gae;
use crate::algo::rollout::Rollout;
use crate::algo::value::{fit, FitOptions, ValueLoss, ValueSide};
use crate::algo::UpdateStats;

/// NAC's state between updates.
#[derive(Clone, Debug)]
pub struct Nac {
    pub cfg: NacConfig,
    threads: usize,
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
}

/// The result of one actor step.
struct Step {
    alpha: f64,
    kl: f64,
}

impl Nac {
    pub fn new(plan: &Plan) -> Nac {
        let seed = plan.config.run.seed;
        Nac {
            cfg: plan.config.nac.clone(),
            threads: plan.threads.max(1),
            envs: plan.config.run.envs,
            horizon: plan.env.max_episode_steps,
            minibatch: plan.minibatch,
            value_adam: AdamState::new(0),
            value_rng: Rng::new(seed, Stream::Shuffle, 0),
            subsample_rng: Rng::new(seed, Stream::Shuffle, 1),
            basis: None,
            lstdq: None,
            enac: None,
        }
    }

    fn parallel(&self) -> bool {
        self.threads >= 2
    }

    /// One update from a rollout; `rewards` `[T·N]` are the rewards to learn from.
    pub fn learn(&mut self, agent: &mut Agent, r: &Rollout, rewards: &[f64]) -> UpdateStats {
        let value_len = agent.value.param_range().len();
        if self.value_adam.m.len() != value_len {
            self.value_adam = AdamState::new(value_len);
        }
        let mut stats = match self.cfg.variant {
            NacVariant::Cg => self.learn_cg(agent, r, rewards),
            NacVariant::Lstd => self.learn_lstd(agent, r, rewards),
            NacVariant::Episodic => self.learn_episodic(agent, r, rewards),
        };
        crate::nn::clear_upper_simd_state();
        stats.entropy = gaussian::entropy(agent.log_std());
        stats.log_std_mean = agent.log_std().iter().sum::<f64>() / agent.act_dim() as f64;
        stats
    }

    fn step_rule(&self) -> StepRule {
        match self.cfg.step_rule {
            StepRuleKind::Kl => StepRule::Kl {
                kl_target: self.cfg.kl_target,
            },
            StepRuleKind::Fixed => StepRule::Fixed { lr: self.cfg.lr },
        }
    }

    fn fisher(&self) -> Fisher {
        match self.cfg.cg.fisher {
            FisherKind::Analytic => Fisher::Analytic,
            FisherKind::Sampled => Fisher::Sampled,
        }
    }

    /// `θ ← θ + α w` on the policy's parameters `pp` (`[n_μ + A]`), with `α` from `wfw = wᵀFw`,
    /// backtracking on the exact mean KL over `kl_batch`, and the log-std floor.
    fn actor_step(
        &self,
        kl_batch: &mut PolicyBatch,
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
            kind: match b.kind {
                BasisKindConfig::Linear => BasisKind::Linear,
                BasisKindConfig::Quadratic => BasisKind::Quadratic,
                BasisKindConfig::Rff => BasisKind::Rff,
            },
            obs_dim,
            rff_features: b.rff_features,
            rff_bandwidth: match b.rff_bandwidth {
                RffBandwidth::Auto => Bandwidth::Auto,
                RffBandwidth::Fixed(v) => Bandwidth::Fixed(v),
            },
            time_features: b.time_features,
            seed: b.seed,
        }
    }

    // ---------------------------------------------------------------------------------------
    // NAC-CG

    fn learn_cg(&mut self, agent: &mut Agent, r: &Rollout, rewards: &[f64]) -> UpdateStats {
        let len = r.len();
        let c = self.cfg.cg.clone();
        let gamma = self.cfg.gamma;
        let mut stats = UpdateStats::default();
        // critic
        let lstd_values = match c.critic {
            CriticKind::Mlp => None,
            CriticKind::Lstd => match self.lstd_values(agent, r, rewards) {
                Ok(v) => Some(v),
                Err(_) => {
                    stats.lr = 0.0;
                    stats.epochs = 0;
                    return stats;
                }
            },
        };
        let (values, next_values) = match &lstd_values {
            Some((v, nv)) => (&v[..], &nv[..]),
            None => (&r.values[..], &r.next_values[..]),
        };
        let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
        gae(
            rewards,
            values,
            next_values,
            &r.terminated,
            &r.truncated,
            r.envs,
            gamma,
            c.gae_lambda,
            &mut adv,
            &mut ret,
        );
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

        let split = agent.value.param_range().start;
        let policy_mlp = agent.policy.clone();
        let value_mlp = agent.value.standalone();
        let (pp, vp) = agent.params.split_at_mut(split);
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
        let (step, value_loss) = parallel::join(
            two && fit_value,
            // With the value fit on the second thread, the policy's halves share this one.
            || {
                self.cg_policy_step(
                    &policy_mlp,
                    pp,
                    r,
                    &a,
                    &all,
                    sub.as_deref(),
                    two && !fit_value,
                )
            },
            || {
                fit_value.then(|| {
                    let AdamState { m, v, t } = &mut value_adam;
                    let mut side = ValueSide::new(value_mlp, vp, m, v);
                    fit(&mut side, r, &ret, &opts, &mut value_rng, t)
                })
            },
        );
        self.value_adam = value_adam;
        self.value_rng = value_rng;
        stats.value_loss = value_loss.unwrap_or(f64::NAN);
        match step {
            Ok((s, g_norm, iters, predicted)) => {
                stats.lr = s.alpha;
                stats.approx_kl = s.kl;
                stats.grad_norm = g_norm;
                stats.epochs = iters;
                stats.policy_loss = -predicted;
            }
            Err(_) => {
                stats.lr = 0.0;
                stats.approx_kl = 0.0;
            }
        }
        stats
    }

    /// The CG natural gradient and the actor step on the policy's parameters `pp`. Returns the
    /// step, `‖ĝ‖`, the CG iterations and the predicted surrogate gain `α ĝᵀw`.
    #[allow(clippy::too_many_arguments)]
    fn cg_policy_step(
        &self,
        mlp: &Mlp,
        pp: &mut [f64],
        r: &Rollout,
        adv: &[f64],
        all: &[usize],
        sub: Option<&[usize]>,
        parallel: bool,
    ) -> Result<(Step, f64, usize, f64), NacError> {
        let c = &self.cfg.cg;
        let nm = mlp.param_range().end;
        let ad = mlp.n_out();
        let log_std = pp[nm..nm + ad].to_vec();
        let mut full = PolicyBatch::new(mlp, pp, &log_std, &r.obs, &r.actions, all, parallel);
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
                sub.map(|s| PolicyBatch::new(mlp, pp, &log_std, &r.obs, &r.actions, s, parallel));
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
        Ok((step, g_norm, iters, predicted))
    }

    /// `critic = "lstd"`: LSTD(λ) on the basis, fitted to this rollout; returns `V(s_t)` and
    /// `V(s_{t+1})` `[T·N]`.
    fn lstd_values(
        &mut self,
        agent: &Agent,
        r: &Rollout,
        rewards: &[f64],
    ) -> Result<(Vec<f64>, Vec<f64>), NacError> {
        let (gamma, lambda, ridge) = (self.cfg.gamma, self.cfg.cg.gae_lambda, self.cfg.lstdq.ridge);
        let (horizon, parallel) = (self.horizon, self.parallel());
        let basis = self.ensure_basis(r, agent.obs_dim())?;
        let m = basis.dim();
        let rows = env_rows(basis, r, rewards, horizon, parallel);
        let acc = lstd_v(&rows, m, gamma, lambda, parallel)?;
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

    fn learn_lstd(&mut self, agent: &mut Agent, r: &Rollout, rewards: &[f64]) -> UpdateStats {
        let mut stats = UpdateStats {
            lr: 0.0,
            approx_kl: 0.0,
            ..UpdateStats::default()
        };
        // A failed solve leaves the actor where it was (lr 0 in the metrics).
        if self.lstd_rollout(agent, r, rewards, &mut stats).is_err() {
            stats.lr = 0.0;
        }
        stats
    }

    fn lstd_rollout(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        stats: &mut UpdateStats,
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
        let mut pb = PolicyBatch::new(
            &mlp,
            &agent.params,
            &log_std,
            &r.obs,
            &r.actions,
            &idx,
            parallel,
        );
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
            st.accumulate(
                &rows,
                psi.as_ref(),
                r.steps,
                t0,
                t1,
                gamma,
                l.trace_decay,
                parallel,
            )?;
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
            stats.lr = step.alpha;
            stats.approx_kl = step.kl;
            stats.epochs = 1;
            stats.grad_norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            let st = self.lstdq.as_mut().expect("built above");
            st.forget(l.forget)?;
            // The rest of this rollout was collected by the old policy.
            break;
        }
        Ok(())
    }

    // ---------------------------------------------------------------------------------------
    // eNAC

    fn learn_episodic(&mut self, agent: &mut Agent, r: &Rollout, rewards: &[f64]) -> UpdateStats {
        let mut stats = UpdateStats {
            lr: 0.0,
            approx_kl: 0.0,
            ..UpdateStats::default()
        };
        if self
            .episodic_rollout(agent, r, rewards, &mut stats)
            .is_err()
        {
            stats.lr = 0.0;
        }
        stats
    }

    fn episodic_rollout(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        stats: &mut UpdateStats,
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
        let mut pb = PolicyBatch::new(
            &mlp,
            &agent.params,
            &log_std,
            &r.obs,
            &r.actions,
            &idx,
            parallel,
        );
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
        stats.epochs = 0;
        if state.episodes() < e.episodes {
            return Ok(());
        }
        let sol = state.solve();
        state.clear();
        let sol = sol?;
        let kind = self.fisher();
        let wfw = fisher_norm_sq(|v, out| pb.fisher_product(kind, v, out), &sol.w);
        let step = self.actor_step(&mut pb, &mut agent.params[..n], &sol.w, wfw)?;
        stats.lr = step.alpha;
        stats.approx_kl = step.kl;
        stats.epochs = 1;
        stats.grad_norm = sol.w.iter().map(|x| x * x).sum::<f64>().sqrt();
        stats.value_loss = sol.rms_residual;
        Ok(())
    }

    // ---------------------------------------------------------------------------------------
    // checkpoints

    /// Writes the value network's Adam moments (`adam.m.value.*`, `adam.v.value.*`, `adam_t`),
    /// the random streams (`rng.shuffle`, `rng.subsample`), the basis once built
    /// (`nac.basis.*`) and the LSTD-Q or eNAC statistics that carry over between updates.
    pub fn save(&self, bag: &mut TensorBag, agent: &Agent) {
        // The value network's Adam exists only once an MLP critic has been fitted.
        put_adam(
            bag,
            &agent.layout,
            agent.value.param_range().start,
            &self.value_adam,
        );
        put_rng(bag, "rng.shuffle", &self.value_rng);
        put_rng(bag, "rng.subsample", &self.subsample_rng);
        // Only random features have parameters; the other bases follow from the config.
        if let Some(b) = self.basis.as_ref().filter(|b| !b.phases().is_empty()) {
            let k = b.phases().len();
            bag.put_f64("nac.basis.projections", &[k, b.obs_dim()], b.projections());
            bag.put_f64("nac.basis.phases", &[k], b.phases());
            bag.put_f64("nac.basis.bandwidth", &[1], &[b.bandwidth()]);
        }
        if let Some(l) = self.lstdq.as_ref().filter(|l| l.holds_data()) {
            let d = l.acc.dim();
            bag.put_f64("nac.lstdq.a", &[d, d], &l.acc.a_flat());
            bag.put_f64("nac.lstdq.b", &[d], l.acc.b());
            bag.put_f64("nac.lstdq.z", &[self.envs, d], &l.traces);
            bag.put_u64("nac.lstdq.rows", &[1], &[l.acc.rows()]);
            bag.put_u64("nac.lstdq.since_update", &[1], &[l.since_update]);
            let (_, n) = l.acc.dims();
            let hist: Vec<f64> = l.angle.history().flatten().copied().collect();
            bag.put_f64(
                "nac.lstdq.angle_history",
                &[hist.len() / n.max(1), n],
                &hist,
            );
        }
        if let Some(e) = &self.enac {
            let (m, n, k) = (e.episodes(), e.n, e.k);
            bag.put_f64("nac.enac.psi_sums", &[m, n], &e.psi_sums);
            bag.put_f64("nac.enac.returns", &[m], &e.returns);
            bag.put_f64("nac.enac.extra", &[m, k], &e.extra);
            let valid: Vec<u64> = e.open_valid.iter().map(|&v| u64::from(v)).collect();
            bag.put_u64("nac.enac.open_valid", &[self.envs], &valid);
            bag.put_f64("nac.enac.open_psi", &[self.envs, n], &e.open_psi);
            bag.put_f64("nac.enac.open_return", &[self.envs], &e.open_return);
            bag.put_f64("nac.enac.open_discount", &[self.envs], &e.open_discount);
            bag.put_f64("nac.enac.open_extra", &[self.envs, k], &e.open_extra);
        }
    }

    /// Reads what [`Nac::save`] wrote.
    pub fn restore(&mut self, bag: &TensorBag, agent: &Agent) -> Result<(), CheckpointError> {
        let value = agent.value.param_range();
        let first = agent.layout.segments().find(|s| s.offset == value.start);
        let fitted = first.is_some_and(|s| bag.shape(&format!("adam.m.{}", s.name)).is_some());
        self.value_adam = AdamState::new(if fitted { value.len() } else { 0 });
        if fitted {
            get_adam(bag, &agent.layout, value.start, &mut self.value_adam)?;
        } else {
            self.value_adam.t = bag.meta_num("adam_t")?;
        }
        self.value_rng = get_rng(bag, "rng.shuffle")?;
        self.subsample_rng = get_rng(bag, "rng.subsample")?;
        let od = agent.obs_dim();
        let bad = |e: NacError| CheckpointError {
            path: bag.origin.clone(),
            reason: format!("NAC state: {e}"),
        };
        let cfg = self.basis_config(od);
        if let Some(&[k, _]) = bag.shape("nac.basis.projections") {
            let p = bag.f64s("nac.basis.projections", &[k, od])?;
            let c = bag.f64s("nac.basis.phases", &[k])?;
            let nu = bag.f64s("nac.basis.bandwidth", &[1])?[0];
            let b = Basis::from_parts(cfg.kind, od, cfg.time_features, p, c, nu).map_err(bad)?;
            self.basis = Some(b);
        } else if cfg.kind != BasisKind::Rff {
            self.basis = Some(Basis::new(&cfg, None).map_err(bad)?);
        }
        if let Some(&[d, _]) = bag.shape("nac.lstdq.a") {
            let m = self.basis.as_ref().map_or(0, |b| b.dim());
            let n = d - m;
            let a = bag.f64s("nac.lstdq.a", &[d, d])?;
            let b = bag.f64s("nac.lstdq.b", &[d])?;
            let z = bag.f64s("nac.lstdq.z", &[self.envs, d])?;
            let rows = bag.u64s("nac.lstdq.rows", &[1])?[0];
            let since = bag.u64s("nac.lstdq.since_update", &[1])?[0];
            let h = bag.shape("nac.lstdq.angle_history").map_or(0, |s| s[0]);
            let hist = bag.f64s("nac.lstdq.angle_history", &[h, n])?;
            let l = &self.cfg.lstdq;
            let mut angle = AngleTest::new(l.angle_deg, l.angle_window).map_err(bad)?;
            for w in hist.chunks_exact(n.max(1)) {
                angle.push(w);
            }
            let acc =
                super::lstdq::LstdQ::from_flat(m, n, &a, &b, &vec![0.0; d], rows).map_err(bad)?;
            self.lstdq = Some(LstdqState {
                acc,
                traces: z,
                angle,
                since_update: since,
            });
        }
        if let Some(&[m, n]) = bag.shape("nac.enac.psi_sums") {
            let k = bag.shape("nac.enac.extra").map_or(0, |s| s[1]);
            let envs = self.envs;
            let valid = bag.u64s("nac.enac.open_valid", &[envs])?;
            self.enac = Some(EnacState {
                n,
                k,
                psi_sums: bag.f64s("nac.enac.psi_sums", &[m, n])?,
                returns: bag.f64s("nac.enac.returns", &[m])?,
                extra: bag.f64s("nac.enac.extra", &[m, k])?,
                open_valid: valid.iter().map(|&v| v != 0).collect(),
                open_psi: bag.f64s("nac.enac.open_psi", &[envs, n])?,
                open_return: bag.f64s("nac.enac.open_return", &[envs])?,
                open_discount: bag.f64s("nac.enac.open_discount", &[envs])?,
                open_extra: bag.f64s("nac.enac.open_extra", &[envs, k])?,
            });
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
