//! Configs of every plant kind: what they build, and every refusal with its place.

use crate::core::plant::{BuiltinPlant, Plant};
use crate::experiment::config::{ConfigError, Experiment};
use crate::experiment::scenario::{InitialSpec, ReferenceSpec};

fn parse(text: &str) -> Result<Experiment, ConfigError> {
    Experiment::from_str(text, "test.toml", "test")
}

fn refused(text: &str) -> String {
    parse(text).unwrap_err().to_string()
}

/// Asserts that every needle is in `msg`.
fn has(msg: &str, needles: &[&str]) {
    for n in needles {
        assert!(msg.contains(n), "expected {n:?} in:\n{msg}");
    }
}

/// A double integrator (h = 0.1) tracking its position.
const LINEAR: &str = "[plant]\nkind = \"linear\"\nh = 0.1\nA = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]\nC = [[1.0, 0.0]]\n";

#[test]
fn robot_configs_resolve_to_the_toml_of_before_plant_kinds() {
    // The snapshots were written by rpb at commit 757147c, before [plant] kind existed, with
    // `test_seed = 5` added since (the seed their validation and test sets were drawn with
    // then too): the same resolved TOML means the same runs and checkpoints.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for name in ["quick", "corridor"] {
        let text = std::fs::read_to_string(root.join(format!("configs/{name}.toml"))).unwrap();
        let e = Experiment::from_str(&text, "c.toml", name).unwrap();
        let before =
            std::fs::read_to_string(root.join(format!("tests/resolved/{name}.toml"))).unwrap();
        // The same keys and values (config.toml is written more compactly since).
        let value = |t: &str| t.parse::<toml::Table>().unwrap();
        assert_eq!(value(&e.resolved_toml), value(&before), "{name}");
    }
}

#[test]
fn a_linear_plant_gets_lqr_gains_and_the_defaults_of_its_kind() {
    let e = parse(LINEAR).unwrap();
    let BuiltinPlant::Linear(p) = &e.plant else {
        panic!("{:?}", e.plant)
    };
    assert_eq!(p.dims(), (2, 1, 1));
    assert!(p.spectral_radius() < 1.0);
    assert_eq!(p.time_step(), 0.1);
    assert!(!e.loss.planar_agents && e.loss.alpha_col.is_none());
    assert_eq!(
        e.data.initial,
        InitialSpec::State {
            mean: vec![0.0, 0.0],
            velocities: vec![],
            agents: 1
        }
    );
    assert_eq!(
        e.data.reference,
        ReferenceSpec::Uniform {
            low: vec![-1.0],
            high: vec![1.0]
        }
    );
    // The resolved config names its defaults and builds the same experiment.
    has(
        &e.resolved_toml,
        &["gains = \"lqr\"", "Q = [", "kind = \"uniform\""],
    );
    let again = Experiment::from_str(&e.resolved_toml, "resolved.toml", "test").unwrap();
    assert_eq!(again.plant, e.plant);
    assert_eq!(again.resolved_toml, e.resolved_toml);
    // Explicit gains and placed poles give the plants they describe.
    let explicit = parse(&format!(
        "{LINEAR}[base_controller]\nk_p = [[{}, {}]]\nk_i = [[{}]]\n",
        p.k()[(0, 0)],
        p.k()[(0, 1)],
        p.k_i()[(0, 0)]
    ))
    .unwrap();
    assert_eq!(explicit.plant, e.plant);
    let placed = parse(&format!(
        "{LINEAR}[base_controller]\npoles = [0.9, [0.8, 0.1], [0.8, -0.1]]\n"
    ))
    .unwrap();
    let BuiltinPlant::Linear(placed) = placed.plant else {
        panic!()
    };
    assert!((placed.spectral_radius() - 0.9).abs() < 1e-9);
}

