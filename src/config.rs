//! Experiment configuration: TOML text → [`Experiment`], in two stages.
//!
//! 1. [`RawConfig`]: serde structs with `deny_unknown_fields` whose values keep their source
//!    span ([`toml::Spanned`]); every key is optional. [`RawConfig::resolve`] fills the
//!    defaults (the paper's values, see `configs/example.toml`), so that the *resolved* config
//!    can be written back as TOML and a run repeated exactly.
//! 2. [`Experiment`]: the validated, plain-typed experiment the rest of the program uses.
//!    Validation collects every problem before failing; each names the file, line and column
//!    of the offending value, the key, what was expected, and how to fix it.
//!
//! Only this module knows TOML.

use crate::controller::{ControllerSpec, Variant};
use crate::linalg::Matrix;
use crate::loss::{LossConfig, Obstacle};
use crate::mlp::Activation;
use crate::optim::AdamConfig;
use crate::plant::{
    PAPER_KI_AGENT, PAPER_KP_AGENT, PolePlacement, RobotPhysics, Robots, place_axis,
};
use crate::ren::OutputConvention;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::Range;
use std::path::Path;
use toml::Spanned;

type S<T> = Option<Spanned<T>>;

// ---------------------------------------------------------------------------------------
// Stage 1: raw TOML
// ---------------------------------------------------------------------------------------

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub experiment: Option<RawExperiment>,
    pub plant: Option<RawPlant>,
    pub base_controller: Option<RawBaseController>,
    pub controller: Option<RawController>,
    pub loss: Option<RawLoss>,
    pub data: Option<RawData>,
    pub training: Option<RawTraining>,
    pub true_plant: Option<RawTruePlant>,
}

