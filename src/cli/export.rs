//! `rpb export RUN`: the trained controller → an [`Export`] (safetensors or JSON) → the file
//! and whether the paper code can load it.

use super::{ExportArgs, emit, load_trained};
use crate::experiment::error::{Error, Result};
use crate::experiment::io::is_export;
use crate::experiment::io::layout;
use crate::experiment::io::output_file::prepare_file_output;
use crate::experiment::io::provenance::Provenance;
use crate::experiment::io::resolve::resolve_run;
use crate::experiment::io::staging::hold_run;
use crate::report::export::Export;

pub(super) fn run(a: ExportArgs) -> Result<()> {
    let found = resolve_run(&a.run)?;
    let _run = match &a.out {
        None => hold_run(&found.derived)?,
        Some(_) => None,
    };
    let ckpt_path = found.checkpoint.clone();
    let (checkpoint, exp) = load_trained(&ckpt_path)?;
    let json = match (a.format.as_deref(), &a.out) {
        (Some(f), _) => f == "json",
        (None, Some(out)) => out.extension().is_some_and(|e| e == "json"),
        (None, None) => false,
    };
    let path = a.out.clone().unwrap_or_else(|| {
        found.derived.join(if json {
            layout::export::JSON
        } else {
            layout::export::SAFETENSORS
        })
    });
    prepare_file_output(&path, "an export", is_export)?;
    let export = Export::new(&checkpoint.controller, &exp.plant)?
        .with_meta("experiment", checkpoint.experiment.clone())
        .with_meta("epoch", checkpoint.epoch.to_string())
        .with_meta(
            "checkpoint",
            ckpt_path
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
        )
        .with_meta(
            "provenance",
            Provenance::now("export")
                .input("run", &found.folder, &ckpt_path, None)?
                .config(&exp, None)
                .to_json(),
        );
    if json {
        export.write_json(&path)
    } else {
        export.write_safetensors(&path)
    }
    .map_err(Error::from)?;
    let m = &export.metadata;
    emit(&format!(
        "{} ({} of {}, epoch {}): {} tensors, float64, {} names\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        exp.name,
        checkpoint.epoch,
        export.tensors.len(),
        m["naming"]
    ))?;
    if m["paper_compatible"] == "true" {
        emit(
            "loads with strict=True into the paper code's PerfBoostController (drop the plant.* keys)\n",
        )?;
    } else {
        emit(&format!(
            "not loadable into the paper code's PerfBoostController: {}\n",
            m["paper_incompatible"]
        ))?;
    }
    emit(&format!(
        "wrote {}; replay it with: python3 scripts/rpb_torch.py {}\n",
        path.display(),
        path.display()
    ))?;
    Ok(())
}
