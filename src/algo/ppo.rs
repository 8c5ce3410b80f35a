//! The PPO update (Schulman et al. 2017, "Proximal Policy Optimization Algorithms", eq. 7 and 9)
//! with the MuJoCo details of Huang et al. 2022: per-minibatch advantage normalisation, clipped
//! value loss, global gradient-norm clipping, Adam with eps 1e-5 and a linearly annealed rate.
//!
//! Two threads without changing a bit: the policy and value networks are separate, so their
//! gradients and Adam steps are independent but for the global gradient norm. With two or more
//! threads the value side runs on a second thread, and per minibatch the two sides swap only
//! their squared gradient norms, which each adds in the same order (policy + value). With one
//! thread the same arithmetic runs in sequence.

use std::ops::Range;
use std::sync::mpsc::{channel, Receiver, Sender};

use faer::{MatMut, MatRef};

use crate::config::PpoConfig;
use crate::nn::{self, adam, gaussian, AdamConfig, AdamState, Mlp, MlpWorkspace};
use crate::parallel::{receive, receive_or_hang_up};
use crate::rng::{Rng, Stream};

use crate::checkpoint::{CheckpointError, TensorBag};
use crate::state::{get_adam, get_rng, put_adam, put_rng};

use super::advantage::{explained_variance, normalize_advantages};
use super::agent::Agent;
use super::gae::gae;
use super::ppo_loss::clipped_surrogate;
use super::rollout::Rollout;
use super::value::{ValueLoss, ValueOut, ValueSide};
use super::UpdateStats;

/// PPO's state between updates: the optimiser and the minibatch shuffle stream.
pub struct Ppo {
    pub cfg: PpoConfig,
    pub adam: AdamState,
    pub shuffle: Rng,
    threads: usize,
    order: Vec<usize>,
    adv: Vec<f64>,
    ret: Vec<f64>,
}

/// What the policy side reports per minibatch.
#[derive(Clone, Copy, Default)]
struct PolicyOut {
    sum_sq: f64,
    loss: f64,
    approx_kl: f64,
    clip_frac: f64,
}

/// The policy network (mean MLP and log-std), which starts the parameter vector.
struct PolicySide<'a> {
    mlp: Mlp,
    log_std: Range<usize>,
    params: &'a mut [f64],
    m: &'a mut [f64],
    v: &'a mut [f64],
    grads: Vec<f64>,
    ws: MlpWorkspace,
    obs: Vec<f64>,
    actions: Vec<f64>,
    old_logp: Vec<f64>,
    adv: Vec<f64>,
    new_logp: Vec<f64>,
    d_logp: Vec<f64>,
    d_mean: Vec<f64>,
}

/// Messages from the policy side (the calling thread) to a value-side thread.
enum ToValue {
    /// Run an epoch over these minibatch indices (the shuffled order).
    Epoch(Vec<usize>),
    /// The policy side's squared gradient norm for the current minibatch.
    PolicyNorm(f64),
}

impl Ppo {
    /// `threads` only decides whether the value network trains on a second thread; results do
    /// not depend on it.
    pub fn new(cfg: &PpoConfig, n_params: usize, seed: u64, threads: usize) -> Ppo {
        Ppo {
            cfg: cfg.clone(),
            adam: AdamState::new(n_params),
            shuffle: Rng::new(seed, Stream::Shuffle, 0),
            threads: threads.max(1),
            order: Vec::new(),
            adv: Vec::new(),
            ret: Vec::new(),
        }
    }

    /// GAE on `rewards`, then [`Ppo::update`] at the annealed learning rate.
    pub fn learn(
        &mut self,
        agent: &mut Agent,
        r: &Rollout,
        rewards: &[f64],
        progress: f64,
        minibatch: usize,
    ) -> UpdateStats {
        let (mut adv, mut ret) = (std::mem::take(&mut self.adv), std::mem::take(&mut self.ret));
        adv.resize(r.len(), 0.0);
        ret.resize(r.len(), 0.0);
        gae(
            rewards,
            &r.values,
            &r.next_values,
            &r.terminated,
            &r.truncated,
            r.envs,
            self.cfg.gamma,
            self.cfg.gae_lambda,
            &mut adv,
            &mut ret,
        );
        let frac = if self.cfg.anneal_lr {
            1.0 - progress
        } else {
            1.0
        };
        let stats = self.update(agent, r, &adv, &ret, self.cfg.lr * frac, minibatch);
        (self.adv, self.ret) = (adv, ret);
        stats
    }

    /// Writes Adam's moments and step count ([`put_adam`]) and the shuffle stream
    /// (`rng.shuffle`).
    pub fn save(&self, bag: &mut TensorBag, agent: &Agent) {
        put_adam(bag, &agent.layout, 0, &self.adam);
        put_rng(bag, "rng.shuffle", &self.shuffle);
    }

