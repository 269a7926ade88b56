//! Output folders rpb owns: a run, an evaluation, a comparison, a sweep.
//!
//! The contract: rpb replaces or deletes only folders it recognises as its own output of
//! the same kind, only with `--force`, and a run killed at any instant leaves either nothing
//! or a complete result.
//! - Every output folder carries a marker, [`MARKER`] (JSON: format, kind, version), and
//!   may hold only the files rpb writes there ([`OutputKind::allows`]); a folder with
//!   anything else is not rpb's and is never replaced. (Folders of rpb versions before the
//!   marker are recognised by their contents, under the same rule.)
//! - New results are written into a hidden staging folder next to the target,
//!   `.<name>.rpb-staging-<pid>-<nanos>`, and moved into place when complete
//!   ([`OutputDir::commit`]) — or, for a new training run, as soon as it is resumable
//!   ([`OutputDir::publish_if_new`]). Replacing an old folder (`--force`) seals the staging
//!   folder, moves the old one aside to `.<name>.rpb-old-<pid>-<nanos>`, moves the new one in
//!   and deletes the old one; every step is flushed to disk.
//! - An interrupted swap is repaired by the next command that uses the folder
//!   ([`repair`]): a sealed staging folder is moved into place, an unsealed one (a killed
//!   run) is deleted, an orphaned old folder is restored or deleted.
//!
//! [`resolve_checkpoint`] and [`resolve_run`] find a checkpoint from what a user names on the
//! command line.

use super::{Checkpoint, parent_of, sync_dir};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The marker file of an rpb output folder.
pub const MARKER: &str = ".rpb-output";
/// Written into a staging folder once its content is complete, before it is moved in.
const SEALED: &str = ".rpb-sealed";

/// What an output folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// A training run (`rpb train`).
    Run,
    /// An evaluation (`rpb eval`).
    Evaluation,
    /// A comparison (`rpb compare`).
    Comparison,
    /// A sweep of runs (`rpb sweep`).
    Sweep,
}

impl OutputKind {
    /// "a run", "an evaluation", … for messages.
    pub fn article(self) -> &'static str {
        match self {
            OutputKind::Run => "a run",
            OutputKind::Evaluation => "an evaluation",
            OutputKind::Comparison => "a comparison",
            OutputKind::Sweep => "a sweep",
        }
    }

    /// Whether rpb writes an entry of this name (a file, or `dir` a folder) into a folder of
    /// this kind. Nested rpb outputs (a run's `eval/`, a sweep's runs) are checked on their
    /// own.
    fn allows(self, name: &str, dir: bool) -> bool {
        if name == MARKER || name == SEALED || is_temporary(name) {
            return !dir;
        }
        if dir {
            return match self {
                OutputKind::Run => name == "eval" || name == "figures",
                OutputKind::Sweep => true,
                _ => name == "figures",
            };
        }
        let svg = name.ends_with(".svg") || name.ends_with(".pdf") || name.ends_with(".png");
        svg || match self {
            OutputKind::Run => matches!(
                name,
                "config.toml"
                    | "checkpoint.json"
                    | "best.json"
                    | "loss_curve.csv"
                    | "train.log"
                    | "certificate.json"
            ),
            OutputKind::Evaluation => matches!(
                name,
                "metrics.json"
                    | "metrics.csv"
                    | "trajectories.csv"
                    | "obstacles.csv"
                    | "scenarios.csv"
            ),
            OutputKind::Comparison => {
                matches!(
                    name,
                    "compare.md"
                        | "compare.csv"
                        | "obstacles.csv"
                        | "scenarios.csv"
                        | "per_seed.csv"
                        | "aggregate.csv"
                ) || (name.starts_with("trajectories_") && name.ends_with(".csv"))
                    || (name.starts_with("metrics_") && name.ends_with(".json"))
            }
            OutputKind::Sweep => matches!(name, "sweep.toml" | "sweep.log" | "sbatch.sh"),
        }
    }

    /// The file without which a folder of this kind (from before the marker) is not one.
    fn key_file(self) -> &'static str {
        match self {
            OutputKind::Run => "checkpoint.json",
            OutputKind::Evaluation => "metrics.json",
            OutputKind::Comparison => "compare.csv",
            OutputKind::Sweep => "sweep.toml",
        }
    }
}

/// `.name.tmp-…`: a temporary file of [`super::write_atomic`].
fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// The content of [`MARKER`].
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Marker {
    format: String,
    kind: OutputKind,
    rpb_version: String,
}

const MARKER_FORMAT: &str = "rpb-output";

fn write_marker(dir: &Path, kind: OutputKind) -> Result<()> {
    let marker = Marker {
        format: MARKER_FORMAT.into(),
        kind,
        rpb_version: env!("CARGO_PKG_VERSION").into(),
    };
    super::write_json(&dir.join(MARKER), &marker)?;
    Ok(())
}

