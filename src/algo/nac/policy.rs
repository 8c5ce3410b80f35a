//! The Gaussian policy's score geometry on a batch of states (`docs/nac.md` §1, §5.2): the
//! vanilla gradient `Σ_t a_t ψ_t`, Fisher-vector products (analytic and sampled), per-sample
//! scores ψ_t for the dense variants, and the exact mean KL to other parameters.
//!
//! The policy is `π(u|x) = N(μ_θ(x̄), diag(σ²))` with `σ = exp(s)`; its parameters, in the
//! order of the flat vector, are the mean network's (`n_μ`, laid out from 0) and the log-std
//! `s` (`A` of them): `n_θ = n_μ + A`. With `e = u − μ(x̄)` and `z = e/σ²`:
//!
//! ```text
//! ψ_μ = J_μᵀ z,   ψ_s = e²/σ² − 1                                    (score, unclipped u)
//! F̄ v = ( (1/N) Σ_t J_μᵀ (μ̇_t / σ²),  2 v_s ),   μ̇_t = J_μ(x_t) v_μ      (analytic)
//! F̂ v = ( (1/N) Σ_t J_μᵀ (c_t z_t),  (1/N) Σ_t c_t ψ_s,t ),   c_t = ψ_tᵀ v  (sampled)
//! ```
//!
//! Each product is one forward-mode pass ([`Mlp::jvp`]) and one backward pass over the batch.
//!
//! # Determinism
//!
//! The samples are split into fixed parts ([`sum::parts`]): two, or `[run] shards` when that
//! is more. Each part is cut into chunks of at most [`CHUNK`] columns, every sum runs over the
//! chunks of a part in order, and the parts' results are added last along the fixed tree of
//! [`crate::sum`] (for two parts: part 0 + part 1). So running the parts on one thread
//! or two ([`parallel::join`]), or sharing them among MPI ranks, changes only the time.

use std::ops::Range;

use faer::{Mat, MatMut, MatRef};

use crate::nn::{gaussian, Mlp, MlpWorkspace};
use crate::parallel;
use crate::sum::{self, Split};

/// Columns per chunk of a half.
pub(crate) const CHUNK: usize = 2048;

/// Which Fisher matrix a product uses (`[nac.cg] fisher = "analytic" | "sampled"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Fisher {
    /// `F̄`: the expectation over actions in closed form.
    #[default]
    Analytic,
    /// `F̂ = mean ψψᵀ` over the batch's own actions.
    Sampled,
}

/// One chunk of samples, with the forward pass at the batch's parameters.
struct Chunk {
    /// Positions of its samples in the batch.
    cols: Range<usize>,
    ws: MlpWorkspace,
    /// `[A, B]`: `z = (u − μ)/σ²`.
    z: Vec<f64>,
    /// `[A, B]`: `(u − μ)²/σ² − 1`.
    s: Vec<f64>,
    /// `[A, B]`: the mean actions at the batch's parameters.
    mean: Vec<f64>,
    /// `[obs_dim, B]`: the observations.
    obs: Vec<f64>,
    /// `[A, B]` scratch.
    buf: Vec<f64>,
}

/// What every per-chunk computation reads.
struct Ctx<'a> {
    mlp: &'a Mlp,
    theta: &'a [f64],
    log_std: &'a [f64],
    inv_var: &'a [f64],
}

/// The batch samples a policy is evaluated on: the columns `idx` of `obs` (`[obs_dim, ·]`,
/// column-major) and of `actions` (`[A, ·]`, unclipped).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Samples<'a> {
    pub(crate) obs: &'a [f64],
    pub(crate) actions: &'a [f64],
    pub(crate) idx: &'a [usize],
}

/// The policy on fixed batch samples, with the forward activations kept.
pub(crate) struct PolicyBatch<'t> {
    mlp: Mlp,
    /// The mean network's parameters `[n_μ]`.
    theta: Vec<f64>,
    log_std: Vec<f64>,
    inv_var: Vec<f64>,
    /// The parts of the samples, each in chunks.
    parts: Vec<Vec<Chunk>>,
    n: usize,
    parallel: bool,
    /// Who adds which part.
    split: Split<'t>,
}

