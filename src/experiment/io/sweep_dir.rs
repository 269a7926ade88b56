//! A sweep folder on disk: its marker and its plan file `sweep.toml`, written once when the
//! sweep starts — by whichever of its tasks, started together, comes first ([`open`]) — and
//! read back to resume or aggregate it. What the plan means is
//! [`crate::experiment::sweep`]'s; this file only stores its text.

use super::layout;
use super::layout::{MARKER, OutputKind};
use super::ownership::{foreign_reason, read_marker, write_marker};
use super::staging::{WriteLock, clean_path};
use super::{fs_step, parent_of, sync_dir, write_atomic};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// The plan file of a sweep folder.
pub(crate) fn plan_path(dir: &Path) -> PathBuf {
    dir.join(layout::sweep::PLAN)
}

/// Whether `dir` is a sweep folder.
pub fn is_sweep(dir: &Path) -> bool {
    plan_path(dir).is_file()
}

/// Whether anything (a folder, a file, a link) is at `dir`.
pub fn exists(dir: &Path) -> bool {
    std::fs::symlink_metadata(dir).is_ok()
}

/// The text of `DIR/sweep.toml`.
pub(crate) fn read_plan(dir: &Path) -> Result<String> {
    let path = plan_path(dir);
    std::fs::read_to_string(&path).map_err(|e| {
        Error::input(
            format!("cannot read {}: {e}", path.display()),
            "pass a folder written by `rpb sweep`",
        )
    })
}

/// Refuses an existing `dir` that is not a sweep folder of rpb's.
pub(crate) fn check_ours(dir: &Path) -> Result<()> {
    match foreign_reason(dir, OutputKind::Sweep) {
        Some(why) => Err(Error::input(
            format!("{} {why}: it is not a sweep of rpb's", dir.display()),
            "choose another --out",
        )),
        None => Ok(()),
    }
}

/// Opens the sweep folder `dir` for the plan `plan_toml`, creating it if need be; returns
/// the plan already there (`Some`: the caller compares its meaning), or `None` when this call
/// wrote `plan_toml`.
///
/// Any number of rpb started at once may call this for the same folder (the tasks of an
/// array job), and a call killed at any instant leaves what the next one completes: the
/// folder is made under the exclusive lock `.<name>.rpb-lock` beside it (waited for: it is
/// held only for these few steps), its marker and plan are each written atomically, and an
/// existing folder without a plan is adopted only if it holds nothing but what this function
/// writes (the marker, rpb's temporary files) and a scheduler's log files
/// ([`layout::sweep::is_scheduler_log`], which the scheduler creates before the task starts).
pub(crate) fn open(dir: &Path, plan_toml: &str) -> Result<Option<String>> {
    // A complete plan is never partial (it is renamed into place): read it without the lock.
    if plan_path(dir).is_file() {
        return read_plan(dir).map(Some);
    }
    let dir = clean_path(dir)?;
    let parent = parent_of(&dir);
    fs_step::create_dir_all(parent).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", parent.display()),
            "choose another --out",
        )
    })?;
    let lock = WriteLock::wait(&dir)?;
    if plan_path(&dir).is_file() {
        return read_plan(&dir).map(Some);
    }
    if exists(&dir) {
        if let Some(why) = not_adoptable(&dir) {
            return Err(Error::input(
                format!("{} {why}: it is not a sweep of rpb's", dir.display()),
                "choose another --out",
            ));
        }
    } else {
        fs_step::create_dir(&dir).map_err(|e| {
            Error::input(
                format!("cannot create {}: {e}", dir.display()),
                "choose another --out",
            )
        })?;
        sync_dir(parent)?;
    }
    if read_marker(&dir).is_none() {
        write_marker(&dir, OutputKind::Sweep)?;
    }
    write_atomic(&plan_path(&dir), plan_toml.as_bytes())?;
    remove_stale_temporaries(&dir)?;
    drop(lock);
    Ok(None)
}

/// Removes the temporary files of the marker and the plan that an `open` killed before their
/// rename left (the caller holds the lock under which they are written, so none is live).
fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = layout::hidden_of(&name).is_some_and(|(base, rest)| {
            (base == MARKER || base == layout::sweep::PLAN) && layout::is_tmp_tag(rest)
        });
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            fs_step::remove_file(&entry.path())
                .with_context(|| format!("cannot remove {}", entry.path().display()))?;
        }
    }
    Ok(())
}

/// Why an existing folder without a plan cannot become a sweep folder (`None`: it holds
/// only a sweep's marker, rpb's temporary files and a scheduler's log files).
fn not_adoptable(dir: &Path) -> Option<String> {
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) => return Some(format!("cannot be read ({e})")),
    };
    if !meta.is_dir() {
        return Some("is not a folder".into());
    }
    if let Some(m) = read_marker(dir)
        && m.kind != OutputKind::Sweep
    {
        return Some(format!(
            "holds {} written by rpb, not a sweep",
            m.kind.article()
        ));
    }
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("cannot be listed ({e})")),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        let ours = name == MARKER
            || layout::sweep::is_scheduler_log(&name)
            || layout::hidden_of(&name).is_some_and(|(_, rest)| layout::is_tmp_tag(rest));
        if !(is_file && ours) {
            return Some(format!(
                "holds {name:?} and no {} (rpb makes a sweep only in a new folder, or in one holding just a scheduler's log files)",
                layout::sweep::PLAN
            ));
        }
    }
    None
}

/// Creates the folders above a run folder `out` of a sweep (the grid point's).
pub(crate) fn create_run_parent(out: &Path) -> Result<()> {
    if let Some(parent) = out.parent() {
        fs_step::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    Ok(())
}
