//! The documents cannot drift from the repository (issue 26, part 5).
//!
//! Every file that explains or cites something is read: README.md, ARCHITECTURE.md (when there
//! is one), .ci/run, docs/**/*.md, src/**/*.rs, tests/**/*.rs and tests/**/*.py, configs/*.toml,
//! scripts/*.sh and examples/*.py. In them:
//! - every repository path (`src/…`, `docs/…`, `tests/…`, `configs/…`, `models/…`,
//!   `scripts/…`, `examples/…`) that ends in a file extension names a file that exists, and one
//!   that ends in `/` a directory;
//! - every `§N` or `§N.M` names a numbered heading of its document (`## 3. …`, `### 3.4 …`, or
//!   with the `§` in the heading, as in docs/fd.md). Its document is the `docs/….md` (in
//!   Markdown also the linked `.md` page) cited last before it on its line, or, in Markdown,
//!   at the very end of the line before (a citation a line break split); else, in a source
//!   file, the document its leading comment names (`//!`, or `#` in configs and scripts);
//!   else, inside docs/, the page itself. A `§` with none of these is an error;
//! - a heading cited by name, as `(docs/statistics.md, "Curves across seeds")`, is a heading of
//!   that document;
//! - every relative Markdown link or image `[x](path#anchor)` resolves, and its anchor is one of
//!   the target's headings as GitHub spells it;
//! - a page that copies a generated file between `<!-- name -->` and `<!-- /name -->` holds it
//!   unchanged;
//! - docs/README.md links every page under docs/, README.md stays a front page (at most 250
//!   lines), `.ci/run` ends with the README's test command, and every package `.ci/run`
//!   installs before it (apt or pip) is in the README's set-up command.
//!
//! Rust cites in its comments, and outside test code in its string literals; the strings of
//! test code are fixtures, not citations (see `cited_text`). So this file's own tests
//! (`*_can_fail`), which show on a made-up repository that each check catches what it is for,
//! are not read as citations, nor are other tests' fixtures.
//!
//! A failure names the citing file and line and what is missing. There is no allow-list: a
//! placeholder such as `runs/<run>/…` does not start with a repository root, so it is not read
//! as a path.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The top-level directories whose paths the documents cite.
const ROOTS: [&str; 7] = [
    "src", "docs", "tests", "configs", "models", "scripts", "examples",
];

/// The front page's length limit (issue 26, part 6).
const README_MAX_LINES: usize = 250;

/// The repository as the checks see it: its text files by path, and its directories.
struct Repo {
    files: BTreeMap<String, String>,
    /// Files that exist but are not read (images, binaries, fixtures).
    other: BTreeSet<String>,
    dirs: BTreeSet<String>,
}

impl Repo {
    /// The working tree of this crate.
    fn load() -> Repo {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut repo = Repo {
            files: BTreeMap::new(),
            other: BTreeSet::new(),
            dirs: BTreeSet::new(),
        };
        for top in ["README.md", "ARCHITECTURE.md", ".ci/run"] {
            if let Ok(text) = std::fs::read_to_string(root.join(top)) {
                repo.files.insert(top.to_string(), text);
            }
        }
        for dir in ROOTS {
            repo.walk(root, dir);
        }
        repo
    }

    fn walk(&mut self, root: &Path, rel: &str) {
        let Ok(entries) = std::fs::read_dir(root.join(rel)) else {
            return;
        };
        self.dirs.insert(rel.to_string());
        for entry in entries {
            let entry = entry.expect("read a directory entry");
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = format!("{rel}/{name}");
            let kind = entry.file_type().expect("read a file type");
            if kind.is_dir() {
                self.walk(root, &path);
            } else if is_read(&path) {
                let text = std::fs::read_to_string(root.join(&path))
                    .unwrap_or_else(|e| panic!("{path}: {e}"));
                self.files.insert(path.clone(), cited_text(&path, &text));
            } else {
                self.other.insert(path);
            }
        }
    }

    /// An in-memory repository, for the checks' own tests.
    fn of(files: &[(&str, &str)]) -> Repo {
        let mut repo = Repo {
            files: BTreeMap::new(),
            other: BTreeSet::new(),
            dirs: BTreeSet::new(),
        };
        for (path, text) in files {
            let mut dir = *path;
            while let Some((parent, _)) = dir.rsplit_once('/') {
                repo.dirs.insert(parent.to_string());
                dir = parent;
            }
            repo.files.insert(path.to_string(), cited_text(path, text));
        }
        repo
    }

