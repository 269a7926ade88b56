//! Training in memory, for library users with their own plant: the executor of `rpb train`
//! ([`super::executor`], the same Adam step) over a training set, with no observers, no
//! validation and no checkpoints (no files). Generic over [`Plant`], so a plant defined outside the crate trains as the
//! built-in ones do.

use super::executor::{Executor, Problem, Start, Termination, Visit};
use super::state::State;
use super::step::{Divergence, Trainer};
use crate::core::controller::Controller;
use crate::core::loss::{LossConfig, LossTerms};
use crate::core::optim::{AdamConfig, LrSchedule};
use crate::core::plant::Plant;
use crate::core::rng::Rng;
use crate::core::rollout::Scenario;

/// Settings of [`fit`].
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let options = FitOptions { epochs: 30, batch_size: 10, seed: 4, ..FitOptions::default() };
/// assert_eq!(options.adam.lr, 2e-3); // the paper's learning rate
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    pub epochs: usize,
    pub batch_size: usize,
    pub adam: AdamConfig,
    /// Seeds the order in which the training set is visited (reshuffled every epoch).
    pub seed: u64,
}

impl Default for FitOptions {
    /// 100 epochs, batches of 5, Adam with learning rate 2·10⁻³ (the paper's), seed 0.
    fn default() -> Self {
        Self {
            epochs: 100,
            batch_size: 5,
            adam: AdamConfig {
                lr: 2e-3,
                ..AdamConfig::default()
            },
            seed: 0,
        }
    }
}

/// Trains `controller` on `train_set` over `horizon` steps, simulated on `plant` with the
/// controller's internal model `model` (the same object for no mismatch): every epoch visits
/// the set in a freshly shuffled order, one Adam step per batch of the mean closed-loop loss.
/// Returns the trained controller and each epoch's mean training loss terms; stops at the
/// first non-finite loss or gradient. The result depends on the seed only, not on the
/// number of threads.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let train_set = scenario_set(&exp.data, exp.seed, SetKind::Train)?;
/// let controller = Controller::random(&exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1));
/// let options = FitOptions { epochs: 2, batch_size: 5, ..FitOptions::default() };
/// let (trained, curve) = fit(&exp.plant, &exp.plant, &exp.loss, controller.clone(), &train_set, 60, &options)
///     .map_err(|d| d.what)?;
/// assert_eq!(curve.len(), 2);
/// assert_ne!(trained.flat_params(), controller.flat_params());
/// # Ok(())
/// # }
/// ```
pub fn fit<P: Plant, M: Plant>(
    plant: &P,
    model: &M,
    loss: &LossConfig,
    controller: Controller,
    train_set: &[Scenario],
    horizon: usize,
    options: &FitOptions,
) -> Result<(Controller, Vec<LossTerms>), Divergence> {
    let mut state = State {
        epoch: 0,
        best_controller: controller.clone(),
        trainer: Trainer::fresh(controller, options.adam),
        rng: Rng::derived(options.seed, "fit/shuffle"),
        best_val: f64::INFINITY,
        best_epoch: 0,
        wall: 0.0,
    };
    let problem = Problem {
        plant,
        model,
        loss,
        train_set,
        validation: None,
        horizon,
        batch_size: options.batch_size,
        epochs: options.epochs,
        log_interval: 1,
        schedule: LrSchedule {
            initial: options.adam.lr,
            final_lr: None,
            epochs: options.epochs,
        },
        visit: Visit::Reshuffled,
        family: None,
    };
    let mut executor = Executor {
        problem: &problem,
        observers: Vec::new(),
        checkpoints: None,
    };
    // With no observers and no checkpoint writer nothing can fail but the training itself.
    let outcome = executor
        .run(&mut state, Start::Fresh)
        .map_err(|e| Divergence {
            what: e.to_string(),
        })?;
    match outcome.termination {
        Termination::EpochsDone => Ok((state.trainer.controller, outcome.train_curve)),
        Termination::Diverged { what, .. } => Err(Divergence { what }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::controller::{ControllerSpec, Variant};
    use crate::core::plant::Pendulums;

    #[test]
    fn fit_is_reproducible_and_lowers_the_loss() {
        let plant = Pendulums::with_default_gains(1).unwrap();
        let loss = LossConfig::quadratic(10.0, 0.01, 0.001);
        let mut rng = Rng::seed_from_u64(3);
        let set: Vec<Scenario> = (0..8)
            .map(|_| Scenario::constant(vec![-0.5 + 0.1 * rng.normal(), 0.0], vec![1.0]))
            .collect();
        let controller = Controller::random(
            &ControllerSpec::paper(Variant::Rpb),
            2,
            1,
            &mut Rng::seed_from_u64(1),
        );
        let options = FitOptions {
            epochs: 6,
            batch_size: 4,
            ..FitOptions::default()
        };
        let run = || {
            fit(
                &plant,
                &plant,
                &loss,
                controller.clone(),
                &set,
                50,
                &options,
            )
            .unwrap()
        };
        let (a, curve) = run();
        let (b, _) = run();
        assert_eq!(a.flat_params(), b.flat_params());
        assert_eq!(curve.len(), 6);
        assert!(
            curve[5].total() < curve[0].total(),
            "{} → {}",
            curve[0].total(),
            curve[5].total()
        );
        assert_ne!(a.flat_params(), controller.flat_params());
    }
}
