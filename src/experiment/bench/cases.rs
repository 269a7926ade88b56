//! The benchmark cases: a paper-sized problem, and closures that run one forward rollout, one
//! rollout with its gradient, or one training step on it (the same [`Trainer`] step that
//! `rpb train` runs); the problem's controller with the other choice of M1's inputs
//! ([`m1_counterpart`]) for the training cases of the reference-aware M1.

use crate::core::controller::{
    CompiledController, Controller, ControllerGrads, ControllerSpec, M1Inputs, Variant,
};
use crate::core::loss::LossConfig;
use crate::core::optim::AdamConfig;
use crate::core::plant::{BuiltinPlant, Robots};
use crate::core::rng::Rng;
use crate::core::rollout::{ClosedLoop, Scenario, Tape};
use crate::experiment::train::step::Trainer;

/// A paper-sized problem for benchmarking: two robots, the corridor loss, an rPB controller
/// with the paper's architecture, random scenarios.
pub struct Problem {
    pub plant: BuiltinPlant,
    pub loss: LossConfig,
    pub controller: Controller,
    pub scenarios: Vec<Scenario>,
    pub horizon: usize,
}

impl Problem {
    pub fn paper(variant: Variant, horizon: usize, n_scenarios: usize, seed: u64) -> Self {
        let plant = BuiltinPlant::Robots(Robots::paper(2));
        let mut rng = Rng::seed_from_u64(seed);
        let controller = Controller::random(&ControllerSpec::paper(variant), 8, 4, &mut rng);
        let scenarios = (0..n_scenarios)
            .map(|_| {
                let mut x0 = vec![-2.0, -2.0, 0.0, 0.0, 2.0, -2.0, 0.0, 0.0];
                for i in [0, 1, 4, 5] {
                    x0[i] += 0.5 * rng.normal();
                }
                let r = vec![
                    rng.uniform_in(-2.0, 2.0),
                    2.0,
                    rng.uniform_in(-2.0, 2.0),
                    2.0,
                ];
                Scenario::constant(x0, r)
            })
            .collect();
        Self {
            plant,
            loss: crate::core::loss::LossConfig {
                q: Some(100.0),
                q_speed: Some(100.0),
                alpha_u: Some(0.1 / 400.0),
                alpha_col: Some(100.0),
                min_dist: 1.0,
                alpha_obst: Some(5000.0),
                planar_agents: true,
                limits: Vec::new(),
                obstacles: [[-2.5, 0.0], [2.5, 0.0], [-1.5, 0.0], [1.5, 0.0]]
                    .iter()
                    .map(|&c| crate::core::loss::Obstacle {
                        center: c,
                        cov: [0.2, 0.2],
                        radius: 0.5,
                    })
                    .collect(),
            },
            controller,
            scenarios,
            horizon,
        }
    }

    /// The same problem (plant, loss, scenarios, horizon) with another controller.
    pub(crate) fn with_controller(&self, controller: Controller) -> Self {
        Self {
            plant: self.plant.clone(),
            loss: self.loss.clone(),
            controller,
            scenarios: self.scenarios.clone(),
            horizon: self.horizon,
        }
    }

    /// The closed loop of this problem under `compiled`, the plant its own model (no
    /// mismatch).
    pub fn closed_loop<'a>(
        &'a self,
        compiled: &'a CompiledController,
    ) -> ClosedLoop<'a, BuiltinPlant, BuiltinPlant> {
        ClosedLoop {
            plant: &self.plant,
            model: &self.plant,
            controller: compiled,
            loss: &self.loss,
        }
    }

    /// This problem with a disturbance of standard deviation `std` on every state component
    /// at every step: M2's input then changes at every step, and M2 is evaluated at every
    /// step (no shared evaluations).
    pub fn with_disturbances(&self, std: f64, seed: u64) -> Self {
        let mut rng = Rng::seed_from_u64(seed);
        let mut scenarios = self.scenarios.clone();
        for sc in &mut scenarios {
            let nx = sc.x0.len();
            sc.disturbances = (1..self.horizon)
                .map(|_| (0..nx).map(|_| std * rng.normal()).collect())
                .collect();
        }
        Self {
            plant: self.plant.clone(),
            loss: self.loss.clone(),
            controller: self.controller.clone(),
            scenarios,
            horizon: self.horizon,
        }
    }
}

/// The controller of `spec` with the other choice of M1's inputs — M1 also receiving the
/// reference's change Δr when `spec`'s M1 receives ŵ alone, ŵ alone when it is reference-aware
/// — drawn from `rng` (give it the seed of the suite's own controller), and a label for the
/// bench's case names; `None` without an M1 (the base controller).
pub(crate) fn m1_counterpart(
    spec: &ControllerSpec,
    state_dim: usize,
    reference_dim: usize,
    rng: &mut Rng,
) -> Option<(String, Controller)> {
    if spec.variant == Variant::Base {
        return None;
    }
    let reference_change = !spec.m1_inputs.reference_change;
    let other = ControllerSpec {
        m1_inputs: M1Inputs { reference_change },
        ..spec.clone()
    };
    let label = if reference_change {
        "reference-aware M1"
    } else {
        "M1 on ŵ alone"
    };
    Some((
        label.to_string(),
        Controller::random(&other, state_dim, reference_dim, rng),
    ))
}

