//! PPO objective pieces (Schulman et al. 2017, "Proximal Policy Optimization Algorithms") as pure
//! functions over per-sample slices of one minibatch of `B` samples.
//!
//! Each loss returns its minibatch MEAN and writes the gradient of that mean with respect to each
//! sample's input (so the `1/B` is already included): the caller backpropagates these through the
//! policy (log-probability) and value networks, scaled by its loss coefficients.

/// Result of [`clipped_surrogate`] (the gradient goes to the caller's slice).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Surrogate {
    /// `−mean(min(r·A, clip(r, 1−ε, 1+ε)·A))`.
    pub loss: f64,
    /// Fraction of samples with `|r − 1| > ε`.
    pub clip_frac: f64,
    /// k3: `mean((r − 1) − log r)`, unbiased and always ≥ 0 per sample.
    pub approx_kl: f64,
    /// k1: `mean(−log r)`.
    pub approx_kl_k1: f64,
}

/// The PPO clipped surrogate loss over `B` samples, with `r = exp(new_logp − old_logp)`.
///
/// * `new_logp`, `old_logp`, `adv`: `[B]` log π_new(a|s), log π_old(a|s) and advantages (already
///   normalised by the caller if wanted).
/// * `clip_eps`: ε (0.2 on MuJoCo).
/// * `grad_new_logp`: `[B]` receives `∂loss/∂new_logp_i = −A_i·r_i/B` where the unclipped term is
///   the minimum, and 0 where the clipped term is strictly smaller (its value is then constant in
///   `new_logp`). Note that a sample outside the clip range still gets a gradient when clipping
///   would be optimistic, e.g. `r > 1+ε` with `A < 0`.
#[cfg(test)]
pub(crate) fn clipped_surrogate(
    new_logp: &[f64],
    old_logp: &[f64],
    adv: &[f64],
    clip_eps: f64,
    grad_new_logp: &mut [f64],
) -> Surrogate {
    clipped_surrogate_part(
        new_logp,
        old_logp,
        adv,
        clip_eps,
        grad_new_logp,
        new_logp.len(),
    )
}

/// [`clipped_surrogate`] over a part of a minibatch of `total` samples: every mean, and every
/// gradient, is divided by `total`, so the parts' results add up to the whole minibatch's.
pub(crate) fn clipped_surrogate_part(
    new_logp: &[f64],
    old_logp: &[f64],
    adv: &[f64],
    clip_eps: f64,
    grad_new_logp: &mut [f64],
    total: usize,
) -> Surrogate {
    let b = new_logp.len();
    assert!(b > 0, "clipped_surrogate: empty minibatch");
    assert_eq!(old_logp.len(), b, "clipped_surrogate: old_logp length");
    assert_eq!(adv.len(), b, "clipped_surrogate: adv length");
    assert_eq!(grad_new_logp.len(), b, "clipped_surrogate: grad length");
    let inv_b = 1.0 / total as f64;
    let (mut loss, mut k3, mut k1, mut n_clipped) = (0.0, 0.0, 0.0, 0usize);
    for i in 0..b {
        let log_r = new_logp[i] - old_logp[i];
        let r = log_r.exp();
        let a = adv[i];
        let unclipped = r * a;
        let clipped = r.clamp(1.0 - clip_eps, 1.0 + clip_eps) * a;
        loss -= unclipped.min(clipped);
        grad_new_logp[i] = if clipped < unclipped {
            0.0
        } else {
            -a * r * inv_b
        };
        if (r - 1.0).abs() > clip_eps {
            n_clipped += 1;
        }
        k3 += (r - 1.0) - log_r;
        k1 -= log_r;
    }
    Surrogate {
        loss: loss * inv_b,
        clip_frac: n_clipped as f64 * inv_b,
        approx_kl: k3 * inv_b,
        approx_kl_k1: k1 * inv_b,
    }
}

/// Unclipped value loss `0.5·mean((v − ret)²)` over `[B]` predictions `v` and targets `ret`;
/// `grad_v` (`[B]`) receives `(v_i − ret_i)/B`.
#[cfg(test)]
pub(crate) fn value_loss(v: &[f64], ret: &[f64], grad_v: &mut [f64]) -> f64 {
    value_loss_part(v, ret, grad_v, v.len())
}

/// [`value_loss`] over a part of a minibatch of `total` samples (means divide by `total`).
pub(crate) fn value_loss_part(v: &[f64], ret: &[f64], grad_v: &mut [f64], total: usize) -> f64 {
    let b = v.len();
    assert!(b > 0, "value_loss: empty minibatch");
    assert_eq!(ret.len(), b, "value_loss: ret length");
    assert_eq!(grad_v.len(), b, "value_loss: grad length");
    let inv_b = 1.0 / total as f64;
    let mut sum = 0.0;
    for i in 0..b {
        let e = v[i] - ret[i];
        sum += e * e;
        grad_v[i] = e * inv_b;
    }
    0.5 * sum * inv_b
}

