//! `rpb import FILE --config CONFIG`: the state_dict → a controller of the config's
//! architecture ([`controller_from_tensors`]) → a run of 0 epochs from it ([`train_from`]) →
//! one line. The run goes to `runs/<experiment.name>_imported/` unless `--out` says.

use super::{ImportArgs, emit, parse_sets};
use crate::core::controller::Controller;
use crate::core::rng::Rng;
use crate::experiment::config::Overrides;
use crate::experiment::error::Result;
use crate::experiment::io::{layout, read_config};
use crate::experiment::train::{TrainOptions, train_from};
use crate::report::export::{controller_from_tensors, read_state_dict};

pub(super) fn run(a: ImportArgs) -> Result<()> {
    let sets = parse_sets(&a.sets, "data.n_validation=100")?;
    // No training: the run holds the imported controller at epoch 0.
    let overrides = Overrides {
        epochs: Some(0),
        seed: None,
        sets,
    };
    let exp = read_config(&a.config, &overrides)?;
    // The architecture (shapes, settings) of the config's controller; its values are replaced.
    let template = Controller::random(
        &exp.controller,
        exp.state_dim(),
        exp.reference_dim(),
        &mut Rng::seed_from_u64(0),
    );
    let tensors = read_state_dict(&a.file)?;
    let controller = controller_from_tensors(&template, &exp.plant, &tensors, &a.file)?;
    let options = TrainOptions {
        out: a
            .out
            .unwrap_or_else(|| layout::runs_root().join(format!("{}_imported", exp.name))),
        resume: false,
        force: a.force,
        quiet: true,
    };
    let report = train_from(&exp, &controller, &a.file, &options)?;
    emit(&format!(
        "{}: imported {} ({} parameters), validation loss {:.6e}\n",
        report.out.display(),
        a.file.display(),
        controller.num_params(),
        report.best_val_loss
    ))?;
    Ok(())
}
