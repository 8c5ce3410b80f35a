//! A config error as the user reads it: file, line, key path, reason, hint. Checks return
//! [`Invalid`] (key path, reason, hint); [`locate`] finds the line in the config's text.

use crate::check::Invalid;

/// A config that cannot be used: which file, which line, which key, why, and what to do.
#[derive(Debug, thiserror::Error)]
pub(crate) struct ConfigError {
    /// Where the value came from: the config's path or name, or, when [`Self::by_flag`], the
    /// command-line flag that set it (`--steps 0`, `--set ppo.lr=2`).
    pub file: String,
    pub line: Option<usize>,
    /// The key path, e.g. `nac.cg.iters`.
    pub key: Option<String>,
    pub reason: String,
    /// How to fix it, when the reason alone does not say.
    pub hint: Option<String>,
    /// `file` is a command-line flag: the error is the flag's, and it has no line.
    pub by_flag: bool,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let flag = &self.file;
        match (self.by_flag, &self.key) {
            // `--set KEY=…` shows its key; a dedicated flag says which key it sets.
            (true, Some(k)) if !flag.starts_with("--set") => write!(f, "{flag} (`{k}`)")?,
            (true, _) => write!(f, "{flag}")?,
            (false, _) => {
                write!(f, "config {}", self.file)?;
                if let Some(l) = self.line {
                    write!(f, ", line {l}")?;
                }
                if let Some(k) = &self.key {
                    write!(f, ", key `{k}`")?;
                }
            }
        }
        write!(f, ": {}", self.reason)?;
        if let Some(h) = &self.hint {
            write!(f, "; {h}")?;
        }
        Ok(())
    }
}

/// The error for the config `text` read from `file`, with the line where the key is set
/// (or where its section starts).
pub(crate) fn locate(e: Invalid, text: &str, file: &str) -> ConfigError {
    let (section, key) = e.key.rsplit_once('.').unwrap_or(("", &e.key));
    let line = key_line(text, section, key).or_else(|| locate_section(text, &e.key));
    ConfigError {
        file: file.to_string(),
        line,
        key: Some(e.key.clone()),
        reason: e.reason,
        hint: e.hint,
        by_flag: false,
    }
}

/// serde's words for a value that does not fit, in a config writer's: `unknown field `lrr`,
/// expected one of …` becomes `unknown key `lrr` in [ppo]` with the hint `did you mean `lr`?`,
/// and `invalid type: string "ten", expected usize` becomes `expected a whole number, got the
/// string "ten"`. `key` is the key path the error is about, when known. Anything else is kept.
pub(crate) fn humanize(message: &str, key: Option<&str>) -> (String, Option<String>) {
    let message = message.trim();
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some((field, expected)) = rest.split_once('`') {
            // The section is the part of the key path before the unknown key.
            let segments: Vec<&str> = key.map_or(Vec::new(), |k| k.split('.').collect());
            let at = segments.iter().rposition(|s| *s == field);
            let section = match at {
                Some(i) => segments[..i].join("."),
                None => segments[..segments.len().saturating_sub(1)].join("."),
            };
            let known = quoted(expected);
            let reason = if section.is_empty() {
                format!("unknown key `{field}` at the top level")
            } else {
                format!("unknown key `{field}` in [{section}]")
            };
            let hint = match closest(field, &known) {
                Some(near) => format!("did you mean `{near}`?"),
                None if known.is_empty() => "this section has no keys".to_string(),
                None => format!("its keys are {}", known.join(", ")),
            };
            return (reason, Some(hint));
        }
    }
    if let Some(rest) = message.strip_prefix("invalid type: ") {
        if let Some((got, want)) = rest.split_once(", expected ") {
            return (format!("expected {}, got {}", type_words(want), got), None);
        }
    }
    if let Some(rest) = message.strip_prefix("invalid value: ") {
        if let Some((got, want)) = rest.split_once(", expected ") {
            return (format!("expected {}, got {}", type_words(want), got), None);
        }
    }
    (message.to_string(), None)
}

/// The backquoted names in serde's `expected one of `a`, `b`` (or `expected `a` or `b``).
fn quoted(text: &str) -> Vec<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

/// serde's type names as a config writer reads them.
fn type_words(want: &str) -> String {
    match want.trim() {
        "usize" | "u64" | "u32" | "u16" | "u8" => "a whole number ≥ 0".into(),
        "i64" | "i32" | "isize" => "a whole number".into(),
        "f64" | "f32" => "a number".into(),
        "a boolean" | "bool" => "true or false".into(),
        w => w.to_string(),
    }
}

/// The name in `known` nearest to `typo`, if it is near enough to be a slip: one edit, or two
/// in a name of five characters or more.
fn closest<'a>(typo: &str, known: &'a [String]) -> Option<&'a str> {
    known
        .iter()
        .map(|k| (edit_distance(typo, k), k))
        .filter(|(d, k)| *d == 1 || (*d == 2 && k.chars().count() >= 5))
        .min_by_key(|(d, _)| *d)
        .map(|(_, k)| k.as_str())
}

