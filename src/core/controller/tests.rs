//! Unit tests of the controller M: its flat parameter vector, which inputs δ depends on for
//! each variant (base: none; bPB: ŵ only, or ŵ and Δr with a reference-aware M1; rPB: ŵ and
//! r), the checkpoint form of M1's inputs, and the shared M2 evaluations.

use super::*;
use crate::core::loss::LossConfig;
use crate::core::plant::Robots;
use crate::core::rollout::{ClosedLoop, Scenario, Trajectory};

fn specs() -> Vec<ControllerSpec> {
    let mut v = Vec::new();
    for variant in [Variant::Rpb, Variant::Bpb] {
        v.push(ControllerSpec::paper(variant));
        v.push(ControllerSpec {
            m1: M1Kind::Lipschitz,
            gamma: 0.5,
            m1_bound: Some(1.0),
            output_convention: crate::core::ren::OutputConvention::CurrentState,
            ..ControllerSpec::paper(variant)
        });
        v.push(ControllerSpec {
            m1_inputs: M1Inputs::WITH_REFERENCE_CHANGE,
            ..ControllerSpec::paper(variant)
        });
    }
    v
}

#[test]
fn the_flat_parameter_vector_round_trips_and_is_named_block_by_block() {
    for (i, spec) in specs().iter().enumerate() {
        let c = Controller::random(spec, 8, 4, &mut Rng::seed_from_u64(i as u64));
        let flat = c.flat_params();
        assert_eq!(flat.len(), c.num_params());
        let blocks: usize = c.param_blocks().iter().map(|b| b.1).sum();
        assert_eq!(blocks, c.num_params());
        assert_eq!(c.with_flat_params(&flat), c);
        // Every entry lands in its own place.
        let moved: Vec<f64> = flat.iter().enumerate().map(|(j, x)| x + j as f64).collect();
        let d = c.with_flat_params(&moved);
        assert_eq!(d.flat_params(), moved);
        assert_ne!(d, c);
    }
    assert_eq!(Controller::base().num_params(), 0);
}

/// δ over a rollout with the reference `r` (no disturbance after x₀, model = plant, so that
/// ŵ does not depend on r).
fn deltas(c: &Controller, r: [f64; 4]) -> Vec<f64> {
    let plant = Robots::paper(2);
    let loss = LossConfig::quadratic(1.0, 0.0, 0.0);
    let compiled = c.compile();
    let cl = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let sc = Scenario::constant(vec![1.0, -0.5, 0.3, 0.2, -1.0, 0.4, -0.2, 0.1], r.to_vec());
    let mut tr = Trajectory::default();
    cl.simulate(&sc, 15, Some(&mut tr));
    tr.delta
}

#[test]
fn delta_depends_on_the_reference_only_for_rpb() {
    let (r1, r2) = ([1.0, 2.0, -1.0, 2.0], [0.0, 3.0, 2.0, -1.0]);
    for (i, spec) in specs().iter().enumerate() {
        let c = Controller::random(spec, 8, 4, &mut Rng::seed_from_u64(10 + i as u64));
        let (a, b) = (deltas(&c, r1), deltas(&c, r2));
        let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 1e-6, "{:?}: δ ≡ 0", spec.variant);
        // ŵ₀ = (f(0, r) + x₀) − f(0, r) is x₀ only up to rounding.
        let gap = a
            .iter()
            .zip(&b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        match (spec.variant, spec.m1_inputs.reference_change) {
            (Variant::Bpb, false) => {
                assert!(gap <= 1e-12 * scale, "bPB's δ changed with r: {gap:e}")
            }
            (Variant::Bpb, true) => assert!(gap > 1e-3 * scale, "M1 ignores Δr: {gap:e}"),
            _ => assert!(gap > 1e-3 * scale, "rPB's δ ignores r: {gap:e}"),
        }
    }
    let base = deltas(&Controller::base(), r1);
    assert!(base.iter().all(|&x| x == 0.0));
}

