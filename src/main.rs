use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = walker::cmd::parse();
    match walker::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if e.downcast_ref::<walker::error::Quiet>().is_none() {
                walker::error::print_error(format_args!("{e:#}"));
            }
            ExitCode::from(walker::cmd::exit_code(&e))
        }
    }
}
