//! Output folders rpb owns: a run, an evaluation, a comparison, a sweep.
//!
//! The contract: rpb replaces or deletes only folders it recognises as its own output of
//! the same kind, only with `--force`, and a run killed at any instant leaves either nothing
//! or a complete result.
//! - Every output folder carries a marker, [`MARKER`] (JSON: format, kind, version), and
//!   may hold only regular files and folders that rpb writes there ([`foreign_reason`]);
//!   a folder with anything else — a file of the user's, a link, a device — is not rpb's and
//!   is never replaced or deleted. (Folders of rpb versions before the marker are recognised
//!   by their contents, under the same rule.)
//! - One rpb at a time writes a folder: it holds an exclusive lock on `.<name>.rpb-lock` next
//!   to it for as long as it writes (the operating system drops it when the process dies, so
//!   a killed rpb never leaves a stale lock).
//! - New results are written into a hidden staging folder next to the target,
//!   `.<name>.rpb-staging-<pid>-<nanos>`, and moved into place when complete
//!   ([`OutputDir::commit`]) — or, for a new training run, as soon as it is resumable
//!   ([`OutputDir::publish_if_new`]). Replacing an old folder (`--force`) seals the staging
//!   folder, moves the old one aside to `.<name>.rpb-old-<pid>-<nanos>`, moves the new one in
//!   and deletes the old one (its marker last); every step is flushed to disk.
//! - What an interrupted rpb left is repaired, under the lock, by the next command that
//!   writes the folder ([`repair`]): a sealed staging folder is moved into place (if the
//!   target is still rpb's), an unsealed one is deleted, an orphaned old folder is restored
//!   if the target is missing and deleted otherwise. Hidden folders of these names that rpb
//!   did not write are left alone.
//!
//! [`resolve_checkpoint`] and [`resolve_run`] find a checkpoint from what a user names on the
//! command line.

use super::{Checkpoint, parent_of, sync_dir};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::{Component, Path, PathBuf};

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

    /// Whether rpb writes a regular file of this name into a folder of this kind.
    fn allows_file(self, name: &str) -> bool {
        match self {
            OutputKind::Run => matches!(
                name,
                "config.toml"
                    | "checkpoint.json"
                    | "best.json"
                    | "loss_curve.csv"
                    | "train.log"
                    | "certificate.json"
                    | "controller.safetensors"
                    | "controller.json"
            ),
            OutputKind::Evaluation => matches!(
                name,
                "metrics.json"
                    | "metrics.csv"
                    | "trajectories.csv"
                    | "states.csv"
                    | "obstacles.csv"
                    | "limits.csv"
                    | "scenarios.csv"
            ),
            OutputKind::Comparison => {
                matches!(
                    name,
                    "compare.md"
                        | "compare.csv"
                        | "obstacles.csv"
                        | "limits.csv"
                        | "scenarios.csv"
                        | "per_seed.csv"
                        | "aggregate.csv"
                ) || (name.starts_with("trajectories_") && name.ends_with(".csv"))
                    || (name.starts_with("states_") && name.ends_with(".csv"))
                    || (name.starts_with("metrics_") && name.ends_with(".json"))
            }
            OutputKind::Sweep => matches!(name, "sweep.toml" | "sbatch.sh"),
        }
    }

    /// The kind of a sub-folder of this name that rpb writes into a folder of this kind
    /// (checked on its own).
    fn allows_dir(self, name: &str) -> Option<SubDir> {
        match self {
            OutputKind::Run if name == "eval" => Some(SubDir::Output(OutputKind::Evaluation)),
            OutputKind::Sweep if name == "compare" => Some(SubDir::Output(OutputKind::Comparison)),
            OutputKind::Sweep if is_seed_dir(name) => Some(SubDir::Output(OutputKind::Run)),
            // A grid point's folder: its seeds' runs.
            OutputKind::Sweep => Some(SubDir::Point),
            _ => None,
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

/// What a sub-folder of an output folder is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SubDir {
    Output(OutputKind),
    /// A sweep's grid point: `seed<k>` runs only.
    Point,
}

fn is_seed_dir(name: &str) -> bool {
    name.strip_prefix("seed")
        .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
}

/// `.<name>.<rest>` with `name` an entry rpb writes here: rpb's temporary files
/// (`.<file>.tmp-<pid>-<n>`), locks (`.<entry>.rpb-lock`) and staging or old folders
/// (`.<dir>.rpb-staging-…`, `.<dir>.rpb-old-…`).
fn hidden_of(name: &str) -> Option<(&str, &str)> {
    let rest = name.strip_prefix('.')?;
    for tag in [".tmp-", ".rpb-lock", ".rpb-staging-", ".rpb-old-"] {
        if let Some(i) = rest.find(tag) {
            return Some((&rest[..i], &rest[i + 1..]));
        }
    }
    None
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
    let meta = std::fs::symlink_metadata(dir.join(MARKER)).ok()?;
    if !meta.is_file() {
        return None;
    }
    let text = std::fs::read_to_string(dir.join(MARKER)).ok()?;
    serde_json::from_str::<Marker>(&text)
        .ok()
        .filter(|m| m.format == MARKER_FORMAT)
}

/// Whether a file of a folder without a marker is the key file rpb wrote.
fn legacy_key_file(dir: &Path, kind: OutputKind) -> bool {
    let key = dir.join(kind.key_file());
    match kind {
        OutputKind::Run => Checkpoint::load(&key).is_ok(),
        OutputKind::Evaluation => std::fs::read_to_string(&key)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| {
                // The robots' metrics have collisions; every plant's have the rollout count.
                ["scenarios", "horizon", "eval_horizon"]
                    .iter()
                    .all(|k| v.get(k).is_some())
                    && ["robot_collisions", "non_finite_rollouts", "mean_loss"]
                        .iter()
                        .any(|k| v.get(k).is_some())
            }),
        OutputKind::Comparison => {
            dir.join("compare.md").is_file()
                && std::fs::read_to_string(&key)
                    .is_ok_and(|t| t.starts_with("controller,scenarios,"))
        }
        OutputKind::Sweep => false,
    }
}

