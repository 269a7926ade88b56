//! Experiment configuration: TOML text → [`Experiment`], in two stages.
//!
//! 1. [`RawConfig`]: serde structs with `deny_unknown_fields` whose values keep their source
//!    span ([`toml::Spanned`]); every key is optional. [`RawConfig::resolve`] fills the
//!    defaults (the paper's values, see `configs/example.toml`), so that the *resolved* config
//!    can be written back as TOML and a run repeated exactly.
//! 2. [`Experiment`]: the validated, plain-typed experiment the rest of the program uses.
//!    Validation collects every problem before failing ([`diagnostics`]); each names the
//!    file, line and column of the offending value, the key, what was expected, and how to
//!    fix it.
//!
//! One file per TOML section holds its raw struct, its defaults and its checks together:
//! [`experiment`], [`plant`] (with `[base_controller]`), [`controller`], [`loss`], [`data`],
//! [`training`], [`true_plant`]. Only this module knows TOML; reading the file is
//! [`crate::experiment::io`]'s.

pub mod controller;
pub mod data;
pub(crate) mod diagnostics;
pub mod experiment;
pub mod loss;
pub mod overrides;
pub mod plant;
pub mod training;
pub mod true_plant;

pub use diagnostics::{ConfigError, Issue, line_col};
pub use training::TrainingSpec;
pub use true_plant::parse_mismatch;

use crate::core::controller::ControllerSpec;
use crate::core::loss::LossConfig;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::experiment::scenario::DataSpec;
use diagnostics::Checker;
use serde::{Deserialize, Serialize};
use toml::Spanned;

/// The whole file, section by section (every section optional).
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawConfig {
    pub experiment: Option<experiment::RawExperiment>,
    pub plant: Option<plant::RawPlant>,
    pub base_controller: Option<plant::RawBaseController>,
    pub controller: Option<controller::RawController>,
    pub loss: Option<loss::RawLoss>,
    pub data: Option<data::RawData>,
    pub training: Option<training::RawTraining>,
    pub true_plant: Option<true_plant::RawTruePlant>,
}

impl RawConfig {
    /// Fills every missing key with its default. `stem` names the experiment if the file
    /// does not.
    pub(crate) fn resolve(mut self, stem: &str) -> RawConfig {
        self.experiment
            .get_or_insert_with(Default::default)
            .resolve(stem);
        let plant = self.plant.get_or_insert_with(Default::default);
        plant.resolve(self.base_controller.get_or_insert_with(Default::default));
        let shape = plant.shape();
        self.controller
            .get_or_insert_with(Default::default)
            .resolve();
        self.loss
            .get_or_insert_with(Default::default)
            .resolve(&shape);
        self.data
            .get_or_insert_with(Default::default)
            .resolve(&shape);
        self.training.get_or_insert_with(Default::default).resolve();
        self
    }

    /// Pendulums track only set-points whose equilibrium their loop makes stable: refuses
    /// references beyond that range, at the reference keys.
    fn check_setpoints(&self, checker: &mut Checker, plant: &BuiltinPlant, data: &DataSpec) {
        let BuiltinPlant::Pendulum(p) = plant else {
            return;
        };
        let raw = self.data.clone().unwrap_or_default();
        for (key, spec, raw_ref) in [
            (
                "data.reference",
                Some(&data.reference),
                raw.reference.as_ref(),
            ),
            (
                "data.test_reference",
                data.test_reference.as_ref(),
                raw.test_reference.as_ref(),
            ),
        ] {
            let Some(spec) = spec else { continue };
            if let Err(e) = p.check_setpoints(spec.max_abs()) {
                let sp = raw_ref.and_then(|r| {
                    [&r.value, &r.high, &r.low]
                        .into_iter()
                        .flatten()
                        .map(|s| s.span())
                        .next()
                });
                checker.push(
                    sp,
                    key,
                    e.message,
                    Some("choose references inside the stable range, or stronger gains in [base_controller]"),
                );
            }
        }
    }

    /// The resolved config as TOML text (what `config.toml` in a run folder holds), compact
    /// ([`compact_toml`]).
    pub(crate) fn to_toml(&self) -> String {
        compact_toml(&toml::to_string(self).expect("a config always serialises"))
    }

