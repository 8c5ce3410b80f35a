//! Critic state basis `φ(x, τ)` (`docs/nac.md` §6; §0 item 5).
//!
//! Layout of `φ`, by [`BasisKind`] (`x̄` = normalised observation of length `o`, `τ = t / max_episode_steps`):
//!
//! ```text
//! index:  0 | 1 ..= o | τ, τ², τ³ (if time_features) | kind-specific block
//! linear:    [1, x̄, τ, τ², τ³]
//! quadratic: [1, x̄, τ, τ², τ³, x̄_i x̄_j for i ≤ j (row-major, o(o+1)/2)]
//! rff:       [1, x̄, τ, τ², τ³, sin(p_iᵀ x̄ / ν + c_i) for i < k]
//! ```
//!
//! The default for NAC-LSTD-Q on Walker is `rff` with `o = 17`, `k = 256`: `m = 277`. The random
//! Fourier features are Rajeswaran et al.'s (2017) "RBF" features: `p_i ~ N(0, I_o)`,
//! `c_i ~ U[−π, π)`, drawn from `Rng::new(seed, Stream::Basis, 0)` in the order `p_0` (all `o`
//! entries), `p_1`, …, `p_{k−1}`, then `c_0 … c_{k−1}`. The bandwidth `ν` is given, or "auto":
//! the mean pairwise Euclidean distance of a sample of normalised observations (the first
//! batch). `P`, `c` and `ν` are fixed for the whole run and stored in the checkpoint
//! ([`Basis::from_parts`]).
//!
//! Index 0 is always the constant, so `φ[1..]` is the "φ(x_0) without its constant" that eNAC
//! takes as extra regressors.

#[cfg(test)]
use faer::MatMut;
use faer::MatRef;

use super::{check_len, NacError};
use crate::rng::{Rng, Stream};

/// Which state features follow `[1, x̄, τ, τ², τ³]` (`kind` in `[nac.basis]`, §10).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum BasisKind {
    /// Nothing more: `m = 1 + o (+ 3)`.
    Linear,
    /// All products `x̄_i x̄_j`, `i ≤ j`: `m = 1 + o (+ 3) + o(o+1)/2` (171 + 3 for `o = 17`).
    Quadratic,
    /// `k` random Fourier features: `m = 1 + o (+ 3) + k` (277 for `o = 17`, `k = 256`).
    #[default]
    Rff,
}

/// RFF bandwidth `ν` (`rff_bandwidth`, §10): in a config, `"auto"` or a number.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "BandwidthRepr", into = "BandwidthRepr")]
pub(crate) enum Bandwidth {
    /// A given `ν > 0`.
    Fixed(f64),
    /// Mean pairwise distance of a sample of normalised observations ([`auto_bandwidth`]).
    #[default]
    Auto,
}

/// How a bandwidth is written: a number, or the name "auto".
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
enum BandwidthRepr {
    Number(f64),
    Name(String),
}

impl TryFrom<BandwidthRepr> for Bandwidth {
    type Error = String;
    fn try_from(r: BandwidthRepr) -> Result<Self, String> {
        match r {
            BandwidthRepr::Number(v) => Ok(Bandwidth::Fixed(v)),
            BandwidthRepr::Name(s) if s == "auto" => Ok(Bandwidth::Auto),
            BandwidthRepr::Name(s) => Err(format!(
                "rff_bandwidth must be \"auto\" or a number > 0, got {s:?}"
            )),
        }
    }
}

impl From<Bandwidth> for BandwidthRepr {
    fn from(b: Bandwidth) -> Self {
        match b {
            Bandwidth::Auto => BandwidthRepr::Name("auto".into()),
            Bandwidth::Fixed(v) => BandwidthRepr::Number(v),
        }
    }
}

/// Settings of [`Basis::new`]; [`Default`] is the §10 proposal for Walker (`o = 17`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct BasisConfig {
    /// Feature family (default `Rff`).
    pub kind: BasisKind,
    /// Observation length `o` (Walker: 17).
    pub obs_dim: usize,
    /// Number of random Fourier features `k` (default 256; only for `Rff`).
    pub rff_features: usize,
    /// Bandwidth `ν` (default `Auto`; only for `Rff`).
    pub rff_bandwidth: Bandwidth,
    /// Append `τ, τ², τ³` (default `true`; §3.4: values depend on the time left).
    pub time_features: bool,
    /// Seed of the `Stream::Basis` generator (default 12345).
    pub seed: u64,
}

impl Default for BasisConfig {
    fn default() -> Self {
        BasisConfig {
            kind: BasisKind::Rff,
            obs_dim: 17,
            rff_features: 256,
            rff_bandwidth: Bandwidth::Auto,
            time_features: true,
            seed: 12345,
        }
    }
}

