//! Everything that touches the filesystem: run folders, checkpoints, configs, CSV and JSON
//! outputs.
//!
//! - Every file is written atomically (a temporary file in the same folder, then a rename), so
//!   a crash never leaves a half-written checkpoint or metrics file ([`write_atomic`]).
//! - [`run_dir::OutputDir`] never replaces a good folder with a half-written one.
//! - [`checkpoint::Checkpoint`] is self-describing and checked on load.
//! - [`schema`] holds the layout of every CSV rpb writes, for its writers and its readers.

pub mod checkpoint;
pub mod run_dir;
pub mod schema;

pub use checkpoint::{CHECKPOINT_FORMAT, CHECKPOINT_VERSION, Checkpoint};
pub use run_dir::OutputDir;

use crate::experiment::config::{Experiment, Overrides};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::Serialize;
use std::path::Path;

/// Reads, parses and validates a config file.
pub fn read_config(path: &Path, overrides: &Overrides) -> Result<Experiment> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        Error::input(
            format!("cannot read config {}: {e}", path.display()),
            "check the path; example configs are in configs/",
        )
    })?;
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("experiment");
    Ok(Experiment::from_str_with(
        &text,
        &path.display().to_string(),
        stem,
        overrides,
    )?)
}

/// Writes `bytes` to `path` atomically (temporary file + rename in the same folder).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// Writes rows as CSV (atomically).
pub fn write_csv(path: &Path, header: &[&str], rows: &[Vec<String>]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("csv: {e}"))?;
    write_atomic(path, &bytes)
}

/// Writes a value as pretty JSON (atomically).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_atomic(path, text.as_bytes())
}

/// Formats a float for CSV: shortest representation that round-trips.
pub fn num(x: f64) -> String {
    format!("{x}")
}
