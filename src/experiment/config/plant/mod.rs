//! `[plant]` and `[base_controller]`: the base system, the plant with the controller that
//! already tracks references. Together they build a [`BuiltinPlant`] (nominal: the
//! controller's internal model). `[plant] kind` chooses the plant; each kind's keys,
//! defaults and checks are in its own file:
//!
//! | `kind` | file | `[plant]` keys | `[base_controller] gains` |
//! |---|---|---|---|
//! | `"robots"` (default) | [`robots`] | `agents`, `h`, `mass`, `k`, `b`, `b2` | `"paper"`, `"explicit"`, `"poles"` |
//! | `"linear"` | [`linear`] | `A`, `B`, `C`, `h`, `velocities` | `"lqr"` (`Q`, `R`), `"poles"`, `"explicit"` |
//! | `"pendulum"` | [`pendulum`] | `links`, `h`, `mass`, `length`, `b`, `g` | `"poles"` (`poles`, `about`), `"explicit"` |
//! | `"equations"` | [`equations`] | `states`, `inputs`, `params`, `equations`, `outputs`, `h`, `integrator`, `substeps`, `velocities`, `planar_agents` | `"lqr"`, `"poles"`, `"explicit"` (with `x_op`, `u_op`), `"equations"` (`states`, `equations`) |
//!
//! Every kind also has the names and units of its signals ([`signals`]: `state_names`,
//! `state_units`, `output_names`, `output_units`, `input_names`, `input_units`).
//!
//! A key of another kind is an error that names the kinds it belongs to. A robots config
//! that does not write `kind` resolves to exactly the TOML it did before kinds existed, so
//! that its runs are unchanged.

pub mod equations;
pub mod linear;
pub mod pendulum;
pub mod robots;
pub(crate) mod signals;
#[cfg(test)]
mod tests;

use super::diagnostics::{Checker, S};
use crate::core::linalg::Matrix;
use crate::core::plant::BuiltinPlant;
use crate::core::plant::robots::PolePlacement;
use serde::{Deserialize, Serialize};
use std::ops::Range;

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPlant {
    /// "robots" (the default when absent), "linear" or "pendulum".
    pub kind: S<String>,
    pub agents: S<usize>,
    pub h: S<f64>,
    pub mass: S<f64>,
    pub k: S<f64>,
    pub b: S<f64>,
    pub b2: S<f64>,
    pub links: S<usize>,
    pub length: S<f64>,
    pub g: S<f64>,
    #[serde(rename = "A")]
    pub a_matrix: S<Vec<Vec<f64>>>,
    #[serde(rename = "B")]
    pub b_matrix: S<Vec<Vec<f64>>>,
    #[serde(rename = "C")]
    pub c_matrix: S<Vec<Vec<f64>>>,
    pub velocities: S<Vec<usize>>,
    pub states: equations::Strings,
    pub inputs: equations::Strings,
    pub params: equations::Params,
    pub equations: equations::Strings,
    pub outputs: equations::Strings,
    pub integrator: S<String>,
    pub substeps: S<usize>,
    pub planar_agents: S<bool>,
    pub state_names: equations::Strings,
    pub state_units: equations::Strings,
    pub output_names: equations::Strings,
    pub output_units: equations::Strings,
    pub input_names: equations::Strings,
    pub input_units: equations::Strings,
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawBaseController {
    /// robots: "paper", "explicit" or "poles"; linear: "lqr", "poles" or "explicit";
    /// pendulum: "poles" or "explicit".
    pub gains: S<String>,
    pub k_p: S<Vec<Vec<f64>>>,
    pub k_i: S<Vec<Vec<f64>>>,
    pub poles_x: S<Vec<f64>>,
    pub poles_y: S<Vec<f64>>,
    pub placement: S<PolePlacement>,
    pub poles: S<Vec<Pole>>,
    pub about: S<f64>,
    #[serde(rename = "Q")]
    pub q: S<Weights>,
    #[serde(rename = "R")]
    pub r: S<Weights>,
    pub x_op: S<Vec<f64>>,
    pub u_op: S<Vec<f64>>,
    pub states: equations::Strings,
    pub equations: equations::Strings,
}

/// A discrete-time pole: a real number, or `[re, im]`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub(crate) enum Pole {
    Real(f64),
    Complex([f64; 2]),
}

