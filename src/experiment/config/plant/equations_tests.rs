//! Equations configs: what they build, every refusal at its character, parameter changes,
//! and the shipped configs (the robots as equations against the built-in robots).

use crate::core::plant::check::{VjpCheck, check_vjp};
use crate::core::plant::{BuiltinPlant, Plant, Robots};
use crate::experiment::config::{ConfigError, Experiment, line_col, parse_mismatch};
use crate::experiment::scenario::{SetKind, scenario_set};

fn parse(text: &str) -> Result<Experiment, ConfigError> {
    Experiment::from_str(text, "test.toml", "test")
}

fn refused(text: &str) -> String {
    parse(text).unwrap_err().to_string()
}

fn has(msg: &str, needles: &[&str]) {
    for n in needles {
        assert!(msg.contains(n), "expected {n:?} in:\n{msg}");
    }
}

/// A damped mass on a spring, x = [p, v], the force F its input, p tracked.
fn mass(equations: &str, extra: &str) -> String {
    format!(
        "[plant]\nkind = \"equations\"\nh = 0.05\nstates = [\"p\", \"v\"]\ninputs = [\"F\"]\n\
         params = {{ m = 2.0, k = 1.0, b = 0.5 }}\noutputs = [\"p\"]\nvelocities = [1]\n\
         equations = [{equations}]\n{extra}"
    )
}

const GOOD: &str = "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m\"";

/// The 1-based column of `needle` (its first occurrence after `after`) on its line.
fn column_of(text: &str, after: &str, needle: &str) -> (usize, usize) {
    let start = text.find(after).unwrap();
    let at = start + text[start..].find(needle).unwrap();
    line_col(text, at)
}

#[test]
fn an_equations_plant_builds_with_lqr_gains_and_the_defaults_of_its_kind() {
    let e = parse(&mass(GOOD, "")).unwrap();
    let BuiltinPlant::Equations(p) = &e.plant else {
        panic!("{:?}", e.plant)
    };
    assert_eq!(
        (p.state_dim(), p.controller_dim(), p.reference_dim()),
        (2, 1, 1)
    );
    assert_eq!(p.tracked(), &[0]);
    assert_eq!(p.parameter_names(), ["b", "k", "m"]);
    has(
        &e.resolved_toml,
        &[
            "integrator = \"rk4\"",
            "substeps = 1",
            "gains = \"lqr\"",
            "Q = [",
        ],
    );
    let again = Experiment::from_str(&e.resolved_toml, "resolved.toml", "test").unwrap();
    assert_eq!(again.plant, e.plant);
    let r = check_vjp(&e.plant, &VjpCheck::default()).unwrap();
    assert!(r.worst_relative_error < 1e-7, "{r:?}");
}

#[test]
fn a_bad_expression_is_reported_at_its_character_with_what_was_expected() {
    let text = mass("\"dp/dt = v\", \"dv/dt = (F - k*p -* b*v)/m\"", "");
    let msg = refused(&text);
    let (l, c) = column_of(&text, "dv/dt", "-*");
    has(
        &msg,
        &[&format!(
            "test.toml:{l}:{}: plant.equations[1]: expected a number, a name, `-` or `(`, found `*`",
            c + 1
        )],
    );
    // An unclosed parenthesis, in a multi-line literal string.
    let text = mass("'''\ndp/dt = v''', \"dv/dt = (F - k*p\"", "");
    let msg = refused(&text);
    let (l, c) = column_of(&text, "dv/dt", "\"");
    has(
        &msg,
        &[
            &format!("test.toml:{l}:{c}"),
            "expected `)` to close the `(`",
        ],
    );
    let text = mass("\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m\"", "");
    let _ = parse(&text).unwrap();
}