/// At most this many sample rows enter [`auto_bandwidth`] in [`Basis::new`] (≈ 5·10⁵ pairs).
pub(crate) const AUTO_BANDWIDTH_MAX_ROWS: usize = 1000;

/// A fixed state basis `φ(x̄, τ)` (see the module docs for the layout).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Basis {
    kind: BasisKind,
    obs_dim: usize,
    time_features: bool,
    /// Row-major `k × o` (empty unless `Rff`).
    p: Vec<f64>,
    /// Length `k` (empty unless `Rff`).
    c: Vec<f64>,
    /// `ν` (1.0, unused, unless `Rff`).
    nu: f64,
}

impl Basis {
    /// Builds the basis. `sample` (`N × o`, normalised observations, `N ≥ 2`) is required when
    /// `kind = Rff` with `Bandwidth::Auto` and ignored otherwise; at most
    /// [`AUTO_BANDWIDTH_MAX_ROWS`] rows (evenly strided) are used.
    pub(crate) fn new(
        cfg: &BasisConfig,
        sample: Option<MatRef<'_, f64>>,
    ) -> Result<Self, NacError> {
        let o = cfg.obs_dim;
        if cfg.kind != BasisKind::Rff {
            return Self::from_parts(cfg.kind, o, cfg.time_features, Vec::new(), Vec::new(), 1.0);
        }
        let k = cfg.rff_features;
        if k == 0 {
            return Err(NacError::InvalidParameter {
                name: "rff_features",
                value: 0.0,
                expected: "at least 1 feature for kind = \"rff\"",
            });
        }
        let nu = match cfg.rff_bandwidth {
            Bandwidth::Fixed(nu) => nu,
            Bandwidth::Auto => {
                let s = sample.ok_or(NacError::NoData {
                    what: "rff_bandwidth = \"auto\" needs a sample of observations",
                })?;
                check_len("bandwidth sample columns (obs_dim)", o, s.ncols())?;
                auto_bandwidth(s, AUTO_BANDWIDTH_MAX_ROWS)?
            }
        };
        let mut rng = Rng::new(cfg.seed, Stream::Basis, 0);
        let p: Vec<f64> = (0..k * o).map(|_| rng.normal()).collect();
        let c: Vec<f64> = (0..k)
            .map(|_| rng.uniform_in(-std::f64::consts::PI, std::f64::consts::PI))
            .collect();
        Self::from_parts(BasisKind::Rff, o, cfg.time_features, p, c, nu)
    }

    /// Rebuilds a basis from its parameters (checkpoint restore). `p`: row-major `k × o`,
    /// `c`: length `k`, `nu > 0` (for non-`Rff` kinds `p`, `c` must be empty; `nu` is ignored).
    pub(crate) fn from_parts(
        kind: BasisKind,
        obs_dim: usize,
        time_features: bool,
        p: Vec<f64>,
        c: Vec<f64>,
        nu: f64,
    ) -> Result<Self, NacError> {
        check_len("RFF projections P (k·obs_dim)", c.len() * obs_dim, p.len())?;
        let nu = if kind == BasisKind::Rff {
            if !(nu > 0.0 && nu.is_finite()) {
                return Err(NacError::InvalidParameter {
                    name: "rff_bandwidth",
                    value: nu,
                    expected: "a finite number > 0",
                });
            }
            nu
        } else {
            check_len("RFF features for a non-rff basis", 0, c.len())?;
            1.0
        };
        if p.iter().chain(&c).any(|v| !v.is_finite()) {
            return Err(NacError::NonFinite {
                what: "RFF parameters",
            });
        }
        Ok(Basis {
            kind,
            obs_dim,
            time_features,
            p,
            c,
            nu,
        })
    }

    /// The feature family.
    #[cfg(test)]
    pub(crate) fn kind(&self) -> BasisKind {
        self.kind
    }

    /// Observation length `o`.
    pub(crate) fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Whether `τ, τ², τ³` are included.
    pub(crate) fn time_features(&self) -> bool {
        self.time_features
    }

    /// Number of features `m`.
    pub(crate) fn dim(&self) -> usize {
        let o = self.obs_dim;
        let base = 1 + o + if self.time_features { 3 } else { 0 };
        base + match self.kind {
            BasisKind::Linear => 0,
            BasisKind::Quadratic => o * (o + 1) / 2,
            BasisKind::Rff => self.c.len(),
        }
    }

    /// RFF projections `P`, row-major `k × o` (row `i` = `p_iᵀ`); empty unless `Rff`.
    pub(crate) fn projections(&self) -> &[f64] {
        &self.p
    }

    /// RFF phases `c`, length `k`; empty unless `Rff`.
    pub(crate) fn phases(&self) -> &[f64] {
        &self.c
    }

    /// RFF bandwidth `ν` (1.0 and unused unless `Rff`).
    pub(crate) fn bandwidth(&self) -> f64 {
        self.nu
    }

