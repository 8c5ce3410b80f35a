use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = walker::cmd::parse();
    match walker::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(walker::error::Interrupted(what)) = e.downcast_ref() {
                // A stop the user asked for is no error (issue 27 #18).
                walker::say::print_line(format_args!("stopped by Ctrl-C: {what}"));
            } else if e.downcast_ref::<walker::error::Quiet>().is_none() {
                walker::say::print_error(format_args!("{e:#}"));
            }
            ExitCode::from(walker::cmd::exit_code(&e))
        }
    }
}
