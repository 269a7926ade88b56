//! `rpb certify RUN`: the [`Request`] and the trained controller → [`certify_run`] →
//! certificate.json and its summary.

use super::{CertifyArgs, emit, load_trained};
use crate::experiment::error::Result;
use crate::experiment::io::layout;
use crate::experiment::io::output_file::prepare_file_output;
use crate::experiment::io::provenance::Provenance;
use crate::experiment::io::resolve::resolve_run;
use crate::experiment::io::staging::hold_run;
use crate::experiment::io::write_own_file;
use crate::report::certify::{Request, certify_run, is_certificate, test_references};

pub(super) fn run(a: CertifyArgs) -> Result<()> {
    let request = Request {
        mismatch_gain: a.mismatch_gain,
        mismatch: a.mismatch.clone(),
        plant_gain: a.plant_gain,
        horizon: a.horizon,
        plant_horizon: a.plant_horizon,
        restarts: a.restarts,
    };
    request.check()?;
    let found = resolve_run(&a.checkpoint.to_string_lossy())?;
    let _run = match &a.out {
        None => hold_run(&found.derived)?,
        Some(_) => None,
    };
    let ckpt_path = found.checkpoint.clone();
    let (checkpoint, exp) = load_trained(&ckpt_path)?;
    let references = test_references(&exp)?;
    // Where the certificate goes is checked before the searches run.
    let path = a
        .out
        .unwrap_or_else(|| found.derived.join(layout::certificate::FILE));
    prepare_file_output(&path, "a certificate", is_certificate)?;
    let provenance = Provenance::now("certificate")
        .input("run", &found.folder, &ckpt_path, None)?
        .config(&exp, None)
        .mismatch(a.mismatch.as_deref());
    let mut cert = certify_run(&request, &exp, &checkpoint.controller, &references)?;
    cert.provenance = Some(provenance);
    let text = serde_json::to_string_pretty(&cert).map_err(anyhow::Error::from)?;
    write_own_file(&path, text.as_bytes(), "a certificate", is_certificate)?;
    emit(&format!(
        "{} ({} of {}, epoch {}):\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        exp.name,
        checkpoint.epoch
    ))?;
    emit(&cert.summary())?;
    emit(&format!("wrote {}\n", path.display()))?;
    Ok(())
}
