//! `walker man [COMMAND]`: a man page (roff) on stdout from clap's own command tree: walker(1),
//! or walker-COMMAND(1) for one command, as git splits its pages. For example
//! `walker man > ~/.local/share/man/man1/walker.1`.

use crate::error::UsageError;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The command whose page to print (default: walker's own page, which lists them).
    pub command: Option<String>,
}

/// Prints the page of `a.command`, or walker's own, from the command line's definition `cli`.
pub(crate) fn run(a: Args, cli: clap::Command) -> anyhow::Result<()> {
    let version: &'static str = Box::leak(cli.get_version().unwrap_or_default().into());
    let cmd = match &a.command {
        None => cli,
        Some(name) => {
            let sub = cli.find_subcommand(name).cloned().ok_or_else(|| {
                let names: Vec<&str> = cli.get_subcommands().map(|s| s.get_name()).collect();
                UsageError(format!(
                    "no command `{name}`; walker's commands are {}",
                    names.join(", ")
                ))
            })?;
            // clap names are `&'static str`; this process prints one page and exits.
            let page: &'static str = Box::leak(format!("walker-{name}").into_boxed_str());
            sub.name(page).version(version)
        }
    };
    let mut out = Vec::new();
    clap_mangen::Man::new(cmd).render(&mut out)?;
    std::io::Write::write_all(&mut std::io::stdout(), &out)?;
    Ok(())
}
