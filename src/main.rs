use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = walker::cmd::Cli::parse();
    match walker::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(walker::error::exit_code(&e))
        }
    }
}
