//! The staging protocol: how rpb writes an output folder so that a run killed at any
//! instant leaves either nothing or a complete result, and one rpb at a time writes it.
//!
//! - One rpb at a time writes a folder: it holds an exclusive lock on `.<name>.rpb-lock` next
//!   to it for as long as it writes ([`WriteLock`]; the operating system drops it when the
//!   process dies, so a killed rpb never leaves a stale lock).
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
//! What may be replaced is decided by [`super::ownership`]; the names are
//! [`super::layout`]'s.

use super::layout::{
    FOLDER_NAME_MAX, NAME_MAX, OLD, OutputKind, SEALED, STAGING, aside_sibling, hidden_sibling,
    lock_file,
};
use super::ownership::{
    foreign_reason, key_file_is_rpbs, only_temporary, own_siblings, read_marker,
    remove_marker_last, remove_own, remove_stale_temporaries, write_marker,
};
use super::{fs_step, parent_of, sync_dir};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use std::fs::File;
use std::path::{Component, Path, PathBuf};

/// Refuses a folder name in `path` that the filesystem would refuse ("File name too long",
/// after a part of the output was written): `new` are the trailing components rpb creates,
/// each at most [`FOLDER_NAME_MAX`] bytes (room for its hidden siblings); the others, at most
/// [`NAME_MAX`]. `how` says how to make them shorter.
pub(crate) fn check_name_lengths(path: &Path, new: usize, how: &str) -> Result<()> {
    let names: Vec<&std::ffi::OsStr> = path
        .components()
        .filter_map(|c| match c {
            Component::Normal(n) => Some(n),
            _ => None,
        })
        .collect();
    let first_new = names.len().saturating_sub(new);
    for (i, name) in names.iter().enumerate() {
        let cap = if i >= first_new {
            FOLDER_NAME_MAX
        } else {
            NAME_MAX
        };
        let len = name.len();
        if len > cap {
            let text = name.to_string_lossy();
            let start: String = text.chars().take(40).collect();
            return Err(Error::input(
                format!(
                    "{}: the folder name \"{start}…\" has {len} bytes, more than the {cap} rpb can create (a file name may have at most {NAME_MAX} bytes, and rpb's hidden staging folder beside it adds {})",
                    path.display(),
                    NAME_MAX - FOLDER_NAME_MAX
                ),
                how,
            ));
        }
    }
    Ok(())
}

