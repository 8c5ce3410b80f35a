//! Integration tests: run the real `walker` binary in a temporary directory.

mod cli_errors;
mod cli_nac;
mod cli_render;
mod cli_train;
mod compat;
mod learning;
mod support;
