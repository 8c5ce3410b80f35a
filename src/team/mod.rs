//! The processes of one training job: one process alone, or the K ranks `mpirun -np K` starts
//! (with the `mpi` feature). See `docs/mpi.md`.
//!
//! The decomposition is chosen so that K never changes a bit. Each rank steps a fixed,
//! contiguous share of the run's envs (`crate::env::Share`); env `i` keeps its random streams
//! `(seed, i)` wherever it lives, and the policy's forward pass gives each env the same bits in
//! any batch (see `nn::kernel`). After collecting, the ranks all-gather what they collected —
//! a rollout's rows, or a policy search's episode scores — and lay it out exactly as one
//! process would have collected it.
//!
//! Then the update. Every sum in it is cut into `[run] shards` fixed parts and added along a
//! fixed tree (`crate::sum`). With one part (the default) every rank computes the whole update on
//! the same data; with more, the ranks share the parts and trade them, one exchange per sum
//! (PPO: per minibatch step). Either way every rank ends with the same parameters, equal to
//! one process's with the same `shards`. A checksum of the parameters, exchanged after every
//! update, proves it.
//!
//! Why both: walker's updates take hundreds of small minibatch steps (PPO: 320 per update).
//! Trading each step's gradient costs 320 latency-bound exchanges of every parameter per
//! update, where the rollout they are computed from is one exchange of about a megabyte; on
//! one machine or a few the whole update on every rank is cheaper, for larger networks and
//! minibatches sharing it pays. `docs/mpi.md` gives the measured costs and where the trade
//! turns.
//!
//! Every exchange is a collective that every rank reaches in the same order, because every
//! decision that leads to one (stop, save, the next update) is made from replicated numbers.
//! A rank that fails inside the loop ends the whole job ([`Team::abort`]); bad input is
//! agreed on before the first collective of the loop ([`Team::agree`]).

mod link;

use crate::error::{Quiet, Unanimous};
use crate::sum::Exchange;
use crate::wire::{Reader, Writer};
use link::Link;

/// This process's place in its job.
pub(crate) struct Team {
    rank: usize,
    size: usize,
    host: String,
    link: Link,
    /// The exit code a refused input ends the job with ([`Team::agree`]): the command layer's
    /// classification of its errors.
    exit_code: fn(&anyhow::Error) -> u8,
}

impl Team {
    /// One process, no MPI.
    pub(crate) fn solo() -> Team {
        let link = Link::Solo;
        let (rank, size, host) = link.place();
        Team {
            rank,
            size,
            host,
            link,
            exit_code: |_| 1,
        }
    }

    /// This process's team: its MPI job when `mpirun` (or `srun`) started it, else alone.
    /// Without the `mpi` feature a process started as one of several ranks is refused, since
    /// each would otherwise train the whole run on its own into the same directory.
    /// A refused input ends the job with the code `exit_code` gives its error.
    pub(crate) fn join(exit_code: fn(&anyhow::Error) -> u8) -> anyhow::Result<Team> {
        let Some(launched) = link::launched_size() else {
            return Ok(Team::solo());
        };
        if launched <= 1 && !cfg!(feature = "mpi") {
            return Ok(Team::solo());
        }
        let link = Link::connect(launched)?;
        let (rank, size, host) = link.place();
        Ok(Team {
            rank,
            size,
            host,
            link,
            exit_code,
        })
    }