/// The plant the controller actually runs on, when it differs from the nominal model in
/// `[plant]` (model mismatch, Theorem 2 of the paper). Each constant is given as a value or
/// as a relative change (`mass_change = 0.1` is +10 %), not both.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTruePlant {
    pub mass: S<f64>,
    pub mass_change: S<f64>,
    pub k: S<f64>,
    pub k_change: S<f64>,
    pub b: S<f64>,
    pub b_change: S<f64>,
    pub b2: S<f64>,
    pub b2_change: S<f64>,
    /// Train against the true plant too (default: train on the nominal model, evaluate on the
    /// true plant).
    pub train: S<bool>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    pub name: S<String>,
    pub seed: S<u64>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlant {
    pub agents: S<usize>,
    pub h: S<f64>,
    pub mass: S<f64>,
    pub k: S<f64>,
    pub b: S<f64>,
    pub b2: S<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBaseController {
    /// "paper" (the reference code's gains), "explicit" (k_p, k_i) or "poles" (poles_x, poles_y).
    pub gains: S<String>,
    pub k_p: S<Vec<Vec<f64>>>,
    pub k_i: S<Vec<Vec<f64>>>,
    pub poles_x: S<Vec<f64>>,
    pub poles_y: S<Vec<f64>>,
    pub placement: S<PolePlacement>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub variant: S<Variant>,
    /// "contractive" (the paper) or "lipschitz" (a γ-REN, incremental ℓ2 gain ≤ gamma).
    pub m1: S<crate::controller::M1Kind>,
    pub gamma: S<f64>,
    pub amplification: S<f64>,
    pub ren_state: S<usize>,
    pub ren_nl: S<usize>,
    pub contraction_rate_lb: S<f64>,
    pub posdef_tol: S<f64>,
    pub ren_init_std: S<f64>,
    pub output: S<OutputConvention>,
    pub mlp_hidden: S<Vec<usize>>,
    pub mlp_activation: S<Activation>,
    pub mlp_init_std: S<f64>,
    /// Optional saturation bound A of M1's output (M1 ↦ A·tanh(M1/A)).
    pub m1_bound: S<f64>,
    /// Optional Lipschitz constant of M2, by construction (rpb only).
    pub m2_lipschitz: S<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLoss {
    pub q: S<f64>,
    pub q_speed: S<f64>,
    pub alpha_u: S<f64>,
    pub alpha_col: S<f64>,
    pub min_dist: S<f64>,
    pub alpha_obst: S<f64>,
    pub obstacles: Option<Vec<RawObstacle>>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawObstacle {
    pub center: S<Vec<f64>>,
    pub cov: S<Vec<f64>>,
    pub radius: S<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawData {
    pub horizon: S<usize>,
    pub eval_horizon: S<usize>,
    pub train: S<usize>,
    pub validation: S<usize>,
    pub test: S<usize>,
    pub initial_positions: S<Vec<Vec<f64>>>,
    pub initial_noise: S<f64>,
    pub initial_velocity_noise: S<f64>,
    pub target_tolerance: S<f64>,
    pub reference: Option<RawReference>,
    pub test_reference: Option<RawReference>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawReference {
    /// "fixed" (targets) or "box" (x, y, min_separation).
    pub kind: S<String>,
    pub targets: S<Vec<Vec<f64>>>,
    pub x: S<Vec<f64>>,
    pub y: S<Vec<f64>>,
    pub min_separation: S<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTraining {
    pub epochs: S<usize>,
    pub batch_size: S<usize>,
    pub learning_rate: S<f64>,
    pub lr_final: S<f64>,
    pub log_interval: S<usize>,
    pub shuffle: S<bool>,
    pub adam_beta1: S<f64>,
    pub adam_beta2: S<f64>,
    pub adam_eps: S<f64>,
    /// Train against a family of perturbed plants (one drawn per Adam step).
    pub plant_family: Option<RawPlantFamily>,
}

/// Ranges `[lo, hi]` of relative changes of the plant's constants (`mass_change = [-0.3, 0.3]`
/// is mass · (1 + U[−0.3, 0.3])); the constants not given keep their nominal value.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlantFamily {
    pub mass_change: S<Vec<f64>>,
    pub k_change: S<Vec<f64>>,
    pub b_change: S<Vec<f64>>,
    pub b2_change: S<Vec<f64>>,
}

fn dflt<T>(v: &mut S<T>, value: T) {
    if v.is_none() {
        *v = Some(Spanned::new(0..0, value));
    }
}

impl RawConfig {
    /// Parses TOML text. Structural errors (syntax, unknown keys, wrong types) stop here.
    pub fn parse(text: &str, source: &str) -> Result<RawConfig, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError {
            source: source.to_string(),
            text: text.to_string(),
            issues: vec![Issue {
                span: e.span(),
                key: String::new(),
                message: e.message().trim().to_string(),
                help: Some(
                    "see configs/example.toml for every key, its type and its default".into(),
                ),
            }],
        })
    }

    /// Fills every missing key with its default. `stem` names the experiment if the file
    /// does not.
    pub fn resolve(mut self, stem: &str) -> RawConfig {
        let e = self.experiment.get_or_insert_with(Default::default);
        dflt(&mut e.name, stem.to_string());
        dflt(&mut e.seed, 5);

        let p = self.plant.get_or_insert_with(Default::default);
        let phys = RobotPhysics::PAPER;
        dflt(&mut p.agents, 2);
        dflt(&mut p.h, phys.h);
        dflt(&mut p.mass, phys.mass);
        dflt(&mut p.k, phys.k);
        dflt(&mut p.b, phys.b);
        dflt(&mut p.b2, phys.b2);
        let agents = p.agents.as_ref().map_or(2, |a| *a.get_ref());

        let bc = self.base_controller.get_or_insert_with(Default::default);
        let implied = if bc.k_p.is_some() || bc.k_i.is_some() {
            "explicit"
        } else if bc.poles_x.is_some() || bc.poles_y.is_some() {
            "poles"
        } else {
            "paper"
        };
        dflt(&mut bc.gains, implied.to_string());
        match bc.gains.as_ref().map(|g| g.get_ref().as_str()) {
            Some("paper") => {
                dflt(
                    &mut bc.k_p,
                    PAPER_KP_AGENT.iter().map(|r| r.to_vec()).collect(),
                );
                dflt(
                    &mut bc.k_i,
                    PAPER_KI_AGENT.iter().map(|r| r.to_vec()).collect(),
                );
            }
            Some("poles") => dflt(&mut bc.placement, PolePlacement::ClosedLoop),
            _ => {}
        }

        let c = self.controller.get_or_insert_with(Default::default);
        let spec = ControllerSpec::paper(Variant::Rpb);
        dflt(&mut c.variant, spec.variant);
        dflt(&mut c.m1, spec.m1);
        let lipschitz =
            c.m1.as_ref()
                .is_some_and(|m| *m.get_ref() == crate::controller::M1Kind::Lipschitz);
        if lipschitz {
            dflt(&mut c.gamma, spec.gamma);
            // The γ bound holds for the standard output y = C2 ξ + D21 w + D22 u.
            dflt(&mut c.output, OutputConvention::CurrentState);
        }
        dflt(&mut c.amplification, spec.amplification);
        dflt(&mut c.ren_state, spec.ren_state);
        dflt(&mut c.ren_nl, spec.ren_nl);
        dflt(&mut c.contraction_rate_lb, spec.contraction_rate_lb);
        dflt(&mut c.posdef_tol, spec.posdef_tol);
        dflt(&mut c.ren_init_std, spec.ren_init_std);
        dflt(&mut c.output, spec.output_convention);
        dflt(&mut c.mlp_hidden, spec.mlp_hidden.clone());
        dflt(&mut c.mlp_activation, spec.mlp_activation);
        dflt(&mut c.mlp_init_std, spec.mlp_init_std);

        let l = self.loss.get_or_insert_with(Default::default);
        dflt(&mut l.q, 100.0);
        dflt(&mut l.q_speed, 100.0);
        dflt(&mut l.alpha_u, 0.1 / 400.0);
        dflt(&mut l.alpha_col, 100.0);
        dflt(&mut l.min_dist, 1.0);
        dflt(&mut l.alpha_obst, 5000.0);
        let obstacles = l.obstacles.get_or_insert_with(Vec::new);
        for ob in obstacles.iter_mut() {
            dflt(&mut ob.cov, vec![0.2, 0.2]);
            let sigma = ob
                .cov
                .as_ref()
                .map(|c| {
                    c.get_ref()
                        .iter()
                        .fold(0.0f64, |m, v| m.max(*v))
                        .max(0.0)
                        .sqrt()
                })
                .unwrap_or(0.0);
            dflt(&mut ob.radius, sigma);
        }

        let d = self.data.get_or_insert_with(Default::default);
        dflt(&mut d.horizon, 100);
        let horizon = d.horizon.as_ref().map_or(100, |h| *h.get_ref());
        // A derived default must not raise an error of its own when `horizon` is invalid.
        dflt(&mut d.eval_horizon, 4 * horizon.max(1));
        dflt(&mut d.train, 200);
        dflt(&mut d.validation, 50);
        dflt(&mut d.test, 500);
        let starts: Vec<Vec<f64>> = (0..agents)
            .map(|i| {
                let x = if agents == 1 {
                    0.0
                } else {
                    -2.0 + 4.0 * i as f64 / (agents - 1) as f64
                };
                vec![x, -2.0]
            })
            .collect();
        dflt(&mut d.initial_positions, starts);
        dflt(&mut d.initial_noise, 0.5);
        dflt(&mut d.initial_velocity_noise, 0.0);
        dflt(&mut d.target_tolerance, 0.1);
        let r = d.reference.get_or_insert_with(Default::default);
        resolve_reference(r, agents);
        if let Some(tr) = d.test_reference.as_mut() {
            resolve_reference(tr, agents);
        }

        let t = self.training.get_or_insert_with(Default::default);
        let adam = AdamConfig::default();
        dflt(&mut t.epochs, 300);
        dflt(&mut t.batch_size, 5);
        dflt(&mut t.learning_rate, 2e-3);
        dflt(&mut t.log_interval, 10);
        dflt(&mut t.shuffle, true);
        dflt(&mut t.adam_beta1, adam.beta1);
        dflt(&mut t.adam_beta2, adam.beta2);
        dflt(&mut t.adam_eps, adam.eps);
        self
    }

    /// The resolved config as TOML text (what `config.toml` in a run folder holds).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a config always serialises")
    }
}

fn resolve_reference(r: &mut RawReference, agents: usize) {
    let implied = if r.targets.is_some() { "fixed" } else { "box" };
    dflt(&mut r.kind, implied.to_string());
    if r.kind.as_ref().is_some_and(|k| k.get_ref() == "box") {
        dflt(&mut r.x, vec![-2.0, 2.0]);
        dflt(&mut r.y, vec![2.0, 2.0]);
        dflt(&mut r.min_separation, if agents > 1 { 1.0 } else { 0.0 });
    }
}

// ---------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------

/// One problem in a config: where, which key, what, and how to fix it.
#[derive(Clone, Debug, PartialEq)]
pub struct Issue {
    pub span: Option<Range<usize>>,
    pub key: String,
    pub message: String,
    pub help: Option<String>,
}

/// All problems found in one config file.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    pub source: String,
    pub text: String,
    pub issues: Vec<Issue>,
}

impl std::error::Error for ConfigError {}

/// 1-based (line, column) of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(before.chars().count(), |nl| {
        before[nl + 1..].chars().count()
    }) + 1;
    (line, col)
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.issues.len();
        writeln!(
            f,
            "{}: {} problem{} in the config",
            self.source,
            n,
            if n == 1 { "" } else { "s" }
        )?;
        for is in &self.issues {
            let loc = match &is.span {
                Some(sp) if sp.end > 0 || sp.start > 0 => {
                    let (l, c) = line_col(&self.text, sp.start);
                    format!("{}:{l}:{c}", self.source)
                }
                _ => self.source.clone(),
            };
            let key = if is.key.is_empty() {
                String::new()
            } else {
                format!("{}: ", is.key)
            };
            writeln!(f, "  {loc}: {key}{}", is.message)?;
            if let Some(sp) = &is.span
                && (sp.end > 0 || sp.start > 0)
            {
                let (l, c) = line_col(&self.text, sp.start);
                if let Some(line) = self.text.lines().nth(l - 1) {
                    let width = (sp.end.saturating_sub(sp.start))
                        .clamp(1, line.chars().count().saturating_sub(c - 1).max(1));
                    writeln!(f, "      | {line}")?;
                    writeln!(f, "      | {}{}", " ".repeat(c - 1), "^".repeat(width))?;
                }
            }
            if let Some(h) = &is.help {
                writeln!(f, "      help: {h}")?;
            }
        }
        Ok(())
    }
}

