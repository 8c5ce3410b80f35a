//! Adam on the flat parameter vector, and global-norm gradient clipping.

/// Adam hyper-parameters (`Copy`). Defaults are PyTorch's except `eps`, which follows the PPO
/// reference implementations: `lr = 3e-4`, `beta1 = 0.9`, `beta2 = 0.999`, `eps = 1e-5`.
///
/// `lr` is the base rate; [`step`] takes the rate to use explicitly so that callers can anneal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AdamConfig {
    /// Base learning rate.
    pub lr: f64,
    /// Decay of the first-moment average.
    pub beta1: f64,
    /// Decay of the second-moment average.
    pub beta2: f64,
    /// Added to the bias-corrected root second moment.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig::new(3e-4)
    }
}

impl AdamConfig {
    /// `lr` with the default `beta1 = 0.9`, `beta2 = 0.999`, `eps = 1e-5`.
    pub(crate) fn new(lr: f64) -> Self {
        AdamConfig {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
        }
    }
}

/// Adam's moving averages and step count, plain vectors so that checkpoints can store them.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AdamState {
    /// First-moment average, one per parameter.
    pub m: Vec<f64>,
    /// Second-moment average, one per parameter.
    pub v: Vec<f64>,
    /// Number of steps taken.
    pub t: u64,
}

impl AdamState {
    /// Zero moments for `n` parameters, `t = 0`.
    pub(crate) fn new(n: usize) -> Self {
        AdamState {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }
}

/// One Adam step with learning rate `lr` (`cfg.lr` is not used), as `torch.optim.Adam`:
///
/// ```text
/// t += 1
/// m = beta1 m + (1 - beta1) g
/// v = beta2 v + (1 - beta2) g²
/// p -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
/// ```
#[cfg(test)]
pub(crate) fn step(
    cfg: &AdamConfig,
    state: &mut AdamState,
    params: &mut [f64],
    grads: &[f64],
    lr: f64,
) {
    state.t += 1;
    step_part(cfg, state.t, params, grads, &mut state.m, &mut state.v, lr);
}

/// The element-wise part of [`step`] for one slice of the parameters and their moments, with
/// the step count `t` already incremented: lets two threads update disjoint parts of one vector.
pub(crate) fn step_part(
    cfg: &AdamConfig,
    t: u64,
    params: &mut [f64],
    grads: &[f64],
    m: &mut [f64],
    v: &mut [f64],
    lr: f64,
) {
    let n = params.len();
    assert!(
        grads.len() == n && m.len() == n && v.len() == n,
        "adam::step: length mismatch"
    );
    let t = t as f64;
    let op = AdamStep {
        step_size: lr / (1.0 - cfg.beta1.powf(t)),
        bc2_sqrt: (1.0 - cfg.beta2.powf(t)).sqrt(),
        cfg: *cfg,
        params,
        grads,
        m,
        v,
    };
    super::kernel::simd(op);
}

/// Adam's element-wise loop as a pulp operation, so that it is compiled for AVX2 where the CPU
/// has it (4-wide square roots and divisions). Element-wise: the result is the same either way.
struct AdamStep<'a> {
    step_size: f64,
    bc2_sqrt: f64,
    cfg: AdamConfig,
    params: &'a mut [f64],
    grads: &'a [f64],
    m: &'a mut [f64],
    v: &'a mut [f64],
}

impl faer::traits::pulp::WithSimd for AdamStep<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: faer::traits::pulp::Simd>(self, _: S) {
        let (b1, b2, eps) = (self.cfg.beta1, self.cfg.beta2, self.cfg.eps);
        let (step_size, bc2_sqrt) = (self.step_size, self.bc2_sqrt);
        for (((p, &g), m), v) in self
            .params
            .iter_mut()
            .zip(self.grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step_size * *m / (v.sqrt() / bc2_sqrt + eps);
        }
    }
}

/// Scales `grads` so that its Euclidean norm is at most `max_norm`, as
/// `torch.nn.utils.clip_grad_norm_` (factor `max_norm / (norm + 1e-6)` when that is < 1).
/// Returns the norm before clipping. With `max_norm <= 0`, infinite or NaN, nothing is clipped.
#[cfg(test)]
pub(crate) fn clip_grad_norm(grads: &mut [f64], max_norm: f64) -> f64 {
    let norm = sum_of_squares(grads).sqrt();
    scale_to_norm(grads, norm, max_norm);
    norm
}

