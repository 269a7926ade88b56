//! `rpb plot PATH`: the `--label` options → [`plot_with`] → the figures written.

use super::{PlotArgs, emit, note_line};
use crate::experiment::error::{Error, Result};
use crate::report::plot::{PlotOptions, plot_with};

pub(super) fn run(a: PlotArgs) -> Result<()> {
    let labels = a
        .labels
        .iter()
        .map(|l| {
            l.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.to_string()))
                .ok_or_else(|| {
                    Error::input(
                        format!("--label {l}: expected NAME=TEXT"),
                        "e.g. --label corridor=rPB",
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let options = PlotOptions {
        out_dir: a.out.clone(),
        scenarios: a.scenarios.clone(),
        labels,
    };
    // Bad input (exit 2) or a failure to draw or write (exit 1), see plot::plot_with.
    let written = plot_with(&a.path, &options).map_err(|e| match Error::from(e) {
        Error::Input { what, .. } => Error::input(
            what,
            "pass a run, eval or compare folder, or a CSV written by rpb",
        ),
        other => other,
    })?;
    for note in &written.notes {
        note_line(&format!("note: {note}"));
    }
    for w in written.files {
        emit(&format!("wrote {}\n", w.display()))?;
    }
    Ok(())
}
