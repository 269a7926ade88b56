//! A sweep folder on disk: its marker and its plan file `sweep.toml`, written once when the
//! sweep starts, and read back to resume or aggregate it. What the plan means is
//! [`crate::experiment::sweep`]'s; this file only stores its text.

use super::layout;
use super::layout::{MARKER, OutputKind};
use super::ownership::foreign_reason;
use super::write_atomic;
use crate::experiment::error::{Error, Result};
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

/// Creates a new sweep folder with its marker and its plan (`plan_toml`).
pub fn create(dir: &Path, plan_toml: &str) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", dir.display()),
            "choose another --out",
        )
    })?;
    let marker = serde_json::json!({
        "format": "rpb-output",
        "kind": "sweep",
        "rpb_version": env!("CARGO_PKG_VERSION"),
    });
    write_atomic(&dir.join(MARKER), marker.to_string().as_bytes())?;
    write_atomic(&plan_path(dir), plan_toml.as_bytes())?;
    Ok(())
}

/// Creates the folders above a run folder `out` of a sweep (the grid point's).
pub(crate) fn create_run_parent(out: &Path) -> Result<()> {
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent).map_err(anyhow::Error::from)?;
    }
    Ok(())
}
