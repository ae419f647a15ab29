//! Output folders built under a hidden `.NAME.partial-PID` name beside the target and
//! swapped into place only when complete, so that an interrupted command leaves nothing
//! that later looks complete and never loses the previous result. Leftovers of processes
//! that died (staging folders, a previous result parked during the swap) are cleaned up
//! or restored by the next run.

use super::outputs::canonical;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A folder being filled; [`StagingDir::finish`] swaps it into its final name.
#[derive(Debug)]
pub struct StagingDir {
    target: PathBuf,
    staging: PathBuf,
    parked: PathBuf,
}

/// Whether process `pid` still runs (true where that cannot be told, so nothing of a
/// live process is ever removed).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.join("self").exists() || proc.join(pid.to_string()).exists()
}

/// Removes staging folders of dead processes beside `target` and restores a previous
/// result that a dead process had parked while swapping (when `target` is missing).
fn clean_stale(parent: &Path, name: &str, target: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return Ok(());
    };
    let own = std::process::id();
    for entry in entries.flatten() {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file_name.strip_prefix(&format!(".{name}.")) else {
            continue;
        };
        let (kind, pid) = match rest.split_once('-') {
            Some((kind, pid)) => (kind, pid.parse::<u32>().ok()),
            None => continue,
        };
        if !pid.is_some_and(|p| p != own && !process_alive(p)) {
            continue;
        }
        let path = entry.path();
        match kind {
            "old" if !target.exists() => {
                std::fs::rename(&path, target).map_err(|e| Error::io(target, e))?
            }
            "partial" | "old" => std::fs::remove_dir_all(&path).map_err(|e| Error::io(&path, e))?,
            _ => {}
        }
    }
    Ok(())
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
        StagingDir::beside(target)
    }

    /// Prepares to write `target` without checking what it holds (the caller decides):
    /// cleans up after dead processes, then creates the staging folder beside it.
    pub fn beside(target: &Path) -> Result<StagingDir> {
        if target.exists() && !target.is_dir() {
            return Err(Error::file(target, "exists and is not a folder"));
        }
        let resolved = canonical(target);
        let name = resolved
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| Error::file(target, "cannot stage a folder without a name"))?;
        let parent = resolved.parent().unwrap_or(Path::new("/")).to_path_buf();
        std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
        clean_stale(&parent, &name, &resolved)?;
        let pid = std::process::id();
        let staging = parent.join(format!(".{name}.partial-{pid}"));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| Error::io(&staging, e))?;
        }
        std::fs::create_dir_all(&staging).map_err(|e| Error::io(&staging, e))?;
        Ok(StagingDir {
            target: resolved,
            staging,
            parked: parent.join(format!(".{name}.old-{pid}")),
        })
    }

    /// Where to write while the command runs.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The final folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Swaps the finished folder into place, replacing an old one.
    pub fn finish(self) -> Result<PathBuf> {
        self.finish_keeping(|_| false)
    }

    /// Swaps the finished folder into place; entries of the old folder for which `keep`
    /// (given the entry's name) is true and that the new folder lacks move into it first.
    /// The old folder is parked under a hidden name during the swap (restored by the next
    /// run if this one dies in between) and removed afterwards.
    pub fn finish_keeping(self, keep: impl Fn(&std::ffi::OsStr) -> bool) -> Result<PathBuf> {
        if self.target.is_dir() {
            let entries =
                std::fs::read_dir(&self.target).map_err(|e| Error::io(&self.target, e))?;
            for entry in entries.flatten() {
                let name = entry.file_name();
                let moved = self.staging.join(&name);
                if keep(&name) && !moved.exists() {
                    std::fs::rename(entry.path(), &moved)
                        .map_err(|e| Error::io(entry.path(), e))?;
                }
            }
            std::fs::rename(&self.target, &self.parked).map_err(|e| Error::io(&self.target, e))?;
        }
        std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
        if self.parked.exists() {
            std::fs::remove_dir_all(&self.parked).map_err(|e| Error::io(&self.parked, e))?;
        }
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

    #[test]
    fn leftovers_of_dead_processes_are_removed_or_restored() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out");
        // PID 0x7fff_fff0 does not run: its staging folder goes, its parked result returns.
        let dead = 0x7fff_fff0u32;
        let partial = dir.path().join(format!(".out.partial-{dead}"));
        let parked = dir.path().join(format!(".out.old-{dead}"));
        std::fs::create_dir(&partial).unwrap();
        std::fs::create_dir(&parked).unwrap();
        std::fs::write(parked.join("scan.json"), "{}").unwrap();
        let staging = StagingDir::beside(&target).unwrap();
        assert!(!partial.exists() && !parked.exists());
        assert!(target.join("scan.json").exists());
        std::fs::write(staging.path().join("scan.json"), "new").unwrap();
        std::fs::write(target.join("notes.txt"), "mine").unwrap();
        let done = staging.finish_keeping(|n| n == "notes.txt").unwrap();
        assert_eq!(
            std::fs::read_to_string(done.join("scan.json")).unwrap(),
            "new"
        );
        assert!(done.join("notes.txt").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
