//! The module map of `docs/ARCHITECTURE.md` holds for the code: every library module is in its table, each
//! imports only modules of lower layers (so there are no cycles), and no source file cites a document or an
//! issue that a clone of the repository does not contain.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Module → layer, from the rows `| N | `module` | … |` of the architecture page's table.
fn layers() -> BTreeMap<String, u32> {
    let text = std::fs::read_to_string(root().join("docs/ARCHITECTURE.md")).expect("docs/ARCHITECTURE.md");
    let mut out = BTreeMap::new();
    for line in text.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 4 {
            continue;
        }
        let (Ok(layer), Some(module)) = (cells[1].parse::<u32>(), cells[2].strip_prefix('`')) else {
            continue;
        };
        let module = module.trim_end_matches('`').to_string();
        assert!(out.insert(module.clone(), layer).is_none(), "`{module}` is in the table twice");
    }
    out
}

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("read_dir") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level library module a file of `src/` belongs to (`None` for the crate root and the binary).
fn module_of(file: &Path) -> Option<String> {
    let rel = file.strip_prefix(root().join("src")).ok()?;
    let first = rel.components().next()?.as_os_str().to_str()?.trim_end_matches(".rs").to_string();
    (!matches!(first.as_str(), "lib" | "main" | "cmd")).then_some(first)
}

/// The top-level modules a file names through `crate::…`, in `use` lists and paths alike.
fn imports(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(body) = rest.strip_prefix('{') {
            out.extend(top_level_items(body).map(|s| s.split("::").next().unwrap_or("").to_string()));
        } else {
            out.push(rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect());
        }
    }
    out.into_iter()
        .filter(|m| !m.is_empty())
        .map(|m| if m == "Error" || m == "Result" { "error".to_string() } else { m })
        .collect()
}

/// The comma-separated items of the `{…}` list whose body starts `body`, up to its closing brace, with the
/// braces of nested lists kept inside their item.
fn top_level_items(body: &str) -> impl Iterator<Item = &str> {
    let mut depth = 0usize;
    let mut items = Vec::new();
    let mut start = 0;
    for (i, c) in body.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => {
                items.push(&body[start..i]);
                return items.into_iter().map(str::trim);
            }
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(&body[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    items.push(&body[start..]);
    items.into_iter().map(str::trim)
}

#[test]
fn a_nested_use_list_names_each_top_level_module() {
    let text = "use crate::{a::{b, c::{d, e}}, f, g::h};\nfn x() { crate::i::j(); }";
    assert_eq!(imports(text), ["a", "f", "g", "i"]);
}

#[test]
fn the_table_lists_every_library_module() {
    let table = layers();
    let lib = std::fs::read_to_string(root().join("src/lib.rs")).expect("src/lib.rs");
    let declared: Vec<String> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod ").or_else(|| l.trim().strip_prefix("mod ")))
        .map(|m| m.trim_end_matches(';').to_string())
        .collect();
    for m in &declared {
        assert!(table.contains_key(m), "src/lib.rs declares `{m}`, which docs/ARCHITECTURE.md does not list");
    }
    for m in table.keys() {
        assert!(declared.contains(m), "docs/ARCHITECTURE.md lists `{m}`, which src/lib.rs does not declare");
    }
}

#[test]
fn every_module_imports_only_lower_layers() {
    let table = layers();
    let mut files = Vec::new();
    rust_files(&root().join("src"), &mut files);
    let mut wrong = Vec::new();
    for file in &files {
        let Some(module) = module_of(file) else { continue };
        let own = table[&module];
        let text = std::fs::read_to_string(file).expect("source");
        for used in imports(&text) {
            if used == module {
                continue;
            }
            match table.get(&used) {
                Some(&layer) if layer < own => {}
                Some(&layer) => wrong.push(format!(
                    "{}: `{module}` (layer {own}) uses `{used}` (layer {layer})",
                    file.display()
                )),
                None => wrong.push(format!("{}: uses `crate::{used}`, not in the table", file.display())),
            }
        }
    }
    assert!(wrong.is_empty(), "imports that do not point down:\n{}", wrong.join("\n"));
}

#[test]
fn no_source_file_cites_a_document_outside_the_repository() {
    let mut files = Vec::new();
    for dir in ["src", "tests", "benches", "scripts"] {
        rust_files(&root().join(dir), &mut files);
    }
    let mut wrong = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).expect("source");
        for (i, line) in text.lines().enumerate() {
            let lower = line.to_lowercase();
            let issue = lower
                .match_indices("issue ")
                .any(|(k, _)| lower[k + "issue ".len()..].starts_with(|c: char| c.is_ascii_digit()));
            let outside = ["design.md", "candle_notes", "../shared"].iter().any(|d| lower.contains(d));
            if (issue || outside) && !file.ends_with("tests/layers.rs") {
                wrong.push(format!("{}:{}: {}", file.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(wrong.is_empty(), "references to documents a clone does not contain:\n{}", wrong.join("\n"));
}
