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
                outln!("{}", list_line(name, text, 100));
            }
        }
        Action::Show { name } => {
            let (_, text) = builtin_configs::get(&name).ok_or_else(|| unknown(&name))?;
            out!("{text}");
        }
    }
    Ok(())
}

/// A config's line in `walker config list`: its name and the first sentence of its opening
/// comment, capitalised and wrapped at `width` under a hanging indent (issue 27 #11: the first
/// comment line was cut mid-sentence).
fn list_line(name: &str, text: &str, width: usize) -> String {
    let comment: Vec<&str> = text
        .lines()
        .map_while(|l| l.strip_prefix('#'))
        .map(str::trim)
        .collect();
    let joined = comment.join(" ");
    let joined = joined.trim_start_matches("walker: ");
    // The first ". " that ends a sentence, not an abbreviation such as "et al.".
    let end = joined.match_indices(". ").map(|(i, _)| i).find(|&i| {
        let word = joined[..i].rsplit(' ').next().unwrap_or("");
        !matches!(word, "al" | "e.g" | "i.e" | "cf" | "vs" | "Fig" | "Eq")
    });
    let sentence = match end {
        Some(i) => &joined[..=i],
        None => joined,
    };
    let mut about = String::new();
    let mut chars = sentence.chars();
    if let Some(first) = chars.next() {
        about.extend(first.to_uppercase());
        about.push_str(chars.as_str());
    }
    let indent = 13;
    let mut out = format!("{name:<12} ");
    let mut col = indent;
    for word in about.split_whitespace() {
        let len = word.chars().count();
        if col > indent && col + 1 + len > width {
            out.push('\n');
            out.push_str(&" ".repeat(indent));
            col = indent;
        } else if col > indent {
            out.push(' ');
            col += 1;
        }
        out.push_str(word);
        col += len;
    }
    out
}

fn unknown(name: &str) -> UsageError {
    UsageError(format!(
        "no built-in config `{name}`; the built-in configs are {}",
        builtin_configs::names()
    ))
}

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

/// The text of `--config PATH` and its name for messages: the file if it exists, else the
/// built-in config of that name (saying so on stderr).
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
    errln!("{arg} is not a file here: using the built-in config `{name}` (see `walker config show {name}`)");
    Ok((text.to_string(), builtin_configs::label(name)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 27 #11: each config's whole first sentence, capitalised, wrapped under its name.
    #[test]
    fn issue_27_11_config_list_gives_whole_sentences() {
        for (name, text) in BUILTIN {
            let line = list_line(name, text, 100);
            assert!(line.trim_end().ends_with(['.', ')']), "{name}: {line}");
            let about = line[13..].trim_start();
            assert!(about.starts_with(char::is_uppercase), "{name}: {line}");
            assert!(line.lines().all(|l| l.chars().count() <= 100), "{line}");
        }
        let nac_linear = list_line(
            "nac-linear",
            include_str!("../../configs/nac-linear.toml"),
            100,
        );
        assert!(!nac_linear.trim_end().ends_with("et al."), "{nac_linear}");
        let ars = list_line("ars", crate::config::ARS_CONFIG, 100);
        let words: Vec<&str> = ars.split_whitespace().collect();
        assert!(
            words.join(" ").contains("linear policy, on Walker2d."),
            "{ars}"
        );
    }
}
