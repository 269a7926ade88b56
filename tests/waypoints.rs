//! References that change during a rollout (waypoints) and many robots: exact disturbance
//! reconstruction across switches, tracking after the last switch for any parameters, the
//! exact gradient through switches, and the 12-robot plant's VJP and rollout gradient.

use rpb::core::controller::{Controller, ControllerSpec, Variant};
use rpb::core::loss::{LossConfig, Obstacle};
use rpb::core::plant::check::{VjpCheck, check_vjp};
use rpb::core::plant::{Plant, RobotPhysics, Robots};
use rpb::core::rng::Rng;
use rpb::core::rollout::{ClosedLoop, Scenario, Trajectory};
use rpb::experiment::config::Experiment;
use rpb::experiment::eval::{EvalSettings, evaluate_plant};
use rpb::experiment::scenario::{SetKind, scenario_set};

fn loss(min_dist: f64) -> LossConfig {
    LossConfig {
        q: Some(100.0),
        q_speed: Some(100.0),
        alpha_u: Some(0.1 / 400.0),
        alpha_col: Some(100.0),
        min_dist,
        alpha_obst: Some(5000.0),
        planar_agents: true,
        limits: Vec::new(),
        obstacles: [[-1.5, 0.0], [1.5, 0.0]]
            .iter()
            .map(|&c| Obstacle {
                center: c,
                cov: [0.2, 0.2],
                radius: 0.5,
            })
            .collect(),
    }
}

fn spec(variant: Variant, std: f64) -> ControllerSpec {
    ControllerSpec {
        ren_init_std: std,
        mlp_init_std: std,
        ..ControllerSpec::paper(variant)
    }
}

/// Three robots with three targets each (a box, another box, back to the start), each robot
/// switching `switch` (a `[data.reference]` line).
fn waypoint_scenarios(switch: &str, n: usize, seed: u64) -> Vec<Scenario> {
    let text = format!(
        "[experiment]\nseed = {seed}\n[plant]\nagents = 3\n[data]\ntest = {n}\ninitial_positions = [[-2.0, -2.0], [0.0, -2.0], [2.0, -2.0]]\ninitial_noise = 0.3\ninitial_velocity_noise = 0.3\n\n[data.reference]\nkind = \"waypoints\"\n{switch}\n\n[[data.reference.segments]]\nx = [-2.0, 2.0]\ny = [1.0, 2.0]\nmin_separation = 1.0\n\n[[data.reference.segments]]\nx = [-3.0, 3.0]\ny = [-1.0, 1.0]\nmin_separation = 1.0\n\n[[data.reference.segments]]\nkind = \"start\"\n"
    );
    let exp = Experiment::from_str(&text, "test.toml", "test").unwrap();
    scenario_set(&exp.data, exp.seed, SetKind::Test).unwrap()
}

/// The steps at which some robot's target changes.
fn switch_steps(sc: &Scenario) -> Vec<usize> {
    (1..sc.reference.len())
        .filter(|&t| sc.reference_at(t) != sc.reference_at(t - 1))
        .collect()
}

