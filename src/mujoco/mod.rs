//! The safe face of MuJoCo 2.2: the only module of walker that contains `unsafe`.
//!
//! [`Model`] is a compiled model, shared read-only between threads; [`Data`] is one simulation
//! of it, which cannot outlive it. [`GlContext`] and [`Renderer`] draw a simulation headless
//! with MuJoCo's own OpenGL renderer. MuJoCo errors come back as [`MujocoError`] rather than
//! MuJoCo's default `exit()`, and warnings are counted, never printed.
#![allow(unsafe_code)]
#![deny(clippy::undocumented_unsafe_blocks)]

mod data;
mod error;
mod gl;
mod model;
mod render;
mod sys;

pub use data::{Contact, Data, Instability, SimState};
pub use error::{take_last_warning, warning_count, MujocoError};
pub use gl::{GlBackend, GlContext, GL_PACKAGES};
pub use model::{JointKind, Model};
pub use render::{Quality, Rect, Renderer, View};

/// The MuJoCo version of the headers walker was compiled against (222 for 2.2.2).
pub const HEADER_VERSION: i32 = sys::mjVERSION_HEADER as i32;

/// The version of the MuJoCo library loaded at run time.
pub fn library_version() -> i32 {
    // SAFETY: mj_version takes no arguments and only returns a constant.
    unsafe { sys::mj_version() }
}

/// Refuses to go on if the loaded library is not the one the headers describe: struct layouts
/// differ between MuJoCo versions, so a mismatch would corrupt memory.
pub fn check_version() -> Result<(), MujocoError> {
    let library = library_version();
    if library == HEADER_VERSION {
        Ok(())
    } else {
        Err(MujocoError::Version {
            library,
            header: HEADER_VERSION,
        })
    }
}