    /// Every section checked, every problem collected, in file order (problems without a
    /// position — derived values — last).
    fn validate(&self, text: &str, unread: &[Issue]) -> Result<Experiment, Vec<Issue>> {
        let mut checker = Checker {
            issues: Vec::new(),
            text: text.to_string(),
            unread: unread.iter().map(|i| i.key.clone()).collect(),
        };
        let (name, seed) = self
            .experiment
            .clone()
            .unwrap_or_default()
            .validate(&mut checker);
        let raw_plant = self.plant.clone().unwrap_or_default();
        let raw_base = self.base_controller.clone().unwrap_or_default();
        let shape = raw_plant.shape();
        let plant = plant::validate(&mut checker, &raw_plant, &raw_base);
        let signals = plant
            .as_ref()
            .map(|p| plant::signals::validate(&mut checker, &raw_plant, p))
            .unwrap_or_default();
        let controller = self
            .controller
            .clone()
            .unwrap_or_default()
            .validate(&mut checker, &shape);
        let loss = self
            .loss
            .clone()
            .unwrap_or_default()
            .validate(&mut checker, &shape);
        let mut data = self
            .data
            .clone()
            .unwrap_or_default()
            .validate(&mut checker, &shape);
        let training = self.training.clone().unwrap_or_default().validate(
            &mut checker,
            data.n_train,
            plant.as_ref(),
        );
        let (true_plant, train_on_true_plant) = match (self.true_plant.as_ref(), &plant) {
            (Some(tp), Some(plant)) => {
                let (true_plant, train) = tp.validate(&mut checker, plant);
                if let (Some(span), Some(_)) = (tp.train_span(), &training.plant_family) {
                    checker.push(
                        Some(span),
                        "true_plant.train",
                        "is true, but [training.plant_family] is given too",
                        Some("train either on the true plant or on a family of plants"),
                    );
                }
                (Some(true_plant), train)
            }
            _ => (None, false),
        };
        for p in plant.iter().chain(&true_plant) {
            self.check_setpoints(&mut checker, p, &data);
        }
        if let (
            Some(BuiltinPlant::Equations(e)),
            crate::experiment::scenario::InitialSpec::State { mean, .. },
        ) = (&plant, &data.initial)
        {
            plant::equations::check_initial_state(&mut checker, &raw_plant, &raw_base, e, mean);
        }
        let Some(plant) = plant else {
            return Err(checker.issues);
        };
        data.attach_plant(&plant);
        if !checker.issues.is_empty() {
            return Err(checker.issues);
        }
        Ok(Experiment {
            name,
            seed,
            plant,
            controller,
            loss,
            data,
            training,
            true_plant,
            train_on_true_plant,
            signals,
            resolved_toml: self.to_toml(),
        })
    }
}

/// A validated experiment.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// assert_eq!(exp.name, "quick");
/// assert_eq!(exp.training.epochs, 20);
/// // The resolved config (every default filled in) is what a run folder records.
/// assert!(exp.resolved_toml.contains("[training]"));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    pub name: String,
    pub seed: u64,
    /// The nominal plant with its base controller (the controller's internal model).
    pub plant: BuiltinPlant,
    pub controller: ControllerSpec,
    pub loss: LossConfig,
    pub data: DataSpec,
    pub training: TrainingSpec,
    /// The true plant when it differs from the nominal model (`[true_plant]`, `--mismatch`).
    pub true_plant: Option<BuiltinPlant>,
    /// Whether training rollouts run on the true plant.
    pub train_on_true_plant: bool,
    /// The names and units of the plant's states, outputs and inputs (`[plant]
    /// state_names` …, else the kind's defaults): labels only.
    pub signals: crate::experiment::signals::SignalNames,
    /// The resolved config as TOML (defaults filled in).
    pub resolved_toml: String,
}

/// Command-line overrides of config values (recorded in the resolved config).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // As `rpb train configs/quick.toml --epochs 3 --seed 2`.
/// let ov = Overrides { epochs: Some(3), seed: Some(2), ..Overrides::default() };
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &ov)?;
/// assert_eq!((exp.training.epochs, exp.seed), (3, 2));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    pub epochs: Option<usize>,
    pub seed: Option<u64>,
    /// `--set KEY=VALUE`, applied to the text in order.
    pub sets: Vec<overrides::Set>,
}

