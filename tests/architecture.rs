//! The map in ARCHITECTURE.md, checked against the code.
//!
//! Every `crate::`, `super::` and child-module path in `src/` (in `use` statements and inline) is
//! resolved to the file that defines it, following `pub use` re-exports. The test fails when:
//! - a file belongs to no row of the module table;
//! - a file imports a module its row's "may import" column does not name;
//! - two files, or two top-level modules, import each other (directly or around a loop).
//!
//! The checker reads text, not the compiler's view: it strips comments and string literals and
//! tracks inline `mod name { .. }` blocks so that `super::` inside `mod tests` means the file itself.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A source file: its module path (`session::control_loop`; `""` for the crate root) and text.
struct SourceFile {
    module: String,
    path: String,
    text: String,
}

/// One row of the module table: the module it covers and what it may import.
#[derive(Debug)]
struct Row {
    module: String,
    may_import: Vec<String>,
    everything: bool,
}

/// A reference from one file to a path in the crate.
#[derive(Debug, Clone)]
struct Reference {
    /// Absolute segments, without `crate`.
    segments: Vec<String>,
    /// A `pub use` of something the file's own module contains: a facade, not a dependency.
    facade: bool,
    line: usize,
}

#[derive(Debug, Default)]
struct Findings {
    unmapped: Vec<String>,
    forbidden: Vec<String>,
    file_cycles: Vec<Vec<String>>,
    module_cycles: Vec<Vec<String>>,
}

impl Findings {
    fn is_clean(&self) -> bool {
        self.unmapped.is_empty()
            && self.forbidden.is_empty()
            && self.file_cycles.is_empty()
            && self.module_cycles.is_empty()
    }

    fn report(&self) -> String {
        let mut out = String::new();
        for u in &self.unmapped {
            out += &format!("no row in ARCHITECTURE.md's module table covers {u}\n");
        }
        for f in &self.forbidden {
            out += &format!("{f}\n");
        }
        for c in &self.file_cycles {
            out += &format!("files import each other: {}\n", c.join(" -> "));
        }
        for c in &self.module_cycles {
            out += &format!("top-level modules import each other: {}\n", c.join(" -> "));
        }
        out
    }
}

// ---------------------------------------------------------------- the module table

/// Reads the rows of the table under "## Modules": the first backticked name of the first column
/// is the module, every backticked name of the third column is allowed ("everything" allows all).
fn parse_table(markdown: &str) -> Vec<Row> {
    let mut rows = Vec::new();
    let mut in_modules = false;
    for line in markdown.lines() {
        if line.starts_with("## ") {
            in_modules = line.trim() == "## Modules";
            continue;
        }
        if !in_modules || !line.starts_with('|') {
            continue;
        }
        let cells: Vec<&str> = line.trim().trim_matches('|').split('|').map(str::trim).collect();
        if cells.len() < 3 || cells[0] == "module" || cells[0].starts_with("---") {
            continue;
        }
        let Some(module) = backticked(cells[0]).into_iter().next() else { continue };
        let allowed = cells[2];
        rows.push(Row {
            module,
            may_import: backticked(allowed),
            everything: allowed.trim_start().starts_with("everything"),
        });
    }
    rows
}

fn backticked(cell: &str) -> Vec<String> {
    cell.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

/// The row covering a module: the longest row name that is the module or one of its parents.
fn row_of<'a>(rows: &'a [Row], module: &str) -> Option<&'a Row> {
    rows.iter().filter(|r| within(module, &r.module)).max_by_key(|r| r.module.len())
}

/// `module` is `parent` or lies inside it.
fn within(module: &str, parent: &str) -> bool {
    module == parent || (module.starts_with(parent) && module[parent.len()..].starts_with("::"))
}

// ---------------------------------------------------------------- reading source

