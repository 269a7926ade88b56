use super::expr::{parse_equation, parse_expr};
use super::model::{ControllerEquations, Integrator, Model, ModelSpec};
use super::tape::{Fun, Graph};
use super::*;
use crate::core::plant::check::{VjpCheck, check_vjp};
use crate::core::plant::{PAPER_KI_AGENT, PAPER_KP_AGENT, Robots};
use crate::core::rng::Rng;

/// A model from text.
#[allow(clippy::too_many_arguments)]
pub(crate) fn model(
    states: &[&str],
    inputs: &[&str],
    params: &[(&str, f64)],
    equations: &[&str],
    outputs: &[&str],
    integrator: Integrator,
    substeps: usize,
    controller: Option<(&[&str], &[&str])>,
) -> Result<Model, Vec<model::ModelError>> {
    let spec = ModelSpec {
        states: states.iter().map(|s| s.to_string()).collect(),
        inputs: inputs.iter().map(|s| s.to_string()).collect(),
        params: params.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        equations: equations
            .iter()
            .map(|e| parse_equation(e).unwrap())
            .collect(),
        outputs: outputs.iter().map(|e| parse_expr(e).unwrap()).collect(),
        integrator,
        substeps,
        controller: controller.map(|(s, e)| ControllerEquations {
            states: s.iter().map(|x| x.to_string()).collect(),
            equations: e.iter().map(|x| parse_equation(x).unwrap()).collect(),
        }),
        source: equations.iter().map(|s| s.to_string()).collect(),
    };
    Model::new(&spec)
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The paper's robots written as equations, `agents` of them, with the paper's gains.
pub(crate) fn robots_as_equations(agents: usize) -> EquationsPlant {
    let mut states = Vec::new();
    let mut inputs = Vec::new();
    let mut eqs = Vec::new();
    let mut outputs = Vec::new();
    for a in 1..=agents {
        for s in ["px", "py", "qx", "qy"] {
            states.push(format!("{s}{a}"));
        }
        for s in ["ux", "uy"] {
            inputs.push(format!("{s}{a}"));
        }
        for ax in ["x", "y"] {
            eqs.push(format!("p{ax}{a}⁺ = p{ax}{a} + h*q{ax}{a}"));
            eqs.push(format!(
                "q{ax}{a}⁺ = q{ax}{a} + h*(-k/m*p{ax}{a} - b/m*q{ax}{a}) - h*b2/m*tanh(q{ax}{a}) + h/m*u{ax}{a}"
            ));
            outputs.push(format!("p{ax}{a}"));
        }
    }
    let m = model(
        &refs(&states),
        &refs(&inputs),
        &[("m", 1.0), ("k", 1.0), ("b", 1.0), ("b2", 0.1)],
        &refs(&eqs),
        &refs(&outputs),
        Integrator::Euler,
        1,
        None,
    )
    .unwrap();
    let (kp, ki) = Robots::tile_agent_gains(agents, &PAPER_KP_AGENT, &PAPER_KI_AGENT);
    let velocities = (0..agents).flat_map(|i| [4 * i + 2, 4 * i + 3]).collect();
    EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![
                ("m".into(), 1.0),
                ("k".into(), 1.0),
                ("b".into(), 1.0),
                ("b2".into(), 0.1),
            ],
            h: 0.05,
            velocities,
            x_op: None,
            u_op: None,
        },
        Some(&GainDesign::Explicit { k: kp, k_i: ki }),
    )
    .unwrap()
}