/// The M2 input (ŵₜ, rₜ) of lane q at step t, lanes whose inputs repeat in different runs:
/// every lane has ŵ = 0 after t = 0 and a constant r, except lane 1's r switches at t = 5,
/// lane 2 has a disturbance at t = 9, lane 3 at t = 3 (lanes from 4 on are like lane 0 with
/// another r). With 4 lanes, all repeat at t = 2, 6, 7, 8, 11, 12, 13; some but not all at
/// t = 3, 4, 5, 9, 10 (lane 3's ŵ returns to 0 at t = 4, lane 2's at t = 10); none at t = 0
/// and 1 (ŵ₀ = x₀, then ŵ₁ = 0).
fn m2_inputs(t: usize, q: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
    let mut w = vec![0.0; 8];
    if t == 0 || (q == 2 && t == 9) || (q == 3 && t == 3) {
        w = (0..8).map(|_| rng.normal()).collect();
    }
    let base = [0.5 + q as f64, -1.0, 2.0, 0.25 * q as f64];
    let r = if q == 1 && t >= 5 {
        vec![-base[0], 1.5, 0.0, 3.0]
    } else {
        base.to_vec()
    };
    (w, r)
}

/// Whether lane q's M2 input at step t differs from step t − 1's ([`m2_inputs`]).
fn m2_input_changes(t: usize, q: usize) -> bool {
    t <= 1
        || (q == 1 && t == 5)
        || (q == 2 && (t == 9 || t == 10))
        || (q == 3 && (t == 3 || t == 4))
}

/// `steps` controller steps of L lanes on `tape` and the backward sweep from random δ
/// cotangents: each step's δ (lane-major), the parameter gradients and the M2 records used.
fn run_tape<const L: usize>(
    c: &Controller,
    tape: &mut ControllerTape,
    share: bool,
    steps: usize,
) -> (Vec<f64>, Vec<f64>, usize) {
    let compiled = c.compile();
    tape.share_m2(share);
    let mut rng = Rng::seed_from_u64(77);
    let mut deltas = Vec::new();
    for t in 0..steps {
        let (mut w, mut r) = (vec![[0.0; L]; 8], vec![[0.0; L]; 4]);
        for q in 0..L {
            let (wq, rq) = m2_inputs(t, q, &mut rng);
            wq.iter().zip(&mut w).for_each(|(v, l)| l[q] = *v);
            rq.iter().zip(&mut r).for_each(|(v, l)| l[q] = *v);
        }
        let mut d = vec![[0.0; L]; 4];
        tape.step_lanes::<L>(&compiled, t, &w, &r, &[], &mut d);
        deltas.extend(d.iter().flatten());
    }
    let mut work = compiled.new_work_lanes(8, 4, L);
    work.reset(L);
    let gd: Vec<Vec<[f64; L]>> = (0..steps)
        .map(|_| {
            (0..4)
                .map(|_| std::array::from_fn(|_| rng.normal()))
                .collect()
        })
        .collect();
    let mut g_w_hat = [[0.0; L]; 8];
    for t in (0..steps).rev() {
        let g = (!share).then_some(&mut g_w_hat[..]);
        tape.step_vjp_lanes::<L>(&compiled, t, &gd[t], g, None, &mut work);
    }
    let mut grads = ControllerGrads::zeros(c);
    tape.accumulate(&compiled, &mut grads, steps);
    (deltas, grads.to_flat(c, &compiled), tape.m2_records(steps))
}

