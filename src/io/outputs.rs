//! Output paths checked before any work: a file output must not be a folder, its folder
//! must exist, and it must not be (after resolving `..`, symlinks and `./`) one of the
//! command's inputs — writing it would destroy that input.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The canonical form of `path`, also for a file that does not exist yet (its folder
/// canonicalised, its name appended).
pub fn canonical(path: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(path) {
        return c;
    }
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    match (absolute.parent(), absolute.file_name()) {
        (Some(dir), Some(name)) => std::fs::canonicalize(dir)
            .map(|d| d.join(name))
            .unwrap_or(absolute.clone()),
        _ => absolute,
    }
}

/// The folder a file output goes into (`.` for a bare name).
pub fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Checks the file outputs of a command before it does any work. Each output is a path
/// and what names it (e.g. `"--out"`); `inputs` are every file the command reads.
pub fn check_file_outputs(outputs: &[(&Path, &str)], inputs: &[PathBuf]) -> Result<()> {
    for &(out, what) in outputs {
        let text = out.as_os_str().to_string_lossy();
        if out.is_dir() || text.ends_with('/') || text.ends_with(std::path::MAIN_SEPARATOR) {
            return Err(Error::file(
                out,
                format!("{what} names a folder; it must name a file"),
            ));
        }
        let dir = folder_of(out);
        if !dir.is_dir() {
            return Err(Error::file(
                &dir,
                format!("the folder for {what} {} does not exist", out.display()),
            ));
        }
    }
    check_not_inputs(outputs, inputs)
}

/// Refuses any output that is, after canonicalisation, one of `inputs`.
pub fn check_not_inputs(outputs: &[(&Path, &str)], inputs: &[PathBuf]) -> Result<()> {
    let inputs: Vec<(PathBuf, &PathBuf)> = inputs.iter().map(|p| (canonical(p), p)).collect();
    for &(out, what) in outputs {
        let target = canonical(out);
        if let Some((_, input)) = inputs.iter().find(|(c, _)| *c == target) {
            return Err(Error::file(
                out,
                format!(
                    "{what} is the input {}: writing it would destroy the input; choose another path",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Refuses two outputs of one command that name the same file (the second would
/// replace the first), naming both flags.
pub fn check_distinct(outputs: &[(&Path, &str)]) -> Result<()> {
    for (i, (a, flag_a)) in outputs.iter().enumerate() {
        if let Some((_, flag_b)) = outputs[i + 1..].iter().find(|(b, _)| b == a) {
            return Err(Error::invalid(format!(
                "{flag_a} and {flag_b} name the same file {}",
                a.display()
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_outputs_naming_one_file_are_refused_naming_both_flags() {
        let (a, b) = (Path::new("plan.png"), Path::new("cover.png"));
        assert!(check_distinct(&[(a, "--preview"), (b, "--coverage")]).is_ok());
        let e = check_distinct(&[(a, "--out"), (b, "--coverage"), (a, "--preview")])
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--out and --preview name the same file plan.png");
    }

    #[test]
    fn an_output_equal_to_an_input_in_another_spelling_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("t.json");
        std::fs::write(&input, "{}").unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        let other = dir.path().join("sub/../t.json");
        let err = check_file_outputs(&[(&other, "--out")], std::slice::from_ref(&input))
            .unwrap_err()
            .to_string();
        assert!(err.contains("destroy the input"), "{err}");
        let fresh = dir.path().join("sub/plan.json");
        check_file_outputs(&[(&fresh, "--out")], std::slice::from_ref(&input)).unwrap();
        let missing = dir.path().join("nowhere/plan.json");
        let err = check_file_outputs(&[(&missing, "--preview")], &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("nowhere") && err.contains("does not exist"),
            "{err}"
        );
        let folder = dir.path().join("sub");
        assert!(check_file_outputs(&[(&folder, "--out")], &[]).is_err());
    }
}
