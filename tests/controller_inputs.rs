//! M1's and M2's further inputs. The reference-aware M1 (`controller.m1_inputs = ["w_hat",
//! "reference_change"]`) receives [ŵₜ, Δrₜ] with Δrₜ = rₜ − rₜ₋₁, r₋₁ = 0; an M2 with
//! `controller.m2_inputs = ["w_hat", "reference", "relative_positions"]` receives [ŵₜ, rₜ,
//! (pᵢ − pⱼ)ₜ]. Checked here: what M1 receives (bit for bit against the same REN fed [ŵ, Δr]
//! by hand), the full-rollout gradient against central differences (rPB and bPB, constant
//! and waypoint references, lockstep blocks of 1, 2, 4 and 8, with and without model
//! mismatch, two and three robots), lockstep blocks and shared M2 evaluations against
//! rollouts run alone, tracking kept for any parameters (Theorem 1), and that `rpb certify`
//! never certifies Theorem 2 for either.

use rpb::core::controller::{
    Controller, ControllerGrads, ControllerSpec, ControllerTape, M1Inputs, M1Kind, M2Inputs,
    Variant,
};
use rpb::core::lanes::lanes;
use rpb::core::loss::{LossConfig, LossTerms, Obstacle};
use rpb::core::plant::{Plant, RobotPhysics, Robots};
use rpb::core::ren::OutputConvention;
use rpb::core::rng::Rng;
use rpb::core::rollout::{ClosedLoop, Scenario, Tape, Trajectory};

fn corridor_loss() -> LossConfig {
    LossConfig {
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
            .map(|&c| Obstacle {
                center: c,
                cov: [0.2, 0.2],
                radius: 0.5,
            })
            .collect(),
    }
}

fn random_vec(rng: &mut Rng, n: usize, std: f64) -> Vec<f64> {
    (0..n).map(|_| std * rng.normal()).collect()
}

fn aware(variant: Variant, std: f64) -> ControllerSpec {
    ControllerSpec {
        ren_init_std: std,
        mlp_init_std: std,
        m1_inputs: M1Inputs::WITH_REFERENCE_CHANGE,
        ..ControllerSpec::paper(variant)
    }
}

/// Two robots close to each other and to the obstacles (every loss term active), a
/// disturbance at step 3; `switches` reference changes (0: a constant reference) at steps that
/// depend on `k`, so that the lanes of a block switch at different steps.
fn scenario(rng: &mut Rng, switches: usize, k: usize) -> Scenario {
    robots_scenario(rng, 2, switches, k)
}

/// [`scenario`] for `agents` robots.
fn robots_scenario(rng: &mut Rng, agents: usize, switches: usize, k: usize) -> Scenario {
    let mut x0 = vec![0.0; 4 * agents];
    for a in 0..agents {
        x0[4 * a] = -0.3 + 0.6 * a as f64 + 0.1 * rng.normal();
        x0[4 * a + 1] = -0.4 + 0.1 * rng.normal();
        x0[4 * a + 2] = 0.5 * rng.normal();
        x0[4 * a + 3] = 0.5 * rng.normal();
    }
    let mut reference = vec![random_vec(rng, 2 * agents, 1.5)];
    for s in 0..switches {
        let hold = 2 + (k + 3 * s) % 4;
        let last = reference.last().unwrap().clone();
        reference.extend(std::iter::repeat_n(last, hold - 1));
        reference.push(random_vec(rng, 2 * agents, 1.5));
    }
    let mut disturbances = vec![vec![0.0; 4 * agents]; 4];
    disturbances[2] = random_vec(rng, 4 * agents, 0.3);
    Scenario {
        x0,
        reference,
        disturbances,
    }
}