#[test]
fn the_robots_as_equations_step_like_the_built_in_robots_bit_for_bit() {
    for agents in [1, 2, 3] {
        let eq = robots_as_equations(agents);
        let robots = Robots::paper(agents);
        let (nx, nr) = (4 * agents, 2 * agents);
        let mut rng = Rng::seed_from_u64(3);
        for _ in 0..50 {
            let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| 3.0 * rng.normal()).collect() };
            let (x, v, d, r) = (rand(nx), rand(nr), rand(nr), rand(nr));
            let (mut x1, mut v1, mut x2, mut v2) =
                (vec![0.0; nx], vec![0.0; nr], vec![0.0; nx], vec![0.0; nr]);
            eq.step(&x, &v, &d, &r, &mut x1, &mut v1);
            robots.step(&x, &v, &d, &r, &mut x2, &mut v2);
            assert_eq!((&x1, &v1), (&x2, &v2), "{agents} agents");
            // The VJP adds into the cotangents it is given: start from zero and from others.
            let (cx, cv) = (rand(nx), rand(nr));
            for seeds in [
                (vec![0.0; nx], vec![0.0; nr], vec![0.0; nr]),
                (rand(nx), rand(nr), rand(nr)),
            ] {
                let (mut g1, mut h1, mut d1) = seeds.clone();
                let (mut g2, mut h2, mut d2) = seeds;
                eq.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut g1, &mut h1, &mut d1);
                robots.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut g2, &mut h2, &mut d2);
                assert_eq!((&g1, &h1, &d1), (&g2, &h2, &d2), "{agents} agents");
            }
        }
    }
}

/// The lockstep step and VJP (what training runs) give the built-in robots' bits too, on
/// every lane.
#[test]
fn the_robots_as_equations_step_and_differentiate_lanes_like_the_built_in_robots() {
    use crate::core::lanes::{Lane, lanes, lanes_mut};
    const L: usize = 8;
    /// (x, v) ↦ (x⁺, v⁺), then the VJP adding into (gx, gv, gδ).
    type StepAndVjp<'a> = dyn Fn(
            &[Lane<L>],
            &[Lane<L>],
            &mut [Lane<L>],
            &mut [Lane<L>],
            &mut [Lane<L>],
            &mut [Lane<L>],
            &mut [Lane<L>],
        ) + 'a;
    for agents in [1, 2, 3] {
        let eq = robots_as_equations(agents);
        assert!(eq.vjp.is_some(), "the preaccumulated VJP");
        let robots = Robots::paper(agents);
        let (nx, nr) = (4 * agents, 2 * agents);
        let mut rng = Rng::seed_from_u64(4);
        for _ in 0..20 {
            let mut rand =
                |n: usize| -> Vec<f64> { (0..n * L).map(|_| 3.0 * rng.normal()).collect() };
            let (x, v, d, r) = (rand(nx), rand(nr), rand(nr), rand(nr));
            let (cx, cv) = (rand(nx), rand(nr));
            let (sx, sv, sd) = (rand(nx), rand(nr), rand(nr));
            let run = |p: &StepAndVjp<'_>| {
                let (mut xn, mut vn) = (vec![0.0; nx * L], vec![0.0; nr * L]);
                let (mut gx, mut gv, mut gd) = (sx.clone(), sv.clone(), sd.clone());
                p(
                    lanes(&x),
                    lanes(&v),
                    lanes_mut(&mut xn),
                    lanes_mut(&mut vn),
                    lanes_mut(&mut gx),
                    lanes_mut(&mut gv),
                    lanes_mut(&mut gd),
                );
                (xn, vn, gx, gv, gd)
            };
            let a = run(&|x, v, xn, vn, gx, gv, gd| {
                let mut rec = vec![[0.0; L]; eq.record_len()];
                eq.step_lanes(x, v, lanes(&d), lanes(&r), xn, vn, &mut rec);
                eq.step_vjp_lanes(
                    x,
                    v,
                    lanes(&d),
                    lanes(&r),
                    &rec,
                    lanes(&cx),
                    lanes(&cv),
                    gx,
                    gv,
                    gd,
                );
            });
            let b = run(&|x, v, xn, vn, gx, gv, gd| {
                let mut rec = vec![[0.0; L]; robots.record_len()];
                robots.step_lanes(x, v, lanes(&d), lanes(&r), xn, vn, &mut rec);
                robots.step_vjp_lanes(
                    x,
                    v,
                    lanes(&d),
                    lanes(&r),
                    &rec,
                    lanes(&cx),
                    lanes(&cv),
                    gx,
                    gv,
                    gd,
                );
            });
            assert_eq!(a, b, "{agents} agents");
        }
    }
}

#[test]
fn the_robots_as_equations_pass_the_vjp_check() {
    let r = check_vjp(&robots_as_equations(2), &VjpCheck::default()).unwrap();
    assert!(r.worst_relative_error < 1e-7, "{r:?}");
}

