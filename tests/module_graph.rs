//! Law: no module circles anywhere in the workspace. A module (one source file) that names a
//! path inside another module imports it; no module may import a module that imports it back,
//! directly or through others. A parent's `mod child;` and its `pub use child::…` re-exports
//! are the parent's facade, not imports (the child may import its siblings and, through
//! `super::`, its parent's own items; a parent that also *uses* a child in its code while the
//! child uses the parent is a circle).
//!
//! Cargo already forbids circles between crates; this test covers the modules inside each.
//! Test code (`#[cfg(test)]` items and the test files they declare) is left out, as Cargo
//! leaves dev-dependencies out of its own rule: a test may use any module as its fixture or
//! oracle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module path: `["crate", "report", "seeds"]`.
type ModPath = Vec<String>;

/// One crate's modules: module path → its file's source.
fn crate_modules(src: &Path) -> BTreeMap<ModPath, String> {
    let mut out = BTreeMap::new();
    let root = src.join("lib.rs");
    if root.is_file() {
        walk(&root, vec!["crate".into()], &mut out);
    }
    out
}

fn walk(file: &Path, path: ModPath, out: &mut BTreeMap<ModPath, String>) {
    let text = std::fs::read_to_string(file).unwrap();
    let dir = if file
        .file_name()
        .is_some_and(|n| n == "lib.rs" || n == "mod.rs")
    {
        file.parent().unwrap().to_path_buf()
    } else {
        file.with_extension("")
    };
    for child in declared_children(&strip(&text)) {
        let (a, b) = (
            dir.join(format!("{child}.rs")),
            dir.join(&child).join("mod.rs"),
        );
        let f = if a.is_file() { a } else { b };
        if f.is_file() {
            let mut p = path.clone();
            p.push(child);
            walk(&f, p, out);
        }
    }
    out.insert(path, text);
}

/// The source without comments, string and char literals (their text could spell a path), and
/// without `#[cfg(test)]` items.
fn strip(src: &str) -> String {
    drop_test_items(&strip_literals(src))
}

/// `code` without every `#[cfg(test)]` item: a `mod x;` declaration or a braced block.
fn drop_test_items(code: &str) -> String {
    let mut out = String::with_capacity(code.len());
    let mut rest = code;
    while let Some(k) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..k]);
        let after = &rest[k..];
        let (semi, brace) = (after.find(';'), after.find('{'));
        let end = match (semi, brace) {
            (Some(s), Some(b)) if s < b => s + 1,
            (Some(s), None) => s + 1,
            (_, Some(b)) => {
                let mut depth = 0;
                let mut end = after.len();
                for (i, c) in after[b..].char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = b + i + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                end
            }
            (None, None) => after.len(),
        };
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