fn read_marker(dir: &Path) -> Option<Marker> {
    let text = std::fs::read_to_string(dir.join(MARKER)).ok()?;
    serde_json::from_str::<Marker>(&text)
        .ok()
        .filter(|m| m.format == MARKER_FORMAT)
}

/// Why `dir` is not an rpb output of `kind` (`None`: it is one).
pub fn foreign_reason(dir: &Path, kind: OutputKind) -> Option<String> {
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) => return Some(format!("cannot be read ({e})")),
    };
    if meta.file_type().is_symlink() {
        return Some("is a symbolic link".into());
    }
    if !meta.is_dir() {
        return Some("is not a folder".into());
    }
    match read_marker(dir) {
        Some(m) if m.kind != kind => {
            return Some(format!(
                "holds {} written by rpb, not {}",
                m.kind.article(),
                kind.article()
            ));
        }
        Some(_) => {}
        // A folder of an rpb version without the marker: its key file must be there and
        // be rpb's (for a run, a checkpoint that loads).
        None => {
            let key = dir.join(kind.key_file());
            let valid = match kind {
                OutputKind::Run => Checkpoint::load(&key).is_ok(),
                _ => key.is_file(),
            };
            if !valid {
                return Some(format!(
                    "has no {MARKER} marker and no {} of rpb's",
                    kind.key_file()
                ));
            }
        }
    }
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("cannot be listed ({e})")),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if !kind.allows(&name, is_dir) {
            return Some(format!("holds {name:?}, which rpb does not write there"));
        }
        if is_dir && name == "eval" && kind == OutputKind::Run {
            if let Some(why) = foreign_reason(&entry.path(), OutputKind::Evaluation) {
                return Some(format!("holds eval/, which {why}"));
            }
        }
    }
    None
}

/// A unique hidden sibling of `target`: `.<name>.rpb-<what>-<pid>-<nanos>`.
fn hidden_sibling(target: &Path, what: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    parent_of(target).join(format!(
        ".{}.rpb-{what}-{}-{nanos}",
        file_name(target),
        std::process::id()
    ))
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned())
}

/// The hidden staging (`rpb-staging`) and old (`rpb-old`) siblings of `target`, with the
/// pid that made each.
fn hidden_siblings(target: &Path) -> Vec<(PathBuf, &'static str, u32)> {
    let prefix = format!(".{}.rpb-", file_name(target));
    let Ok(entries) = std::fs::read_dir(parent_of(target)) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix(&prefix) else {
            continue;
        };
        for what in ["staging", "old"] {
            if let Some(tail) = rest.strip_prefix(what).and_then(|r| r.strip_prefix('-')) {
                let pid = tail
                    .split('-')
                    .next()
                    .and_then(|p| p.parse().ok())
                    .unwrap_or(0);
                found.push((entry.path(), what, pid));
            }
        }
    }
    found.sort();
    found
}

/// Whether `pid` is a live rpb process other than this one.
fn other_rpb_alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return false;
    }
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .is_ok_and(|c| String::from_utf8_lossy(&c).contains("rpb"))
}

/// Deletes a hidden folder rpb made, after checking it carries rpb's marker (or, killed
/// between creating it and writing the marker, holds nothing but rpb's temporary files).
fn remove_own(dir: &Path) -> Result<()> {
    let only_temporary = std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .flatten()
            .all(|e| is_temporary(&e.file_name().to_string_lossy()))
    });
    if read_marker(dir).is_none() && !only_temporary {
        return Err(Error::input(
            format!(
                "{} looks like rpb's but has no {MARKER} marker; it was left alone",
                dir.display()
            ),
            "inspect it and remove it yourself",
        ));
    }
    std::fs::remove_dir_all(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    Ok(())
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to)
        .with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
    sync_dir(parent_of(to))?;
    Ok(())
}

