//! How each seed of a group trained over MPI ranks ended, told to rank 0, which reports the
//! group (`walker train --seeds` under `mpirun`).

use crate::sum::Exchange;
use crate::wire::{Reader, Writer};

/// How one seed ended, on the rank that trained it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SeedOutcome {
    pub(crate) seed: u64,
    pub(crate) rank: usize,
    pub(crate) end: SeedEnd,
}

#[derive(Clone, Debug, PartialEq)]
pub(crate) enum SeedEnd {
    /// Trained to the end; the line says how.
    Done(String),
    /// Stopped by Ctrl-C after writing its checkpoint.
    Stopped,
    /// Failed with this exit code and message.
    Failed { exit_code: u8, message: String },
}

/// Every rank's outcomes (`mine` are this rank's), in seed order. One collective.
pub(crate) fn gather(ranks: &dyn Exchange, mine: &[SeedOutcome]) -> Vec<SeedOutcome> {
    let mut w = Writer::default();
    w.u64(mine.len() as u64);
    for o in mine {
        w.u64(o.seed);
        match &o.end {
            SeedEnd::Done(line) => w.u64(0).u64(0).text(line),
            SeedEnd::Stopped => w.u64(1).u64(0).text(""),
            SeedEnd::Failed { exit_code, message } => {
                w.u64(2).u64((*exit_code).into()).text(message)
            }
        };
    }
    let mut all = Vec::new();
    for (rank, bytes) in ranks.all_gather(&w.bytes).iter().enumerate() {
        let mut r = Reader::new(bytes);
        for _ in 0..r.usize() {
            let seed = r.u64();
            let (kind, code, text) = (r.u64(), r.u64() as u8, r.text());
            let end = match kind {
                0 => SeedEnd::Done(text),
                1 => SeedEnd::Stopped,
                _ => SeedEnd::Failed {
                    exit_code: code,
                    message: text,
                },
            };
            all.push(SeedOutcome { seed, rank, end });
        }
    }
    all.sort_by_key(|o| o.seed);
    all
}

/// How the group ends: its last failure if any seed failed, else a stop if any seed stopped,
/// else `None` (every seed done).
pub(crate) fn worst(all: &[SeedOutcome]) -> Option<&SeedEnd> {
    let failed = all
        .iter()
        .rev()
        .find(|o| matches!(o.end, SeedEnd::Failed { .. }));
    failed
        .or_else(|| all.iter().find(|o| o.end == SeedEnd::Stopped))
        .map(|o| &o.end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sum::Alone;

    fn outcome(seed: u64, end: SeedEnd) -> SeedOutcome {
        SeedOutcome { seed, rank: 0, end }
    }

    /// The outcomes survive the trip in seed order; a failure outranks a stop, and of two
    /// failures the later seed's is the group's.
    #[test]
    fn outcomes_gather_in_seed_order_and_the_worst_is_a_failure() {
        let fail = |code: u8| SeedEnd::Failed {
            exit_code: code,
            message: format!("code {code}"),
        };
        let mine = vec![
            outcome(3, SeedEnd::Stopped),
            outcome(1, SeedEnd::Done("done, recent return 12.5".into())),
            outcome(4, fail(1)),
            outcome(2, fail(2)),
        ];
        let all = gather(&Alone, &mine);
        let seeds: Vec<u64> = all.iter().map(|o| o.seed).collect();
        assert_eq!(seeds, [1, 2, 3, 4]);
        assert_eq!(all[0].end, SeedEnd::Done("done, recent return 12.5".into()));
        assert_eq!(worst(&all), Some(&fail(1)));
        assert_eq!(worst(&all[..1]), None);
        assert_eq!(
            worst(
                &all[..1]
                    .iter()
                    .chain(&all[2..3])
                    .cloned()
                    .collect::<Vec<_>>()
            ),
            Some(&SeedEnd::Stopped)
        );
    }
}