/// Every function's derivative (the tape's reverse sweep, and the derived partials of
/// [`Graph::tangents`] that the preaccumulated VJP uses) against central differences, at
/// points inside its domain, with the lanes giving the one-lane bits.
#[test]
fn every_function_has_the_derivative_of_central_differences() {
    let unary = [
        (Fun::Sin, 0.7),
        (Fun::Cos, 0.7),
        (Fun::Tan, 0.4),
        (Fun::Asin, 0.3),
        (Fun::Acos, -0.4),
        (Fun::Atan, 1.3),
        (Fun::Sinh, 0.8),
        (Fun::Cosh, -0.8),
        (Fun::Tanh, 0.6),
        (Fun::Exp, 0.9),
        (Fun::Expm1, 0.2),
        (Fun::Log, 1.7),
        (Fun::Log1p, 0.5),
        (Fun::Log10, 2.5),
        (Fun::Sqrt, 2.2),
        (Fun::Abs, -1.3),
        (Fun::Sigmoid, 0.3),
        (Fun::Softplus, -0.6),
        (Fun::Neg, 0.4),
    ];
    let mut worst = 0.0f64;
    let mut check = |build: &dyn Fn(&mut Graph, &[Id]) -> Id, point: &[f64], name: &str| {
        let mut g = Graph::new(point.len());
        let ins: Vec<Id> = (0..point.len()).map(|i| g.input(i)).collect();
        let out = build(&mut g, &ins);
        let t = g.compile(&[out]);
        let value = |p: &[f64]| {
            let mut v = vec![[0.0]; t.slots()];
            for (s, x) in v.iter_mut().zip(p) {
                *s = [*x];
            }
            t.forward(&mut v);
            v[t.outputs()[0] as usize][0]
        };
        let mut v = vec![[0.0]; t.slots()];
        for (s, x) in v.iter_mut().zip(point) {
            *s = [*x];
        }
        t.forward(&mut v);
        let mut adj = vec![[0.0]; t.slots()];
        adj[t.outputs()[0] as usize][0] += 1.0;
        t.backward(&v, &mut adj);
        for j in 0..point.len() {
            let h = 1e-6 * (1.0 + point[j].abs());
            let (mut p, mut m) = (point.to_vec(), point.to_vec());
            p[j] += h;
            m[j] -= h;
            let central = (value(&p) - value(&m)) / (2.0 * h);
            let e = (adj[j][0] - central).abs() / (1.0 + central.abs());
            worst = worst.max(e);
            assert!(e < 1e-8, "{name} d/d{j}: {} vs {central}", adj[j][0]);
            // The forward-mode partial, compiled and run.
            let mut gt = g.clone();
            match gt.tangents(&ins, &[out]) {
                Some(tan) => {
                    let d = tan[0]
                        .iter()
                        .find(|(w, _)| *w == j)
                        .map(|&(_, d)| d)
                        .unwrap_or_else(|| gt.constant(0.0));
                    let td = gt.compile(&[d]);
                    let mut v = vec![[0.0]; td.slots()];
                    for (s, x) in v.iter_mut().zip(point) {
                        *s = [*x];
                    }
                    td.forward(&mut v);
                    let got = v[td.outputs()[0] as usize][0];
                    let e = (got - central).abs() / (1.0 + central.abs());
                    worst = worst.max(e);
                    assert!(e < 1e-8, "{name} tangent d/d{j}: {got} vs {central}");
                }
                None => assert!(
                    ["Min", "Max", "Pow", "min(x, c)", "max(x, c)"].contains(&name),
                    "{name} has no tangent"
                ),
            }
        }
        // Four lanes give each lane the one-lane bits.
        let mut v4 = vec![[0.0; 4]; t.slots()];
        for (s, x) in v4.iter_mut().zip(point) {
            *s = std::array::from_fn(|q| x * (1.0 + 0.01 * q as f64));
        }
        t.forward(&mut v4);
        for q in 0..4 {
            let pq: Vec<f64> = point.iter().map(|x| x * (1.0 + 0.01 * q as f64)).collect();
            assert_eq!(
                v4[t.outputs()[0] as usize][q].to_bits(),
                value(&pq).to_bits(),
                "{name} lane {q}"
            );
        }
    };
    for (f, x) in unary {
        check(&|g, i| g.apply(f, &[i[0]]), &[x], &format!("{f:?}"));
    }
    for (f, p) in [
        (Fun::Add, [0.3, -1.2]),
        (Fun::Sub, [0.3, -1.2]),
        (Fun::Mul, [0.3, -1.2]),
        (Fun::Div, [0.3, -1.2]),
        (Fun::Pow, [1.3, 2.7]),
        (Fun::Min, [0.3, -1.2]),
        (Fun::Max, [0.3, -1.2]),
        (Fun::Atan2, [0.3, -1.2]),
        (Fun::Hypot, [0.3, -1.2]),
    ] {
        check(&|g, i| g.apply(f, &[i[0], i[1]]), &p, &format!("{f:?}"));
    }
    check(&|g, i| g.fma(i[0], i[1], i[2]), &[0.3, -1.2, 0.7], "fma");
    // The forms with a constant folded into the instruction.
    for (name, c) in [
        ("x+c", 0),
        ("c-x", 1),
        ("c/x", 2),
        ("x^3", 3),
        ("x^-2", 4),
        ("x^2.5", 5),
        ("min(x, c)", 6),
        ("max(x, c)", 7),
        ("k x + y", 8),
        ("x*x", 9),
    ] {
        check(
            &move |g: &mut Graph, i: &[Id]| {
                let k = g.constant(0.8);
                match c {
                    0 => g.add(i[0], k),
                    1 => g.sub(k, i[0]),
                    2 => g.div(k, i[0]),
                    3 => {
                        let e = g.constant(3.0);
                        g.apply(Fun::Pow, &[i[0], e])
                    }
                    4 => {
                        let e = g.constant(-2.0);
                        g.apply(Fun::Pow, &[i[0], e])
                    }
                    5 => {
                        let e = g.constant(2.5);
                        g.apply(Fun::Pow, &[i[0], e])
                    }
                    6 => g.apply(Fun::Min, &[i[0], k]),
                    7 => g.apply(Fun::Max, &[i[0], k]),
                    8 => g.fma(k, i[0], i[1]),
                    _ => g.mul(i[0], i[0]),
                }
            },
            &[1.3, 0.4],
            name,
        );
    }
    assert!(worst < 1e-8, "{worst}");
}

