//! Samplers: what trial `i` tries, from the space and the results of the trials before it.
//!
//! `grid` walks the space's combinations in order; `random` draws each key from its domain;
//! `tpe` draws its first `startup_trials` at random, then models each key with two Parzen
//! densities, ℓ(x) over the good trials and g(x) over the rest, and keeps the candidate drawn
//! from ℓ with the highest ℓ(x)/g(x) (docs/sweep.md §2). Trial `i` draws from its own random
//! stream `(seed, Sweep, i)`, so what it tries depends only on the sweep's seed and on the
//! results it is shown, never on which trial finished first.

use super::space::{Domain, Params, SamplerKind, Space};
use crate::rng::{Rng, Stream};

/// One finished trial as a sampler sees it: its values and its objective (NaN: none).
pub(crate) type Observation = (Params, f64);

/// What trial `index` tries, given the earlier trials' `history`.
pub(crate) fn propose(space: &Space, index: usize, history: &[Observation]) -> Params {
    let s = &space.settings;
    let mut rng = Rng::new(s.seed, Stream::Sweep, index as u64);
    match s.sampler {
        SamplerKind::Grid => space.grid_point(index),
        SamplerKind::Random => random(space, &mut rng),
        SamplerKind::Tpe if history.len() < s.startup_trials => random(space, &mut rng),
        SamplerKind::Tpe => tpe(space, history, &mut rng),
    }
}

/// Each key drawn from its domain, in key order.
fn random(space: &Space, rng: &mut Rng) -> Params {
    space
        .keys
        .iter()
        .map(|(k, d)| (k.clone(), d.draw(rng)))
        .collect()
}

/// The number of good trials among `n`: γ(n) = min(⌈n/10⌉, 25), at least one.
pub(crate) fn n_good(n: usize) -> usize {
    n.div_ceil(10).clamp(1, 25)
}

/// TPE, one key at a time (the univariate form): split the history into good and bad by
/// objective, fit ℓ and g, draw `candidates` values from ℓ and keep the best ratio.
fn tpe(space: &Space, history: &[Observation], rng: &mut Rng) -> Params {
    let s = &space.settings;
    let mut order: Vec<usize> = (0..history.len()).collect();
    // Best first; ties (and missing objectives, the worst) in trial order.
    order.sort_by(|&a, &b| {
        let (la, lb) = (
            s.direction.loss(history[a].1),
            s.direction.loss(history[b].1),
        );
        la.total_cmp(&lb).then(a.cmp(&b))
    });
    let (good, bad) = order.split_at(n_good(history.len()));
    let mut out = Params::new();
    for (key, domain) in &space.keys {
        let coords = |set: &[usize]| -> Vec<f64> {
            set.iter()
                .map(|&i| domain.coordinate(&history[i].0[key]))
                .collect()
        };
        let (l, g) = (
            Density::fit(domain, &coords(good)),
            Density::fit(domain, &coords(bad)),
        );
        let mut best: Option<(f64, toml::Value)> = None;
        for _ in 0..s.candidates {
            let value = domain.value_at(l.draw(rng));
            let x = domain.coordinate(&value);
            let score = l.log_pdf(x) - g.log_pdf(x);
            if best.as_ref().is_none_or(|(b, _)| score > *b) {
                best = Some((score, value));
            }
        }
        out.insert(key.clone(), best.expect("at least one candidate").1);
    }
    out
}

/// A Parzen density over one key, in its internal coordinates.
#[derive(Clone, Debug)]
pub(crate) enum Density {
    /// A mixture of Gaussians truncated to `[lo, hi]`: one per observation and one wide prior.
    Mixture {
        mus: Vec<f64>,
        sigmas: Vec<f64>,
        lo: f64,
        hi: f64,
    },
    /// Smoothed counts over a choice's values.
    Counts(Vec<f64>),
}

/// The weight of the prior: one observation's worth.
const PRIOR: f64 = 1.0;