/// Sharing M2's evaluations between steps with a repeated input (all lanes, and some lanes
/// only) gives δ with the same bits and the same parameter gradient up to the order of the
/// additions, on a tape that holds another run's records (longer than this one), switched
/// between sharing and not; and it does share: with 4 lanes 7 of 14 steps evaluate M2.
fn shared_m2_matches_unshared<const L: usize>(c: &Controller, steps: usize) {
    let compiled = c.compile();
    let mut tape = ControllerTape::new_lanes(&compiled, 2 * steps, true, L);
    // A longer run first, so that the tape holds stale records past this run's.
    run_tape::<L>(c, &mut tape, false, 2 * steps);
    let (d_plain, g_plain, records_plain) = run_tape::<L>(c, &mut tape, false, steps);
    let (d_shared, g_shared, records_shared) = run_tape::<L>(c, &mut tape, true, steps);
    let (d_again, g_again, _) = run_tape::<L>(c, &mut tape, false, steps);
    let want = (0..steps)
        .filter(|&t| (0..L).any(|q| m2_input_changes(t, q)))
        .count();
    assert_eq!(records_plain, steps);
    assert_eq!(
        records_shared, want,
        "L = {L}, {steps} steps: steps that evaluate M2"
    );
    if L == 4 && steps == 14 {
        assert_eq!(want, 7);
    }
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&d_plain), bits(&d_shared), "L = {L}: δ");
    assert_eq!(bits(&d_plain), bits(&d_again), "L = {L}: δ after sharing");
    assert_eq!(
        bits(&g_plain),
        bits(&g_again),
        "L = {L}: gradient after sharing"
    );
    let scale = g_plain.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    assert!(scale > 0.0);
    // M2's block of the gradient is where the sums differ.
    let m2_start = c.ren.as_ref().map_or(0, M1::num_params);
    for (k, (a, b)) in g_plain.iter().zip(&g_shared).enumerate() {
        assert!(
            (a - b).abs() <= 1e-13 * scale,
            "L = {L}, parameter {k}: {a} vs {b}"
        );
        if k < m2_start {
            assert_eq!(a.to_bits(), b.to_bits(), "L = {L}, REN parameter {k}");
        }
    }
}

#[test]
fn shared_m2_evaluations_give_the_same_deltas_and_gradients() {
    for (i, spec) in specs().iter().enumerate() {
        if spec.variant != Variant::Rpb {
            continue;
        }
        let c = Controller::random(spec, 8, 4, &mut Rng::seed_from_u64(30 + i as u64));
        for steps in [1, 2, 6, 14] {
            shared_m2_matches_unshared::<1>(&c, steps);
            shared_m2_matches_unshared::<2>(&c, steps);
            shared_m2_matches_unshared::<4>(&c, steps);
            shared_m2_matches_unshared::<8>(&c, steps);
        }
    }
}

/// M1's inputs in a checkpoint: absent for ŵ alone (the JSON of every controller written
/// before the field existed, which still loads), the list of names for a reference-aware M1,
/// which round-trips; a list that is neither is refused.
#[test]
fn m1_inputs_are_absent_from_the_checkpoint_by_default_and_round_trip_otherwise() {
    let plain = Controller::random(
        &ControllerSpec::paper(Variant::Rpb),
        8,
        4,
        &mut Rng::seed_from_u64(1),
    );
    let text = serde_json::to_string(&plain).unwrap();
    assert!(!text.contains("m1_inputs"));
    assert_eq!(serde_json::from_str::<Controller>(&text).unwrap(), plain);
    let spec = ControllerSpec {
        m1_inputs: M1Inputs::WITH_REFERENCE_CHANGE,
        ..ControllerSpec::paper(Variant::Rpb)
    };
    let aware = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(1));
    assert_eq!(aware.ren.as_ref().unwrap().dims().input, 12);
    aware.check(8, 4).unwrap();
    let text = serde_json::to_string(&aware).unwrap();
    assert!(
        text.contains("\"m1_inputs\":[\"w_hat\",\"reference_change\"]"),
        "{text}"
    );
    let back: Controller = serde_json::from_str(&text).unwrap();
    assert_eq!(back, aware);
    assert_eq!(back.flat_params(), aware.flat_params());
    // Without the field, the REN of 12 inputs does not fit a plant of 8 states.
    let dropped = text.replace(",\"m1_inputs\":[\"w_hat\",\"reference_change\"]", "");
    let stripped: Controller = serde_json::from_str(&dropped).unwrap();
    let e = stripped.check(8, 4).unwrap_err();
    assert!(e.contains("12 inputs") && e.contains("needs 8"), "{e}");
    let bad = text.replace("\"w_hat\",\"reference_change\"", "\"reference_change\"");
    let e = serde_json::from_str::<Controller>(&bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("are not one of"), "{e}");
    // The base controller has no M1 to give Δr to.
    let base = Controller {
        m1_inputs: M1Inputs::WITH_REFERENCE_CHANGE,
        ..Controller::base()
    };
    assert!(base.check(8, 4).is_err());
}
