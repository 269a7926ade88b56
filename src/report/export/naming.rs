//! The names and shapes of an export's tensors, shared by both formats: the paper code's
//! `state_dict()` keys where the paper's code can express the controller, rpb's own names
//! otherwise, and the nominal plant's base controller under `plant.` (the table is in
//! [`super`]'s documentation).

use super::{PAPER_MLP_HIDDEN, PAPER_MLP_INPUT};
use crate::core::controller::{Controller, M1, Variant};
use crate::core::linalg::Matrix;
use crate::core::mlp::Activation;
use crate::core::plant::BuiltinPlant;
use crate::core::ren::{LipschitzParams, OutputConvention};
use serde::{Deserialize, Serialize};

/// One tensor: a name, a shape (empty for a scalar) and its values in row-major order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl NamedTensor {
    pub fn new(name: impl Into<String>, shape: Vec<usize>, data: Vec<f64>) -> Self {
        let t = Self {
            name: name.into(),
            shape,
            data,
        };
        assert_eq!(t.numel(), t.data.len(), "tensor {}: shape and data", t.name);
        t
    }

    pub fn matrix(name: impl Into<String>, m: &Matrix) -> Self {
        Self::new(name, vec![m.rows(), m.cols()], m.as_slice().to_vec())
    }

    pub fn vector(name: impl Into<String>, v: &[f64]) -> Self {
        Self::new(name, vec![v.len()], v.to_vec())
    }

    /// A 0-d tensor.
    pub fn scalar(name: impl Into<String>, x: f64) -> Self {
        Self::new(name, Vec::new(), vec![x])
    }

    pub(crate) fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    pub(super) fn le_bytes(&self) -> Vec<u8> {
        self.data.iter().flat_map(|x| x.to_le_bytes()).collect()
    }
}

/// The reasons why the paper's code cannot express `c` with its own tensor names (empty: it
/// can, and [`controller_tensors`] uses them).
pub fn paper_naming_obstacles(c: &Controller) -> Vec<String> {
    let mut why = Vec::new();
    match &c.ren {
        None => why.push("the base controller has no parameters".to_string()),
        Some(M1::Lipschitz(_)) => why.push(
            "M1 is a Lipschitz (γ-) REN; the paper's code has only the contractive REN".into(),
        ),
        Some(M1::Contractive(r)) => {
            if r.convention != OutputConvention::UpdatedState {
                why.push(
                    "the REN output reads the current state (y = C2 ξ + …); the paper's code reads the updated one".into(),
                );
            }
        }
    }
    if c.m1_bound.is_some() {
        why.push("M1's output is saturated (m1_bound), which the paper's code does not do".into());
    }
    if let Some(mlp) = &c.mlp {
        if mlp.activation != Activation::Sigmoid {
            why.push(format!(
                "the MLP activation is {:?}; the paper's code uses sigmoid",
                mlp.activation
            ));
        }
        if mlp.lipschitz.is_some() {
            why.push("the MLP is Lipschitz by construction (m2_lipschitz), which the paper's code does not do".into());
        }
    }
    why
}

/// The reasons why the export of `c` (for `plant`) does not load with `strict=True` into the
/// paper's `PerfBoostController` as its `run.py` builds it (empty: it does).
pub fn paper_incompatibilities(c: &Controller, plant: &BuiltinPlant) -> Vec<String> {
    let mut why = paper_naming_obstacles(c);
    if plant.as_robots().is_none() {
        why.push(format!(
            "the plant is {}; the paper's code has only the robots",
            plant.kind()
        ));
    }
    if c.variant == Variant::Bpb {
        why.push("bPB has no MLP, and the paper's rPB controller always has one".into());
    }
    if let Some(mlp) = &c.mlp {
        let w = mlp.widths();
        if w[1..w.len() - 1] != PAPER_MLP_HIDDEN || w[0] != PAPER_MLP_INPUT {
            why.push(format!(
                "the MLP widths are {w:?}; the paper's MLP is [{PAPER_MLP_INPUT}, 15, 20, 14, out]"
            ));
        }
    }
    why
}

/// Whether [`controller_tensors`] uses the paper code's names.
pub fn uses_paper_names(c: &Controller) -> bool {
    paper_naming_obstacles(c).is_empty()
}