    fn is_file(&self, path: &str) -> bool {
        self.files.contains_key(path) || self.other.contains(path)
    }

    fn is_dir(&self, path: &str) -> bool {
        self.dirs.contains(path.trim_end_matches('/'))
    }
}

/// Whether a file is read for citations: text that explains or cites, not data.
fn is_read(path: &str) -> bool {
    if path.starts_with("tests/fixtures/") {
        return false;
    }
    let ext = |e: &str| path.ends_with(e);
    match path.split('/').next() {
        Some("docs") => ext(".md"),
        Some("src") => ext(".rs"),
        Some("tests") => ext(".rs") || ext(".py"),
        Some("configs") => ext(".toml"),
        Some("scripts") => ext(".sh"),
        Some("examples") => ext(".py"),
        _ => false,
    }
}

/// What a file cites, line for line. A document, script or config cites with all its text. Rust
/// cites with its comments, and outside test code with its string literals too (an error
/// message that names a file is a citation). The strings of test code are fixtures, such as a
/// made-up repository, not citations: test code is all of tests/, a file named `tests.rs` or
/// `*_tests.rs`, and every item under a `#[cfg(…test…)]` attribute. Of a line of test code only
/// its comment is kept (from `//`), so line numbers hold.
fn cited_text(path: &str, text: &str) -> String {
    if !path.ends_with(".rs") {
        return text.to_string();
    }
    let name = path.rsplit('/').next().unwrap_or("");
    let test_file = path.starts_with("tests/") || name == "tests.rs" || name.ends_with("_tests.rs");
    // Inside a string literal: `Some(None)` for "…", `Some(Some(n))` for a raw string with n `#`.
    let mut string: Option<Option<usize>> = None;
    let mut depth = 0usize;
    // The brace depth a `#[cfg(test)]` item opened at, and whether one is about to open.
    let mut test_item: Option<usize> = None;
    let mut pending = false;
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let mut in_test = test_item.is_some();
        if string.is_none() {
            let t = line.trim_start();
            pending |= t.starts_with("#[cfg(") && t.contains("test");
        }
        let chars: Vec<(usize, char)> = line.char_indices().collect();
        let at = |k: usize| chars.get(k).map(|&(_, c)| c);
        let mut comment = None;
        let mut k = 0;
        while k < chars.len() {
            let (byte, c) = chars[k];
            match string {
                Some(None) => {
                    if c == '\\' {
                        k += 1;
                    } else if c == '"' {
                        string = None;
                    }
                }
                Some(Some(hashes)) => {
                    if c == '"' && (1..=hashes).all(|h| at(k + h) == Some('#')) {
                        string = None;
                        k += hashes;
                    }
                }
                None => match c {
                    '/' if at(k + 1) == Some('/') => {
                        comment = Some(byte);
                        break;
                    }
                    '"' => string = Some(None),
                    'r' if !k
                        .checked_sub(1)
                        .and_then(at)
                        .is_some_and(|p| p.is_alphanumeric() || p == '_') =>
                    {
                        let hashes = (1..).take_while(|&h| at(k + h) == Some('#')).count();
                        if at(k + 1 + hashes) == Some('"') {
                            string = Some(Some(hashes));
                            k += 1 + hashes;
                        }
                    }
                    // A char literal ('{', '\'', '\n'); a lifetime has no closing quote.
                    '\'' if at(k + 1) == Some('\\') => {
                        if let Some(end) = (k + 3..chars.len()).find(|&j| at(j) == Some('\'')) {
                            k = end;
                        }
                    }
                    '\'' if at(k + 2) == Some('\'') => k += 2,
                    '{' => {
                        depth += 1;
                        if pending {
                            test_item = Some(depth);
                            pending = false;
                            in_test = true;
                        }
                    }
                    '}' => {
                        if test_item == Some(depth) {
                            test_item = None;
                        }
                        depth = depth.saturating_sub(1);
                    }
                    ';' if pending => pending = false,
                    _ => {}
                },
            }
            k += 1;
        }
        if test_file || in_test {
            out.push_str(comment.map_or("", |c| &line[c..]));
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    out
}

fn is_markdown(path: &str) -> bool {
    path.ends_with(".md")
}

/// A character that can be part of a cited path.
fn is_path_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '/' | '-')
}