/// The scaling step of [`clip_grad_norm`] given the global norm, for gradients kept in parts.
pub(crate) fn scale_to_norm(grads: &mut [f64], norm: f64, max_norm: f64) {
    if max_norm > 0.0 && max_norm.is_finite() {
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            grads.iter_mut().for_each(|g| *g *= coef);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three steps from p = [1, -2] with lr = 0.1, beta = (0.9, 0.999), eps = 1e-5 and grads
    /// g1 = [1, -2], g2 = [3, 0], g3 = [0, 1]. By hand:
    ///
    /// ```text
    /// t=1: m = [0.1, -0.2], v = [0.001, 0.004]; m̂ = g, v̂ = g², sqrt(v̂) = [1, 2]
    ///      p = [1 - 0.1/1.00001, -2 + 0.1*2/2.00001] = [0.9000009999900, -1.9000004999975]
    /// t=2: m = [0.39, -0.18], v = [0.009999, 0.003996]; 1-b1² = 0.19, 1-b2² = 0.001999
    ///      m̂ = [2.0526315789, -0.9473684211], sqrt(v̂) = [2.2365153701, 1.4138597879]
    ///      p = [0.90000099999 - 0.1*2.0526315789/2.2365253701,
    ///           -1.9000004999975 + 0.1*0.9473684211/1.4138697879]
    ///        = [0.8082232985, -1.8329951485]
    /// t=3: m = [0.351, -0.062], v = [0.009989001, 0.004992004]; 1-b1³ = 0.271,
    ///      1-b2³ = 0.002997001; m̂ = [1.2952029520, -0.2287822878],
    ///      sqrt(v̂) = [1.8256502644, 1.2906070062]
    ///      p = [0.7372789406, -1.8152685660]
    /// ```
    /// Tolerance 1e-10 absolute (the hand values carry 10 decimals).
    #[test]
    fn three_steps_match_hand_computation() {
        let cfg = AdamConfig::new(0.1);
        let mut state = AdamState::new(2);
        let mut p = vec![1.0, -2.0];
        let grads = [[1.0, -2.0], [3.0, 0.0], [0.0, 1.0]];
        let want = [
            [0.9000009999900, -1.9000004999975],
            [0.8082232985, -1.8329951485],
            [0.7372789406, -1.8152685660],
        ];
        for (g, w) in grads.iter().zip(&want) {
            step(&cfg, &mut state, &mut p, g, cfg.lr);
            assert!(
                (p[0] - w[0]).abs() < 1e-10 && (p[1] - w[1]).abs() < 1e-10,
                "{p:?}"
            );
        }
        assert_eq!(state.t, 3);
        // Moments after t = 3, exact up to rounding (1e-15).
        assert!((state.m[0] - 0.351).abs() < 1e-15 && (state.m[1] + 0.062).abs() < 1e-15);
        assert!((state.v[0] - 0.009989001).abs() < 1e-15);
    }

    #[test]
    fn defaults() {
        let c = AdamConfig::default();
        assert_eq!((c.lr, c.beta1, c.beta2, c.eps), (3e-4, 0.9, 0.999, 1e-5));
    }

    /// g = [3, 4] has norm 5; max_norm 1 scales by 1/(5 + 1e-6): [0.59999988, 0.79999984]
    /// (tolerance 1e-15). Larger, zero and infinite max_norm leave g unchanged.
    #[test]
    fn clip_grad_norm_hand_case() {
        let mut g = vec![3.0, 4.0];
        assert_eq!(clip_grad_norm(&mut g, 1.0), 5.0);
        assert!((g[0] - 3.0 / 5.000001).abs() < 1e-15 && (g[1] - 4.0 / 5.000001).abs() < 1e-15);
        assert!((g[0] - 0.59999988).abs() < 1e-8);
        for max_norm in [10.0, 0.0, -1.0, f64::INFINITY] {
            let mut g = vec![3.0, 4.0];
            assert_eq!(clip_grad_norm(&mut g, max_norm), 5.0);
            assert_eq!(g, [3.0, 4.0]);
        }
    }
}

/// Σ g², accumulated in 8 interleaved partial sums (element i goes to sum i mod 8, the sums are
/// added pairwise at the end): a fixed order, so deterministic, and one the compiler vectorises.
pub(crate) fn sum_of_squares(g: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = g.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x * x;
        }
    }
    for (a, x) in acc.iter_mut().zip(rest) {
        *a += x * x;
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

#[cfg(test)]
mod timing {
    #[test]
    #[ignore]
    fn bench_adam_step() {
        let n = 11_400;
        let cfg = super::AdamConfig::new(3e-4);
        let mut st = super::AdamState::new(n);
        let mut p = vec![0.1; n];
        let mut g: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let t = std::time::Instant::now();
        for _ in 0..2000 {
            super::step(&cfg, &mut st, &mut p, &g, 3e-4);
        }
        let a = t.elapsed().as_secs_f64() / 2000.0 * 1e6;
        let t = std::time::Instant::now();
        for _ in 0..2000 {
            super::clip_grad_norm(&mut g, 1e9);
        }
        let b = t.elapsed().as_secs_f64() / 2000.0 * 1e6;
        println!("adam step {a:.1} us, clip_grad_norm {b:.1} us");
    }
}