/// `path` without a trailing `/` (which would follow a link), without `.` components, and
/// with `..` resolved (`a/run1/../run1` is `a/run1`, so that the same folder has one name
/// for the lock and the staging protocol); refused when it names no folder (`..`, empty).
pub(crate) fn clean_path(path: &Path) -> Result<PathBuf> {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    check_name_lengths(
        &out,
        1,
        &format!("choose a shorter --out (folder names of at most {FOLDER_NAME_MAX} bytes)"),
    )?;
    let last = out.components().next_back();
    match last {
        Some(Component::Normal(name)) if out.components().any(|c| c == Component::ParentDir) => {
            // `a/run1/../run1` is `a/run1`: the parent resolved by the filesystem (which
            // knows what a `..` after a symbolic link means), kept relative to the working
            // folder when it lies inside it.
            let name = name.to_os_string();
            let parent = parent_of(&out);
            let real = std::fs::canonicalize(parent).map_err(|e| {
                Error::input(
                    format!(
                        "{}: cannot resolve {} ({e})",
                        path.display(),
                        parent.display()
                    ),
                    "pass a path whose folders exist",
                )
            })?;
            let here = std::env::current_dir()
                .ok()
                .and_then(|d| std::fs::canonicalize(d).ok());
            let real = match here.as_deref().and_then(|h| real.strip_prefix(h).ok()) {
                Some(rel) => rel.to_path_buf(),
                None => real,
            };
            Ok(real.join(name))
        }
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

/// Refuses a `target` inside another output of rpb's where outputs do not nest: only a run's
/// `eval/`, and anything inside a sweep folder (its runs, its `compare/`) are. (A run inside
/// another run's folder could then be neither resumed nor replaced: the outer one would hold
/// files it does not know.)
fn check_not_nested(target: &Path, kind: OutputKind) -> Result<()> {
    let abs = std::path::absolute(target).unwrap_or_else(|_| target.to_path_buf());
    for outer in abs.ancestors().skip(1) {
        let Some(marker) = super::ownership::read_marker(outer) else {
            continue;
        };
        let allowed = match marker.kind {
            OutputKind::Sweep => true,
            OutputKind::Run => {
                kind == OutputKind::Evaluation
                    && abs.parent() == Some(outer)
                    && abs.file_name() == Some(std::ffi::OsStr::new(super::layout::run::EVAL_DIR))
            }
            OutputKind::Evaluation | OutputKind::Comparison => false,
        };
        if !allowed {
            let shown = std::env::current_dir()
                .ok()
                .and_then(|d| outer.strip_prefix(d).ok().map(Path::to_path_buf))
                .unwrap_or_else(|| outer.to_path_buf());
            return Err(Error::input(
                format!(
                    "{} is inside {}, {} written by rpb: {} cannot go there (the outer folder could then be neither resumed nor replaced)",
                    target.display(),
                    shown.display(),
                    marker.kind.article(),
                    kind.article()
                ),
                "choose an --out outside it",
            ));
        }
    }
    Ok(())
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    fs_step::rename(from, to)
        .with_context(|| format!("cannot move {} to {}", from.display(), to.display()))?;
    sync_dir(parent_of(to))?;
    Ok(())
}

/// The exclusive write lock of `target`, on `.<name>.rpb-lock` next to it. The lock file is
/// removed when the lock is released (while it is still held: an rpb that opened it
/// meanwhile finds it gone once it gets the lock, and takes a new one), so that rpb leaves
/// no lock files behind but those of a killed rpb, which the next one re-uses.
pub(crate) struct WriteLock {
    file: File,
    path: PathBuf,
}

impl Drop for WriteLock {
    fn drop(&mut self) {
        if is_at(&self.file, &self.path) {
            let _ = fs_step::remove_file(&self.path);
        }
    }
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

    /// The lock, waited for while another process holds it.
    pub(crate) fn wait(target: &Path) -> Result<WriteLock> {
        let path = lock_file(target);
        loop {
            let file = open_lock_file(&path)?;
            file.lock()
                .with_context(|| format!("cannot lock {}", path.display()))?;
            // Removed by the rpb that held it: lock the new file.
            if is_at(&file, &path) {
                return Ok(WriteLock { file, path });
            }
        }
    }

    /// The lock if no other process holds it.
    pub(crate) fn try_take(target: &Path) -> Result<Option<WriteLock>> {
        let path = lock_file(target);
        if let Ok(meta) = std::fs::symlink_metadata(&path)
            && !meta.is_file()
        {
            return Err(Error::input(
                format!("{} is not a regular file", path.display()),
                "remove it (rpb keeps its write lock there)",
            ));
        }
        loop {
            let file = open_lock_file(&path)?;
            match file.try_lock() {
                // Removed by the clean-up of a complete sweep after it was opened here: the
                // lock of an unlinked file locks nothing, so take the new file's.
                Ok(()) if !is_at(&file, &path) => continue,
                Ok(()) => {
                    // Who holds it, for the message of another rpb that finds it taken.
                    let _ = fs_step::set_len(&file, 0);
                    let _ = fs_step::write_all(&file, std::process::id().to_string().as_bytes());
                    return Ok(Some(WriteLock { file, path }));
                }
                Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
                Err(std::fs::TryLockError::Error(e)) => {
                    return Err(Error::Run(
                        anyhow::Error::from(e).context(format!("cannot lock {}", path.display())),
                    ));
                }
            }
        }
    }
}

/// Opens (creating it if need be) the lock file `path`.
fn open_lock_file(path: &Path) -> Result<File> {
    Ok(fs_step::open_or_create(path).with_context(|| format!("cannot open {}", path.display()))?)
}

/// Whether the open `file` is still the file at `path` (not unlinked or replaced since it
/// was opened): a lock taken on it is then the lock of `path`.
fn is_at(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), std::fs::symlink_metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

/// Deletes the lock file of `target` that a killed rpb left, if no rpb holds it (taken and
/// released, which removes it, [`WriteLock`]); returns whether it was removed. A lock file
/// another rpb holds is left.
pub(crate) fn remove_idle_lock(target: &Path) -> Result<bool> {
    let path = lock_file(target);
    if !std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
        return Ok(false);
    }
    Ok(WriteLock::try_take(target)?.is_some())
}

/// The write lock of the run folder `folder`, held while a command reads its checkpoint and
/// writes into it (`eval` writing `RUN/eval`, `certify`, `export`), so that a `train --force`
/// or `--resume` of the same run cannot replace it in between; `None` when `folder` is not a
/// run folder of rpb's or cannot be locked here (read-only results are read as they are).
/// Fails, exit 1, while another rpb writes the run.
#[cfg_attr(not(feature = "cli"), allow(dead_code))] // The command line's recipes use it.
pub(crate) fn hold_run(folder: &Path) -> Result<Option<WriteLock>> {
    let Some(marker) = read_marker(folder) else {
        return Ok(None);
    };
    if marker.kind != OutputKind::Run {
        return Ok(None);
    }
    match WriteLock::try_take(folder) {
        Ok(Some(lock)) => Ok(Some(lock)),
        Ok(None) => {
            let pid = std::fs::read_to_string(lock_file(folder)).unwrap_or_default();
            let who = match pid.trim() {
                "" => String::new(),
                p => format!(" (pid {p})"),
            };
            Err(Error::Run(anyhow::anyhow!(
                "{} is being written by another rpb{who}: wait for it to finish, then run this again",
                folder.display()
            )))
        }
        Err(_) => Ok(None),
    }
}

/// Repairs what an interrupted rpb left next to `target` (the caller holds its lock): a
/// sealed staging folder (complete results whose swap was interrupted) is moved into place
/// if `target` is absent or still rpb's alone, an unsealed one (a run killed before it was
/// complete) is deleted, an orphaned old folder is restored if `target` is missing and
/// deleted otherwise. Returns what was done, one line each.
pub(super) fn repair(target: &Path, kind: OutputKind, _lock: &WriteLock) -> Result<Vec<String>> {
    let mut done = Vec::new();
    let siblings = own_siblings(target);
    let sealed = siblings
        .iter()
        .find(|(p, what)| *what == STAGING && p.join(SEALED).is_file());
    if let Some((staging, _)) = sealed {
        let kind = read_marker(staging).map_or(kind, |m| m.kind);
        let exists = std::fs::symlink_metadata(target).is_ok();
        // Only rpb's own complete output is promoted: nothing but its files, and its key
        // file (a run's checkpoint, an evaluation's metrics) readable as rpb writes it. A
        // folder that merely looks like a staging folder is left alone.
        let not_ours = foreign_reason(staging, kind).or_else(|| {
            (!key_file_is_rpbs(staging, kind))
                .then(|| format!("has no readable {} of rpb's", kind.key_file()))
        });
        if let Some(why) = not_ours {
            done.push(format!(
                "{} looks like the staging folder of an interrupted replacement of {}, but {why}: it was left alone, and {} was not changed",
                staging.display(),
                target.display(),
                target.display()
            ));
        } else if exists && foreign_reason(target, kind).is_some() {
            done.push(format!(
                "the complete results of an interrupted replacement are in {}: {} was not replaced ({})",
                staging.display(),
                target.display(),
                foreign_reason(target, kind).unwrap_or_default()
            ));
        } else {
            if exists {
                rename(target, &hidden_sibling(target, OLD))?;
            }
            rename(staging, target)?;
            fs_step::remove_file(&target.join(SEALED)).ok();
            done.push(format!(
                "completed an interrupted replacement of {}",
                target.display()
            ));
        }
    }
    for (path, what) in own_siblings(target) {
        if what == STAGING && path.join(SEALED).is_file() {
            continue;
        }
        let kind = read_marker(&path).map_or(kind, |m| m.kind);
        if what == OLD && std::fs::symlink_metadata(target).is_err() {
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

/// Whether the folder at `target` is (or [`repair`] is about to make it) the output of a
/// fresh write (not a replacement) that was interrupted after its results were complete and
/// sealed: killed after sealing its staging folder (no folder at `target` yet), or after
/// moving the sealed folder into place (it still holds the seal). A replacement (`--force`)
/// leaves the old folder beside it until after the seal is removed, and its re-run
/// replaces anyway. Checked before [`repair`].
fn completes_an_interrupted_write(target: &Path) -> bool {
    let siblings = own_siblings(target);
    if siblings.iter().any(|(_, what)| *what == OLD) {
        return false;
    }
    if std::fs::symlink_metadata(target).is_ok() {
        return target.join(SEALED).is_file();
    }
    siblings
        .iter()
        .any(|(p, what)| *what == STAGING && p.join(SEALED).is_file())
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
    /// Committed or discarded: nothing is left to clean up when it is dropped.
    finished: bool,
    _lock: WriteLock,
}

impl Drop for OutputDir {
    /// A staging folder that was neither committed nor discarded — a command that failed
    /// part-way (a full disk, a write refused) — is deleted, so that a failure leaves the
    /// target as it was and nothing beside it. One that is sealed (complete, its swap under
    /// way) is kept for [`repair`].
    fn drop(&mut self) {
        if self.finished || self.current == self.target || self.current.join(SEALED).exists() {
            return;
        }
        if read_marker(&self.current).is_some() || only_temporary(&self.current) {
            let _ = remove_own(&self.current, self.kind);
        }
    }
}

impl OutputDir {
    /// Prepares `target` for new results of `kind`: refused if it exists, unless `force`
    /// and it is rpb's own output of the same kind (then it is replaced on commit and kept
    /// until then).
    pub fn create(target: &Path, force: bool, kind: OutputKind) -> Result<OutputDir> {
        let target = clean_path(target)?;
        check_not_nested(&target, kind)?;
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
                "move your files out of it, or choose another --out (rpb never deletes what it did not write)",
            ));
        }
        fs_step::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
        let lock = WriteLock::take(&target)?;
        let interrupted = completes_an_interrupted_write(&target);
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
                    "move your files out of it, or choose another --out (rpb never deletes what it did not write)",
                ));
            }
            // Completed by the repair (or holding the seal of a move that was under way),
            // the folder is the output of a command that was interrupted before it finished:
            // the command run again replaces it, as if it had not been interrupted.
            if !force && !interrupted {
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
        let staging = hidden_sibling(&target, STAGING);
        fs_step::create_dir(&staging)
            .with_context(|| format!("cannot create {}", staging.display()))?;
        write_marker(&staging, kind)?;
        Ok(OutputDir {
            target,
            current: staging,
            kind,
            replacing: exists,
            finished: false,
            _lock: lock,
        })
    }

    /// An existing rpb output of `kind`, written in place (`--resume`).
    pub(crate) fn existing(target: &Path, kind: OutputKind) -> Result<OutputDir> {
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
        for stale in remove_stale_temporaries(&target, kind)? {
            crate::experiment::text::note(&format!(
                "removed {} (left by an interrupted rpb)",
                stale.display()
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
            finished: false,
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
    pub(crate) fn publish_if_new(&mut self) -> Result<()> {
        if self.replacing || self.current == self.target {
            return Ok(());
        }
        sync_dir(&self.current)?;
        rename(&self.current, &self.target)?;
        self.current = self.target.clone();
        Ok(())
    }

    /// Moves the complete results into place (replacing the old folder, if any).
    pub fn commit(mut self) -> Result<PathBuf> {
        if self.current == self.target {
            return Ok(self.target.clone());
        }
        if self.replacing
            && let Some(why) = foreign_reason(&self.target, self.kind)
        {
            // Files the user put in meanwhile make it no longer rpb's alone: the new results
            // go next to it, under a visible name.
            let aside = aside_sibling(&self.target);
            rename(&self.current, &aside)?;
            self.finished = true;
            return Err(Error::input(
                format!(
                    "{} {why}, so it was not replaced; the new results are in {}",
                    self.target.display(),
                    aside.display()
                ),
                "move your files out of it, or use the new folder",
            ));
        }
        fs_step::write_file(&self.current.join(SEALED), b"")
            .with_context(|| format!("cannot write {}", self.current.display()))?;
        sync_dir(&self.current)?;
        let old = self.replacing.then(|| hidden_sibling(&self.target, OLD));
        if let Some(old) = &old {
            rename(&self.target, old)?;
        }
        rename(&self.current, &self.target)?;
        self.finished = true;
        fs_step::remove_file(&self.target.join(SEALED)).ok();
        if let Some(old) = &old {
            remove_own(old, self.kind)?;
        }
        Ok(self.target.clone())
    }

    /// What a kill leaves: the staging folder as it is (a killed rpb runs no clean-up), its
    /// lock released.
    #[cfg(test)]
    pub(crate) fn killed(mut self) {
        self.finished = true;
    }

    /// Abandons the staged results (the target stays as it was).
    pub(crate) fn discard(mut self) {
        if self.current != self.target && read_marker(&self.current).is_some() {
            let _ = remove_marker_last(&self.current);
        }
        self.finished = true;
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
        crate::experiment::text::note(&l);
    }
}

/// Repairs a run folder that is read (its lock free: no rpb is writing it). Returns whether
/// anything was done.
pub(super) fn repair_if_free(path: &Path) -> Result<bool> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::io::layout::MARKER;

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
    fn a_released_lock_removes_its_file_and_an_idle_one_is_removed_only_when_free() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("run");
        let lock = WriteLock::try_take(&target).unwrap().unwrap();
        assert!(lock_file(&target).is_file());
        // Held: another taker sees it busy, and the clean-up leaves it.
        assert!(WriteLock::try_take(&target).unwrap().is_none());
        assert!(!remove_idle_lock(&target).unwrap());
        assert!(lock_file(&target).is_file());
        drop(lock);
        assert!(!lock_file(&target).exists());
        // Left by a killed rpb (nobody holds it): removed.
        std::fs::write(lock_file(&target), "12345").unwrap();
        assert!(remove_idle_lock(&target).unwrap());
        assert!(!lock_file(&target).exists());
        // Opened by one rpb, removed by the holder meanwhile: the late one locks a new file,
        // so that two rpb never both hold the lock of one folder.
        let holder = WriteLock::try_take(&target).unwrap().unwrap();
        let late = open_lock_file(&lock_file(&target)).unwrap();
        drop(holder);
        late.try_lock().unwrap();
        assert!(!is_at(&late, &lock_file(&target)));
        let now = WriteLock::try_take(&target).unwrap().unwrap();
        assert!(is_at(&now.file, &lock_file(&target)));
    }

    #[test]
    fn output_dir_refuses_then_replaces_only_when_committed() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("run");
        // metrics.json as rpb writes it (its content is checked), tagged.
        let metrics = |tag: &str| {
            format!(
                "{{\"scenarios\": 1, \"horizon\": 1, \"eval_horizon\": 1, \"mean_loss\": 0.0, \"tag\": \"{tag}\"}}"
            )
        };
        let d = OutputDir::create(&target, false, OutputKind::Evaluation).unwrap();
        std::fs::write(d.file("metrics.json"), metrics("good")).unwrap();
        // Staged: the target does not exist before the commit.
        assert!(!target.exists());
        d.commit().unwrap();
        let err = OutputDir::create(&target, false, OutputKind::Evaluation)
            .err()
            .unwrap();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("--force"));
        let d = OutputDir::create(&target, true, OutputKind::Evaluation).unwrap();
        std::fs::write(d.file("metrics.json"), metrics("new")).unwrap();
        // Before commit the old result is intact.
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            metrics("good")
        );
        d.commit().unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            metrics("new")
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
        // metrics.json as rpb writes it (only rpb's complete output is promoted), tagged.
        let metrics = |tag: &str| {
            format!(
                "{{\"scenarios\": 1, \"horizon\": 1, \"eval_horizon\": 1, \"mean_loss\": 0.0, \"tag\": \"{tag}\"}}"
            )
        };
        let make = |content: &str| {
            let d = OutputDir::create(&target, true, OutputKind::Evaluation).unwrap();
            std::fs::write(d.file("metrics.json"), metrics(content)).unwrap();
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
            metrics("new")
        );
        // Killed while the new results were written: the old folder stays, the staging goes.
        let d = make("half");
        d.killed();
        assert_eq!(listing(tmp.path()).len(), 2);
        let lock = WriteLock::take(&target).unwrap();
        repair(&target, OutputKind::Evaluation, &lock).unwrap();
        drop(lock);
        assert_eq!(listing(tmp.path()), ["out"]);
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            metrics("new")
        );
        // Killed after moving the old folder aside, before the new one was sealed: restored.
        let d = make("lost");
        std::fs::rename(&target, hidden_sibling(&target, "old")).unwrap();
        d.killed();
        let lock = WriteLock::take(&target).unwrap();
        repair(&target, OutputKind::Evaluation, &lock).unwrap();
        drop(lock);
        assert_eq!(
            std::fs::read_to_string(target.join("metrics.json")).unwrap(),
            metrics("new")
        );
        assert_eq!(listing(tmp.path()), ["out"]);
    }
}
