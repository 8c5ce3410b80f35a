//! `walker completions SHELL`: a completion script on stdout, from clap's own command tree.

use clap::CommandFactory;
use clap_complete::Shell;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// bash, zsh, fish, elvish or powershell. Install e.g. with
    /// `walker completions bash > ~/.local/share/bash-completion/completions/walker`.
    pub shell: Shell,
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    let mut cmd = super::Cli::command();
    // Into a buffer first: clap_complete panics on a write error (a closed pipe).
    let mut out = Vec::new();
    clap_complete::generate(a.shell, &mut cmd, "walker", &mut out);
    std::io::Write::write_all(&mut std::io::stdout(), &out)?;
    Ok(())
}
