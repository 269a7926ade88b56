//! Tests of the certificate: bounds against estimates and against an independent
//! recomputation, and the verdict for every kind of input.

use super::*;
use crate::core::controller::{Controller, ControllerSpec, M1, M1Kind, Variant};
use crate::core::linalg::Matrix;
use crate::core::plant::{BuiltinPlant, RobotPhysics, Robots};
use crate::core::ren::OutputConvention;
use crate::core::rng::Rng;

fn quick_search(seed: u64) -> SearchSettings {
    SearchSettings {
        horizon: 20,
        plant_horizon: 60,
        restarts: 4,
        iterations: 80,
        seed,
    }
}

/// A γ-REN rPB controller with M1 saturated at `bound` (and M2 `m2_lipschitz`-Lipschitz by
/// construction if given).
fn gamma_rpb(gamma: f64, bound: f64, m2_lipschitz: Option<f64>, seed: u64) -> Controller {
    let spec = ControllerSpec {
        m1: M1Kind::Lipschitz,
        gamma,
        output_convention: OutputConvention::CurrentState,
        ren_init_std: 1.0,
        mlp_init_std: 1.0,
        m1_bound: Some(bound),
        m2_lipschitz,
        ..ControllerSpec::paper(Variant::Rpb)
    };
    Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(seed))
}

/// A plant gain of the true plant with the given value and kind (no search).
fn plant_gain_of(value: f64, kind: Kind, scope: Scope) -> PlantGain {
    let gain = Quantity::new(value, kind, "set by the test");
    PlantGain {
        of: "a test plant".into(),
        scope,
        estimate: Quantity::estimate(0.5 * value, "set by the test"),
        gain,
        solver: None,
    }
}

fn mismatch_of(value: f64, kind: Kind) -> MismatchGain {
    MismatchGain {
        of: "a test mismatch".into(),
        gain: Quantity::new(value, kind, "set by the test"),
        estimate: None,
        inapplicable: None,
    }
}

/// Largest singular value by power iteration on MᵀM (independent of faer's SVD).
fn power_norm(m: &Matrix) -> f64 {
    let mut v = vec![1.0; m.cols()];
    let mut s = 0.0;
    for _ in 0..3000 {
        let mv: Vec<f64> = (0..m.rows())
            .map(|i| (0..m.cols()).map(|j| m[(i, j)] * v[j]).sum())
            .collect();
        let mtmv: Vec<f64> = (0..m.cols())
            .map(|j| (0..m.rows()).map(|i| m[(i, j)] * mv[i]).sum())
            .collect();
        let n = mtmv.iter().map(|x| x * x).sum::<f64>().sqrt();
        s = n.sqrt();
        v = mtmv.iter().map(|x| x / n).collect();
    }
    s
}

/// a (B γ + A L2) from the controller's parameters, without the crate's bound code: B from
/// the last layer's rows, L2 from power iterations on W₁'s first 8 columns and the other
/// layers, the sigmoid's slope 1/4 per hidden layer.
fn independent_m_bound(c: &Controller) -> f64 {
    let mlp = c.mlp.as_ref().unwrap().effective();
    let last = mlp.layers.last().unwrap();
    let b = (0..last.weight.rows())
        .map(|i| last.weight.row(i).iter().map(|w| w.abs()).sum::<f64>() + last.bias[i].abs())
        .fold(0.0, f64::max);
    let w1 = &mlp.layers[0].weight;
    let w1_hat = Matrix::from_fn(w1.rows(), 8, |i, j| w1[(i, j)]);
    let mut l2 = power_norm(&w1_hat);
    for l in &mlp.layers[1..] {
        l2 *= power_norm(&l.weight) * 0.25;
    }
    let gamma = match &c.ren {
        Some(M1::Lipschitz(r)) => r.gamma,
        _ => panic!("a γ-REN"),
    };
    c.amplification.abs() * (b * gamma + c.m1_bound.unwrap() * l2)
}