impl Experiment {
    /// Parses and validates TOML text; `source` names it in messages, `stem` names the
    /// experiment if the text does not.
    pub fn from_str(text: &str, source: &str, stem: &str) -> Result<Experiment, ConfigError> {
        Self::from_str_with(text, source, stem, &Overrides::default())
    }

    /// As [`Self::from_str`], with command-line overrides applied before validation.
    pub fn from_str_with(
        text: &str,
        source: &str,
        stem: &str,
        ov: &Overrides,
    ) -> Result<Experiment, ConfigError> {
        // Structural problems (unknown keys, wrong types) and semantic ones (values out of
        // range, sections that disagree) come out together: the semantic checks run on what
        // is left of the file without the entries that could not be read.
        let with_sets;
        let (text, source) = if ov.sets.is_empty() {
            (text, source.to_string())
        } else {
            with_sets = overrides::apply(text, &ov.sets).map_err(|e| ConfigError {
                source: source.to_string(),
                text: text.to_string(),
                issues: vec![Issue {
                    span: None,
                    key: String::new(),
                    message: e,
                    help: Some("--set takes KEY=VALUE with KEY a dotted config key".into()),
                }],
            })?;
            let args: Vec<String> = ov.sets.iter().map(overrides::Set::arg).collect();
            (
                with_sets.as_str(),
                format!("{source} with --set {}", args.join(" --set ")),
            )
        };
        let source = source.as_str();
        let (raw, mut issues) = diagnostics::parse_all::<RawConfig>(text);
        let error = |mut issues: Vec<Issue>| {
            diagnostics::sort_issues(&mut issues);
            ConfigError {
                source: source.to_string(),
                text: text.to_string(),
                issues,
            }
        };
        let Some(raw) = raw else {
            return Err(error(issues));
        };
        let mut raw = raw.resolve(stem);
        if let Some(e) = ov.epochs {
            raw.training.get_or_insert_with(Default::default).epochs = Some(Spanned::new(0..0, e));
        }
        if let Some(s) = ov.seed {
            raw.experiment.get_or_insert_with(Default::default).seed = Some(Spanned::new(0..0, s));
        }
        match raw.validate(text, &issues) {
            Ok(exp) if issues.is_empty() => Ok(exp),
            Ok(_) => Err(error(issues)),
            Err(more) => {
                issues.extend(more);
                Err(error(issues))
            }
        }
    }

    /// Whether two experiments are the same apart from the number of epochs (what may change
    /// when a run is resumed).
    pub(crate) fn same_except_epochs(&self, other: &Experiment) -> bool {
        let norm = |e: &Experiment| {
            let mut e = e.clone();
            e.training.epochs = 0;
            e.resolved_toml.clear();
            e
        };
        norm(self) == norm(other)
    }

    /// The plant the controller runs on: the true plant under mismatch, else the nominal one.
    pub fn true_plant(&self) -> &BuiltinPlant {
        self.true_plant.as_ref().unwrap_or(&self.plant)
    }

    /// The same experiment on another true plant (`--mismatch`).
    pub(crate) fn with_true_plant(&self, plant: BuiltinPlant) -> Experiment {
        Experiment {
            true_plant: Some(plant),
            ..self.clone()
        }
    }

    /// Dimension of the plant state (the input ŵ of M).
    pub fn state_dim(&self) -> usize {
        self.plant.state_dim()
    }

    /// Dimension of the reference (the output δ of M).
    pub fn reference_dim(&self) -> usize {
        self.plant.reference_dim()
    }
}