/// Repairs what an interrupted rpb left next to `target`: a sealed staging folder (complete
/// results whose swap was interrupted) is moved into place, an unsealed one (a run killed
/// before it was complete) is deleted, an orphaned old folder is restored if `target` is
/// missing and deleted otherwise. Folders of an rpb that is still running are refused.
/// Returns what was done, one line each.
pub fn repair(target: &Path) -> Result<Vec<String>> {
    let mut done = Vec::new();
    let siblings = hidden_siblings(target);
    for (path, _, pid) in &siblings {
        if other_rpb_alive(*pid) {
            return Err(Error::input(
                format!(
                    "another rpb (pid {pid}) is writing {} ({})",
                    target.display(),
                    path.display()
                ),
                "wait for it to finish, or choose another --out",
            ));
        }
    }
    let sealed = siblings
        .iter()
        .find(|(p, what, _)| *what == "staging" && p.join(SEALED).is_file());
    if let Some((staging, _, _)) = sealed {
        if target.exists() {
            let old = hidden_sibling(target, "old");
            rename(target, &old)?;
        }
        rename(staging, target)?;
        std::fs::remove_file(target.join(SEALED)).ok();
        done.push(format!(
            "completed an interrupted replacement of {}",
            target.display()
        ));
    }
    for (path, what, _) in hidden_siblings(target) {
        match what {
            "old" if !target.exists() => {
                rename(&path, target)?;
                done.push(format!(
                    "restored {} from an interrupted replacement",
                    target.display()
                ));
            }
            _ => {
                remove_own(&path)?;
                done.push(format!(
                    "removed {} (left by an interrupted rpb)",
                    path.display()
                ));
            }
        }
    }
    Ok(done)
}

/// An output folder being written: new results go to a hidden staging folder and are moved
/// into place when complete; a resumed run is written in place.
pub struct OutputDir {
    target: PathBuf,
    /// Where files are written now.
    current: PathBuf,
    kind: OutputKind,
    /// Whether an old folder at `target` is to be replaced on commit (`--force`).
    replacing: bool,
}

impl OutputDir {
    /// Prepares `target` for new results of `kind`: refused if it exists, unless `force`
    /// and it is rpb's own output of the same kind (then it is replaced on commit and kept
    /// until then).
    pub fn create(target: &Path, force: bool, kind: OutputKind) -> Result<OutputDir> {
        report_repairs(repair(target)?);
        let exists = std::fs::symlink_metadata(target).is_ok();
        if exists {
            if let Some(why) = foreign_reason(target, kind) {
                return Err(Error::input(
                    format!(
                        "{} {why}: it is not {} of rpb's, so rpb will not replace it",
                        target.display(),
                        kind.article()
                    ),
                    "choose another --out (rpb never deletes what it did not write)",
                ));
            }
            if !force {
                return Err(Error::input(
                    format!(
                        "{} already exists and holds {}",
                        target.display(),
                        kind.article()
                    ),
                    "pass --force to replace it (it is kept until the new results are complete), or choose another --out",
                ));
            }
        }
        let parent = parent_of(target);
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
        let staging = hidden_sibling(target, "staging");
        std::fs::create_dir(&staging)
            .with_context(|| format!("cannot create {}", staging.display()))?;
        write_marker(&staging, kind)?;
        Ok(OutputDir {
            target: target.to_path_buf(),
            current: staging,
            kind,
            replacing: exists,
        })
    }

    /// An existing rpb output of `kind`, written in place (`--resume`).
    pub fn existing(target: &Path, kind: OutputKind) -> Result<OutputDir> {
        report_repairs(repair(target)?);
        if let Some(why) = foreign_reason(target, kind) {
            return Err(Error::input(
                format!("{} {why}", target.display()),
                format!("pass {} written by rpb", kind.article()),
            ));
        }
        if read_marker(target).is_none() {
            write_marker(target, kind)?;
        }
        Ok(OutputDir {
            target: target.to_path_buf(),
            current: target.to_path_buf(),
            kind,
            replacing: false,
        })
    }

    /// Where files are being written now.
    pub fn path(&self) -> &Path {
        &self.current
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.current.join(name)
    }

    /// The folder the results are for.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves a new folder (one that replaces nothing) into place now, to be written in place
    /// from here on: a training run once it is resumable.
    pub fn publish_if_new(&mut self) -> Result<()> {
        if self.replacing || self.current == self.target {
            return Ok(());
        }
        sync_dir(&self.current)?;
        rename(&self.current, &self.target)?;
        self.current = self.target.clone();
        Ok(())
    }

    /// Moves the complete results into place (replacing the old folder, if any).
    pub fn commit(self) -> Result<PathBuf> {
        if self.current == self.target {
            return Ok(self.target);
        }
        std::fs::write(self.current.join(SEALED), b"")
            .with_context(|| format!("cannot write {}", self.current.display()))?;
        sync_dir(&self.current)?;
        let old = self.replacing.then(|| hidden_sibling(&self.target, "old"));
        if let Some(old) = &old {
            // Checked again: files the user put in meanwhile make it no longer rpb's alone.
            if let Some(why) = foreign_reason(&self.target, self.kind) {
                return Err(Error::input(
                    format!(
                        "{} {why}, so it was not replaced; the new results are in {}",
                        self.target.display(),
                        self.current.display()
                    ),
                    "move your files out of it and run again",
                ));
            }
            rename(&self.target, old)?;
        }
        rename(&self.current, &self.target)?;
        std::fs::remove_file(self.target.join(SEALED)).ok();
        if let Some(old) = &old {
            remove_own(old)?;
        }
        Ok(self.target)
    }

