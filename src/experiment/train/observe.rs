//! What a training run reports as it goes: `train.log` and the progress bar
//! ([`Reporter`]), and `loss_curve.csv` ([`append_curve`], one row per epoch — the validation
//! cells filled at the log epochs only — flushed at once so that a killed run keeps its
//! curve). The progress bar is drawn only when stderr
//! is a terminal.

use crate::core::loss::LossTerms;
use crate::experiment::error::BadInput;
use crate::experiment::io::{num, write_csv};
use anyhow::Context;
#[cfg(feature = "progress")]
use std::io::IsTerminal;
use std::io::Write;
use std::path::Path;

#[cfg(feature = "progress")]
use indicatif::ProgressBar;
#[cfg(not(feature = "progress"))]
use no_bar::ProgressBar;

/// Prints to stderr (unless quiet), appends to `train.log`, and drives the progress bar.
pub struct Reporter {
    log: std::fs::File,
    bar: Option<ProgressBar>,
    quiet: bool,
}

impl Reporter {
    /// Appends to `log_path`; draws a progress bar of `epochs` unless `quiet` or stderr is not
    /// a terminal.
    pub fn new(log_path: &Path, epochs: usize, quiet: bool) -> anyhow::Result<Self> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log_path)
            .with_context(|| format!("cannot open {}", log_path.display()))?;
        #[cfg(not(feature = "progress"))]
        let bar = {
            let _ = epochs;
            None
        };
        #[cfg(feature = "progress")]
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(epochs as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} epochs  {msg}  [{elapsed_precise} < {eta}]",
                )
                .expect("valid template"),
            );
            b
        });
        Ok(Self { log, bar, quiet })
    }

    /// The bar starts at `epoch` (a resumed run).
    pub fn start_at(&self, epoch: usize) {
        if let Some(b) = &self.bar {
            b.set_position(epoch as u64);
        }
    }

    /// A line in train.log and on stderr.
    pub fn line(&mut self, msg: &str) -> anyhow::Result<()> {
        writeln!(self.log, "{msg}").context("cannot write train.log")?;
        match &self.bar {
            Some(b) => b.println(msg),
            None if !self.quiet => crate::experiment::io::progress(msg),
            None => {}
        }
        Ok(())
    }

    pub fn epoch(&self, epoch: usize, loss: f64, best: f64) {
        if let Some(b) = &self.bar {
            b.set_position(epoch as u64);
            b.set_message(format!("loss {loss:.4e}  best val {best:.4e}"));
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Without the `progress` feature no bar is drawn: a type with no values, so that the
/// reporter's code is the same with and without it.
#[cfg(not(feature = "progress"))]
mod no_bar {
    pub enum ProgressBar {}

    impl ProgressBar {
        pub fn set_position(&self, _: u64) {
            match *self {}
        }
        pub fn println(&self, _: &str) {
            match *self {}
        }
        pub fn set_message(&self, _: String) {
            match *self {}
        }
        pub fn finish_and_clear(&self) {
            match *self {}
        }
    }
}

/// Appends one row to `loss_curve.csv` (creating it with its header), flushed immediately
/// so that a killed run keeps its curve.
pub fn append_curve(path: &Path, header: &[String], row: &[String]) -> anyhow::Result<()> {
    let new = !path.exists();
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let mut w = csv::Writer::from_writer(file);
    if new {
        w.write_record(header)?;
    }
    w.write_record(row)?;
    w.flush()?;
    Ok(())
}

/// Keeps the rows of `loss_curve.csv` (whose columns are `columns`) for which `keep` of their
/// epoch is `Some` (on resume: those of the checkpoint and before): as they are for
/// `Some(true)`, with the validation cells emptied and `best` = 0 for `Some(false)` (an epoch
/// that is not validated). A damaged curve is bad input (exit 2), not a failure.
pub fn truncate_curve(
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

/// The row of an epoch that is not validated: its training loss and terms, empty validation
/// cells, `best` = 0.
pub fn train_row(
    terms: &[&str],
    epoch: usize,
    train: &LossTerms,
    lr: f64,
    wall: f64,
) -> Vec<String> {
    let mut row = vec![epoch.to_string(), num(train.total()), String::new()];
    row.extend(train.values_of(terms).into_iter().map(num));
    row.extend(terms.iter().map(|_| String::new()));
    row.push("0".to_string());
    row.push(num(lr));
    row.push(format!("{wall:.3}"));
    row
}

/// One row of `loss_curve.csv` with the loss terms called `terms`
/// ([`crate::core::loss::LossConfig::term_names`]), in the layout of
/// [`crate::experiment::io::schema::loss_curve_columns`].
pub fn curve_row(
    terms: &[&str],
    epoch: usize,
    train: &LossTerms,
    val: &LossTerms,
    best: bool,
    lr: f64,
    wall: f64,
) -> Vec<String> {
    let mut row = vec![epoch.to_string(), num(train.total()), num(val.total())];
    row.extend(train.values_of(terms).into_iter().map(num));
    row.extend(val.values_of(terms).into_iter().map(num));
    row.push(u8::from(best).to_string());
    row.push(num(lr));
    row.push(format!("{wall:.3}"));
    row
}