#[test]
fn unstable_mis_sized_non_finite_and_untrackable_linear_plants_are_refused_where_they_are_written()
{
    let msg = refused(&format!(
        "{LINEAR}[base_controller]\nk_p = [[0.0, 0.0]]\nk_i = [[0.01]]\n"
    ));
    has(
        &msg,
        &[
            "test.toml:8:7: base_controller.k_p: the base loop is not Schur stable",
            "spectral radius",
            "help: choose K and K_i",
        ],
    );
    let msg = refused(&LINEAR.replace("B = [[0.005], [0.1]]", "B = [[0.005], [0.1], [1.0]]"));
    has(&msg, &["test.toml:5:5: plant.B: is 3 × 1", "2 rows"]);
    let msg = refused(&LINEAR.replace("[1.0, 0.1], [0.0, 1.0]", "[1.0, 0.1, 0.0], [0.0, 1.0]"));
    has(&msg, &["test.toml:4:5: plant.A: is not a matrix"]);
    let msg = refused(&LINEAR.replace("[0.0, 1.0]]", "[nan, 1.0]]"));
    has(&msg, &["test.toml:4:5: plant.A: entry [1][0] is NaN"]);
    let msg = refused(&LINEAR.replace("C = [[1.0, 0.0]]", "C = [[0.0, 1.0]]"));
    has(
        &msg,
        &[
            "test.toml:6:5: plant.C: C is not trackable",
            "rank [[A − I, B], [C, 0]] = 2 < n + p = 3",
        ],
    );
    let msg = refused(&format!("{LINEAR}[base_controller]\nQ = [1.0, 1.0]\n"));
    has(
        &msg,
        &["test.toml:8:5: base_controller.Q: has 2 diagonal entries, expected 3"],
    );
    let msg = refused(&format!("{LINEAR}[base_controller]\nR = [-1.0]\n"));
    has(&msg, &["base_controller.R", "positive definite"]);
    let msg = refused(&format!("{LINEAR}[base_controller]\npoles = [0.9, 0.8]\n"));
    has(
        &msg,
        &["test.toml:8:9: base_controller.poles: has 2 poles, expected n + p = 3"],
    );
    let msg = refused(&format!(
        "{LINEAR}[base_controller]\npoles = [0.9, 0.8, 1.01]\n"
    ));
    has(&msg, &["pole 1.01+0i is not inside the unit circle"]);
    let msg = refused("[plant]\nkind = \"linear\"\n");
    has(
        &msg,
        &["plant.A: missing", "plant.B: missing", "plant.C: missing"],
    );
    let msg = refused("[plant]\nkind = \"boat\"\n");
    has(
        &msg,
        &[
            "test.toml:2:8: plant.kind: is \"boat\", expected one of \"robots\", \"linear\", \"pendulum\"",
        ],
    );
}

#[test]
fn keys_of_another_kind_are_named_as_such() {
    let msg = refused(&format!(
        "{LINEAR}mass = 2.0\n[base_controller]\npoles_x = [0.9, 0.9, 0.9]\n[data]\ninitial_positions = [[0.0, 0.0]]\n[loss]\nalpha_obst = 1.0\n[true_plant]\nb2 = 0.2\n"
    ));
    has(
        &msg,
        &[
            "test.toml:7:8: plant.mass: is a key of kind robots and pendulum, not of kind linear",
            "help: remove it, or set [plant] kind = \"robots\"",
            "test.toml:9:11: base_controller.poles_x: is a key of kind robots",
            "test.toml:11:21: data.initial_positions: is a key of kind robots",
            "test.toml:13:14: loss.alpha_obst: is a key of kind robots, not of kind linear",
            "test.toml:15:6: true_plant.b2: is a key of kind robots",
        ],
    );
    let msg = refused("[plant]\nlength = 2.0\n[data]\ninitial_state = [0.0]\n");
    has(
        &msg,
        &[
            "test.toml:2:10: plant.length: is a key of kind pendulum, not of kind robots",
            "test.toml:4:17: data.initial_state: is a key of kind linear and pendulum",
        ],
    );
}