/// The certified bound is never below what gradient ascent finds, equals an independent
/// recomputation of a (B γ + A L2) with L2 in ŵ, and is never above the whole-input bound.
#[test]
fn certified_gain_is_never_below_the_estimate_and_is_recomputed_independently() {
    let plant = Robots::paper(2);
    for seed in 0..4u64 {
        for (variant, gamma, bound, m2_lipschitz) in [
            (Variant::Bpb, 0.5, None, None),
            (Variant::Rpb, 2.0, Some(0.7), None),
            (Variant::Rpb, 0.3, Some(3.0), None),
            (Variant::Rpb, 0.3, Some(3.0), Some(0.5)),
        ] {
            let spec = ControllerSpec {
                m1: M1Kind::Lipschitz,
                gamma,
                output_convention: OutputConvention::CurrentState,
                ren_init_std: 1.0,
                mlp_init_std: 1.0,
                m1_bound: bound,
                m2_lipschitz,
                ..ControllerSpec::paper(variant)
            };
            let c = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(seed));
            let refs = vec![vec![1.0, 2.0, -1.0, 2.0], vec![0.0; 4]];
            let cert = certify(
                &c,
                &plant,
                &refs,
                plant_gain_of(1.0, Kind::Given, Scope::Given),
                Some(mismatch_of(0.1, Kind::Given)),
                quick_search(seed),
            );
            let bound_m = cert.m_gain.value.expect("certified");
            assert_eq!(cert.m_gain.kind, Kind::Bound);
            let est = cert.m_gain_estimate.value.unwrap();
            assert_eq!(cert.m_gain_estimate.kind, Kind::Estimate);
            assert!(
                est <= bound_m * (1.0 + 1e-9) && est > 0.0,
                "seed {seed} {variant}: estimate {est} vs bound {bound_m}"
            );
            let want = if variant == Variant::Bpb {
                c.amplification * gamma
            } else {
                independent_m_bound(&c)
            };
            assert!(
                (bound_m - want).abs() <= 1e-8 * want,
                "seed {seed} {variant}: {bound_m} vs independent {want}"
            );
            if variant == Variant::Rpb {
                let l_hat = cert.m2_lipschitz.value.unwrap();
                let l_all = cert.m2_lipschitz_all_inputs.value.unwrap();
                assert!(l_hat <= l_all * (1.0 + 1e-12), "{l_hat} > {l_all}");
                if let Some(any) = cert.m_gain_any_parameters.value {
                    assert!(bound_m <= any * (1.0 + 1e-12), "{bound_m} > {any}");
                }
            }
            assert_eq!(cert.lmi.unwrap().status, bounds::LmiStatus::Holds);
        }
    }
}

#[test]
fn contractive_m1_has_no_certified_gain_and_says_why() {
    let plant = Robots::paper(2);
    let c = Controller::random(
        &ControllerSpec::paper(Variant::Rpb),
        8,
        4,
        &mut Rng::seed_from_u64(1),
    );
    let cert = certify(
        &c,
        &plant,
        &[],
        plant_gain_of(27.0, Kind::Bound, Scope::TruePlant),
        Some(mismatch_of(0.0015, Kind::Exact)),
        quick_search(1),
    );
    assert_eq!(cert.m_gain.value, None);
    assert!(cert.m_gain.how.contains("not an incremental gain"));
    assert_eq!(cert.theorem2_verdict, Verdict::NotApplicable);
    assert!(!cert.theorem2_holds);
    assert!(cert.theorem2_reason.contains("no certified α(M)"));
    // The limit is still reported, as a bound.
    assert_eq!(cert.theorem2_limit.kind, Kind::Bound);
    assert!(cert.lmi.unwrap().holds);
}