/// `text` (TOML) with every array of numbers or strings on one line, `[15, 20, 14]`, and
/// every array of arrays (a matrix) one row per line.
pub(crate) fn compact_toml(text: &str) -> String {
    fn array(a: &mut toml_edit::Array) {
        a.fmt();
        if a.iter().any(|v| v.is_array()) {
            for v in a.iter_mut() {
                if let toml_edit::Value::Array(row) = v {
                    row.fmt();
                }
                v.decor_mut().set_prefix("\n    ");
            }
            a.set_trailing_comma(true);
            a.set_trailing("\n");
        }
    }
    fn table(t: &mut dyn toml_edit::TableLike) {
        for (_, item) in t.iter_mut() {
            match item {
                toml_edit::Item::Value(toml_edit::Value::Array(a)) => array(a),
                toml_edit::Item::Value(toml_edit::Value::InlineTable(t)) => table(t),
                toml_edit::Item::Table(t) => table(t),
                toml_edit::Item::ArrayOfTables(ts) => ts.iter_mut().for_each(|t| table(t)),
                _ => {}
            }
        }
    }
    let Ok(mut doc) = text.parse::<toml_edit::DocumentMut>() else {
        return text.to_string();
    };
    table(doc.as_table_mut());
    doc.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::controller::Variant;
    use crate::core::plant::RobotPhysics;

    fn parse(text: &str) -> Result<Experiment, ConfigError> {
        Experiment::from_str(text, "test.toml", "test")
    }

    /// The error message of a config that must be refused.
    fn refused(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn the_resolved_config_is_compact() {
        let e = parse("").unwrap();
        let t = &e.resolved_toml;
        for line in [
            "mlp_hidden = [15, 20, 14]\n",
            "initial_positions = [\n    [-2.0, -2.0],\n    [2.0, -2.0],\n]\n",
            "k_p = [\n    [21.305723190307617, -0.052403524518013, 7.315156936645508, -0.009350588545203209],\n",
            "alpha_u = 0.00025\n",
        ] {
            assert!(t.contains(line), "{line:?} in\n{t}");
        }
        // A short array never spans lines.
        assert!(!t.contains("[\n    15"), "{t}");
    }

    #[test]
    fn empty_config_gives_the_paper_defaults() {
        let e = parse("").unwrap();
        assert_eq!(e.name, "test");
        let robots = e.plant.as_robots().unwrap();
        assert_eq!(robots.agents(), 2);
        assert_eq!(robots.physics(), RobotPhysics::PAPER);
        assert_eq!(e.controller, ControllerSpec::paper(Variant::Rpb));
        // The paper code's gains (its golden files), written out: agent 0's rows of K_p and K_i.
        let (kp, ki) = (robots.k_p(), robots.k_i());
        assert_eq!(
            [kp[(0, 0)], kp[(0, 1)], kp[(0, 2)], kp[(0, 3)]],
            [
                21.305723190307617,
                -0.052403524518013,
                7.315156936645508,
                -0.009350588545203209
            ]
        );
        assert_eq!(
            [ki[(0, 0)], ki[(0, 1)]],
            [-0.9613757133483887, 0.0035580049734562635]
        );
        // Block diagonal: no coupling between the two robots.
        assert_eq!((kp[(0, 4)], kp[(2, 0)], ki[(0, 2)]), (0.0, 0.0, 0.0));
        assert_eq!(e.data.eval_horizon, 400);
        // The resolved config parses back to the same experiment.
        let again = Experiment::from_str(&e.resolved_toml, "resolved.toml", "other").unwrap();
        assert_eq!(again.resolved_toml, e.resolved_toml);
        assert_eq!(again.name, "test");
    }

    #[test]
    fn every_semantic_problem_is_reported_with_its_line_and_column() {
        let text = "[data]\nhorizon = 0\ntrain = 3\n\n[training]\nbatch_size = 10\n\n[loss]\nmin_dist = -1\n[[loss.obstacles]]\ncenter = [0, 0]\ncov = [0.2, -0.1]\n";
        let err = parse(text).unwrap_err();
        let msg = err.to_string();
        assert_eq!(err.issues.len(), 4, "{msg}");
        assert!(
            msg.contains("test.toml:2:11: data.horizon: is 0, expected at least 1"),
            "{msg}"
        );
        assert!(msg.contains("test.toml:6:14: training.batch_size: is 10, larger than the training set (3 scenarios)"), "{msg}");
        assert!(msg.contains("test.toml:9:12: loss.min_dist"), "{msg}");
        assert!(
            msg.contains("test.toml:12:7: loss.obstacles[0].cov"),
            "{msg}"
        );
    }

    #[test]
    fn unknown_keys_and_wrong_types_point_at_the_offending_text() {
        let err = parse("[plant]\nmas = 1.0\n").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("test.toml:2:1: plant.mas: unknown key `mas`"),
            "{msg}"
        );
        assert!(msg.contains("help: did you mean `mass`?"), "{msg}");
        let err = refused("[data]\nhorizon = \"long\"\n");
        assert!(err.contains("test.toml:2:11: data.horizon"), "{err}");
        assert!(err.contains("help: write a whole number"), "{err}");
    }

    /// Unknown keys, wrong types, unknown values and semantic problems in one file come out
    /// in one run, in file order, each with its place and a help line.
    #[test]
    fn every_problem_of_a_file_is_reported_at_once() {
        let text = "[plant]\nmas = 1.0\nagents = \"two\"\n\n[controler]\nvariant = \"rpb\"\n\n\
                    [controller]\nvariant = \"rbp\"\n\n[data]\nhorizon = -3\ntrain = 5\n\n\
                    [training]\nbatch_size = 10\nlearning_rate = nan\n";
        let err = parse(text).unwrap_err();
        let msg = err.to_string();
        let places: Vec<String> = err
            .issues
            .iter()
            .map(|i| {
                let (l, c) = line_col(text, i.span.clone().unwrap().start);
                format!("{l}:{c} {}", i.key)
            })
            .collect();
        assert_eq!(
            places,
            [
                "2:1 plant.mas",
                "3:10 plant.agents",
                "5:2 controler",
                "9:11 controller.variant",
                "12:11 data.horizon",
                "16:14 training.batch_size",
                "17:17 training.learning_rate"
            ],
            "{msg}"
        );
        assert!(msg.contains("did you mean `controller`?"), "{msg}");
        assert!(msg.contains("did you mean \"rpb\"?"), "{msg}");
        assert!(msg.contains("nan and inf are not values"), "{msg}");
        assert!(err.issues.iter().all(|i| i.help.is_some()), "{msg}");
    }

    /// A key missing from a table points at the table.
    #[test]
    fn a_missing_key_points_at_its_table() {
        let msg = refused("[loss]\nq = 1\n\n[[loss.obstacles]]\ncov = [0.2, 0.2]\n");
        assert!(
            msg.contains("test.toml:4:1: loss.obstacles[0].center: missing"),
            "{msg}"
        );
        assert!(msg.contains("help: add `center = …`"), "{msg}");
    }

    #[test]
    fn infeasible_reference_box_is_rejected() {
        let text =
            "[data.reference]\nkind = \"box\"\nx = [0, 0.5]\ny = [2, 2]\nmin_separation = 1.0\n";
        let msg = refused(text);
        assert!(
            msg.contains("data.reference.min_separation: 1 cannot be met by 2 targets"),
            "{msg}"
        );
        assert!(msg.contains("test.toml:5:18"), "{msg}");
    }

    #[test]
    fn contraction_rate_below_one_is_rejected_with_the_reason() {
        let msg = refused("[controller]\ncontraction_rate_lb = 0.9\n");
        assert!(
            msg.contains("expected ≥ 1") && msg.contains("guarantees contraction"),
            "{msg}"
        );
    }

    #[test]
    fn m2_lipschitz_reaches_the_mlp_and_bad_values_are_rejected() {
        let e = parse("[controller]\nm2_lipschitz = 1.5\n").unwrap();
        assert_eq!(e.controller.m2_lipschitz, Some(1.5));
        let again = Experiment::from_str(&e.resolved_toml, "resolved.toml", "x").unwrap();
        assert_eq!(again.controller.m2_lipschitz, Some(1.5));
        let msg = refused("[controller]\nm2_lipschitz = 0.0\n");
        assert!(
            msg.contains("test.toml:2:16: controller.m2_lipschitz: is 0, expected a positive"),
            "{msg}"
        );
        let msg = refused("[controller]\nvariant = \"bpb\"\nm2_lipschitz = 1.0\n");
        assert!(msg.contains("only the rpb variant has an M2"), "{msg}");
    }

    #[test]
    fn plant_family_ranges_are_validated() {
        let e = parse("[training.plant_family]\nmass_change = [-0.3, 0.3]\n").unwrap();
        let f = e.training.plant_family.unwrap();
        assert_eq!(f.ranges[0], [-0.3, 0.3]);
        assert_eq!(f.ranges[3], [0.0, 0.0]);
        let drawn = f.draw(&e.plant, 1, 1, 0);
        let (p, nominal) = (
            drawn.as_robots().unwrap().physics(),
            e.plant.as_robots().unwrap().physics(),
        );
        assert!((p.mass / nominal.mass - 1.0).abs() <= 0.3);
        assert_eq!(p.b2, nominal.b2);
        assert_eq!(drawn, f.draw(&e.plant, 1, 1, 0));
        assert_ne!(drawn, f.draw(&e.plant, 1, 1, 1));
        let msg =
            refused("[training.plant_family]\nmass_change = [0.3, -0.3]\nb_change = [-2, 0]\n");
        assert!(
            msg.contains("test.toml:2:15: training.plant_family.mass_change: is [0.3, -0.3]"),
            "{msg}"
        );
        assert!(
            msg.contains("test.toml:3:12: training.plant_family.b_change"),
            "{msg}"
        );
        let msg = refused(
            "[true_plant]\nmass = 1.2\ntrain = true\n[training.plant_family]\nmass_change = [0, 0.1]\n",
        );
        assert!(
            msg.contains("true_plant.train: is true, but [training.plant_family]"),
            "{msg}"
        );
    }

    /// det(λI − A) by Gaussian elimination with partial pivoting (independent of faer).
    fn det_shifted(a: &[Vec<f64>], lambda: f64) -> f64 {
        let n = a.len();
        let mut m: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| f64::from(u8::from(i == j)) * lambda - a[i][j])
                    .collect()
            })
            .collect();
        let mut det = 1.0;
        for c in 0..n {
            let p = (c..n)
                .max_by(|&x, &y| m[x][c].abs().total_cmp(&m[y][c].abs()))
                .unwrap();
            if p != c {
                m.swap(p, c);
                det = -det;
            }
            det *= m[c][c];
            if m[c][c] == 0.0 {
                return 0.0;
            }
            for r in c + 1..n {
                let f = m[r][c] / m[c][c];
                for j in c..n {
                    m[r][j] -= f * m[c][j];
                }
            }
        }
        det
    }

    /// The placed gains give the simulated loop exactly the requested poles: the closed
    /// loop's matrix (the plant's own step on unit vectors, drag off so that it is linear) has
    /// the characteristic polynomial Π (λ − p)², each axis's poles once per robot.
    #[test]
    fn poles_give_gains_and_bad_poles_are_rejected() {
        use crate::core::plant::Plant;
        let (px, py) = ([0.86, 0.82, 0.9], [0.7, 0.75, 0.95]);
        let e = parse(&format!(
            "[plant]\nb2 = 0.0\n[base_controller]\npoles_x = {px:?}\npoles_y = {py:?}\n"
        ))
        .unwrap();
        let robots = e.plant.as_robots().unwrap();
        let (nx, nv, nr) = (
            robots.state_dim(),
            robots.controller_dim(),
            robots.reference_dim(),
        );
        let n = nx + nv;
        let mut a = vec![vec![0.0; n]; n];
        for j in 0..n {
            let mut z = vec![0.0; n];
            z[j] = 1.0;
            let (mut x1, mut v1) = (vec![0.0; nx], vec![0.0; nv]);
            let zeros = vec![0.0; nr];
            robots.step(&z[..nx], &z[nx..], &zeros, &zeros, &mut x1, &mut v1);
            for (i, y) in x1.iter().chain(&v1).enumerate() {
                a[i][j] = *y;
            }
        }
        assert_eq!(n, 12);
        for k in 0..=16 {
            let lambda = -1.5 + 0.2 * k as f64;
            let want: f64 = px
                .iter()
                .chain(&py)
                .map(|p: &f64| (lambda - p).powi(2))
                .product();
            let got = det_shifted(&a, lambda);
            // The coefficients of Π (λ − p)² are at most those of (λ + 1)¹².
            assert!(
                (got - want).abs() <= 1e-11 * (1.0 + lambda.abs()).powi(12),
                "det({lambda}·I − A) = {got:e}, Π(λ − p)² = {want:e}"
            );
        }
        let msg =
            refused("[base_controller]\npoles_x = [1.2, 0.8, 0.9]\npoles_y = [0.5, 0.5, 0.5]\n");
        assert!(msg.contains("base_controller.poles_x"), "{msg}");
    }

    #[test]
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
