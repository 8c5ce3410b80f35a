//! [`Split`]: which parts of a sum this process computes, and the trade for the rest.

use std::ops::Range;
use std::time::Instant;

use super::tree::{owned, tree_sum_as};
use super::Exchange;
use crate::wire::{Reader, Writer};

/// How an update adds its parts: all in this process, or shared with the other ranks of its
/// job. Either way every sum comes out the same, bit for bit.
#[derive(Clone, Copy)]
pub(crate) struct Split<'t> {
    shards: usize,
    /// The ranks the parts are shared with; `None` when this process computes them all.
    shared: Option<&'t dyn Exchange>,
}

impl<'t> Split<'t> {
    /// `shards` parts, all computed here.
    pub(crate) fn here(shards: usize) -> Split<'static> {
        Split {
            shards: shards.max(1),
            shared: None,
        }
    }

    /// `shards` parts shared among the ranks of `ranks`; all here for one process or one part
    /// (one part is then computed by every rank alike, with no exchange).
    pub(crate) fn over(ranks: &'t dyn Exchange, shards: usize) -> Split<'t> {
        let shards = shards.max(1);
        Split {
            shards,
            shared: (ranks.size() > 1 && shards > 1).then_some(ranks),
        }
    }

    pub(crate) fn shards(&self) -> usize {
        self.shards
    }

    /// The same ranks adding `shards` parts instead.
    pub(crate) fn with_shards(self, shards: usize) -> Split<'t> {
        Split {
            shards: shards.max(1),
            ..self
        }
    }

    /// Whether the parts are shared with other ranks.
    pub(crate) fn shared(&self) -> bool {
        self.shared.is_some()
    }

    /// The parts this rank computes.
    pub(crate) fn mine(&self) -> Range<usize> {
        match self.shared {
            Some(x) => owned(x.rank(), x.size(), self.shards),
            None => 0..self.shards,
        }
    }

    /// The sum of the parts (`leaf(g)` gives part `g`, `len` numbers), added along the fixed
    /// tree: this rank computes its own leaves and the ranks trade their nodes, so every rank
    /// returns the same vector, which is one process's. One collective per call when shared
    /// (none otherwise); every rank must call it at the same point.
    pub(crate) fn sum(&self, len: usize, mut leaf: impl FnMut(usize) -> Vec<f64>) -> Vec<f64> {
        match self.shared {
            Some(x) => tree_sum_as(
                x.rank(),
                x.size(),
                self.shards,
                len,
                &mut leaf,
                |mine, counts| {
                    let t = Instant::now();
                    let all = x.all_gather_f64s(&mine, counts);
                    x.spent_on_sums(t.elapsed().as_secs_f64());
                    all
                },
            ),
            None => tree_sum_as(0, 1, self.shards, len, &mut leaf, |_, _| {
                unreachable!("one rank trades with no one")
            }),
        }
    }

    /// [`leaves`](Self::leaves), this rank's parts worked out on two threads when `parallel`
    /// (the first half of them here, the rest on a second thread).
    pub(crate) fn leaves_on(
        &self,
        parallel: bool,
        leaf: impl Fn(usize) -> Vec<f64> + Sync,
    ) -> Vec<Vec<f64>> {
        let mine = self.mine();
        let half = mine.start + mine.len().div_ceil(2);
        let run = |gs: Range<usize>| gs.map(&leaf).collect::<Vec<_>>();
        let two = parallel && half < mine.end;
        let (mut done, rest) =
            crate::parallel::join(two, || run(mine.start..half), || run(half..mine.end));
        done.extend(rest);
        let mut done = done.into_iter();
        self.leaves(|_| done.next().expect("one leaf per part of this rank"))
    }

    /// Every part, in part order: this rank computes its own, the others come from their
    /// ranks. For sums that are not plain additions (statistics merged one after another).
    /// One collective per call when shared (none otherwise).
    pub(crate) fn leaves(&self, mut leaf: impl FnMut(usize) -> Vec<f64>) -> Vec<Vec<f64>> {
        let Some(x) = self.shared else {
            return (0..self.shards).map(leaf).collect();
        };
        let mut w = Writer::default();
        for g in owned(x.rank(), x.size(), self.shards) {
            w.f64s(&leaf(g));
        }
        let t = Instant::now();
        let gathered = x.all_gather(&w.bytes);
        x.spent_on_sums(t.elapsed().as_secs_f64());
        let mut all = Vec::with_capacity(self.shards);
        for (r, bytes) in gathered.iter().enumerate() {
            let mut rd = Reader::new(bytes);
            for _ in owned(r, x.size(), self.shards) {
                all.push(rd.f64s());
            }
        }
        all
    }
}
