//! The configs compiled into the binary, by name: `ppo` (the default), `nac`, `nac-linear`,
//! `ppo-shared`, `ars` and `fd-gait`,
//! the texts of `configs/<name>.toml` (the first two are the config module's own constants). `walker train --config NAME` falls back to them when
//! NAME is not a file, and `walker config list|show` prints them.

/// `(name, text)` of every built-in config, the default first.
pub(crate) const BUILTIN: &[(&str, &str)] = &[
    ("ppo", crate::config::DEFAULT_CONFIG),
    ("nac", crate::config::NAC_CONFIG),
    ("nac-linear", include_str!("../configs/nac-linear.toml")),
    ("ppo-shared", include_str!("../configs/ppo-shared.toml")),
    ("ars", crate::config::ARS_CONFIG),
    ("fd-gait", include_str!("../configs/fd-gait.toml")),
];

/// The built-in config called `name`, with or without `.toml`, as `(name, text)`.
pub(crate) fn get(name: &str) -> Option<(&'static str, &'static str)> {
    let bare = name.strip_suffix(".toml").unwrap_or(name);
    BUILTIN.iter().copied().find(|(n, _)| *n == bare)
}

/// How a built-in config is named in messages, e.g. `<built-in configs/ppo.toml>`.
pub(crate) fn label(name: &str) -> String {
    format!("<built-in configs/{name}.toml>")
}

/// The names, comma-separated, for messages.
pub(crate) fn names() -> String {
    BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_with_or_without_toml() {
        assert_eq!(get("ppo").unwrap().1, crate::config::DEFAULT_CONFIG);
        assert_eq!(get("nac.toml").unwrap().0, "nac");
        assert_eq!(get("nac-linear").unwrap().0, "nac-linear");
        assert!(get("configs/ppo.toml").is_none());
        assert!(get("sac").is_none());
    }

    /// Every built-in config parses and plans as it stands.
    #[test]
    fn every_builtin_config_plans() {
        for (name, text) in BUILTIN {
            use crate::config::{prepare, RunHome, Source};
            let source = Source::text(text, &label(name));
            prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap();
        }
    }

    /// Issue 27 #18: a config that says every key is listed lists every key its run's
    /// config.toml holds (`[policy] kind` was missing), set or in a comment.
    #[test]
    fn issue_27_18_every_key_listed_is_listed() {
        for (name, text) in BUILTIN {
            if !text.contains("Every key is listed") {
                continue;
            }
            use crate::config::{prepare, RunHome, Source};
            let source = Source::text(text, &label(name));
            let plan = prepare(source.parse().unwrap(), &source, RunHome::Fresh)
                .unwrap()
                .0;
            let resolved: toml::Table = toml::from_str(&plan.config.to_toml()).unwrap();
            let mut missing = Vec::new();
            let mut walk = vec![(String::new(), &resolved)];
            while let Some((path, table)) = walk.pop() {
                for (k, v) in table {
                    match v {
                        toml::Value::Table(t) => walk.push((format!("{path}{k}."), t)),
                        _ => {
                            let listed = text.lines().any(|l| {
                                let l = l.trim_start_matches(['#', ' ']);
                                l.strip_prefix(k.as_str())
                                    .is_some_and(|r| r.trim_start().starts_with('='))
                            });
                            if !listed {
                                missing.push(format!("{path}{k}"));
                            }
                        }
                    }
                }
            }
            assert!(missing.is_empty(), "{name} does not list {missing:?}");
        }
    }
}