/// Why `dir` is not an rpb output of `kind` (`None`: it is one, and holds nothing rpb did
/// not write).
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
        None if legacy_key_file(dir, kind) => {}
        None => {
            return Some(format!(
                "has no {MARKER} marker and no {} of rpb's",
                kind.key_file()
            ));
        }
    }
    foreign_entry(dir, &|name, is_dir| {
        if is_dir {
            kind.allows_dir(name)
        } else if kind.allows_file(name) || is_rpb_figure(dir, name) {
            Some(SubDir::Point) // any Some: allowed
        } else {
            None
        }
    })
}

/// An SVG that `rpb plot` drew.
fn is_rpb_figure(dir: &Path, name: &str) -> bool {
    name.ends_with(".svg")
        && std::fs::read(dir.join(name)).is_ok_and(|b| super::schema::is_rpb_svg(&b))
}

/// The first entry of `dir` that rpb does not write there: `allowed(name, is_dir)` says
/// what an entry is (`None`: not rpb's); sub-folders are checked recursively.
fn foreign_entry(dir: &Path, allowed: &dyn Fn(&str, bool) -> Option<SubDir>) -> Option<String> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("cannot be listed ({e})")),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(t) = entry.file_type() else {
            return Some(format!("holds {name:?}, which cannot be read"));
        };
        if !(t.is_file() || t.is_dir()) {
            return Some(format!(
                "holds {name:?}, which is a link, a device or a pipe (rpb writes none)"
            ));
        }
        if name == MARKER || name == SEALED {
            if t.is_file() {
                continue;
            }
            return Some(format!("holds a folder named {name:?}"));
        }
        if let Some((base, rest)) = hidden_of(&name) {
            // rpb's own hidden files and folders next to an entry it writes here.
            let base_ok = if rest.starts_with("tmp-") {
                allowed(base, false).is_some() || base.ends_with(".svg")
            } else {
                allowed(base, false).is_some() || allowed(base, true).is_some()
            };
            let ours = match rest {
                r if r.starts_with("tmp-") || r.starts_with("rpb-lock") => t.is_file(),
                _ => t.is_dir() && read_marker(&entry.path()).is_some(),
            };
            if base_ok && ours {
                continue;
            }
            return Some(format!("holds {name:?}, which rpb did not write"));
        }
        match (t.is_dir(), allowed(&name, t.is_dir())) {
            (false, Some(_)) => {}
            (true, Some(SubDir::Output(kind))) => {
                if let Some(why) = foreign_reason(&entry.path(), kind) {
                    return Some(format!("holds {name}/, which {why}"));
                }
            }
            (true, Some(SubDir::Point)) => {
                if let Some(why) = foreign_entry(&entry.path(), &|n, d| {
                    (d && is_seed_dir(n)).then_some(SubDir::Output(OutputKind::Run))
                }) {
                    return Some(format!("holds {name}/, which {why}"));
                }
            }
            _ => return Some(format!("holds {name:?}, which rpb does not write there")),
        }
    }
    None
}

