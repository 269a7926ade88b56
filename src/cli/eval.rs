//! `rpb eval RUN`: the checkpoint and the test scenarios → [`evaluate`] → the evaluation
//! folder and a summary; exit 1 if a rollout diverged.

use super::{EvalArgs, emit, non_finite_is_failure};
use crate::experiment::config::Overrides;
use crate::experiment::error::Result;
use crate::experiment::eval::{TestSetup, evaluate, summary};
use crate::experiment::io::OutputKind;
use crate::experiment::io::layout;
use crate::experiment::io::provenance::Provenance;
use crate::experiment::io::resolve::{resolve_checkpoint, resolve_run};
use crate::experiment::io::schema::{write_metrics, write_rollouts, write_scenarios};
use crate::experiment::io::staging::hold_run;
use crate::experiment::io::{Checkpoint, OutputDir, read_config};
use crate::experiment::scenario::SetKind;

pub(super) fn run(a: EvalArgs) -> Result<()> {
    let found = match (&a.run, &a.checkpoint) {
        (Some(run), _) => resolve_run(run)?,
        (None, Some(path)) => resolve_checkpoint(path)?,
        (None, None) => unreachable!("clap requires RUN or --checkpoint"),
    };
    // Writing into the run folder: no other rpb may replace the run meanwhile.
    let _run = match &a.out {
        None => hold_run(&found.derived)?,
        Some(_) => None,
    };
    let ckpt_path = found.checkpoint.clone();
    let checkpoint = Checkpoint::load(&ckpt_path)?;
    let exp = match &a.config {
        Some(c) => read_config(c, &Overrides::default())?,
        None => checkpoint.experiment(&ckpt_path)?,
    };
    checkpoint.check_fits(&exp, &ckpt_path)?;
    let TestSetup {
        exp,
        set,
        eval_horizon,
        plant,
        mismatch,
    } = a.test.setup(exp)?;
    let dir = OutputDir::create(
        &a.out
            .clone()
            .unwrap_or_else(|| found.derived.join(layout::run::EVAL_DIR)),
        a.force,
        OutputKind::Evaluation,
    )?;
    let (m, trs) = evaluate(
        &exp,
        &plant,
        &checkpoint.controller,
        &set,
        exp.data.horizon,
        eval_horizon,
        a.test.trajectories,
    );
    Provenance::now("evaluation")
        .input("run", &found.folder, &ckpt_path, None)?
        .config(&exp, a.config.as_deref())
        .scenarios(
            SetKind::Test.label(),
            exp.data.test_seed,
            set.len(),
            exp.data.horizon,
            Some(eval_horizon),
        )
        .mismatch(mismatch.as_deref())
        .write_into(dir.path())?;
    write_metrics(dir.path(), &m)?;
    write_scenarios(&dir.file(layout::evaluation::SCENARIOS), &set)?;
    let precision = usize::from(a.test.precision);
    write_rollouts(
        dir.path(),
        "",
        &plant,
        &exp.signals,
        &exp.loss,
        &trs,
        precision,
    )?;
    let path = dir.commit()?;
    emit(&format!(
        "{} ({} controller, epoch {}) on {} test scenarios of {}:\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        checkpoint.epoch,
        m.scenarios,
        exp.name
    ))?;
    emit(&summary(&m))?;
    emit(&format!("wrote {}\n", path.display()))?;
    non_finite_is_failure(&[("", &m)])
}