#[test]
fn pendulum_set_points_must_be_in_the_stable_range() {
    let e = parse("[plant]\nkind = \"pendulum\"\nlinks = 2\n").unwrap();
    let BuiltinPlant::Pendulum(p) = &e.plant else {
        panic!()
    };
    assert_eq!((p.links(), p.physics().h), (2, 0.01));
    assert_eq!(e.plant.velocities(), &[1, 3]);
    // Weak gains (poles exp(h·{−1, −1.5, −2})) hold set-points only up to |r| ≈ 1.14 rad.
    let weak = "[plant]\nkind = \"pendulum\"\n[base_controller]\npoles = [0.990049833749168, 0.985111939603063, 0.980198673306755]\n[data.reference]\nlow = [0.2]\nhigh = [1.5]\n";
    let msg = refused(weak);
    has(
        &msg,
        &[
            "test.toml:7:8: data.reference: set-points up to |r| = 1.5 rad are requested",
            "only for |r| ≤ 1.13987",
        ],
    );
    assert!(parse(&weak.replace("high = [1.5]", "high = [1.1]")).is_ok());
    // A true plant whose range shrinks below the references is refused too.
    let msg = refused(&format!(
        "{}[true_plant]\nlength_change = -0.5\n",
        weak.replace("high = [1.5]", "high = [1.1]")
    ));
    has(&msg, &["data.reference: set-points up to |r| = 1.1 rad"]);
    let msg = refused(
        "[plant]\nkind = \"pendulum\"\n[base_controller]\nk_p = [[50.0, 10.0]]\nk_i = [[1.0]]\n",
    );
    has(
        &msg,
        &["test.toml:4:7: base_controller.gains: the pendulum's base loop is not Schur stable"],
    );
}

#[test]
fn mismatch_and_families_of_the_new_kinds() {
    let e = parse(&format!(
        "{LINEAR}[true_plant]\nB_change = [[0.0], [0.2]]\n"
    ))
    .unwrap();
    let t = e.true_plant.unwrap();
    assert!((t.parameter("B[1][0]").unwrap() - 0.12).abs() < 1e-15);
    assert_eq!(t.parameter("A[0][1]"), Some(0.1));
    let msg = refused(&format!("{LINEAR}[true_plant]\nB = [[0.005], [-0.1]]\n"));
    has(
        &msg,
        &[
            "test.toml:8:5: true_plant: with these constants the base controller no longer tracks",
            "Schur",
        ],
    );
    let msg = refused(&format!("{LINEAR}[true_plant]\nA_change = [[0.1]]\n"));
    has(&msg, &["true_plant.A_change: is 1 × 1"]);
    let e = parse(&format!(
        "{LINEAR}[training.plant_family]\nB_change = [[0.0], [0.3]]\n"
    ))
    .unwrap();
    let f = e.training.plant_family.unwrap();
    assert_eq!(f.ranges[5], [-0.3, 0.3]);
    assert_eq!(f.ranges[0], [0.0, 0.0]);
    let msg = refused(&format!(
        "{LINEAR}[training.plant_family]\nB_change = [[0.0], [1.5]]\n"
    ));
    has(
        &msg,
        &["test.toml:8:12: training.plant_family: the family contains a plant"],
    );
    let e =
        parse("[plant]\nkind = \"pendulum\"\n[true_plant]\ng = 8.0\nmass_change = 0.5\n").unwrap();
    let t = e.true_plant.unwrap();
    assert_eq!(
        (t.parameter("g"), t.parameter("mass")),
        (Some(8.0), Some(1.5))
    );
    let msg =
        refused("[plant]\nkind = \"pendulum\"\n[training.plant_family]\nk_change = [0.0, 0.1]\n");
    has(
        &msg,
        &["training.plant_family.k_change: is a key of kind robots"],
    );
}

