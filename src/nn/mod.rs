//! Small dense networks on one flat parameter vector.
//!
//! Parameters, gradients and optimiser state are `f64`; a network computes in `f64` or `f32`
//! ([`Precision`]). A batch of `B` samples with `F` features is a column-major `[F, B]`
//! matrix: each sample's features are contiguous and form one column.
//!
//! * [`params`]: [`ParamLayout`], the named segments of the flat parameter vector shared by the
//!   optimiser, checkpoints and the natural-gradient solver.
//! * [`mlp`]: [`Mlp`], a multilayer perceptron (forward, backward, forward-mode JVP and a
//!   single-sample path bit-identical to the batched forward).
//! * [`real`]: [`Precision`] and the `f32`/`f64` scalar trait, with walker's own `tanh`.
//! * `kernel`: the forward pass's matrix kernel and the SIMD dispatch.
//! * [`gaussian`]: the diagonal Gaussian policy head with a state-independent log-std.
//! * [`adam`]: Adam with PyTorch's bias correction, and global-norm gradient clipping.

pub(crate) mod adam;
pub(crate) mod gaussian;
mod kernel;
pub(crate) mod mlp;
pub(crate) mod params;
pub(crate) mod real;

pub(crate) use adam::{AdamConfig, AdamState};
pub(crate) use kernel::{clear_upper_simd_state, fma_peak_loop};
pub(crate) use mlp::{Activation, Mlp, MlpWorkspace};
pub(crate) use params::ParamLayout;
pub(crate) use real::Precision;