/// The verdict is "certified" only when every input is a bound and α(Fˣ) is the true
/// plant's (or the family's); any estimate gives "holds_with_estimates" at best.
#[test]
fn the_verdict_is_never_certified_when_an_input_is_an_estimate() {
    let plant = Robots::paper(2);
    let c = gamma_rpb(0.05, 0.5, Some(1.0), 3);
    let run =
        |pg: PlantGain, mm: MismatchGain| certify(&c, &plant, &[], pg, Some(mm), quick_search(3));
    let bound_m = run(
        plant_gain_of(27.0, Kind::Bound, Scope::TruePlant),
        mismatch_of(1e-3, Kind::Exact),
    );
    let am = bound_m.m_gain.value.unwrap();
    // With α_Δ = 1e-3 and α(Fˣ) = 27 the limit is 35.7: choose the controller so it holds.
    assert!(am < 35.0, "α(M) {am}");
    assert_eq!(bound_m.theorem2_verdict, Verdict::Certified);
    assert!(bound_m.theorem2_holds);
    let limit = bound_m.theorem2_limit.value.unwrap();
    assert!((limit - 1.0 / (1e-3 * 28.0)).abs() < 1e-12);
    assert!((bound_m.theorem2_margin.unwrap() - (limit - am)).abs() < 1e-12);
    for (pg, mm, why) in [
        (
            plant_gain_of(27.0, Kind::Estimate, Scope::TruePlant),
            mismatch_of(1e-3, Kind::Exact),
            "α(Fˣ) is estimate",
        ),
        (
            plant_gain_of(27.0, Kind::Bound, Scope::TruePlant),
            mismatch_of(1e-3, Kind::Estimate),
            "α_Δ is estimate",
        ),
        (
            plant_gain_of(27.0, Kind::Bound, Scope::Model),
            mismatch_of(1e-3, Kind::Given),
            "certified for the model",
        ),
        (
            // A given α(Fˣ) that an input pair exceeds is not a bound.
            plant_gain::given(1.0, Quantity::estimate(27.0, "test"), "the true plant"),
            mismatch_of(1e-3, Kind::Given),
            "α(Fˣ) is estimate",
        ),
    ] {
        let cert = run(pg, mm);
        assert_eq!(
            cert.theorem2_verdict,
            Verdict::HoldsWithEstimates,
            "{why}: {}",
            cert.summary()
        );
        assert!(!cert.theorem2_holds);
        assert!(
            cert.theorem2_reason.contains(why),
            "{}",
            cert.theorem2_reason
        );
        assert_eq!(cert.theorem2_limit.kind, Kind::Estimate);
    }
    // Given values count as bounds.
    let given = run(
        plant_gain::given(27.0, Quantity::estimate(20.0, "test"), "the true plant"),
        mismatch::given(1e-3),
    );
    assert_eq!(given.theorem2_verdict, Verdict::Certified);
    assert_eq!(given.plant_gain.kind, Kind::Given);
}

/// Issue 17, item 1: a violated condition. A γ-REN with m1_bound has a certified α(M); with a
/// given α(Fˣ) and an α_Δ above α(M)⁻¹(α(Fˣ) + 1)⁻¹ the verdict is "fails", margin < 0.
#[test]
fn a_violated_condition_fails_with_a_negative_margin() {
    let plant = Robots::paper(2);
    let c = gamma_rpb(0.05, 0.5, Some(1.0), 3);
    let probe = certify(
        &c,
        &plant,
        &[],
        plant_gain_of(27.0, Kind::Given, Scope::Given),
        None,
        quick_search(3),
    );
    assert_eq!(probe.theorem2_verdict, Verdict::NotApplicable);
    let am = probe.m_gain.value.unwrap();
    // α_Δ twice the largest one the condition allows.
    let ad = 2.0 / (am * 28.0);
    let cert = certify(
        &c,
        &plant,
        &[],
        plant_gain_of(27.0, Kind::Given, Scope::Given),
        Some(mismatch::given(ad)),
        quick_search(3),
    );
    assert_eq!(cert.theorem2_verdict, Verdict::Fails, "{}", cert.summary());
    assert!(!cert.theorem2_holds);
    let margin = cert.theorem2_margin.unwrap();
    assert!(
        (margin - (0.5 * am - am)).abs() < 1e-9 * am,
        "{margin} vs {}",
        -0.5 * am
    );
    assert!(cert.summary().contains("fails"));
}

#[test]
fn mass_and_spring_mismatches_are_not_applicable() {
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let c = gamma_rpb(0.05, 0.5, Some(1.0), 3);
    let r = [1.0, 2.0, -1.0, 2.0];
    let search = quick_search(2);
    let pg = plant_gain_of(27.0, Kind::Bound, Scope::TruePlant);
    let mass = nominal.with_parameters(&[("mass", 1.3)]).unwrap();
    let mm = mismatch::of_plants(&nominal, &mass, &r, &search);
    assert_eq!(mm.gain.value, None);
    assert!(mm.gain.how.contains("unbounded"), "{}", mm.gain.how);
    assert!(mm.estimate.as_ref().unwrap().value.unwrap() > 0.0);
    let cert = certify(&c, &nominal, &[r.to_vec()], pg.clone(), Some(mm), search);
    assert_eq!(cert.theorem2_verdict, Verdict::NotApplicable);
    assert_eq!(cert.mismatch_gain.value, None);
    let json = serde_json::to_value(&cert).unwrap();
    assert!(json["mismatch_gain"]["value"].is_null());
    assert!(
        json["theorem2_reason"]
            .as_str()
            .unwrap()
            .contains("unbounded")
    );
    // A spring mismatch has a finite, exact α_Δ, but ŵ_ref ≠ 0 at rest.
    let spring = nominal.with_parameters(&[("k", 1.1)]).unwrap();
    let mm = mismatch::of_plants(&nominal, &spring, &r, &search);
    let h = RobotPhysics::PAPER.h;
    assert!((mm.gain.value.unwrap() - h * 0.1).abs() < 1e-12);
    let cert = certify(&c, &nominal, &[], pg, Some(mm), search);
    assert_eq!(cert.theorem2_verdict, Verdict::NotApplicable);
    assert!(
        cert.theorem2_reason.contains("ŵ_ref"),
        "{}",
        cert.theorem2_reason
    );
}