/// A cart-pole (continuous time, RK4) whose upright position an LQR design stabilises: the
/// design, the check of its loop and the VJP.
pub(crate) fn cart_pole(integrator: Integrator, substeps: usize) -> EquationsPlant {
    let m = model(
        &["p", "theta", "v", "omega"],
        &["F"],
        &[("M", 1.0), ("mp", 0.1), ("l", 0.5), ("g", 9.81)],
        &[
            "s = sin(theta)",
            "c = cos(theta)",
            "den = M + mp*s^2",
            "dp/dt = v",
            "dtheta/dt = omega",
            "dv/dt = (F + mp*s*(l*omega^2 - g*c)) / den",
            "domega/dt = (-F*c - mp*l*omega^2*c*s + (M + mp)*g*s) / (l*den)",
        ],
        &["p"],
        integrator,
        substeps,
        None,
    )
    .unwrap();
    EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![
                ("M".into(), 1.0),
                ("mp".into(), 0.1),
                ("l".into(), 0.5),
                ("g".into(), 9.81),
            ],
            h: 0.02,
            velocities: vec![2, 3],
            x_op: None,
            u_op: None,
        },
        Some(&GainDesign::Lqr {
            q: Matrix::from_fn(5, 5, |i, j| {
                if i == j {
                    [10.0, 10.0, 1.0, 1.0, 1.0][i]
                } else {
                    0.0
                }
            }),
            r: Matrix::identity(1),
        }),
    )
    .unwrap()
}