struct Checker {
    issues: Vec<Issue>,
}

impl Checker {
    fn push(
        &mut self,
        span: Option<Range<usize>>,
        key: &str,
        message: impl Into<String>,
        help: Option<&str>,
    ) {
        self.issues.push(Issue {
            span,
            key: key.to_string(),
            message: message.into(),
            help: help.map(str::to_string),
        });
    }

    /// A required value (always present after `resolve`).
    fn get<'a, T>(&mut self, v: &'a S<T>, key: &str) -> Option<&'a Spanned<T>> {
        if v.is_none() {
            self.push(None, key, "missing", Some("add this key"));
        }
        v.as_ref()
    }

    fn float(&mut self, v: &S<f64>, key: &str, ok: impl Fn(f64) -> bool, expect: &str) -> f64 {
        let Some(s) = self.get(v, key) else {
            return f64::NAN;
        };
        let x = *s.get_ref();
        if !x.is_finite() || !ok(x) {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected {expect}"),
                None,
            );
        }
        x
    }

    /// An optional key that, when given, must be a positive finite number.
    fn optional_positive(
        &mut self,
        v: &S<f64>,
        key: &str,
        expect: &str,
        hint: &str,
    ) -> Option<f64> {
        let s = v.as_ref()?;
        let x = *s.get_ref();
        if !(x.is_finite() && x > 0.0) {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected {expect}"),
                Some(hint),
            );
        }
        Some(x)
    }

    fn count(&mut self, v: &S<usize>, key: &str, min: usize) -> usize {
        let Some(s) = self.get(v, key) else {
            return min;
        };
        let x = *s.get_ref();
        if x < min {
            self.push(
                Some(s.span()),
                key,
                format!("is {x}, expected at least {min}"),
                None,
            );
        }
        x
    }
}

// ---------------------------------------------------------------------------------------
// Stage 2: the validated experiment
// ---------------------------------------------------------------------------------------

/// How references are chosen for a set of scenarios.
#[derive(Clone, Debug, PartialEq)]
pub enum ReferenceSpec {
    /// The same targets for every scenario, one [x, y] per agent.
    Fixed(Vec<[f64; 2]>),
    /// Each agent's target uniform in the box, redrawn until all pairs are at least
    /// `min_separation` apart.
    Box {
        x: [f64; 2],
        y: [f64; 2],
        min_separation: f64,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct DataSpec {
    pub horizon: usize,
    pub eval_horizon: usize,
    pub n_train: usize,
    pub n_validation: usize,
    pub n_test: usize,
    pub initial_positions: Vec<[f64; 2]>,
    pub initial_noise: f64,
    pub initial_velocity_noise: f64,
    pub target_tolerance: f64,
    pub reference: ReferenceSpec,
    pub test_reference: Option<ReferenceSpec>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainingSpec {
    pub epochs: usize,
    pub batch_size: usize,
    pub adam: AdamConfig,
    /// Linear decay of the learning rate to this value at the last epoch (none: constant).
    pub lr_final: Option<f64>,
    pub log_interval: usize,
    pub shuffle: bool,
    /// If set, every Adam step's rollouts run on a plant drawn from this family (the
    /// controller's internal model stays the nominal plant).
    pub plant_family: Option<PlantFamily>,
}

/// A family of perturbed plants: each constant is nominal · (1 + c), c uniform in its range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantFamily {
    pub mass: [f64; 2],
    pub k: [f64; 2],
    pub b: [f64; 2],
    pub b2: [f64; 2],
}

impl PlantFamily {
    /// The plant of Adam step `step` (0-based, counted over the whole run) of epoch `epoch`:
    /// a pure function of the seed and the step, so that a resumed run draws the same plants.
    pub fn draw(
        &self,
        nominal: &RobotPhysics,
        seed: u64,
        epoch: usize,
        step: usize,
    ) -> RobotPhysics {
        let mut rng = crate::rng::Rng::derived(seed, &format!("plant_family/{epoch}/{step}"));
        let mut scale = |r: [f64; 2]| 1.0 + r[0] + (r[1] - r[0]) * rng.uniform();
        RobotPhysics {
            h: nominal.h,
            mass: nominal.mass * scale(self.mass),
            k: nominal.k * scale(self.k),
            b: nominal.b * scale(self.b),
            b2: nominal.b2 * scale(self.b2),
        }
    }
}

impl TrainingSpec {
    /// The learning rate used during `epoch` (1-based).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        match self.lr_final {
            None => self.adam.lr,
            Some(lf) if self.epochs > 1 => {
                let frac = (epoch.saturating_sub(1)) as f64 / (self.epochs - 1) as f64;
                self.adam.lr + (lf - self.adam.lr) * frac
            }
            Some(_) => self.adam.lr,
        }
    }
}

