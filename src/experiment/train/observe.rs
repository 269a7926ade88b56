//! The observers of `rpb train` ([`super::executor::Observe`]): the log ([`Log`]: lines in
//! `train.log` and on stderr, at epoch 0 and the log epochs), the progress bar ([`Progress`],
//! every epoch; [`super::bar`]) and the loss curve ([`LossCurve`]: one row of
//! `loss_curve.csv` per epoch — the validation cells filled at the log epochs only — flushed
//! at once so that a killed run keeps its curve). The files are written through
//! [`crate::experiment::io::run_files`].

use super::bar::Bar;
use super::executor::{EpochReport, Observe, Schedule};
use crate::core::loss::LossTerms;
use crate::experiment::error::Result;
use crate::experiment::io::run_files::{CurveFile, TrainLog};
use crate::experiment::text::num;
use std::path::Path;

/// `train.log` and stderr (unless quiet; through the progress bar when there is one).
pub(crate) struct Log {
    file: TrainLog,
    bar: Bar,
    quiet: bool,
}

impl Log {
    /// Appends to `path`.
    pub fn open(path: &Path, bar: Bar, quiet: bool) -> anyhow::Result<Self> {
        Ok(Self {
            file: TrainLog::open(path)?,
            bar,
            quiet,
        })
    }

    /// A line in train.log and on stderr.
    pub fn line(&mut self, msg: &str) -> anyhow::Result<()> {
        self.file.line(msg)?;
        if self.bar.is_drawn() {
            self.bar.println(msg);
        } else if !self.quiet {
            crate::experiment::text::progress(msg);
        }
        Ok(())
    }
}

impl Observe for Log {
    fn schedule(&self) -> Schedule {
        Schedule::Validated
    }

    fn observe(&mut self, r: &EpochReport<'_>) -> Result<()> {
        let Some(val) = r.validation else {
            return Ok(());
        };
        let (epoch, epochs) = (r.epoch, r.epochs);
        let line = if epoch == 0 {
            format!(
                "epoch 0/{epochs}  train {:.6e}  val {:.6e} (best)",
                r.train.total(),
                val.total()
            )
        } else {
            format!(
                "epoch {epoch}/{epochs}  train {:.6e}  val {:.6e}{}  lr {:.2e}  {:.1} s",
                r.train.total(),
                val.total(),
                if r.best { " (best)" } else { "" },
                r.lr,
                r.wall
            )
        };
        Ok(self.line(&line)?)
    }

    fn message(&mut self, line: &str) -> Result<()> {
        Ok(self.line(line)?)
    }
}

/// The progress bar: the epoch, its training loss and the best validation loss.
pub(crate) struct Progress {
    pub bar: Bar,
}

impl Observe for Progress {
    fn schedule(&self) -> Schedule {
        Schedule::EveryEpoch
    }

    fn observe(&mut self, r: &EpochReport<'_>) -> Result<()> {
        if r.epoch > 0 {
            self.bar.set(
                r.epoch,
                Some(format!(
                    "loss {:.4e}  best val {:.4e}",
                    r.train.total(),
                    r.best_val
                )),
            );
        }
        Ok(())
    }
}

/// `loss_curve.csv`: a row per epoch.
pub(crate) struct LossCurve {
    file: CurveFile,
    /// The loss terms the curve logs.
    terms: Vec<&'static str>,
}

impl LossCurve {
    /// Appends to `path`, whose columns are `header`
    /// ([`crate::experiment::io::schema::loss_curve_columns`] of `terms`).
    pub fn open(path: &Path, header: &[String], terms: Vec<&'static str>) -> anyhow::Result<Self> {
        Ok(Self {
            file: CurveFile::open(path, header)?,
            terms,
        })
    }
}

impl Observe for LossCurve {
    fn schedule(&self) -> Schedule {
        Schedule::EveryEpoch
    }

    fn observe(&mut self, r: &EpochReport<'_>) -> Result<()> {
        let row = match r.validation {
            Some(val) => curve_row(&self.terms, r.epoch, r.train, val, r.best, r.lr, r.wall),
            None => train_row(&self.terms, r.epoch, r.train, r.lr, r.wall),
        };
        Ok(self.file.append(&row)?)
    }
}

/// The row of an epoch that is not validated: its training loss and terms, empty validation
/// cells, `best` = 0.
pub(crate) fn train_row(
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
pub(crate) fn curve_row(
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

/// What a run's watcher ([`super::train_watched`]) sees after an epoch (epoch 0: the untrained
/// controller of a fresh run).
#[derive(Clone, Debug)]
pub struct EpochProgress {
    pub epoch: usize,
    pub epochs: usize,
    /// The learning rate the epoch trained with (epoch 0: that of epoch 1).
    pub lr: f64,
    /// The epoch's mean training loss terms.
    pub train: LossTerms,
    /// The validation loss terms, at epoch 0 and the log epochs.
    pub validation: Option<LossTerms>,
    /// Whether this epoch's validation loss is the new best.
    pub best: bool,
    /// The best validation loss so far.
    pub best_val: f64,
    /// Training wall time so far, in seconds.
    pub wall: f64,
}

/// The caller's watcher as an observer, every epoch.
pub(crate) struct Watch<'w> {
    pub watcher: &'w mut dyn FnMut(&EpochProgress) -> Result<()>,
}

impl Observe for Watch<'_> {
    fn schedule(&self) -> Schedule {
        Schedule::EveryEpoch
    }

    fn observe(&mut self, r: &EpochReport<'_>) -> Result<()> {
        (self.watcher)(&EpochProgress {
            epoch: r.epoch,
            epochs: r.epochs,
            lr: r.lr,
            train: *r.train,
            validation: r.validation.copied(),
            best: r.best,
            best_val: r.best_val,
            wall: r.wall,
        })
    }
}