/// Levenshtein distance, by characters.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diag = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let next = (diag + usize::from(ca != *cb))
                .min(row[j] + 1)
                .min(row[j + 1] + 1);
            diag = row[j + 1];
            row[j + 1] = next;
        }
    }
    row[b.len()]
}

/// The line of the first header of `[section]` or of one of its subsections (`[section.sub]`),
/// or of a dotted key that sets it.
pub(crate) fn locate_section(text: &str, section: &str) -> Option<usize> {
    text.lines()
        .position(|raw| {
            let line = raw.trim();
            line.strip_prefix('[').is_some_and(|h| {
                let name = h.trim_end_matches(']').trim();
                name == section || name.starts_with(&format!("{section}."))
            }) || line.split_once('=').is_some_and(|(k, _)| {
                let k = k.trim();
                k == section || k.starts_with(&format!("{section}."))
            })
        })
        .map(|i| i + 1)
}

/// 1-based line of byte offset `at`.
/// The key path set on line `line` (1-based) of `text`: `section.key` for a `key = value`
/// line under `[section]`, or the section of a `[section]` line. For parse errors, which
/// know only where they happened.
pub(crate) fn key_on_line(text: &str, line: usize) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    let here = lines.get(line.checked_sub(1)?)?.trim();
    let header = |l: &str| {
        l.strip_prefix('[')
            .and_then(|l| l.split(']').next())
            .map(|s| s.trim_matches(|c| c == '[' || c == ' ').to_string())
    };
    if here.starts_with('[') {
        return header(here).filter(|s| !s.is_empty());
    }
    let key = here.split_once('=')?.0.trim().trim_matches('"');
    if key.is_empty() || key.contains(char::is_whitespace) {
        return None;
    }
    let section = lines[..line - 1].iter().rev().find_map(|l| {
        l.trim()
            .starts_with('[')
            .then(|| header(l.trim()))
            .flatten()
    });
    Some(match section {
        Some(s) if !s.is_empty() => format!("{s}.{key}"),
        _ => key.to_string(),
    })
}

pub(crate) fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].matches('\n').count() + 1
}

/// The line where `key` is set inside `[section]` (or at top level when `section` is empty).
fn key_line(text: &str, section: &str, key: &str) -> Option<usize> {
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(h) = line.strip_prefix('[') {
            current = h.trim_end_matches(']').trim().to_string();
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        if current == section && k.trim() == key {
            return Some(i + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::divides;

    /// A key path finds its line inside its (sub)section; a section without the key finds the
    /// section's header; the hint follows the reason.
    #[test]
    fn invalid_locates_key_and_section() {
        let text = "algo = \"nac\"\n[nac]\ngamma = 2\n[nac.cg]\niters = 0\n";
        let e = locate(
            Invalid::new("nac.cg.iters", "must be in 1..=200, got 0"),
            text,
            "c.toml",
        );
        assert_eq!(e.line, Some(5));
        assert_eq!(
            e.to_string(),
            "config c.toml, line 5, key `nac.cg.iters`: must be in 1..=200, got 0"
        );
        let e = locate(
            Invalid::new("nac.gamma", "must be in [0, 1], got 2"),
            text,
            "c.toml",
        );
        assert_eq!(e.line, Some(3));
        let e = locate(Invalid::new("algo", "bad"), text, "c.toml");
        assert_eq!(e.line, Some(1));
        let e = locate(
            divides("ppo.minibatches", 7, 30, "3 × 10").unwrap_err(),
            "",
            "x",
        );
        assert_eq!(
            e.to_string(),
            "config x, key `ppo.minibatches`: must divide the batch of 30 steps (3 × 10); \
             try a divisor such as 6"
        );
    }

    /// Issue 27 #15: a typo is answered with the nearest key, a wrong type in plain words.
    #[test]
    fn issue_27_15_config_errors_in_a_users_words() {
        let (reason, hint) = humanize(
            "unknown field `lrr`, expected one of `lr`, `gamma`, `lam`",
            Some("ppo.lrr"),
        );
        assert_eq!(reason, "unknown key `lrr` in [ppo]");
        assert_eq!(hint.as_deref(), Some("did you mean `lr`?"));
        let (_, hint) = humanize(
            "unknown field `zzzzzz`, expected `lr` or `gamma`",
            Some("ppo.zzzzzz"),
        );
        assert_eq!(hint.as_deref(), Some("its keys are lr, gamma"));
        let (reason, hint) = humanize("invalid type: string \"ten\", expected usize", None);
        assert_eq!(reason, "expected a whole number ≥ 0, got string \"ten\"");
        assert_eq!(hint, None);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }
}