/// The repository paths cited on a line, in order, with their byte offsets: a run of path
/// characters that starts at a root (`src/`, `docs/`, …) not glued to a word before it, less
/// a sentence's final dots. Only paths that end in an extension or `/` are returned: `src/cmd`
/// followed by `*` or prose is too vague to check.
fn cited_paths(line: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < line.len() {
        let rest = &line[i..];
        let glued = line[..i].chars().next_back().is_some_and(is_path_char);
        let at_root = ROOTS
            .iter()
            .any(|r| rest.starts_with(r) && rest[r.len()..].starts_with('/'));
        if glued || !at_root {
            i += rest.chars().next().map_or(1, char::len_utf8);
            continue;
        }
        let len = rest.find(|c: char| !is_path_char(c)).unwrap_or(rest.len());
        let path = rest[..len].trim_end_matches('.');
        let last = path.rsplit('/').next().unwrap_or("");
        let has_ext = last
            .rsplit_once('.')
            .is_some_and(|(stem, ext)| !stem.is_empty() && !ext.is_empty());
        if path.ends_with('/') || has_ext {
            out.push((i, path.to_string()));
        }
        i += len.max(1);
    }
    out
}

/// The relative Markdown link targets on a line (`[x](target)` and `![x](target)`), with the
/// byte offset of each target; web and mail links are left out.
fn markdown_links(line: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(k) = line[from..].find("](") {
        let start = from + k + 2;
        let Some(len) = line[start..].find(')') else {
            break;
        };
        let target = line[start..start + len].trim();
        let web = ["http://", "https://", "mailto:"]
            .iter()
            .any(|p| target.starts_with(p));
        if !web && !target.is_empty() && !target.contains(' ') {
            out.push((start, target.to_string()));
        }
        from = start + len;
    }
    out
}

/// `target` (a link in the file `from`) as a repository path: relative to `from`'s directory,
/// with `.` and `..` resolved. `None` if it climbs out of the repository.
fn resolve(from: &str, target: &str) -> Option<String> {
    let mut parts: Vec<&str> = from.split('/').collect();
    parts.pop();
    for part in target.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                parts.pop()?;
            }
            p => parts.push(p),
        }
    }
    Some(parts.join("/"))
}

/// The section numbers a document's headings carry: `## 3. Title` → "3", `### 3.4 Title` →
/// "3.4", `## §5a Title` and `### 5a. Title` → "5a".
fn sections(text: &str) -> BTreeSet<String> {
    headings(text)
        .filter_map(|h| {
            let h = h.strip_prefix('§').unwrap_or(h);
            let (number, len) = section_number(h)?;
            let after = h[len..].chars().next();
            matches!(after, None | Some('.' | ' ')).then_some(number)
        })
        .collect()
}

/// The text of every Markdown heading, outside fenced code.
fn headings(text: &str) -> impl Iterator<Item = &str> {
    let mut fenced = false;
    text.lines().filter_map(move |line| {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        }
        if fenced {
            return None;
        }
        let rest = line.trim_start_matches('#');
        let level = line.len() - rest.len();
        ((1..=6).contains(&level) && rest.starts_with(' ')).then_some(rest.trim())
    })
}

/// The anchors GitHub gives a document's headings: lower case, punctuation dropped, spaces as
/// hyphens, a repeated heading suffixed `-1`, `-2`, ….
fn anchors(text: &str) -> BTreeSet<String> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut out = BTreeSet::new();
    for h in headings(text) {
        let slug: String = h
            .to_lowercase()
            .chars()
            .filter(|c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
            .map(|c| if c == ' ' { '-' } else { c })
            .collect();
        let n = seen.entry(slug.clone()).or_insert(0);
        out.insert(if *n == 0 {
            slug.clone()
        } else {
            format!("{slug}-{n}")
        });
        *n += 1;
    }
    out
}

/// A section number at the start of `s` (`3`, `3.4`, `5a`, `10`) and its length in bytes.
fn section_number(s: &str) -> Option<(String, usize)> {
    let b = s.as_bytes();
    let mut i = 0;
    while i < b.len() && b[i].is_ascii_digit() {
        i += 1;
    }
    if i == 0 {
        return None;
    }
    if i < b.len()
        && b[i].is_ascii_lowercase()
        && !b.get(i + 1).is_some_and(u8::is_ascii_alphabetic)
    {
        i += 1;
    }
    while i + 1 < b.len() && b[i] == b'.' && b[i + 1].is_ascii_digit() {
        i += 1;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
    }
    Some((s[..i].to_string(), i))
}