impl<'t> PolicyBatch<'t> {
    /// The policy with mean network `mlp` (laid out from 0: its parameters are
    /// `params[..n_μ]`) and log-std `log_std` (`[A]`), on `samples`. `parallel`: run the
    /// parts on two threads. `split`: the run's shards (at least two parts are used) and who
    /// adds which.
    pub(crate) fn new(
        mlp: &Mlp,
        params: &[f64],
        log_std: &[f64],
        samples: Samples<'_>,
        parallel: bool,
        split: Split<'t>,
    ) -> PolicyBatch<'t> {
        let Samples { obs, actions, idx } = samples;
        let (od, ad) = (mlp.n_in(), mlp.n_out());
        assert_eq!(
            mlp.param_range().start,
            0,
            "PolicyBatch: mean network from 0"
        );
        assert_eq!(log_std.len(), ad, "PolicyBatch: log_std length");
        let theta = params[..mlp.param_range().end].to_vec();
        let inv_var: Vec<f64> = log_std.iter().map(|s| (-2.0 * s).exp()).collect();
        let build = |part: &[usize], first: usize| -> Vec<Chunk> {
            part.chunks(CHUNK)
                .enumerate()
                .map(|(c, cols)| {
                    let b = cols.len();
                    let mut x = vec![0.0; od * b];
                    let mut u = vec![0.0; ad * b];
                    for (j, &k) in cols.iter().enumerate() {
                        x[j * od..(j + 1) * od].copy_from_slice(&obs[k * od..(k + 1) * od]);
                        u[j * ad..(j + 1) * ad].copy_from_slice(&actions[k * ad..(k + 1) * ad]);
                    }
                    let mut ws = MlpWorkspace::new();
                    let m =
                        mlp.forward(&theta, MatRef::from_column_major_slice(&x, od, b), &mut ws);
                    let mut mean = vec![0.0; ad * b];
                    let (mut z, mut s) = (vec![0.0; ad * b], vec![0.0; ad * b]);
                    for j in 0..b {
                        for i in 0..ad {
                            let q = j * ad + i;
                            let e = u[q] - m[(i, j)];
                            mean[q] = m[(i, j)];
                            z[q] = e * inv_var[i];
                            s[q] = e * e * inv_var[i] - 1.0;
                        }
                    }
                    let start = first + c * CHUNK;
                    Chunk {
                        cols: start..start + b,
                        ws,
                        z,
                        s,
                        mean,
                        obs: x,
                        buf: vec![0.0; ad * b],
                    }
                })
                .collect()
        };
        let split = split.with_shards(split.shards().max(2));
        let parts = sum::parts(idx.len(), split.shards())
            .into_iter()
            .map(|p| build(&idx[p.clone()], p.start))
            .collect();
        PolicyBatch {
            parts,
            mlp: mlp.clone(),
            theta,
            log_std: log_std.to_vec(),
            inv_var,
            n: idx.len(),
            parallel,
            split,
        }
    }

    /// Mean-network parameters `n_μ`.
    pub(crate) fn n_mean(&self) -> usize {
        self.theta.len()
    }

    /// Policy parameters `n_θ = n_μ + A`.
    #[cfg(test)]
    pub(crate) fn dim(&self) -> usize {
        self.theta.len() + self.log_std.len()
    }

    /// Runs `f` over the chunks of each of this rank's parts in order, accumulating into one
    /// buffer per part (zeroed first), and returns the parts' tree sum.
    fn reduce(
        &mut self,
        len: usize,
        f: impl Fn(&Ctx<'_>, &mut Chunk, &mut [f64]) + Sync,
    ) -> Vec<f64> {
        let cx = Ctx {
            mlp: &self.mlp,
            theta: &self.theta,
            log_std: &self.log_std,
            inv_var: &self.inv_var,
        };
        let run = |parts: &mut [Vec<Chunk>]| -> Vec<Vec<f64>> {
            parts
                .iter_mut()
                .map(|chunks| {
                    let mut acc = vec![0.0; len];
                    for c in chunks.iter_mut() {
                        f(&cx, c, &mut acc);
                    }
                    acc
                })
                .collect()
        };
        let mine = self.split.mine();
        let (a, b) = self.parts[mine.clone()].split_at_mut(mine.len().div_ceil(2));
        let two = self.parallel && b.iter().any(|p| !p.is_empty());
        let (mut done, rest) = parallel::join(two, || run(a), || run(b));
        done.extend(rest);
        let mut done = done.into_iter();
        self.split
            .sum(len, |_| done.next().expect("one sum per part of this rank"))
    }

    /// `Σ_t a_t ψ_t` (a sum, not a mean) for per-sample weights `a` `[N]` in batch order;
    /// length `n_θ`.
    pub(crate) fn weighted_score_sum(&mut self, a: &[f64]) -> Vec<f64> {
        assert_eq!(a.len(), self.n, "weighted_score_sum: weights");
        let (nm, ad) = (self.n_mean(), self.log_std.len());
        self.reduce(nm + ad, |cx, c, out| {
            let b = c.cols.len();
            for j in 0..b {
                let w = a[c.cols.start + j];
                for i in 0..ad {
                    c.buf[j * ad + i] = w * c.z[j * ad + i];
                    out[nm + i] += w * c.s[j * ad + i];
                }
            }
            let d = MatRef::from_column_major_slice(&c.buf, ad, b);
            cx.mlp.backward(cx.theta, &mut c.ws, d, &mut out[..nm]);
        })
    }

    /// `out = F v` with `F` the batch mean of the chosen Fisher (`v`, `out`: `[n_θ]`).
    pub(crate) fn fisher_product(&mut self, kind: Fisher, v: &[f64], out: &mut [f64]) {
        let (nm, ad) = (self.n_mean(), self.log_std.len());
        assert_eq!(v.len(), nm + ad, "fisher_product: v");
        assert_eq!(out.len(), nm + ad, "fisher_product: out");
        let (v_mu, v_s) = v.split_at(nm);
        let sum = self.reduce(nm + ad, |cx, c, acc| {
            let b = c.cols.len();
            cx.mlp.jvp(
                cx.theta,
                v_mu,
                &mut c.ws,
                MatMut::from_column_major_slice_mut(&mut c.buf, ad, b),
            );
            match kind {
                Fisher::Analytic => {
                    for col in c.buf.chunks_exact_mut(ad) {
                        for (x, iv) in col.iter_mut().zip(cx.inv_var) {
                            *x *= iv;
                        }
                    }
                }
                Fisher::Sampled => {
                    for j in 0..b {
                        let q = j * ad..(j + 1) * ad;
                        let (z, s) = (&c.z[q.clone()], &c.s[q.clone()]);
                        let mut ct = 0.0;
                        for (zi, mi) in z.iter().zip(&c.buf[q.clone()]) {
                            ct += zi * mi;
                        }
                        for (vi, si) in v_s.iter().zip(s) {
                            ct += vi * si;
                        }
                        for i in 0..ad {
                            c.buf[q.start + i] = ct * z[i];
                            acc[nm + i] += ct * s[i];
                        }
                    }
                }
            }
            let d = MatRef::from_column_major_slice(&c.buf, ad, b);
            cx.mlp.backward(cx.theta, &mut c.ws, d, &mut acc[..nm]);
        });
        let inv_n = 1.0 / self.n.max(1) as f64;
        for (o, x) in out.iter_mut().zip(&sum) {
            *o = x * inv_n;
        }
        if kind == Fisher::Analytic {
            for (o, x) in out[nm..].iter_mut().zip(v_s) {
                *o = 2.0 * x;
            }
        }
    }

    /// The exact mean KL `(1/N) Σ_t KL(π_θ(·|x_t) ‖ π_θ'(·|x_t))` to the policy with mean-network
    /// parameters `theta` `[n_μ]` and log-std `log_std` `[A]`.
    pub(crate) fn mean_kl(&mut self, theta: &[f64], log_std: &[f64]) -> f64 {
        assert_eq!(theta.len(), self.n_mean(), "mean_kl: theta");
        let (od, ad) = (self.mlp.n_in(), self.log_std.len());
        let sum = self.reduce(1, |cx, c, acc| {
            let b = c.cols.len();
            let mut ws = MlpWorkspace::new();
            let m = cx.mlp.forward(
                theta,
                MatRef::from_column_major_slice(&c.obs, od, b),
                &mut ws,
            );
            let mut new = vec![0.0; ad];
            for j in 0..b {
                for (i, x) in new.iter_mut().enumerate() {
                    *x = m[(i, j)];
                }
                acc[0] +=
                    gaussian::kl_one(&c.mean[j * ad..(j + 1) * ad], cx.log_std, &new, log_std);
            }
        });
        sum[0] / self.n.max(1) as f64
    }

    /// The per-sample scores ψ_t as rows of an `N × n_θ` matrix, in batch order.
    pub(crate) fn scores(&self) -> Mat<f64> {
        let (nm, ad, od) = (self.n_mean(), self.log_std.len(), self.mlp.n_in());
        let cx = Ctx {
            mlp: &self.mlp,
            theta: &self.theta,
            log_std: &self.log_std,
            inv_var: &self.inv_var,
        };
        let half = |parts: &[Vec<Chunk>]| -> Mat<f64> {
            let rows: usize = parts.iter().flatten().map(|c| c.cols.len()).sum();
            let mut out = Mat::<f64>::zeros(rows, nm + ad);
            let (mut ws, mut g) = (MlpWorkspace::new(), vec![0.0; nm]);
            let mut r = 0;
            for c in parts.iter().flatten() {
                for j in 0..c.cols.len() {
                    let x = MatRef::from_column_major_slice(&c.obs[j * od..(j + 1) * od], od, 1);
                    cx.mlp.forward(cx.theta, x, &mut ws);
                    g.fill(0.0);
                    let d = MatRef::from_column_major_slice(&c.z[j * ad..(j + 1) * ad], ad, 1);
                    cx.mlp.backward(cx.theta, &mut ws, d, &mut g);
                    for (p, &x) in g.iter().enumerate() {
                        out[(r, p)] = x;
                    }
                    for i in 0..ad {
                        out[(r, nm + i)] = c.s[j * ad + i];
                    }
                    r += 1;
                }
            }
            out
        };
        let (h0, h1) = self.parts.split_at(self.parts.len().div_ceil(2));
        let two = self.parallel && h1.iter().any(|p| !p.is_empty());
        let (a, b) = parallel::join(two, || half(h0), || half(h1));
        let mut out = Mat::<f64>::zeros(self.n, nm + ad);
        out.as_mut().subrows_mut(0, a.nrows()).copy_from(a.as_ref());
        out.as_mut()
            .subrows_mut(a.nrows(), b.nrows())
            .copy_from(b.as_ref());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{Activation, ParamLayout};
    use crate::rng::{Rng, Stream};

    /// A 3-4-2 tanh MLP with random parameters, log-std, observations and actions.
    struct Tiny {
        mlp: Mlp,
        params: Vec<f64>,
        log_std: Vec<f64>,
        obs: Vec<f64>,
        actions: Vec<f64>,
        n: usize,
    }

    fn tiny(sizes: &[usize], n: usize, seed: u64) -> Tiny {
        let mut layout = ParamLayout::new();
        let mlp = Mlp::new("policy", sizes, Activation::Tanh, &mut layout);
        let (od, ad) = (sizes[0], *sizes.last().unwrap());
        let mut rng = Rng::new(seed, Stream::Init, 0);
        let params = (0..layout.len()).map(|_| 0.7 * rng.normal()).collect();
        let log_std = (0..ad).map(|_| 0.3 * rng.normal() - 0.2).collect();
        let obs = (0..od * n).map(|_| rng.normal()).collect();
        let actions = (0..ad * n).map(|_| 1.5 * rng.normal()).collect();
        Tiny {
            mlp,
            params,
            log_std,
            obs,
            actions,
            n,
        }
    }

    impl Tiny {
        fn batch(&self, parallel: bool) -> PolicyBatch<'static> {
            self.batch_in(parallel, 1)
        }

        fn batch_in(&self, parallel: bool, shards: usize) -> PolicyBatch<'static> {
            let idx: Vec<usize> = (0..self.n).collect();
            let samples = Samples {
                obs: &self.obs,
                actions: &self.actions,
                idx: &idx,
            };
            PolicyBatch::new(
                &self.mlp,
                &self.params,
                &self.log_std,
                samples,
                parallel,
                Split::here(shards),
            )
        }

        fn mean_of(&self, theta: &[f64], t: usize) -> Vec<f64> {
            let od = self.mlp.n_in();
            let mut ws = MlpWorkspace::new();
            let x = MatRef::from_column_major_slice(&self.obs[t * od..(t + 1) * od], od, 1);
            let m = self.mlp.forward(theta, x, &mut ws);
            (0..self.mlp.n_out()).map(|i| m[(i, 0)]).collect()
        }

        /// log π(u_t | x_t) at θ = (mean parameters, log-std) packed in one vector.
        fn log_pi(&self, theta: &[f64], t: usize) -> f64 {
            let (nm, ad) = (self.params.len(), self.mlp.n_out());
            let mu = self.mean_of(&theta[..nm], t);
            gaussian::log_prob_one(&mu, &theta[nm..], &self.actions[t * ad..(t + 1) * ad])
        }

        fn theta(&self) -> Vec<f64> {
            self.params.iter().chain(&self.log_std).copied().collect()
        }

        /// Central differences (h = 1e-6) of log π: the score ψ_t, independent of the MLP's
        /// backward pass.
        fn fd_score(&self, t: usize) -> Vec<f64> {
            let theta = self.theta();
            let h = 1e-6;
            (0..theta.len())
                .map(|p| {
                    let (mut a, mut b) = (theta.clone(), theta.clone());
                    a[p] += h;
                    b[p] -= h;
                    (self.log_pi(&a, t) - self.log_pi(&b, t)) / (2.0 * h)
                })
                .collect()
        }

        /// Central differences of the mean: the Jacobian J_t `[A × n_μ]` (row-major).
        fn fd_jacobian(&self, t: usize) -> Vec<Vec<f64>> {
            let (nm, ad) = (self.params.len(), self.mlp.n_out());
            let h = 1e-6;
            let mut j = vec![vec![0.0; nm]; ad];
            for p in 0..nm {
                let (mut a, mut b) = (self.params.clone(), self.params.clone());
                a[p] += h;
                b[p] -= h;
                let (ma, mb) = (self.mean_of(&a, t), self.mean_of(&b, t));
                for i in 0..ad {
                    j[i][p] = (ma[i] - mb[i]) / (2.0 * h);
                }
            }
            j
        }

        /// Dense `F̄ = (1/N) Σ J_tᵀ diag(1/σ²) J_t ⊕ 2I` and `F̂ = (1/N) Σ ψ_t ψ_tᵀ`, both from
        /// finite differences.
        fn dense_fishers(&self) -> (Mat<f64>, Mat<f64>) {
            let (nm, ad) = (self.params.len(), self.mlp.n_out());
            let n = nm + ad;
            let (mut fa, mut fs) = (Mat::<f64>::zeros(n, n), Mat::<f64>::zeros(n, n));
            let inv_n = 1.0 / self.n as f64;
            for t in 0..self.n {
                let j = self.fd_jacobian(t);
                for p in 0..nm {
                    for q in 0..nm {
                        let s: f64 = (0..ad)
                            .map(|i| j[i][p] * j[i][q] * (-2.0 * self.log_std[i]).exp())
                            .sum();
                        fa[(p, q)] += inv_n * s;
                    }
                }
                let psi = self.fd_score(t);
                for p in 0..n {
                    for q in 0..n {
                        fs[(p, q)] += inv_n * psi[p] * psi[q];
                    }
                }
            }
            for i in nm..n {
                fa[(i, i)] = 2.0;
            }
            (fa, fs)
        }
    }

    use crate::test_util::max_rel_diff as rel_err;

    fn mat_vec(m: &Mat<f64>, v: &[f64]) -> Vec<f64> {
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)] * v[j]).sum())
            .collect()
    }

    /// Per-sample scores (one backward pass each) equal central differences of log π, and the
    /// weighted sum equals Σ a_t ψ_t of those scores (1e-7 relative, the differences' accuracy).
    #[test]
    fn scores_and_gradient_match_finite_differences() {
        let t = tiny(&[3, 4, 2], 7, 1);
        let mut pb = t.batch(false);
        let scores = pb.scores();
        let mut rng = Rng::new(2, Stream::Init, 0);
        let a: Vec<f64> = (0..t.n).map(|_| rng.normal()).collect();
        let mut sum = vec![0.0; pb.dim()];
        for s in 0..t.n {
            let fd = t.fd_score(s);
            let row: Vec<f64> = (0..pb.dim()).map(|p| scores[(s, p)]).collect();
            assert!(rel_err(&row, &fd) < 1e-7, "sample {s}: {row:?} vs {fd:?}");
            for (x, f) in sum.iter_mut().zip(&fd) {
                *x += a[s] * f;
            }
        }
        assert!(rel_err(&pb.weighted_score_sum(&a), &sum) < 1e-7);
    }

    /// T2: the analytic and sampled Fisher-vector products (JVP + backward) equal dense Fishers
    /// built from finite-difference Jacobians and scores, `F̄v` and `F̂v`, to 1e-7 relative.
    #[test]
    fn t2_fisher_vector_products_match_dense_fishers() {
        let t = tiny(&[3, 4, 2], 9, 3);
        let mut pb = t.batch(false);
        let (fa, fs) = t.dense_fishers();
        let mut rng = Rng::new(4, Stream::Init, 0);
        for _ in 0..3 {
            let v: Vec<f64> = (0..pb.dim()).map(|_| rng.normal()).collect();
            let mut out = vec![0.0; pb.dim()];
            pb.fisher_product(Fisher::Analytic, &v, &mut out);
            let want = mat_vec(&fa, &v);
            assert!(rel_err(&out, &want) < 1e-7, "{out:?} vs {want:?}");
            pb.fisher_product(Fisher::Sampled, &v, &mut out);
            let want = mat_vec(&fs, &v);
            assert!(rel_err(&out, &want) < 1e-7, "{out:?} vs {want:?}");
        }
    }

    /// T2: CG on `(F̄ + ρI) w = g` with the products equals a faer Cholesky solve of the dense
    /// `F̄ + ρI` assembled from the same products (1e-9 relative), for ρ = 0 and 1e-3.
    #[test]
    fn t2_cg_matches_dense_cholesky() {
        let t = tiny(&[3, 4, 2], 40, 5);
        let mut pb = t.batch(false);
        let n = pb.dim();
        let mut dense = Mat::<f64>::zeros(n, n);
        let mut e = vec![0.0; n];
        let mut col = vec![0.0; n];
        for j in 0..n {
            e.fill(0.0);
            e[j] = 1.0;
            pb.fisher_product(Fisher::Analytic, &e, &mut col);
            for i in 0..n {
                dense[(i, j)] = col[i];
            }
        }
        let mut rng = Rng::new(6, Stream::Init, 0);
        let a: Vec<f64> = (0..t.n).map(|_| rng.normal()).collect();
        let g: Vec<f64> = pb
            .weighted_score_sum(&a)
            .iter()
            .map(|x| x / t.n as f64)
            .collect();
        for rho in [0.0, 1e-3] {
            let mut reg = dense.clone();
            for i in 0..n {
                reg[(i, i)] += rho;
            }
            // Symmetrise the rounding of the assembled matrix for Cholesky.
            let sym = Mat::from_fn(n, n, |i, j| 0.5 * (reg[(i, j)] + reg[(j, i)]));
            let chol = super::super::solve_spd(sym.as_ref(), &g, "test").unwrap();
            let cg = super::super::cg::conjugate_gradient(
                |v, out| pb.fisher_product(Fisher::Analytic, v, out),
                &g,
                rho,
                20 * n,
                1e-30,
            );
            assert!(rel_err(&cg.x, &chol) < 1e-9, "ρ = {rho}: {:?}", cg.x);
        }
    }

    /// The exact mean KL to θ + εΔ is ½ε²ΔᵀF̄Δ up to O(ε³) (here within 1% at ε = 1e-3).
    #[test]
    fn mean_kl_is_half_the_fisher_norm_for_small_steps() {
        let t = tiny(&[3, 4, 2], 30, 7);
        let mut pb = t.batch(false);
        let nm = pb.n_mean();
        let mut rng = Rng::new(8, Stream::Init, 0);
        let dir: Vec<f64> = (0..pb.dim()).map(|_| rng.normal()).collect();
        let mut fd = vec![0.0; pb.dim()];
        pb.fisher_product(Fisher::Analytic, &dir, &mut fd);
        let quad: f64 = dir.iter().zip(&fd).map(|(a, b)| a * b).sum::<f64>() * 0.5;
        let eps = 1e-3;
        let new: Vec<f64> = t
            .theta()
            .iter()
            .zip(&dir)
            .map(|(p, d)| p + eps * d)
            .collect();
        let kl = pb.mean_kl(&new[..nm], &new[nm..]);
        assert!(
            (kl - eps * eps * quad).abs() < 1e-2 * eps * eps * quad,
            "{kl} vs {}",
            eps * eps * quad
        );
        assert_eq!(pb.mean_kl(&t.params, &t.log_std), 0.0);
    }

    /// The linear policy is the MLP with no hidden layer: its scores are the closed form
    /// `ψ_W = z x̃ᵀ` (`W` stored `[out, in]` column-major, then the bias), `ψ_s = e²/σ² − 1`.
    #[test]
    fn linear_policy_scores_are_the_closed_form() {
        let t = tiny(&[3, 2], 5, 9);
        let pb = t.batch(false);
        let scores = pb.scores();
        for s in 0..t.n {
            let x = &t.obs[s * 3..(s + 1) * 3];
            let u = &t.actions[s * 2..(s + 1) * 2];
            let mu = t.mean_of(&t.params, s);
            let mut want = vec![0.0; 6 + 2 + 2];
            for i in 0..2 {
                let var = (2.0 * t.log_std[i]).exp();
                let z = (u[i] - mu[i]) / var;
                for k in 0..3 {
                    want[k * 2 + i] = z * x[k];
                }
                want[6 + i] = z;
                want[8 + i] = (u[i] - mu[i]).powi(2) / var - 1.0;
            }
            let row: Vec<f64> = (0..10).map(|p| scores[(s, p)]).collect();
            assert!(rel_err(&row, &want) < 1e-13, "{row:?} vs {want:?}");
        }
    }

    /// Two halves on two threads give the same bits as on one, with several chunks per half.
    #[test]
    fn two_threads_give_identical_bits() {
        let t = tiny(&[5, 8, 3], 3 * CHUNK + 17, 10);
        let (mut a, mut b) = (t.batch(false), t.batch(true));
        let mut rng = Rng::new(11, Stream::Init, 0);
        let v: Vec<f64> = (0..a.dim()).map(|_| rng.normal()).collect();
        let w: Vec<f64> = (0..t.n).map(|_| rng.normal()).collect();
        for kind in [Fisher::Analytic, Fisher::Sampled] {
            let (mut oa, mut ob) = (vec![0.0; a.dim()], vec![0.0; a.dim()]);
            a.fisher_product(kind, &v, &mut oa);
            b.fisher_product(kind, &v, &mut ob);
            assert_eq!(oa, ob);
        }
        assert_eq!(a.weighted_score_sum(&w), b.weighted_score_sum(&w));
        let nm = a.n_mean();
        let theta: Vec<f64> = t
            .theta()
            .iter()
            .zip(&v)
            .map(|(p, d)| p + 1e-2 * d)
            .collect();
        assert_eq!(
            a.mean_kl(&theta[..nm], &theta[nm..]).to_bits(),
            b.mean_kl(&theta[..nm], &theta[nm..]).to_bits()
        );
        assert_eq!(a.scores(), b.scores());
    }

    /// Five parts (`[run] shards = 5`) on one thread or two give the same bits, and the sums
    /// of two parts (the default), to rounding.
    #[test]
    fn parts_give_the_sums_of_two_halves() {
        let t = tiny(&[5, 8, 3], 2 * CHUNK + 31, 12);
        let (mut two, mut five, mut five_par) =
            (t.batch(false), t.batch_in(false, 5), t.batch_in(true, 5));
        let mut rng = Rng::new(13, Stream::Init, 0);
        let v: Vec<f64> = (0..two.dim()).map(|_| rng.normal()).collect();
        let w: Vec<f64> = (0..t.n).map(|_| rng.normal()).collect();
        let close = |a: &[f64], b: &[f64]| {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() <= 1e-10 * (1.0 + x.abs()), "{x} vs {y}");
            }
        };
        for kind in [Fisher::Analytic, Fisher::Sampled] {
            let d = two.dim();
            let (mut o2, mut o5, mut o5p) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
            two.fisher_product(kind, &v, &mut o2);
            five.fisher_product(kind, &v, &mut o5);
            five_par.fisher_product(kind, &v, &mut o5p);
            assert_eq!(o5, o5p);
            close(&o2, &o5);
        }
        let (g2, g5) = (two.weighted_score_sum(&w), five.weighted_score_sum(&w));
        assert_eq!(g5, five_par.weighted_score_sum(&w));
        close(&g2, &g5);
        assert_ne!(g2, g5, "five parts round otherwise than two");
        assert_eq!(two.scores(), five.scores());
    }
}
