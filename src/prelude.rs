//! What a library user needs, in one `use rpb::prelude::*;`: plants and the [`Plant`] trait,
//! the rPB/bPB [`Controller`], the closed loop and its loss, the trainers ([`fit`] for any
//! plant, [`train`] for a config into a run folder), evaluation, checkpoints, configs and
//! scenario sets, and (with the `certify` feature) certificates. Every item is re-exported
//! from the one module that defines it and documented there, each with an example.
//!
//! The modules below stay reachable for what the prelude leaves out (the lockstep kernels,
//! the REN and MLP, the plants' internals, the CSV schema), but the prelude is the part whose
//! names are kept stable.
//!
//! # Example: a config, trained on its own training set, evaluated on its test set
//!
//! ```
//! use rpb::prelude::*;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // The smoke experiment (two robots in a corridor), with 2 epochs instead of 20.
//! let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
//! let overrides = Overrides { epochs: Some(2), ..Overrides::default() };
//! let exp = Experiment::from_str_with(text, "quick.toml", "quick", &overrides)?;
//!
//! let train_set = scenario_set(&exp.data, exp.seed, SetKind::Train)?;
//! let test_set = scenario_set(&exp.data, exp.seed, SetKind::Test)?;
//! let controller = Controller::random(
//!     &exp.controller,
//!     exp.state_dim(),
//!     exp.reference_dim(),
//!     &mut Rng::derived(exp.seed, "example/init"),
//! );
//! let options = FitOptions { epochs: exp.training.epochs, ..FitOptions::default() };
//! let (trained, curve) = fit(
//!     &exp.plant, &exp.plant, &exp.loss, controller, &train_set, exp.data.horizon, &options,
//! )
//! .map_err(|d| d.what)?;
//! assert_eq!(curve.len(), 2);
//!
//! let settings = EvalSettings {
//!     target_tolerance: exp.data.target_tolerance,
//!     time_step: exp.plant.time_step(),
//! };
//! let horizon = exp.data.horizon;
//! let (metrics, _) = evaluate_plant(
//!     &exp.plant, &exp.plant, &trained, &exp.loss, &test_set, horizon, horizon, 0, &settings,
//! );
//! assert_eq!(metrics.scenarios, test_set.len());
//! assert!(metrics.mean_loss.is_some_and(f64::is_finite));
//! # Ok(())
//! # }
//! ```

pub use crate::core::controller::{Controller, ControllerSpec, Variant};
pub use crate::core::lanes::Kernels;
pub use crate::core::loss::{LossConfig, LossTerms, StateLimit};
pub use crate::core::optim::{Adam, AdamConfig};
pub use crate::core::plant::check::{VjpCheck, check_vjp};
pub use crate::core::plant::{BuiltinPlant, Plant};
pub use crate::core::rng::Rng;
pub use crate::core::rollout::{ClosedLoop, Scenario};
pub use crate::experiment::config::{Experiment, Overrides};
pub use crate::experiment::eval::{EvalSettings, Metrics, evaluate_plant};
pub use crate::experiment::io::{Checkpoint, read_config};
pub use crate::experiment::scenario::{SetKind, scenario_set};
pub use crate::experiment::train::{
    FitOptions, TrainOptions, TrainReport, fit, train, train_plant,
};
#[cfg(feature = "certify")]
pub use crate::report::certify::{Certificate, Request, certify_run, test_references};
