//! `walker completions SHELL`: a completion script on stdout, from clap's own command tree.

use clap_complete::Shell;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// bash, zsh, fish, elvish or powershell. Install e.g. with
    /// `walker completions bash > ~/.local/share/bash-completion/completions/walker`.
    pub shell: Shell,
}

/// Prints the completion script for `a.shell` of the command line's definition `cmd`.
pub(crate) fn run(a: Args, mut cmd: clap::Command) -> anyhow::Result<()> {
    // Into a buffer first: clap_complete panics on a write error (a closed pipe).
    let mut out = Vec::new();
    clap_complete::generate(a.shell, &mut cmd, "walker", &mut out);
    std::io::Write::write_all(&mut std::io::stdout(), &out)?;
    Ok(())
}