/// The reference-aware bPB controller's δ is a·M1([ŵ, Δr]): the same bits as the REN of a
/// controller with M1's inputs ŵ only, fed [ŵₜ, rₜ − rₜ₋₁] (r₋₁ = 0) by hand, in every lane of
/// a lockstep block whose lanes switch at different steps; and on a ring of two slots (a
/// simulation's) as on a full tape.
#[test]
fn m1_receives_the_reference_change_with_r_before_the_first_step_zero() {
    const L: usize = 4;
    let c = Controller::random(&aware(Variant::Bpb, 0.5), 8, 4, &mut Rng::seed_from_u64(3));
    assert_eq!(c.ren.as_ref().unwrap().dims().input, 12);
    let plain = Controller {
        m1_inputs: M1Inputs::default(),
        ..c.clone()
    };
    let (compiled, by_hand) = (c.compile(), plain.compile());
    let steps = 12;
    let mut rng = Rng::seed_from_u64(4);
    let refs: Vec<Vec<Vec<f64>>> = (0..L)
        .map(|q| {
            let (a, b) = (random_vec(&mut rng, 4, 2.0), random_vec(&mut rng, 4, 2.0));
            (0..steps)
                .map(|t| if t < 3 + 2 * q { a.clone() } else { b.clone() })
                .collect()
        })
        .collect();
    let w_hats: Vec<Vec<f64>> = (0..steps)
        .map(|_| random_vec(&mut rng, 8 * L, 1.0))
        .collect();
    for slots in [steps, 2] {
        let mut tape = ControllerTape::new_lanes(&compiled, slots, false, L);
        let mut hand = ControllerTape::new_lanes(&by_hand, slots, false, L);
        let mut switched = 0;
        for t in 0..steps {
            let mut r = vec![[0.0; L]; 4];
            let mut input = vec![[0.0; L]; 12];
            let w = lanes::<L>(&w_hats[t]);
            for q in 0..L {
                for i in 0..4 {
                    r[i][q] = refs[q][t][i];
                    let before = if t == 0 { 0.0 } else { refs[q][t - 1][i] };
                    input[8 + i][q] = refs[q][t][i] - before;
                }
                for i in 0..8 {
                    input[i][q] = w[i][q];
                }
                switched += usize::from(t > 0 && refs[q][t] != refs[q][t - 1]);
            }
            let (mut d, mut want) = (vec![[0.0; L]; 4], vec![[0.0; L]; 4]);
            tape.step_lanes::<L>(&compiled, t, w, &r, &[], &mut d);
            hand.step_lanes::<L>(&by_hand, t, &input, &r, &[], &mut want);
            for (a, b) in d.iter().flatten().zip(want.iter().flatten()) {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "slots {slots}, t = {t}: {a} vs {b}"
                );
            }
        }
        assert_eq!(switched, L, "every lane switches once");
    }
    // Without ŵ and with a constant reference, δ is M1's response to the impulse Δr₀ = r₀:
    // not zero (unlike the paper's M1, for which M1(0) = 0).
    let mut tape = ControllerTape::new_lanes(&compiled, 2, false, 1);
    let r = [1.0, 2.0, -1.0, 0.5];
    let mut peak = 0.0f64;
    for t in 0..20 {
        let mut d = [0.0; 4];
        tape.step(&compiled, t, &[0.0; 8], &r, &mut d);
        peak = peak.max(d.iter().fold(0.0f64, |m, x| m.max(x.abs())));
    }
    assert!(peak > 1e-3, "M1(0, Δr) = 0: {peak}");
}

/// The parameter blocks of the REN's input columns for Δr (B2, D22, D12, columns 8..12).
fn reference_change_columns(ctrl: &Controller) -> Vec<usize> {
    let mut out = Vec::new();
    let mut off = 0;
    for (name, len) in ctrl.param_blocks() {
        let cols = match name.as_str() {
            "ren.B2" | "ren.D22" | "ren.D12" => Some(12),
            _ => None,
        };
        if let Some(cols) = cols {
            for i in 0..len {
                if i % cols >= 8 {
                    out.push(off + i);
                }
            }
        }
        off += len;
    }
    out
}

