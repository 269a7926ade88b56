//! Unit tests of the closed-loop rollout: what ŵ is built from under model mismatch, and
//! that the simulation and the gradient pass report the same loss.

use super::*;
use crate::core::controller::{Controller, ControllerSpec, Variant};
use crate::core::loss::Obstacle;
use crate::core::plant::{BuiltinPlant, Robots};
use crate::core::rng::Rng;

fn loss() -> LossConfig {
    LossConfig {
        q: Some(100.0),
        q_speed: Some(100.0),
        alpha_u: Some(2.5e-4),
        alpha_col: Some(100.0),
        min_dist: 1.0,
        alpha_obst: Some(5000.0),
        planar_agents: true,
        limits: Vec::new(),
        obstacles: vec![Obstacle {
            center: [0.5, 0.0],
            cov: [0.2, 0.2],
            radius: 0.5,
        }],
    }
}

fn scenario(rng: &mut Rng) -> Scenario {
    let mut v = |n: usize, s: f64| (0..n).map(|_| s * rng.normal()).collect::<Vec<f64>>();
    Scenario {
        x0: v(8, 1.5),
        reference: vec![v(4, 2.0), v(4, 2.0)],
        disturbances: (0..7).map(|_| v(8, 0.3)).collect(),
    }
}

/// ŵₜ − wₜ = f_true(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ) − f_model(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ): the plant is the
/// true one, the reconstruction uses the nominal model (zeros before t = 0, w₀ = x₀).
#[test]
fn the_reconstructed_disturbance_uses_the_nominal_model() {
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let truth = nominal
        .with_parameters(&[("mass", 1.3), ("b2", 0.2), ("k", 0.9)])
        .unwrap();
    let mut rng = Rng::seed_from_u64(3);
    let ctrl = Controller::random(&ControllerSpec::paper(Variant::Rpb), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let loss = loss();
    let cl = ClosedLoop {
        plant: &truth,
        model: &nominal,
        controller: &compiled,
        loss: &loss,
    };
    let sc = scenario(&mut rng);
    let mut tr = Trajectory::default();
    cl.simulate(&sc, 12, Some(&mut tr));
    let (nx, nv, nr) = (8, 4, 4);
    let mut worst = 0.0f64;
    let mut largest_gap = 0.0f64;
    for t in 0..12 {
        let (xp, vp, dp) = if t == 0 {
            (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr])
        } else {
            (
                tr.x_at(t - 1).to_vec(),
                tr.v[(t - 1) * nv..t * nv].to_vec(),
                tr.delta_at(t - 1).to_vec(),
            )
        };
        let r = sc.reference_at(t);
        let (mut xt, mut vt) = (vec![0.0; nx], vec![0.0; nv]);
        let (mut xm, mut vm) = (vec![0.0; nx], vec![0.0; nv]);
        truth.step(&xp, &vp, &dp, r, &mut xt, &mut vt);
        nominal.step(&xp, &vp, &dp, r, &mut xm, &mut vm);
        let w = sc.disturbance_at(t).map_or(vec![0.0; nx], <[f64]>::to_vec);
        for i in 0..nx {
            let want = xt[i] - xm[i];
            let got = tr.w_hat_at(t)[i] - w[i];
            worst = worst.max((got - want).abs() / (1.0 + want.abs()));
            largest_gap = largest_gap.max(want.abs());
            assert!((tr.x_at(t)[i] - (xt[i] + w[i])).abs() <= 1e-12 * (1.0 + xt[i].abs()));
        }
    }
    assert!(worst <= 1e-12, "ŵ − w against f_true − f_model: {worst:e}");
    // The mismatch is visible: the test would not pass with ŵ = w.
    assert!(largest_gap > 1e-3, "{largest_gap}");
}

/// The loss of `simulate`, of `gradient` and of `batch_loss` are the same number, the mean of
/// the per-step terms it records.
#[test]
fn simulation_and_gradient_report_the_same_loss() {
    let plant = Robots::paper(2);
    let mut rng = Rng::seed_from_u64(5);
    let ctrl = Controller::random(&ControllerSpec::paper(Variant::Rpb), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let loss = loss();
    let cl = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let scs: Vec<Scenario> = (0..3).map(|_| scenario(&mut rng)).collect();
    let horizon = 25;
    let mut sum = 0.0;
    for sc in &scs {
        let mut tr = Trajectory::default();
        let s = cl.simulate(sc, horizon, Some(&mut tr));
        let mean = tr.step_terms.iter().map(LossTerms::total).sum::<f64>() / horizon as f64;
        assert!(
            (s.terms.total() - mean).abs() <= 1e-12 * mean,
            "{s:?} vs {mean}"
        );
        let mut tape = Tape::new(&plant, &compiled, horizon, true, 1);
        let mut g = ControllerGrads::zeros(&ctrl);
        let sg = cl.gradient(sc, horizon, &mut tape, &mut g);
        assert_eq!(sg.terms.total().to_bits(), s.terms.total().to_bits());
        assert_eq!(sg.collisions, s.collisions);
        sum += s.terms.total();
    }
    let batch = cl.batch_loss(&scs, horizon).terms.total();
    assert!((batch - sum / 3.0).abs() <= 1e-12 * batch);
    let bg = cl
        .batch_gradient(&ctrl, &scs, horizon)
        .summary
        .terms
        .total();
    assert!((bg - batch).abs() <= 1e-12 * batch);
}