#[test]
fn limits_are_checked_against_the_plant() {
    let e = parse(&format!(
        "{LINEAR}[[loss.limits]]\nstate = 1\nmin = -0.5\nmax = 0.5\nmargin = 0.1\n"
    ))
    .unwrap();
    let l = e.loss.limits[0];
    assert_eq!(
        (l.state, l.min, l.max, l.weight, l.margin),
        (1, Some(-0.5), Some(0.5), 1000.0, 0.1)
    );
    assert_eq!(
        e.loss.term_names(),
        ["tracking", "speed", "control", "limit"]
    );
    let msg = refused(&format!(
        "{LINEAR}[[loss.limits]]\nstate = 2\nmin = 1.0\nmax = 0.5\n[[loss.limits]]\nstate = 0\n[[loss.limits]]\nstate = 0\nmax = 1.0\nmin = 0.0\nmargin = 0.6\n"
    ));
    has(
        &msg,
        &[
            "test.toml:8:9: loss.limits[0].state: is 2, expected a state index below n = 2",
            "test.toml:9:7: loss.limits[0].min: is 1, above max = 0.5",
            "loss.limits[1]: has neither min nor max",
            "loss.limits[2].margin: is 0.6, more than half the box [0, 1]",
        ],
    );
    // Limits work for the robots too (a speed limit), alongside their own terms.
    let e = parse("[[loss.limits]]\nstate = 2\nmax = 1.0\n").unwrap();
    assert!(e.loss.planar_agents);
    assert_eq!(
        e.loss.term_names(),
        [
            "tracking",
            "speed",
            "control",
            "collision",
            "obstacle",
            "limit"
        ]
    );
}

#[test]
fn every_kind_names_its_signals_with_units_and_a_config_can_rename_them() {
    use crate::experiment::signals::Signal;
    let robots = parse("").unwrap().signals;
    assert_eq!(robots.states[2], Signal::new("vx0", "m/s"));
    assert_eq!(robots.inputs[1], Signal::new("Fy0", "N"));
    let pendulum = parse("[plant]\nkind = \"pendulum\"\n").unwrap().signals;
    assert_eq!(pendulum.outputs, [Signal::new("θ0", "rad")]);
    let linear = parse(&format!(
        "{LINEAR}state_names = [\"p\", \"v\"]\nstate_units = [\"m\", \"m/s\"]\noutput_names = [\"position\"]\noutput_units = [\"m\"]\ninput_names = [\"F\"]\ninput_units = [\"N\"]\n"
    ))
    .unwrap();
    assert_eq!(
        linear.signals.states,
        [Signal::new("p", "m"), Signal::new("v", "m/s")]
    );
    assert_eq!(linear.signals.outputs, [Signal::new("position", "m")]);
    assert_eq!(linear.signals.inputs, [Signal::new("F", "N")]);
    // Given keys are recorded; absent ones are not (the resolved config of before).
    assert!(
        linear
            .resolved_toml
            .contains("state_units = [\"m\", \"m/s\"]")
    );
    assert!(!parse(LINEAR).unwrap().resolved_toml.contains("units"));
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/cartpole_equations.toml")).unwrap();
    let e = parse(&text).unwrap();
    let BuiltinPlant::Equations(_) = &e.plant else {
        panic!()
    };
    assert_eq!(e.signals.states.len(), e.plant.state_dim());
    assert!(
        e.signals
            .states
            .iter()
            .all(|s| !s.name.is_empty() && s.unit.is_empty())
    );
}

#[test]
fn signal_names_of_the_wrong_length_or_repeated_are_refused_at_their_place() {
    let msg = refused(&format!("{LINEAR}state_units = [\"m\"]\n"));
    has(
        &msg,
        &[
            "test.toml:7:15",
            "plant.state_units",
            "has 1 entries, expected 2",
        ],
    );
    let msg = refused(&format!("{LINEAR}output_names = [\"\"]\n"));
    has(
        &msg,
        &["test.toml:7:17", "plant.output_names[0]", "is empty"],
    );
    let msg = refused("[plant]\nagents = 1\ninput_names = [\"F\", \"F\"]\n");
    has(
        &msg,
        &[
            "test.toml:3:21",
            "plant.input_names[1]",
            "the name of entry 0 too",
        ],
    );
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/cartpole_equations.toml")).unwrap();
    let msg = refused(&text.replace("[plant]\n", "[plant]\nstate_names = [\"a\"]\n"));
    has(&msg, &["plant.state_names", "not of kind equations"]);
}