#[test]
fn gradient_through_the_reference_change_matches_central_differences() {
    let loss = corridor_loss();
    let plant = Robots::paper(2);
    let mismatched = plant.with_physics(RobotPhysics {
        mass: 1.3,
        b2: 0.25,
        ..RobotPhysics::PAPER
    });
    let mut case = 0u64;
    for variant in [Variant::Rpb, Variant::Bpb] {
        for switches in [0, 2] {
            for width in [1, 2, 4, 8] {
                case += 1;
                // Every other case on a mismatched plant (ŵ ≠ w: the cotangent of ŵ through
                // M1's first columns), the others with the model the plant (M2 shared).
                let true_plant = if case.is_multiple_of(2) {
                    &mismatched
                } else {
                    &plant
                };
                let mut rng = Rng::seed_from_u64(100 + case);
                let ctrl = Controller::random(&aware(variant, 0.3), 8, 4, &mut rng);
                let scenarios: Vec<Scenario> = (0..width)
                    .map(|k| scenario(&mut rng, switches, k))
                    .collect();
                let horizon = 12;
                let compiled = ctrl.compile();
                let cl = ClosedLoop {
                    plant: true_plant,
                    model: &plant,
                    controller: &compiled,
                    loss: &loss,
                };
                let bg = cl.batch_gradient(&ctrl, &scenarios, horizon);
                assert!(bg.summary.terms.obstacle > 0.0);
                let theta = ctrl.flat_params();
                let loss_at = |p: &[f64]| {
                    let comp = ctrl.with_flat_params(p).compile();
                    let cl = ClosedLoop {
                        controller: &comp,
                        ..cl
                    };
                    cl.batch_loss(&scenarios, horizon).terms.total()
                };
                let scale = bg.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
                let h = 1e-6;
                let mut worst = 0.0f64;
                for i in 0..theta.len() {
                    let mut p = theta.clone();
                    p[i] += h;
                    let fp = loss_at(&p);
                    p[i] -= 2.0 * h;
                    let fm = loss_at(&p);
                    let fd = (fp - fm) / (2.0 * h);
                    let err = (fd - bg.grad[i]).abs() / fd.abs().max(1e-3 * scale);
                    worst = worst.max(err);
                    assert!(
                        err < 1e-5,
                        "{variant}, {switches} switches, width {width}, parameter {i}: fd {fd} vs bptt {}",
                        bg.grad[i]
                    );
                }
                // The test covers the new input: the gradients of M1's Δr columns are not
                // negligible.
                let dr = reference_change_columns(&ctrl);
                assert_eq!(dr.len(), 8 * 4 + 4 * 4 + 8 * 4);
                let dr_peak = dr.iter().fold(0.0f64, |m, &i| m.max(bg.grad[i].abs()));
                assert!(
                    dr_peak > 1e-3 * scale,
                    "{variant}, width {width}: the Δr columns' gradient is {dr_peak:e} (scale {scale:e})"
                );
                eprintln!(
                    "{variant}, {switches} switches, width {width}: {} parameters, worst relative error {worst:.2e}",
                    theta.len()
                );
            }
        }
    }
}

/// Lockstep blocks of a reference-aware controller: every rollout's forward pass the bits of
/// the rollout run alone, the batch gradient the sum of the single-rollout gradients up to the
/// order of the additions, at 1 and 3 threads, with lanes that switch at different steps; on
/// the model as the plant (M2 shared) and on a mismatched plant.
#[test]
fn lockstep_blocks_of_a_reference_aware_controller_equal_rollouts_run_alone() {
    let plant = Robots::paper(2);
    let mismatched = plant.with_physics(RobotPhysics {
        mass: 1.15,
        ..plant.physics()
    });
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(11);
    for (variant, true_plant) in [(Variant::Rpb, &plant), (Variant::Bpb, &mismatched)] {
        let ctrl = Controller::random(&aware(variant, 0.3), 8, 4, &mut rng);
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: true_plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let horizon = 20;
        for n in [1, 2, 3, 7, 8, 13, 15] {
            let scenarios: Vec<Scenario> = (0..n).map(|k| scenario(&mut rng, k % 3, k)).collect();
            let mut want_terms = LossTerms::default();
            let mut sum = ControllerGrads::zeros(&ctrl);
            let mut g = ControllerGrads::zeros(&ctrl);
            let mut tape = Tape::new(true_plant, &compiled, horizon, true, 1);
            for sc in &scenarios {
                let alone = cl.simulate(sc, horizon, None);
                want_terms.add(&alone.terms);
                g.fill_zero();
                let s = cl.gradient(sc, horizon, &mut tape, &mut g);
                assert_eq!(s.terms.total().to_bits(), alone.terms.total().to_bits());
                sum.add(&g);
            }
            let want_loss = want_terms.scaled(1.0 / n as f64).total();
            let want_grad: Vec<f64> = sum
                .to_flat(&ctrl, &compiled)
                .iter()
                .map(|v| v / n as f64)
                .collect();
            for threads in [1, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (loss_only, bg) = pool.install(|| {
                    (
                        cl.batch_loss(&scenarios, horizon),
                        cl.batch_gradient(&ctrl, &scenarios, horizon),
                    )
                });
                assert_eq!(loss_only.terms.total().to_bits(), want_loss.to_bits());
                assert_eq!(bg.summary.terms.total().to_bits(), want_loss.to_bits());
                let scale = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(scale > 0.0);
                for (i, (a, b)) in bg.grad.iter().zip(&want_grad).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-12 * scale,
                        "{variant}, n = {n}, parameter {i}: lockstep {a} vs alone {b}"
                    );
                }
            }
        }
    }
}

