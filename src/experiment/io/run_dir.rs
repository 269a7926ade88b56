//! Output folders: a run, an evaluation, a comparison. [`OutputDir`] fills a new folder in
//! place, or an existing one's replacement in a staging folder that is moved into place only
//! when complete; [`resolve_checkpoint`] and [`resolve_run`] find a checkpoint from what a
//! user names on the command line.

use crate::experiment::error::{Error, Result};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// An output folder that is filled in a staging folder and moved into place when complete.
pub struct OutputDir {
    target: PathBuf,
    staging: PathBuf,
    /// Whether files go to the target directly (a new folder, or a resumed run).
    direct: bool,
}

impl OutputDir {
    /// Prepares `target` for new results.
    /// - If it does not exist: results are written into it directly (a killed run can be
    ///   resumed or removed; nothing good was overwritten).
    /// - If it exists and `force`: results are staged in `<target>.staging` and replace the old
    ///   folder only when complete.
    /// - If it exists and not `force`: an error telling how to proceed.
    pub fn create(target: &Path, force: bool, what: &str) -> Result<OutputDir> {
        if target.exists() {
            if !force {
                return Err(Error::input(
                    format!("{} already exists and holds {what}", target.display()),
                    "pass --force to replace it (it is kept until the new results are complete), or choose another --out",
                ));
            }
            let staging = sibling(target, "staging");
            if staging.exists() {
                std::fs::remove_dir_all(&staging)
                    .with_context(|| format!("cannot remove {}", staging.display()))?;
            }
            std::fs::create_dir_all(&staging)
                .with_context(|| format!("cannot create {}", staging.display()))?;
            return Ok(OutputDir {
                target: target.to_path_buf(),
                staging,
                direct: false,
            });
        }
        std::fs::create_dir_all(target)
            .with_context(|| format!("cannot create {}", target.display()))?;
        Ok(OutputDir {
            target: target.to_path_buf(),
            staging: target.to_path_buf(),
            direct: true,
        })
    }

    /// Reuses an existing folder in place (`--resume`).
    pub fn existing(target: &Path) -> OutputDir {
        OutputDir {
            target: target.to_path_buf(),
            staging: target.to_path_buf(),
            direct: true,
        }
    }

    /// Where files are being written now.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.staging.join(name)
    }

    /// Moves staged results into place (no-op when writing directly).
    pub fn commit(self) -> Result<PathBuf> {
        if self.direct {
            return Ok(self.target);
        }
        let old = sibling(&self.target, "old");
        if old.exists() {
            std::fs::remove_dir_all(&old)
                .with_context(|| format!("cannot remove {}", old.display()))?;
        }
        std::fs::rename(&self.target, &old)
            .with_context(|| format!("cannot move {} aside", self.target.display()))?;
        std::fs::rename(&self.staging, &self.target)
            .with_context(|| format!("cannot move {} into place", self.staging.display()))?;
        std::fs::remove_dir_all(&old)
            .with_context(|| format!("cannot remove {}", old.display()))?;
        Ok(self.target)
    }
}

fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    path.with_file_name(format!("{name}.{suffix}"))
}

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is. Returns the
/// checkpoint and the folder it belongs to.
pub fn resolve_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if path.is_dir() {
        for name in ["best.json", "checkpoint.json"] {
            let p = path.join(name);
            if p.exists() {
                return Ok((p, path.to_path_buf()));
            }
        }
        return Err(Error::input(
            format!("{} has no best.json or checkpoint.json", path.display()),
            "pass a run folder written by `rpb train`, or a checkpoint file",
        ));
    }
    if !path.exists() {
        return Err(Error::input(
            format!("{} does not exist", path.display()),
            "pass a checkpoint file or a run folder",
        ));
    }
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok((path.to_path_buf(), dir))
}

/// A RUN argument of `compare`: a checkpoint, a folder, or a name under results/.
pub fn resolve_run(run: &str) -> Result<(PathBuf, PathBuf)> {
    let p = Path::new(run);
    if p.exists() {
        return resolve_checkpoint(p);
    }
    let under = Path::new("results").join(run);
    if under.exists() {
        return resolve_checkpoint(&under);
    }
    Err(Error::input(
        format!("no run {run:?}: it is neither a file, a folder, nor results/{run}"),
        "train it first (`rpb train CONFIG`), or pass the path of its run folder",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_dir_refuses_then_replaces_only_when_committed() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("run");
        let d = OutputDir::create(&target, false, "a run").unwrap();
        std::fs::write(d.file("a.txt"), "good").unwrap();
        d.commit().unwrap();
        let err = OutputDir::create(&target, false, "a run").err().unwrap();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("--force"));
        let d = OutputDir::create(&target, true, "a run").unwrap();
        std::fs::write(d.file("a.txt"), "new").unwrap();
        // Before commit the old result is intact.
        assert_eq!(
            std::fs::read_to_string(target.join("a.txt")).unwrap(),
            "good"
        );
        d.commit().unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("a.txt")).unwrap(),
            "new"
        );
        assert!(!tmp.path().join("run.staging").exists());
    }
}
