//! `rpb sweep CONFIG --seeds …`: the [`Sweep`] → its task commands (`--list`), its Slurm
//! script (`--emit`), one task (`--task`) or every run here → one line, or the failed runs.

use super::{SweepArgs, emit, note_line};
use crate::experiment::error::Result;
use crate::experiment::sweep::{Sweep, submit_commands};

pub(super) fn run(a: SweepArgs) -> Result<()> {
    // `--epochs N` is `--set training.epochs=N`, for every run.
    let mut sets = a.sets.clone();
    if let Some(n) = a.epochs {
        sets.push(format!("training.epochs={n}"));
    }
    let sweep = Sweep::prepare(&a.config, &a.seeds, &a.grid, &sets, a.out.clone())?;
    let program = std::env::args().next().unwrap_or_else(|| "rpb".into());
    if a.list {
        for command in sweep.task_commands(&program) {
            emit(&format!("{command}\n"))?;
        }
        return Ok(());
    }
    sweep.open()?;
    if a.emit.is_some() {
        let [array, compare] = sweep.write_slurm_script(&program)?;
        emit(&format!(
            "wrote {} ({} array tasks) and {} (its `rpb compare`); submit both with:\n  {}\n",
            array.display(),
            sweep.plan.runs.len(),
            compare.display(),
            submit_commands(
                &std::path::absolute(&sweep.dir)
                    .map_err(anyhow::Error::from)?
                    .display()
                    .to_string()
            )
        ))?;
        return Ok(());
    }
    let failed = match a.task {
        Some(i) => {
            let what = sweep.run_task(i)?;
            note_line(&format!("[task {i}] {}: {what}", sweep.plan.runs[i].dir));
            Vec::new()
        }
        None => {
            let schedule = sweep.schedule(a.jobs, rayon::current_num_threads());
            note_line(&sweep.describe(schedule));
            sweep.run_all(schedule)
        }
    };
    emit(&sweep.outcome(&failed, a.task)?)
}
