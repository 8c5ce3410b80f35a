//! Hyperparameter search: a space of config keys, samplers that propose trials (grid, random,
//! TPE), successive halving, population-based training, and the sweep's record, table and
//! figures (docs/sweep.md).
//!
//! Nothing here trains: `walker sweep` (`crate::cmd`) runs the trials as ordinary runs and
//! hands their objectives back. Every decision is a function of the space, the sweep's seed
//! and the objectives of the trials before it, in trial order, so the same sweep makes the
//! same decisions however many trials train at once.

pub(crate) mod halving;
pub(crate) mod pbt;
pub(crate) mod plot;
pub(crate) mod record;
pub(crate) mod sampler;
pub(crate) mod space;