/// `path` without a trailing `/` (which would follow a link) and without `.` components;
/// refused when it names no folder (`..`, empty).
pub fn clean_path(path: &Path) -> Result<PathBuf> {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    let last = out.components().next_back();
    match last {
        Some(Component::Normal(_)) => Ok(out),
        _ => Err(Error::input(
            format!(
                "{:?} does not name a folder rpb can create",
                path.display().to_string()
            ),
            "pass a path that ends in a folder name, e.g. --out results/run1",
        )),
    }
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

/// The hidden staging and old siblings of `target` that rpb wrote (they carry its marker,
/// or, killed before the marker was written, hold only its temporary files), each with its
/// tag.
fn own_siblings(target: &Path) -> Vec<(PathBuf, &'static str)> {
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
        if !entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        for what in ["staging", "old"] {
            if rest.starts_with(&format!("{what}-"))
                && (read_marker(&entry.path()).is_some() || only_temporary(&entry.path()))
            {
                found.push((entry.path(), what));
            }
        }
    }
    found.sort();
    found
}

fn only_temporary(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.flatten().all(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            e.file_type().is_ok_and(|t| t.is_file())
                && hidden_of(&n).is_some_and(|(_, r)| r.starts_with("tmp-"))
        })
    })
}

/// Deletes a folder rpb wrote — checked to hold nothing rpb did not write — its marker
/// last, so that a kill in the middle leaves a folder that is still recognisably rpb's.
fn remove_own(dir: &Path, kind: OutputKind) -> Result<()> {
    if !only_temporary(dir) {
        let kind = read_marker(dir).map_or(kind, |m| m.kind);
        if let Some(why) = foreign_reason(dir, kind) {
            return Err(Error::input(
                format!("{} {why}; it was left alone", dir.display()),
                "move your files out of it, then remove it yourself",
            ));
        }
    }
    remove_marker_last(dir)
}

/// Deletes `dir` if it is rpb's own output of `kind` and holds nothing rpb did not write;
/// otherwise leaves it and says why (`Ok(Some(why))`).
pub fn remove_output(dir: &Path, kind: OutputKind) -> Result<Option<String>> {
    if let Some(why) = foreign_reason(dir, kind) {
        return Ok(Some(why));
    }
    remove_marker_last(dir)?;
    Ok(None)
}

fn remove_marker_last(dir: &Path) -> Result<()> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if name == MARKER {
            continue;
        }
        let p = entry.path();
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            remove_marker_last(&p)?;
        } else {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    let marker = dir.join(MARKER);
    if marker.exists() {
        std::fs::remove_file(&marker)
            .with_context(|| format!("cannot remove {}", marker.display()))?;
    }
    std::fs::remove_dir(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    Ok(())
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to)
        .with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
    sync_dir(parent_of(to))?;
    Ok(())
}

/// The exclusive write lock of `target`, on `.<name>.rpb-lock` next to it.
pub struct WriteLock {
    _file: File,
}

impl WriteLock {
    /// Takes the lock, or says which folder another rpb is writing.
    pub fn take(target: &Path) -> Result<WriteLock> {
        match Self::try_take(target)? {
            Some(lock) => Ok(lock),
            None => Err(Error::input(
                format!("another rpb is writing {} right now", target.display()),
                "wait for it to finish, or choose another --out",
            )),
        }
    }

    /// The lock if no other process holds it.
    pub fn try_take(target: &Path) -> Result<Option<WriteLock>> {
        let path = parent_of(target).join(format!(".{}.rpb-lock", file_name(target)));
        if let Ok(meta) = std::fs::symlink_metadata(&path)
            && !meta.is_file()
        {
            return Err(Error::input(
                format!("{} is not a regular file", path.display()),
                "remove it (rpb keeps its write lock there)",
            ));
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => Ok(Some(WriteLock { _file: file })),
            Err(std::fs::TryLockError::WouldBlock) => Ok(None),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::Run(
                anyhow::Error::from(e).context(format!("cannot lock {}", path.display())),
            )),
        }
    }
}

