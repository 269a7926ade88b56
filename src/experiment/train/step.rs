//! One training step, the unit the training loop and `rpb bench` both run: compile the
//! controller (the REN's explicit model, once per update), the batch's mean loss and its
//! exact gradient by BPTT (parallel over rollouts, summed in scenario order), one Adam
//! update. A non-finite loss or gradient stops the step before the parameters change.

use crate::core::controller::Controller;
use crate::core::loss::LossConfig;
use crate::core::optim::{Adam, AdamConfig};
use crate::core::plant::Plant;
use crate::core::rollout::{ClosedLoop, RolloutSummary, Scenario};

/// A controller with its optimiser state.
pub(crate) struct Trainer {
    pub controller: Controller,
    pub adam: Adam,
    /// The controller's parameters as one vector (what Adam updates).
    params: Vec<f64>,
}

/// Why a step did not update the parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    pub what: String,
}

impl Trainer {
    /// A trainer that continues from `adam` (a fresh run: [`Trainer::fresh`]).
    pub fn new(controller: Controller, adam: Adam) -> Self {
        let params = controller.flat_params();
        Self {
            controller,
            adam,
            params,
        }
    }

    /// A trainer with a fresh Adam state.
    pub fn fresh(controller: Controller, config: AdamConfig) -> Self {
        let n = controller.num_params();
        Self::new(controller, Adam::new(config, n))
    }

    /// One Adam step at learning rate `lr` on the mean loss of `batch`, simulated on `plant`
    /// with the controller's internal model `model`. Returns the batch's mean loss terms and
    /// summed collisions (before the update).
    pub fn step<P: Plant, M: Plant>(
        &mut self,
        plant: &P,
        model: &M,
        loss: &LossConfig,
        batch: &[Scenario],
        horizon: usize,
        lr: f64,
    ) -> Result<RolloutSummary, Divergence> {
        let compiled = self.controller.compile();
        let closed_loop = ClosedLoop {
            plant,
            model,
            controller: &compiled,
            loss,
        };
        let bg = closed_loop.batch_gradient(&self.controller, batch, horizon);
        if !bg.summary.terms.is_finite() {
            return Err(Divergence {
                what: format!("the batch loss is {}", bg.summary.terms.total()),
            });
        }
        if let Some(i) = bg.grad.iter().position(|g| !g.is_finite()) {
            return Err(Divergence {
                what: format!(
                    "the gradient of {} is {}",
                    self.parameter_name(i),
                    bg.grad[i]
                ),
            });
        }
        // A finite gradient can still give a non-finite update (a huge learning rate): then
        // nothing changes, so that the state (and any checkpoint of it) stays finite.
        let before = (self.params.clone(), self.adam.clone());
        self.adam.update(&mut self.params, &bg.grad, lr);
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(&self.params) && finite(&self.adam.m) && finite(&self.adam.v)) {
            let i = self.params.iter().position(|x| !x.is_finite()).unwrap_or(0);
            (self.params, self.adam) = before;
            return Err(Divergence {
                what: format!(
                    "the Adam update of {} (learning rate {lr:e}) is not finite",
                    self.parameter_name(i)
                ),
            });
        }
        self.controller.set_flat_params(&self.params);
        Ok(bg.summary)
    }

    /// The name of the tensor that holds flat parameter `i`.
    fn parameter_name(&self, i: usize) -> String {
        let mut k = i;
        self.controller
            .param_blocks()
            .into_iter()
            .find_map(|(name, len)| {
                if k < len {
                    Some(name)
                } else {
                    k -= len;
                    None
                }
            })
            .unwrap_or_default()
    }
}