#[test]
fn reconstruction_is_exact_across_reference_switches() {
    let plant = Robots::paper(3);
    // The same plant as a separate object, so that the model's step is evaluated (with the
    // reference of the step) instead of reused from the plant's.
    let model = plant.clone();
    let loss = loss(0.5);
    let mut rng = Rng::seed_from_u64(3);
    let horizon = 120;
    let mut scenarios = waypoint_scenarios("switch_range = [10, 30]", 4, 3);
    for sc in &mut scenarios {
        assert!(switch_steps(sc).len() >= 4, "too few switches to test");
        sc.disturbances = (0..horizon)
            .map(|_| (0..12).map(|_| 0.3 * rng.normal()).collect())
            .collect();
    }
    let (mut x_prev, mut v_prev) = (vec![0.0; 12], vec![0.0; plant.controller_dim()]);
    let (mut xn, mut vn) = (vec![0.0; 12], vec![0.0; plant.controller_dim()]);
    let mut off_by_one = 0.0f64;
    for variant in [Variant::Rpb, Variant::Bpb] {
        let ctrl = Controller::random(&spec(variant, 0.5), 12, 6, &mut rng);
        let compiled = ctrl.compile();
        for (label, separate) in [("model = plant", false), ("separate model", true)] {
            for sc in &scenarios {
                let mut tr = Trajectory::default();
                if separate {
                    let cl = ClosedLoop {
                        plant: &plant,
                        model: &model,
                        controller: &compiled,
                        loss: &loss,
                    };
                    cl.simulate(sc, horizon, Some(&mut tr));
                } else {
                    let cl = ClosedLoop {
                        plant: &plant,
                        model: &plant,
                        controller: &compiled,
                        loss: &loss,
                    };
                    cl.simulate(sc, horizon, Some(&mut tr));
                }
                for t in 0..horizon {
                    let w = sc.disturbance_at(t).unwrap();
                    let scale = tr.x_at(t).iter().fold(1.0f64, |m, v| m.max(v.abs()));
                    for (a, b) in tr.w_hat_at(t).iter().zip(w) {
                        assert!(
                            (a - b).abs() <= 4.0 * f64::EPSILON * scale,
                            "{variant} {label} t={t}: ŵ {a} vs w {b}"
                        );
                    }
                }
                // What a reconstruction with the previous step's reference would give: it
                // differs at the switches (so the check above can fail).
                for t in switch_steps(sc).into_iter().filter(|&t| t < horizon) {
                    x_prev.copy_from_slice(tr.x_at(t - 1));
                    v_prev
                        .copy_from_slice(&tr.v[(t - 1) * tr.controller_dim..t * tr.controller_dim]);
                    plant.step(
                        &x_prev,
                        &v_prev,
                        tr.delta_at(t - 1),
                        sc.reference_at(t - 1),
                        &mut xn,
                        &mut vn,
                    );
                    let w = sc.disturbance_at(t).unwrap();
                    for i in 0..12 {
                        off_by_one = off_by_one.max((tr.x_at(t)[i] - xn[i] - w[i]).abs());
                    }
                }
            }
        }
    }
    assert!(
        off_by_one > 1e-2,
        "the previous reference reconstructs as well ({off_by_one:.2e}): the switches test nothing"
    );
}

