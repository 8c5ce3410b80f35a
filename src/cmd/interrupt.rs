//! Ctrl-C and SIGTERM (SIGHUP too): a flag that the training loop polls between updates, so
//! that it checkpoints and stops instead of dying mid-write; and, for a run that keeps its
//! last completed update ready ([`standby`]), that checkpoint written at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::checkpoint::Standby;

/// The checkpoint an MPI job's writing rank keeps of its last completed update. A launcher
/// gives a signalled job a deadline (`mpirun` sends SIGKILL a second after its SIGTERM,
/// `docs/mpi.md` §3) that a long update would miss, so the handler writes this one instead of
/// waiting for the loop, and ends the process with 130.
pub(super) fn standby() -> &'static Standby {
    static STANDBY: Standby = Standby::new();
    &STANDBY
}

/// The checkpoints the ranks of `--seeds` under MPI keep, one for each seed a rank is
/// training: every rank writes its own. When one rank exits, `mpirun` kills the others at
/// once, maybe before they have written theirs (measured under load: a rank killed 80 ms
/// after its SIGTERM). So a rank that has written waits [`SEEDS_GRACE`] before it exits,
/// holding the lock (no metrics row is begun), and `mpirun`'s SIGKILL, a second after its
/// SIGTERM, normally ends it first.
pub(super) fn seeds_standby() -> &'static Standby {
    static SEEDS: Standby = Standby::new();
    &SEEDS
}

/// How long a rank of a group waits, its seeds' checkpoints written, before it exits itself.
const SEEDS_GRACE: std::time::Duration = std::time::Duration::from_secs(3);

/// Set by Ctrl-C; the training loop checkpoints and stops when it sees it.
pub(super) fn flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        // If a handler cannot be installed, Ctrl-C just kills the process as usual; periodic
        // checkpoints still bound the loss.
        let _ = ctrlc::set_handler(move || {
            f.store(true, Ordering::SeqCst);
            standby().write_then(|w| write_now(w, std::time::Duration::ZERO));
            seeds_standby().write_then(|w| write_now(w, SEEDS_GRACE));
        });
        flag
    })
    .clone()
}

/// Ends the process `linger` after every standby checkpoint is on disk (the caller holds the
/// standby's lock throughout); if one could not be written, says so and leaves the stop to
/// the loops (the flag is set).
fn write_now(written: &[(&std::path::Path, std::io::Result<()>)], linger: std::time::Duration) {
    use std::io::Write;
    let mut text = String::new();
    for (path, result) in written {
        if let Err(e) = result {
            text += &format!(
                "error: cannot write checkpoint {}: {e}; stopping after the update in progress\n",
                path.display()
            );
        }
    }
    let ok = text.is_empty();
    if ok {
        let paths: Vec<String> = written
            .iter()
            .map(|(p, _)| p.display().to_string())
            .collect();
        let how = match &paths[..] {
            [one] => format!("continue with `walker train --resume {one}`"),
            _ => "run the same command again to resume them".to_string(),
        };
        text = format!(
            "stopped by a signal: {}\n",
            crate::error::Interrupted(format!(
                "checkpoint written to {} (the last completed update); {how}",
                paths.join(", ")
            ))
        );
    }
    // One write, so that the line is not torn among other ranks' output (`print_error`).
    let _ = std::io::stderr().lock().write_all(text.as_bytes());
    if ok {
        std::thread::sleep(linger);
        std::process::exit(130);
    }
}

/// SIGUSR1 and SIGUSR2 stop a run after the update in progress, as Ctrl-C does for one
/// process, with no deadline. `mpirun` forwards both to every rank and lets the job end on
/// its own (SIGTERM and SIGINT it answers by ending the job itself, and then exits 1 whatever
/// the ranks did), so this is the signal that ends an MPI job with exit 130; a batch system
/// sends it ahead of a time limit (`sbatch --signal`, `docs/mpi.md` §3).
///
/// Call it before any thread starts: the two signals are blocked in this thread, so in every
/// thread started later (MPI's among them), and one thread takes them with `sigwait`.
pub(super) fn watch_user_signals() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(watch);
}

fn watch() {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGUSR1);
    set.add(Signal::SIGUSR2);
    // If they cannot be blocked, the signals keep their default action (the process ends) and
    // periodic checkpoints bound the loss.
    if set.thread_block().is_err() {
        return;
    }
    let stop = flag();
    std::thread::spawn(move || {
        while set.wait().is_ok() {
            stop.store(true, Ordering::SeqCst);
        }
    });
}