    /// Abandons the staged results (the target stays as it was).
    pub fn discard(self) {
        if self.current != self.target && read_marker(&self.current).is_some() {
            let _ = std::fs::remove_dir_all(&self.current);
        }
    }
}

fn report_repairs(lines: Vec<String>) {
    for l in lines {
        eprintln!("note: {l}");
    }
}

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is. Returns the
/// checkpoint and the folder it belongs to.
pub fn resolve_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if path.is_dir() {
        report_repairs(repair(path)?);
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
        // An interrupted swap may have left the folder aside.
        if !repair(path)?.is_empty() && path.is_dir() {
            return resolve_checkpoint(path);
        }
        return Err(Error::input(
            format!("{} does not exist", path.display()),
            "pass a checkpoint file or a run folder",
        ));
    }
    Ok((path.to_path_buf(), parent_of(path).to_path_buf()))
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

    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn output_dir_refuses_then_replaces_only_when_committed() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("run");
        let d = OutputDir::create(&target, false, OutputKind::Evaluation).unwrap();
        std::fs::write(d.file("metrics.json"), "good").unwrap();
        // Staged: the target does not exist before the commit.
        assert!(!target.exists());
        d.commit().unwrap();
        let err = OutputDir::create(&target, false, OutputKind::Evaluation)
            .err()
            .unwrap();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("--force"));
        let d = OutputDir::create(&target, true, OutputKind::Evaluation).unwrap();
        std::fs::write(d.file("metrics.json"), "new").unwrap();
        // Before commit the old result is intact.
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "good"
        );
        d.commit().unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        // Nothing else is left next to it.
        assert_eq!(listing(tmp.path()), ["run"]);
        assert_eq!(listing(&target), [MARKER, "metrics.json"]);
    }

    #[test]
    fn foreign_folders_are_never_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        // A user's folder, and an rpb evaluation with a file of the user's in it.
        let mine = tmp.path().join("mine");
        std::fs::create_dir(&mine).unwrap();
        std::fs::write(mine.join("notes.txt"), "mine").unwrap();
        let err = OutputDir::create(&mine, true, OutputKind::Evaluation)
            .err()
            .unwrap();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("will not replace"), "{err}");
        let eval = tmp.path().join("eval");
        let d = OutputDir::create(&eval, false, OutputKind::Evaluation).unwrap();
        d.commit().unwrap();
        std::fs::write(eval.join("notes.txt"), "mine").unwrap();
        let err = OutputDir::create(&eval, true, OutputKind::Evaluation)
            .err()
            .unwrap();
        assert!(err.to_string().contains("\"notes.txt\""), "{err}");
        // Another kind of rpb output.
        std::fs::remove_file(eval.join("notes.txt")).unwrap();
        let err = OutputDir::create(&eval, true, OutputKind::Comparison)
            .err()
            .unwrap();
        assert!(err.to_string().contains("an evaluation"), "{err}");
        // A regular file.
        let file = tmp.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let err = OutputDir::create(&file, true, OutputKind::Run)
            .err()
            .unwrap();
        assert!(err.to_string().contains("is not a folder"), "{err}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
        assert_eq!(
            std::fs::read_to_string(mine.join("notes.txt")).unwrap(),
            "mine"
        );
    }

    #[test]
    fn interrupted_swaps_are_repaired() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("out");
        let make = |content: &str| {
            let d = OutputDir::create(&target, true, OutputKind::Evaluation).unwrap();
            std::fs::write(d.file("metrics.json"), content).unwrap();
            d
        };
        make("old").commit().unwrap();
        // Killed between the two renames: the target is aside, the new one sealed.
        let d = make("new");
        std::fs::write(d.path().join(SEALED), "").unwrap();
        std::fs::rename(&target, hidden_sibling(&target, "old")).unwrap();
        std::mem::forget(d);
        assert!(!target.exists());
        let done = repair(&target).unwrap();
        assert_eq!(done.len(), 2, "completed, old one removed: {done:?}");
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        // Killed while the new results were written: the old folder stays, the staging goes.
        let d = make("half");
        std::mem::forget(d);
        assert_eq!(listing(tmp.path()).len(), 2);
        repair(&target).unwrap();
        assert_eq!(listing(tmp.path()), ["out"]);
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        // Killed after moving the old folder aside, before the new one was sealed: restored.
        let d = make("lost");
        std::fs::rename(&target, hidden_sibling(&target, "old")).unwrap();
        std::mem::forget(d);
        repair(&target).unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        assert_eq!(listing(tmp.path()), ["out"]);
    }
}
