//! Sums that come out the same, bit for bit, however many processes share them.
//!
//! A sum over a batch is cut into a fixed number of parts (`[run] shards`) and added along a
//! fixed tree ([`tree`]); a [`Split`] says which parts this process computes and trades the
//! rest through an [`Exchange`]. One process ([`Alone`]) computes every part itself and trades
//! nothing; the ranks of an MPI job (`crate::team::Team`) compute their own parts and trade
//! them. Either way the result is the same bits. This module knows nothing of MPI: a learner
//! is handed an `&dyn Exchange`, never the team. See `docs/mpi.md` §2.

mod split;
mod tree;

pub(crate) use split::Split;
pub(crate) use tree::parts;

/// What a sum needs of the processes it is shared among: who this one is, and two
/// all-gathers. Every process must call each gather at the same point, in the same order.
pub(crate) trait Exchange {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;
    /// How many processes share the sums.
    fn size(&self) -> usize;
    /// Every rank's `mine`, in rank order.
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>>;
    /// Every rank's `mine` concatenated in rank order, rank `r` sending `counts[r]` numbers.
    fn all_gather_f64s(&self, mine: &[f64], counts: &[usize]) -> Vec<f64>;
    /// Hears of `seconds` spent trading the parts of a shared sum (waiting for the slowest
    /// rank included), for the metrics' communication column.
    fn spent_on_sums(&self, _seconds: f64) {}
}

/// One process: rank 0 of 1, whose gathers hand back its own.
pub(crate) struct Alone;

impl Exchange for Alone {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        vec![mine.to_vec()]
    }
    fn all_gather_f64s(&self, mine: &[f64], counts: &[usize]) -> Vec<f64> {
        debug_assert_eq!(counts, [mine.len()]);
        mine.to_vec()
    }
}

/// An [`Exchange`] that counts the seconds its sums spend trading, for one step's report.
pub(crate) struct Timed<'a> {
    ranks: &'a dyn Exchange,
    seconds: std::cell::Cell<f64>,
}

impl<'a> Timed<'a> {
    pub(crate) fn new(ranks: &'a dyn Exchange) -> Timed<'a> {
        Timed {
            ranks,
            seconds: Default::default(),
        }
    }

    /// The seconds spent trading the parts of shared sums so far.
    pub(crate) fn seconds(&self) -> f64 {
        self.seconds.get()
    }
}

impl Exchange for Timed<'_> {
    fn rank(&self) -> usize {
        self.ranks.rank()
    }
    fn size(&self) -> usize {
        self.ranks.size()
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.ranks.all_gather(mine)
    }
    fn all_gather_f64s(&self, mine: &[f64], counts: &[usize]) -> Vec<f64> {
        self.ranks.all_gather_f64s(mine, counts)
    }
    fn spent_on_sums(&self, seconds: f64) {
        self.seconds.set(self.seconds.get() + seconds);
        self.ranks.spent_on_sums(seconds);
    }
}
