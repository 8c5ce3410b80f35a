//! `algo = "fd"`: finite-difference policy search — Kohl & Stone's hill climbing in policy
//! space and Augmented Random Search (`docs/fd.md`).
//!
//! An iteration: draw test directions from the run's `(seed, Direction)` stream, make the test
//! policies (parameter vectors of the policy's mean: the mean network or the gait), run each
//! for whole episodes on the pool ([`crate::env::EnvPool::run_episodes`], one call, results in
//! a fixed order), score them, and step θ by the method's rule. Nothing in an iteration
//! depends on the thread count; the learner's state between iterations is its random stream
//! and its warm-up climbs ([`climbs`]), and, for ARS V2, the run's observation normaliser,
//! which the loop checkpoints.

mod ars;
mod climbs;
mod config;
mod kohl_stone;

use crate::algo::agent::Agent;
use crate::algo::{Collect, EpisodeLearner, Learner, Setup, TestPolicies, Update};
use crate::checkpoint::{CheckpointError, Walk};
use crate::env::{EpisodePlan, EpisodeScore};
use crate::metrics::{learner_columns, Columns};
use crate::rng::{Rng, Stream};

use ars::ars_step;
use climbs::{Climbs, Phase};
pub(crate) use config::{FdConfig, FdMethod};
use kohl_stone::kohl_stone_step;

learner_columns! {
    /// One iteration's numbers.
    pub(crate) struct FdStats {
        /// Directions that made the step (ARS: the top b; Kohl–Stone: every test policy).
        directions,
        /// Standard deviation of the test scores behind the step (ARS: σ_R of the used ones).
        score_std,
        /// ‖Δθ‖.
        step_norm,
        /// The best and the mean test policy score (survival bonus removed if so configured).
        score_best,
        score_mean,
        /// Mean forward speed of the test episodes, m/s.
        speed_mean,
        /// The warm-up climb θ belongs to, from 1 (`[fd] warmup_climbs`; after the warm-up,
        /// the climb that continued). A row with 0 directions judged that climb.
        climb,
    }
}

/// The test directions of the iteration under way.
#[derive(Clone, Debug, Default)]
enum Pending {
    #[default]
    None,
    /// ARS: unit Gaussian directions `[N][p]`.
    Gaussian(Vec<Vec<f64>>),
    /// Kohl–Stone: perturbation signs `[N][p]`.
    Signs(Vec<Vec<i8>>),
    /// Every test policy is θ itself: the end of warm-up climb `k` is being judged.
    Judge(usize),
}

/// The policy search learner.
pub(crate) struct Fd {
    cfg: FdConfig,
    /// Subtracted from every step's reward in a score.
    bonus: f64,
    rng: Rng,
    climbs: Climbs,
    /// The phase of the iteration under way.
    phase: Phase,
    pending: Pending,
}

impl Fd {
    pub(crate) fn new(cfg: &FdConfig, setup: &Setup) -> Fd {
        Fd {
            cfg: cfg.clone(),
            bonus: if cfg.remove_survival_bonus {
                setup.healthy_reward
            } else {
                0.0
            },
            rng: Rng::new(setup.seed, Stream::Direction, 0),
            climbs: Climbs::new(cfg.warmup_climbs, cfg.warmup_steps),
            phase: Phase::Continue,
            pending: Pending::None,
        }
    }

    /// Each test policy's score: the mean over its episodes of the return less the bonus.
    fn scores(&self, episodes: &[EpisodeScore]) -> Vec<f64> {
        episodes
            .chunks(self.cfg.episodes_per_policy)
            .map(|c| {
                c.iter()
                    .map(|e| e.ret - self.bonus * e.length as f64)
                    .sum::<f64>()
                    / c.len() as f64
            })
            .collect()
    }
}

impl Learner for Fd {
    fn collect(&mut self) -> Collect<'_> {
        Collect::Episodes(self)
    }

    fn columns(&self) -> &'static [&'static str] {
        FdStats::NAMES
    }

    fn walk(&mut self, w: &mut Walk<'_>, agent: &Agent) -> Result<(), CheckpointError> {
        w.rng("rng.direction", &mut self.rng)?;
        self.climbs.walk(w, agent.mean_range().len())
    }
}