/// α_Δ of a same-mass mismatch is exact: the closed form is reached by the search (from
/// below) and is (h/m)·√(Δk² + max(|Δb|, |Δb + Δb2|)²).
#[test]
fn same_mass_mismatch_gain_is_exact_and_reached_by_the_search() {
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let h = RobotPhysics::PAPER.h;
    let search = SearchSettings {
        plant_horizon: 30,
        restarts: 8,
        iterations: 200,
        ..quick_search(4)
    };
    for (values, want) in [
        (vec![("b2", 0.13)], h * 0.03),
        (vec![("b2", 0.07)], h * 0.03),
        (vec![("b", 1.2), ("b2", 0.0)], h * 0.2f64.max(0.1)),
        (vec![("k", 0.9), ("b", 0.8)], h * (0.01f64 + 0.04).sqrt()),
    ] {
        let tp = nominal.with_parameters(&values).unwrap();
        let mm = mismatch::of_plants(&nominal, &tp, &[1.0, 2.0, -1.0, 2.0], &search);
        let got = mm.gain.value.unwrap();
        assert_eq!(mm.gain.kind, Kind::Exact);
        assert!((got - want).abs() < 1e-14, "{values:?}: {got} vs {want}");
        let est = mm.estimate.unwrap().value.unwrap();
        assert!(
            est <= got * (1.0 + 1e-9),
            "{values:?}: estimate {est} > {got}"
        );
        assert!(
            est >= 0.9 * got,
            "{values:?}: estimate {est} far below {got}"
        );
    }
}

/// A true plant whose maps overflow never gives a gain of 0: every such quantity is "not
/// available", and the verdict is not_applicable.
#[test]
fn non_finite_maps_never_become_a_gain() {
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let huge = nominal.with_parameters(&[("k", 1e308)]).unwrap();
    let r = [1.0, 2.0, -1.0, 2.0];
    let search = quick_search(5);
    let pg = plant_gain::of_plant(&huge, Scope::TruePlant, "k = 1e308", &r, &search);
    assert_eq!(pg.gain.value, None, "{:?}", pg.gain);
    assert_eq!(pg.estimate.value, None, "{:?}", pg.estimate);
    assert!(pg.estimate.how.contains("overflow"), "{}", pg.estimate.how);
    let mm = mismatch::of_plants(&nominal, &huge, &r, &search);
    assert_eq!(mm.gain.value, None, "{:?}", mm.gain);
    let c = gamma_rpb(0.05, 0.5, Some(1.0), 3);
    let cert = certify(&c, &nominal, &[], pg, Some(mm), search);
    assert_eq!(cert.theorem2_verdict, Verdict::NotApplicable);
    let text = serde_json::to_string(&cert).unwrap();
    assert!(
        !text.contains("\"value\":0.0,\"kind\":\"estimate\""),
        "{text}"
    );
}

/// rpb replaces only its own certificates: the current ones, and the unmarked layout of
/// earlier versions; any other file is foreign.
#[test]
fn certificates_are_recognised_old_and_new() {
    let plant = Robots::paper(2);
    let c = gamma_rpb(0.05, 0.5, Some(1.0), 3);
    let cert = certify(
        &c,
        &plant,
        &[],
        plant_gain_of(27.0, Kind::Given, Scope::Given),
        None,
        quick_search(1),
    );
    assert!(is_certificate(
        serde_json::to_string(&cert).unwrap().as_bytes()
    ));
    let old = r#"{"variant": "rpb", "m1_kind": "lipschitz", "m_gain": 18.9,
        "m_gain_estimate": 8.9, "plant_gain": 24.0, "plant_gain_is_estimate": true,
        "mismatch_gain": 0.0015, "mismatch_gain_is_estimate": false,
        "theorem2_holds": true, "notes": []}"#;
    assert!(is_certificate(old.as_bytes()));
    for foreign in [
        r#"{"variant": "rpb", "theorem2_holds": true}"#,
        r#"{"format": "something-else", "variant": "rpb"}"#,
        "[1, 2]",
        "not json",
    ] {
        assert!(!is_certificate(foreign.as_bytes()), "{foreign}");
    }
}