/// A weight matrix of the LQR cost: its diagonal, or the full matrix.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub(crate) enum Weights {
    Diagonal(Vec<f64>),
    Full(Vec<Vec<f64>>),
}

/// The kinds, and which of them have each `[plant]` key.
const PLANT_KEYS: [(&str, &[&str]); 28] = [
    ("kind", &["robots", "linear", "pendulum", "equations"]),
    ("agents", &["robots"]),
    ("h", &["robots", "linear", "pendulum", "equations"]),
    ("mass", &["robots", "pendulum"]),
    ("k", &["robots"]),
    ("b", &["robots", "pendulum"]),
    ("b2", &["robots"]),
    ("links", &["pendulum"]),
    ("length", &["pendulum"]),
    ("g", &["pendulum"]),
    ("A", &["linear"]),
    ("B", &["linear"]),
    ("C", &["linear"]),
    ("velocities", &["linear", "equations"]),
    ("states", &["equations"]),
    ("inputs", &["equations"]),
    ("params", &["equations"]),
    ("equations", &["equations"]),
    ("outputs", &["equations"]),
    ("integrator", &["equations"]),
    ("substeps", &["equations"]),
    ("planar_agents", &["equations"]),
    signals::KEYS[0],
    signals::KEYS[1],
    signals::KEYS[2],
    signals::KEYS[3],
    signals::KEYS[4],
    signals::KEYS[5],
];

/// Which kinds have each `[base_controller]` key.
const BASE_KEYS: [(&str, &[&str]); 14] = [
    ("gains", &["robots", "linear", "pendulum", "equations"]),
    ("k_p", &["robots", "linear", "pendulum", "equations"]),
    ("k_i", &["robots", "linear", "pendulum", "equations"]),
    ("poles_x", &["robots"]),
    ("poles_y", &["robots"]),
    ("placement", &["robots"]),
    ("poles", &["linear", "pendulum", "equations"]),
    ("about", &["pendulum"]),
    ("Q", &["linear", "equations"]),
    ("R", &["linear", "equations"]),
    ("x_op", &["equations"]),
    ("u_op", &["equations"]),
    ("states", &["equations"]),
    ("equations", &["equations"]),
];

fn span<T>(v: &S<T>) -> Option<Range<usize>> {
    v.as_ref().map(|s| s.span())
}

/// What other sections need to know of the plant before it is built: its kind and its
/// sizes as far as the raw keys tell them.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct PlantShape {
    pub kind: &'static str,
    /// (state dimension n, reference dimension p), if the keys that fix them are usable.
    pub dims: Option<(usize, usize)>,
    /// The robots' number of agents (1 for other kinds).
    pub agents: usize,
    /// The components of x that are velocities (as far as the raw keys tell them).
    pub velocities: Vec<usize>,
    /// Whether the outputs are planar agents' positions (the robots, or an equations plant
    /// with `planar_agents`): the collision and obstacle terms and the robots' reference
    /// keys apply.
    pub planar_agents: bool,
}

impl PlantShape {
    pub(crate) fn is_robots(&self) -> bool {
        self.kind == "robots"
    }

    /// See [`Self::planar_agents`].
    pub fn planar(&self) -> bool {
        self.planar_agents
    }
}