fn strip_literals(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                i += 1;
            }
            i += 2;
        } else if c == 'r' && (next == Some('#') || next == Some('"')) && !ident_char_before(&b, i)
        {
            // Raw string r#…"…"#…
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
                if b[j] == '"' && (0..hashes).all(|h| b.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            out.push_str("\"\"");
            i = j;
        } else if c == '"' {
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
            out.push_str("\"\"");
        } else if c == '\'' && b.get(i + 2) == Some(&'\'') {
            out.push_str("' '");
            i += 3;
        } else if c == '\'' && next == Some('\\') {
            i += 2;
            while i < b.len() && b[i] != '\'' {
                i += 1;
            }
            i += 1;
            out.push_str("' '");
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_char_before(b: &[char], i: usize) -> bool {
    i > 0 && (b[i - 1].is_alphanumeric() || b[i - 1] == '_')
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// `mod name;` declarations (file modules), in order.
fn declared_children(code: &str) -> Vec<String> {
    let mut v = Vec::new();
    for line in code.lines() {
        let t = line.trim();
        let t = t
            .strip_prefix("pub(crate) ")
            .or_else(|| t.strip_prefix("pub "))
            .unwrap_or(t);
        if let Some(rest) = t.strip_prefix("mod ") {
            if let Some(name) = rest.trim().strip_suffix(';') {
                v.push(name.trim().to_string());
            }
        }
    }
    v
}

/// Every path a module's code names, as (path segments from `crate`, whether it sits in a `pub
/// use` statement), resolved against the module `me`. `super::` inside an inline `mod … {}`
/// block is the file's own module.
fn referenced_paths(code: &str, me: &ModPath, children: &BTreeSet<String>) -> Vec<(ModPath, bool)> {
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    // Brace depths at which inline `mod x {` blocks opened.
    let mut inline_mods: Vec<usize> = Vec::new();
    let mut depth = 0usize;
    let mut stmt_start = 0usize;
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        match c {
            '{' => {
                let before: String = chars[stmt_start..i].iter().collect();
                let words: Vec<&str> = before.split_whitespace().collect();
                if words.len() >= 2 && words[words.len() - 2] == "mod" {
                    inline_mods.push(depth);
                }
                depth += 1;
                stmt_start = i + 1;
            }
            '}' => {
                depth = depth.saturating_sub(1);
                if inline_mods.last() == Some(&depth) {
                    inline_mods.pop();
                }
                stmt_start = i + 1;
            }
            ';' => stmt_start = i + 1,
            _ => {}
        }
        if is_ident(c)
            && !ident_char_before(&chars, i)
            && !(i >= 2 && chars[i - 1] == ':' && chars[i - 2] == ':')
        {
            let mut j = i;
            while j < chars.len() && is_ident(chars[j]) {
                j += 1;
            }
            let head: String = chars[i..j].iter().collect();
            let starts_path = chars.get(j) == Some(&':') && chars.get(j + 1) == Some(&':');
            let anchored = matches!(head.as_str(), "crate" | "super" | "self");
            if starts_path && (anchored || children.contains(&head)) {
                let stmt: String = chars[stmt_start..i].iter().collect();
                let reexport = {
                    let s = stmt.trim_start();
                    s.starts_with("pub use") || s.starts_with("pub(crate) use")
                };
                let base: ModPath = match head.as_str() {
                    "crate" => vec!["crate".into()],
                    "super" if !inline_mods.is_empty() => me.clone(),
                    "super" => me[..me.len().saturating_sub(1).max(1)].to_vec(),
                    "self" => me.clone(),
                    child => {
                        let mut p = me.clone();
                        p.push(child.to_string());
                        p
                    }
                };
                let (tails, end) = path_tails(&chars, j + 2);
                for t in tails {
                    let mut p = base.clone();
                    p.extend(t);
                    out.push((p, reexport));
                }
                i = end;
                continue;
            }
            i = j;
            continue;
        }
        i += 1;
    }
    out
}

/// The segment lists after `::` at `start`: `a::b::c` → [[a, b, c]], `{a::b, c}` → [[a, b], [c]].
fn path_tails(chars: &[char], start: usize) -> (Vec<Vec<String>>, usize) {
    let mut i = start;
    let mut segs = Vec::new();
    loop {
        while chars.get(i).is_some_and(|c| c.is_whitespace()) {
            i += 1;
        }
        if chars.get(i) == Some(&'{') {
            let mut depth = 0;
            let mut j = i;
            loop {
                match chars.get(j) {
                    Some('{') => depth += 1,
                    Some('}') => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    None => break,
                    _ => {}
                }
                j += 1;
            }
            let inner: String = chars[i + 1..j.min(chars.len())].iter().collect();
            let mut out = Vec::new();
            for part in split_top(&inner) {
                let pc: Vec<char> = part.trim().chars().collect();
                let (sub, _) = path_tails(&pc, 0);
                for s in sub {
                    let mut v = segs.clone();
                    v.extend(s);
                    out.push(v);
                }
            }
            return (out, j + 1);
        }
        let s = i;
        while chars.get(i).is_some_and(|c| is_ident(*c)) {
            i += 1;
        }
        if i == s {
            return (vec![segs], i);
        }
        segs.push(chars[s..i].iter().collect());
        if chars.get(i) == Some(&':') && chars.get(i + 1) == Some(&':') {
            i += 2;
        } else {
            return (vec![segs], i);
        }
    }
}

fn split_top(s: &str) -> Vec<String> {
    let (mut parts, mut cur, mut depth) = (Vec::new(), String::new(), 0);
    for c in s.chars() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(std::mem::take(&mut cur));
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    parts.push(cur);
    parts.into_iter().filter(|p| !p.trim().is_empty()).collect()
}

/// The import edges between a crate's modules.
fn edges(mods: &BTreeMap<ModPath, String>) -> BTreeSet<(ModPath, ModPath)> {
    let mut e = BTreeSet::new();
    for (me, text) in mods {
        let code = strip(text);
        let children: BTreeSet<String> = declared_children(&code).into_iter().collect();
        for (path, reexport) in referenced_paths(&code, me, &children) {
            // The deepest module that the path names.
            let target = (1..=path.len())
                .rev()
                .map(|k| path[..k].to_vec())
                .find(|p| mods.contains_key(p));
            let Some(target) = target else { continue };
            let descendant = target.len() > me.len() && target.starts_with(me);
            if target == *me || (reexport && descendant) {
                continue;
            }
            e.insert((me.clone(), target));
        }
    }
    e
}

/// One circle of the graph, if there is any: the modules along it.
fn find_circle(edges: &BTreeSet<(ModPath, ModPath)>) -> Option<Vec<ModPath>> {
    let mut adj: BTreeMap<&ModPath, Vec<&ModPath>> = BTreeMap::new();
    for (a, b) in edges {
        adj.entry(a).or_default().push(b);
    }
    // Iterative DFS with colours.
    let mut colour: BTreeMap<&ModPath, u8> = BTreeMap::new();
    for start in adj.keys() {
        if colour.get(start).copied().unwrap_or(0) != 0 {
            continue;
        }
        let mut stack: Vec<(&ModPath, usize)> = vec![(start, 0)];
        colour.insert(start, 1);
        while let Some((node, k)) = stack.pop() {
            let next = adj.get(node).and_then(|v| v.get(k)).copied();
            match next {
                Some(n) => {
                    stack.push((node, k + 1));
                    match colour.get(n).copied().unwrap_or(0) {
                        0 => {
                            colour.insert(n, 1);
                            stack.push((n, 0));
                        }
                        1 => {
                            let from = stack.iter().position(|(m, _)| *m == n).unwrap();
                            let mut c: Vec<ModPath> =
                                stack[from..].iter().map(|(m, _)| (*m).clone()).collect();
                            c.push(n.clone());
                            return Some(c);
                        }
                        _ => {}
                    }
                }
                None => {
                    colour.insert(node, 2);
                }
            }
        }
    }
    None
}

fn workspace_crates() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut v = vec![root.join("src")];
    for e in std::fs::read_dir(root.join("crates")).unwrap() {
        let p = e.unwrap().path().join("src");
        if p.is_dir() {
            v.push(p);
        }
    }
    v.sort();
    v
}

#[test]
fn no_module_circles_in_the_workspace() {
    let mut checked = 0;
    let mut circles = Vec::new();
    for src in workspace_crates() {
        let mods = crate_modules(&src);
        checked += mods.len();
        let mut e = edges(&mods);
        // Every circle, one at a time: report it, cut its first edge, look again.
        while let Some(c) = find_circle(&e) {
            let names: Vec<String> = c.iter().map(|m| m.join("::")).collect();
            circles.push(format!("{}: {}", src.display(), names.join(" → ")));
            e.remove(&(c[0].clone(), c[1].clone()));
        }
    }
    assert!(
        circles.is_empty(),
        "module circles:\n{}",
        circles.join("\n")
    );
    // The walk found the workspace's modules (not an empty pass).
    assert!(checked > 100, "only {checked} modules found");
}

/// The checker finds circles: a sibling pair through `crate::`, a child that uses its parent
/// while the parent uses it in code, and not a parent's re-export facade.
#[test]
fn the_checker_sees_a_circle() {
    let m = |p: &str, t: &str| -> (ModPath, String) {
        (p.split("::").map(str::to_string).collect(), t.to_string())
    };
    let pair: BTreeMap<_, _> = [
        m("crate", "mod a;\nmod b;\n"),
        m("crate::a", "use crate::b::f;\npub fn g() {}\n"),
        m(
            "crate::b",
            "pub fn f() { crate::a::g() }\n// crate::c in a comment\n",
        ),
    ]
    .into();
    let c = find_circle(&edges(&pair)).expect("a ↔ b");
    assert_eq!(c.first(), c.last());
    let nested: BTreeMap<_, _> = [
        m("crate", "mod r;\n"),
        m("crate::r", "mod t;\npub fn f() { t::g() }\npub fn h() {}\n"),
        m("crate::r::t", "pub fn g() { super::h() }\n"),
    ]
    .into();
    assert!(find_circle(&edges(&nested)).is_some(), "r ↔ r::t");
    let facade: BTreeMap<_, _> = [
        m("crate", "mod r;\npub use r::{f, h};\n"),
        m("crate::r", "mod t;\npub use t::g;\npub fn h() {}\n"),
        m("crate::r::t", "use crate::r::h;\npub fn g() { super::h(); let _ = \"crate::r::t::x\"; }\n#[cfg(test)]\nmod tests { use super::*; }\n"),
    ]
    .into();
    assert_eq!(find_circle(&edges(&facade)), None);
    let test_only: BTreeMap<_, _> = [
        m("crate", "mod a;\nmod b;\n"),
        m("crate::a", "use crate::b::f;\npub fn g() {}\n"),
        m("crate::b", "pub fn f() {}\n#[cfg(test)]\nmod tests {\n    use crate::a::g;\n    fn t() { g() }\n}\n"),
    ]
    .into();
    assert_eq!(find_circle(&edges(&test_only)), None);
}