/// The controller's tensors, named as the module documentation says (the paper's names
/// where possible), in `state_dict()` order (a module's parameters, then its buffers, then
/// its children's). The base controller has none.
pub fn controller_tensors(c: &Controller) -> Vec<NamedTensor> {
    let paper = uses_paper_names(c);
    let mut out = Vec::new();
    if let Some(ren) = &c.ren {
        let prefix = if paper { "c_ren" } else { "m1" };
        let nominal = match ren {
            M1::Lipschitz(r) => Some(LipschitzParams::zeros(r.dims)),
            M1::Contractive(_) => None,
        };
        for (name, t) in ren.tensors() {
            // An empty Z3 may have been deserialised as 0 × 0: export its nominal shape.
            let t = match &nominal {
                Some(z) if t.as_slice().is_empty() => z
                    .tensors()
                    .into_iter()
                    .find(|(n, _)| *n == name)
                    .map_or(t.clone(), |(_, m)| m.clone()),
                _ => t.clone(),
            };
            out.push(NamedTensor::matrix(format!("{prefix}.{name}"), &t));
        }
        let d = ren.dims();
        if paper {
            let k = 2 * d.state + d.nl;
            out.push(NamedTensor::new(
                "c_ren.init_x",
                vec![1, 1, d.state],
                vec![0.0; d.state],
            ));
            out.push(NamedTensor::matrix(
                "c_ren.eye_mask_H",
                &Matrix::identity(k),
            ));
            out.push(NamedTensor::matrix(
                "c_ren.eye_mask_w",
                &Matrix::identity(d.nl),
            ));
        } else if let M1::Lipschitz(r) = ren {
            out.push(NamedTensor::scalar("m1.gamma", r.gamma));
        }
    }
    if !paper && let Some(b) = c.m1_bound {
        out.push(NamedTensor::scalar("m1.bound", b));
    }
    if let Some(mlp) = &c.mlp {
        // A module's own buffers come before its children in a state_dict.
        if let Some(lip) = mlp.lipschitz {
            out.push(NamedTensor::scalar("m2.lipschitz", lip));
        }
        for (k, l) in mlp.layers.iter().enumerate() {
            let name = |what: &str| {
                if paper {
                    format!("MLP.mlp.{}.{what}", 2 * k)
                } else {
                    format!("m2.{k}.{what}")
                }
            };
            out.push(NamedTensor::matrix(name("weight"), &l.weight));
            out.push(NamedTensor::vector(name("bias"), &l.bias));
        }
    }
    out
}

/// The nominal plant's base controller: `plant.K_p` (2N × 4N) and `plant.K_i` (2N × 2N) of
/// the robots; `plant.A`, `plant.B`, `plant.C`, `plant.K`, `plant.K_i` of a linear plant;
/// `plant.gains` = [k_p, k_d, k_i] of the pendulums.
pub fn plant_tensors(plant: &BuiltinPlant) -> Vec<NamedTensor> {
    match plant {
        BuiltinPlant::Robots(r) => vec![
            NamedTensor::matrix("plant.K_p", &r.k_p()),
            NamedTensor::matrix("plant.K_i", &r.k_i()),
        ],
        BuiltinPlant::Linear(l) => vec![
            NamedTensor::matrix("plant.A", l.a()),
            NamedTensor::matrix("plant.B", l.b()),
            NamedTensor::matrix("plant.C", l.c()),
            NamedTensor::matrix("plant.K", l.k()),
            NamedTensor::matrix("plant.K_i", l.k_i()),
        ],
        BuiltinPlant::Pendulum(p) => {
            let g = p.gains();
            vec![NamedTensor::vector("plant.gains", &[g.kp, g.kd, g.ki])]
        }
        BuiltinPlant::Equations(e) => match e.law() {
            crate::core::plant::equations::BaseLaw::Gains { k, k_i, .. } => vec![
                NamedTensor::matrix("plant.K", k),
                NamedTensor::matrix("plant.K_i", k_i),
            ],
            crate::core::plant::equations::BaseLaw::Equations => Vec::new(),
        },
    }
}