/// The shared M2 evaluations (model = plant) against the full backward sweep (model an equal
/// copy) for a reference-aware rPB controller: M2's input (ŵ, r) is unchanged by Δr, so its
/// runs of repeats are the same; the same loss bits and the gradient up to rounding.
#[test]
fn shared_m2_evaluations_of_a_reference_aware_controller_give_the_full_gradient() {
    let plant = Robots::paper(2);
    let copy = plant.clone();
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(12);
    let ctrl = Controller::random(&aware(Variant::Rpb, 0.3), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let shared = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let full = ClosedLoop {
        model: &copy,
        ..shared
    };
    for horizon in [1, 2, 9, 25] {
        for n in [1, 3, 8, 11] {
            let scenarios: Vec<Scenario> = (0..n).map(|k| scenario(&mut rng, 2, k)).collect();
            let (a, b) = (
                shared.batch_gradient(&ctrl, &scenarios, horizon),
                full.batch_gradient(&ctrl, &scenarios, horizon),
            );
            assert_eq!(
                a.summary.terms.total().to_bits(),
                b.summary.terms.total().to_bits()
            );
            let scale = b.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            assert!(scale > 0.0);
            for (i, (x, y)) in a.grad.iter().zip(&b.grad).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-10 * scale,
                    "T = {horizon}, n = {n}, parameter {i}: shared {x} vs full {y}"
                );
            }
        }
    }
}