    /// Writes `φ(x̄, τ)` into `out`. `x`: normalised observation, length `o`; `t_frac`: `τ = t / max_episode_steps`
    /// (ignored without time features); `out`: length [`Basis::dim`].
    ///
    /// # Panics
    /// If `x` or `out` has the wrong length.
    pub(crate) fn eval(&self, x: &[f64], t_frac: f64, out: &mut [f64]) {
        let o = self.obs_dim;
        assert_eq!(x.len(), o, "Basis::eval: observation length");
        assert_eq!(out.len(), self.dim(), "Basis::eval: output length");
        out[0] = 1.0;
        out[1..=o].copy_from_slice(x);
        let mut i = 1 + o;
        if self.time_features {
            out[i] = t_frac;
            out[i + 1] = t_frac * t_frac;
            out[i + 2] = t_frac * t_frac * t_frac;
            i += 3;
        }
        match self.kind {
            BasisKind::Linear => {}
            BasisKind::Quadratic => {
                for a in 0..o {
                    for b in a..o {
                        out[i] = x[a] * x[b];
                        i += 1;
                    }
                }
            }
            BasisKind::Rff => {
                for (f, (p, c)) in self.p.chunks_exact(o.max(1)).zip(&self.c).enumerate() {
                    let proj: f64 = if o == 0 {
                        0.0
                    } else {
                        p.iter().zip(x).map(|(a, b)| a * b).sum()
                    };
                    out[i + f] = (proj / self.nu + c).sin();
                }
            }
        }
    }

    /// Evaluates the rows of `xs` (`T × o`) with times `t_frac` (length `T`) into `out`
    /// (`T × m`).
    #[cfg(test)]
    pub(crate) fn eval_batch(
        &self,
        xs: MatRef<'_, f64>,
        t_frac: &[f64],
        mut out: MatMut<'_, f64>,
    ) -> Result<(), NacError> {
        let (t_len, m) = (xs.nrows(), self.dim());
        check_len("observation columns (obs_dim)", self.obs_dim, xs.ncols())?;
        check_len("t_frac", t_len, t_frac.len())?;
        check_len("basis output rows", t_len, out.nrows())?;
        check_len("basis output columns (m)", m, out.ncols())?;
        let mut x = vec![0.0; self.obs_dim];
        let mut row = vec![0.0; m];
        for t in 0..t_len {
            for (j, xj) in x.iter_mut().enumerate() {
                *xj = xs[(t, j)];
            }
            self.eval(&x, t_frac[t], &mut row);
            for (j, v) in row.iter().enumerate() {
                out[(t, j)] = *v;
            }
        }
        Ok(())
    }
}