#[test]
fn an_unknown_name_gets_did_you_mean_at_its_place() {
    let text = mass("\"dp/dt = v\", \"dv/dt = (F - k*p - b*vv)/mm\"", "");
    let msg = refused(&text);
    let (l, c) = column_of(&text, "dv/dt", "vv");
    has(
        &msg,
        &[
            &format!("test.toml:{l}:{c}: plant.equations[1]: unknown name `vv`"),
            "did you mean `v`?",
        ],
    );
    let msg = refused(&mass(
        "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + tanhh(p)\"",
        "",
    ));
    has(&msg, &["unknown function `tanhh`", "did you mean `tanh`?"]);
    let msg = refused(&mass(
        "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + atan2(p)\"",
        "",
    ));
    has(&msg, &["`atan2` takes 2 arguments, got 1"]);
    let msg = refused(&mass("\"dp/dt = v\", \"dw/dt = (F - k*p - b*v)/m\"", ""));
    has(&msg, &["`w` is not a state (the states: p, v)"]);
    // The plant's equations do not see the reference.
    let msg = refused(&mass(
        "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + r\"",
        "",
    ));
    has(&msg, &["`r` cannot be used here"]);
}

#[test]
fn wrong_counts_and_mixed_kinds_of_equations_are_refused() {
    let text = mass("\"dp/dt = v\"", "");
    let msg = refused(&text);
    let (l, c) = column_of(&text, "equations = [", "[");
    has(
        &msg,
        &[&format!(
            "test.toml:{l}:{c}: plant.equations: 1 state equation for 2 states: no equation for `v`"
        )],
    );
    let msg = refused(&mass(
        "\"dp/dt = v\", \"v⁺ = v + 0.05*(F - k*p - b*v)/m\"",
        "",
    ));
    has(
        &msg,
        &["is a discrete-time (x⁺ = …) equation, but equation 1 is continuous-time"],
    );
    let msg = refused(&mass("\"dp/dt = v\", \"dv/dt = F\", \"dv/dt = -v\"", ""));
    has(&msg, &["state `v` has a second equation"]);
    let msg = refused(&mass("\"p = v\", \"dv/dt = F\"", ""));
    has(&msg, &["`p` is a state: write dp/dt = …"]);
    let msg = refused(&mass(GOOD, "").replace("inputs = [\"F\"]", "inputs = [\"F\", \"v\"]"));
    has(&msg, &["input \"v\" is also the name of a state"]);
    let msg = refused(&mass(GOOD, "").replace("outputs = [\"p\"]", "outputs = [\"p\", \"F\"]"));
    has(
        &msg,
        &["`F` cannot be used here: the outputs y = h(x) depend on the states alone"],
    );
}

#[test]
fn a_division_by_zero_at_the_initial_state_is_caught_before_training() {
    let text = mass(
        "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + 0.1/(p - 1) + 0.1\"",
        "[data]\ninitial_state = [1.0, 0.0]\n",
    );
    let msg = refused(&text);
    let (l, c) = column_of(&text, "dv/dt", "0.1/");
    has(
        &msg,
        &[&format!(
            "test.toml:{l}:{c}: plant.equations[1]: a division by zero at the initial state"
        )],
    );
    let text = mass(
        "\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + sqrt(p - 2) - sqrt(p - 2)\"",
        "[base_controller]\nx_op = [3.0, 0.0]\n[data]\ninitial_state = [1.0, 0.0]\n",
    );
    has(&refused(&text), &["`sqrt(…)` is NaN at the initial state"]);
}

#[test]
fn a_plant_whose_base_loop_does_not_track_is_refused_with_the_reason() {
    // A controller without integral action: the DC gain from r to y is not 1.
    let text = mass(
        GOOD,
        "[base_controller]\ngains = \"equations\"\nstates = [\"z\"]\nequations = [\"z⁺ = 0.5*z\", \"F = 4*(r + δ - p) - 2*v\"]\n",
    );
    has(
        &refused(&text),
        &["base_controller.equations", "does not track"],
    );
    // With integral action it tracks, and the controller's VJP is derived too.
    let text = mass(
        GOOD,
        "[base_controller]\ngains = \"equations\"\nstates = [\"z\"]\nequations = [\"z⁺ = z + (r + δ - p)\", \"F = -4*p - 3*v + 0.1*z⁺\"]\n",
    );
    let e = parse(&text).unwrap();
    assert!(check_vjp(&e.plant, &VjpCheck::default()).is_ok());
    // Unstable given gains, and an untrackable output (a state no input moves).
    let text = mass(
        GOOD,
        "[base_controller]\nk_p = [[-5.0, 0.0]]\nk_i = [[-0.1]]\n",
    );
    has(
        &refused(&text),
        &["base_controller.k_p", "not Schur stable", "spectral radius"],
    );
    let text = mass("\"dp/dt = v\", \"dv/dt = -(k*p + b*v)/m + 0*F\"", "");
    has(&refused(&text), &["not trackable"]);
}

