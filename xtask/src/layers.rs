//! `cargo xtask layers`: how a crate's files depend on each other, read from its sources.
//!
//! Every `crate::` and `super::` path in a file (in `use` declarations, braces expanded, and
//! inline) points at the module file it names, or the nearest one above it. A `super::` after
//! a module written inline at the top level of a file is read from inside that module. Unit
//! tests (a `#[cfg(test)]` module, by convention at the end of its file) are left out: a test
//! may drive its module with what sits above it, as the cleaner's tests drive it in the
//! simulator. The files and those edges form a
//! graph whose strongly connected components of more than one file are import circles: code
//! that cannot be understood, tested or moved one file at a time. It also counts the public
//! items (`pub` without a restriction, against `pub(crate)` and `pub(super)`) and lists the
//! largest files. Text only: no compiler, so it runs in a second; a path spelt through a
//! re-export counts where the re-export lives, as the reader of the file sees it.

use anyhow::{Context, Result};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// What the sources say.
#[derive(Debug, Default)]
pub struct Layers {
    /// Module path (`web::users`) per file, relative to the source folder.
    pub files: BTreeMap<String, PathBuf>,
    /// Per module, the modules it names through `crate::`.
    pub edges: BTreeMap<String, BTreeSet<String>>,
    /// Import circles, each a sorted list of modules; largest first.
    pub circles: Vec<Vec<String>>,
    /// Declarations (items, fields, methods) `pub` with no restriction, and those
    /// `pub(crate)` or `pub(super)`.
    pub public: usize,
    pub restricted: usize,
    /// Lines per module, largest first.
    pub sizes: Vec<(String, usize)>,
}

/// Reads every `.rs` file under `src`.
pub fn read(src: &Path) -> Result<Layers> {
    let mut sources = BTreeMap::new();
    collect(src, src, &mut sources)?;
    let mut layers = Layers::default();
    for (module, (path, text)) in &sources {
        layers.files.insert(module.clone(), path.clone());
        layers.sizes.push((module.clone(), text.lines().count()));
        let (public, restricted) = count_pub(text);
        layers.public += public;
        layers.restricted += restricted;
    }
    for (module, (_, text)) in &sources {
        let mut to = BTreeSet::new();
        for path in paths_named(module, text) {
            if let Some(target) = owner(&path, &layers.files) {
                if &target != module && !module.starts_with(&format!("{target}::")) {
                    to.insert(target);
                }
            }
        }
        layers.edges.insert(module.clone(), to);
    }
    layers.circles = circles(&layers.edges);
    layers
        .sizes
        .sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    Ok(layers)
}

fn collect(src: &Path, dir: &Path, out: &mut BTreeMap<String, (PathBuf, String)>) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            collect(src, &path, out)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let relative = path.strip_prefix(src).unwrap_or(&path);
            out.insert(module_of(relative), (relative.to_path_buf(), text));
        }
    }
    Ok(())
}

/// `web/users.rs` → `web::users`, `web/mod.rs` → `web`, `lib.rs` → `crate`.
pub fn module_of(relative: &Path) -> String {
    let mut parts: Vec<String> = relative
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if let Some(last) = parts.last_mut() {
        *last = last.trim_end_matches(".rs").to_owned();
    }
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    if parts.is_empty() {
        "crate".to_owned()
    } else {
        parts.join("::")
    }
}

/// The module file that holds `path` (`a::b::Item`): the longest prefix that is a file.
fn owner(path: &str, files: &BTreeMap<String, PathBuf>) -> Option<String> {
    let parts: Vec<&str> = path.split("::").collect();
    (1..=parts.len())
        .rev()
        .map(|n| parts[..n].join("::"))
        .find(|prefix| files.contains_key(prefix))
}