/// The section numbers cited on a line, with their byte offsets: `§N.M`, `§ N`, and both ends
/// of `§N.M–N.K` and `§N–§K` (with digits for the letters).
fn cited_sections(line: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (at, _) in line.match_indices('§') {
        let mut rest = &line[at + '§'.len_utf8()..];
        rest = rest.strip_prefix(' ').unwrap_or(rest);
        let Some((number, len)) = section_number(rest) else {
            continue;
        };
        out.push((at, number));
        let tail = &rest[len..];
        let tail = tail.strip_prefix('–').or_else(|| tail.strip_prefix('-'));
        if let Some(tail) = tail {
            let tail = tail.strip_prefix('§').unwrap_or(tail);
            if let Some((end, _)) = section_number(tail) {
                out.push((at, end));
            }
        }
    }
    out
}

/// The document a source file's leading comment names: the first `docs/….md` in its opening
/// `//!` lines (Rust) or `#` lines (configs, scripts, Python), for the bare `§N` below it.
fn module_document(path: &str, text: &str) -> Option<String> {
    let marker = if path.ends_with(".rs") { "//!" } else { "#" };
    text.lines()
        .skip_while(|l| l.starts_with("#!"))
        .take_while(|l| l.trim_start().starts_with(marker) || l.trim().is_empty())
        .flat_map(cited_paths)
        .map(|(_, p)| p)
        .find(|p| p.starts_with("docs/") && p.ends_with(".md"))
}

/// One problem: where it is cited, and what is wrong.
fn problem(path: &str, line: usize, what: String) -> String {
    format!("{path}:{line}: {what}")
}

/// Every cited repository path exists.
fn check_paths(repo: &Repo) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in &repo.files {
        for (n, line) in text.lines().enumerate() {
            for (_, cited) in cited_paths(line) {
                // `tests/fixtures/v0.1.0` is a directory with a dot in its name.
                let ok = repo.is_dir(&cited) || (!cited.ends_with('/') && repo.is_file(&cited));
                if !ok {
                    let kind = if cited.ends_with('/') {
                        "directory"
                    } else {
                        "file"
                    };
                    out.push(problem(
                        path,
                        n + 1,
                        format!("cites `{cited}`, no such {kind}"),
                    ));
                }
            }
        }
    }
    out
}

/// Every `§` reference names a numbered heading of its document, and every heading cited by
/// name exists.
fn check_sections(repo: &Repo) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in &repo.files {
        let markdown = is_markdown(path);
        let default = if markdown {
            path.starts_with("docs/").then(|| path.clone())
        } else {
            module_document(path, text)
        };
        // In Markdown, the document cited at the very end of the previous line, for a `§` that a
        // line break split from it.
        let mut wrapped: Option<String> = None;
        for (n, line) in text.lines().enumerate() {
            let mut documents: Vec<(usize, String)> = cited_paths(line)
                .into_iter()
                .filter(|(_, p)| p.starts_with("docs/") && p.ends_with(".md"))
                .map(|(at, p)| (at + p.len(), p))
                .collect();
            if markdown {
                for (at, link) in markdown_links(line) {
                    let file = link.split('#').next().unwrap_or("");
                    if file.ends_with(".md") {
                        if let Some(p) = resolve(path, file) {
                            documents.push((at + link.len(), p));
                        }
                    }
                }
            }
            documents.sort();
            for (at, number) in cited_sections(line) {
                let document = documents
                    .iter()
                    .rev()
                    .find(|(end, _)| *end <= at)
                    .map(|(_, p)| p.clone())
                    .or_else(|| wrapped.clone())
                    .or_else(|| default.clone());
                let Some(document) = document else {
                    out.push(problem(
                        path,
                        n + 1,
                        format!("cites §{number} but names no document for it"),
                    ));
                    continue;
                };
                match repo.files.get(&document) {
                    None => out.push(problem(
                        path,
                        n + 1,
                        format!("cites {document} §{number}, and there is no {document}"),
                    )),
                    Some(doc) if !sections(doc).contains(&number) => out.push(problem(
                        path,
                        n + 1,
                        format!("cites {document} §{number}, which has no section {number}"),
                    )),
                    Some(_) => {}
                }
            }
            for (at, cited) in cited_paths(line) {
                let Some(doc) = repo.files.get(&cited).filter(|_| is_markdown(&cited)) else {
                    continue;
                };
                let after = &line[at + cited.len()..];
                let after = after.strip_prefix('`').unwrap_or(after);
                let Some(quoted) = after.strip_prefix(", \"") else {
                    continue;
                };
                let Some((title, _)) = quoted.split_once('"') else {
                    continue;
                };
                let lower = title.to_lowercase();
                if !headings(doc).any(|h| h.to_lowercase().contains(&lower)) {
                    out.push(problem(
                        path,
                        n + 1,
                        format!("cites {cited}, \"{title}\", which has no such heading"),
                    ));
                }
            }
            let ends_with_document = |(end, _): &&(usize, String)| {
                line[*end..]
                    .chars()
                    .all(|c| matches!(c, '`' | ')' | ']' | ' '))
            };
            wrapped = documents
                .last()
                .filter(ends_with_document)
                .map(|(_, p)| p.clone())
                .filter(|_| markdown);
        }
    }
    out
}

