//! `rpb train CONFIG`: the config with its command-line overrides → [`train`] → one line.
//! The run goes to `runs/<experiment.name>/` unless `--out` says ([`layout::runs_root`]).

use super::{TrainArgs, emit, parse_sets};
use crate::experiment::config::Overrides;
use crate::experiment::error::Result;
use crate::experiment::io::{layout, read_config};
use crate::experiment::train::{TrainOptions, train};

pub(super) fn run(a: TrainArgs) -> Result<()> {
    let sets = parse_sets(&a.sets, "loss.alpha_col=1000")?;
    let overrides = Overrides {
        epochs: a.epochs,
        seed: a.seed,
        sets,
    };
    let exp = read_config(&a.config, &overrides)?;
    let options = TrainOptions {
        out: a.out.unwrap_or_else(|| layout::runs_root().join(&exp.name)),
        resume: a.resume,
        force: a.force,
        quiet: a.quiet,
    };
    let report = train(&exp, &options)?;
    if !a.quiet {
        emit(&format!(
            "{}: {} epochs in {:.1} s, best validation loss {:.6e} at epoch {}\n",
            report.out.display(),
            report.epochs,
            report.wall_seconds,
            report.best_val_loss,
            report.best_epoch
        ))?;
    }
    Ok(())
}