/// Every path `text`, the source of `module`, names through `crate::` or `super::`, outside
/// comments, with `use` braces expanded and `super` resolved: absolute, without `crate::`.
pub fn paths_named(module: &str, text: &str) -> Vec<String> {
    let code: String = text
        .lines()
        .map(|line| match line.find("//") {
            Some(at) => &line[..at],
            None => line,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let code = match code.find("#[cfg(test)]\nmod ") {
        Some(at) => &code[..at],
        None => code.as_str(),
    };
    let mut here: Vec<&str> = if module == "crate" {
        Vec::new()
    } else {
        module.split("::").collect()
    };
    let inline = code
        .lines()
        .scan(0usize, |offset, line| {
            let at = *offset;
            *offset += line.len() + 1;
            Some((at, line))
        })
        .find(|(_, line)| inline_module(line))
        .map(|(at, line)| (at, line.split_whitespace().nth_back(1).unwrap_or("")));
    let mut paths = Vec::new();
    let mut at = 0;
    while let Some((found, token)) = next_token(&code[at..]) {
        let start = at + found;
        if let Some((inline_at, name)) = inline {
            if start >= inline_at && here.last() != Some(&name) && here.len() < 64 {
                here.push(name);
            }
        }
        let before = code[..start].chars().last();
        at = start + token.len();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let mut base = if token == "crate::" {
            Vec::new()
        } else {
            here[..here.len().saturating_sub(1)].to_vec()
        };
        while token == "super::" && code[at..].starts_with("super::") {
            at += "super::".len();
            base.pop();
        }
        let tree = use_tree(&code[at..]);
        expand(&base.join("::"), tree, &mut paths);
    }
    paths.retain(|p| !p.is_empty() && !p.ends_with('*'));
    paths
}

/// The next `crate::` or `super::` in `text`: where, and which.
fn next_token(text: &str) -> Option<(usize, &'static str)> {
    let krate = text.find("crate::").map(|at| (at, "crate::"));
    let parent = text.find("super::").map(|at| (at, "super::"));
    match (krate, parent) {
        (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
        (a, b) => a.or(b),
    }
}

/// `mod name {` at the start of a line: a module written inline.
fn inline_module(line: &str) -> bool {
    let words: Vec<&str> = line.split_whitespace().collect();
    matches!(
        words.as_slice(),
        ["mod", _, "{"] | ["pub", "mod", _, "{"] | ["pub(crate)", "mod", _, "{"]
    ) && !line.starts_with(' ')
}

/// The text of a path or use tree at the start of `text`: up to the first character that ends
/// it, braces matched.
fn use_tree(text: &str) -> &str {
    let mut depth = 0usize;
    for (i, c) in text.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => return &text[..i],
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return &text[..=i];
                }
            }
            c if depth == 0 && !(c.is_alphanumeric() || c == '_' || c == ':') => return &text[..i],
            _ => {}
        }
    }
    text
}

/// Expands `a::{b, c::{d, e}}` under `prefix` into `a::b`, `a::c::d`, `a::c::e`.
fn expand(prefix: &str, tree: &str, out: &mut Vec<String>) {
    let tree = tree.trim();
    let join = |head: &str| {
        let head = head.trim_end_matches("::");
        match (prefix.is_empty(), head.is_empty()) {
            (true, _) => head.to_owned(),
            (false, true) => prefix.to_owned(),
            (false, false) => format!("{prefix}::{head}"),
        }
    };
    match tree.find('{') {
        Some(open) if tree.ends_with('}') => {
            let head = join(&tree[..open]);
            for part in split_top(&tree[open + 1..tree.len() - 1]) {
                let part = part.trim();
                match part {
                    "" => {}
                    "self" => out.push(head.clone()),
                    _ => expand(&head, part, out),
                }
            }
        }
        _ => {
            // `Item as Alias`: the alias names nothing in the crate.
            let path = join(tree.split(" as ").next().unwrap_or("").trim());
            if !path.is_empty() {
                out.push(path);
            }
        }
    }
}