/// Every relative Markdown link resolves, and its anchor names a heading of its target.
fn check_links(repo: &Repo) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in repo.files.iter().filter(|(p, _)| is_markdown(p)) {
        for (n, line) in text.lines().enumerate() {
            for (_, link) in markdown_links(line) {
                let (file, anchor) = match link.split_once('#') {
                    Some((f, a)) => (f, Some(a)),
                    None => (link.as_str(), None),
                };
                let target = if file.is_empty() {
                    Some(path.clone())
                } else {
                    resolve(path, file)
                };
                let Some(target) = target.filter(|t| repo.is_file(t) || repo.is_dir(t)) else {
                    out.push(problem(
                        path,
                        n + 1,
                        format!("links `{link}`, which does not exist"),
                    ));
                    continue;
                };
                let Some(anchor) = anchor else {
                    continue;
                };
                let has = repo
                    .files
                    .get(&target)
                    .filter(|_| is_markdown(&target))
                    .is_some_and(|doc| anchors(doc).contains(anchor));
                if !has {
                    out.push(problem(
                        path,
                        n + 1,
                        format!("links `{link}`: {target} has no heading #{anchor}"),
                    ));
                }
            }
        }
    }
    out
}

/// A generated file copied into a page between `<!-- name -->` and `<!-- /name -->` (name
/// relative to the page) is copied unchanged.
fn check_copies(repo: &Repo) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in repo.files.iter().filter(|(p, _)| is_markdown(p)) {
        let lines: Vec<&str> = text.lines().collect();
        for (n, line) in lines.iter().enumerate() {
            let Some(name) = line
                .trim()
                .strip_prefix("<!-- ")
                .and_then(|l| l.strip_suffix(" -->"))
                .filter(|name| !name.starts_with('/') && name.ends_with(".md"))
            else {
                continue;
            };
            let close = format!("<!-- /{name} -->");
            let Some(end) = lines[n + 1..].iter().position(|l| l.trim() == close) else {
                out.push(problem(
                    path,
                    n + 1,
                    format!("opens a copy of {name} and never closes it"),
                ));
                continue;
            };
            let copy = lines[n + 1..n + 1 + end].join("\n");
            let source = resolve(path, name).and_then(|p| repo.files.get(&p));
            match source {
                None => out.push(problem(
                    path,
                    n + 1,
                    format!("copies {name}, which does not exist"),
                )),
                Some(source) if source.trim() != copy.trim() => out.push(problem(
                    path,
                    n + 1,
                    format!("copies {name}, but the copy differs from the file; paste it again"),
                )),
                Some(_) => {}
            }
        }
    }
    out
}