impl RawPlant {
    /// The kind as written, "robots" when absent or unknown (an unknown kind is reported by
    /// [`validate`]).
    pub(crate) fn kind_name(&self) -> &'static str {
        let written = self.kind.as_ref().map(|k| k.get_ref().as_str());
        BuiltinPlant::KINDS
            .into_iter()
            .find(|k| Some(*k) == written)
            .unwrap_or("robots")
    }

    /// The keys that are set, with their spans, in [`PLANT_KEYS`] order.
    fn present(&self) -> [(&'static str, Option<Range<usize>>); 28] {
        [
            ("kind", span(&self.kind)),
            ("agents", span(&self.agents)),
            ("h", span(&self.h)),
            ("mass", span(&self.mass)),
            ("k", span(&self.k)),
            ("b", span(&self.b)),
            ("b2", span(&self.b2)),
            ("links", span(&self.links)),
            ("length", span(&self.length)),
            ("g", span(&self.g)),
            ("A", span(&self.a_matrix)),
            ("B", span(&self.b_matrix)),
            ("C", span(&self.c_matrix)),
            ("velocities", span(&self.velocities)),
            ("states", span(&self.states)),
            ("inputs", span(&self.inputs)),
            ("params", span(&self.params)),
            ("equations", span(&self.equations)),
            ("outputs", span(&self.outputs)),
            ("integrator", span(&self.integrator)),
            ("substeps", span(&self.substeps)),
            ("planar_agents", span(&self.planar_agents)),
            ("state_names", span(&self.state_names)),
            ("state_units", span(&self.state_units)),
            ("output_names", span(&self.output_names)),
            ("output_units", span(&self.output_units)),
            ("input_names", span(&self.input_names)),
            ("input_units", span(&self.input_units)),
        ]
    }

    /// Fills the defaults of its kind (and of `[base_controller]`, whose defaults depend on
    /// the plant).
    pub(super) fn resolve(&mut self, base: &mut RawBaseController) {
        match self.kind_name() {
            "linear" => linear::resolve(self, base),
            "pendulum" => pendulum::resolve(self, base),
            "equations" => equations::resolve(self, base),
            _ => {
                self.resolve_robots();
                base.resolve_robots();
            }
        }
    }

    /// The kind and the sizes other sections' defaults and checks need.
    pub(crate) fn shape(&self) -> PlantShape {
        let kind = self.kind_name();
        match kind {
            "linear" => PlantShape {
                kind,
                dims: linear::dims(self),
                agents: 1,
                velocities: self
                    .velocities
                    .as_ref()
                    .map_or_else(Vec::new, |v| v.get_ref().clone()),
                planar_agents: false,
            },
            "equations" => {
                let dims = equations::dims(self);
                let planar = self.planar_agents.as_ref().is_some_and(|p| *p.get_ref());
                PlantShape {
                    kind,
                    dims,
                    agents: if planar {
                        dims.map_or(1, |d| (d.1 / 2).max(1))
                    } else {
                        1
                    },
                    velocities: self
                        .velocities
                        .as_ref()
                        .map_or_else(Vec::new, |v| v.get_ref().clone()),
                    planar_agents: planar,
                }
            }
            "pendulum" => {
                let links = self.links.as_ref().map_or(1, |l| *l.get_ref());
                PlantShape {
                    kind,
                    dims: (links > 0).then_some((2 * links, links)),
                    agents: 1,
                    velocities: (0..links).map(|i| 2 * i + 1).collect(),
                    planar_agents: false,
                }
            }
            _ => {
                let agents = self.agents();
                PlantShape {
                    kind,
                    dims: (agents > 0).then_some((4 * agents, 2 * agents)),
                    agents,
                    velocities: (0..agents).flat_map(|i| [4 * i + 2, 4 * i + 3]).collect(),
                    planar_agents: true,
                }
            }
        }
    }
}