/// A validated experiment.
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    pub name: String,
    pub seed: u64,
    pub agents: usize,
    pub physics: RobotPhysics,
    pub k_p: Matrix,
    pub k_i: Matrix,
    pub controller: ControllerSpec,
    pub loss: LossConfig,
    pub data: DataSpec,
    pub training: TrainingSpec,
    /// The true plant's constants when they differ from the nominal model's.
    pub true_physics: Option<RobotPhysics>,
    /// Whether training rollouts run on the true plant.
    pub train_on_true_plant: bool,
    /// The resolved config as TOML (defaults filled in).
    pub resolved_toml: String,
}

/// Command-line overrides of config values (recorded in the resolved config).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    pub epochs: Option<usize>,
    pub seed: Option<u64>,
}

impl Experiment {
    /// Reads, parses and validates a config file.
    pub fn from_file(path: &Path) -> Result<Experiment, crate::error::Error> {
        Self::from_file_with(path, &Overrides::default())
    }

    /// As [`Self::from_file`], with command-line overrides applied before validation.
    pub fn from_file_with(path: &Path, ov: &Overrides) -> Result<Experiment, crate::error::Error> {
        let text = std::fs::read_to_string(path).map_err(|e| crate::error::Error::Input {
            what: format!("cannot read config {}: {e}", path.display()),
            help: Some("check the path; example configs are in configs/".into()),
        })?;
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("experiment");
        Ok(Self::from_str_with(
            &text,
            &path.display().to_string(),
            stem,
            ov,
        )?)
    }

    /// Parses and validates TOML text; `source` names it in messages.
    pub fn from_str(text: &str, source: &str, stem: &str) -> Result<Experiment, ConfigError> {
        Self::from_str_with(text, source, stem, &Overrides::default())
    }

    pub fn from_str_with(
        text: &str,
        source: &str,
        stem: &str,
        ov: &Overrides,
    ) -> Result<Experiment, ConfigError> {
        let mut raw = RawConfig::parse(text, source)?.resolve(stem);
        if let Some(e) = ov.epochs {
            raw.training.get_or_insert_with(Default::default).epochs = Some(Spanned::new(0..0, e));
        }
        if let Some(s) = ov.seed {
            raw.experiment.get_or_insert_with(Default::default).seed = Some(Spanned::new(0..0, s));
        }
        validate(&raw).map_err(|issues| ConfigError {
            source: source.to_string(),
            text: text.to_string(),
            issues,
        })
    }

    /// Whether two experiments are the same apart from the number of epochs (what may change
    /// when a run is resumed).
    pub fn same_except_epochs(&self, other: &Experiment) -> bool {
        let norm = |e: &Experiment| {
            let mut e = e.clone();
            e.training.epochs = 0;
            e.resolved_toml.clear();
            e
        };
        norm(self) == norm(other)
    }

    /// The nominal plant with its base controller (the controller's internal model).
    pub fn robots(&self) -> Robots {
        Robots::new(self.agents, self.physics, &self.k_p, &self.k_i)
    }

    /// The plant the controller runs on: the true plant under mismatch, else the nominal one.
    pub fn true_robots(&self) -> Robots {
        self.robots()
            .with_physics(self.true_physics.unwrap_or(self.physics))
    }

    pub fn state_dim(&self) -> usize {
        4 * self.agents
    }

    pub fn reference_dim(&self) -> usize {
        2 * self.agents
    }
}

fn pair(v: &[f64]) -> Option<[f64; 2]> {
    (v.len() == 2).then(|| [v[0], v[1]])
}

