//! The crate's layering, checked from its source: every module sits on a floor, imports only
//! from its own floor or below, and no two modules import each other (directly or round a loop).
//! A reference counts wherever `crate::MODULE` appears in code (use lines and inline paths).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The floors, bottom first. A module may use any module on its floor or below.
const FLOORS: &[&[&str]] = &[
    &["grid", "heap", "vec3"],
    &["io", "ranks"],
    &["shapes"],
    &[
        "solids",
        "advect",
        "velocity",
        "pressure",
        "particles",
        "transfer",
        "levelset",
        "transition",
        "mesh",
        "sources",
    ],
    &["sim"],
    &["scene", "output"],
    &["rank_files"],
    &["driver", "bench", "validation", "fuzz"],
];

fn floor(module: &str) -> usize {
    FLOORS
        .iter()
        .position(|f| f.contains(&module))
        .unwrap_or_else(|| panic!("module `{module}` is on no floor: add it to FLOORS"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Module → the other top-level modules its code names.
fn imports() -> BTreeMap<String, BTreeSet<String>> {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let deps = graph.entry(module.clone()).or_default();
        for line in text.lines() {
            let code = line.split("//").next().unwrap();
            for (i, _) in code.match_indices("crate::") {
                if i > 0 && code.as_bytes()[i - 1] == b'$' {
                    continue;
                }
                let name: String = code[i + 7..]
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() && name != module {
                    deps.insert(name);
                }
            }
            // `use crate::{a, b::c}`
            if let Some(rest) = code.trim().strip_prefix("use crate::{") {
                for part in rest.split(',') {
                    let name: String = part
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    if !name.is_empty() && name != module {
                        deps.insert(name);
                    }
                }
            }
        }
    }
    graph
}

#[test]
fn no_module_imports_from_a_higher_floor() {
    let mut upward = Vec::new();
    for (module, deps) in imports() {
        for d in deps {
            if floor(&d) > floor(&module) {
                upward.push(format!(
                    "{module} (floor {}) uses {d} (floor {})",
                    floor(&module),
                    floor(&d)
                ));
            }
        }
    }
    assert!(
        upward.is_empty(),
        "imports that run upward:\n{}",
        upward.join("\n")
    );
}

#[test]
fn no_modules_form_a_cycle() {
    let graph = imports();
    // Depth-first search for a back edge; report the loop it closes.
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for d in graph.get(m).into_iter().flatten() {
            match state.get(d.as_str()).copied().unwrap_or(0) {
                1 => {
                    let start = path.iter().position(|p| p == d).unwrap();
                    let mut cycle = path[start..].to_vec();
                    cycle.push(d.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(d, graph, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        if state.get(m.as_str()).copied().unwrap_or(0) == 0 {
            if let Some(cycle) = visit(m, &graph, &mut state, &mut Vec::new()) {
                panic!("modules import each other: {}", cycle.join(" → "));
            }
        }
    }
}

/// The longest a function may be (lines from its `fn` to its closing brace) before it should be
/// split into steps with names.
const FUNCTION_BUDGET: usize = 80;

/// Functions over the budget, with the length they may not exceed: tables a split would only
/// scatter (none today). The list may only shrink.
const OVER_BUDGET: &[(&str, &str, usize)] = &[];

/// Every function of `src/` with its file (relative to `src/`) and length in lines: from the
/// line naming it to the line closing its body, counting braces outside strings and comments.
fn function_lengths() -> Vec<(String, String, usize)> {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut out = Vec::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap().to_string_lossy().to_string();
        let text = std::fs::read_to_string(&f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let mut i = 0;
        while i < lines.len() {
            let Some(name) = fn_name(lines[i]) else {
                i += 1;
                continue;
            };
            let (mut depth, mut opened, mut j) = (0i64, false, i);
            // Brackets and parentheses open in the signature: a `;` inside them (`[f32; 3]`)
            // does not end a declaration without a body.
            let mut nest = 0i64;
            'lines: while j < lines.len() {
                let code = code_of(lines[j]);
                for c in code.chars() {
                    match c {
                        '(' | '[' => nest += 1,
                        ')' | ']' => nest -= 1,
                        '{' => {
                            depth += 1;
                            opened = true;
                        }
                        '}' => depth -= 1,
                        ';' if !opened && nest == 0 => break 'lines,
                        _ => {}
                    }
                }
                if opened && depth <= 0 {
                    break;
                }
                j += 1;
            }
            out.push((rel.clone(), name, j - i + 1));
            i = if opened && j > i + 2 { j + 1 } else { i + 1 };
        }
    }
    out
}

/// The name of the function a line declares, if it does.
fn fn_name(line: &str) -> Option<String> {
    let mut t = line.trim_start();
    if t.starts_with("//") {
        return None;
    }
    // `pub(crate)`, `pub(in crate::sim)`: one modifier, whatever it holds.
    if let Some(rest) = t.strip_prefix("pub(") {
        t = rest.split_once(')')?.1.trim_start();
    }
    let mut words = t.split_whitespace().peekable();
    while let Some(w) = words.next() {
        if w == "fn" {
            let name: String = words
                .next()?
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            return (!name.is_empty()).then_some(name);
        }
        let modifier = w.starts_with("pub") || ["async", "const", "unsafe", "extern"].contains(&w);
        if !modifier {
            return None;
        }
    }
    None
}

/// A line without its string literals and its comment.
fn code_of(line: &str) -> String {
    let mut out = String::new();
    let (mut in_str, mut escaped) = (false, false);
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        if in_str {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_str = false;
            }
            continue;
        }
        match c {
            '"' => in_str = true,
            '/' if chars.peek() == Some(&'/') => break,
            '\'' => {
                // A character literal such as '{' (a lifetime has no closing quote nearby).
                let rest: String = chars.clone().take(3).collect();
                if rest.chars().nth(1) == Some('\'') || rest.starts_with('\\') {
                    let skip = if rest.starts_with('\\') { 3 } else { 2 };
                    for _ in 0..skip {
                        chars.next();
                    }
                } else {
                    out.push(c);
                }
            }
            _ => out.push(c),
        }
    }
    out
}

#[test]
fn no_function_grows_past_the_budget_outside_the_named_list() {
    let mut over = Vec::new();
    let lengths = function_lengths();
    for (file, name, len) in &lengths {
        let allowed = OVER_BUDGET
            .iter()
            .find(|(f, n, _)| f == file && n == name)
            .map_or(FUNCTION_BUDGET, |e| e.2);
        if *len > allowed {
            over.push(format!("{file}: {name} is {len} lines (at most {allowed})"));
        }
    }
    assert!(
        over.is_empty(),
        "functions to split into named steps:\n{}",
        over.join("\n")
    );
    // A listed function that shrank below its ceiling lowers it; one within the budget leaves.
    for (file, name, ceiling) in OVER_BUDGET {
        let len = lengths
            .iter()
            .filter(|(f, n, _)| f == file && n == name)
            .map(|e| e.2)
            .max()
            .unwrap_or(0);
        assert!(
            len == *ceiling,
            "{file}: {name} is {len} lines: set its entry in OVER_BUDGET to {len}, or remove it \
             when it is within {FUNCTION_BUDGET}"
        );
    }
}

/// The front door lists every tool: a script in `tools/` without a row in `tools/README.md` is one
/// a user cannot find (four benchmarks once were).
#[test]
fn every_tool_has_a_row_in_the_tools_readme() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("tools/README.md")).expect("tools/README.md");
    let mut missing = Vec::new();
    for entry in std::fs::read_dir(root.join("tools")).expect("tools/") {
        let name = entry.expect("a tools/ entry").file_name();
        let name = name.to_string_lossy();
        if name != "README.md" && !readme.contains(&format!("| `{name}")) {
            missing.push(name.into_owned());
        }
    }
    missing.sort();
    assert!(
        missing.is_empty(),
        "tools without a row in tools/README.md: {missing:?}"
    );
}
