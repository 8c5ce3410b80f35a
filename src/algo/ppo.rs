//! The PPO update (Schulman et al. 2017, "Proximal Policy Optimization Algorithms", eq. 7 and 9)
//! with the MuJoCo details of Huang et al. 2022: per-minibatch advantage normalisation, clipped
//! value loss, global gradient-norm clipping, Adam with eps 1e-5 and a linearly annealed rate.

use faer::{Mat, MatRef};

use crate::config::PpoConfig;
use crate::nn::{self, gaussian, AdamConfig, AdamState, MlpWorkspace};
use crate::rng::{Rng, Stream};

use super::agent::Agent;
use super::ppo_loss::{
    clipped_surrogate, clipped_value_loss, explained_variance, normalize_advantages, value_loss,
};
use super::rollout::Rollout;
use super::UpdateStats;

/// PPO's state between updates: the optimiser and the minibatch shuffle stream.
pub struct Ppo {
    pub cfg: PpoConfig,
    pub adam: AdamState,
    pub shuffle: Rng,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    order: Vec<usize>,
    obs: Vec<f64>,
    actions: Vec<f64>,
    old_logp: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
    old_v: Vec<f64>,
    new_logp: Vec<f64>,
    d_logp: Vec<f64>,
    d_v: Vec<f64>,
    v: Vec<f64>,
    grads: Vec<f64>,
    policy_ws: MlpWorkspace,
    value_ws: MlpWorkspace,
}

impl Ppo {
    pub fn new(cfg: &PpoConfig, n_params: usize, seed: u64) -> Ppo {
        Ppo {
            cfg: cfg.clone(),
            adam: AdamState::new(n_params),
            shuffle: Rng::new(seed, Stream::Shuffle, 0),
            scratch: Scratch::default(),
        }
    }