/// Clipped value loss (PPO2/CleanRL) over `[B]` samples:
/// `0.5·mean(max((v − ret)², (v_old + clip(v − v_old, −ε, ε) − ret)²))`.
///
/// `v_old` (`[B]`) are the values recorded at collection time, `clip_eps` is ε (CleanRL reuses the
/// policy's 0.2). `grad_v` (`[B]`) receives `(v_i − ret_i)/B` where the unclipped square is the
/// maximum (ties included: the two coincide inside the clip range) and 0 where the clipped square
/// is strictly larger (the clipped prediction is then constant in `v`).
#[cfg(test)]
pub(crate) fn clipped_value_loss(
    v: &[f64],
    v_old: &[f64],
    ret: &[f64],
    clip_eps: f64,
    grad_v: &mut [f64],
) -> f64 {
    clipped_value_loss_part(v, v_old, ret, clip_eps, grad_v, v.len())
}

/// [`clipped_value_loss`] over a part of a minibatch of `total` samples (means divide by
/// `total`).
pub(crate) fn clipped_value_loss_part(
    v: &[f64],
    v_old: &[f64],
    ret: &[f64],
    clip_eps: f64,
    grad_v: &mut [f64],
    total: usize,
) -> f64 {
    let b = v.len();
    assert!(b > 0, "clipped_value_loss: empty minibatch");
    assert_eq!(v_old.len(), b, "clipped_value_loss: v_old length");
    assert_eq!(ret.len(), b, "clipped_value_loss: ret length");
    assert_eq!(grad_v.len(), b, "clipped_value_loss: grad length");
    let inv_b = 1.0 / total as f64;
    let mut sum = 0.0;
    for i in 0..b {
        let e = v[i] - ret[i];
        let v_clip = v_old[i] + (v[i] - v_old[i]).clamp(-clip_eps, clip_eps);
        let e_clip = v_clip - ret[i];
        if e * e >= e_clip * e_clip {
            sum += e * e;
            grad_v[i] = e * inv_b;
        } else {
            sum += e_clip * e_clip;
            grad_v[i] = 0.0;
        }
    }
    0.5 * sum * inv_b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// Four samples, ε = 0.2, B = 4; tolerance 1e-12 on loss, gradients, clip fraction and KLs.
    #[test]
    fn hand_computed_surrogate() {
        // ratios r = [1.5, 0.5, 1.1, 1.5], A = [2, −1, 1, −1]
        // 0: r = 1.5 > 1.2, A > 0: min(1.5·2, 1.2·2) = 2.4 clipped from above, grad 0
        // 1: r = 0.5 < 0.8, A < 0: min(−0.5, −0.8) = −0.8 clipped from below, grad 0
        // 2: r = 1.1 inside:        min(1.1, 1.1)  = 1.1 unclipped, grad −1·1.1/4 = −0.275
        // 3: r = 1.5 > 1.2, A < 0: min(−1.5, −1.2) = −1.5 unclipped (pessimistic), grad 1.5/4
        // loss = −(2.4 − 0.8 + 1.1 − 1.5)/4 = −1.2/4 = −0.3
        // clip_frac = 3/4 (samples 0, 1, 3 have |r − 1| > 0.2)
        // Σ log r = 2·ln 1.5 + ln 0.5 + ln 1.1 = 0.810930 − 0.693147 + 0.095310 = 0.213093
        // k1 = −0.213093/4 = −0.053273;  k3 = (0.5 − 0.5 + 0.1 + 0.5 − 0.213093)/4 = 0.096727
        let ratios = [1.5f64, 0.5, 1.1, 1.5];
        let adv = [2.0, -1.0, 1.0, -1.0];
        let old = [-1.0, -0.5, -2.0, 0.3];
        let new: Vec<f64> = old.iter().zip(&ratios).map(|(o, r)| o + r.ln()).collect();
        let mut g = [0.0; 4];
        let s = clipped_surrogate(&new, &old, &adv, 0.2, &mut g);
        assert!((s.loss - (-0.3)).abs() < 1e-12, "loss {}", s.loss);
        let expected_g = [0.0, 0.0, -0.275, 0.375];
        for i in 0..4 {
            assert!((g[i] - expected_g[i]).abs() < 1e-12, "g[{i}] = {}", g[i]);
        }
        assert!((s.clip_frac - 0.75).abs() < 1e-12);
        let sum_log: f64 = ratios.iter().map(|r| r.ln()).sum();
        assert!((s.approx_kl_k1 - (-sum_log / 4.0)).abs() < 1e-12);
        assert!((s.approx_kl - (0.6 - sum_log) / 4.0).abs() < 1e-12);
        assert!((s.approx_kl_k1 - (-0.053273)).abs() < 1e-6);
        assert!((s.approx_kl - 0.096727).abs() < 1e-6);
    }

    /// Three samples, ε = 0.2, B = 3; tolerance 1e-12.
    #[test]
    fn hand_computed_value_losses() {
        // 0: v_old 1, v 1.1, ret 2: inside the clip range, both squares 0.81, grad −0.9/3 = −0.3
        // 1: v_old 0, v 1,   ret 0.5: v_clip 0.2, squares 0.25 vs 0.09 → unclipped, grad 0.5/3
        // 2: v_old 0, v 1,   ret 2:   v_clip 0.2, squares 1 vs 3.24 → clipped, grad 0
        // clipped loss   = 0.5·(0.81 + 0.25 + 3.24)/3 = 0.5·4.3/3
        // unclipped loss = 0.5·(0.81 + 0.25 + 1)/3    = 0.5·2.06/3, grads [−0.3, 1/6, −1/3]
        let v = [1.1, 1.0, 1.0];
        let v_old = [1.0, 0.0, 0.0];
        let ret = [2.0, 0.5, 2.0];
        let mut g = [0.0; 3];
        let l = clipped_value_loss(&v, &v_old, &ret, 0.2, &mut g);
        assert!((l - 0.5 * 4.3 / 3.0).abs() < 1e-12, "clipped loss {l}");
        for (gi, e) in g.iter().zip([-0.3, 0.5 / 3.0, 0.0]) {
            assert!((gi - e).abs() < 1e-12, "{gi} vs {e}");
        }
        let l = value_loss(&v, &ret, &mut g);
        assert!((l - 0.5 * 2.06 / 3.0).abs() < 1e-12, "loss {l}");
        for (gi, e) in g.iter().zip([-0.3, 0.5 / 3.0, -1.0 / 3.0]) {
            assert!((gi - e).abs() < 1e-12, "{gi} vs {e}");
        }
    }

    /// Central differences (h = 1e-5) of the surrogate w.r.t. each new_logp, at random points kept
    /// at least 0.02 away from the kinks r = 1 ± ε; tolerance 1e-8 absolute.
    #[test]
    fn surrogate_gradient_matches_central_differences() {
        let mut rng = Rng::new(5, Stream::Init, 0);
        let (b, eps, h) = (32, 0.2, 1e-5);
        let old: Vec<f64> = (0..b).map(|_| rng.normal()).collect();
        let adv: Vec<f64> = (0..b).map(|_| rng.normal()).collect();
        let new: Vec<f64> = old
            .iter()
            .map(|o| loop {
                let lr = 0.5 * rng.normal();
                let r = f64::exp(lr);
                if (r - 1.0 - eps).abs() > 0.02 && (r - 1.0 + eps).abs() > 0.02 {
                    break o + lr;
                }
            })
            .collect();
        let mut g = vec![0.0; b];
        let s = clipped_surrogate(&new, &old, &adv, eps, &mut g);
        assert!(
            s.clip_frac > 0.0 && s.clip_frac < 1.0,
            "test must hit both regimes"
        );
        let mut scratch = vec![0.0; b];
        for i in 0..b {
            let mut p = new.clone();
            p[i] += h;
            let lp = clipped_surrogate(&p, &old, &adv, eps, &mut scratch).loss;
            p[i] -= 2.0 * h;
            let lm = clipped_surrogate(&p, &old, &adv, eps, &mut scratch).loss;
            let fd = (lp - lm) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-8, "i = {i}: fd {fd} vs {}", g[i]);
        }
    }

    /// Central differences (h = 1e-5) of both value losses w.r.t. each v, at random points kept at
    /// least 0.02 away from the kinks |v − v_old| = ε and from ties of the two squares; tolerance
    /// 1e-8 absolute.
    #[test]
    fn value_gradients_match_central_differences() {
        let mut rng = Rng::new(6, Stream::Init, 0);
        let (b, eps, h) = (32, 0.2, 1e-5);
        let mut v = Vec::new();
        let mut v_old = Vec::new();
        let mut ret = Vec::new();
        while v.len() < b {
            let (vo, d, r) = (rng.normal(), 0.5 * rng.normal(), rng.normal());
            let vc: f64 = vo + d.clamp(-eps, eps);
            let gap = ((vo + d - r).powi(2) - (vc - r).powi(2)).abs();
            if (d.abs() - eps).abs() > 0.02 && (d.abs() < eps || gap > 0.02) {
                v.push(vo + d);
                v_old.push(vo);
                ret.push(r);
            }
        }
        let mut g = vec![0.0; b];
        let mut gc = vec![0.0; b];
        value_loss(&v, &ret, &mut g);
        clipped_value_loss(&v, &v_old, &ret, eps, &mut gc);
        assert!(gc.contains(&0.0), "test must hit the clipped branch");
        let mut scratch = vec![0.0; b];
        for i in 0..b {
            let mut p = v.clone();
            p[i] += h;
            let lp = value_loss(&p, &ret, &mut scratch);
            let lcp = clipped_value_loss(&p, &v_old, &ret, eps, &mut scratch);
            p[i] -= 2.0 * h;
            let lm = value_loss(&p, &ret, &mut scratch);
            let lcm = clipped_value_loss(&p, &v_old, &ret, eps, &mut scratch);
            let (fd, fdc) = ((lp - lm) / (2.0 * h), (lcp - lcm) / (2.0 * h));
            assert!((fd - g[i]).abs() < 1e-8, "i = {i}: fd {fd} vs {}", g[i]);
            assert!((fdc - gc[i]).abs() < 1e-8, "i = {i}: fd {fdc} vs {}", gc[i]);
        }
    }
}