#[test]
fn parameter_changes_make_the_true_plant_and_a_family() {
    let text = mass(GOOD, "[true_plant.params]\nm_change = \"+30%\"\nb = 0.7\n");
    let e = parse(&text).unwrap();
    let truth = e.true_plant.as_ref().unwrap();
    assert_eq!(truth.parameter("m"), Some(2.0 * 1.3));
    assert_eq!(truth.parameter("b"), Some(0.7));
    assert_eq!(truth.parameter("k"), Some(1.0));
    // The true plant steps as the model with those values, and differently from the model.
    let BuiltinPlant::Equations(nominal) = &e.plant else {
        panic!()
    };
    let want = nominal.with_params(&[("m", 2.6), ("b", 0.7)]);
    let (x, v, d, r) = ([0.3, -0.2], [0.1], [0.0], [1.0]);
    let (mut a, mut va, mut b, mut vb, mut c, mut vc) =
        ([0.0; 2], [0.0], [0.0; 2], [0.0], [0.0; 2], [0.0]);
    truth.step(&x, &v, &d, &r, &mut a, &mut va);
    want.step(&x, &v, &d, &r, &mut b, &mut vb);
    e.plant.step(&x, &v, &d, &r, &mut c, &mut vc);
    assert_eq!((a, va), (b, vb));
    assert_ne!(a, c);
    assert_eq!(va, vc); // the base controller is the model's
    // The same change from the command line.
    let cli = parse_mismatch(&e.plant, None, "m=+30%,b=0.7").unwrap();
    assert_eq!(cli.parameter("m"), truth.parameter("m"));
    let msg = parse_mismatch(&e.plant, None, "mm=+30%").unwrap_err();
    has(
        &msg,
        &[
            "unknown constant of the equations plant",
            "did you mean \"m\"?",
        ],
    );
    // Refusals at their keys.
    let text = mass(GOOD, "[true_plant.params]\nmm_change = 0.3\n");
    has(
        &refused(&text),
        &[
            "true_plant.params.mm_change",
            "not a parameter",
            "did you mean `m`?",
        ],
    );
    let text = mass(GOOD, "[true_plant.params]\nm_change = \"lots\"\n");
    has(
        &refused(&text),
        &["true_plant.params.m_change: is \"lots\""],
    );
    // A family.
    let text = mass(
        GOOD,
        "[training.plant_family.params]\nm_change = [-0.3, 0.3]\n",
    );
    let e = parse(&text).unwrap();
    let f = e.training.plant_family.as_ref().unwrap();
    let names = e.plant.parameter_names();
    assert_eq!(
        f.ranges[names.iter().position(|n| n == "m").unwrap()],
        [-0.3, 0.3]
    );
    let drawn = f.draw(&e.plant, 1, 0, 0);
    let m = drawn.parameter("m").unwrap();
    assert!((m / 2.0 - 1.0).abs() <= 0.3 && m != 2.0, "{m}");
    let text = mass(GOOD, "[training.plant_family.params]\nm = [-0.3, 0.3]\n");
    has(
        &refused(&text),
        &["training.plant_family.params.m", "did you mean `m_change`?"],
    );
    let msg = refused("[true_plant.params]\nm_change = 0.3\n");
    has(
        &msg,
        &["true_plant.params: is a key of kind equations, not of kind robots"],
    );
}

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn config(name: &str) -> Experiment {
    let text = std::fs::read_to_string(root().join(format!("configs/{name}.toml"))).unwrap();
    Experiment::from_str(&text, name, name).unwrap()
}

