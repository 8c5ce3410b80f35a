//! Printing that never panics.
//!
//! `println!` and `eprintln!` panic when their stream is closed, as it is once the reader of a
//! pipe exits (`walker train … 2>&1 | head -1`). For walker a panic there would end a run in
//! the middle of an update and lose it. What walker prints is a report on work that goes on, so
//! these macros drop the line when the stream is gone and let the work finish: the checkpoints
//! and metrics on disk are the run's real output.
//!
//! A line on stderr is written whole, in one write ([`print_line`]): under `mpirun` every
//! rank's stderr shares one pipe, and `eprintln!` writes its pieces one by one, so another
//! rank's output could land in the middle of a line.

/// `println!` that drops the line when stdout is closed.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        let _ = ::std::writeln!(::std::io::stdout(), $($arg)*);
    }};
}

/// `print!` that drops the text when stdout is closed.
macro_rules! out {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        let _ = ::std::write!(::std::io::stdout(), $($arg)*);
    }};
}

/// `eprintln!` that drops the line when stderr is closed, and writes it whole
/// ([`print_line`]).
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::say::print_line(::std::format_args!($($arg)*))
    };
}

/// Prints `error: {message}` on stderr, whole ([`print_line`]).
pub fn print_error(message: impl std::fmt::Display) {
    print_line(format_args!("error: {message}"));
}

/// Prints one line on stderr in one write, and nothing if stderr itself is gone.
pub fn print_line(line: impl std::fmt::Display) {
    use std::io::Write;
    let line = format!("{line}\n");
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}