/// Theorem 1 for the reference-aware M1: untrained controllers with large parameters, random
/// initial states, disturbances that stop, and a constant reference or waypoints (several
/// switches, the last within the first 400 steps): over 4000 steps δ and the tracking error
/// vanish, while δ was active.
fn reference_aware_tracking_is_kept(variant: Variant, m1: M1Kind, switches: usize) {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let horizon = 4000;
    for draw in 0..20u64 {
        let mut rng = Rng::seed_from_u64(2000 + draw);
        let std = 1.0 + 2.0 * rng.uniform();
        let sp = ControllerSpec {
            m1,
            gamma: 2.0,
            output_convention: if m1 == M1Kind::Lipschitz {
                OutputConvention::CurrentState
            } else {
                OutputConvention::UpdatedState
            },
            ..aware(variant, std)
        };
        let ctrl = Controller::random(&sp, 8, 4, &mut rng);
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let active = 50 + rng.below(150);
        let mut reference = vec![random_vec(&mut rng, 4, 4.0)];
        for _ in 0..switches {
            let hold = 20 + rng.below(100);
            let last = reference.last().unwrap().clone();
            reference.extend(std::iter::repeat_n(last, hold));
            reference.push(random_vec(&mut rng, 4, 4.0));
        }
        let sc = Scenario {
            x0: random_vec(&mut rng, 8, 3.0),
            reference,
            disturbances: (0..active).map(|_| random_vec(&mut rng, 8, 0.3)).collect(),
        };
        let mut tr = Trajectory::default();
        cl.simulate(&sc, horizon, Some(&mut tr));
        let peak_delta = (0..horizon)
            .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
            .fold(0.0f64, f64::max);
        assert!(
            peak_delta > 1e-2,
            "draw {draw}: the controller never acted (peak |δ| {peak_delta})"
        );
        let t_end = horizon - 1;
        let delta_end = rpb::core::linalg::norm2(tr.delta_at(t_end));
        let err_end: f64 = plant
            .tracked()
            .iter()
            .zip(tr.r_at(t_end))
            .map(|(&i, r)| (r - tr.x_at(t_end)[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            delta_end < 1e-6 * peak_delta.max(1.0) && err_end < 1e-6,
            "{variant} {m1:?}, {switches} switches, draw {draw} (std {std:.2}): |δ_T| = {delta_end:.3e} (peak {peak_delta:.3e}), |e_T| = {err_end:.3e}"
        );
    }
}

#[test]
fn reference_aware_rpb_keeps_tracking_for_any_parameters() {
    for switches in [0, 3] {
        reference_aware_tracking_is_kept(Variant::Rpb, M1Kind::Contractive, switches);
    }
}

#[test]
fn reference_aware_bpb_keeps_tracking_for_any_parameters() {
    for switches in [0, 3] {
        reference_aware_tracking_is_kept(Variant::Bpb, M1Kind::Contractive, switches);
    }
}

#[test]
fn reference_aware_lipschitz_m1_keeps_tracking_for_any_parameters() {
    reference_aware_tracking_is_kept(Variant::Rpb, M1Kind::Lipschitz, 2);
}

/// A γ-REN rPB controller with a saturated M1 and a Lipschitz M2, whose certificate on a
/// small, exactly known mismatch is `certified`; with M1 reference-aware (otherwise the same
/// draw) the verdict must be `not_applicable`, never `certified`, and say why.
#[test]
#[cfg(feature = "certify")]
fn certify_never_certifies_theorem_2_for_a_reference_aware_m1() {
    use rpb::report::certify::{
        Kind, MismatchGain, PlantGain, Quantity, Scope, SearchSettings, certify,
    };
    let plant = Robots::paper(2);
    let search = SearchSettings {
        horizon: 20,
        plant_horizon: 60,
        restarts: 3,
        iterations: 40,
        seed: 1,
    };
    let plant_gain = || PlantGain {
        of: "a test plant".into(),
        scope: Scope::TruePlant,
        gain: Quantity::new(2.0, Kind::Bound, "set by the test"),
        estimate: Quantity::estimate(1.0, "set by the test"),
        solver: None,
    };
    let mismatch = || MismatchGain {
        of: "a test mismatch".into(),
        gain: Quantity::new(1e-3, Kind::Exact, "set by the test"),
        estimate: None,
        inapplicable: None,
    };
    for reference_change in [false, true] {
        let spec = ControllerSpec {
            m1: M1Kind::Lipschitz,
            gamma: 0.5,
            output_convention: OutputConvention::CurrentState,
            m1_bound: Some(1.0),
            m2_lipschitz: Some(1.0),
            m1_inputs: M1Inputs { reference_change },
            ..ControllerSpec::paper(Variant::Rpb)
        };
        let ctrl = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(5));
        let refs = vec![vec![1.0, 4.0, 3.0, 4.0]];
        let cert = certify(&ctrl, &plant, &refs, plant_gain(), Some(mismatch()), search);
        let verdict = cert.theorem2_verdict.name();
        // α(M) is still certified, with respect to ŵ.
        assert_eq!(cert.m_gain.kind, Kind::Bound, "{:?}", cert.m_gain);
        if reference_change {
            assert_eq!(verdict, "not_applicable", "{}", cert.theorem2_reason);
            assert!(!cert.theorem2_holds);
            assert!(
                cert.theorem2_reason.contains("M1(0, Δr) ≠ 0"),
                "{}",
                cert.theorem2_reason
            );
        } else {
            // The same draw without Δr is certified: the case above is not refused for
            // another reason.
            assert_eq!(verdict, "certified", "{}", cert.theorem2_reason);
        }
    }
}

fn sees_positions(std: f64, reference_change: bool) -> ControllerSpec {
    ControllerSpec {
        m2_inputs: M2Inputs::WITH_RELATIVE_POSITIONS,
        m1_inputs: M1Inputs { reference_change },
        ..aware(Variant::Rpb, std)
    }
}

/// The parameters of M2's first-layer columns for the relative positions (the last
/// `extra` of its `inputs` columns).
fn relative_position_columns(ctrl: &Controller, inputs: usize, extra: usize) -> Vec<usize> {
    let mut off = 0;
    for (name, len) in ctrl.param_blocks() {
        if name == "mlp.0.weight" {
            return (0..len)
                .filter(|i| i % inputs >= inputs - extra)
                .map(|i| off + i)
                .collect();
        }
        off += len;
    }
    panic!("no mlp.0.weight");
}

/// M2 with the robots' relative positions: the gradient (which now also runs from M2's
/// input into the state) against central differences, for two robots (with and without a
/// reference-aware M1, constant and waypoint references, blocks of 1, 2, 4, 8) and three (the
/// pairs in order); every other case on a mismatched plant.
#[test]
fn gradient_through_the_relative_positions_matches_central_differences() {
    let loss = corridor_loss();
    let mut case = 0u64;
    let mut cases = Vec::new();
    for (reference_change, switches) in [(false, 0), (true, 2)] {
        for width in [1, 2, 4, 8] {
            cases.push((2usize, reference_change, switches, width));
        }
    }
    cases.push((3, true, 2, 2));
    cases.push((3, false, 0, 4));
    for (agents, reference_change, switches, width) in cases {
        case += 1;
        let plant = Robots::paper(agents);
        let mismatched = plant.with_physics(RobotPhysics {
            mass: 1.3,
            b2: 0.25,
            ..RobotPhysics::PAPER
        });
        let true_plant = if case.is_multiple_of(2) {
            &mismatched
        } else {
            &plant
        };
        let mut rng = Rng::seed_from_u64(300 + case);
        let (nx, nr) = (4 * agents, 2 * agents);
        let ctrl = Controller::random(&sees_positions(0.3, reference_change), nx, nr, &mut rng);
        let extra = agents * (agents - 1);
        assert_eq!(ctrl.mlp.as_ref().unwrap().input_dim(), nx + nr + extra);
        let scenarios: Vec<Scenario> = (0..width)
            .map(|k| robots_scenario(&mut rng, agents, switches, k))
            .collect();
        let horizon = 12;
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: true_plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let bg = cl.batch_gradient(&ctrl, &scenarios, horizon);
        assert!(bg.summary.terms.collision > 0.0 && bg.summary.terms.obstacle > 0.0);
        let theta = ctrl.flat_params();
        let loss_at = |p: &[f64]| {
            let comp = ctrl.with_flat_params(p).compile();
            let cl = ClosedLoop {
                controller: &comp,
                ..cl
            };
            cl.batch_loss(&scenarios, horizon).terms.total()
        };
        let scale = bg.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        let h = 1e-6;
        let mut worst = 0.0f64;
        for i in 0..theta.len() {
            let mut p = theta.clone();
            p[i] += h;
            let fp = loss_at(&p);
            p[i] -= 2.0 * h;
            let fm = loss_at(&p);
            let fd = (fp - fm) / (2.0 * h);
            let err = (fd - bg.grad[i]).abs() / fd.abs().max(1e-3 * scale);
            worst = worst.max(err);
            assert!(
                err < 1e-5,
                "{agents} robots, Δr {reference_change}, width {width}, parameter {i}: fd {fd} vs bptt {}",
                bg.grad[i]
            );
        }
        let cols = relative_position_columns(&ctrl, nx + nr + extra, extra);
        let peak = cols.iter().fold(0.0f64, |m, &i| m.max(bg.grad[i].abs()));
        assert!(
            peak > 1e-4 * scale,
            "the relative positions' columns have gradient {peak:e} (scale {scale:e})"
        );
        eprintln!(
            "{agents} robots, Δr {reference_change}, {switches} switches, width {width}: {} parameters, worst relative error {worst:.2e}",
            theta.len()
        );
    }
}

/// Lockstep blocks of a controller whose M2 sees the relative positions (its evaluations are
/// never shared): the same bits as each rollout alone, the gradient the same sum.
#[test]
fn lockstep_blocks_with_relative_positions_equal_rollouts_run_alone() {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(21);
    let ctrl = Controller::random(&sees_positions(0.3, true), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let cl = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let horizon = 20;
    for n in [1, 3, 8, 13] {
        let scenarios: Vec<Scenario> = (0..n).map(|k| scenario(&mut rng, k % 3, k)).collect();
        let mut want_terms = LossTerms::default();
        let mut sum = ControllerGrads::zeros(&ctrl);
        let mut g = ControllerGrads::zeros(&ctrl);
        let mut tape = Tape::new(&plant, &compiled, horizon, true, 1);
        for sc in &scenarios {
            let alone = cl.simulate(sc, horizon, None);
            want_terms.add(&alone.terms);
            g.fill_zero();
            let s = cl.gradient(sc, horizon, &mut tape, &mut g);
            assert_eq!(s.terms.total().to_bits(), alone.terms.total().to_bits());
            assert_eq!(tape.m2_evaluations(horizon), horizon, "M2 shared");
            sum.add(&g);
        }
        let want_loss = want_terms.scaled(1.0 / n as f64).total();
        let want_grad: Vec<f64> = sum
            .to_flat(&ctrl, &compiled)
            .iter()
            .map(|v| v / n as f64)
            .collect();
        let bg = cl.batch_gradient(&ctrl, &scenarios, horizon);
        assert_eq!(bg.summary.terms.total().to_bits(), want_loss.to_bits());
        assert_eq!(
            cl.batch_loss(&scenarios, horizon).terms.total().to_bits(),
            want_loss.to_bits()
        );
        let scale = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, (a, b)) in bg.grad.iter().zip(&want_grad).enumerate() {
            assert!(
                (a - b).abs() <= 1e-12 * scale,
                "n = {n}, parameter {i}: lockstep {a} vs alone {b}"
            );
        }
    }
}

/// Theorem 1 with M2 fed the relative positions (a bounded M2 whatever its input): untrained
/// controllers with large parameters, constant and waypoint references, with and without a
/// reference-aware M1; δ and the tracking error vanish over 4000 steps.
#[test]
fn relative_positions_in_m2_keep_tracking_for_any_parameters() {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let horizon = 4000;
    for draw in 0..20u64 {
        let mut rng = Rng::seed_from_u64(3000 + draw);
        let std = 1.0 + 2.0 * rng.uniform();
        let ctrl = Controller::random(&sees_positions(std, draw.is_multiple_of(2)), 8, 4, &mut rng);
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let mut reference = vec![random_vec(&mut rng, 4, 4.0)];
        for _ in 0..(draw % 3) {
            let hold = 20 + rng.below(100);
            let last = reference.last().unwrap().clone();
            reference.extend(std::iter::repeat_n(last, hold));
            reference.push(random_vec(&mut rng, 4, 4.0));
        }
        let active = 50 + rng.below(150);
        let sc = Scenario {
            x0: random_vec(&mut rng, 8, 3.0),
            reference,
            disturbances: (0..active).map(|_| random_vec(&mut rng, 8, 0.3)).collect(),
        };
        let mut tr = Trajectory::default();
        cl.simulate(&sc, horizon, Some(&mut tr));
        let peak_delta = (0..horizon)
            .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
            .fold(0.0f64, f64::max);
        assert!(peak_delta > 1e-2, "draw {draw}: δ never acted");
        let t_end = horizon - 1;
        let delta_end = rpb::core::linalg::norm2(tr.delta_at(t_end));
        let err_end: f64 = plant
            .tracked()
            .iter()
            .zip(tr.r_at(t_end))
            .map(|(&i, r)| (r - tr.x_at(t_end)[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            delta_end < 1e-6 * peak_delta.max(1.0) && err_end < 1e-6,
            "draw {draw} (std {std:.2}): |δ_T| = {delta_end:.3e} (peak {peak_delta:.3e}), |e_T| = {err_end:.3e}"
        );
    }
}

/// An M2 that sees the relative positions makes δ a state feedback: `rpb certify` has no
/// α(M) (neither bound nor estimate: the search could not feed M2) and no verdict.
#[test]
#[cfg(feature = "certify")]
fn certify_has_no_gain_of_m_for_an_m2_that_sees_the_robots() {
    use rpb::report::certify::{
        Kind, MismatchGain, PlantGain, Quantity, Scope, SearchSettings, certify,
    };
    let spec = ControllerSpec {
        m1: M1Kind::Lipschitz,
        gamma: 0.5,
        output_convention: OutputConvention::CurrentState,
        m1_bound: Some(1.0),
        m2_lipschitz: Some(1.0),
        m2_inputs: M2Inputs::WITH_RELATIVE_POSITIONS,
        ..ControllerSpec::paper(Variant::Rpb)
    };
    let ctrl = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(5));
    let cert = certify(
        &ctrl,
        &Robots::paper(2),
        &[vec![1.0, 4.0, 3.0, 4.0]],
        PlantGain {
            of: "a test plant".into(),
            scope: Scope::TruePlant,
            gain: Quantity::new(2.0, Kind::Bound, "set by the test"),
            estimate: Quantity::estimate(1.0, "set by the test"),
            solver: None,
        },
        Some(MismatchGain {
            of: "a test mismatch".into(),
            gain: Quantity::new(1e-3, Kind::Exact, "set by the test"),
            estimate: None,
            inapplicable: None,
        }),
        SearchSettings {
            horizon: 10,
            plant_horizon: 20,
            restarts: 1,
            iterations: 5,
            seed: 1,
        },
    );
    for q in [
        &cert.m_gain,
        &cert.m_gain_any_parameters,
        &cert.m_gain_estimate,
    ] {
        assert!(q.value.is_none(), "{q:?}");
        assert!(q.how.contains("relative positions"), "{}", q.how);
    }
    assert_eq!(cert.theorem2_verdict.name(), "not_applicable");
    assert!(!cert.theorem2_holds);
}