fn validate(raw: &RawConfig) -> Result<Experiment, Vec<Issue>> {
    let mut ck = Checker { issues: Vec::new() };
    let e = raw.experiment.clone().unwrap_or_default();
    let name = ck
        .get(&e.name, "experiment.name")
        .map(|s| s.get_ref().clone())
        .unwrap_or_default();
    if let Some(s) = &e.name
        && (name.is_empty() || name.contains(['/', '\\']) || name == "." || name == "..")
    {
        ck.push(
            Some(s.span()),
            "experiment.name",
            format!("{name:?} cannot name a folder"),
            Some("use letters, digits, '-' and '_'"),
        );
    }
    let seed = ck
        .get(&e.seed, "experiment.seed")
        .map_or(0, |s| *s.get_ref());

    // Plant.
    let p = raw.plant.clone().unwrap_or_default();
    let agents = ck.count(&p.agents, "plant.agents", 1);
    let physics = RobotPhysics {
        h: ck.float(&p.h, "plant.h", |x| x > 0.0, "a positive time step"),
        mass: ck.float(&p.mass, "plant.mass", |x| x > 0.0, "a positive mass"),
        k: ck.float(&p.k, "plant.k", |x| x >= 0.0, "a spring constant ≥ 0"),
        b: ck.float(&p.b, "plant.b", |x| x >= 0.0, "a damping ≥ 0"),
        b2: ck.float(
            &p.b2,
            "plant.b2",
            |x| x >= 0.0,
            "a drag ≥ 0 (0 gives the linear plant)",
        ),
    };

    // Base controller.
    let (k_p, k_i) = base_gains(&mut ck, raw.base_controller.as_ref(), agents, &physics);

    // Controller.
    let c = raw.controller.clone().unwrap_or_default();
    let variant = ck
        .get(&c.variant, "controller.variant")
        .map_or(Variant::Rpb, |s| *s.get_ref());
    let rho_s = ck
        .get(&c.contraction_rate_lb, "controller.contraction_rate_lb")
        .cloned();
    let rho = rho_s.as_ref().map_or(1.0, |s| *s.get_ref());
    if let Some(s) = &rho_s
        && (!rho.is_finite() || rho < 1.0)
    {
        ck.push(
            Some(s.span()),
            "controller.contraction_rate_lb",
            format!("is {rho}, expected ≥ 1"),
            Some("the direct parametrization guarantees contraction (hence ℓp-stability and tracking) only for ρ ≥ 1"),
        );
    }
    let mlp_hidden = ck.get(&c.mlp_hidden, "controller.mlp_hidden").cloned();
    let hidden = mlp_hidden
        .as_ref()
        .map(|s| s.get_ref().clone())
        .unwrap_or_default();
    if let Some(s) = &mlp_hidden {
        if hidden.is_empty() && variant == Variant::Rpb {
            ck.push(Some(s.span()), "controller.mlp_hidden", "is empty, expected at least one hidden layer", Some("M2 must be bounded: its output layer is linear, so it needs a squashing hidden layer, e.g. [15, 20, 14]"));
        }
        if hidden.contains(&0) {
            ck.push(
                Some(s.span()),
                "controller.mlp_hidden",
                format!("{hidden:?} has a zero-width layer"),
                Some("every hidden layer needs at least one unit"),
            );
        }
    }
    let m1_bound = ck.optional_positive(
        &c.m1_bound,
        "controller.m1_bound",
        "a positive bound",
        "omit it for an unsaturated M1",
    );
    let m2_lipschitz = ck.optional_positive(
        &c.m2_lipschitz,
        "controller.m2_lipschitz",
        "a positive Lipschitz constant",
        "omit it for an unconstrained M2, as in the paper",
    );
    if let (Some(s), true) = (&c.m2_lipschitz, variant != Variant::Rpb) {
        ck.push(
            Some(s.span()),
            "controller.m2_lipschitz",
            "is set but only the rpb variant has an M2",
            Some("remove it, or set controller.variant = \"rpb\""),
        );
    }
    let m1 = ck
        .get(&c.m1, "controller.m1")
        .map_or(crate::controller::M1Kind::Contractive, |s| *s.get_ref());
    let gamma = match (&c.gamma, m1) {
        (Some(_), crate::controller::M1Kind::Lipschitz) => ck.float(
            &c.gamma,
            "controller.gamma",
            |x| x > 0.0,
            "a positive gain bound γ",
        ),
        (Some(g), crate::controller::M1Kind::Contractive) => {
            ck.push(
                Some(g.span()),
                "controller.gamma",
                "is set but controller.m1 is \"contractive\"",
                Some("set controller.m1 = \"lipschitz\" for a γ-REN, or remove gamma"),
            );
            1.0
        }
        (None, _) => 1.0,
    };
    if m1 == crate::controller::M1Kind::Lipschitz
        && let Some(o) = &c.output
        && *o.get_ref() != OutputConvention::CurrentState
    {
        ck.push(
            Some(o.span()),
            "controller.output",
            "must be \"current_state\" for a Lipschitz M1",
            Some("the γ bound of the parametrization holds for y = C2 ξ + D21 w + D22 u"),
        );
    }
    let controller = ControllerSpec {
        m1,
        gamma,
        m1_bound,
        m2_lipschitz,
        variant,
        ren_state: ck.count(&c.ren_state, "controller.ren_state", 1),
        ren_nl: ck.count(&c.ren_nl, "controller.ren_nl", 1),
        posdef_tol: ck.float(
            &c.posdef_tol,
            "controller.posdef_tol",
            |x| x > 0.0,
            "a positive number (ε in H = XᵀX + εI)",
        ),
        contraction_rate_lb: rho,
        output_convention: ck
            .get(&c.output, "controller.output")
            .map_or(OutputConvention::UpdatedState, |s| *s.get_ref()),
        mlp_hidden: hidden,
        mlp_activation: ck
            .get(&c.mlp_activation, "controller.mlp_activation")
            .map_or(Activation::Sigmoid, |s| *s.get_ref()),
        amplification: ck.float(
            &c.amplification,
            "controller.amplification",
            |_| true,
            "a finite number",
        ),
        ren_init_std: ck.float(
            &c.ren_init_std,
            "controller.ren_init_std",
            |x| x >= 0.0,
            "a standard deviation ≥ 0",
        ),
        mlp_init_std: ck.float(
            &c.mlp_init_std,
            "controller.mlp_init_std",
            |x| x >= 0.0,
            "a standard deviation ≥ 0",
        ),
    };

    // Loss.
    let l = raw.loss.clone().unwrap_or_default();
    let weight = |ck: &mut Checker, v: &S<f64>, key: &str| {
        let w = ck.float(
            v,
            key,
            |x| x >= 0.0,
            "a weight ≥ 0 (0 switches the term off)",
        );
        (w > 0.0).then_some(w)
    };
    let mut obstacles = Vec::new();
    for (i, ob) in l.obstacles.clone().unwrap_or_default().iter().enumerate() {
        let key = |k: &str| format!("loss.obstacles[{i}].{k}");
        let center = match ck.get(&ob.center, &key("center")) {
            Some(s) => match pair(s.get_ref()).filter(|c| c.iter().all(|v| v.is_finite())) {
                Some(c) => c,
                None => {
                    ck.push(
                        Some(s.span()),
                        &key("center"),
                        format!("is {:?}, expected [x, y]", s.get_ref()),
                        None,
                    );
                    [0.0; 2]
                }
            },
            None => [0.0; 2],
        };
        let cov = match ob.cov.as_ref() {
            Some(s) => {
                match pair(s.get_ref()).filter(|c| c.iter().all(|v| v.is_finite() && *v > 0.0)) {
                    Some(c) => c,
                    None => {
                        ck.push(
                            Some(s.span()),
                            &key("cov"),
                            format!(
                                "is {:?}, expected [σ²x, σ²y] with both variances > 0",
                                s.get_ref()
                            ),
                            Some("the obstacle is a Gaussian bump with diagonal covariance"),
                        );
                        [1.0; 2]
                    }
                }
            }
            None => [1.0; 2],
        };
        let radius = ck.float(&ob.radius, &key("radius"), |x| x >= 0.0, "a radius ≥ 0");
        obstacles.push(Obstacle {
            center,
            cov,
            radius,
        });
    }
    let loss = LossConfig {
        q: weight(&mut ck, &l.q, "loss.q"),
        q_speed: weight(&mut ck, &l.q_speed, "loss.q_speed"),
        alpha_u: weight(&mut ck, &l.alpha_u, "loss.alpha_u"),
        alpha_col: weight(&mut ck, &l.alpha_col, "loss.alpha_col"),
        min_dist: ck.float(
            &l.min_dist,
            "loss.min_dist",
            |x| x > 0.0,
            "a positive distance",
        ),
        alpha_obst: weight(&mut ck, &l.alpha_obst, "loss.alpha_obst"),
        obstacles,
    };

    // Data.
    let d = raw.data.clone().unwrap_or_default();
    let horizon = ck.count(&d.horizon, "data.horizon", 1);
    let eval_horizon = ck.count(&d.eval_horizon, "data.eval_horizon", 1);
    let n_train = ck.count(&d.train, "data.train", 1);
    let n_validation = ck.count(&d.validation, "data.validation", 1);
    let n_test = ck.count(&d.test, "data.test", 1);
    let initial_positions = match ck.get(&d.initial_positions, "data.initial_positions") {
        Some(s) => {
            let v: Vec<Option<[f64; 2]>> = s.get_ref().iter().map(|p| pair(p)).collect();
            if v.len() != agents
                || v.iter()
                    .any(|p| p.is_none_or(|p| !p.iter().all(|x| x.is_finite())))
            {
                ck.push(
                    Some(s.span()),
                    "data.initial_positions",
                    format!(
                        "has {} entries, expected {agents} pairs [x, y] (one per agent)",
                        v.len()
                    ),
                    None,
                );
                vec![[0.0; 2]; agents]
            } else {
                v.into_iter().flatten().collect()
            }
        }
        None => vec![[0.0; 2]; agents],
    };
    let reference = reference_spec(&mut ck, d.reference.as_ref(), "data.reference", agents);
    let test_reference = d
        .test_reference
        .as_ref()
        .map(|r| reference_spec(&mut ck, Some(r), "data.test_reference", agents));
    let data = DataSpec {
        horizon,
        eval_horizon,
        n_train,
        n_validation,
        n_test,
        initial_positions,
        initial_noise: ck.float(
            &d.initial_noise,
            "data.initial_noise",
            |x| x >= 0.0,
            "a standard deviation ≥ 0",
        ),
        initial_velocity_noise: ck.float(
            &d.initial_velocity_noise,
            "data.initial_velocity_noise",
            |x| x >= 0.0,
            "a standard deviation ≥ 0",
        ),
        target_tolerance: ck.float(
            &d.target_tolerance,
            "data.target_tolerance",
            |x| x > 0.0,
            "a positive distance",
        ),
        reference,
        test_reference,
    };

    // Training.
    let t = raw.training.clone().unwrap_or_default();
    let batch_s = ck.get(&t.batch_size, "training.batch_size").cloned();
    let batch_size = ck.count(&t.batch_size, "training.batch_size", 1);
    if let Some(s) = &batch_s
        && batch_size > n_train
    {
        ck.push(
            Some(s.span()),
            "training.batch_size",
            format!("is {batch_size}, larger than the training set ({n_train} scenarios)"),
            Some("lower training.batch_size or raise data.train"),
        );
    }
    let lr = ck.float(
        &t.learning_rate,
        "training.learning_rate",
        |x| x > 0.0,
        "a positive learning rate",
    );
    let lr_final = t.lr_final.as_ref().map(|s| {
        let x = *s.get_ref();
        if !(x.is_finite() && x >= 0.0) {
            ck.push(
                Some(s.span()),
                "training.lr_final",
                format!("is {x}, expected a learning rate ≥ 0"),
                None,
            );
        }
        x
    });
    let training = TrainingSpec {
        epochs: ck.count(&t.epochs, "training.epochs", 0),
        batch_size,
        adam: AdamConfig {
            lr,
            beta1: ck.float(
                &t.adam_beta1,
                "training.adam_beta1",
                |x| (0.0..1.0).contains(&x),
                "a number in [0, 1)",
            ),
            beta2: ck.float(
                &t.adam_beta2,
                "training.adam_beta2",
                |x| (0.0..1.0).contains(&x),
                "a number in [0, 1)",
            ),
            eps: ck.float(
                &t.adam_eps,
                "training.adam_eps",
                |x| x > 0.0,
                "a positive number",
            ),
        },
        lr_final,
        log_interval: ck.count(&t.log_interval, "training.log_interval", 1),
        shuffle: ck
            .get(&t.shuffle, "training.shuffle")
            .is_none_or(|s| *s.get_ref()),
        plant_family: t.plant_family.as_ref().map(|f| PlantFamily {
            mass: change_range(&mut ck, &f.mass_change, "mass", true),
            k: change_range(&mut ck, &f.k_change, "k", false),
            b: change_range(&mut ck, &f.b_change, "b", false),
            b2: change_range(&mut ck, &f.b2_change, "b2", false),
        }),
    };

    let (true_physics, train_on_true_plant) = match raw.true_plant.as_ref() {
        Some(tp) => {
            let tp_phys = true_physics(&mut ck, tp, &physics);
            let train = tp.train.as_ref().filter(|t| *t.get_ref());
            if let (Some(t), Some(_)) = (train, &training.plant_family) {
                ck.push(
                    Some(t.span()),
                    "true_plant.train",
                    "is true, but [training.plant_family] is given too",
                    Some("train either on the true plant or on a family of plants"),
                );
            }
            (Some(tp_phys), train.is_some())
        }
        None => (None, false),
    };

    if !ck.issues.is_empty() {
        // In file order; problems without a position (derived values) last.
        ck.issues.sort_by_key(|is| {
            is.span
                .as_ref()
                .filter(|sp| sp.end > 0)
                .map_or(usize::MAX, |sp| sp.start)
        });
        return Err(ck.issues);
    }
    Ok(Experiment {
        name,
        seed,
        agents,
        physics,
        k_p,
        k_i,
        controller,
        loss,
        data,
        training,
        true_physics,
        train_on_true_plant,
        resolved_toml: raw.to_toml(),
    })
}