#[test]
fn a_cart_pole_is_stabilised_upright_and_passes_the_vjp_check() {
    for (integrator, substeps) in [(Integrator::Rk4, 2), (Integrator::Euler, 4)] {
        let plant = cart_pole(integrator, substeps);
        let r = check_vjp(
            &plant,
            &VjpCheck {
                scale: 0.3,
                ..VjpCheck::default()
            },
        )
        .unwrap();
        assert!(r.worst_relative_error < 1e-7, "{r:?}");
        // From a tilt of 0.1 rad the loop brings the cart to the reference with the pole up.
        let (mut x, mut v) = (vec![0.0, 0.1, 0.0, 0.0], vec![0.0]);
        let (mut xn, mut vn) = (vec![0.0; 4], vec![0.0]);
        for _ in 0..3000 {
            plant.step(&x, &v, &[0.0], &[0.5], &mut xn, &mut vn);
            std::mem::swap(&mut x, &mut xn);
            std::mem::swap(&mut v, &mut vn);
        }
        assert!((x[0] - 0.5).abs() < 1e-6 && x[1].abs() < 1e-6, "{x:?}");
    }
}

#[test]
fn rk4_integrates_a_linear_system_to_fourth_order() {
    // dx/dt = -x (the input unused but tracked through an integrator on y = x … here only
    // the plant's step matters): one RK4 step of h is the degree-4 Taylor polynomial of e^{-h}.
    let m = model(
        &["x"],
        &["u"],
        &[],
        &["dx/dt = -x + u"],
        &["x"],
        Integrator::Rk4,
        1,
        None,
    )
    .unwrap();
    let plant = EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![],
            h: 0.1,
            velocities: vec![],
            x_op: None,
            u_op: None,
        },
        Some(&GainDesign::Explicit {
            k: Matrix::zeros(1, 1),
            k_i: Matrix::from_row_major(1, 1, vec![-0.5]),
        }),
    )
    .unwrap();
    let tape = plant.build_plant();
    let mut v = vec![[0.0]; tape.slots()];
    v[0] = [1.0];
    tape.forward(&mut v);
    let h: f64 = 0.1;
    let taylor = 1.0 - h + h * h / 2.0 - h.powi(3) / 6.0 + h.powi(4) / 24.0;
    assert!((v[tape.outputs()[0] as usize][0] - taylor).abs() < 1e-15);
}

#[test]
fn a_loop_that_does_not_track_is_refused_with_the_reason() {
    // No integral action on the output: x⁺ = 0.5 x + u, u from equations without a state
    // that integrates the error.
    let m = model(
        &["x"],
        &["u"],
        &[],
        &["x⁺ = 0.5*x + u"],
        &["x"],
        Integrator::Euler,
        1,
        Some((&["z"], &["z⁺ = 0.5*z", "u = 0.2*(r + δ - x)"])),
    )
    .unwrap();
    let e = EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![],
            h: 1.0,
            velocities: vec![],
            x_op: None,
            u_op: None,
        },
        None,
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Untrackable, "{e}");
    assert!(e.message.contains("does not track"), "{e}");
    // Unstable: gains that push the pole out.
    let m = model(
        &["x"],
        &["u"],
        &[],
        &["x⁺ = 1.2*x + u"],
        &["x"],
        Integrator::Euler,
        1,
        None,
    )
    .unwrap();
    let e = EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![],
            h: 1.0,
            velocities: vec![],
            x_op: None,
            u_op: None,
        },
        Some(&GainDesign::Explicit {
            k: Matrix::zeros(1, 1),
            k_i: Matrix::from_row_major(1, 1, vec![0.1]),
        }),
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Unstable, "{e}");
    assert!(e.message.contains("spectral radius"), "{e}");
}

#[test]
fn a_controller_written_as_equations_tracks_and_is_differentiated() {
    let m = model(
        &["x"],
        &["u"],
        &[("a", 0.9)],
        &["x⁺ = a*x + 0.1*tanh(u)"],
        &["x"],
        Integrator::Euler,
        1,
        Some((
            &["z"],
            &["e = r + δ - y", "z⁺ = z + e", "u = -2*x + 0.8*z⁺"],
        )),
    )
    .unwrap();
    let plant = EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![("a".into(), 0.9)],
            h: 1.0,
            velocities: vec![],
            x_op: None,
            u_op: None,
        },
        None,
    )
    .unwrap();
    let r = check_vjp(&plant, &VjpCheck::default()).unwrap();
    assert!(r.worst_relative_error < 1e-7, "{r:?}");
}

