//! The demo's output folder: built under a `.partial` name beside the target and renamed
//! into place only when complete, so that an interrupted demo leaves nothing that later
//! looks complete.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A folder being filled; [`StagingDir::finish`] moves it to its final name.
#[derive(Debug)]
pub struct StagingDir {
    target: PathBuf,
    staging: PathBuf,
}

impl StagingDir {
    /// Prepares to write `target`. An existing non-empty `target` is refused unless
    /// `force` (then it is replaced at [`StagingDir::finish`], not before).
    pub fn new(target: &Path, force: bool) -> Result<StagingDir> {
        if target.exists() {
            if !target.is_dir() {
                return Err(Error::file(target, "exists and is not a folder"));
            }
            let non_empty = std::fs::read_dir(target)
                .map_err(|e| Error::io(target, e))?
                .next()
                .is_some();
            if non_empty && !force {
                return Err(Error::file(
                    target,
                    "exists and is not empty; pass --force to replace it",
                ));
            }
        }
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "demo".into());
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| Error::io(&staging, e))?;
        }
        std::fs::create_dir_all(&staging).map_err(|e| Error::io(&staging, e))?;
        Ok(StagingDir {
            target: target.to_path_buf(),
            staging,
        })
    }

    /// Where to write while the demo runs.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The final folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves the finished folder into place (replacing an old one).
    pub fn finish(self) -> Result<PathBuf> {
        if self.target.exists() {
            std::fs::remove_dir_all(&self.target).map_err(|e| Error::io(&self.target, e))?;
        }
        std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
        Ok(self.target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_non_empty_folder_without_force_and_replaces_with_it() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("old.txt"), "x").unwrap();
        let err = StagingDir::new(&target, false).unwrap_err().to_string();
        assert!(err.contains("--force"), "{err}");
        let staging = StagingDir::new(&target, true).unwrap();
        std::fs::write(staging.path().join("report.md"), "new").unwrap();
        // Until finished, the old folder is untouched and the new one is hidden.
        assert!(target.join("old.txt").exists());
        let done = staging.finish().unwrap();
        assert!(done.join("report.md").exists() && !done.join("old.txt").exists());
        let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(leftovers.len(), 1);
    }
}