    pub(crate) fn rank(&self) -> usize {
        self.rank
    }
    pub(crate) fn size(&self) -> usize {
        self.size
    }
    /// Rank 0 writes the run directory and talks to the user.
    pub(crate) fn is_root(&self) -> bool {
        self.rank == 0
    }
    /// The cores this rank may use: the host's, shared among the job's ranks on it (Open MPI
    /// says how many in `OMPI_COMM_WORLD_LOCAL_SIZE`). At least one.
    pub(crate) fn cores_here(&self) -> usize {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let local = std::env::var("OMPI_COMM_WORLD_LOCAL_SIZE")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|_| self.size > 1)
            .unwrap_or(1)
            .max(1);
        (cores / local).max(1)
    }

    /// The host this rank runs on.
    pub(crate) fn host(&self) -> &str {
        &self.host
    }
    /// `rank 1 on node7`, for messages.
    pub(crate) fn who(&self) -> String {
        format!("rank {} on {}", self.rank, self.host)
    }

    /// MPI's all-reduce (sum), for timing only: its order of additions is the
    /// implementation's, so no result of training may depend on it ([`tree`] sums instead).
    pub(crate) fn all_reduce_sum(&self, mine: &[f64]) -> Vec<f64> {
        self.link.all_reduce_sum(mine)
    }

    /// Every rank's `mine`, in rank order (a copy of `mine` alone for one process).
    pub(crate) fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.link.all_gather(mine)
    }

    /// Waits, without spinning, until every rank gets here (ranks with unequal work).
    pub(crate) fn wait_for_all(&self) {
        self.link.wait_for_all()
    }

    /// Ends every rank of the job at once with `code`, after this rank has said why. One
    /// process just exits.
    pub(crate) fn abort(&self, code: u8) -> ! {
        self.link.abort(code)
    }

    /// The job's first exchange: each rank's verdict on its input (config, model, checkpoint)
    /// and a fingerprint of it. All ranks go on only if all accepted the same input. Otherwise
    /// the lowest failing rank reports its error — as one process would have when every rank
    /// failed alike, prefixed with the rank and host when only some did — and the rest end
    /// quietly with its exit code.
    pub(crate) fn agree<T>(
        &self,
        mine: anyhow::Result<T>,
        fingerprint: impl Fn(&T) -> u64,
    ) -> anyhow::Result<T> {
        if self.size == 1 {
            return mine;
        }
        let verdict = Verdict {
            accepted: mine.is_ok(),
            fingerprint: mine.as_ref().map_or(0, &fingerprint),
            exit_code: mine.as_ref().err().map_or(0, self.exit_code),
            host: self.host.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let all: Vec<Verdict> = self
            .all_gather(&verdict.encode())
            .iter()
            .map(|b| Verdict::decode(b))
            .collect();
        if let Some(r) = (1..self.size).find(|&r| all[r].version != all[0].version) {
            // Different versions may lay out their messages otherwise: stop before the loop.
            let said = self.is_root().then(|| {
                anyhow::Error::from(crate::error::UsageError(format!(
                    "rank {r} on {} runs walker {}, rank 0 runs {}: start every rank with the \
                     same walker build",
                    all[r].host, all[r].version, all[0].version
                )))
            });
            return Err(self.refuse(said, 2));
        }
        let failed: Vec<usize> = (0..self.size).filter(|&r| !all[r].accepted).collect();
        if let Some(&first) = failed.first() {
            let said = match mine {
                Err(e) if self.rank == first && failed.len() == self.size => Some(e),
                Err(e) if self.rank == first => Some(e.context(self.who())),
                _ => None,
            };
            return Err(self.refuse(said, all[first].exit_code));
        }
        if let Some(r) = (1..self.size).find(|&r| all[r].fingerprint != all[0].fingerprint) {
            let said = self.is_root().then(|| {
                anyhow::Error::from(crate::error::UsageError(format!(
                    "rank {r} on {} was given another config, model or checkpoint than rank 0 \
                     on {}: every rank must read the same files (put them on a shared \
                     directory, or copy them to the same path on every host)",
                    all[r].host, self.host
                )))
            });
            return Err(self.refuse(said, 2));
        }
        mine
    }

    /// How every rank leaves a refused start: the one rank that has `said` something prints
    /// it, and only then may any rank exit (with `code`). Otherwise a silent rank could exit
    /// first, and mpirun, ending the job, could kill the reporting rank before its line.
    fn refuse(&self, said: Option<anyhow::Error>, code: u8) -> anyhow::Error {
        if let Some(e) = said {
            crate::say::print_error(format_args!("{e:#}"));
        }
        self.wait_for_all();
        Quiet(code).into()
    }

    /// The exchange after every update: whether any rank was asked to stop (Ctrl-C reaches
    /// ranks at different moments; all stop at the same update), and the parameters'
    /// checksum, which must be rank 0's on every rank. One process has no one to agree with:
    /// it neither hashes `params` nor copies anything, since this runs every update.
    pub(crate) fn after_update(
        &self,
        stop: bool,
        params: &[f64],
        update: u64,
    ) -> Result<bool, Unanimous> {
        if self.size == 1 {
            return Ok(stop);
        }
        let mut w = Writer::default();
        w.u64(u64::from(stop)).u64(checksum(params));
        let all: Vec<AfterUpdate> = self
            .all_gather(&w.bytes)
            .iter()
            .map(|b| {
                let mut r = Reader::new(b);
                AfterUpdate {
                    stop: r.u64() == 1,
                    checksum: r.u64(),
                }
            })
            .collect();
        if let Some(r) = (1..self.size).find(|&r| all[r].checksum != all[0].checksum) {
            return Err(Unanimous(format!(
                "after update {update} the parameters on rank {r} differ from rank 0's \
                 (checksums {:016x} and {:016x}): the ranks no longer compute alike (different \
                 CPU kinds — FMA or not — or different walker builds); run every rank on the \
                 same kind of machine with the same binary",
                all[r].checksum, all[0].checksum
            )));
        }
        Ok(all.iter().any(|a| a.stop))
    }
}

/// What each rank says of its input in [`Team::agree`].
struct Verdict {
    accepted: bool,
    /// The input's fingerprint (0 when refused).
    fingerprint: u64,
    /// The exit code of the refusal (0 when accepted).
    exit_code: u8,
    host: String,
    version: String,
}

impl Verdict {
    fn encode(&self) -> Vec<u8> {
        let mut w = Writer::default();
        w.u64(u64::from(self.accepted))
            .u64(self.fingerprint)
            .u64(self.exit_code.into())
            .text(&self.host)
            .text(&self.version);
        w.bytes
    }

    fn decode(bytes: &[u8]) -> Verdict {
        let mut r = Reader::new(bytes);
        Verdict {
            accepted: r.u64() == 1,
            fingerprint: r.u64(),
            exit_code: r.u64() as u8,
            host: r.text(),
            version: r.text(),
        }
    }
}

/// What each rank says after every update in [`Team::after_update`].
struct AfterUpdate {
    /// This rank was asked to stop (Ctrl-C).
    stop: bool,
    /// Its parameters' checksum.
    checksum: u64,
}

/// The sums of an update, shared among the ranks ([`crate::sum`]).
impl Exchange for Team {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.link.all_gather(mine)
    }
    fn all_gather_f64s(&self, mine: &[f64], counts: &[usize]) -> Vec<f64> {
        self.link.all_gather_f64s(mine, counts)
    }
}

/// FNV-1a over bytes: the fingerprint of inputs and parameters. Not cryptographic: it catches
/// accidents (a different file on one host, a rank that drifted), not adversaries.
pub(crate) fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The checksum of a parameter vector, over its bits.
fn checksum(params: &[f64]) -> u64 {
    fnv1a(params.iter().flat_map(|x| x.to_bits().to_le_bytes()))
}
