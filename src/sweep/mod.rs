//! Hyperparameter search: a space of config keys, samplers that propose trials (grid, random,
//! TPE), successive halving, population-based training, and the sweep's record, table and
//! figures (docs/sweep.md).
//!
//! The trials are ordinary runs: the search (`search`) trains them stage by stage (`stage`,
//! `jobs`) through successive halving's rungs (`rungs`) or PBT's generations (`population`)
//! and reads their objectives back (`objective`); `walker sweep` (`crate::cmd`) sets the
//! sweep up (`setup`) and prints its results. Every decision is a function of the space, the
//! sweep's seed and the objectives of the trials before it, in trial order, so the same sweep
//! makes the same decisions however many trials train at once.

pub(crate) mod best;
pub(crate) mod halving;
pub(crate) mod jobs;
pub(crate) mod objective;
pub(crate) mod pbt;
pub(crate) mod plot;
pub(crate) mod population;
pub(crate) mod record;
pub(crate) mod rungs;
pub(crate) mod sampler;
pub(crate) mod search;
pub(crate) mod setup;
pub(crate) mod space;
pub(crate) mod stage;
