//! A checkpoint kept in memory, ready to be written at once: what an MPI job writes when a
//! launcher's signal comes with a deadline (`mpirun` sends SIGKILL one second after SIGTERM,
//! `docs/mpi.md` §3), in the middle of an update that would take longer than that to end.
//!
//! The training loop keeps the bytes of the last completed update's checkpoint; the thread
//! that hears the signal writes them atomically and ends the process. One lock orders that
//! write against the loop's appends to its metrics, so that the process never ends in the
//! middle of a row.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// The checkpoint of the last completed update, if the run keeps one, behind the lock that
/// the run's appends to its metrics take.
#[derive(Default)]
pub(crate) struct Standby {
    slot: Mutex<Option<Kept>>,
}

/// A checkpoint file's bytes and where they go.
struct Kept {
    path: PathBuf,
    bytes: Vec<u8>,
}

/// Held while the training loop writes a file: the signal's write waits for it.
pub(crate) struct Hold<'a> {
    _slot: MutexGuard<'a, Option<Kept>>,
}

impl Standby {
    pub(crate) const fn new() -> Standby {
        Standby {
            slot: Mutex::new(None),
        }
    }

    /// The lock, even if a thread panicked while it held it (the slot stays whole: it is only
    /// ever replaced).
    fn lock(&self) -> MutexGuard<'_, Option<Kept>> {
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Keeps `bytes` as the checkpoint to write to `path`, replacing the one kept before.
    pub(crate) fn keep(&self, path: PathBuf, bytes: Vec<u8>) {
        *self.lock() = Some(Kept { path, bytes });
    }

    /// Forgets the kept checkpoint: a signal from now on only asks the loop to stop.
    pub(crate) fn clear(&self) {
        *self.lock() = None;
    }

    /// Held by the loop while it appends a metrics row, so that the process does not end in
    /// the middle of one. (Atomic writes need no lock: one cut short leaves a temporary file,
    /// which a resumed run removes.)
    pub(crate) fn hold(&self) -> Hold<'_> {
        Hold { _slot: self.lock() }
    }

    /// Writes the kept checkpoint atomically, once any write in progress has ended, and hands
    /// its path and the outcome to `then` while still holding the lock (so that no other write
    /// starts before `then` has ended the process). False, and `then` not called, when nothing
    /// is kept.
    pub(crate) fn write_then(&self, then: impl FnOnce(&Path, std::io::Result<()>)) -> bool {
        let slot = self.lock();
        let Some(kept) = slot.as_ref() else {
            return false;
        };
        let written = super::write_atomic(&kept.path, &kept.bytes);
        then(&kept.path, written);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nothing kept: nothing written. Kept twice: the second is written, whole and loadable,
    /// and a cleared standby writes nothing again.
    #[test]
    fn writes_the_last_kept_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("interrupted.safetensors");
        let s = Standby::new();
        assert!(!s.write_then(|_, _| panic!("nothing was kept")));
        for x in [1.0, 2.0] {
            let mut bag = super::super::TensorBag::new();
            bag.put_f64("x", &[1], &[x]);
            s.keep(path.clone(), bag.file_bytes());
        }
        let mut seen = None;
        assert!(s.write_then(|p, r| seen = Some((p.to_path_buf(), r.is_ok()))));
        assert_eq!(seen, Some((path.clone(), true)));
        let bag = super::super::TensorBag::load(&path).unwrap();
        assert_eq!(bag.f64s("x", &[1]).unwrap(), [2.0]);
        s.clear();
        assert!(!s.write_then(|_, _| panic!("cleared")));
    }
}
