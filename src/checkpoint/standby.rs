//! A checkpoint kept in memory, ready to be written at once: what an MPI job writes when a
//! launcher's signal comes with a deadline (`mpirun` sends SIGKILL one second after SIGTERM,
//! `docs/mpi.md` §3), in the middle of an update that would take longer than that to end.
//!
//! The training loop keeps the bytes of the last completed update's checkpoint; the thread
//! that hears the signal writes them atomically and ends the process. A process that trains
//! several runs at once (the seeds of `--seeds --jobs N` under MPI) keeps one for each, by
//! path. One lock orders those writes against the loops' appends to their metrics, so that the
//! process never ends in the middle of a row.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// The checkpoint of each run's last completed update, for the runs that keep one, behind the
/// lock that the runs' appends to their metrics take.
#[derive(Default)]
pub(crate) struct Standby {
    slot: Mutex<Vec<Kept>>,
}

/// A checkpoint file's bytes and where they go.
struct Kept {
    path: PathBuf,
    bytes: Vec<u8>,
}

/// Held while the training loop writes a file: the signal's write waits for it.
pub(crate) struct Hold<'a> {
    _slot: MutexGuard<'a, Vec<Kept>>,
}

impl Standby {
    pub(crate) const fn new() -> Standby {
        Standby {
            slot: Mutex::new(Vec::new()),
        }
    }

    /// The lock, even if a thread panicked while it held it (the slots stay whole: each is
    /// only ever replaced or removed).
    fn lock(&self) -> MutexGuard<'_, Vec<Kept>> {
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Keeps `bytes` as the checkpoint to write to `path`, replacing the one kept for `path`
    /// before.
    pub(crate) fn keep(&self, path: PathBuf, bytes: Vec<u8>) {
        let mut slot = self.lock();
        slot.retain(|k| k.path != path);
        slot.push(Kept { path, bytes });
    }

    /// Forgets the checkpoint kept for `path`: a signal from now on only asks that run to
    /// stop.
    pub(crate) fn clear(&self, path: &Path) {
        self.lock().retain(|k| k.path != path);
    }

    /// Held by the loop while it appends a metrics row, so that the process does not end in
    /// the middle of one. (Atomic writes need no lock: one cut short leaves a temporary file,
    /// which a resumed run removes.)
    pub(crate) fn hold(&self) -> Hold<'_> {
        Hold { _slot: self.lock() }
    }

    /// Writes every kept checkpoint atomically, once any write in progress has ended, and
    /// hands their paths and outcomes to `then` while still holding the lock (so that no other
    /// write starts before `then` has ended the process). False, and `then` not called, when
    /// nothing is kept.
    pub(crate) fn write_then(&self, then: impl FnOnce(&[(&Path, std::io::Result<()>)])) -> bool {
        let slot = self.lock();
        if slot.is_empty() {
            return false;
        }
        let written: Vec<_> = slot
            .iter()
            .map(|k| (k.path.as_path(), super::write_atomic(&k.path, &k.bytes)))
            .collect();
        then(&written);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bag(x: f64) -> Vec<u8> {
        let mut bag = super::super::TensorBag::new();
        bag.put_f64("x", &[1], &[x]);
        bag.file_bytes()
    }

    fn x_of(path: &Path) -> Vec<f64> {
        super::super::TensorBag::load(path)
            .unwrap()
            .f64s("x", &[1])
            .unwrap()
    }

    /// Nothing kept: nothing written. Kept twice for one path: the second is written, whole
    /// and loadable. Two runs keep one each and both are written; a run cleared writes nothing
    /// again, the other still does.
    #[test]
    fn writes_the_last_kept_checkpoint_of_each_run() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (
            dir.path().join("a.safetensors"),
            dir.path().join("b.safetensors"),
        );
        let s = Standby::new();
        assert!(!s.write_then(|_| panic!("nothing was kept")));
        for x in [1.0, 2.0] {
            s.keep(a.clone(), bag(x));
        }
        let mut seen = Vec::new();
        assert!(s.write_then(|w| seen = w
            .iter()
            .map(|(p, r)| (p.to_path_buf(), r.is_ok()))
            .collect()));
        assert_eq!(seen, [(a.clone(), true)]);
        assert_eq!(x_of(&a), [2.0]);
        s.keep(b.clone(), bag(3.0));
        s.keep(a.clone(), bag(4.0));
        let mut seen = Vec::new();
        assert!(s.write_then(|w| seen = w.iter().map(|(p, _)| p.to_path_buf()).collect()));
        assert_eq!(seen, [b.clone(), a.clone()]);
        assert_eq!((x_of(&a), x_of(&b)), (vec![4.0], vec![3.0]));
        s.clear(&a);
        let mut seen = Vec::new();
        assert!(s.write_then(|w| seen = w.iter().map(|(p, _)| p.to_path_buf()).collect()));
        assert_eq!(seen, std::slice::from_ref(&b));
        s.clear(&b);
        assert!(!s.write_then(|_| panic!("cleared")));
    }
}
