//! Unit tests of the controller M: its flat parameter vector, and which inputs δ depends on
//! for each variant (base: none; bPB: ŵ only; rPB: ŵ and r).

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
        match spec.variant {
            Variant::Bpb => assert!(gap <= 1e-12 * scale, "bPB's δ changed with r: {gap:e}"),
            _ => assert!(gap > 1e-3 * scale, "rPB's δ ignores r: {gap:e}"),
        }
    }
    let base = deltas(&Controller::base(), r1);
    assert!(base.iter().all(|&x| x == 0.0));
}
