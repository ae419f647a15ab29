//! Every `.md` file that the README, the docs, the examples, CI or the source names exists
//! in the repository: a reader who clones robct can open every page it points to.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// `.md` files robct writes (not pages of the repository): the demo's report.
const OUTPUTS: &[&str] = &["report.md"];

/// Text files whose references are checked: README.md, docs/, examples/, .ci/, src/, tests/.
fn checked_files() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, out);
            } else if ["md", "rs", "sh", "json", "toml"]
                .iter()
                .any(|e| path.extension().is_some_and(|x| x == *e))
                || path.file_name().is_some_and(|n| n == "run")
            {
                out.push(path);
            }
        }
    }
    let root = Path::new(ROOT);
    let mut files = vec![root.join("README.md"), root.join("Cargo.toml")];
    for dir in ["docs", "examples", ".ci", "src", "tests"] {
        walk(&root.join(dir), &mut files);
    }
    files
}

/// The `.md` names in `text`: runs of path characters ending in ".md" (a link target, a
/// backticked name or a plain mention), with any `#anchor` dropped.
fn md_references(text: &str) -> Vec<String> {
    let is_path = |c: char| c.is_ascii_alphanumeric() || "_-./".contains(c);
    let mut found = Vec::new();
    let bytes: Vec<char> = text.chars().collect();
    let mut i = 0;
    while i + 3 <= bytes.len() {
        let ends_md = bytes[i..].starts_with(&['.', 'm', 'd'])
            && bytes.get(i + 3).is_none_or(|&c| !c.is_ascii_alphanumeric());
        if ends_md {
            let mut start = i;
            while start > 0 && is_path(bytes[start - 1]) {
                start -= 1;
            }
            let name: String = bytes[start..i + 3].iter().collect();
            if name.len() > 3 && !name.starts_with('.') {
                found.push(name);
            }
        }
        i += 1;
    }
    found
}

/// Where a reference may resolve: beside the file that names it, or from the repository root.
fn resolves(reference: &str, file: &Path) -> bool {
    let beside = file.parent().unwrap_or(Path::new(ROOT)).join(reference);
    let from_root = Path::new(ROOT).join(reference);
    beside.is_file() || from_root.is_file()
}

#[test]
fn every_md_reference_resolves_inside_the_repository() {
    let mut broken = Vec::new();
    let mut count = 0;
    let this_file = Path::new(ROOT).join("tests/doc_links.rs");
    for file in checked_files() {
        if file == this_file {
            continue; // its examples below are not references
        }
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue;
        };
        for reference in md_references(&text) {
            count += 1;
            let outside = reference.contains("..");
            if OUTPUTS.contains(&reference.as_str()) && !outside {
                continue;
            }
            if outside || !resolves(&reference, &file) {
                broken.push(format!(
                    "{}: {reference}",
                    file.strip_prefix(ROOT).unwrap_or(&file).display()
                ));
            }
        }
    }
    assert!(
        count > 20,
        "only {count} references found: is the scan working?"
    );
    assert!(
        broken.is_empty(),
        "references to .md files not in the repository:\n{}",
        broken.join("\n")
    );
}

#[test]
fn the_reference_scanner_finds_what_a_reader_would_follow() {
    let text = "see [the contract](docs/formats.md#pose), `robot.md` and NOT_HERE.md; not x.mdx";
    assert_eq!(
        md_references(text),
        ["docs/formats.md", "robot.md", "NOT_HERE.md"]
    );
    let readme = Path::new(ROOT).join("README.md");
    assert!(resolves("docs/formats.md", &readme));
    assert!(!resolves("NOT_HERE.md", &readme));
}
