//! The crate's layers hold: every `crate::…`, `super::…`, `self::…` and child-module path in
//! non-test code points down the order that ARCHITECTURE.md declares, and no files import each
//! other in a circle.
//!
//! The order is read from ARCHITECTURE.md's `layers` block (top line first; a module may use
//! only modules on lines below its own), so the document and the test cannot disagree. The
//! scanner is checked on small made-up trees first, so that a broken scanner cannot pass the
//! real tree by finding nothing.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One source file: its module path (`["algo", "ppo"]`) and its text without comments,
/// strings and test-only items.
struct File {
    rel: String,
    module: Vec<String>,
    code: String,
    children: BTreeSet<String>,
}

/// An import from one file to another, at a line of the first.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Edge {
    from: String,
    to: String,
    line: usize,
}

/// The layer order of ARCHITECTURE.md: the lines of its ```layers block, top first, each a
/// list of top-level module names.
fn layers_of(architecture: &str) -> Vec<Vec<String>> {
    let start = architecture
        .find("```layers")
        .expect("ARCHITECTURE.md has a ```layers block");
    let body = &architecture[start + "```layers".len()..];
    let end = body.find("```").expect("the ```layers block is closed");
    body[..end]
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .map(|l| l.split_whitespace().map(str::to_string).collect::<Vec<_>>())
        .filter(|l| !l.is_empty())
        .collect()
}