#[test]
fn every_shipped_equations_config_passes_the_vjp_check() {
    let mut found = 0;
    for entry in std::fs::read_dir(root().join("configs")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        if !text.contains("kind = \"equations\"") {
            continue;
        }
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        let e = Experiment::from_str(&text, &name, &name).unwrap();
        for (what, plant) in std::iter::once(("model", &e.plant))
            .chain(e.true_plant.as_ref().map(|p| ("true plant", p)))
        {
            let r = check_vjp(
                plant,
                &VjpCheck {
                    scale: 0.3,
                    ..VjpCheck::default()
                },
            )
            .unwrap_or_else(|m| panic!("{name} ({what}): {m}"));
            assert!(r.worst_relative_error < 1e-6, "{name}: {r:?}");
        }
        found += 1;
    }
    assert!(found >= 4, "{found} equations configs");
}

/// The robots as equations: the same scenarios, bit-identical rollouts of the closed loop's
/// plant, and the built-in VJP to rounding.
#[test]
fn the_corridor_as_equations_is_the_corridor() {
    let eq = config("corridor_equations");
    let robots = config("corridor");
    for kind in [SetKind::Train, SetKind::Validation, SetKind::Test] {
        let a = scenario_set(&eq.data, eq.seed, kind).unwrap();
        let b = scenario_set(&robots.data, robots.seed, kind).unwrap();
        assert_eq!(a.len(), b.len());
        for (s, t) in a.iter().zip(&b) {
            assert_eq!(s.reference, t.reference);
            for (x, y) in s.x0.iter().zip(&t.x0) {
                assert_eq!(x, y); // equal values (a zero velocity may differ in sign)
            }
        }
    }
    assert_eq!(eq.loss, robots.loss);
    assert_eq!(eq.controller, robots.controller);
    assert_eq!(eq.training, robots.training);
    let reference = Robots::paper(2);
    // Rollouts of the base loop from the test scenarios, 400 steps: bit for bit.
    for s in scenario_set(&eq.data, eq.seed, SetKind::Test)
        .unwrap()
        .iter()
        .take(50)
    {
        let (mut x1, mut v1, mut x2, mut v2) =
            (s.x0.clone(), vec![0.0; 4], s.x0.clone(), vec![0.0; 4]);
        let (mut n1, mut m1, mut n2, mut m2) =
            (vec![0.0; 8], vec![0.0; 4], vec![0.0; 8], vec![0.0; 4]);
        let r = s.reference.last().unwrap().clone();
        for _ in 0..400 {
            eq.plant.step(&x1, &v1, &[0.0; 4], &r, &mut n1, &mut m1);
            reference.step(&x2, &v2, &[0.0; 4], &r, &mut n2, &mut m2);
            std::mem::swap(&mut x1, &mut n1);
            std::mem::swap(&mut v1, &mut m1);
            std::mem::swap(&mut x2, &mut n2);
            std::mem::swap(&mut v2, &mut m2);
            assert_eq!((&x1, &v1), (&x2, &v2));
        }
    }
}