/// The text with comments and the contents of string and char literals blanked (lengths and
/// newlines kept, so line numbers still hold).
fn strip(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let blank = |out: &mut Vec<u8>, c: u8| out.push(if c == b'\n' { b'\n' } else { b' ' });
    while i < b.len() {
        let c = b[i];
        if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                    depth += 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                    depth -= 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
        } else if c == b'r'
            && matches!(b.get(i + 1), Some(b'"') | Some(b'#'))
            && !ident_byte(b.get(i.wrapping_sub(1)).copied())
        {
            // raw string r"..." or r#"..."#
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&b'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&b'"') {
                out.push(c);
                i += 1;
                continue;
            }
            out.extend(std::iter::repeat_n(b' ', j + 1 - i));
            i = j + 1;
            loop {
                if i >= b.len() {
                    break;
                }
                if b[i] == b'"' && (0..hashes).all(|k| b.get(i + 1 + k) == Some(&b'#')) {
                    out.extend(std::iter::repeat_n(b' ', 1 + hashes));
                    i += 1 + hashes;
                    break;
                }
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == b'"' {
            out.push(b' ');
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    blank(&mut out, b[i]);
                    i += 1;
                }
                if i < b.len() {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
            out.push(b' ');
            i += 1;
        } else if c == b'\'' {
            // a char literal ('x', '\n', '\u{..}'), or a lifetime, which stays
            let end = if b.get(i + 1) == Some(&b'\\') {
                (i + 2..b.len().min(i + 12)).find(|&j| b[j] == b'\'')
            } else {
                let ch_len = std::str::from_utf8(&b[i + 1..b.len().min(i + 5)])
                    .ok()
                    .or_else(|| text.get(i + 1..).map(|s| &s[..s.len().min(4)]))
                    .and_then(|s| s.chars().next())
                    .map_or(1, char::len_utf8);
                (b.get(i + 1 + ch_len) == Some(&b'\'')).then_some(i + 1 + ch_len)
            };
            match end {
                Some(e) => {
                    out.extend(std::iter::repeat_n(b' ', e + 1 - i));
                    i = e + 1;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn ident_byte(c: Option<u8>) -> bool {
    c.is_some_and(|c| c.is_ascii_alphanumeric() || c == b'_')
}

/// Expands one `use` tree (`a::{b, c::{d as e}, self}`) into full paths, each as segments.
fn expand_use_tree(tree: &str) -> Vec<Vec<String>> {
    fn go(prefix: &[String], tree: &str, out: &mut Vec<Vec<String>>) {
        let tree = tree.trim();
        if tree.is_empty() {
            return;
        }
        if let Some(open) = tree.find('{') {
            let head: Vec<String> = segments(&tree[..open]);
            let inner = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
            let mut base = prefix.to_vec();
            base.extend(head);
            for part in split_top_level(inner) {
                go(&base, part, out);
            }
        } else {
            let tree = tree.split(" as ").next().unwrap_or(tree);
            let mut path = prefix.to_vec();
            for s in segments(tree) {
                if s != "self" || path.is_empty() {
                    path.push(s);
                }
            }
            out.push(path);
        }
    }
    fn segments(s: &str) -> Vec<String> {
        s.split("::").map(str::trim).filter(|s| !s.is_empty()).map(str::to_string).collect()
    }
    let mut out = Vec::new();
    go(&[], tree, &mut out);
    out
}

fn split_top_level(s: &str) -> Vec<&str> {
    let (mut depth, mut start, mut parts) = (0, 0, Vec::new());
    for (i, c) in s.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&s[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&s[start..]);
    parts
}

/// The references of one file, with the inline module each sits in (relative to the file).
fn references(file: &SourceFile, modules: &BTreeSet<String>) -> Vec<Reference> {
    let code = strip(&file.text);
    let bytes = code.as_bytes();
    let line_of = |pos: usize| code[..pos].bytes().filter(|&c| c == b'\n').count() + 1;
    // Inline modules: (module path, closing brace depth).
    let mut scope: Vec<(String, i32)> = vec![(file.module.clone(), -1)];
    let mut depth = 0i32;
    let mut refs = Vec::new();
    let mut i = 0;
    let word_at = |i: usize, w: &str| {
        code[i..].starts_with(w)
            && !ident_byte(i.checked_sub(1).map(|j| bytes[j]))
            && !ident_byte(bytes.get(i + w.len()).copied())
    };
    while i < bytes.len() {
        let c = bytes[i];
        if c == b'{' {
            depth += 1;
            i += 1;
            continue;
        }
        if c == b'}' {
            depth -= 1;
            if scope.len() > 1 && scope.last().unwrap().1 == depth {
                scope.pop();
            }
            i += 1;
            continue;
        }
        let here = scope.last().unwrap().0.clone();
        if word_at(i, "mod") {
            // `mod name {` opens an inline module; `mod name;` declares a file
            let rest = &code[i + 3..];
            let name: String = rest.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            let after = rest.trim_start()[name.len()..].trim_start();
            if !name.is_empty() && after.starts_with('{') {
                scope.push((join(&here, &name), depth));
            }
            i += 3;
            continue;
        }
        if word_at(i, "use") {
            let end = code[i..].find(';').map_or(bytes.len(), |e| i + e);
            let before = code[..i].trim_end();
            let is_pub = before.ends_with("pub")
                || before.ends_with(')')
                    && before.rsplit("pub").next().is_some_and(|t| t.trim_start().starts_with('('));
            for path in expand_use_tree(&code[i + 3..end]) {
                if let Some(abs) = absolute(&path, &here, modules, true) {
                    let facade = is_pub && within(&abs.join("::"), &here);
                    refs.push(Reference { segments: abs, facade, line: line_of(i) });
                }
            }
            i = end;
            continue;
        }
        if word_at(i, "crate") || word_at(i, "super") || word_at(i, "self") {
            let len = code[i..]
                .char_indices()
                .find(|&(_, ch)| !(ch.is_alphanumeric() || ch == '_' || ch == ':'))
                .map_or(code.len() - i, |(k, _)| k);
            let path: Vec<String> =
                code[i..i + len].split("::").filter(|s| !s.is_empty()).map(str::to_string).collect();
            if path.len() > 1
                && let Some(abs) = absolute(&path, &here, modules, false)
            {
                refs.push(Reference { segments: abs, facade: false, line: line_of(i) });
            }
            i += len.max(1);
            continue;
        }
        i += 1;
    }
    refs
}

fn join(module: &str, name: &str) -> String {
    if module.is_empty() { name.to_string() } else { format!("{module}::{name}") }
}

/// A path as written in `module`, made absolute; `None` for other crates.
fn absolute(path: &[String], module: &str, modules: &BTreeSet<String>, in_use: bool) -> Option<Vec<String>> {
    let mut base: Vec<String> =
        if module.is_empty() { Vec::new() } else { module.split("::").map(str::to_string).collect() };
    let mut rest = path;
    match rest.first().map(String::as_str) {
        Some("crate") => {
            base.clear();
            rest = &rest[1..];
        }
        Some("super") | Some("self") => {
            while let Some(s) = rest.first().map(String::as_str) {
                match s {
                    "super" => {
                        base.pop();
                    }
                    "self" => {}
                    _ => break,
                }
                rest = &rest[1..];
            }
        }
        Some(first) if in_use => {
            // 2018 paths: a child module of the current one, else another crate
            if !modules.contains(&join(module, first)) {
                return None;
            }
        }
        _ => return None,
    }
    base.extend(rest.iter().cloned());
    Some(base)
}

// ---------------------------------------------------------------- resolution

struct Crate {
    files: Vec<SourceFile>,
    modules: BTreeSet<String>,
    /// Per module: name -> absolute path it re-exports; and glob re-exports.
    reexports: BTreeMap<String, BTreeMap<String, Vec<String>>>,
    globs: BTreeMap<String, Vec<String>>,
}

impl Crate {
    fn new(files: Vec<SourceFile>) -> Crate {
        let modules: BTreeSet<String> = files.iter().map(|f| f.module.clone()).collect();
        let mut reexports: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
        let mut globs: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for f in &files {
            let code = strip(&f.text);
            for stmt in code.split(';') {
                let s = stmt.trim();
                let Some(tree) = s.strip_prefix("pub use ").or_else(|| s.strip_prefix("pub(crate) use ")) else {
                    continue;
                };
                for (path, alias) in expand_use_tree(tree).into_iter().zip(aliases(tree)) {
                    let Some(abs) = absolute(&path, &f.module, &modules, true) else { continue };
                    if path.last().map(String::as_str) == Some("*") {
                        globs.entry(f.module.clone()).or_default().push(abs[..abs.len() - 1].join("::"));
                    } else {
                        let name = alias.unwrap_or_else(|| abs.last().cloned().unwrap_or_default());
                        reexports.entry(f.module.clone()).or_default().insert(name, abs);
                    }
                }
            }
        }
        Crate { files, modules, reexports, globs }
    }

    /// The module whose file defines what `segments` names, following re-exports.
    fn resolve(&self, segments: &[String], hops: usize) -> String {
        let mut module = String::new();
        let mut k = 0;
        while k < segments.len() && self.modules.contains(&join(&module, &segments[k])) {
            module = join(&module, &segments[k]);
            k += 1;
        }
        if hops > 8 || k == segments.len() {
            return module;
        }
        let name = &segments[k];
        if let Some(target) = self.reexports.get(&module).and_then(|m| m.get(name)) {
            let mut next = target.clone();
            next.extend(segments[k + 1..].iter().cloned());
            return self.resolve(&next, hops + 1);
        }
        for glob in self.globs.get(&module).into_iter().flatten() {
            if self.defines(glob, name) {
                return glob.clone();
            }
        }
        module
    }

    fn defines(&self, module: &str, name: &str) -> bool {
        let Some(file) = self.files.iter().find(|f| f.module == module) else { return false };
        let code = strip(&file.text);
        ["struct", "enum", "fn", "const", "static", "trait", "type", "mod"].iter().any(|kw| {
            code.contains(&format!("{kw} {name} "))
                || code.contains(&format!("{kw} {name}("))
                || code.contains(&format!("{kw} {name}<"))
                || code.contains(&format!("{kw} {name};"))
                || code.contains(&format!("{kw} {name}:"))
        })
    }
}

/// The alias of each leaf of a use tree, in `expand_use_tree`'s order.
fn aliases(tree: &str) -> Vec<Option<String>> {
    let mut out = Vec::new();
    let leaves = {
        let mut v = Vec::new();
        fn leaves<'a>(t: &'a str, v: &mut Vec<&'a str>) {
            match t.find('{') {
                Some(open) => {
                    for p in split_top_level(&t[open + 1..t.rfind('}').unwrap_or(t.len())]) {
                        if !p.trim().is_empty() {
                            leaves(p, v);
                        }
                    }
                }
                None => v.push(t),
            }
        }
        leaves(tree, &mut v);
        v
    };
    for leaf in leaves {
        out.push(leaf.split(" as ").nth(1).map(|a| a.trim().to_string()));
    }
    out
}

// ---------------------------------------------------------------- the check

fn check(files: Vec<SourceFile>, table: &str) -> Findings {
    let rows = parse_table(table);
    let krate = Crate::new(files);
    let mut findings = Findings::default();
    let mut file_edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut module_edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for file in &krate.files {
        if file.module.is_empty() {
            continue; // lib.rs: module declarations only
        }
        let Some(row) = row_of(&rows, &file.module) else {
            findings.unmapped.push(format!("{} ({})", file.module, file.path));
            continue;
        };
        for r in references(file, &krate.modules) {
            let target = krate.resolve(&r.segments, 0);
            if target.is_empty() || within(&target, &file.module) {
                continue;
            }
            let allowed =
                row.everything || within(&target, &row.module) || row.may_import.iter().any(|m| within(&target, m));
            if !allowed {
                findings.forbidden.push(format!(
                    "{}:{}: `{}` imports `{}`, which its row (`{}`) does not allow",
                    file.path,
                    r.line,
                    file.module,
                    r.segments.join("::"),
                    row.module
                ));
            }
            if !r.facade {
                file_edges.entry(file.module.clone()).or_default().insert(target.clone());
                let (from_top, to_top) = (top(&file.module), top(&target));
                if from_top != to_top {
                    module_edges.entry(from_top.to_string()).or_default().insert(to_top.to_string());
                }
            }
        }
    }
    findings.file_cycles = cycles(&file_edges);
    findings.module_cycles = cycles(&module_edges);
    findings
}

fn top(module: &str) -> &str {
    module.split("::").next().unwrap_or(module)
}

/// One cycle for every strongly connected group of more than one node (Tarjan), as a loop of names.
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let nodes: BTreeSet<&String> = edges.keys().chain(edges.values().flatten()).collect();
    let mut found = Vec::new();
    let mut done: BTreeSet<&String> = BTreeSet::new();
    for &start in &nodes {
        if done.contains(start) {
            continue;
        }
        // the nodes reachable from start that reach back to it
        let reach = |from: &String| {
            let mut seen = BTreeSet::new();
            let mut stack = vec![from.clone()];
            while let Some(n) = stack.pop() {
                for m in edges.get(&n).into_iter().flatten() {
                    if seen.insert(m.clone()) {
                        stack.push(m.clone());
                    }
                }
            }
            seen
        };
        let forward = reach(start);
        if !forward.contains(start) {
            continue;
        }
        let group: BTreeSet<&String> =
            nodes.iter().copied().filter(|n| forward.contains(*n) && reach(n).contains(start)).collect();
        done.extend(group.iter().copied());
        found.push(path_around(start, &group, edges));
    }
    found
}

/// A shortest loop from `start` back to itself inside `group`.
fn path_around(start: &String, group: &BTreeSet<&String>, edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let mut prev: BTreeMap<String, String> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([start.clone()]);
    while let Some(n) = queue.pop_front() {
        for m in edges.get(&n).into_iter().flatten() {
            if !group.contains(m) {
                continue;
            }
            if m == start {
                let mut path = vec![n.clone()];
                while let Some(p) = prev.get(path.last().unwrap()) {
                    path.push(p.clone());
                }
                path.reverse(); // start .. n
                path.push(start.clone());
                return path;
            }
            if !prev.contains_key(m) {
                prev.insert(m.clone(), n.clone());
                queue.push_back(m.clone());
            }
        }
    }
    vec![start.clone()]
}

fn crate_files(root: &Path) -> Vec<SourceFile> {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("read src") {
            let p = entry.expect("dir entry").path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "rs") {
                out.push(p);
            }
        }
    }
    let src = root.join("src");
    let mut paths = Vec::new();
    walk(&src, &mut paths);
    paths.sort();
    paths
        .into_iter()
        .filter(|p| p.file_name().is_some_and(|n| n != "main.rs") || p.parent() != Some(src.as_path()))
        .map(|p| {
            let rel = p.strip_prefix(&src).unwrap();
            let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
            let last = parts.pop().unwrap();
            let stem = last.trim_end_matches(".rs");
            if stem != "mod" && stem != "lib" {
                parts.push(stem.to_string());
            }
            SourceFile {
                module: parts.join("::"),
                path: format!("src/{}", rel.display()),
                text: std::fs::read_to_string(&p).expect("read source"),
            }
        })
        .collect()
}

#[test]
fn imports_follow_the_module_table_and_nothing_imports_in_a_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let table = std::fs::read_to_string(root.join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let files = crate_files(root);
    assert!(files.len() > 100, "found only {} source files", files.len());
    let findings = check(files, &table);
    assert!(findings.is_clean(), "ARCHITECTURE.md and the imports disagree:\n{}", findings.report());
}

// ---------------------------------------------------------------- the checker's own tests

#[cfg(test)]
mod checker {
    use super::*;

    const TABLE: &str = "\
## Modules

| module | owns | may import |
| --- | --- | --- |
| `layout` | joints | nothing of ours |
| `control` (`core`, `safety`) | the core | `layout` |
| `session` | the loop | `control`, `layout` |
| `session::live` | the console's session | `session`, `control` |
| `cli` | commands | everything |

## Decisions
| `ui` | not a row | `session` |
";

    fn file(module: &str, text: &str) -> SourceFile {
        SourceFile { module: module.into(), path: format!("src/{}.rs", module.replace("::", "/")), text: text.into() }
    }

    fn tree(extra: Vec<SourceFile>) -> Vec<SourceFile> {
        let mut files = vec![
            file("", "pub mod layout; pub mod control; pub mod session; pub mod cli;"),
            file("layout", "pub struct JointVector;"),
            file(
                "control",
                "mod core;\nmod safety;\npub use self::core::ControlCore;\npub use safety::{clamp, Limits as SafetyLimits};",
            ),
            file("control::core", "use crate::layout::JointVector;\npub struct ControlCore;"),
            file("control::safety", "use super::core::ControlCore;\npub fn clamp() {}\npub struct Limits;"),
            file("session", "pub mod live;\nuse crate::control::{ControlCore, SafetyLimits};"),
            file("session::live", "use crate::session as s;\nfn f() { let _ = crate::control::clamp(); }"),
            file("cli", "use crate::{session::live, control::ControlCore};"),
        ];
        files.extend(extra);
        files
    }

    #[test]
    fn a_tree_that_keeps_to_its_table_is_clean() {
        let f = check(tree(vec![]), TABLE);
        assert!(f.is_clean(), "{}", f.report());
    }

    #[test]
    fn a_deliberately_wrong_import_is_named_with_file_line_and_row() {
        let mut files = tree(vec![]);
        // control may import only layout
        files[4].text =
            "use super::core::ControlCore;\nuse crate::session::live;\npub fn clamp() {}\npub struct Limits;".into();
        let f = check(files, TABLE);
        assert_eq!(f.forbidden.len(), 1, "{}", f.report());
        assert!(f.forbidden[0].contains("src/control/safety.rs:2"), "{}", f.forbidden[0]);
        assert!(f.forbidden[0].contains("`session::live`"), "{}", f.forbidden[0]);
        assert!(f.forbidden[0].contains("(`control`)"), "{}", f.forbidden[0]);
    }

    #[test]
    fn an_inline_path_counts_as_much_as_a_use_line() {
        let mut files = tree(vec![]);
        files[1].text = "pub struct JointVector;\nfn f() { crate::control::clamp() }".into();
        let f = check(files, TABLE);
        assert_eq!(f.forbidden.len(), 1, "{}", f.report());
        assert!(f.forbidden[0].contains("src/layout.rs:2"), "{}", f.forbidden[0]);
    }

    #[test]
    fn comments_strings_and_test_modules_do_not_fool_it() {
        let mut files = tree(vec![]);
        files[1].text = "// use crate::session;\n/* crate::cli::x */\nconst S: &str = \"crate::session::live\";\npub struct JointVector;\n#[cfg(test)]\nmod tests {\n    use super::*;\n}".into();
        let f = check(files, TABLE);
        assert!(f.is_clean(), "{}", f.report());
    }

    #[test]
    fn a_file_no_row_covers_is_reported() {
        let f = check(tree(vec![file("viz", "pub fn show() {}")]), TABLE);
        assert_eq!(f.unmapped, vec!["viz (src/viz.rs)".to_string()], "{}", f.report());
    }

    #[test]
    fn a_cycle_between_files_is_found_through_a_reexport() {
        let mut files = tree(vec![]);
        // core -> safety (through control's re-export) and safety -> core
        files[3].text =
            "use crate::layout::JointVector;\nuse crate::control::SafetyLimits;\npub struct ControlCore;".into();
        let f = check(files, TABLE);
        assert_eq!(f.file_cycles.len(), 1, "{}", f.report());
        let cycle = &f.file_cycles[0];
        assert_eq!(cycle.first(), cycle.last());
        assert!(
            cycle.contains(&"control::core".to_string()) && cycle.contains(&"control::safety".to_string()),
            "{cycle:?}"
        );
        assert!(f.module_cycles.is_empty());
    }

    #[test]
    fn a_cycle_between_top_level_modules_is_found() {
        let mut files = tree(vec![]);
        files[1].text = "pub struct JointVector;\nuse crate::cli::run;".into();
        files[7].text = "use crate::layout::JointVector;\npub fn run() {}".into();
        let table = TABLE.replace("| joints | nothing of ours |", "| joints | `cli` |");
        let f = check(files, &table);
        assert!(f.forbidden.is_empty(), "{}", f.report());
        assert_eq!(f.module_cycles, vec![vec!["cli".to_string(), "layout".into(), "cli".into()]], "{}", f.report());
    }

    #[test]
    fn use_trees_expand_to_every_leaf() {
        let paths = expand_use_tree(" crate::{a::{b, c as d}, e, f::{self, g::h}}");
        let flat: Vec<String> = paths.iter().map(|p| p.join("::")).collect();
        assert_eq!(flat, ["crate::a::b", "crate::a::c", "crate::e", "crate::f", "crate::f::g::h"]);
    }
}