/// A range `[lo, hi]` of relative changes of one constant in `[training.plant_family]`
/// (`[0, 0]` when not given).
fn change_range(ck: &mut Checker, v: &S<Vec<f64>>, key: &str, positive: bool) -> [f64; 2] {
    let Some(s) = v.as_ref() else {
        return [0.0, 0.0];
    };
    let r = s.get_ref();
    let ok = r.len() == 2
        && r.iter().all(|x| x.is_finite())
        && r[0] <= r[1]
        && if positive { r[0] > -1.0 } else { r[0] >= -1.0 };
    if !ok {
        ck.push(
            Some(s.span()),
            &format!("training.plant_family.{key}_change"),
            format!(
                "is {r:?}, expected [lo, hi] with {} lo ≤ hi (relative changes: -0.3 is −30 %)",
                if positive { "-1 <" } else { "-1 ≤" }
            ),
            Some("e.g. [-0.3, 0.3] for ±30 %"),
        );
        return [0.0, 0.0];
    }
    [r[0], r[1]]
}

/// A value or a relative change of one constant of the true plant.
fn perturbed(
    ck: &mut Checker,
    value: &S<f64>,
    change: &S<f64>,
    key: &str,
    nominal: f64,
    min: f64,
) -> f64 {
    let out = match (value, change) {
        (Some(v), Some(c)) => {
            ck.push(
                Some(c.span()),
                &format!("true_plant.{key}_change"),
                format!("given together with true_plant.{key}"),
                Some("give either the value or the relative change"),
            );
            *v.get_ref()
        }
        (Some(v), None) => *v.get_ref(),
        (None, Some(c)) => nominal * (1.0 + c.get_ref()),
        (None, None) => nominal,
    };
    if !out.is_finite() || out < min {
        let sp = value.as_ref().or(change.as_ref()).map(|s| s.span());
        ck.push(
            sp,
            &format!("true_plant.{key}"),
            format!("is {out}, expected a finite value ≥ {min}"),
            None,
        );
    }
    out
}

