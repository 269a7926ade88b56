//! Checkpoints (`checkpoint.json`, `best.json`): self-describing (format and version, the
//! resolved config, every parameter of the controller, the Adam state, the epoch and the RNG
//! state), checked when loaded, and checked against the experiment they are used with.

use super::write_atomic;
use crate::core::controller::Controller;
use crate::core::optim::Adam;
use crate::core::rng::Rng;
use crate::experiment::config::Experiment;
use crate::experiment::config::experiment::check_name;
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const CHECKPOINT_FORMAT: &str = "rpb-checkpoint";
/// Version 3: the REN's sizes and output convention under the config's names
/// (`dims.ren_in`, `ren_out`, `ren_state`, `ren_nl`; `output`). Version 2 (`dims.input`,
/// `output`, `state`, `nl`; `convention`) and version 1 (a bare contractive REN, before
/// `controller.ren` was tagged with its `"kind"`) are read too. docs/FORMATS.md describes
/// every field.
pub const CHECKPOINT_VERSION: u32 = 3;
/// The oldest version [`Checkpoint::load`] reads.
pub(crate) const OLDEST_CHECKPOINT_VERSION: u32 = 1;

/// A training checkpoint (also the format of `best.json`).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let dir = tempfile::tempdir()?;
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &Overrides { epochs: Some(1), ..Overrides::default() })?;
/// let opts = TrainOptions { out: dir.path().join("run"), resume: false, force: false, quiet: true };
/// let run = train(&exp, &opts)?.out;
/// let ck = Checkpoint::load(&run.join("checkpoint.json"))?;
/// // The controller it holds, and the config it was trained with.
/// assert_eq!(ck.experiment, "quick");
/// assert_eq!(ck.controller.num_params(), Controller::random(
///     &exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(0),
/// ).num_params());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    pub format: String,
    pub version: u32,
    /// Version of rpb that wrote it.
    pub rpb_version: String,
    pub experiment: String,
    /// The resolved config (TOML) the run was trained with.
    pub config: String,
    /// Completed epochs.
    pub epoch: usize,
    pub controller: Controller,
    pub adam: Adam,
    /// The shuffling stream, positioned after `epoch`.
    pub rng: Rng,
    pub best_val_loss: Option<f64>,
    pub best_epoch: Option<usize>,
    /// Training wall time up to `epoch`, in seconds.
    pub wall_seconds: f64,
}

impl Checkpoint {
    /// Writes the checkpoint atomically; a checkpoint holding a non-finite number is refused
    /// (JSON would store it as `null`, which no reader accepts).
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        if let Some(what) = self.non_finite() {
            anyhow::bail!("refusing to write {}: {what} is not finite", path.display());
        }
        let text = serde_json::to_string(self).context("cannot serialise the checkpoint")?;
        write_atomic(path, text.as_bytes())
    }

    /// The first non-finite part, if any.
    fn non_finite(&self) -> Option<&'static str> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.controller.flat_params()) {
            Some("a controller parameter")
        } else if !finite(&self.adam.m) || !finite(&self.adam.v) {
            Some("an Adam moment")
        } else if self.best_val_loss.is_some_and(|v| !v.is_finite()) {
            Some("the best validation loss")
        } else if !self.wall_seconds.is_finite() {
            Some("the wall time")
        } else {
            None
        }
    }

    /// Reads and checks a checkpoint; every failure is an [`Error::Checkpoint`] saying what is
    /// wrong and how to fix it.
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let text = super::read_input(path).map_err(|e| {
            let help = match e {
                super::InputError::Io(_) | super::InputError::NotText => {
                    "pass the checkpoint.json or best.json of a run folder".to_string()
                }
                _ => e.help(),
            };
            Error::checkpoint(path, format!("cannot read: {e}"), help)
        })?;
        let mut value: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
            let what = if e.is_eof() {
                format!("truncated at line {}, column {} ({e})", e.line(), e.column())
            } else {
                format!("not valid JSON at line {}, column {}: {e}", e.line(), e.column())
            };
            Error::checkpoint(path, what, "the file is damaged; use the run's other checkpoint (best.json / checkpoint.json) or retrain")
        })?;
        match value.get("format").and_then(|f| f.as_str()) {
            Some(CHECKPOINT_FORMAT) => {}
            other => {
                return Err(Error::checkpoint(
                    path,
                    format!("is not an rpb checkpoint (format {other:?})"),
                    "pass the checkpoint.json or best.json written by `rpb train`",
                ));
            }
        }
        if value.get("version").and_then(|v| v.as_u64()) == Some(1) {
            upgrade_v1(&mut value);
        }
        if let Some(v) = value.get("version").and_then(|v| v.as_u64()) {
            if !(u64::from(OLDEST_CHECKPOINT_VERSION)..=u64::from(CHECKPOINT_VERSION)).contains(&v)
            {
                return Err(Error::checkpoint(
                    path,
                    format!(
                        "has format version {v}; this rpb reads versions {OLDEST_CHECKPOINT_VERSION} to {CHECKPOINT_VERSION}"
                    ),
                    "use the rpb version that wrote it, or retrain",
                ));
            }
            // Versions 1 and 2 differ from 3 only in names the deserialiser also accepts.
            value["version"] = CHECKPOINT_VERSION.into();
        }
        let ck: Checkpoint = serde_json::from_value(value).map_err(|e| {
            Error::checkpoint(
                path,
                format!("has an unexpected layout: {e}"),
                "the file was not written by this version of rpb",
            )
        })?;
        let n = ck.controller.num_params();
        if ck.adam.m.len() != n || ck.adam.v.len() != n {
            return Err(Error::checkpoint(
                path,
                format!(
                    "Adam state has {} entries for {n} parameters",
                    ck.adam.m.len()
                ),
                "the file is inconsistent; retrain",
            ));
        }
        if let Some(what) = ck.non_finite() {
            return Err(Error::checkpoint(
                path,
                format!("{what} is not finite"),
                "retrain, or use the run's other checkpoint (best.json / checkpoint.json)",
            ));
        }
        if let Err(why) = check_name(&ck.experiment) {
            return Err(Error::checkpoint(
                path,
                format!(
                    "its experiment name {:?} cannot name a file: {why}",
                    ck.experiment
                ),
                "the file is damaged or not rpb's; retrain",
            ));
        }
        Ok(ck)
    }
}

