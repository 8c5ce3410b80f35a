//! Handing work between threads with channels that spin briefly before they block.
//!
//! Waking a parked thread on a busy machine can take as long as a physics step, and walker's
//! hand-offs come every few hundred microseconds, so each receive polls for a few tens of
//! microseconds first and only then parks.

use std::sync::mpsc::{Receiver, TryRecvError};

/// How many times a receive polls before it parks the thread.
const SPIN_POLLS: usize = 20_000;

/// Receives from `rx`, spinning briefly before blocking. Panics if the sender is gone, which
/// only happens if the thread on the other side panicked (a bug, which its scope reports too).
pub fn receive<T>(rx: &Receiver<T>) -> T {
    receive_or_hang_up(rx).expect("worker thread stopped unexpectedly")
}

/// Like [`receive`], but `None` once the sender has hung up (its normal way to stop a worker).
pub fn receive_or_hang_up<T>(rx: &Receiver<T>) -> Option<T> {
    for _ in 0..SPIN_POLLS {
        match rx.try_recv() {
            Ok(v) => return Some(v),
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
            Err(TryRecvError::Disconnected) => return None,
        }
    }
    rx.recv().ok()
}
