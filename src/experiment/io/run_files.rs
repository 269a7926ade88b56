//! The files a training run appends to as it goes: `loss_curve.csv` ([`CurveFile`], one
//! row per epoch, flushed at once so that a killed run keeps its curve; [`truncate_curve`]
//! cuts it back to the checkpoint on resume) and `train.log` ([`TrainLog`]). What goes into
//! them is decided by the training observers (`crate::experiment::train::observe`).

use super::write_csv;
use crate::experiment::error::BadInput;
use anyhow::Context;
use std::path::Path;

/// `train.log`, opened for appending.
pub(crate) struct TrainLog {
    file: std::fs::File,
    path: std::path::PathBuf,
}

impl TrainLog {
    /// Opens `path` for appending (creating it).
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let file = super::fs_step::open_append(path, true)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Appends one line.
    pub fn line(&mut self, msg: &str) -> anyhow::Result<()> {
        super::fs_step::write_all(&self.file, format!("{msg}\n").as_bytes())
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// `loss_curve.csv`, opened for appending: one row per epoch, each flushed at once so that a
/// killed run keeps its curve. The file stays open, so rows land in it wherever its folder
/// is moved (a new run's staging folder is moved into place while it trains).
pub(crate) struct CurveFile {
    writer: csv::Writer<std::fs::File>,
    path: std::path::PathBuf,
}

impl CurveFile {
    /// Opens `path` for appending; if it does not exist, it is first written with its
    /// `header` atomically ([`write_csv`]), so that a kill at any instant leaves no curve or a
    /// curve with rpb's header — never an empty file, which would not be recognisably rpb's
    /// and would keep a killed run's staging folder from being cleaned up.
    pub fn open(path: &Path, header: &[String]) -> anyhow::Result<Self> {
        if !path.exists() {
            let header: Vec<&str> = header.iter().map(String::as_str).collect();
            write_csv(path, &header, &[])?;
        }
        let file = super::fs_step::open_append(path, false)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Self {
            writer: csv::Writer::from_writer(file),
            path: path.to_path_buf(),
        })
    }

    /// Appends one row, flushed.
    pub(crate) fn append(&mut self, row: &[String]) -> anyhow::Result<()> {
        let written = self
            .writer
            .write_record(row)
            .map_err(anyhow::Error::from)
            .and_then(|()| Ok(super::fs_step::writing(|| self.writer.flush())?));
        written.with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// Keeps the rows of `loss_curve.csv` (whose columns are `columns`) for which `keep` of their
/// epoch is `Some` (on resume: those of the checkpoint and before): as they are for
/// `Some(true)`, with the validation cells emptied and `best` = 0 for `Some(false)` (an epoch
/// that is not validated). A damaged curve is bad input (exit 2), not a failure.
pub(crate) fn truncate_curve(
    path: &Path,
    columns: &[String],
    keep: impl Fn(usize) -> Option<bool>,
) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let damaged = |why: String| {
        anyhow::Error::new(BadInput(format!(
            "{} is damaged ({why}); the run cannot be resumed exactly",
            path.display()
        )))
    };
    let mut r = csv::Reader::from_path(path).map_err(|e| damaged(e.to_string()))?;
    let header = r.headers().map_err(|e| damaged(e.to_string()))?.clone();
    if header.iter().ne(columns.iter().map(String::as_str)) {
        return Err(damaged("its header is not rpb's".into()));
    }
    let mut rows = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| damaged(e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let e: usize = rec
            .get(0)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| damaged(format!("line {line}: no epoch")))?;
        match keep(e) {
            None => {}
            Some(true) => rows.push(rec.iter().map(str::to_string).collect::<Vec<_>>()),
            Some(false) => rows.push(
                rec.iter()
                    .zip(columns)
                    .map(|(v, c)| match c.as_str() {
                        c if c.starts_with("val_") => String::new(),
                        "best" => "0".to_string(),
                        _ => v.to_string(),
                    })
                    .collect(),
            ),
        }
    }
    let header: Vec<&str> = header.iter().collect();
    write_csv(path, &header, &rows)
}