fn true_physics(ck: &mut Checker, tp: &RawTruePlant, nominal: &RobotPhysics) -> RobotPhysics {
    let mass = perturbed(
        ck,
        &tp.mass,
        &tp.mass_change,
        "mass",
        nominal.mass,
        f64::MIN_POSITIVE,
    );
    RobotPhysics {
        h: nominal.h,
        mass,
        k: perturbed(ck, &tp.k, &tp.k_change, "k", nominal.k, 0.0),
        b: perturbed(ck, &tp.b, &tp.b_change, "b", nominal.b, 0.0),
        b2: perturbed(ck, &tp.b2, &tp.b2_change, "b2", nominal.b2, 0.0),
    }
}

/// Parses a mismatch given on the command line, e.g. `mass=+10%,b2=-30%` or `mass=1.3`,
/// into a `[true_plant]` table of the experiment.
pub fn apply_mismatch(exp: &Experiment, spec: &str) -> Result<Experiment, String> {
    let mut phys = exp.true_physics.unwrap_or(exp.physics);
    for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (key, val) = item
            .split_once('=')
            .ok_or_else(|| format!("{item:?}: expected KEY=VALUE, e.g. mass=+10%"))?;
        let (key, val) = (key.trim(), val.trim());
        let nominal = match key {
            "mass" => exp.physics.mass,
            "k" => exp.physics.k,
            "b" => exp.physics.b,
            "b2" => exp.physics.b2,
            _ => {
                return Err(format!(
                    "{key:?}: unknown plant constant (expected mass, k, b or b2)"
                ));
            }
        };
        let x = if let Some(pct) = val.strip_suffix('%') {
            let p: f64 = pct
                .parse()
                .map_err(|_| format!("{item:?}: {pct:?} is not a number"))?;
            nominal * (1.0 + p / 100.0)
        } else {
            val.parse()
                .map_err(|_| format!("{item:?}: {val:?} is not a number (or a change like +10%)"))?
        };
        if !x.is_finite() || x < 0.0 || (key == "mass" && x <= 0.0) {
            return Err(format!(
                "{item:?}: gives {key} = {x}, expected a positive value"
            ));
        }
        match key {
            "mass" => phys.mass = x,
            "k" => phys.k = x,
            "b" => phys.b = x,
            _ => phys.b2 = x,
        }
    }
    let mut e = exp.clone();
    e.true_physics = Some(phys);
    Ok(e)
}

fn base_gains(
    ck: &mut Checker,
    bc: Option<&RawBaseController>,
    agents: usize,
    phys: &RobotPhysics,
) -> (Matrix, Matrix) {
    let fallback = Robots::tile_agent_gains(agents, &PAPER_KP_AGENT, &PAPER_KI_AGENT);
    let Some(bc) = bc else { return fallback };
    let Some(gains) = ck.get(&bc.gains, "base_controller.gains").cloned() else {
        return fallback;
    };
    match gains.get_ref().as_str() {
        "paper" | "explicit" => {
            let block = |ck: &mut Checker,
                         v: &S<Vec<Vec<f64>>>,
                         key: &str,
                         cols: usize|
             -> Option<Vec<Vec<f64>>> {
                let s = ck.get(v, key)?;
                let m = s.get_ref();
                if m.len() != 2
                    || m.iter()
                        .any(|r| r.len() != cols || r.iter().any(|x| !x.is_finite()))
                {
                    ck.push(
                        Some(s.span()),
                        key,
                        format!("expected one agent's 2 × {cols} block of finite gains"),
                        Some(if cols == 4 {
                            "rows are the x and y forces, columns px, py, qx, qy"
                        } else {
                            "rows are the x and y forces, columns the x and y integrators"
                        }),
                    );
                    return None;
                }
                Some(m.clone())
            };
            let kp = block(ck, &bc.k_p, "base_controller.k_p", 4);
            let ki = block(ck, &bc.k_i, "base_controller.k_i", 2);
            match (kp, ki) {
                (Some(kp), Some(ki)) => {
                    let kp: [[f64; 4]; 2] = [
                        [kp[0][0], kp[0][1], kp[0][2], kp[0][3]],
                        [kp[1][0], kp[1][1], kp[1][2], kp[1][3]],
                    ];
                    let ki: [[f64; 2]; 2] = [[ki[0][0], ki[0][1]], [ki[1][0], ki[1][1]]];
                    Robots::tile_agent_gains(agents, &kp, &ki)
                }
                _ => fallback,
            }
        }
        "poles" => {
            let placement = bc
                .placement
                .as_ref()
                .map_or(PolePlacement::ClosedLoop, |s| *s.get_ref());
            let mut axis = |v: &S<Vec<f64>>, key: &str| -> Option<[f64; 3]> {
                let s = ck.get(v, key)?;
                let p = s.get_ref();
                if p.len() != 3 || p.iter().any(|z| !(z.is_finite() && z.abs() < 1.0)) {
                    ck.push(
                        Some(s.span()),
                        key,
                        format!(
                            "is {p:?}, expected 3 real discrete-time poles inside the unit circle"
                        ),
                        Some("e.g. the paper's exp(h·[-3, -4, -2]) = [0.8607, 0.8187, 0.9048]"),
                    );
                    return None;
                }
                Some([p[0], p[1], p[2]])
            };
            let px = axis(&bc.poles_x, "base_controller.poles_x");
            let py = axis(&bc.poles_y, "base_controller.poles_y");
            match (px, py) {
                (Some(px), Some(py)) => Robots::gain_matrices(
                    agents,
                    place_axis(phys, px, placement),
                    place_axis(phys, py, placement),
                ),
                _ => fallback,
            }
        }
        other => {
            ck.push(
                Some(gains.span()),
                "base_controller.gains",
                format!("is {other:?}, expected \"paper\", \"explicit\" or \"poles\""),
                None,
            );
            fallback
        }
    }
}