impl EpisodeLearner for Fd {
    fn propose(&mut self, agent: &Agent, env_steps: u64) -> TestPolicies {
        let range = agent.mean_range();
        self.climbs.remember_start(&agent.params[range.clone()]);
        self.phase = self.climbs.begin(env_steps);
        let in_warmup = !matches!(self.phase, Phase::Continue);
        let (n, p, nu) = (self.cfg.directions, range.len(), self.cfg.probe(in_warmup));
        let with = |offset: &dyn Fn(usize) -> f64| {
            let mut v = agent.params.clone();
            v[range.clone()]
                .iter_mut()
                .enumerate()
                .for_each(|(j, x)| *x += offset(j));
            v
        };
        let params = match (self.phase, self.cfg.method) {
            (Phase::Judge(k), _) => {
                self.pending = Pending::Judge(k);
                vec![agent.params.clone(); self.cfg.policies()]
            }
            (_, FdMethod::Ars) => {
                let dirs: Vec<Vec<f64>> = (0..n)
                    .map(|_| (0..p).map(|_| self.rng.normal()).collect())
                    .collect();
                let params = dirs
                    .iter()
                    .flat_map(|d| [with(&|j| nu * d[j]), with(&|j| -nu * d[j])])
                    .collect();
                self.pending = Pending::Gaussian(dirs);
                params
            }
            (_, FdMethod::KohlStone) => {
                let signs: Vec<Vec<i8>> = (0..n)
                    .map(|_| (0..p).map(|_| self.rng.below(3) as i8 - 1).collect())
                    .collect();
                let params = signs
                    .iter()
                    .map(|s| with(&|j| nu * f64::from(s[j])))
                    .collect();
                self.pending = Pending::Signs(signs);
                params
            }
        };
        TestPolicies {
            params,
            plan: EpisodePlan {
                policies: self.cfg.policies(),
                per_policy: self.cfg.episodes_per_policy,
                horizon: if in_warmup {
                    self.cfg.warmup_horizon
                } else {
                    self.cfg.horizon
                },
                obs_moments: false,
            },
        }
    }

    fn learn(&mut self, agent: &mut Agent, episodes: &[EpisodeScore]) -> Update {
        let scores = self.scores(episodes);
        // A judgement moves θ to the next climb's start (or the best climb's end) exactly.
        let mut restart = None;
        let (step, used, spread) = match std::mem::take(&mut self.pending) {
            Pending::Gaussian(dirs) => {
                let plus: Vec<f64> = scores.iter().step_by(2).copied().collect();
                let minus: Vec<f64> = scores.iter().skip(1).step_by(2).copied().collect();
                let s = ars_step(
                    &dirs,
                    &plus,
                    &minus,
                    self.cfg.top_directions,
                    self.cfg.step_size,
                );
                (s.step, s.used.len(), s.sigma)
            }
            Pending::Signs(signs) => {
                let s = kohl_stone_step(&signs, &scores, self.cfg.step_size);
                (s.step, signs.len(), std_of(&scores))
            }
            Pending::Judge(k) => {
                let range = agent.mean_range();
                let theta = &agent.params[range];
                let score = scores.iter().sum::<f64>() / scores.len() as f64;
                let next = self.climbs.judge(k, theta, score);
                let jump = next.iter().zip(theta).map(|(n, t)| n - t).collect();
                restart = Some(next);
                (jump, 0, std_of(&scores))
            }
            Pending::None => panic!("Fd::learn without a proposal"),
        };
        let range = agent.mean_range();
        let theta = &mut agent.params[range];
        match restart {
            Some(next) => theta.copy_from_slice(&next),
            None => theta.iter_mut().zip(&step).for_each(|(t, d)| *t += d),
        }
        let k = scores.len() as f64;
        let seconds: f64 = episodes.iter().map(|e| e.seconds).sum();
        Update::of(&FdStats {
            directions: used as f64,
            score_std: spread,
            step_norm: step.iter().map(|d| d * d).sum::<f64>().sqrt(),
            score_best: scores.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            score_mean: scores.iter().sum::<f64>() / k,
            speed_mean: episodes.iter().map(|e| e.distance).sum::<f64>() / seconds,
            climb: self.climbs.number(self.phase) as f64,
        })
    }
}

/// Population standard deviation.
fn std_of(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64).sqrt()
}
