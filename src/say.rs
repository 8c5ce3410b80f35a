//! Printing that never panics.
//!
//! `println!` and `eprintln!` panic when their stream is closed, as it is once the reader of a
//! pipe exits (`walker train … 2>&1 | head -1`). For walker a panic there would end a run in
//! the middle of an update and lose it. What walker prints is a report on work that goes on, so
//! these macros drop the line when the stream is gone and let the work finish: the checkpoints
//! and metrics on disk are the run's real output.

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

/// `eprintln!` that drops the line when stderr is closed.
macro_rules! errln {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        let _ = ::std::writeln!(::std::io::stderr(), $($arg)*);
    }};
}