/// docs/README.md links every page under docs/; README.md is a front page; `.ci/run` runs the
/// README's test command.
fn check_front(repo: &Repo) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(index) = repo.files.get("docs/README.md") {
        let linked: BTreeSet<String> = index
            .lines()
            .flat_map(markdown_links)
            .filter_map(|(_, l)| resolve("docs/README.md", l.split('#').next().unwrap_or("")))
            .collect();
        for page in repo.files.keys() {
            let indexed = !page.starts_with("docs/") || !is_markdown(page) || linked.contains(page);
            if !indexed && page != "docs/README.md" {
                out.push(problem(
                    "docs/README.md",
                    1,
                    format!("does not link {page}"),
                ));
            }
        }
    }
    if let Some(readme) = repo.files.get("README.md") {
        let lines = readme.lines().count();
        if lines > README_MAX_LINES {
            out.push(problem(
                "README.md",
                lines,
                format!("is {lines} lines; a front page has at most {README_MAX_LINES}: move detail to docs/"),
            ));
        }
        if let Some(ci) = repo.files.get(".ci/run") {
            let last = ci
                .lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("");
            if !readme.lines().any(|l| l.trim() == last.trim()) {
                out.push(problem(
                    ".ci/run",
                    ci.lines().count(),
                    format!("ends with `{last}`, which is not a line of README.md (the README's test command)"),
                ));
            }
            // What CI installs before the test command, the README's set-up command installs
            // too, so that the test command passes right after it.
            let readme_installs: BTreeSet<&str> = installs(readme).map(|(_, p)| p).collect();
            for (n, package) in installs(ci) {
                if !readme_installs.contains(package) {
                    out.push(problem(
                        ".ci/run",
                        n,
                        format!("installs `{package}`, which the README's set-up command does not"),
                    ));
                }
            }
        }
    }
    out
}

/// The packages a script or page installs with `apt-get install` or `pip install`, with the
/// line of each (a command continued with `\` counts from its first line). Flags, and a
/// `&&` that ends the install, are left out.
fn installs(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let mut continued: Option<usize> = None;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with('#') {
            continue;
        }
        let start = continued.unwrap_or(n + 1);
        let mut words = line.split_whitespace().peekable();
        let mut installing = continued.is_some();
        while let Some(word) = words.next() {
            if word == "install" {
                installing = true;
            } else if word == "&&" || word == ";" {
                installing = false;
            } else if installing && !word.starts_with('-') && word != "\\" {
                out.push((start, word.trim_matches('\'')));
            }
            if words.peek().is_none() {
                continued = (installing && word == "\\").then_some(start);
            }
        }
        if line.trim().is_empty() {
            continued = None;
        }
    }
    out.into_iter()
}

