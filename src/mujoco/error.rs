//! MuJoCo failures as Rust errors, and the process-wide handlers that make them so.
//!
//! MuJoCo's default error handler writes `MUJOCO_LOG.TXT`, waits for Enter and calls `exit(1)`;
//! its default warning handler prints to stdout and writes the same log. walker installs its own
//! handlers once, before any model exists: an error unwinds (with `resume_unwind`, so no panic
//! message is printed) back to the wrapper call that caught it, and a warning is counted and kept
//! in a thread-local for whoever asks. Nothing is printed and no log file is written.

use std::cell::RefCell;
use std::ffi::{c_char, CStr};
use std::panic::{self, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Once;

use super::sys;

/// A failure reported by MuJoCo or found by the wrapper.
#[derive(Debug, thiserror::Error)]
pub enum MujocoError {
    /// The model file could not be read or compiled.
    #[error("cannot load MuJoCo model {path}: {message}")]
    Load { path: PathBuf, message: String },
    /// MuJoCo raised an error inside a call; the simulation it ran on has been reset.
    #[error("MuJoCo error in {call}: {message}")]
    Engine { call: &'static str, message: String },
    /// A simulation state whose sizes are not the model's (a caller's mistake, caught before
    /// MuJoCo sees it: nothing was changed).
    #[error("simulation state does not fit the model: {0}")]
    StateShape(String),
    /// The library that was loaded is not the one walker was built against.
    #[error(
        "MuJoCo library version {library} does not match the headers walker was built with ({header}); \
         reinstall libmujoco-dev and rebuild walker"
    )]
    Version { library: i32, header: i32 },
    /// No library for a headless OpenGL context could be loaded.
    #[error("cannot render: {tried}; install the libraries with `apt-get install {packages}`")]
    GlMissing {
        tried: String,
        packages: &'static str,
    },
    /// The GL library loaded, but it would not make a headless context.
    #[error("cannot create a headless {backend} OpenGL context: {message}{hint}")]
    GlContext {
        backend: &'static str,
        message: String,
        hint: &'static str,
    },
}

/// What an error handler hands to the wrapper: it travels as an unwinding payload.
struct EnginePanic(String);

static INSTALL: Once = Once::new();
static WARNINGS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static LAST_WARNING: RefCell<Option<String>> = const { RefCell::new(None) };
}

fn message_from(msg: *const c_char) -> String {
    if msg.is_null() {
        return "(no message)".to_string();
    }
    // SAFETY: MuJoCo passes a NUL-terminated message that lives for the duration of the call.
    unsafe { CStr::from_ptr(msg) }
        .to_string_lossy()
        .trim()
        .to_string()
}

extern "C-unwind" fn on_error(msg: *const c_char) {
    // MuJoCo requires that the error handler never returns. Unwinding back through its C frames
    // to the `catch` below is allowed: the functions are imported with the "C-unwind" ABI and the
    // library is built with unwind tables (gcc's default on x86-64).
    panic::resume_unwind(Box::new(EnginePanic(message_from(msg))));
}

extern "C-unwind" fn on_warning(msg: *const c_char) {
    WARNINGS.fetch_add(1, Ordering::Relaxed);
    let text = message_from(msg);
    LAST_WARNING.with(|w| *w.borrow_mut() = Some(text));
}

/// Installs walker's error and warning handlers; idempotent and cheap after the first call.
pub(crate) fn install_handlers() {
    INSTALL.call_once(|| {
        // SAFETY: the handlers are process-global `static mut`s; `Once` makes this the only
        // write, and it happens before any model (and so any simulation thread) exists.
        unsafe {
            sys::mju_user_error = Some(on_error);
            sys::mju_user_warning = Some(on_warning);
        }
    });
}

/// Runs a MuJoCo call, turning an error raised inside it into `Err`. The caller must restore
/// any state the interrupted call may have left half-done (for mjData: `mj_resetData`).
pub(crate) fn catch<T>(call: &'static str, f: impl FnOnce() -> T) -> Result<T, MujocoError> {
    match panic::catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => Ok(v),
        Err(payload) => match payload.downcast::<EnginePanic>() {
            Ok(e) => Err(MujocoError::Engine { call, message: e.0 }),
            Err(other) => panic::resume_unwind(other),
        },
    }
}

/// How many MuJoCo warnings this process has seen.
pub fn warning_count() -> u64 {
    WARNINGS.load(Ordering::Relaxed)
}

/// The last MuJoCo warning raised on this thread, if any, clearing it.
pub fn take_last_warning() -> Option<String> {
    LAST_WARNING.with(|w| w.borrow_mut().take())
}
