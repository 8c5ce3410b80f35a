//! `walker config list|show NAME`: the built-in configs, and reading `--config` (a file, else a
//! built-in config of that name).

use std::io::Read;
use std::path::Path;

use crate::builtin_configs::{self, BUILTIN};
use crate::error::UsageError;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(Debug, clap::Subcommand)]
pub enum Action {
    /// List the built-in configs (each usable as `walker train --config NAME`).
    List,
    /// Print a built-in config, e.g. `walker config show ppo > my.toml` to start your own.
    Show {
        /// ppo, nac, nac-linear, ppo-shared, ars or fd-gait (with or without .toml).
        name: String,
    },
}

pub(crate) fn run(a: Args) -> anyhow::Result<()> {
    match a.action {
        Action::List => {
            for (name, text) in BUILTIN {
                // Each config's first comment line says what it is.
                let about = text
                    .lines()
                    .find_map(|l| l.strip_prefix('#'))
                    .unwrap_or("")
                    .trim()
                    .trim_start_matches("walker: ");
                println!("{name:<12} {about}");
            }
        }
        Action::Show { name } => {
            let (_, text) = builtin_configs::get(&name).ok_or_else(|| unknown(&name))?;
            print!("{text}");
        }
    }
    Ok(())
}

fn unknown(name: &str) -> UsageError {
    UsageError(format!(
        "no built-in config `{name}`; the built-in configs are {}",
        builtin_configs::names()
    ))
}

/// The text of `--config PATH` and its name for messages: the file if it exists, else the
/// built-in config of that name (saying so on stderr).
/// The largest config file walker reads (its own are 3 KB).
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The config `--config` names, else the built-in default.
pub(super) fn source(path: Option<&Path>) -> anyhow::Result<crate::config::Source> {
    Ok(match path {
        Some(p) => {
            let (text, name) = read(p)?;
            crate::config::Source::text(&text, &name)
        }
        None => crate::config::Source::default_config(),
    })
}

pub(crate) fn read(path: &Path) -> anyhow::Result<(String, String)> {
    if path.exists() {
        let fail = |why: String| UsageError(format!("config {}: {why}", path.display()));
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_end(&mut bytes))
            .map_err(|e| fail(format!("cannot read it: {e}")))?;
        if bytes.len() as u64 > MAX_CONFIG_BYTES {
            return Err(fail(format!(
                "larger than any config ({MAX_CONFIG_BYTES} bytes at most)"
            ))
            .into());
        }
        let text = String::from_utf8(bytes)
            .map_err(|_| fail("not UTF-8 text; a config is a TOML file".into()))?;
        return Ok((text, path.display().to_string()));
    }
    let arg = path.to_string_lossy();
    let (name, text) = builtin_configs::get(&arg).ok_or_else(|| {
        UsageError(format!(
            "config {arg}: cannot read it: no such file, and no built-in config of that name (built-in: {})",
            builtin_configs::names()
        ))
    })?;
    eprintln!("{arg} is not a file here: using the built-in config `{name}` (see `walker config show {name}`)");
    Ok((text.to_string(), builtin_configs::label(name)))
}