fn assert_none(what: &str, problems: Vec<String>) {
    assert!(
        problems.is_empty(),
        "{} {what}:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn cited_paths_exist() {
    assert_none("cited paths do not exist", check_paths(&Repo::load()));
}

#[test]
fn section_references_resolve() {
    assert_none("§ references do not resolve", check_sections(&Repo::load()));
}

#[test]
fn markdown_links_resolve() {
    assert_none("Markdown links do not resolve", check_links(&Repo::load()));
}

#[test]
fn generated_copies_match() {
    assert_none(
        "copies differ from their files",
        check_copies(&Repo::load()),
    );
}

#[test]
fn index_front_page_and_ci_agree() {
    assert_none("front-page problems", check_front(&Repo::load()));
}

#[test]
fn paths_can_fail() {
    let repo = Repo::of(&[
        (
            "src/lib.rs",
            "//! See `src/gone.rs`, src/lib.rs, docs/ and runs/<run>/x.csv.\n",
        ),
        (
            "docs/a.md",
            "# A\n\nThe code is in src/lib.rs and src/nowhere/.\n",
        ),
        (
            "src/m.rs",
            concat!(
                "fn f() -> &'static str { \"see src/m2.rs\" } // '{' in a comment\n",
                "#[cfg(test)]\n",
                "mod tests {\n",
                "    const FIXTURE: &str = \"src/fake.rs\"; // but src/gone2.rs\n",
                "    const RAW: &str = r#\"src/fake2.rs \"quoted\" \"#;\n",
                "    fn g() { let c = '{'; }\n",
                "}\n",
                "const AFTER: &str = \"src/after.rs\";\n",
            ),
        ),
        (
            "tests/t.rs",
            "// src/t_gone.rs\nconst F: &str = \"src/t_fake.rs\";\n",
        ),
    ]);
    assert_eq!(
        check_paths(&repo),
        [
            "docs/a.md:3: cites `src/nowhere/`, no such directory",
            "src/lib.rs:1: cites `src/gone.rs`, no such file",
            "src/m.rs:1: cites `src/m2.rs`, no such file",
            "src/m.rs:4: cites `src/gone2.rs`, no such file",
            "src/m.rs:8: cites `src/after.rs`, no such file",
            "tests/t.rs:1: cites `src/t_gone.rs`, no such file",
        ]
    );
}

#[test]
fn sections_can_fail() {
    let doc = "# X\n\n## 1. One\n\n### 1.2 Two\n\n## §5a Five\n\n## Curves across seeds\n";
    let repo = Repo::of(&[
        ("docs/x.md", doc),
        (
            "src/m.rs",
            "//! Follows `docs/x.md` §1.\n/// §1.2, §5a and §1.3.\nfn f() {} // docs/y.md §2\n",
        ),
        ("src/n.rs", "//! No document.\n/// §4\n"),
        ("configs/c.toml", "# docs/x.md\nkey = 1 # §2\n"),
        (
            "README.md",
            "See [x](docs/x.md) §1, and docs/x.md\n§5a, §1.2–1.3, (docs/x.md, \"Curves across seeds\") and\n(docs/x.md, \"Gone\").\n\n§1\n",
        ),
        ("docs/y.md", "# Y\n\n## 1. One\n\nAs §1, not §2 (docs/x.md §5a).\n"),
    ]);
    assert_eq!(
        check_sections(&repo),
        [
            "README.md:2: cites docs/x.md §1.3, which has no section 1.3",
            "README.md:3: cites docs/x.md, \"Gone\", which has no such heading",
            "README.md:5: cites §1 but names no document for it",
            "configs/c.toml:2: cites docs/x.md §2, which has no section 2",
            "docs/y.md:5: cites docs/y.md §2, which has no section 2",
            "src/m.rs:2: cites docs/x.md §1.3, which has no section 1.3",
            "src/m.rs:3: cites docs/y.md §2, which has no section 2",
            "src/n.rs:2: cites §4 but names no document for it",
        ]
    );
}

#[test]
fn links_can_fail() {
    let repo = Repo::of(&[
        (
            "docs/README.md",
            "# Docs\n\n[a](a.md), [b](b.md), [top](../README.md#walker)\n",
        ),
        (
            "docs/a.md",
            "# A page\n\n## 2. It's here\n\n[self](#2-its-here) [bad](#nope) ![i](img.svg)\n",
        ),
        (
            "README.md",
            "# walker\n\n[a](docs/a.md#a-page) [web](https://example.com/x)\n",
        ),
    ]);
    assert_eq!(
        check_links(&repo),
        [
            "docs/README.md:3: links `b.md`, which does not exist",
            "docs/a.md:5: links `#nope`: docs/a.md has no heading #nope",
            "docs/a.md:5: links `img.svg`, which does not exist",
        ]
    );
}

#[test]
fn copies_and_front_page_can_fail() {
    let long = "line\n".repeat(README_MAX_LINES + 1);
    let repo = Repo::of(&[
        ("docs/README.md", "# Docs\n\n[t](t.md)\n"),
        ("docs/t.md", "| a |\n|---|\n| 1 |\n"),
        (
            "docs/p.md",
            "# P\n\n<!-- t.md -->\n| a |\n|---|\n| 2 |\n<!-- /t.md -->\n",
        ),
        (
            "README.md",
            &(long + "    apt-get install -y x && pip install --quiet 'p[q]' && cargo run\n"),
        ),
        (
            ".ci/run",
            "apt-get install -y x \\\n    y\npip install 'p[q]' z\ncargo test\n",
        ),
    ]);
    assert_eq!(
        check_copies(&repo),
        ["docs/p.md:3: copies t.md, but the copy differs from the file; paste it again"]
    );
    assert_eq!(
        check_front(&repo),
        [
            "docs/README.md:1: does not link docs/p.md".to_string(),
            format!(
                "README.md:{n}: is {n} lines; a front page has at most {README_MAX_LINES}: move detail to docs/",
                n = README_MAX_LINES + 2
            ),
            ".ci/run:4: ends with `cargo test`, which is not a line of README.md (the README's test command)"
                .to_string(),
            ".ci/run:1: installs `y`, which the README's set-up command does not".to_string(),
            ".ci/run:3: installs `z`, which the README's set-up command does not".to_string(),
        ]
    );
}