fn reference_spec(
    ck: &mut Checker,
    r: Option<&RawReference>,
    key: &str,
    agents: usize,
) -> ReferenceSpec {
    let fallback = ReferenceSpec::Fixed(vec![[0.0; 2]; agents]);
    let Some(r) = r else { return fallback };
    let Some(kind) = ck.get(&r.kind, &format!("{key}.kind")).cloned() else {
        return fallback;
    };
    match kind.get_ref().as_str() {
        "fixed" => {
            let k = format!("{key}.targets");
            let Some(s) = ck.get(&r.targets, &k) else {
                return fallback;
            };
            let v: Vec<Option<[f64; 2]>> = s.get_ref().iter().map(|p| pair(p)).collect();
            if v.len() != agents
                || v.iter()
                    .any(|p| p.is_none_or(|p| !p.iter().all(|x| x.is_finite())))
            {
                ck.push(
                    Some(s.span()),
                    &k,
                    format!(
                        "has {} entries, expected {agents} pairs [x, y] (one target per agent)",
                        v.len()
                    ),
                    None,
                );
                return fallback;
            }
            ReferenceSpec::Fixed(v.into_iter().flatten().collect())
        }
        "box" => {
            let mut interval = |v: &S<Vec<f64>>, name: &str| -> [f64; 2] {
                let k = format!("{key}.{name}");
                match ck.get(v, &k) {
                    Some(s) => match pair(s.get_ref())
                        .filter(|p| p[0].is_finite() && p[1].is_finite() && p[0] <= p[1])
                    {
                        Some(p) => p,
                        None => {
                            ck.push(
                                Some(s.span()),
                                &k,
                                format!(
                                    "is {:?}, expected [low, high] with low ≤ high",
                                    s.get_ref()
                                ),
                                None,
                            );
                            [0.0; 2]
                        }
                    },
                    None => [0.0; 2],
                }
            };
            let x = interval(&r.x, "x");
            let y = interval(&r.y, "y");
            let k = format!("{key}.min_separation");
            let min_separation = ck.float(&r.min_separation, &k, |v| v >= 0.0, "a distance ≥ 0");
            if agents >= 2 && min_separation.is_finite() && min_separation > 0.0 {
                // The farthest two points of a box are its diagonal; more agents need more
                // room, checked by trying to draw a configuration.
                let diag = ((x[1] - x[0]).powi(2) + (y[1] - y[0]).powi(2)).sqrt();
                let feasible = diag >= min_separation
                    && crate::scenario::sample_separated(
                        &mut crate::rng::Rng::seed_from_u64(0),
                        x,
                        y,
                        min_separation,
                        agents,
                        20_000,
                    )
                    .is_some();
                if !feasible {
                    ck.push(
                        r.min_separation.as_ref().map(|s| s.span()),
                        &k,
                        format!("{min_separation} cannot be met by {agents} targets in the box x ∈ [{}, {}], y ∈ [{}, {}] (diagonal {diag:.3})", x[0], x[1], y[0], y[1]),
                        Some("enlarge the box or lower min_separation"),
                    );
                }
            }
            ReferenceSpec::Box {
                x,
                y,
                min_separation,
            }
        }
        other => {
            ck.push(
                Some(kind.span()),
                &format!("{key}.kind"),
                format!("is {other:?}, expected \"fixed\" or \"box\""),
                None,
            );
            fallback
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Experiment, ConfigError> {
        Experiment::from_str(text, "test.toml", "test")
    }

    /// The error message of a config that must be refused.
    fn refused(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn empty_config_gives_the_paper_defaults() {
        let e = parse("").unwrap();
        assert_eq!(e.name, "test");
        assert_eq!(e.agents, 2);
        assert_eq!(e.physics, RobotPhysics::PAPER);
        assert_eq!(e.controller, ControllerSpec::paper(Variant::Rpb));
        assert_eq!(e.k_p, Robots::paper(2).k_p());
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
        assert!(msg.contains("test.toml:2:1"), "{msg}");
        assert!(msg.contains("unknown field `mas`"), "{msg}");
        let err = refused("[data]\nhorizon = \"long\"\n");
        assert!(err.contains("test.toml:2:11"), "{err}");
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
        assert_eq!(f.mass, [-0.3, 0.3]);
        assert_eq!(f.b2, [0.0, 0.0]);
        let p = f.draw(&e.physics, 1, 1, 0);
        assert!((p.mass / e.physics.mass - 1.0).abs() <= 0.3);
        assert_eq!(p.b2, e.physics.b2);
        assert_eq!(p, f.draw(&e.physics, 1, 1, 0));
        assert_ne!(p, f.draw(&e.physics, 1, 1, 1));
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

    #[test]
    fn poles_give_gains_and_bad_poles_are_rejected() {
        let e =
            parse("[base_controller]\npoles_x = [0.86, 0.82, 0.9]\npoles_y = [0.86, 0.82, 0.9]\n")
                .unwrap();
        assert!(e.k_p[(0, 0)] > 0.0);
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
