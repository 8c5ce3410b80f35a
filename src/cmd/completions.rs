//! `walker completions SHELL`: a completion script on stdout, from clap's own command tree, with
//! the built-in config names offered for `train --config` beside files (issue 27 #17) in bash,
//! zsh and fish.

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
    let script = String::from_utf8(out).expect("completion scripts are text");
    let script = with_builtin_configs(a.shell, &script);
    std::io::Write::write_all(&mut std::io::stdout(), script.as_bytes())?;
    Ok(())
}

/// The script with `--config` completing the built-in config names as well as files. clap's
/// static scripts complete one kind of value per option, so the file completion clap wrote for
/// `--config` is widened here, in each shell's own words.
fn with_builtin_configs(shell: Shell, script: &str) -> String {
    let names: Vec<&str> = crate::builtin_configs::BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect();
    let words = names.join(" ");
    match shell {
        Shell::Bash => {
            let mut out = String::new();
            let mut config_case = false;
            for line in script.lines() {
                let t = line.trim();
                if config_case && t == "COMPREPLY=($(compgen -f \"${cur}\"))" {
                    out.push_str(&line.replace(
                        "COMPREPLY=($(compgen -f \"${cur}\"))",
                        &format!(
                            "COMPREPLY=($(compgen -f \"${{cur}}\") $(compgen -W \"{words}\" -- \"${{cur}}\"))"
                        ),
                    ));
                } else {
                    out.push_str(line);
                }
                out.push('\n');
                config_case = t == "--config)" || t == "-c)";
            }
            out
        }
        Shell::Zsh => script.replace(
            ":CONFIG:_files'",
            &format!(":CONFIG:_alternative 'files\\:config file\\:_files' 'builtin\\:built-in config\\:({words})''"),
        ),
        Shell::Fish => {
            let mut out = String::new();
            for line in script.lines() {
                out.push_str(line);
                out.push('\n');
                if line.contains("__fish_walker_using_subcommand train\" -s c -l config") {
                    out.push_str(&format!(
                        "complete -c walker -n \"__fish_walker_using_subcommand train\" -s c -l config -r -a \"{words}\" -d 'built-in config'\n"
                    ));
                }
            }
            out
        }
        _ => script.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn script(shell: Shell) -> String {
        let mut out = Vec::new();
        clap_complete::generate(shell, &mut super::super::Cli::command(), "walker", &mut out);
        with_builtin_configs(shell, &String::from_utf8(out).unwrap())
    }

    /// Issue 27 #17: `--config` completed files only, not the built-in names.
    #[test]
    fn issue_27_17_config_completes_builtin_names() {
        // Every command that takes `--config` (train, sweep) offers the names, for it and -c.
        let commands = super::super::Cli::command()
            .get_subcommands()
            .filter(|c| c.get_arguments().any(|a| a.get_id() == "config"))
            .count();
        assert!(commands >= 2, "train and sweep take --config");
        let bash = script(Shell::Bash);
        assert_eq!(
            bash.matches("compgen -W \"ppo nac nac-linear ppo-shared ars fd-gait\"")
                .count(),
            2 * commands,
            "--config and -c"
        );
        let zsh = script(Shell::Zsh);
        assert_eq!(
            zsh.matches("built-in config\\:(ppo nac").count(),
            2 * commands
        );
        let fish = script(Shell::Fish);
        assert!(fish.contains("-l config -r -a \"ppo nac"), "{fish}");
    }
}
