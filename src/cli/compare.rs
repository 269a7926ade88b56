//! `rpb compare RUN...`: the runs' [`Lineup`] and the test scenarios → [`compare`] → the
//! comparison folder and its table; exit 1 if a rollout diverged.

use super::{CompareArgs, emit, non_finite_is_failure};
use crate::experiment::compare::{Lineup, compare};
use crate::experiment::error::Result;
use crate::experiment::io::OutputDir;
use crate::experiment::io::OutputKind;

pub(super) fn run(a: CompareArgs) -> Result<()> {
    let lineup = Lineup::assemble(&a.runs, a.config.as_deref())?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| lineup.default_out(a.runs.len()));
    let setup = a.test.setup(lineup.experiment.clone())?;
    let dir = OutputDir::create(&out, a.force, OutputKind::Comparison)?;
    lineup
        .provenance(&setup, a.config.as_deref())?
        .write_into(dir.path())?;
    let sources = lineup.sources_markdown(setup.mismatch.as_deref());
    let cmp = compare(&setup, lineup.entries, a.test.trajectories);
    let title = format!("{} — {} test scenarios", setup.exp.name, setup.set.len());
    let md = cmp.markdown(&title) + &sources;
    cmp.write(&dir, &md, &setup, usize::from(a.test.precision))?;
    let path = dir.commit()?;
    emit(&md)?;
    emit(&format!("wrote {}\n", path.display()))?;
    non_finite_is_failure(&cmp.metrics())
}
