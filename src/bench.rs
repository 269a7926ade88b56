//! Timing of the numerical core: warm-up, then the median of repeated measurements.
//!
//! Used by `cargo bench` (benches/core.rs) and by `rpb bench`. Each case is timed on the
//! paper's sizes unless the caller passes others; the machine is shared and noisy, so only
//! medians (and the spread as min/max) are reported, never single runs.

use crate::controller::{Controller, ControllerSpec, Variant};
use crate::loss::LossConfig;
use crate::optim::{Adam, AdamConfig};
use crate::plant::Robots;
use crate::rng::Rng;
use crate::rollout::{ClosedLoop, Scenario, Workspace};
use std::time::{Duration, Instant};

pub type Seconds = f64;

/// Median, minimum and maximum over the repeats, in seconds per call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    pub median: Seconds,
    pub min: Seconds,
    pub max: Seconds,
    pub repeats: usize,
}

/// Times `f`: warm-up for about `warmup`, then `repeats` samples, each of as many calls as
/// fit in about `sample` (at least one). Returns seconds per call.
pub fn measure(mut f: impl FnMut(), warmup: Duration, sample: Duration, repeats: usize) -> Timing {
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed() < warmup || calls == 0 {
        f();
        calls += 1;
    }
    let per_call = start.elapsed().as_secs_f64() / calls as f64;
    let batch = ((sample.as_secs_f64() / per_call).ceil() as u64).max(1);
    let mut samples: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed().as_secs_f64() / batch as f64
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    Timing {
        median: samples[samples.len() / 2],
        min: samples[0],
        max: samples[samples.len() - 1],
        repeats: samples.len(),
    }
}

/// A paper-sized problem for benchmarking: two robots, the corridor loss, an rPB controller
/// with the paper's architecture, random scenarios.
pub struct Problem {
    pub plant: Robots,
    pub loss: LossConfig,
    pub controller: Controller,
    pub scenarios: Vec<Scenario>,
    pub horizon: usize,
}

impl Problem {
    pub fn paper(variant: Variant, horizon: usize, n_scenarios: usize, seed: u64) -> Self {
        let plant = Robots::paper(2);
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
            loss: crate::loss::LossConfig {
                q: Some(100.0),
                q_speed: Some(100.0),
                alpha_u: Some(0.1 / 400.0),
                alpha_col: Some(100.0),
                min_dist: 1.0,
                alpha_obst: Some(5000.0),
                obstacles: [[-2.5, 0.0], [2.5, 0.0], [-1.5, 0.0], [1.5, 0.0]]
                    .iter()
                    .map(|&c| crate::loss::Obstacle {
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
}

/// One forward rollout (no tape).
pub fn forward_rollout(p: &Problem) -> impl FnMut() + '_ {
    let compiled = p.controller.compile();
    move || {
        let cl = ClosedLoop {
            plant: &p.plant,
            model: &p.plant,
            controller: &compiled,
            loss: &p.loss,
        };
        std::hint::black_box(cl.simulate(&p.scenarios[0], p.horizon, None));
    }
}

/// One rollout with its gradient (explicit-form accumulation, no pull-back).
pub fn gradient_rollout(p: &Problem) -> impl FnMut() + '_ {
    let compiled = p.controller.compile();
    let mut ws = Workspace::new(&p.plant, &compiled, p.horizon);
    let mut grads = crate::controller::ControllerGrads::zeros(&p.controller);
    move || {
        let cl = ClosedLoop {
            plant: &p.plant,
            model: &p.plant,
            controller: &compiled,
            loss: &p.loss,
        };
        grads.fill_zero();
        std::hint::black_box(cl.gradient(&p.scenarios[0], p.horizon, &mut ws, &mut grads));
    }
}

/// A controller with its Adam state, stepped on the benchmark problem.
pub struct BenchTrainer {
    ctrl: crate::controller::Controller,
    params: Vec<f64>,
    adam: Adam,
}

impl BenchTrainer {
    pub fn new(p: &Problem) -> Self {
        let ctrl = p.controller.clone();
        let params = ctrl.flat_params();
        let adam = Adam::new(AdamConfig::default(), params.len());
        Self { ctrl, params, adam }
    }

    /// One full training step on `batch`: compile the controller (explicit REN), batch
    /// gradient with pull-back, Adam update.
    pub fn step(&mut self, p: &Problem, batch: &[crate::rollout::Scenario]) {
        let compiled = self.ctrl.compile();
        let cl = ClosedLoop {
            plant: &p.plant,
            model: &p.plant,
            controller: &compiled,
            loss: &p.loss,
        };
        let bg = cl.batch_gradient(&self.ctrl, batch, p.horizon);
        // A tiny learning rate keeps the benchmark problem the same over many calls.
        self.adam.update(&mut self.params, &bg.grad, 1e-9);
        self.ctrl.set_flat_params(&self.params);
        std::hint::black_box(bg.summary);
    }
}

/// One full training step on the first `batch` scenarios (see [`BenchTrainer::step`]).
pub fn training_step(p: &Problem, batch: usize) -> impl FnMut() + '_ {
    let mut trainer = BenchTrainer::new(p);
    let batch = &p.scenarios[..batch.min(p.scenarios.len())];
    move || trainer.step(p, batch)
}
