//! Small dense networks on one flat parameter vector.
//!
//! Everything is `f64`. A batch of `B` samples with `F` features is a column-major `[F, B]`
//! matrix: each sample's features are contiguous and form one column.
//!
//! * [`params`]: [`ParamLayout`], the named segments of the flat parameter vector shared by the
//!   optimiser, checkpoints and the natural-gradient solver.
//! * [`mlp`]: [`Mlp`], a multilayer perceptron (forward, backward, forward-mode JVP and a
//!   single-sample path bit-identical to the batched forward).
//! * [`gaussian`]: the diagonal Gaussian policy head with a state-independent log-std.
//! * [`adam`]: Adam with PyTorch's bias correction, and global-norm gradient clipping.

pub mod adam;
pub mod gaussian;
pub mod mlp;
pub mod params;

pub use adam::{clip_grad_norm, AdamConfig, AdamState};
pub use mlp::{clear_upper_simd_state, kernels_use_fma, Activation, Mlp, MlpScratch, MlpWorkspace};
pub use params::{ParamLayout, Segment};