/// Repairs what an interrupted rpb left next to `target` (the caller holds its lock): a
/// sealed staging folder (complete results whose swap was interrupted) is moved into place
/// if `target` is absent or still rpb's alone, an unsealed one (a run killed before it was
/// complete) is deleted, an orphaned old folder is restored if `target` is missing and
/// deleted otherwise. Returns what was done, one line each.
fn repair(target: &Path, kind: OutputKind, _lock: &WriteLock) -> Result<Vec<String>> {
    let mut done = Vec::new();
    let siblings = own_siblings(target);
    let sealed = siblings
        .iter()
        .find(|(p, what)| *what == "staging" && p.join(SEALED).is_file());
    if let Some((staging, _)) = sealed {
        let kind = read_marker(staging).map_or(kind, |m| m.kind);
        let exists = std::fs::symlink_metadata(target).is_ok();
        if exists && foreign_reason(target, kind).is_some() {
            done.push(format!(
                "the complete results of an interrupted replacement are in {}: {} was not replaced ({})",
                staging.display(),
                target.display(),
                foreign_reason(target, kind).unwrap_or_default()
            ));
        } else {
            if exists {
                rename(target, &hidden_sibling(target, "old"))?;
            }
            rename(staging, target)?;
            std::fs::remove_file(target.join(SEALED)).ok();
            done.push(format!(
                "completed an interrupted replacement of {}",
                target.display()
            ));
        }
    }
    for (path, what) in own_siblings(target) {
        if what == "staging" && path.join(SEALED).is_file() {
            continue;
        }
        let kind = read_marker(&path).map_or(kind, |m| m.kind);
        if what == "old" && std::fs::symlink_metadata(target).is_err() {
            rename(&path, target)?;
            done.push(format!(
                "restored {} from an interrupted replacement",
                target.display()
            ));
            continue;
        }
        match remove_own(&path, kind) {
            Ok(()) => done.push(format!(
                "removed {} (left by an interrupted rpb)",
                path.display()
            )),
            Err(e) => done.push(format!("{e}")),
        }
    }
    Ok(done)
}

/// An output folder being written: new results go to a hidden staging folder and are moved
/// into place when complete; a resumed run is written in place. Holds the folder's write
/// lock until it is dropped.
pub struct OutputDir {
    target: PathBuf,
    /// Where files are written now.
    current: PathBuf,
    kind: OutputKind,
    /// Whether an old folder at `target` is to be replaced on commit (`--force`).
    replacing: bool,
    _lock: WriteLock,
}