/// Blanks comments, string and char literals (keeping line breaks), so that only code is read.
fn strip(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let blank = |c: char| if c == '\n' { '\n' } else { ' ' };
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(b[i]));
                    i += 1;
                }
            }
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !ident_before(&b, i) {
            // A raw string r"…" or r#"…"#.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == '"' && (0..hashes).all(|k| b.get(j + 1 + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &ch in &b[i..j.min(b.len())] {
                out.push(blank(ch));
            }
            i = j;
        } else if c == '"' {
            out.push(' ');
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < b.len() {
                    out.push(blank(b[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c == '\'' && is_char_literal(&b, i) {
            out.push(' ');
            i += 1;
            while i < b.len() && b[i] != '\'' {
                if b[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                out.push(' ');
                i += 1;
            }
            out.push(' ');
            i += 1;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_before(b: &[char], i: usize) -> bool {
    i > 0 && (b[i - 1].is_alphanumeric() || b[i - 1] == '_')
}

/// `'x'` or `'\n'` rather than a lifetime `'a`.
fn is_char_literal(b: &[char], i: usize) -> bool {
    matches!(
        (b.get(i + 1), b.get(i + 2)),
        (Some('\\'), _) | (Some(_), Some('\''))
    )
}

/// Blanks every item under `#[cfg(test)]` (a `mod tests { … }`, a `use`, a `fn`) and returns
/// the names of child modules declared as test-only (`#[cfg(test)] mod x;`).
fn drop_test_items(code: &str) -> (String, BTreeSet<String>) {
    let mut out: Vec<char> = code.chars().collect();
    let mut test_mods = BTreeSet::new();
    let text: String = out.iter().collect();
    let mut from = 0;
    while let Some(at) = text[from..].find("#[cfg(").map(|p| p + from) {
        let attr_end = text[at..].find(']').map_or(text.len(), |p| at + p + 1);
        let attr = &text[at..attr_end];
        from = attr_end;
        if !(attr.starts_with("#[cfg(test)") || attr.starts_with("#[cfg(all(test")) {
            continue;
        }
        // The item: up to its `;` or its closing brace, whichever comes first at depth 0.
        let rest: Vec<char> = text[attr_end..].chars().collect();
        let mut depth = 0usize;
        let mut end = rest.len();
        for (k, &ch) in rest.iter().enumerate() {
            match ch {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = k + 1;
                        break;
                    }
                }
                ';' if depth == 0 => {
                    end = k + 1;
                    break;
                }
                _ => {}
            }
        }
        let item: String = rest[..end].iter().collect();
        let words: Vec<&str> = item.split_whitespace().collect();
        if let Some(p) = words.iter().position(|w| *w == "mod") {
            if let Some(name) = words.get(p + 1) {
                if item.trim_end().ends_with(';') {
                    test_mods.insert(name.trim_end_matches(';').to_string());
                }
            }
        }
        let start_char = text[..at].chars().count();
        let len = text[at..attr_end].chars().count() + end;
        for ch in out.iter_mut().skip(start_char).take(len) {
            if *ch != '\n' {
                *ch = ' ';
            }
        }
        from = attr_end + item.len();
    }
    (out.into_iter().collect(), test_mods)
}

/// The tokens that matter for paths: identifiers, `::`, `{`, `}`, `,`, with their lines.
fn tokens(code: &str) -> Vec<(String, usize)> {
    let mut out = Vec::new();
    let mut line = 1;
    let b: Vec<char> = code.chars().collect();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c.is_alphabetic() || c == '_' {
            let s = i;
            while i < b.len() && (b[i].is_alphanumeric() || b[i] == '_') {
                i += 1;
            }
            out.push((b[s..i].iter().collect(), line));
        } else if c == ':' && b.get(i + 1) == Some(&':') {
            out.push(("::".into(), line));
            i += 2;
        } else {
            if matches!(c, '{' | '}' | ',' | ';') {
                out.push((c.to_string(), line));
            } else if !c.is_whitespace() {
                out.push(("·".into(), line));
            }
            i += 1;
        }
    }
    out
}

/// The paths starting at token `i` (`a::b::{c, d::e}` gives `a::b::c` and `a::b::d::e`).
fn paths_at(t: &[(String, usize)], mut i: usize) -> Vec<Vec<String>> {
    let mut prefix = Vec::new();
    loop {
        match t.get(i).map(|x| x.0.as_str()) {
            Some(w)
                if w.chars()
                    .next()
                    .is_some_and(|c| c.is_alphabetic() || c == '_') =>
            {
                prefix.push(w.to_string());
                i += 1;
            }
            _ => return vec![prefix],
        }
        if t.get(i).map(|x| x.0.as_str()) != Some("::") {
            return vec![prefix];
        }
        i += 1;
        if t.get(i).map(|x| x.0.as_str()) == Some("{") {
            let mut all = Vec::new();
            let mut j = i + 1;
            loop {
                for tail in paths_at(t, j) {
                    let mut p = prefix.clone();
                    p.extend(tail);
                    all.push(p);
                }
                // Skip to the `,` or `}` that ends this member, at this depth.
                let mut depth = 0;
                while let Some((w, _)) = t.get(j) {
                    match w.as_str() {
                        "{" => depth += 1,
                        "}" if depth == 0 => break,
                        "}" => depth -= 1,
                        "," if depth == 0 => break,
                        _ => {}
                    }
                    j += 1;
                }
                match t.get(j).map(|x| x.0.as_str()) {
                    Some(",") => j += 1,
                    _ => return all,
                }
            }
        }
    }
}

/// The module path of `rel` (relative to `src/`): `algo/ppo/mod.rs` is `["algo", "ppo"]`.
fn module_of(rel: &str) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .trim_end_matches(".rs")
        .split('/')
        .map(String::from)
        .collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
        parts.pop();
    }
    parts
}

/// Reads the crate under `src`: every file reachable from `lib.rs` through non-test `mod`
/// declarations.
fn read_crate(src: &Path) -> Vec<File> {
    let mut files = Vec::new();
    let mut todo = vec![PathBuf::from("lib.rs")];
    while let Some(rel) = todo.pop() {
        let text = std::fs::read_to_string(src.join(&rel))
            .unwrap_or_else(|e| panic!("cannot read src/{}: {e}", rel.display()));
        let rel = rel.to_string_lossy().replace('\\', "/");
        let (code, test_mods) = drop_test_items(&strip(&text));
        let module = module_of(&rel);
        let dir: PathBuf = module.iter().collect();
        let t = tokens(&code);
        let mut children = BTreeSet::new();
        for k in 0..t.len() {
            if t[k].0 == "mod" {
                if let (Some((name, _)), Some((semi, _))) = (t.get(k + 1), t.get(k + 2)) {
                    if semi == ";" && !test_mods.contains(name) {
                        children.insert(name.clone());
                        let flat = dir.join(format!("{name}.rs"));
                        let nested = dir.join(name).join("mod.rs");
                        todo.push(if src.join(&flat).exists() {
                            flat
                        } else {
                            nested
                        });
                    }
                }
            }
        }
        files.push(File {
            rel,
            module,
            code,
            children,
        });
    }
    files
}

/// The absolute module path a path written in `f` names (`super::x::Y` in `algo/ppo.rs` is
/// `["algo", "x", "Y"]`).
fn absolute(f: &File, path: &[String]) -> Vec<String> {
    let mut base = f.module.clone();
    let mut segs = path;
    if segs.first().map(String::as_str) == Some("crate") {
        base.clear();
        segs = &segs[1..];
    } else {
        while let Some("super" | "self") = segs.first().map(String::as_str) {
            if segs[0] == "super" {
                base.pop();
            }
            segs = &segs[1..];
        }
    }
    base.extend(segs.iter().cloned());
    base
}

/// Whether the `use` at token `i` re-exports (`pub use`, `pub(crate) use`, …): a module's
/// face, which hands names on and is no dependency of its own.
fn is_reexport(t: &[(String, usize)], i: usize) -> bool {
    (1..=6)
        .take_while(|&k| k <= i && !matches!(t[i - k].0.as_str(), ";" | "{" | "}"))
        .any(|k| t[i - k].0 == "pub")
}

/// The paths that start at token `i` of `f`, if a path of this crate starts there.
fn crate_paths_at(f: &File, t: &[(String, usize)], i: usize) -> Vec<Vec<String>> {
    let starts_path = i == 0 || t[i - 1].0 != "::";
    let w = t[i].0.as_str();
    let next_is_path = t.get(i + 1).map(|x| x.0.as_str()) == Some("::");
    let rooted = matches!(w, "crate" | "super" | "self") || f.children.contains(w);
    if starts_path && next_is_path && rooted {
        paths_at(t, i)
    } else {
        Vec::new()
    }
}

/// Every import between two files of the crate. A name a module re-exports is followed to
/// the file that defines it, and re-exports themselves are not imports.
fn edges(files: &[File]) -> Vec<Edge> {
    let by_module: BTreeMap<&[String], &str> = files
        .iter()
        .map(|f| (f.module.as_slice(), f.rel.as_str()))
        .collect();
    // `module::Name` → the absolute path it re-exports.
    let mut reexports: BTreeMap<Vec<String>, Vec<String>> = BTreeMap::new();
    let mut tokens_of = Vec::new();
    for f in files {
        let t = tokens(&f.code);
        for i in 0..t.len() {
            let in_reexport = (0..i.min(40))
                .map(|k| i - 1 - k)
                .take_while(|&j| !matches!(t[j].0.as_str(), ";"))
                .find(|&j| t[j].0 == "use")
                .is_some_and(|j| is_reexport(&t, j));
            if !in_reexport {
                continue;
            }
            for path in crate_paths_at(f, &t, i) {
                let target = absolute(f, &path);
                if let Some(name) = target.last() {
                    let mut key = f.module.clone();
                    key.push(name.clone());
                    reexports.insert(key, target);
                }
            }
        }
        tokens_of.push(t);
    }
    let resolve = |segs: &[String]| -> Option<&str> {
        let mut segs = segs.to_vec();
        for _ in 0..8 {
            let n = (1..=segs.len())
                .rev()
                .find(|&n| by_module.contains_key(&segs[..n]))?;
            let key: Vec<String> = segs[..(n + 1).min(segs.len())].to_vec();
            match reexports.get(&key) {
                Some(target) if n < segs.len() && *target != key => {
                    let mut next = target.clone();
                    next.extend(segs[n + 1..].iter().cloned());
                    segs = next;
                }
                _ => return by_module.get(&segs[..n]).copied(),
            }
        }
        None
    };
    let mut out = BTreeSet::new();
    for (f, t) in files.iter().zip(&tokens_of) {
        for i in 0..t.len() {
            let paths = crate_paths_at(f, t, i);
            if paths.is_empty() {
                continue;
            }
            let in_reexport = (0..i.min(40))
                .map(|k| i - 1 - k)
                .take_while(|&j| !matches!(t[j].0.as_str(), ";"))
                .find(|&j| t[j].0 == "use")
                .is_some_and(|j| is_reexport(t, j));
            if in_reexport {
                continue;
            }
            for path in paths {
                if let Some(to) = resolve(&absolute(f, &path)) {
                    if to != f.rel && !f.rel.ends_with("lib.rs") {
                        out.insert(Edge {
                            from: f.rel.clone(),
                            to: to.to_string(),
                            line: t[i].1,
                        });
                    }
                }
            }
        }
    }
    out.into_iter().collect()
}

/// The top-level module of a file (`algo/ppo/mod.rs` → `algo`).
fn top(rel: &str) -> String {
    module_of(rel)
        .first()
        .cloned()
        .unwrap_or_else(|| "lib".into())
}

/// Every broken rule, one line each: an import up or across the layers, a module missing from
/// them, a circle of files.
fn violations(src: &Path, layers: &[Vec<String>]) -> Vec<String> {
    let files = read_crate(src);
    let edges = edges(&files);
    let mut problems = Vec::new();
    let rank: BTreeMap<&str, usize> = layers
        .iter()
        .enumerate()
        .flat_map(|(i, l)| l.iter().map(move |m| (m.as_str(), layers.len() - i)))
        .collect();
    let tops: BTreeSet<String> = files
        .iter()
        .filter(|f| f.module.len() == 1)
        .map(|f| f.module[0].clone())
        .collect();
    for m in &tops {
        if !rank.contains_key(m.as_str()) {
            problems.push(format!(
                "module `{m}` is not in ARCHITECTURE.md's layers: add it on the line of its layer"
            ));
        }
    }
    for m in rank.keys() {
        if !tops.contains(*m) {
            problems.push(format!(
                "ARCHITECTURE.md's layers name `{m}`, which src/lib.rs does not declare"
            ));
        }
    }
    for e in &edges {
        let (a, b) = (top(&e.from), top(&e.to));
        if a == b {
            continue;
        }
        if let (Some(ra), Some(rb)) = (rank.get(a.as_str()), rank.get(b.as_str())) {
            if rb >= ra {
                let how = if rb == ra { "beside" } else { "above" };
                problems.push(format!(
                    "src/{}:{}: `{a}` uses `{b}` (src/{}), which stands {how} it in the layers",
                    e.from, e.line, e.to
                ));
            }
        }
    }
    problems.extend(circles(&edges));
    problems
}

/// The circles of the file graph (strongly connected sets of two or more files), each with
/// the imports that tie it.
fn circles(edges: &[Edge]) -> Vec<String> {
    let mut next: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for e in edges {
        next.entry(&e.from).or_default().insert(&e.to);
        next.entry(&e.to).or_default();
    }
    // Reachability closure: small graphs (a few hundred files), so plain search is enough.
    let reach = |a: &str| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![a];
        while let Some(x) = todo.pop() {
            for &y in &next[x] {
                if seen.insert(y) {
                    todo.push(y);
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<&str, BTreeSet<&str>> = next.keys().map(|&a| (a, reach(a))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for &a in next.keys() {
        if done.contains(a) {
            continue;
        }
        let set: BTreeSet<&str> = std::iter::once(a)
            .chain(
                reaches[a]
                    .iter()
                    .copied()
                    .filter(|b| reaches[b].contains(a)),
            )
            .collect();
        done.extend(set.iter().copied());
        if set.len() > 1 {
            let ties: Vec<String> = edges
                .iter()
                .filter(|e| set.contains(e.from.as_str()) && set.contains(e.to.as_str()))
                .map(|e| format!("src/{}:{} → src/{}", e.from, e.line, e.to))
                .collect();
            out.push(format!(
                "files import each other in a circle: {}",
                ties.join("; ")
            ));
        }
    }
    out
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn layers_hold() {
    let architecture = std::fs::read_to_string(repo().join("ARCHITECTURE.md"))
        .expect("ARCHITECTURE.md declares the layers");
    let layers = layers_of(&architecture);
    let problems = violations(&repo().join("src"), &layers);
    assert!(
        problems.is_empty(),
        "the crate's layers do not hold ({} problems):\n{}",
        problems.len(),
        problems.join("\n")
    );
}

/// A made-up crate: `lib.rs` declares `low`, `high` and a test-only `fixtures`.
fn tiny_crate(files: &[(&str, &str)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for (rel, text) in files {
        let path = dir.path().join(rel);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }
    dir
}

const LIB: &str = "mod high;\nmod low;\n#[cfg(test)]\nmod fixtures;\n";

fn tiny_layers() -> Vec<Vec<String>> {
    layers_of("```layers\nhigh   # the top\nlow\n```\n")
}

#[test]
fn a_clean_made_up_crate_passes() {
    let dir = tiny_crate(&[
        ("lib.rs", LIB),
        ("high/mod.rs", "mod part;\nuse part::X;\nuse crate::low::Y;\n"),
        ("high/part.rs", "pub struct X;\nfn f() { crate::low::g(); }\n"),
        ("low.rs", "pub struct Y;\n// crate::high::X in a comment\nconst S: &str = \"crate::high\";\n#[cfg(test)]\nmod tests { use crate::high::X; }\n"),
        ("fixtures.rs", "use crate::high::X;\n"),
    ]);
    assert_eq!(violations(dir.path(), &tiny_layers()), Vec::<String>::new());
}

#[test]
fn an_upward_import_is_named_with_its_line() {
    let dir = tiny_crate(&[
        ("lib.rs", LIB),
        ("high/mod.rs", "mod part;\n"),
        ("high/part.rs", "pub struct X;\n"),
        (
            "low.rs",
            "pub struct Y;\n\nuse crate::{high::part::X, low};\n",
        ),
        ("fixtures.rs", ""),
    ]);
    let problems = violations(dir.path(), &tiny_layers());
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].starts_with("src/low.rs:3: `low` uses `high` (src/high/part.rs)"));
}

#[test]
fn a_circle_of_files_is_named_with_its_ties() {
    let dir = tiny_crate(&[
        ("lib.rs", LIB),
        ("high/mod.rs", "mod a;\nmod b;\nuse a::A;\n"),
        ("high/a.rs", "pub struct A;\nuse super::b::B;\n"),
        (
            "high/b.rs",
            "pub struct B;\nfn f() -> super::super::high::a::A { todo() }\n",
        ),
        ("low.rs", ""),
        ("fixtures.rs", ""),
    ]);
    let problems = violations(dir.path(), &tiny_layers());
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].contains("src/high/a.rs:2 → src/high/b.rs"),
        "{problems:?}"
    );
    assert!(
        problems[0].contains("src/high/b.rs:2 → src/high/a.rs"),
        "{problems:?}"
    );
}

#[test]
fn a_module_missing_from_the_layers_is_named() {
    let dir = tiny_crate(&[
        ("lib.rs", "mod high;\nmod low;\nmod extra;\n"),
        ("high.rs", ""),
        ("low.rs", ""),
        ("extra.rs", ""),
    ]);
    let problems = violations(dir.path(), &tiny_layers());
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].contains("`extra`"));
}

/// A module's face (`pub(crate) use part::X;`) is no import of its own, and a name used
/// through it is followed to the file that defines it: here `other` → `part` through the face,
/// and `part` → `other`, a real circle; `mod.rs` is in none.
#[test]
fn names_are_followed_through_a_face() {
    let dir = tiny_crate(&[
        ("lib.rs", LIB),
        (
            "high/mod.rs",
            "mod other;\nmod part;\npub(crate) use part::X;\npub(crate) use other::Z;\n",
        ),
        (
            "high/part.rs",
            "pub struct X;\nfn f(_: super::other::Z) {}\n",
        ),
        ("high/other.rs", "pub struct Z;\nuse super::X;\n"),
        ("low.rs", ""),
        ("fixtures.rs", ""),
    ]);
    let problems = violations(dir.path(), &tiny_layers());
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(
        problems[0].contains("src/high/other.rs:2 → src/high/part.rs"),
        "{problems:?}"
    );
    assert!(
        problems[0].contains("src/high/part.rs:2 → src/high/other.rs"),
        "{problems:?}"
    );
    assert!(!problems[0].contains("src/high/mod.rs"), "{problems:?}");
}

/// Non-test code prints through `src/say.rs`'s `outln!`/`out!`/`errln!`, which drop a line
/// when the stream is closed (`walker train | head -1`), never through `println!` and its
/// kin, which panic there and would end a run mid-update.
#[test]
fn nothing_prints_through_a_panicking_macro() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let files = read_crate(&src);
    assert!(files.len() > 50, "the scanner found {} files", files.len());
    let mut found = Vec::new();
    for f in files.iter().filter(|f| f.rel != "say.rs") {
        for name in ["println", "eprintln", "print", "eprint"] {
            let call = format!("{name}!");
            for (at, _) in f.code.match_indices(&call) {
                let before = f.code[..at].chars().next_back();
                if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                    continue; // `eprintln!` inside a search for `println!`, or `my_print!`
                }
                let line = f.code[..at].matches('\n').count() + 1;
                found.push(format!("src/{}:{line}: {call}", f.rel));
            }
        }
    }
    assert!(
        found.is_empty(),
        "use outln!/out!/errln! instead:\n{}",
        found.join("\n")
    );
}
