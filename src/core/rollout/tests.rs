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

/// The paper's two robots and a random rPB controller of the paper's sizes, compiled.
fn paper_robots_and_controller(
    rng: &mut Rng,
) -> (BuiltinPlant, crate::core::controller::CompiledController) {
    let ctrl = Controller::random(&ControllerSpec::paper(Variant::Rpb), 8, 4, rng);
    (BuiltinPlant::Robots(Robots::paper(2)), ctrl.compile())
}

/// What a block's step reads (`Tape::pack_block`): lane q of step t's reference and
/// disturbance is scenario q's, −0 (the sign bit set: adding it changes nothing) where a
/// scenario has no disturbance or a shorter one; a reference every lane holds from the step
/// before is laid out once, and a step without any disturbance has none.
#[test]
fn a_block_lays_out_each_lanes_references_and_disturbances() {
    let mut rng = Rng::seed_from_u64(4);
    let (plant, compiled) = paper_robots_and_controller(&mut rng);
    let mut scs: Vec<Scenario> = (0..4).map(|_| scenario(&mut rng)).collect();
    // Lane 0: a constant reference, no disturbance after x₀; lane 1: its reference switches
    // at t = 1 (two entries); lane 2: a disturbance at t = 2 only, of 3 entries; lane 3: a
    // constant reference and disturbances at t = 1..=7.
    scs[0].reference.truncate(1);
    scs[0].disturbances.clear();
    scs[2].reference.truncate(1);
    scs[2].disturbances = vec![Vec::new(), vec![0.5, -0.25, 0.125]];
    scs[3].reference.truncate(1);
    let horizon = 12;
    let mut tape = Tape::new(&plant, &compiled, horizon, true, 4);
    let refs: [&Scenario; 4] = std::array::from_fn(|q| &scs[q]);
    tape.pack_block::<4>(&refs, horizon);
    let (nx, nr) = (8, 4);
    // References: laid out at t = 0 and at lane 1's switch, held after.
    assert_eq!(tape.reference_at, [0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]);
    assert_eq!(tape.references.len(), 2 * nr * 4);
    for t in 0..horizon {
        let slot = &lanes::<4>(&tape.references)[tape.reference_at[t] * nr..][..nr];
        for (q, sc) in scs.iter().enumerate() {
            for i in 0..nr {
                assert_eq!(
                    slot[i][q].to_bits(),
                    sc.reference_at(t)[i].to_bits(),
                    "t {t}"
                );
            }
        }
    }
    // Disturbances: x₀ at t = 0, lane 3's at t = 1..=7 (lane 2's at t = 2 too), none after.
    let want: Vec<bool> = (0..horizon).map(|t| t <= 7).collect();
    let got: Vec<bool> = tape.disturbance_at.iter().map(Option::is_some).collect();
    assert_eq!(got, want);
    for t in 0..horizon {
        let Some(k) = tape.disturbance_at[t] else {
            continue;
        };
        let slot = &lanes::<4>(&tape.disturbances)[k * nx..][..nx];
        for (q, sc) in scs.iter().enumerate() {
            let w = sc.disturbance_at(t).unwrap_or(&[]);
            for i in 0..nx {
                let want = w.get(i).copied().unwrap_or(-0.0);
                assert_eq!(slot[i][q].to_bits(), want.to_bits(), "t {t}, lane {q}, {i}");
            }
        }
    }
    // Laid out again for another block, the tape keeps nothing of the first.
    let others: Vec<Scenario> = (0..4)
        .map(|_| Scenario::constant(vec![1.0; 8], vec![2.0; 4]))
        .collect();
    let refs: [&Scenario; 4] = std::array::from_fn(|q| &others[q]);
    tape.pack_block::<4>(&refs, horizon);
    assert_eq!(tape.reference_at, [0; 12]);
    let got: Vec<bool> = tape.disturbance_at.iter().map(Option::is_some).collect();
    assert_eq!(got, (0..horizon).map(|t| t == 0).collect::<Vec<_>>());
    assert_eq!(tape.disturbances.len(), nx * 4);
}

/// A tape's footprint (`Tape::step_bytes`) grows with its slots and lanes, holds no
/// cotangents for a simulation, and at the paper's sizes is 214 values per step and lane:
/// the plant's x 8, v 4, δ 4, r 4 and two records of 4, the loss gradient's 8 + 4; the REN's
/// records 24 + 8 + 4 and cotangents 4 + 8 + 8; M2's activations 12 + 15 + 20 + 14 + 4 and
/// pre-activation cotangents 15 + 20 + 14 + 4.
#[test]
fn a_tapes_footprint_grows_with_its_steps_and_lanes() {
    let (plant, compiled) = paper_robots_and_controller(&mut Rng::seed_from_u64(5));
    let bytes =
        |slots, backward, lanes| Tape::new(&plant, &compiled, slots, backward, lanes).step_bytes();
    assert_eq!(bytes(100, true, 8), 214 * 8 * 100 * 8);
    assert_eq!(bytes(50, true, 8) * 2, bytes(100, true, 8));
    assert_eq!(bytes(100, true, 4) * 2, bytes(100, true, 8));
    assert!(bytes(100, false, 8) < bytes(100, true, 8));
}
