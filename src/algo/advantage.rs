//! What both learners make of GAE's output: advantages standardised per batch or minibatch, and
//! the explained variance of the value predictions they were computed from.

/// Normalises advantages in place to mean 0 and (nearly) unit std, like CleanRL:
/// `x ← (x − mean) / (std + 1e-8)` with the SAMPLE std (divisor `B − 1`, as `torch.std`).
/// An empty slice is left alone; a single sample becomes 0 (its std is taken as 0).
pub(crate) fn normalize_advantages(adv: &mut [f64]) {
    let b = adv.len();
    if b == 0 {
        return;
    }
    let mean = adv.iter().sum::<f64>() / b as f64;
    let var = if b > 1 {
        adv.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (b - 1) as f64
    } else {
        0.0
    };
    let denom = var.sqrt() + 1e-8;
    for x in adv.iter_mut() {
        *x = (*x - mean) / denom;
    }
}

/// Explained variance `1 − Var(ret − v) / Var(ret)` over `[B]` predictions `values` and targets
/// `returns`, with population variances (as CleanRL's `np.var`). 1 is a perfect prediction, 0 is no
/// better than a constant, negative is worse; NaN when `Var(ret) = 0`.
pub(crate) fn explained_variance(values: &[f64], returns: &[f64]) -> f64 {
    assert_eq!(values.len(), returns.len(), "explained_variance: lengths");
    let n = returns.len();
    let var_y = population_variance(n, |i| returns[i]);
    if var_y == 0.0 || var_y.is_nan() {
        return f64::NAN;
    }
    1.0 - population_variance(n, |i| returns[i] - values[i]) / var_y
}

/// Two-pass population variance of `x(0), …, x(n − 1)` (NaN for n = 0).
fn population_variance(n: usize, x: impl Fn(usize) -> f64) -> f64 {
    let mean = (0..n).map(&x).sum::<f64>() / n as f64;
    (0..n).map(|i| (x(i) - mean).powi(2)).sum::<f64>() / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Rng, Stream};

    /// [1, 2, 3] has mean 2 and sample std 1 → [−1, 0, 1]/(1 + 1e-8); tolerance 1e-12. Random data
    /// ends with mean 0 (1e-12) and sample std 1 (1e-7, the 1e-8 in the denominator).
    #[test]
    fn advantage_normalisation() {
        let mut a = [1.0, 2.0, 3.0];
        normalize_advantages(&mut a);
        let d = 1.0 + 1e-8;
        for (x, e) in a.iter().zip([-1.0 / d, 0.0, 1.0 / d]) {
            assert!((x - e).abs() < 1e-12);
        }
        let mut rng = Rng::new(7, Stream::Init, 0);
        let mut a: Vec<f64> = (0..64).map(|_| 3.0 + 5.0 * rng.normal()).collect();
        normalize_advantages(&mut a);
        let m = a.iter().sum::<f64>() / 64.0;
        let s = (a.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 63.0).sqrt();
        assert!(
            m.abs() < 1e-12 && (s - 1.0).abs() < 1e-7,
            "mean {m} std {s}"
        );
        let mut one = [4.0];
        normalize_advantages(&mut one);
        assert_eq!(one, [0.0]);
    }

    /// Perfect prediction → 1, any constant → 0, prediction 2·ret → 0, prediction ret/2 → 0.75,
    /// constant targets → NaN; tolerance 1e-12.
    #[test]
    fn explained_variance_hand_cases() {
        let ret = [1.0, -2.0, 3.0, 0.5];
        assert!((explained_variance(&ret, &ret) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[0.7; 4], &ret).abs() < 1e-12);
        // Var(y − 2y) = Var(y) for any y, so the explained variance is 0.
        let doubled: Vec<f64> = ret.iter().map(|y| 2.0 * y).collect();
        assert!(explained_variance(&doubled, &ret).abs() < 1e-12);
        // Residual half the targets' deviation: Var(y/2) / Var(y) = 1/4 → 0.75.
        let half: Vec<f64> = ret.iter().map(|y| 0.5 * y).collect();
        assert!((explained_variance(&half, &ret) - 0.75).abs() < 1e-12);
        assert!(explained_variance(&ret, &[2.0; 4]).is_nan());
    }
}