    /// Reads what [`Ppo::save`] wrote.
    pub fn restore(&mut self, bag: &TensorBag, agent: &Agent) -> Result<(), CheckpointError> {
        get_adam(bag, &agent.layout, 0, &mut self.adam)?;
        self.shuffle = get_rng(bag, "rng.shuffle")?;
        Ok(())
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
        let split = agent.value.param_range().start;
        assert_eq!(
            agent.policy_range(),
            0..split,
            "policy parameters come first"
        );
        let value_mlp = agent.value.standalone();
        let (pp, vp) = agent.params.split_at_mut(split);
        let (pm, vm) = self.adam.m.split_at_mut(split);
        let (pv, vv) = self.adam.v.split_at_mut(split);
        let mut policy = PolicySide::new(agent.policy.clone(), agent.log_std.clone(), pp, pm, pv);
        let value = ValueSide::new(value_mlp, vp, vm, vv);
        let len = r.len();
        self.order.clear();
        self.order.extend(0..len);
        let t0 = self.adam.t;
        let mut sums = Sums::default();
        let mut epochs_run = 0;
        let two_threads = self.threads >= 2;
        let max_norm = c.max_grad_norm;

        std::thread::scope(|s| {
            let (to_value, from_policy) = channel::<ToValue>();
            let (to_policy, from_value) = channel::<ValueOut>();
            let mut value_thread = None;
            let mut local_value = None;
            if two_threads {
                let c = &c;
                value_thread = Some(s.spawn(move || {
                    value_worker(
                        value,
                        r,
                        ret,
                        c,
                        &adam_cfg,
                        t0,
                        lr,
                        minibatch,
                        from_policy,
                        to_policy,
                    )
                }));
            } else {
                local_value = Some(value);
            }
            let mut t = t0;
            for _ in 0..c.epochs {
                epochs_run += 1;
                self.shuffle.shuffle(&mut self.order);
                if two_threads {
                    to_value
                        .send(ToValue::Epoch(self.order.clone()))
                        .expect("value worker stopped unexpectedly");
                }
                let (mut epoch_kl, mut batches) = (0.0, 0.0);
                for mb in self.order.chunks_exact(minibatch) {
                    t += 1;
                    let p = policy.gradient(r, mb, adv, &c);
                    let v = match &mut local_value {
                        Some(value) => value.gradient(r, mb, ret, ValueLoss::of_ppo(&c)),
                        None => {
                            to_value
                                .send(ToValue::PolicyNorm(p.sum_sq))
                                .expect("value worker stopped unexpectedly");
                            receive(&from_value)
                        }
                    };
                    let norm = (p.sum_sq + v.sum_sq).sqrt();
                    policy.apply(norm, max_norm, &adam_cfg, t, lr);
                    if let Some(value) = &mut local_value {
                        value.apply(norm, max_norm, &adam_cfg, t, lr);
                    }
                    let entropy = gaussian::entropy(&policy.params[policy.log_std.clone()]);
                    sums.add(p.loss, v.loss, entropy, p.approx_kl, p.clip_frac, norm);
                    epoch_kl += p.approx_kl;
                    batches += 1.0;
                }
                if c.target_kl > 0.0 && epoch_kl / batches > c.target_kl {
                    break;
                }
            }
            drop(to_value);
            if let Some(h) = value_thread {
                h.join().expect("value worker panicked");
            }
            self.adam.t = t;
        });
        nn::clear_upper_simd_state();
        let mut stats = sums.mean();
        stats.explained_variance = explained_variance(&r.values, ret);
        stats.epochs = epochs_run;
        stats.lr = lr;
        stats.log_std_mean = agent.log_std().iter().sum::<f64>() / agent.act_dim() as f64;
        stats
    }
}

/// The value side's loop on its own thread: per epoch an order, per minibatch a gradient, a
/// norm swap and an Adam step.
#[allow(clippy::too_many_arguments)]
fn value_worker(
    mut value: ValueSide<'_>,
    r: &Rollout,
    ret: &[f64],
    c: &PpoConfig,
    adam_cfg: &AdamConfig,
    mut t: u64,
    lr: f64,
    minibatch: usize,
    from_policy: Receiver<ToValue>,
    to_policy: Sender<ValueOut>,
) {
    while let Some(msg) = receive_or_hang_up(&from_policy) {
        let ToValue::Epoch(order) = msg else {
            panic!("value worker expected an epoch");
        };
        for mb in order.chunks_exact(minibatch) {
            t += 1;
            let v = value.gradient(r, mb, ret, ValueLoss::of_ppo(c));
            if to_policy.send(v).is_err() {
                return;
            }
            let Some(ToValue::PolicyNorm(p)) = receive_or_hang_up(&from_policy) else {
                return;
            };
            value.apply((p + v.sum_sq).sqrt(), c.max_grad_norm, adam_cfg, t, lr);
        }
    }
}

impl<'a> PolicySide<'a> {
    fn new(
        mlp: Mlp,
        log_std: Range<usize>,
        params: &'a mut [f64],
        m: &'a mut [f64],
        v: &'a mut [f64],
    ) -> Self {
        PolicySide {
            grads: vec![0.0; params.len()],
            mlp,
            log_std,
            params,
            m,
            v,
            ws: MlpWorkspace::new(),
            obs: Vec::new(),
            actions: Vec::new(),
            old_logp: Vec::new(),
            adv: Vec::new(),
            new_logp: Vec::new(),
            d_logp: Vec::new(),
            d_mean: Vec::new(),
        }
    }

