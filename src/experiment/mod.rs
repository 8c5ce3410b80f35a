//! Experiments over many seeds: groups of runs, their statistics and their curves.
//!
//! A group is a directory of ordinary run directories, one per seed (`<group>/seed-<s>/`), as
//! `walker train --seeds` writes it. [`group`] knows that layout, [`seeds`] the `--seeds`
//! spelling, [`crate::stats`] the aggregate figures with bootstrap confidence intervals (Agarwal
//! et al. 2021; docs/statistics.md) and [`curves`] the aggregate of training curves across seeds.

pub(crate) mod curves;
pub(crate) mod group;
pub(crate) mod outcome;
pub(crate) mod plot;
pub(crate) mod report;
pub(crate) mod seeds;
