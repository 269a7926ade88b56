//! What a training run reports as it goes: `train.log` and the progress bar
//! ([`Reporter`]), and `loss_curve.csv` ([`append_curve`], one row per epoch — the validation
//! cells filled at the log epochs only — flushed at once so that a killed run keeps its
//! curve). The progress bar is drawn only when stderr
//! is a terminal.

use crate::core::loss::LossTerms;
use crate::experiment::io::run_files::TrainLog;
use crate::experiment::text::num;
use std::io::IsTerminal;
use std::path::Path;

/// Prints to stderr (unless quiet), appends to `train.log`, and drives the progress bar.
pub struct Reporter {
    log: TrainLog,
    bar: Option<indicatif::ProgressBar>,
    quiet: bool,
}

impl Reporter {
    /// Appends to `log_path`; draws a progress bar of `epochs` unless `quiet` or stderr is not
    /// a terminal.
    pub fn new(log_path: &Path, epochs: usize, quiet: bool) -> anyhow::Result<Self> {
        let log = TrainLog::open(log_path)?;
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
        self.log.line(msg)?;
        match &self.bar {
            Some(b) => b.println(msg),
            None if !self.quiet => crate::experiment::text::progress(msg),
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