impl Density {
    /// The density of `points` (internal coordinates; choice numbers for a choice).
    pub(crate) fn fit(domain: &Domain, points: &[f64]) -> Density {
        if let Domain::Choice(values) = domain {
            let k = values.len();
            let mut w = vec![PRIOR / k as f64; k];
            for &p in points {
                w[(p as usize).min(k - 1)] += 1.0;
            }
            let total: f64 = w.iter().sum();
            return Density::Counts(w.into_iter().map(|x| x / total).collect());
        }
        let (lo, hi) = domain.interval().expect("a numeric domain");
        let width = (hi - lo).max(f64::MIN_POSITIVE);
        let mut mus: Vec<f64> = points.to_vec();
        mus.push(0.5 * (lo + hi));
        let n = mus.len();
        // Each observation's bandwidth is the larger gap to its neighbours (the interval's ends
        // bound the outermost), kept between width / min(100, n + 1) and the width; the
        // prior's is the width.
        let mut sorted: Vec<usize> = (0..n - 1).collect();
        sorted.sort_by(|&a, &b| mus[a].total_cmp(&mus[b]).then(a.cmp(&b)));
        let floor = width / (n as f64 + 1.0).min(100.0);
        let mut sigmas = vec![width; n];
        for (j, &i) in sorted.iter().enumerate() {
            let left = if j == 0 { lo } else { mus[sorted[j - 1]] };
            let right = if j + 1 == sorted.len() {
                hi
            } else {
                mus[sorted[j + 1]]
            };
            sigmas[i] = (mus[i] - left).max(right - mus[i]).clamp(floor, width);
        }
        Density::Mixture {
            mus,
            sigmas,
            lo,
            hi,
        }
    }

    /// The log density at `x`.
    pub(crate) fn log_pdf(&self, x: f64) -> f64 {
        match self {
            Density::Counts(p) => p[(x as usize).min(p.len() - 1)].ln(),
            Density::Mixture {
                mus,
                sigmas,
                lo,
                hi,
            } => {
                let total: f64 = mus
                    .iter()
                    .zip(sigmas)
                    .map(|(&m, &s)| {
                        let z = (x - m) / s;
                        let mass = (phi((hi - m) / s) - phi((lo - m) / s)).max(1e-300);
                        (-0.5 * z * z).exp() / (s * (std::f64::consts::TAU).sqrt() * mass)
                    })
                    .sum();
                (total / mus.len() as f64).max(1e-300).ln()
            }
        }
    }

    /// One draw: a component by weight, then its truncated Gaussian (by rejection, 64 tries,
    /// then the nearest end).
    pub(crate) fn draw(&self, rng: &mut Rng) -> f64 {
        match self {
            Density::Counts(p) => {
                let u = rng.uniform();
                let mut acc = 0.0;
                for (i, &pi) in p.iter().enumerate() {
                    acc += pi;
                    if u < acc {
                        return i as f64;
                    }
                }
                (p.len() - 1) as f64
            }
            Density::Mixture {
                mus,
                sigmas,
                lo,
                hi,
            } => {
                let i = rng.below(mus.len() as u64) as usize;
                let mut x = mus[i];
                for _ in 0..64 {
                    x = mus[i] + sigmas[i] * rng.normal();
                    if (*lo..=*hi).contains(&x) {
                        return x;
                    }
                }
                x.clamp(*lo, *hi)
            }
        }
    }
}

