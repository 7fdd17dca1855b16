//! The module import graph of a crate, read from its sources: which module refers to which
//! (`crate::a::b` paths, `use super::` at file level, a parent's `use child::`), and the import
//! circles in it. The layering test (`tests/tests/layering.rs`) holds every crate to none.
//!
//! A module is a file: `src/lib.rs` or `src/main.rs` is the root (`crate`), `src/a.rs` and
//! `src/a/mod.rs` are `a`, `src/a/b.rs` is `a::b`. A path is resolved to the longest module
//! prefix it names (`crate::flash::nor::Flash` → `flash::nor`); comment lines are skipped.
//! Inline modules count as part of their file, so a file's own `mod tests { use super::*; }`
//! is no edge.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module path → the modules it refers to (never itself).
pub type Graph = BTreeMap<String, BTreeSet<String>>;

/// The root module's name in a [`Graph`].
pub const ROOT: &str = "crate";

/// Reads every `.rs` file under `src` into an import graph.
pub fn graph_of_dir(src: &Path) -> std::io::Result<Graph> {
    let mut files = Vec::new();
    collect(src, src, &mut files)?;
    Ok(graph(files.iter().map(|(m, t)| (m.as_str(), t.as_str()))))
}

fn collect(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) -> std::io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.path());
    for e in entries {
        let p = e.path();
        if p.is_dir() {
            collect(root, &p, out)?;
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(root).unwrap_or(&p);
            let mut parts: Vec<String> = rel
                .iter()
                .map(|s| s.to_string_lossy().into_owned())
                .collect();
            let last = parts.pop().unwrap_or_default();
            let stem = last.trim_end_matches(".rs");
            if !matches!(stem, "mod" | "lib" | "main") {
                parts.push(stem.to_string());
            } else if stem != "mod" && !parts.is_empty() {
                // A `main.rs` or `lib.rs` below `src/` (a `bin/` target): a module of its own.
                parts.push(stem.to_string());
            }
            let module = if parts.is_empty() {
                ROOT.to_string()
            } else {
                parts.join("::")
            };
            out.push((module, std::fs::read_to_string(&p)?));
        }
    }
    Ok(())
}

/// The import graph of modules given as (module path, source text).
pub fn graph<'a>(files: impl IntoIterator<Item = (&'a str, &'a str)>) -> Graph {
    let files: Vec<(&str, &str)> = files.into_iter().collect();
    let modules: BTreeSet<&str> = files.iter().map(|(m, _)| *m).collect();
    let resolve = |path: &str| -> Option<String> {
        let segs: Vec<&str> = path.split("::").collect();
        (1..=segs.len())
            .rev()
            .map(|n| segs[..n].join("::"))
            .find(|p| modules.contains(p.as_str()))
    };
    let mut g = Graph::new();
    for (module, text) in &files {
        let mut refs = BTreeSet::new();
        let children: Vec<&str> = modules
            .iter()
            .filter_map(|m| child_name(module, m))
            .collect();
        for line in text.lines() {
            let code = line.trim_start();
            if code.starts_with("//") {
                continue;
            }
            for path in crate_paths(code) {
                refs.insert(resolve(&path).unwrap_or_else(|| ROOT.to_string()));
            }
            // File-level `use super::…` (indented ones are inline modules' own).
            if let Some(rest) = line
                .strip_prefix("use super::")
                .or_else(|| line.strip_prefix("pub use super::"))
                && let Some(parent) = parent_of(module)
            {
                let rest = lower_path(rest);
                let full = if parent == ROOT {
                    rest
                } else {
                    format!("{parent}::{rest}")
                };
                refs.insert(resolve(&full).unwrap_or(parent));
            }
            // A parent's relative `use child::…` (re-exports included).
            let rel = code.strip_prefix("pub ").unwrap_or(code);
            if let Some(rest) = rel.strip_prefix("use ") {
                let rest = rest.strip_prefix("self::").unwrap_or(rest);
                let head = rest.split("::").next().unwrap_or("");
                if children.contains(&head) {
                    let full = if *module == ROOT {
                        lower_path(rest)
                    } else {
                        format!("{module}::{}", lower_path(rest))
                    };
                    if let Some(m) = resolve(&full) {
                        refs.insert(m);
                    }
                }
            }
        }
        refs.remove(*module);
        g.insert(module.to_string(), refs);
    }
    g
}

/// `b`'s last segment if `b` is a direct child module of `a`.
fn child_name<'m>(a: &str, b: &'m str) -> Option<&'m str> {
    if a == ROOT {
        (b != ROOT && !b.contains("::")).then_some(b)
    } else {
        let rest = b.strip_prefix(a)?.strip_prefix("::")?;
        (!rest.contains("::")).then_some(rest)
    }
}

fn parent_of(module: &str) -> Option<String> {
    if module == ROOT {
        return None;
    }
    Some(match module.rsplit_once("::") {
        Some((p, _)) => p.to_string(),
        None => ROOT.to_string(),
    })
}

/// The leading lower-case segments of a path (`nor::{Flash, …}` → `nor`).
fn lower_path(s: &str) -> String {
    let mut out = Vec::new();
    for seg in s.split("::") {
        let seg: String = seg
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if seg.is_empty() || !seg.starts_with(|c: char| c.is_ascii_lowercase() || c == '_') {
            break;
        }
        out.push(seg);
    }
    out.join("::")
}

/// Every `crate::…` path on a line, grouped imports (`crate::{a, b::c}`) expanded.
fn crate_paths(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().last();
        let after = &rest[i + "crate::".len()..];
        rest = after;
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            continue; // `eigenorbit_crate::`, not ours
        }
        if let Some(group) = after.strip_prefix('{') {
            let inner = group.split('}').next().unwrap_or("");
            out.extend(
                inner
                    .split(',')
                    .map(|p| lower_path(p.trim()))
                    .filter(|p| !p.is_empty()),
            );
        } else {
            let p = lower_path(after);
            if !p.is_empty() {
                out.push(p);
            }
        }
    }
    out
}

/// The import circles of a graph: its strongly connected components of more than one module,
/// each sorted, in sorted order.
pub fn circles(g: &Graph) -> Vec<Vec<String>> {
    let nodes: Vec<&String> = g.keys().collect();
    let reach = |from: &str| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.to_string()];
        while let Some(n) = stack.pop() {
            for m in g.get(&n).into_iter().flatten() {
                if seen.insert(m.clone()) {
                    stack.push(m.clone());
                }
            }
        }
        seen
    };
    let reachable: BTreeMap<&str, BTreeSet<String>> =
        nodes.iter().map(|n| (n.as_str(), reach(n))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for n in &nodes {
        if done.contains(n.as_str()) {
            continue;
        }
        let comp: Vec<String> = nodes
            .iter()
            .filter(|m| {
                *m == n
                    || (reachable[n.as_str()].contains(**m) && reachable[m.as_str()].contains(*n))
            })
            .map(|m| m.to_string())
            .collect();
        for m in &comp {
            done.insert(m.clone());
        }
        if comp.len() > 1 {
            out.push(comp);
        }
    }
    out
}