/// Mean pairwise Euclidean distance `(2 / (N(N−1))) Σ_{i<j} ‖x_i − x_j‖` of the rows of `sample`
/// (`N × o`), using at most `max_rows` rows taken at an even stride (rows `0, s, 2s, …`,
/// `s = ⌈N / max_rows⌉`). Errors unless at least two rows are used and the mean is finite and
/// positive.
pub(crate) fn auto_bandwidth(sample: MatRef<'_, f64>, max_rows: usize) -> Result<f64, NacError> {
    let n = sample.nrows();
    let stride = n.div_ceil(max_rows.max(2)).max(1);
    let rows: Vec<usize> = (0..n).step_by(stride).collect();
    if rows.len() < 2 {
        return Err(NacError::NoData {
            what: "rff_bandwidth = \"auto\" needs at least two observations",
        });
    }
    let o = sample.ncols();
    let mut total = 0.0;
    let mut pairs = 0u64;
    for (a, &i) in rows.iter().enumerate() {
        for &j in &rows[a + 1..] {
            let d2: f64 = (0..o)
                .map(|c| (sample[(i, c)] - sample[(j, c)]).powi(2))
                .sum();
            total += d2.sqrt();
            pairs += 1;
        }
    }
    let nu = total / pairs as f64;
    if nu > 0.0 && nu.is_finite() {
        Ok(nu)
    } else {
        Err(NacError::InvalidParameter {
            name: "rff_bandwidth (auto)",
            value: nu,
            expected: "a positive mean pairwise distance (are all sampled observations equal?)",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// Sizes: the §6 defaults give m = 277 (rff, 17, 256), 18 + 3 (linear), 171 + 3 (quadratic).
    #[test]
    fn dims_match_the_docs() {
        let sample = Mat::from_fn(10, 17, |i, j| (i * 17 + j) as f64 * 0.01);
        let rff = Basis::new(&BasisConfig::default(), Some(sample.as_ref())).unwrap();
        assert_eq!(rff.dim(), 277);
        assert_eq!(
            (rff.projections().len(), rff.phases().len()),
            (256 * 17, 256)
        );
        let lin = Basis::new(
            &BasisConfig {
                kind: BasisKind::Linear,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        assert_eq!(lin.dim(), 21);
        let quad = Basis::new(
            &BasisConfig {
                kind: BasisKind::Quadratic,
                time_features: false,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        assert_eq!(quad.dim(), 171);
    }

    /// Layout `[1, x̄, τ, τ², τ³, block]`, hand-checked on small cases.
    #[test]
    fn eval_layout() {
        let quad = Basis::new(
            &BasisConfig {
                kind: BasisKind::Quadratic,
                obs_dim: 2,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        let mut out = vec![0.0; quad.dim()];
        quad.eval(&[2.0, -3.0], 0.5, &mut out);
        assert_eq!(out, vec![1.0, 2.0, -3.0, 0.5, 0.25, 0.125, 4.0, -6.0, 9.0]);
        let p = vec![1.0, 0.0, 0.5, -1.0];
        let c = vec![0.25, -0.5];
        let rff = Basis::from_parts(BasisKind::Rff, 2, false, p, c, 2.0).unwrap();
        let mut out = vec![0.0; rff.dim()];
        rff.eval(&[2.0, -3.0], 0.9, &mut out);
        let expected = [
            1.0,
            2.0,
            -3.0,
            (2.0f64 / 2.0 + 0.25).sin(),
            ((1.0f64 + 3.0) / 2.0 - 0.5).sin(),
        ];
        assert_eq!(out, expected);
        // Batch evaluation matches row-by-row evaluation.
        let xs = faer::mat![[2.0, -3.0], [0.1, 0.2]];
        let mut batch = Mat::zeros(2, rff.dim());
        rff.eval_batch(xs.as_ref(), &[0.9, 0.1], batch.as_mut())
            .unwrap();
        assert!((0..rff.dim()).all(|j| batch[(0, j)] == expected[j]));
    }

    /// The random features are a function of the seed only; `from_parts` restores the basis
    /// exactly; p ~ N(0, 1) and c ~ U[−π, π) have plausible moments (5 standard errors).
    #[test]
    fn rff_is_seeded_and_restorable() {
        let cfg = BasisConfig {
            rff_bandwidth: Bandwidth::Fixed(3.0),
            ..Default::default()
        };
        let a = Basis::new(&cfg, None).unwrap();
        let b = Basis::new(&cfg, None).unwrap();
        assert_eq!(a, b);
        let other = Basis::new(&BasisConfig { seed: 1, ..cfg }, None).unwrap();
        assert_ne!(a.projections(), other.projections());
        let restored = Basis::from_parts(
            a.kind(),
            a.obs_dim(),
            a.time_features(),
            a.projections().to_vec(),
            a.phases().to_vec(),
            a.bandwidth(),
        )
        .unwrap();
        assert_eq!(restored, a);
        let p = a.projections();
        let n = p.len() as f64;
        let mean = p.iter().sum::<f64>() / n;
        let var = p.iter().map(|x| x * x).sum::<f64>() / n - mean * mean;
        assert!(mean.abs() < 5.0 / n.sqrt() && (var - 1.0).abs() < 5.0 * (2.0 / n).sqrt());
        let pi = std::f64::consts::PI;
        assert!(a.phases().iter().all(|c| (-pi..pi).contains(c)));
        let cmean = a.phases().iter().sum::<f64>() / 256.0;
        assert!(cmean.abs() < 5.0 * pi / (3.0f64 * 256.0).sqrt());
    }

    /// Auto bandwidth = mean pairwise distance: points (0,0), (3,0), (0,4) give (3 + 4 + 5)/3.
    #[test]
    fn auto_bandwidth_is_mean_pairwise_distance() {
        let pts = faer::mat![[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]];
        assert_eq!(auto_bandwidth(pts.as_ref(), 1000).unwrap(), 4.0);
        // Striding: with max_rows = 2 only rows 0 and 2 are used.
        assert_eq!(auto_bandwidth(pts.as_ref(), 2).unwrap(), 4.0);
        let cfg = BasisConfig {
            obs_dim: 2,
            rff_features: 4,
            ..Default::default()
        };
        assert_eq!(
            Basis::new(&cfg, Some(pts.as_ref())).unwrap().bandwidth(),
            4.0
        );
        assert!(Basis::new(&cfg, None).is_err());
        let same = faer::mat![[1.0, 1.0], [1.0, 1.0]];
        assert!(auto_bandwidth(same.as_ref(), 10).is_err());
        assert!(
            Basis::from_parts(BasisKind::Rff, 2, true, vec![0.0; 3], vec![0.0; 2], 1.0).is_err()
        );
        assert!(
            Basis::from_parts(BasisKind::Rff, 2, true, vec![0.0; 4], vec![0.0; 2], 0.0).is_err()
        );
    }
}