impl RawBaseController {
    fn present(&self) -> [(&'static str, Option<Range<usize>>); 14] {
        [
            ("gains", span(&self.gains)),
            ("k_p", span(&self.k_p)),
            ("k_i", span(&self.k_i)),
            ("poles_x", span(&self.poles_x)),
            ("poles_y", span(&self.poles_y)),
            ("placement", span(&self.placement)),
            ("poles", span(&self.poles)),
            ("about", span(&self.about)),
            ("Q", span(&self.q)),
            ("R", span(&self.r)),
            ("x_op", span(&self.x_op)),
            ("u_op", span(&self.u_op)),
            ("states", span(&self.states)),
            ("equations", span(&self.equations)),
        ]
    }
}

/// Reports every key of `present` that the kind does not have.
fn refuse_foreign_keys(
    checker: &mut Checker,
    section: &str,
    kind: &str,
    table: &[(&str, &[&str])],
    present: &[(&'static str, Option<Range<usize>>)],
) {
    for (key, sp) in present {
        let Some(sp) = sp else { continue };
        let kinds = table
            .iter()
            .find(|(k, _)| k == key)
            .map_or(&[][..], |(_, kinds)| *kinds);
        if !kinds.contains(&kind) {
            checker.foreign_key(sp.clone(), &format!("{section}.{key}"), kinds, kind);
        }
    }
}

/// The nominal plant with its base controller, from both sections; `None` when they are
/// unusable (the problems are in `checker`).
pub(super) fn validate(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
) -> Option<BuiltinPlant> {
    if let Some(k) = &plant.kind
        && !BuiltinPlant::KINDS.contains(&k.get_ref().as_str())
    {
        checker.push(
            Some(k.span()),
            "plant.kind",
            format!(
                "is {:?}, expected one of {}",
                k.get_ref(),
                BuiltinPlant::KINDS.map(|k| format!("{k:?}")).join(", ")
            ),
            Some("the robots are the default; see configs/example.toml, configs/linear.toml, configs/pendulum.toml and configs/cartpole_equations.toml"),
        );
        return None;
    }
    let kind = plant.kind_name();
    refuse_foreign_keys(checker, "plant", kind, &PLANT_KEYS, &plant.present());
    refuse_foreign_keys(
        checker,
        "base_controller",
        kind,
        &BASE_KEYS,
        &base.present(),
    );
    match kind {
        "linear" => linear::validate(checker, plant, base),
        "pendulum" => pendulum::validate(checker, plant, base),
        "equations" => equations::validate(checker, plant, base),
        _ => Some(robots::validate(checker, plant, base)),
    }
}

/// A matrix key: a non-empty list of equally long rows of finite numbers, of `rows` × `cols`
/// where given. `what` says what the matrix is, for the message.
pub(super) fn matrix(
    checker: &mut Checker,
    v: &S<Vec<Vec<f64>>>,
    key: &str,
    shape: (Option<usize>, Option<usize>),
    what: &str,
) -> Option<Matrix> {
    let s = checker.get(v, key)?;
    matrix_of(checker, s.get_ref(), Some(s.span()), key, shape, what)
}

/// [`matrix`] of a value already taken out of its key.
pub(super) fn matrix_of(
    checker: &mut Checker,
    rows: &[Vec<f64>],
    sp: Option<Range<usize>>,
    key: &str,
    (want_rows, want_cols): (Option<usize>, Option<usize>),
    what: &str,
) -> Option<Matrix> {
    let size = |n: Option<usize>| n.map_or("any number of".to_string(), |n| n.to_string());
    let expected = format!(
        "expected {what}: {} rows of {} columns, e.g. [[1.0, 0.1], [0.0, 1.0]]",
        size(want_rows),
        size(want_cols)
    );
    let Some(m) = Matrix::from_rows(rows).filter(|m| m.rows() > 0 && m.cols() > 0) else {
        checker.push(
            sp,
            key,
            format!("is not a matrix (rows of different lengths, or empty); {expected}"),
            Some("a matrix is a list of rows: [[row 0], [row 1], …]"),
        );
        return None;
    };
    if want_rows.is_some_and(|r| r != m.rows()) || want_cols.is_some_and(|c| c != m.cols()) {
        checker.push(
            sp,
            key,
            format!("is {} × {}, {expected}", m.rows(), m.cols()),
            None,
        );
        return None;
    }
    if let Some(bad) = m.as_slice().iter().position(|x| !x.is_finite()) {
        checker.push(
            sp,
            key,
            format!(
                "entry [{}][{}] is {}, expected finite numbers",
                bad / m.cols(),
                bad % m.cols(),
                m.as_slice()[bad]
            ),
            None,
        );
        return None;
    }
    Some(m)
}