#[test]
fn a_parameter_change_changes_the_step_as_the_equations_say() {
    let plant = robots_as_equations(1);
    let heavier = plant.with_params(&[("m", 1.3)]);
    let x = [0.2, -0.1, 0.5, 0.3];
    let (v, d, r) = ([0.1, 0.2], [0.0, 0.0], [1.0, 1.0]);
    let (mut a, mut va, mut b, mut vb) = ([0.0; 4], [0.0; 2], [0.0; 4], [0.0; 2]);
    plant.step(&x, &v, &d, &r, &mut a, &mut va);
    heavier.step(&x, &v, &d, &r, &mut b, &mut vb);
    let mut reference = Robots::paper(1).with_physics(crate::core::plant::RobotPhysics {
        mass: 1.3,
        ..crate::core::plant::RobotPhysics::PAPER
    });
    let (mut c, mut vc) = ([0.0; 4], [0.0; 2]);
    reference.step(&x, &v, &d, &r, &mut c, &mut vc);
    assert_eq!(b, c);
    assert_ne!(a, b);
    assert_eq!(a[0], b[0]); // the position's step does not involve the mass
    reference = Robots::paper(1);
    reference.step(&x, &v, &d, &r, &mut c, &mut vc);
    assert_eq!(a, c);
}

/// A discrete-time cart-pole (Euler written out as x⁺ = …) whose output is an expression of
/// the states: its preaccumulated VJP passes the VJP check and agrees with the step tape's
/// reverse sweep to rounding, from zero and from other cotangents.
#[test]
fn a_discrete_plant_with_gains_has_the_preaccumulated_vjp_of_the_reverse_sweep() {
    let m = model(
        &["p", "theta", "v", "omega"],
        &["F"],
        &[("M", 1.0), ("mp", 0.1), ("l", 0.5), ("g", 9.81)],
        &[
            "s = sin(theta)",
            "c = cos(theta)",
            "den = M + mp*s^2",
            "p⁺ = p + h*v",
            "theta⁺ = theta + h*omega",
            "v⁺ = v + h*(F + mp*s*(l*omega^2 - g*c)) / den",
            "omega⁺ = omega + h*(-F*c - mp*l*omega^2*c*s + (M + mp)*g*s) / (l*den)",
        ],
        &["p + 0.1*tanh(theta)"],
        Integrator::Euler,
        1,
        None,
    )
    .unwrap();
    let plant = EquationsPlant::new(
        Arc::new(m),
        &PlantOptions {
            params: vec![
                ("M".into(), 1.0),
                ("mp".into(), 0.1),
                ("l".into(), 0.5),
                ("g".into(), 9.81),
            ],
            h: 0.02,
            velocities: vec![2, 3],
            x_op: Some(vec![0.2, 0.0, 0.0, 0.0]),
            u_op: None,
        },
        Some(&GainDesign::Lqr {
            q: Matrix::from_fn(5, 5, |i, j| {
                if i == j {
                    [10.0, 10.0, 1.0, 1.0, 1.0][i]
                } else {
                    0.0
                }
            }),
            r: Matrix::identity(1),
        }),
    )
    .unwrap();
    assert!(plant.vjp.is_some() && plant.tracked.is_empty());
    let r = check_vjp(&plant, &VjpCheck::default()).unwrap();
    assert!(r.worst_relative_error < 1e-7, "{r:?}");
    let mut rng = Rng::seed_from_u64(8);
    for _ in 0..20 {
        let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| 0.5 * rng.normal()).collect() };
        let (x, v, d, r) = (rand(4), rand(1), rand(1), rand(1));
        let (cx, cv) = (rand(4), rand(1));
        let seeds = (rand(4), rand(1), rand(1));
        let (mut g1, mut h1, mut d1) = seeds.clone();
        let (mut g2, mut h2, mut d2) = seeds;
        plant.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut g1, &mut h1, &mut d1);
        tape_step_vjp_lanes::<1>(
            &plant.step,
            [lanes(&x), lanes(&v), lanes(&d), lanes(&r)],
            [lanes(&cx), lanes(&cv)],
            lanes_mut(&mut g2),
            lanes_mut(&mut h2),
            lanes_mut(&mut d2),
        );
        for (a, b) in g1
            .iter()
            .chain(&h1)
            .chain(&d1)
            .zip(g2.iter().chain(&h2).chain(&d2))
        {
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }
}