/// One forward rollout (no tape).
pub fn forward_rollout(p: &Problem) -> impl FnMut() + '_ {
    let compiled = p.controller.compile();
    move || {
        let cl = p.closed_loop(&compiled);
        std::hint::black_box(cl.simulate(&p.scenarios[0], p.horizon, None));
    }
}

/// One rollout with its gradient (explicit-form accumulation, no pull-back).
pub fn gradient_rollout(p: &Problem) -> impl FnMut() + '_ {
    let compiled = p.controller.compile();
    let mut tape = Tape::new(&p.plant, &compiled, p.horizon, true, 1);
    let mut grads = ControllerGrads::zeros(&p.controller);
    move || {
        let cl = p.closed_loop(&compiled);
        grads.fill_zero();
        std::hint::black_box(cl.gradient(&p.scenarios[0], p.horizon, &mut tape, &mut grads));
    }
}

/// A lockstep block of 8 rollouts with their gradient (the kernels a training batch runs on),
/// each call on the next 8 scenarios, as an epoch's blocks are.
pub(crate) fn gradient_block8(p: &Problem) -> impl FnMut() + '_ {
    let compiled = p.controller.compile();
    let mut tape = Tape::new(&p.plant, &compiled, p.horizon, true, 8);
    let mut grads = ControllerGrads::zeros(&p.controller);
    let mut call = 0usize;
    move || {
        call += 1;
        let scs: [&Scenario; 8] =
            std::array::from_fn(|q| &p.scenarios[(call * 8 + q) % p.scenarios.len()]);
        let cl = p.closed_loop(&compiled);
        grads.fill_zero();
        std::hint::black_box(cl.gradient_block::<8>(&scs, p.horizon, &mut tape, &mut grads));
    }
}

/// Floating-point operations of one rollout with its gradient, counted in the controller's
/// products only: every REN weight takes one multiply-add per step in the forward pass, one
/// in the vector–Jacobian product and one in the gradient sum Σₜ gₜ aₜᵀ; every MLP weight
/// the same per *evaluation* of M2 (a step whose M2 input repeats the step before's shares
/// its evaluation, [`crate::core::controller::ControllerTape`]), counted on the first
/// scenarios run alone — in a lockstep block a step where only some lanes repeat evaluates
/// M2 for all, so for scenarios whose references switch at different steps the count is
/// low; exact for constant references. The model is the plant, so the input layer's
/// transposed product is not needed. Activations, the plant, the loss and Adam are not
/// counted, so a rate against this figure understates the work done.
pub(crate) fn counted_flops(p: &Problem) -> f64 {
    let c = p.controller.compile();
    let mut ren_macs = 0usize;
    if let Some(ren) = &c.ren {
        let d = ren.dims();
        let (n, m, l, out) = (d.state, d.input, d.nl, d.output);
        let k = n + m + l;
        ren_macs += l * (n + m) + l * (l - 1) / 2 + n * k + out * k;
    }
    let mut flops = (3 * 2 * ren_macs * p.horizon) as f64;
    if let Some(mlp) = &c.mlp {
        let w = mlp.widths();
        let macs: usize = w.windows(2).map(|w| w[0] * w[1]).sum();
        let per_evaluation = 2 * (3 * macs - w[0] * w[1]);
        flops += per_evaluation as f64 * m2_evaluations(p, &c);
    }
    flops
}

/// The mean number of M2 evaluations of a rollout with its gradient over the first (up to 8)
/// scenarios, each run alone.
pub fn m2_evaluations(p: &Problem, compiled: &CompiledController) -> f64 {
    let cl = p.closed_loop(compiled);
    let mut tape = Tape::new(&p.plant, compiled, p.horizon, true, 1);
    let mut grads = ControllerGrads::zeros(&p.controller);
    let first = &p.scenarios[..p.scenarios.len().min(8)];
    let total: usize = first
        .iter()
        .map(|sc| {
            cl.gradient(sc, p.horizon, &mut tape, &mut grads);
            tape.m2_evaluations(p.horizon)
        })
        .sum();
    total as f64 / first.len().max(1) as f64
}

/// A [`Trainer`] on the benchmark problem. A tiny learning rate keeps the problem the same
/// over many calls; a diverged step (it cannot happen on this problem) would only skip the
/// update.
pub(crate) fn trainer(p: &Problem) -> Trainer {
    Trainer::fresh(p.controller.clone(), AdamConfig::default())
}

/// One full training step on `batch` (see [`Trainer::step`]).
pub(crate) fn train_step(trainer: &mut Trainer, p: &Problem, batch: &[Scenario]) {
    let summary = trainer.step(&p.plant, &p.plant, &p.loss, batch, p.horizon, 1e-9);
    std::hint::black_box(summary.ok());
}

/// One full training step on the first `batch` scenarios.
pub fn training_step(p: &Problem, batch: usize) -> impl FnMut() + '_ {
    let mut t = trainer(p);
    let batch = &p.scenarios[..batch.min(p.scenarios.len())];
    move || train_step(&mut t, p, batch)
}