/// Version 1 → 2: the REN of version 1 is always contractive and untagged.
fn upgrade_v1(value: &mut serde_json::Value) {
    if let Some(ren) = value
        .pointer_mut("/controller/ren")
        .and_then(|r| r.as_object_mut())
    {
        ren.entry("kind").or_insert_with(|| "contractive".into());
    }
    value["version"] = 2.into();
}

impl Checkpoint {
    /// Rebuilds the experiment stored in the checkpoint (its embedded resolved config).
    pub fn experiment(&self, path: &Path) -> Result<Experiment> {
        Experiment::from_str(
            &self.config,
            &format!("{} (embedded config)", path.display()),
            &self.experiment,
        )
        .map_err(|e| {
            Error::checkpoint(
                path,
                format!("its embedded config is invalid: {e}"),
                "the file is damaged; retrain",
            )
        })
    }

    /// Checks that the controller fits an experiment (dimensions and architecture).
    pub fn check_fits(&self, exp: &Experiment, path: &Path) -> Result<()> {
        check_fits(&self.controller, exp, path)
    }
}

/// Checks that a controller fits an experiment (dimensions and architecture); `path` names
/// the checkpoint it came from.
pub(crate) fn check_fits(controller: &Controller, exp: &Experiment, path: &Path) -> Result<()> {
    controller
        .check(exp.state_dim(), exp.reference_dim())
        .map_err(|e| {
            Error::checkpoint(
                path,
                format!("does not fit the config: {e}"),
                "evaluate it with the config it was trained with (omit --config)",
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damaged_checkpoints_are_explained() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("c.json");
        std::fs::write(
            &p,
            "{\"format\": \"rpb-checkpoint\", \"version\": 1, \"controller\": {",
        )
        .unwrap();
        let e = Checkpoint::load(&p).unwrap_err().to_string();
        assert!(e.contains("truncated at line 1"), "{e}");
        std::fs::write(&p, "{\"format\": \"rpb-checkpoint\", \"version\": 9}").unwrap();
        assert!(
            Checkpoint::load(&p)
                .unwrap_err()
                .to_string()
                .contains("version 9")
        );
        std::fs::write(&p, "{\"hello\": 1}").unwrap();
        assert!(
            Checkpoint::load(&p)
                .unwrap_err()
                .to_string()
                .contains("not an rpb checkpoint")
        );
        let e = Checkpoint::load(&tmp.path().join("missing.json")).unwrap_err();
        assert_eq!(e.exit_code(), 2);
    }

    #[test]
    fn version_2_checkpoints_are_read_and_rewritten_under_the_config_names() {
        // A committed result of rpb before the names were aligned.
        let old = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/corridor/best.json");
        let text = std::fs::read_to_string(&old).unwrap();
        assert!(text.contains("\"version\":2") && text.contains("\"convention\":"));
        let ck = Checkpoint::load(&old).unwrap();
        assert_eq!(ck.version, CHECKPOINT_VERSION);
        let dims = ck.controller.ren.as_ref().unwrap().dims();
        assert_eq!((dims.input, dims.output, dims.state, dims.nl), (8, 4, 8, 8));
        let tmp = tempfile::tempdir().unwrap();
        let new = tmp.path().join("best.json");
        ck.save(&new).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&new).unwrap()).unwrap();
        let ren = &v["controller"]["ren"];
        assert_eq!(
            ren["dims"],
            serde_json::json!({"ren_in": 8, "ren_out": 4, "ren_state": 8, "ren_nl": 8})
        );
        assert_eq!(ren["output"], "updated_state");
        assert!(ren.get("convention").is_none());
        assert_eq!(Checkpoint::load(&new).unwrap(), ck);
    }
}