/// The standard normal distribution function, by Abramowitz & Stegun's 7.1.26 form of erf
/// (absolute error below 1.5e-7, plenty for a density's truncation mass).
fn phi(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    if z >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::space::Space;

    fn space(text: &str) -> Space {
        let base = crate::config::Config::default()
            .to_toml()
            .parse::<toml::Table>()
            .unwrap();
        Space::parse(text, "s.toml", &base).unwrap()
    }

    /// The Kolmogorov–Smirnov distance between `xs` and the uniform distribution on [0, 1].
    fn ks_uniform(mut xs: Vec<f64>) -> f64 {
        xs.sort_by(f64::total_cmp);
        let n = xs.len() as f64;
        xs.iter()
            .enumerate()
            .map(|(i, &x)| (x - i as f64 / n).abs().max(((i + 1) as f64 / n - x).abs()))
            .fold(0.0, f64::max)
    }

    /// Pearson's χ² of `counts` against probabilities `p`.
    fn chi2(counts: &[usize], p: &[f64]) -> f64 {
        let n: usize = counts.iter().sum();
        counts
            .iter()
            .zip(p)
            .map(|(&c, &p)| {
                let e = p * n as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum()
    }

    /// Random draws stay in their domains and follow their distributions: KS distances below
    /// the 1% critical value 1.63/√n for the real ranges (the log range in log space), and χ²
    /// below the 0.1% critical value for the integer ranges and the choice (fixed seed).
    #[test]
    fn random_draws_follow_their_domains() {
        let s = space(
            "[sweep]\nsampler = \"random\"\nseed = 7\n[space]\n\
             \"ppo.clip\" = { uniform = [0.1, 0.3] }\n\
             \"ppo.lr\" = { log_uniform = [1e-5, 1e-2] }\n\
             \"ppo.epochs\" = { int_uniform = [1, 6] }\n\
             \"ppo.minibatches\" = { log_int = [1, 100] }\n\
             \"policy.activation\" = { choice = [\"tanh\", \"relu\"] }\n",
        );
        let n = 5000;
        let draws: Vec<Params> = (0..n).map(|i| propose(&s, i, &[])).collect();
        let f = |p: &Params, k: &str| p[k].as_float().unwrap();
        let i = |p: &Params, k: &str| p[k].as_integer().unwrap();
        let clip: Vec<f64> = draws
            .iter()
            .map(|p| (f(p, "ppo.clip") - 0.1) / 0.2)
            .collect();
        assert!(clip.iter().all(|u| (0.0..=1.0).contains(u)));
        let crit = 1.63 / (n as f64).sqrt();
        assert!(ks_uniform(clip) < crit);
        let lr: Vec<f64> = draws
            .iter()
            .map(|p| (f(p, "ppo.lr").ln() - 1e-5f64.ln()) / (1e-2f64.ln() - 1e-5f64.ln()))
            .collect();
        assert!(lr.iter().all(|u| (0.0..=1.0).contains(u)));
        assert!(ks_uniform(lr) < crit);
        let mut epochs = [0usize; 6];
        for p in &draws {
            epochs[(i(p, "ppo.epochs") - 1) as usize] += 1;
        }
        // χ² with 5 degrees of freedom: 20.5 at 0.1%.
        assert!(chi2(&epochs, &[1.0 / 6.0; 6]) < 20.5, "{epochs:?}");
        let mut mb = vec![0usize; 100];
        for p in &draws {
            mb[(i(p, "ppo.minibatches") - 1) as usize] += 1;
        }
        let span = 100.5f64.ln() - 0.5f64.ln();
        let p: Vec<f64> = (1..=100)
            .map(|k| ((k as f64 + 0.5).ln() - (k as f64 - 0.5).ln()) / span)
            .collect();
        // 99 degrees of freedom: 148.2 at 0.1%.
        assert!(chi2(&mb, &p) < 148.2);
        let mut c = [0usize; 2];
        for d in &draws {
            c[usize::from(d["policy.activation"].as_str() == Some("relu"))] += 1;
        }
        // 1 degree of freedom: 10.8 at 0.1%.
        assert!(chi2(&c, &[0.5; 2]) < 10.8, "{c:?}");
        // The same seed, the same draws.
        assert_eq!(propose(&s, 17, &[]), draws[17]);
    }

    /// A cheap objective with a known optimum, 0 at ppo.lr = 3e-4, clip 0.2, λ 0.95, an
    /// entropy bonus of 0.01, 8 epochs and 32 minibatches; each key costs up to a few units.
    fn synthetic(p: &Params) -> f64 {
        let f = |k: &str| p[k].as_float().unwrap();
        let i = |k: &str| p[k].as_integer().unwrap() as f64;
        let lr = f("ppo.lr").log10() - 3e-4f64.log10();
        let clip = (f("ppo.clip") - 0.2) * 5.0;
        let lambda = (f("ppo.gae_lambda") - 0.95) * 20.0;
        let ent = (f("ppo.ent_coef") - 0.01) * 40.0;
        let epochs = i("ppo.epochs").log2() - 3.0;
        let mb = i("ppo.minibatches").log2() - 5.0;
        -(lr * lr)
            - clip * clip
            - lambda * lambda
            - ent * ent
            - 0.3 * epochs * epochs
            - 0.3 * mb * mb
    }

    /// The best objective a sweep of `trials` finds, one trial after another.
    fn best_found(sampler: &str, seed: u64, trials: usize) -> f64 {
        let s = space(&format!(
            "[sweep]\nsampler = \"{sampler}\"\nseed = {seed}\nstartup_trials = 10\n[space]\n\
             \"ppo.lr\" = {{ log_uniform = [1e-6, 1e-1] }}\n\
             \"ppo.clip\" = {{ uniform = [0.01, 0.6] }}\n\
             \"ppo.gae_lambda\" = {{ uniform = [0.8, 1.0] }}\n\
             \"ppo.ent_coef\" = {{ uniform = [0.0, 0.1] }}\n\
             \"ppo.minibatches\" = {{ log_int = [1, 256] }}\n\
             \"ppo.epochs\" = {{ choice = [1, 2, 4, 8, 16, 32, 64] }}\n"
        ));
        let mut history = Vec::new();
        for i in 0..trials {
            let p = propose(&s, i, &history);
            for (k, d) in &s.keys {
                let x = d.coordinate(&p[k]);
                if let Some((lo, hi)) = d.interval() {
                    assert!((lo..=hi).contains(&x), "{k} = {} out of its domain", p[k]);
                }
            }
            let y = synthetic(&p);
            history.push((p, y));
        }
        history
            .iter()
            .map(|h| h.1)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// TPE beats random search on the synthetic objective: over 30 sweep seeds of 60 trials,
    /// its mean best is higher and it wins at least 20 of the 30 seeds.
    #[test]
    fn tpe_beats_random_on_a_synthetic_objective() {
        let (mut tpe, mut random, mut wins) = (0.0, 0.0, 0);
        for seed in 0..30 {
            let (t, r) = (best_found("tpe", seed, 60), best_found("random", seed, 60));
            tpe += t / 30.0;
            random += r / 30.0;
            wins += usize::from(t > r);
        }
        assert!(
            tpe > random && wins >= 20,
            "mean best: tpe {tpe}, random {random}; tpe better on {wins} of 30 seeds"
        );
    }

    /// The Parzen densities are densities: each integrates to about 1 over its interval.
    #[test]
    fn parzen_densities_integrate_to_one() {
        let d = Domain::Uniform(0.0, 2.0);
        let l = Density::fit(&d, &[0.1, 0.15, 1.9, 1.0]);
        let n = 20_000;
        let integral: f64 = (0..n)
            .map(|i| l.log_pdf(2.0 * (i as f64 + 0.5) / n as f64).exp() * 2.0 / n as f64)
            .sum();
        assert!((integral - 1.0).abs() < 1e-3, "{integral}");
        let c = Density::fit(
            &Domain::Choice(vec![1.into(), 2.into(), 3.into()]),
            &[0.0, 0.0],
        );
        let total: f64 = (0..3).map(|k| c.log_pdf(k as f64).exp()).sum();
        assert!((total - 1.0).abs() < 1e-12);
        // Two observations of choice 0 and the prior's third: (2 + 1/3) / 3.
        assert!((c.log_pdf(0.0).exp() - 7.0 / 9.0).abs() < 1e-12);
        assert!((phi(0.0) - 0.5).abs() < 1e-9 && (phi(1.96) - 0.975).abs() < 1e-4);
    }
}
