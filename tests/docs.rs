//! The README and the reference docs: every relative link resolves to a file, and every
//! `#anchor` to a heading of that file (GitHub's slugs); the README stays a landing page.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The markdown files a reader reaches from the README.
fn documents() -> Vec<PathBuf> {
    let r = root();
    let mut v = vec![r.join("README.md"), r.join("models/README.md")];
    if r.join("CHANGELOG.md").exists() {
        v.push(r.join("CHANGELOG.md"));
    }
    let mut docs: Vec<PathBuf> = std::fs::read_dir(r.join("docs"))
        .expect("docs/ exists")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    v.extend(docs);
    v
}

/// The text outside fenced code blocks, line by line.
fn prose(text: &str) -> Vec<&str> {
    let mut fenced = false;
    text.lines()
        .filter(|l| {
            if l.trim_start().starts_with("```") {
                fenced = !fenced;
                return false;
            }
            !fenced
        })
        .collect()
}

/// GitHub's anchor of a heading: lower case, punctuation other than `-` and `_` dropped,
/// spaces to `-`; repeated headings get `-1`, `-2`, ...
fn anchors(text: &str) -> HashSet<String> {
    let mut seen = HashSet::new();
    let mut out = HashSet::new();
    for l in prose(text) {
        let Some(h) = l.strip_prefix('#') else {
            continue;
        };
        let h = h.trim_start_matches('#').trim();
        let slug: String = h
            .to_lowercase()
            .chars()
            .filter(|c| c.is_alphanumeric() || *c == '-' || *c == '_' || *c == ' ')
            .map(|c| if c == ' ' { '-' } else { c })
            .collect();
        let mut s = slug.clone();
        let mut k = 0;
        while !seen.insert(s.clone()) {
            k += 1;
            s = format!("{slug}-{k}");
        }
        out.insert(s);
    }
    out
}

/// Markdown link targets `[text](target)` in the prose, with their line numbers.
fn links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, l) in text.lines().enumerate() {
        if l.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        let mut rest = l;
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(j) = after.find(')') else { break };
            out.push((n + 1, after[..j].to_string()));
            rest = &after[j..];
        }
    }
    out
}

#[test]
fn every_relative_link_resolves() {
    let mut broken = Vec::new();
    for doc in documents() {
        let text = std::fs::read_to_string(&doc).expect("readable");
        for (line, target) in links(&text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let path: PathBuf = if file.is_empty() {
                doc.clone()
            } else {
                doc.parent().unwrap_or(Path::new(".")).join(file)
            };
            if !path.exists() {
                broken.push(format!("{}:{line}: {target} (no such file)", doc.display()));
                continue;
            }
            if let Some(a) = anchor {
                let t = std::fs::read_to_string(&path).unwrap_or_default();
                if !anchors(&t).contains(a) {
                    broken.push(format!(
                        "{}:{line}: {target} (no such heading)",
                        doc.display()
                    ));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn anchors_follow_github() {
    let a = anchors(
        "# The engine in a few lines\n## Quick start (fresh machine)\n## A, b\n## A, b\n```\n# not a heading\n```\n",
    );
    for s in [
        "the-engine-in-a-few-lines",
        "quick-start-fresh-machine",
        "a-b",
        "a-b-1",
    ] {
        assert!(a.contains(s), "{s}: {a:?}");
    }
    assert!(!a.contains("not-a-heading"));
}

#[test]
fn readme_is_a_landing_page() {
    let text = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let words = text.split_whitespace().count();
    assert!(
        words <= 1200,
        "README.md has {words} words: details belong in docs/"
    );
    // The two commands a fresh machine runs, as CI runs them.
    assert!(text.contains("```sh\ncargo run --release\n```"));
    assert!(text.contains("```sh\ncargo test\n```"));
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    assert!(ci.lines().any(|l| l.trim() == "cargo test"));
}

#[test]
fn readme_layout_table_matches_src() {
    let text = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let listed: HashSet<String> = prose(&text)
        .iter()
        .filter_map(|l| l.strip_prefix("| `src/"))
        .filter_map(|l| l.split('/').next())
        .map(str::to_string)
        .collect();
    let actual: HashSet<String> = std::fs::read_dir(root().join("src"))
        .expect("src/")
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        listed, actual,
        "the README's layout table and src/'s folders differ"
    );
}

#[test]
fn every_rust_example_is_compiled() {
    let lib = std::fs::read_to_string(root().join("src/lib.rs")).expect("src/lib.rs");
    let mut uncompiled = Vec::new();
    for doc in documents() {
        let text = std::fs::read_to_string(&doc).expect("readable");
        if !text.lines().any(|l| l.trim_start().starts_with("```rust")) {
            continue;
        }
        let rel = doc
            .strip_prefix(root())
            .unwrap_or(&doc)
            .display()
            .to_string();
        if !lib.contains(&format!("include_str!(\"../{rel}\")")) {
            uncompiled.push(rel);
        }
    }
    assert!(
        uncompiled.is_empty(),
        "Rust examples not run as doctests (add them to doc_examples in src/lib.rs): {uncompiled:?}"
    );
}