    /// Gradient of `surrogate − ent_coef·entropy` over the minibatch `idx`.
    fn gradient(&mut self, r: &Rollout, idx: &[usize], adv: &[f64], c: &PpoConfig) -> PolicyOut {
        let (od, ad, n) = (self.mlp.n_in(), self.mlp.n_out(), idx.len());
        self.obs.resize(od * n, 0.0);
        self.actions.resize(ad * n, 0.0);
        for v in [
            &mut self.old_logp,
            &mut self.adv,
            &mut self.new_logp,
            &mut self.d_logp,
        ] {
            v.resize(n, 0.0);
        }
        for (j, &k) in idx.iter().enumerate() {
            self.obs[j * od..(j + 1) * od].copy_from_slice(&r.obs[k * od..(k + 1) * od]);
            self.actions[j * ad..(j + 1) * ad].copy_from_slice(&r.actions[k * ad..(k + 1) * ad]);
            self.old_logp[j] = r.logp[k];
            self.adv[j] = adv[k];
        }
        if c.norm_adv {
            normalize_advantages(&mut self.adv);
        }
        self.grads.fill(0.0);
        let obs = MatRef::from_column_major_slice(&self.obs, od, n);
        let acts = MatRef::from_column_major_slice(&self.actions, ad, n);
        let log_std = &self.params[self.log_std.clone()];
        let mean = self.mlp.forward(self.params, obs, &mut self.ws);
        gaussian::log_prob_into(mean, log_std, acts, &mut self.new_logp);
        let sur = clipped_surrogate(
            &self.new_logp,
            &self.old_logp,
            &self.adv,
            c.clip,
            &mut self.d_logp,
        );
        self.d_mean.clear();
        self.d_mean.resize(ad * n, 0.0);
        // The log-std gradient goes straight into its (zeroed) segment of the gradient.
        let d_log_std = &mut self.grads[self.log_std.clone()];
        let d_mean = MatMut::from_column_major_slice_mut(&mut self.d_mean, ad, n);
        gaussian::log_prob_grad(mean, log_std, acts, &self.d_logp, d_mean, d_log_std);
        gaussian::entropy_grad(log_std, -c.ent_coef, d_log_std);
        let d_mean = MatRef::from_column_major_slice(&self.d_mean, ad, n);
        self.mlp
            .backward(self.params, &mut self.ws, d_mean, &mut self.grads);
        PolicyOut {
            sum_sq: adam::sum_of_squares(&self.grads),
            loss: sur.loss,
            approx_kl: sur.approx_kl,
            clip_frac: sur.clip_frac,
        }
    }

    fn apply(&mut self, norm: f64, max_norm: f64, cfg: &AdamConfig, t: u64, lr: f64) {
        adam::scale_to_norm(&mut self.grads, norm, max_norm);
        adam::step_part(cfg, t, self.params, &self.grads, self.m, self.v, lr);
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

#[cfg(test)]
mod timing {
    use super::*;
    use crate::config::{PolicyConfig, Precision};

    /// Timing, not a test: `cargo test --release -- --ignored --nocapture ppo_update_time`.
    /// Prints the median and best of 30 default-sized PPO updates (2048 samples, 10 epochs of
    /// 32 minibatches, 17-64-64-6 networks) on a synthetic batch, for one and two threads and
    /// both precisions.
    #[test]
    #[ignore]
    fn ppo_update_time() {
        let (t, n, od, ad) = (256, 8, 17, 6);
        let mut rng = Rng::new(7, Stream::Init, 1);
        let len = t * n;
        let mut normals = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f64>>();
        let r = Rollout {
            steps: t,
            envs: n,
            obs: normals(len * od),
            actions: normals(len * ad),
            logp: normals(len).iter().map(|v| -8.0 + 0.1 * v).collect(),
            values: normals(len),
            ..Rollout::default()
        };
        let (adv, ret) = (normals(len), normals(len));
        for precision in [Precision::F32, Precision::F64] {
            for threads in [1, 2] {
                let cfg = PolicyConfig {
                    precision: Some(precision),
                    ..PolicyConfig::default()
                };
                let mut agent = Agent::new(&cfg, od, ad, 0);
                let mut ppo = Ppo::new(&PpoConfig::default(), agent.params.len(), 1, threads);
                let mut times: Vec<f64> = (0..30)
                    .map(|_| {
                        let start = std::time::Instant::now();
                        ppo.update(&mut agent, &r, &adv, &ret, 3e-4, 64);
                        start.elapsed().as_secs_f64()
                    })
                    .collect();
                times.sort_by(f64::total_cmp);
                println!(
                    "{precision:?}, {threads} thread(s): median {:.1} ms, best {:.1} ms",
                    times[15] * 1e3,
                    times[0] * 1e3
                );
            }
        }
    }
}