/// Splits at the commas outside braces.
fn split_top(text: &str) -> Vec<&str> {
    let (mut parts, mut depth, mut start) = (Vec::new(), 0usize, 0);
    for (i, c) in text.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth = depth.saturating_sub(1),
            ',' if depth == 0 => {
                parts.push(&text[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&text[start..]);
    parts
}

/// Items declared `pub` with no restriction, and restricted ones.
fn count_pub(text: &str) -> (usize, usize) {
    let (mut public, mut restricted) = (0, 0);
    for line in text.lines() {
        let line = line.trim_start();
        if line.starts_with("pub(crate)") || line.starts_with("pub(super)") {
            restricted += 1;
        } else if line.starts_with("pub ") {
            public += 1;
        }
    }
    (public, restricted)
}

/// The strongly connected components of more than one module (Tarjan's algorithm).
pub fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct Search<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: BTreeSet<&'a str>,
        found: Vec<Vec<String>>,
    }
    impl<'a> Search<'a> {
        fn visit(&mut self, node: &'a str) {
            let i = self.index.len();
            self.index.insert(node, i);
            self.low.insert(node, i);
            self.stack.push(node);
            self.on_stack.insert(node);
            let edges = self.edges;
            for next in edges.get(node).into_iter().flatten() {
                let next = next.as_str();
                if !self.index.contains_key(next) {
                    self.visit(next);
                    let low = self.low[node].min(self.low[next]);
                    self.low.insert(node, low);
                } else if self.on_stack.contains(next) {
                    let low = self.low[node].min(self.index[next]);
                    self.low.insert(node, low);
                }
            }
            if self.low[node] == self.index[node] {
                let mut component = Vec::new();
                while let Some(top) = self.stack.pop() {
                    self.on_stack.remove(top);
                    component.push(top.to_owned());
                    if top == node {
                        break;
                    }
                }
                if component.len() > 1 {
                    component.sort();
                    self.found.push(component);
                }
            }
        }
    }
    let mut search = Search {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        found: Vec::new(),
    };
    for node in edges.keys() {
        if !search.index.contains_key(node.as_str()) {
            search.visit(node);
        }
    }
    let mut found = search.found;
    found.sort_by(|a, b| b.len().cmp(&a.len()).then(a.cmp(b)));
    found
}

/// Prints what `layers` found; the last line is one summary.
pub fn report(layers: &Layers, largest: usize) {
    for (n, circle) in layers.circles.iter().enumerate() {
        println!(
            "circle {} ({} files): {}",
            n + 1,
            circle.len(),
            circle.join(", ")
        );
    }
    for (module, lines) in layers.sizes.iter().take(largest) {
        println!("{lines:>6} lines  {}", layers.files[module].display());
    }
    let edges: usize = layers.edges.values().map(BTreeSet::len).sum();
    let in_circles: usize = layers.circles.iter().map(Vec::len).sum();
    println!(
        "files {} imports {edges} circles {} files_in_circles {in_circles} largest_circle {} \
         pub_declarations {} restricted_declarations {}",
        layers.files.len(),
        layers.circles.len(),
        layers.circles.first().map_or(0, Vec::len),
        layers.public,
        layers.restricted,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn super_is_read_from_the_file_or_from_its_inline_module_and_unit_tests_are_left_out() {
        let text = "use super::openapi;\n\
                    fn f() { super::super::files::write(); }\n\
                    mod inline {\n\
                        use super::*;\n\
                        fn g() { super::super::openapi::document(); }\n\
                    }\n\
                    #[cfg(test)]\n\
                    mod tests { use crate::sim::Room; }\n";
        assert_eq!(
            paths_named("web::routes", text),
            [
                "web::openapi",
                "files::write",
                "web::routes",
                "web::openapi::document"
            ]
        );
    }

    #[test]
    fn use_braces_and_inline_paths_are_read_comments_are_not() {
        let text = "use crate::clock::{millis, WallTime};\n\
                    use crate::{config::{Config, Overrides as O}, web};\n\
                    // use crate::ignored;\n\
                    fn f() { crate::maps::load(); let x = not_crate::y; }\n";
        assert_eq!(
            paths_named("crate", text),
            [
                "clock::millis",
                "clock::WallTime",
                "config::Config",
                "config::Overrides",
                "web",
                "maps::load",
            ]
        );
    }

    #[test]
    fn files_name_their_modules() {
        assert_eq!(module_of(Path::new("web/users.rs")), "web::users");
        assert_eq!(module_of(Path::new("web/mod.rs")), "web");
        assert_eq!(module_of(Path::new("lib.rs")), "crate");
    }

    #[test]
    fn a_circle_is_found_and_a_chain_is_not() {
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut link = |a: &str, b: &str| {
            edges.entry(a.into()).or_default().insert(b.into());
            edges.entry(b.into()).or_default();
        };
        link("app", "config");
        link("config", "web");
        link("web", "app");
        link("web", "clock");
        link("maps", "clock");
        assert_eq!(circles(&edges), vec![vec!["app", "config", "web"]]);
    }
}