/// Theorem 1 with changing references: untrained controllers with large parameters, three
/// targets per robot switching at random times, disturbances that stop; after the last switch
/// the offset and the tracking error vanish, and the evaluation's metrics say so.
#[test]
fn tracking_holds_after_the_last_switch_for_random_untrained_controllers() {
    let plant = Robots::paper(3);
    let loss = loss(0.5);
    let horizon = 4000;
    let settings = EvalSettings {
        target_tolerance: 1e-3,
        time_step: 0.05,
    };
    for draw in 0..12u64 {
        let mut rng = Rng::seed_from_u64(500 + draw);
        let variant = if draw % 3 == 2 {
            Variant::Bpb
        } else {
            Variant::Rpb
        };
        let std = 1.0 + 2.0 * rng.uniform();
        let ctrl = Controller::random(&spec(variant, std), 12, 6, &mut rng);
        let mut scenarios = waypoint_scenarios("switch_range = [50, 400]", 3, 100 + draw);
        for sc in &mut scenarios {
            let active = 20 + rng.below(200);
            sc.disturbances = (0..active)
                .map(|_| (0..12).map(|_| 0.3 * rng.normal()).collect())
                .collect();
            let last = *switch_steps(sc).last().unwrap();
            assert!(last < horizon / 2, "switch at {last}");
        }
        let (m, trs) = evaluate_plant(
            &plant,
            &plant,
            &ctrl,
            &loss,
            &scenarios,
            100,
            horizon,
            scenarios.len(),
            &settings,
        );
        for (sc, tr) in scenarios.iter().zip(&trs) {
            let last = *switch_steps(sc).last().unwrap();
            let peak_after = (last..horizon)
                .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
                .fold(0.0f64, f64::max);
            let peak = (0..horizon)
                .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
                .fold(0.0f64, f64::max);
            assert!(peak > 1e-2, "draw {draw}: the controller never acted");
            let t_end = horizon - 1;
            let delta_end = rpb::core::linalg::norm2(tr.delta_at(t_end));
            let err_end = (0..6)
                .map(|i| (tr.r_at(t_end)[i] - tr.x_at(t_end)[plant.tracked()[i]]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                delta_end < 1e-6 * peak.max(1.0) && err_end < 1e-6,
                "{variant} draw {draw}: |δ_T| {delta_end:.3e} (peak {peak:.3e}, after the last switch {peak_after:.3e}), |e_T| {err_end:.3e}"
            );
        }
        // Six switches per rollout (three robots, two each), all settled at the end.
        assert_eq!(m.reference_switches, Some(6.0), "{m:?}");
        assert!(m.max_extended_tracking_error.unwrap() < 1e-6, "{m:?}");
        assert_eq!(m.settled_fraction, Some(1.0));
        assert!(m.segment_settled_fraction.unwrap() > 0.0);
    }
}

#[test]
fn the_base_controller_settles_every_segment_and_constant_references_have_no_segments() {
    let plant = Robots::paper(3);
    let loss = loss(0.5);
    let settings = EvalSettings {
        target_tolerance: 0.05,
        time_step: 0.05,
    };
    // Switches long after the base controller has settled: every segment settles, and the
    // settling times are measured from each segment's start.
    let scenarios = waypoint_scenarios("switch_steps = [300, 600]", 5, 1);
    let (m, _) = evaluate_plant(
        &plant,
        &plant,
        &Controller::base(),
        &loss,
        &scenarios,
        100,
        900,
        0,
        &settings,
    );
    assert_eq!(m.reference_switches, Some(6.0));
    assert_eq!(m.segment_settled_fraction, Some(1.0));
    assert!((m.mean_last_switch_time.unwrap() - 30.0).abs() < 1e-9);
    let seg = m.mean_segment_settling_time.unwrap();
    assert!(seg > 0.0 && seg < 15.0, "{seg}");
    // The whole-horizon settling time is after the last switch.
    assert!(m.mean_settling_time.unwrap() > 30.0);
    let json = serde_json::to_value(&m).unwrap();
    assert!(json.get("segment_settled_fraction").is_some());
    let constant: Vec<Scenario> = scenarios
        .iter()
        .map(|sc| Scenario::constant(sc.x0.clone(), sc.reference_at(0).to_vec()))
        .collect();
    let (m, _) = evaluate_plant(
        &plant,
        &plant,
        &Controller::base(),
        &loss,
        &constant,
        100,
        400,
        0,
        &settings,
    );
    let json = serde_json::to_value(&m).unwrap();
    for key in [
        "reference_switches",
        "mean_last_switch_time",
        "segment_settled_fraction",
        "mean_segment_settling_time",
    ] {
        assert!(json.get(key).is_none(), "{key}");
        assert!(m.rows().iter().all(|(k, _)| *k != key), "{key}");
    }
}

/// Central differences of the batch loss against the BPTT gradient on `params` (all if
/// `None`); returns the worst relative error.
fn check_gradient<P: Plant>(
    plant: &P,
    model: &Robots,
    ctrl: &Controller,
    loss: &LossConfig,
    scenarios: &[Scenario],
    horizon: usize,
    params: Option<Vec<usize>>,
) -> f64 {
    let compiled = ctrl.compile();
    let cl = ClosedLoop {
        plant,
        model,
        controller: &compiled,
        loss,
    };
    let bg = cl.batch_gradient(ctrl, scenarios, horizon);
    let theta = ctrl.flat_params();
    let loss_at = |p: &[f64]| {
        let c = ctrl.with_flat_params(p);
        let comp = c.compile();
        let cl = ClosedLoop {
            plant,
            model,
            controller: &comp,
            loss,
        };
        cl.batch_loss(scenarios, horizon).terms.total()
    };
    let scale = bg.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    assert!(scale > 0.0);
    let h = 1e-6;
    let mut worst = 0.0f64;
    for i in params.unwrap_or_else(|| (0..theta.len()).collect()) {
        let mut p = theta.clone();
        p[i] += h;
        let fp = loss_at(&p);
        p[i] -= 2.0 * h;
        let fm = loss_at(&p);
        let fd = (fp - fm) / (2.0 * h);
        let err = (fd - bg.grad[i]).abs() / fd.abs().max(1e-3 * scale);
        assert!(err < 1e-5, "param {i}: fd {fd} vs bptt {}", bg.grad[i]);
        worst = worst.max(err);
    }
    worst
}

#[test]
fn gradient_through_reference_switches_matches_central_differences() {
    let model = Robots::paper(3);
    // A mismatched true plant: ŵ depends on the model's step, fed the switching reference.
    let plant = model.with_physics(RobotPhysics {
        mass: 1.3,
        b2: 0.25,
        ..RobotPhysics::PAPER
    });
    let loss = loss(1.0);
    let horizon = 24;
    let scenarios = waypoint_scenarios("switch_range = [4, 9]", 2, 9);
    for sc in &scenarios {
        let switches = switch_steps(sc);
        assert!(
            switches.len() >= 4 && *switches.last().unwrap() < horizon,
            "{switches:?}"
        );
    }
    for variant in [Variant::Rpb, Variant::Bpb] {
        let mut rng = Rng::seed_from_u64(21);
        let ctrl = Controller::random(&spec(variant, 0.3), 12, 6, &mut rng);
        let worst = check_gradient(&plant, &model, &ctrl, &loss, &scenarios, horizon, None);
        eprintln!("{variant} through switches: worst relative error {worst:.2e}");
    }
}

/// The swap of configs/swap12.toml: twelve robots on a circle, each going to the opposite
/// start.
fn swap_scenario(rng: &mut Rng) -> Scenario {
    let p = |i: usize| {
        let a = std::f64::consts::TAU * i as f64 / 12.0;
        [3.0 * a.cos(), 3.0 * a.sin()]
    };
    let mut x0 = Vec::new();
    let mut r = Vec::new();
    for i in 0..12 {
        let (s, t) = (p(i), p((i + 6) % 12));
        x0.extend([
            s[0] + 0.1 * rng.normal(),
            s[1] + 0.1 * rng.normal(),
            0.0,
            0.0,
        ]);
        r.extend(t);
    }
    Scenario::constant(x0, r)
}

#[test]
fn the_twelve_robot_plant_passes_the_vjp_check_and_its_rollout_gradient_is_exact() {
    let plant = Robots::paper(12);
    let report = check_vjp(
        &plant,
        &VjpCheck {
            points: 6,
            scale: 2.0,
            ..VjpCheck::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(plant.state_dim(), 48);
    assert!(report.worst_relative_error < 1e-7, "{report:?}");
    // The rollout over the swap, long enough for the robots to meet in the middle (66 pairs
    // in the collision term), on 40 random parameters.
    let mut rng = Rng::seed_from_u64(12);
    let ctrl = Controller::random(&spec(Variant::Rpb, 0.3), 48, 24, &mut rng);
    let scenarios: Vec<Scenario> = (0..2).map(|_| swap_scenario(&mut rng)).collect();
    let loss = LossConfig {
        obstacles: Vec::new(),
        alpha_obst: None,
        ..loss(0.5)
    };
    let horizon = 40;
    let compiled = ctrl.compile();
    let cl = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let s = cl.batch_loss(&scenarios, horizon);
    assert!(s.terms.collision > 0.0 && s.collisions > 0, "{s:?}");
    let n = ctrl.flat_params().len();
    let params: Vec<usize> = (0..40).map(|_| rng.below(n)).collect();
    let worst = check_gradient(
        &plant,
        &plant,
        &ctrl,
        &loss,
        &scenarios,
        horizon,
        Some(params),
    );
    eprintln!("12 robots: worst relative error {worst:.2e} on 40 of {n} parameters");
}