    /// One update: `epochs` passes of shuffled minibatches over the rollout, at learning rate `lr`.
    /// `adv` and `ret` are the rollout's GAE advantages and λ-returns `[T·N]`.
    pub fn update(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        adv: &[f64],
        ret: &[f64],
        lr: f64,
        minibatch: usize,
    ) -> UpdateStats {
        let c = self.cfg.clone();
        let adam_cfg = AdamConfig {
            eps: c.adam_eps,
            ..AdamConfig::new(lr)
        };
        let (od, ad, len) = (agent.obs_dim(), agent.act_dim(), r.len());
        let s = &mut self.scratch;
        s.order.clear();
        s.order.extend(0..len);
        s.grads.resize(agent.params.len(), 0.0);
        for v in [
            &mut s.old_logp,
            &mut s.adv,
            &mut s.ret,
            &mut s.old_v,
            &mut s.new_logp,
            &mut s.d_logp,
            &mut s.d_v,
            &mut s.v,
        ] {
            v.resize(minibatch, 0.0);
        }
        s.obs.resize(od * minibatch, 0.0);
        s.actions.resize(ad * minibatch, 0.0);
        let mut d_mean = Mat::<f64>::zeros(ad, minibatch);
        let mut d_out_v = Mat::<f64>::zeros(1, minibatch);
        let mut sums = Sums::default();
        let mut epochs_run = 0;
        'epochs: for _ in 0..c.epochs {
            epochs_run += 1;
            self.shuffle.shuffle(&mut s.order);
            let mut epoch_kl = 0.0;
            let mut epoch_batches = 0.0;
            for mb in s.order.chunks_exact(minibatch) {
                for (j, &k) in mb.iter().enumerate() {
                    s.obs[j * od..(j + 1) * od].copy_from_slice(&r.obs[k * od..(k + 1) * od]);
                    s.actions[j * ad..(j + 1) * ad]
                        .copy_from_slice(&r.actions[k * ad..(k + 1) * ad]);
                    s.old_logp[j] = r.logp[k];
                    s.adv[j] = adv[k];
                    s.ret[j] = ret[k];
                    s.old_v[j] = r.values[k];
                }
                if c.norm_adv {
                    normalize_advantages(&mut s.adv);
                }
                s.grads.fill(0.0);
                let obs = MatRef::from_column_major_slice(&s.obs, od, minibatch);
                let acts = MatRef::from_column_major_slice(&s.actions, ad, minibatch);

                // Policy: clipped surrogate and entropy bonus.
                let log_std = agent.params[agent.log_std.clone()].to_vec();
                let mean = agent.policy.forward(&agent.params, obs, &mut s.policy_ws);
                gaussian::log_prob_into(mean, &log_std, acts, &mut s.new_logp);
                let sur =
                    clipped_surrogate(&s.new_logp, &s.old_logp, &s.adv, c.clip, &mut s.d_logp);
                d_mean.fill(0.0);
                let mut d_log_std = vec![0.0; ad];
                gaussian::log_prob_grad(
                    mean,
                    &log_std,
                    acts,
                    &s.d_logp,
                    d_mean.as_mut(),
                    &mut d_log_std,
                );
                let entropy = gaussian::entropy(&log_std);
                gaussian::entropy_grad(&log_std, -c.ent_coef, &mut d_log_std);
                agent.policy.backward(
                    &agent.params,
                    &mut s.policy_ws,
                    d_mean.as_ref(),
                    &mut s.grads,
                );
                for (g, d) in s.grads[agent.log_std.clone()].iter_mut().zip(&d_log_std) {
                    *g += d;
                }

                // Value: (clipped) squared error.
                let v = agent.value.forward(&agent.params, obs, &mut s.value_ws);
                for j in 0..minibatch {
                    s.v[j] = v[(0, j)];
                }
                let vloss = if c.clip_value {
                    clipped_value_loss(&s.v, &s.old_v, &s.ret, c.clip, &mut s.d_v)
                } else {
                    value_loss(&s.v, &s.ret, &mut s.d_v)
                };
                for j in 0..minibatch {
                    d_out_v[(0, j)] = c.vf_coef * s.d_v[j];
                }
                agent.value.backward(
                    &agent.params,
                    &mut s.value_ws,
                    d_out_v.as_ref(),
                    &mut s.grads,
                );

                let grad_norm = if c.max_grad_norm > 0.0 {
                    nn::clip_grad_norm(&mut s.grads, c.max_grad_norm)
                } else {
                    nn::clip_grad_norm(&mut s.grads, f64::INFINITY)
                };
                nn::adam::step(&adam_cfg, &mut self.adam, &mut agent.params, &s.grads, lr);
                nn::clear_upper_simd_state();

                sums.add(
                    sur.loss,
                    vloss,
                    entropy,
                    sur.approx_kl,
                    sur.clip_frac,
                    grad_norm,
                );
                epoch_kl += sur.approx_kl;
                epoch_batches += 1.0;
            }
            if c.target_kl > 0.0 && epoch_kl / epoch_batches > c.target_kl {
                break 'epochs;
            }
        }
        let mut stats = sums.mean();
        stats.explained_variance = explained_variance(&r.values, ret);
        stats.epochs = epochs_run;
        stats.lr = lr;
        stats.log_std_mean = agent.log_std().iter().sum::<f64>() / ad as f64;
        stats
    }
}

#[derive(Default)]
struct Sums {
    n: f64,
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    approx_kl: f64,
    clip_frac: f64,
    grad_norm: f64,
}

impl Sums {
    fn add(&mut self, p: f64, v: f64, e: f64, kl: f64, cf: f64, gn: f64) {
        self.n += 1.0;
        self.policy_loss += p;
        self.value_loss += v;
        self.entropy += e;
        self.approx_kl += kl;
        self.clip_frac += cf;
        self.grad_norm += gn;
    }
    fn mean(&self) -> UpdateStats {
        let n = self.n.max(1.0);
        UpdateStats {
            policy_loss: self.policy_loss / n,
            value_loss: self.value_loss / n,
            entropy: self.entropy / n,
            approx_kl: self.approx_kl / n,
            clip_frac: self.clip_frac / n,
            grad_norm: self.grad_norm / n,
            ..UpdateStats::default()
        }
    }
}