impl OutputDir {
    /// Prepares `target` for new results of `kind`: refused if it exists, unless `force`
    /// and it is rpb's own output of the same kind (then it is replaced on commit and kept
    /// until then).
    pub fn create(target: &Path, force: bool, kind: OutputKind) -> Result<OutputDir> {
        let target = clean_path(target)?;
        let parent = parent_of(&target);
        check_parent(parent)?;
        // A folder that is not rpb's is refused before anything is written next to it.
        if std::fs::symlink_metadata(&target).is_ok()
            && let Some(why) = foreign_reason(&target, kind)
        {
            return Err(Error::input(
                format!(
                    "{} {why}: it is not {} of rpb's alone, so rpb will not replace it",
                    target.display(),
                    kind.article()
                ),
                "choose another --out (rpb never deletes what it did not write)",
            ));
        }
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
        let lock = WriteLock::take(&target)?;
        report_repairs(repair(&target, kind, &lock)?);
        let exists = std::fs::symlink_metadata(&target).is_ok();
        if exists {
            if let Some(why) = foreign_reason(&target, kind) {
                return Err(Error::input(
                    format!(
                        "{} {why}: it is not {} of rpb's alone, so rpb will not replace it",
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
        let staging = hidden_sibling(&target, "staging");
        std::fs::create_dir(&staging)
            .with_context(|| format!("cannot create {}", staging.display()))?;
        write_marker(&staging, kind)?;
        Ok(OutputDir {
            target,
            current: staging,
            kind,
            replacing: exists,
            _lock: lock,
        })
    }

    /// An existing rpb output of `kind`, written in place (`--resume`).
    pub fn existing(target: &Path, kind: OutputKind) -> Result<OutputDir> {
        let target = clean_path(target)?;
        if std::fs::symlink_metadata(&target).is_ok()
            && let Some(why) = foreign_reason(&target, kind)
        {
            return Err(Error::input(
                format!("{} {why}", target.display()),
                format!("pass {} written by rpb", kind.article()),
            ));
        }
        let lock = WriteLock::take(&target)?;
        report_repairs(repair(&target, kind, &lock)?);
        if let Some(why) = foreign_reason(&target, kind) {
            return Err(Error::input(
                format!("{} {why}", target.display()),
                format!("pass {} written by rpb", kind.article()),
            ));
        }
        if read_marker(&target).is_none() {
            write_marker(&target, kind)?;
        }
        Ok(OutputDir {
            current: target.clone(),
            target,
            kind,
            replacing: false,
            _lock: lock,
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
            return Ok(self.target.clone());
        }
        if self.replacing
            && let Some(why) = foreign_reason(&self.target, self.kind)
        {
            // Files the user put in meanwhile make it no longer rpb's alone: the new results
            // go next to it, under a visible name.
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos());
            let aside = parent_of(&self.target)
                .join(format!("{}.rpb-new-{nanos}", file_name(&self.target)));
            rename(&self.current, &aside)?;
            return Err(Error::input(
                format!(
                    "{} {why}, so it was not replaced; the new results are in {}",
                    self.target.display(),
                    aside.display()
                ),
                "move your files out of it, or use the new folder",
            ));
        }
        std::fs::write(self.current.join(SEALED), b"")
            .with_context(|| format!("cannot write {}", self.current.display()))?;
        sync_dir(&self.current)?;
        let old = self.replacing.then(|| hidden_sibling(&self.target, "old"));
        if let Some(old) = &old {
            rename(&self.target, old)?;
        }
        rename(&self.current, &self.target)?;
        std::fs::remove_file(self.target.join(SEALED)).ok();
        if let Some(old) = &old {
            remove_own(old, self.kind)?;
        }
        Ok(self.target.clone())
    }

    /// Abandons the staged results (the target stays as it was).
    pub fn discard(self) {
        if self.current != self.target && read_marker(&self.current).is_some() {
            let _ = remove_marker_last(&self.current);
        }
    }
}

/// An output path's folder must be creatable: no existing ancestor may be a file or a
/// link to one.
fn check_parent(parent: &Path) -> Result<()> {
    let mut p = Some(parent);
    while let Some(dir) = p {
        if dir.as_os_str().is_empty() {
            break;
        }
        if let Ok(meta) = std::fs::metadata(dir) {
            if meta.is_dir() {
                return Ok(());
            }
            return Err(Error::input(
                format!(
                    "{} is not a folder, so nothing can be created in it",
                    dir.display()
                ),
                "choose an output path whose folders exist or can be created",
            ));
        }
        p = dir.parent();
    }
    Ok(())
}

fn report_repairs(lines: Vec<String>) {
    for l in lines {
        crate::experiment::io::note(&l);
    }
}

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is. Returns the
/// checkpoint and the folder it belongs to.
pub fn resolve_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if path.is_dir() {
        repair_if_free(path)?;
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
        if repair_if_free(path)? && path.is_dir() {
            return resolve_checkpoint(path);
        }
        return Err(Error::input(
            format!("{} does not exist", path.display()),
            "pass a checkpoint file or a run folder",
        ));
    }
    Ok((path.to_path_buf(), parent_of(path).to_path_buf()))
}

/// Repairs a run folder that is read (its lock free: no rpb is writing it). Returns whether
/// anything was done.
fn repair_if_free(path: &Path) -> Result<bool> {
    let Ok(path) = clean_path(path) else {
        return Ok(false);
    };
    if !parent_of(&path).is_dir() || own_siblings(&path).is_empty() {
        return Ok(false);
    }
    // A folder the user may not write (read-only results) is read as it is.
    let Ok(Some(lock)) = WriteLock::try_take(&path) else {
        return Ok(false);
    };
    let done = repair(&path, OutputKind::Run, &lock)?;
    let any = !done.is_empty();
    report_repairs(done);
    Ok(any)
}

/// A RUN argument of `eval`, `compare`, `certify` and `export`: a checkpoint, a folder, a
/// name under results/, or a variant — `rpb`, `bpb` or `base` — for the run of that variant
/// under results/ trained last (its best.json or checkpoint.json written last), with a note
/// saying which.
pub fn resolve_run(run: &str) -> Result<(PathBuf, PathBuf)> {
    let p = Path::new(run);
    if p.exists() {
        return resolve_checkpoint(p);
    }
    let under = Path::new("results").join(run);
    if under.exists() {
        return resolve_checkpoint(&under);
    }
    if let Some(dir) = latest_of_variant(Path::new("results"), run) {
        crate::experiment::io::note(&format!(
            "{run}: the {run} run under results/ trained last is {}",
            dir.display()
        ));
        return resolve_checkpoint(&dir);
    }
    let hint = if matches!(run, "rpb" | "bpb" | "base") {
        format!("no run under results/ has variant {run}: train one, or pass a run folder")
    } else {
        "train it first (`rpb train CONFIG`), or pass the path of its run folder".to_string()
    };
    Err(Error::input(
        format!("no run {run:?}: it is neither a file, a folder, nor results/{run}"),
        hint,
    ))
}

/// The run folder directly under `results` whose controller has `variant` (`rpb`, `bpb`,
/// `base`) and whose checkpoint was written last.
pub fn latest_of_variant(results: &Path, variant: &str) -> Option<PathBuf> {
    if !matches!(variant, "rpb" | "bpb" | "base") {
        return None;
    }
    let mut latest: Option<(std::time::SystemTime, PathBuf)> = None;
    for entry in std::fs::read_dir(results).ok()?.flatten() {
        let dir = entry.path();
        let Some(ck) = ["best.json", "checkpoint.json"]
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.is_file())
        else {
            continue;
        };
        let Ok(text) = std::fs::read_to_string(&ck) else {
            continue;
        };
        let is = serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|v| {
            v.get("format").and_then(|f| f.as_str()) == Some(super::CHECKPOINT_FORMAT)
                && v.pointer("/controller/variant").and_then(|f| f.as_str()) == Some(variant)
        });
        let Ok(when) = std::fs::metadata(&ck).and_then(|m| m.modified()) else {
            continue;
        };
        if is
            && latest
                .as_ref()
                .is_none_or(|(t, d)| when > *t || (when == *t && dir > *d))
        {
            latest = Some((when, dir));
        }
    }
    latest.map(|(_, d)| d)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The entries of `dir`, without rpb's lock files.
    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| !n.ends_with(".rpb-lock"))
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_variant_names_the_run_of_that_variant_trained_last() {
        let tmp = tempfile::tempdir().unwrap();
        let results = tmp.path();
        let write = |run: &str, variant: &str| {
            std::fs::create_dir_all(results.join(run)).unwrap();
            std::fs::write(
                results.join(run).join("best.json"),
                format!("{{\"format\": \"rpb-checkpoint\", \"controller\": {{\"variant\": \"{variant}\"}}}}"),
            )
            .unwrap();
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        write("corridor_bpb", "bpb");
        write("corridor", "rpb");
        write("mountain", "rpb");
        std::fs::create_dir_all(results.join("notes")).unwrap();
        std::fs::write(
            results.join("notes/best.json"),
            "{\"controller\": {\"variant\": \"bpb\"}}",
        )
        .unwrap();
        assert_eq!(
            latest_of_variant(results, "rpb"),
            Some(results.join("mountain"))
        );
        assert_eq!(
            latest_of_variant(results, "bpb"),
            Some(results.join("corridor_bpb"))
        );
        assert_eq!(latest_of_variant(results, "base"), None);
        assert_eq!(latest_of_variant(results, "corridor"), None);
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
        drop(d);
        assert!(!target.exists());
        let lock = WriteLock::take(&target).unwrap();
        let done = repair(&target, OutputKind::Evaluation, &lock).unwrap();
        drop(lock);
        assert_eq!(done.len(), 2, "completed, old one removed: {done:?}");
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        // Killed while the new results were written: the old folder stays, the staging goes.
        let d = make("half");
        drop(d);
        assert_eq!(listing(tmp.path()).len(), 2);
        let lock = WriteLock::take(&target).unwrap();
        repair(&target, OutputKind::Evaluation, &lock).unwrap();
        drop(lock);
        assert_eq!(listing(tmp.path()), ["out"]);
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        // Killed after moving the old folder aside, before the new one was sealed: restored.
        let d = make("lost");
        std::fs::rename(&target, hidden_sibling(&target, "old")).unwrap();
        drop(d);
        let lock = WriteLock::take(&target).unwrap();
        repair(&target, OutputKind::Evaluation, &lock).unwrap();
        drop(lock);
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            "new"
        );
        assert_eq!(listing(tmp.path()), ["out"]);
    }
}