/// `Plant::input` is the u that each kind's step applies: x⁺ recomputed from the reported u
/// by the kind's own dynamics equals the step's x⁺ (to rounding), for the robots, the
/// pendulum, a linear plant and the robots written as equations (whose u equals the
/// robots').
#[test]
fn every_kind_reports_the_input_its_step_applies() {
    use crate::core::plant::robots::RobotPhysics;
    use crate::core::rng::Rng;
    let mut rng = Rng::seed_from_u64(3);
    let mut random = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.normal()).collect() };
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
            "{what}: {a} against {b}"
        );
    };
    let eq = config("corridor_equations");
    for name in ["corridor", "pendulum", "linear"] {
        let plant = config(name).plant;
        let (nx, nv, nr, nu) = (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
            plant.input_dim(),
        );
        assert!(nu > 0, "{name}: no input");
        for _ in 0..20 {
            let (x, v, d, r) = (random(nx), random(nv), random(nr), random(nr));
            let (mut xn, mut vn, mut u) = (vec![0.0; nx], vec![0.0; nv], vec![f64::NAN; nu]);
            plant.step(&x, &v, &d, &r, &mut xn, &mut vn);
            plant.input(&x, &v, &d, &r, &mut u);
            match &plant {
                BuiltinPlant::Robots(_) => {
                    let RobotPhysics { h, mass, k, b, b2 } = RobotPhysics::PAPER;
                    for i in 0..nu {
                        let (p, q) = (x[4 * (i / 2) + i % 2], x[4 * (i / 2) + i % 2 + 2]);
                        let q_next = q + h * (-k / mass * p - b / mass * q)
                            - h * b2 / mass * q.tanh()
                            + h / mass * u[i];
                        close(xn[4 * (i / 2) + i % 2 + 2], q_next, "robots q⁺");
                    }
                    let mut ue = vec![f64::NAN; nu];
                    assert_eq!(eq.plant.input_dim(), nu);
                    eq.plant.input(&x, &v, &d, &r, &mut ue);
                    for (a, b) in ue.iter().zip(&u) {
                        close(*a, *b, "the corridor as equations: u");
                    }
                }
                BuiltinPlant::Pendulum(pend) => {
                    let ph = pend.physics();
                    for i in 0..nu {
                        let (th, om) = (x[2 * i], x[2 * i + 1]);
                        let om_next = om
                            + ph.h
                                * (-(ph.g / ph.length) * th.sin() - ph.b / ph.inertia() * om
                                    + u[i] / ph.inertia());
                        close(xn[2 * i + 1], om_next, "pendulum ω⁺");
                    }
                }
                BuiltinPlant::Linear(lin) => {
                    let (a, bm) = (lin.a(), lin.b());
                    for i in 0..nx {
                        let ax: f64 = (0..nx).map(|j| a[(i, j)] * x[j]).sum();
                        let bu: f64 = (0..nu).map(|j| bm[(i, j)] * u[j]).sum();
                        close(xn[i], ax + bu, "linear x⁺");
                    }
                }
                BuiltinPlant::Equations(_) => unreachable!(),
            }
        }
    }
}

/// The whole closed loop of the corridor (a random rPB controller, the corridor's loss, 13
/// training scenarios: blocks of 8, 4 and 1) on the robots as equations against the built-in
/// robots: the same loss to the bit, the gradient to rounding.
#[test]
fn the_corridor_as_equations_has_the_built_in_closed_loop_gradient() {
    use crate::core::controller::Controller;
    use crate::core::rng::Rng;
    use crate::core::rollout::ClosedLoop;
    let eq = config("corridor_equations");
    let robots = config("corridor");
    let ctrl = Controller::random(&eq.controller, 8, 4, &mut Rng::seed_from_u64(11));
    let compiled = ctrl.compile();
    let scenarios: Vec<_> = scenario_set(&eq.data, eq.seed, SetKind::Train)
        .unwrap()
        .into_iter()
        .take(13)
        .collect();
    let run = |plant: &BuiltinPlant| {
        ClosedLoop {
            plant,
            model: plant,
            controller: &compiled,
            loss: &eq.loss,
        }
        .batch_gradient(&ctrl, &scenarios, eq.data.horizon)
    };
    let (a, b) = (run(&eq.plant), run(&robots.plant));
    assert_eq!(a.summary.terms, b.summary.terms);
    let scale = b.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    let worst = a
        .grad
        .iter()
        .zip(&b.grad)
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0f64, f64::max);
    assert!(
        worst <= 1e-10,
        "worst gradient difference {worst:e} (relative to the largest)"
    );
    eprintln!("closed-loop gradient: worst difference {worst:.3e} of the largest component");
}
