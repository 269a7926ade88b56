//! Export of a controller to PyTorch (`rpb export`): named float64 tensors in PyTorch's
//! layout with a string metadata map, written as a `.safetensors` file
//! ([`Export::write_safetensors`]) or the same content as JSON ([`Export::write_json`]).
//! `scripts/rpb_torch.py` loads either into plain PyTorch modules and `scripts/rpb_numpy.py`
//! into numpy; both replay the closed loop of [`crate::core::rollout`] on the scenarios of an
//! evaluation (`scenarios.csv`) and compare with its trajectories (docs/FORMATS.md,
//! "controller.safetensors").
//!
//! **Names.** Where the paper's code can express the controller — M1 a contractive REN with
//! the updated-state output, M2 (if any) a sigmoid MLP, no `m1_bound`, no `m2_lipschitz` —
//! the tensors carry the keys of its `PerfBoostController.state_dict()` (the authors'
//! repository DecodEPFL/reference_tracking_PB: `controllers/PB_controller.py`, whose
//! `c_ren` is a `ContractiveREN` and whose `MLP` is `MLP.py`'s `nn.Sequential`), metadata
//! `naming = "paper"`:
//!
//! | key | shape | |
//! |---|---|---|
//! | `c_ren.X` | (2n+l) × (2n+l) | free parameters, in the paper's registration order |
//! | `c_ren.Y` | n × n | |
//! | `c_ren.B2` | n × in | |
//! | `c_ren.C2` | out × n | |
//! | `c_ren.D21` | out × l | |
//! | `c_ren.D22` | out × in | |
//! | `c_ren.D12` | l × in | |
//! | `c_ren.init_x` | 1 × 1 × n | the paper's buffers: zeros (rpb's REN starts at ξ = 0) |
//! | `c_ren.eye_mask_H` | (2n+l) × (2n+l) | identity |
//! | `c_ren.eye_mask_w` | l × l | identity |
//! | `MLP.mlp.{2k}.weight` | out × in | layer k = 0, 1, …: the Linear modules sit at the even indices of the Sequential (Linear, Sigmoid, Linear, …) |
//! | `MLP.mlp.{2k}.bias` | out | |
//!
//! Otherwise rpb's own names, `naming = "rpb"`: `m1.<free parameter>` (contractive: X Y B2
//! C2 D21 D22 D12; Lipschitz: X Y X3 Y3 Z3 B2 C2 D21 D12, see
//! [`crate::core::ren::lipschitz`]), the 0-d `m1.gamma` (Lipschitz), `m1.bound` (when
//! `m1_bound` is set), the 0-d `m2.lipschitz` (when set; the weights are then the raw ones,
//! scaled onto their Frobenius balls when evaluated, see [`crate::core::mlp`]), and
//! `m2.{k}.weight`, `m2.{k}.bias` (k = 0, 1, …).
//!
//! Always the nominal plant's base controller (the controller's internal model), under
//! `plant.`: the robots' `plant.K_p` (2N × 4N) and `plant.K_i` (2N × 2N); a linear plant's
//! `plant.A`, `plant.B`, `plant.C`, `plant.K`, `plant.K_i`; the pendulums' `plant.gains`
//! ([k_p, k_d, k_i]). None is a key of the paper's controller: drop the `plant.` keys
//! before `load_state_dict`.
//!
//! The amplification a is a plain attribute of the paper's controller
//! (`output_amplification`), not part of its state_dict, so it is metadata, like every other
//! setting; [`metadata`] lists the keys (named as the config's `[controller]` keys). Floats
//! in the metadata are written in Rust's shortest round-trip form, so Python's `float()`
//! reads them back exactly.
//!
//! `paper_compatible = "true"` says more than the names: every tensor but `plant.*` loads
//! with `strict=True` into the paper's `PerfBoostController` as its `run.py` builds it (its
//! `MLP` has the fixed hidden widths 15, 20, 14 and `dim_in = 12`, i.e. two robots, and it
//! always has an MLP, so a bPB controller is not compatible). When false, the metadata key
//! `paper_incompatible` says why.
//!
//! The layout is row-major throughout (a Linear weight is (out, in), y = x Wᵀ + b, which
//! is how [`crate::core::mlp::Layer`] already stores it). The file stores exactly the f64
//! values rpb holds: reading it back gives them bit for bit.

use crate::core::controller::{Controller, M1, Variant};
use crate::core::linalg::Matrix;
use crate::core::mlp::Activation;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::ren::{LipschitzParams, OutputConvention};
use crate::experiment::error::Error;
use crate::experiment::io::write_atomic;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Value of the `format` metadata key.
pub const EXPORT_FORMAT: &str = "rpb-torch-export";
/// Value of the `format_version` metadata key.
pub const EXPORT_VERSION: u32 = 1;
/// The paper code's MLP hidden widths (`controllers/MLP.py`).
pub const PAPER_MLP_HIDDEN: [usize; 3] = [15, 20, 14];
/// The paper code's MLP input width (`MLP(dim_in = 12)`: ŵ and r of two robots).
pub const PAPER_MLP_INPUT: usize = 12;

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

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    fn le_bytes(&self) -> Vec<u8> {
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
    }
}

fn list(v: &[usize]) -> String {
    v.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

/// The metadata of an export (every value a string; floats in shortest round-trip form,
/// lists comma-separated, absent settings "none"):
///
/// - `format` ([`EXPORT_FORMAT`]), `format_version`, `rpb_version`;
/// - `naming` ("paper" | "rpb"), `paper_compatible` ("true" | "false"),
///   `paper_incompatible` (the reasons, "; "-separated, empty when compatible);
/// - `variant` (rpb | bpb | base), `amplification` (a in δ = a·M1 ⊙ M2);
/// - M1 (named as the config's `[controller]` keys): `m1` (contractive | lipschitz | none),
///   `ren_in`, `ren_out`, `ren_state` (n), `ren_nl` (l), `output` ("updated_state":
///   y = C2 ξ⁺ + D21 w + D22 u, the paper code's; "current_state": y = C2 ξ + …),
///   `posdef_tol`, `contraction_rate_lb` (contractive; "none" otherwise), `gamma`
///   (Lipschitz; else "none"), `m1_bound`;
/// - M2: `mlp_widths` (input, hidden…, output), `mlp_hidden` (the hidden ones),
///   `mlp_activation` (sigmoid | tanh | none), `m2_lipschitz`;
/// - plant: `plant` (robots | linear | pendulum, the config's `[plant] kind`), `h`,
///   `state_dim`, `reference_dim`, `plant_step` (the step's equations), `state_layout`;
///   the robots' `agents`, `mass`, `k`, `b`, `b2`; the pendulums' `links`, `mass`,
///   `length`, `b`, `g`; `closed_loop` (the order of one closed-loop step);
/// - `tensors` (the names, comma-separated, in [`controller_tensors`] order then the plant's).
pub fn metadata(c: &Controller, plant: &BuiltinPlant) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    let none = || "none".to_string();
    let paper = uses_paper_names(c);
    let incompatible = paper_incompatibilities(c, plant);
    put("format", EXPORT_FORMAT.into());
    put("format_version", EXPORT_VERSION.to_string());
    put("rpb_version", env!("CARGO_PKG_VERSION").into());
    put("naming", if paper { "paper" } else { "rpb" }.into());
    put("paper_compatible", incompatible.is_empty().to_string());
    put("paper_incompatible", incompatible.join("; "));
    put("variant", c.variant.name().into());
    put("amplification", c.amplification.to_string());
    match &c.ren {
        Some(ren) => {
            let d = ren.dims();
            put("ren_in", d.input.to_string());
            put("ren_out", d.output.to_string());
            put("ren_state", d.state.to_string());
            put("ren_nl", d.nl.to_string());
            match ren {
                M1::Contractive(r) => {
                    put("m1", "contractive".into());
                    put(
                        "output",
                        match r.convention {
                            OutputConvention::UpdatedState => "updated_state",
                            OutputConvention::CurrentState => "current_state",
                        }
                        .into(),
                    );
                    put("posdef_tol", r.posdef_tol.to_string());
                    put("contraction_rate_lb", r.contraction_rate_lb.to_string());
                    put("gamma", none());
                }
                M1::Lipschitz(r) => {
                    put("m1", "lipschitz".into());
                    put("output", "current_state".into());
                    put("posdef_tol", r.posdef_tol.to_string());
                    put("contraction_rate_lb", none());
                    put("gamma", r.gamma.to_string());
                }
            }
        }
        None => {
            put("m1", none());
            for k in [
                "ren_in",
                "ren_out",
                "ren_state",
                "ren_nl",
                "output",
                "posdef_tol",
                "contraction_rate_lb",
                "gamma",
            ] {
                put(k, none());
            }
        }
    }
    put("m1_bound", c.m1_bound.map_or_else(none, |b| b.to_string()));
    match &c.mlp {
        Some(mlp) => {
            let w = mlp.widths();
            put("mlp_widths", list(&w));
            put("mlp_hidden", list(&w[1..w.len() - 1]));
            put(
                "mlp_activation",
                match mlp.activation {
                    Activation::Sigmoid => "sigmoid",
                    Activation::Tanh => "tanh",
                }
                .into(),
            );
            put(
                "m2_lipschitz",
                mlp.lipschitz.map_or_else(none, |l| l.to_string()),
            );
        }
        None => {
            put("mlp_widths", none());
            put("mlp_hidden", none());
            put("mlp_activation", none());
            put("m2_lipschitz", none());
        }
    }
    put("plant", plant.kind().into());
    put("h", plant.time_step().to_string());
    put("state_dim", plant.state_dim().to_string());
    put("reference_dim", plant.reference_dim().to_string());
    match plant {
        BuiltinPlant::Robots(r) => {
            let p = r.physics();
            put("agents", r.agents().to_string());
            put("mass", p.mass.to_string());
            put("k", p.k.to_string());
            put("b", p.b.to_string());
            put("b2", p.b2.to_string());
            put(
                "plant_step",
                "v+ = v + (r + delta - p); F = -K_p x - K_i v+; p+ = p + h q; q+ = q + h(-k/m p - b/m q) - h b2/m tanh(q) + h/m F".into(),
            );
            put(
                "state_layout",
                "x = [px py vx vy] per agent; v (integrator), r and delta = [x y] per agent".into(),
            );
        }
        BuiltinPlant::Linear(_) => {
            put(
                "plant_step",
                "v+ = v + (r + delta - C x); u = -K x - K_i v+; x+ = A x + B u".into(),
            );
            put(
                "state_layout",
                "x as A acts on it; v (integrator), r and delta = one entry per row of C".into(),
            );
        }
        BuiltinPlant::Pendulum(pend) => {
            let p = pend.physics();
            put("links", pend.links().to_string());
            put("mass", p.mass.to_string());
            put("length", p.length.to_string());
            put("b", p.b.to_string());
            put("g", p.g.to_string());
            put(
                "plant_step",
                "v+ = v + (r + delta - theta); tau = -k_p theta - k_d omega - k_i v+; theta+ = theta + h omega; omega+ = omega + h(-(g/l) sin theta - b/(m l^2) omega + tau/(m l^2))".into(),
            );
            put(
                "state_layout",
                "x = [theta omega] per link; v (integrator), r and delta = theta per link".into(),
            );
        }
    }
    put(
        "closed_loop",
        "x_-1 = v_-1 = delta_-1 = 0; (x_t, v_t) = f(x_t-1, v_t-1, delta_t-1, r_t) + (w_t, 0) with w_0 = x0; what_t = x_t - f_x(x_t-1, v_t-1, delta_t-1, r_t); delta_t = M(what, r_t)".into(),
    );
    let names: Vec<String> = controller_tensors(c)
        .into_iter()
        .chain(plant_tensors(plant))
        .map(|t| t.name)
        .collect();
    put("tensors", names.join(","));
    m
}

/// Everything an export holds: the controller's tensors, then the plant's, and the metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Export {
    pub format: String,
    pub metadata: BTreeMap<String, String>,
    pub tensors: Vec<NamedTensor>,
}

impl Export {
    /// The export of controller `c` whose nominal plant (internal model) is `plant`. M1 or
    /// M2 with further inputs (`controller.m1_inputs` with `"reference_change"`,
    /// `controller.m2_inputs` with `"relative_positions"`) is refused for now: neither the
    /// paper's module nor the replay scripts feed them, so the file would replay a different
    /// controller.
    pub fn new(c: &Controller, plant: &BuiltinPlant) -> Result<Self, Error> {
        if c.variant != Variant::Base && c.m1_inputs.reference_change {
            return Err(Error::input(
                "this controller's M1 receives the reference's change (controller.m1_inputs = [\"w_hat\", \"reference_change\"]): the export does not support it yet (neither the paper's PerfBoostController nor scripts/rpb_torch.py and scripts/rpb_numpy.py feed M1 [ŵ, Δr], so the exported controller would replay differently)",
                "export a controller with controller.m1_inputs = [\"w_hat\"] (the default)",
            ));
        }
        if c.variant == Variant::Rpb && c.m2_inputs.relative_positions {
            return Err(Error::input(
                "this controller's M2 receives the robots' relative positions (controller.m2_inputs): the export does not support it yet (neither the paper's PerfBoostController nor the replay scripts feed M2 more than [ŵ, r])",
                "export a controller with controller.m2_inputs = [\"w_hat\", \"reference\"] (the default)",
            ));
        }
        let mut tensors = controller_tensors(c);
        tensors.extend(plant_tensors(plant));
        Ok(Self {
            format: EXPORT_FORMAT.into(),
            metadata: metadata(c, plant),
            tensors,
        })
    }

    /// Adds (or replaces) a metadata entry, e.g. the experiment's name or the epoch.
    pub fn with_meta(mut self, key: &str, value: impl Into<String>) -> Self {
        self.metadata.insert(key.to_string(), value.into());
        self
    }

    pub fn tensor(&self, name: &str) -> Option<&NamedTensor> {
        self.tensors.iter().find(|t| t.name == name)
    }

    pub fn write_safetensors(&self, path: &Path) -> anyhow::Result<()> {
        write_safetensors(path, &self.tensors, &self.metadata)
    }

    pub fn write_json(&self, path: &Path) -> anyhow::Result<()> {
        write_json(path, &self.tensors, &self.metadata)
    }
}

/// The bytes of a `.safetensors` file: every tensor as F64 (little endian), the metadata as
/// the header's `__metadata__`. The format orders tensors by name; their order here is kept
/// in the `tensors` metadata key when it comes from [`metadata`].
pub fn safetensors_bytes(
    tensors: &[NamedTensor],
    metadata: &BTreeMap<String, String>,
) -> anyhow::Result<Vec<u8>> {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|t| (t.name.clone(), t.le_bytes(), t.shape.clone()))
        .collect();
    let mut seen = std::collections::BTreeSet::new();
    for (name, _, _) in &bytes {
        if !seen.insert(name.as_str()) {
            bail!("tensor {name} appears twice");
        }
    }
    let views = bytes
        .iter()
        .map(|(name, data, shape)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F64, shape.clone(), data)
                .map(|v| (name.clone(), v))
                .map_err(|e| anyhow::anyhow!("tensor {name}: {e}"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    safetensors::serialize(views, Some(meta)).context("cannot serialise the safetensors file")
}

/// Writes `tensors` and `metadata` as a `.safetensors` file (atomically).
pub fn write_safetensors(
    path: &Path,
    tensors: &[NamedTensor],
    metadata: &BTreeMap<String, String>,
) -> anyhow::Result<()> {
    write_atomic(path, &safetensors_bytes(tensors, metadata)?)
}

/// Writes the same content as [`write_safetensors`] as JSON (atomically):
/// `{"format": "rpb-torch-export", "metadata": {…}, "tensors": [{"name", "shape", "data"}]}`,
/// `data` flat in row-major order, every float in shortest round-trip form, so the values
/// read back exactly.
pub fn write_json(
    path: &Path,
    tensors: &[NamedTensor],
    metadata: &BTreeMap<String, String>,
) -> anyhow::Result<()> {
    let e = Export {
        format: EXPORT_FORMAT.into(),
        metadata: metadata.clone(),
        tensors: tensors.to_vec(),
    };
    if let Some(t) = e
        .tensors
        .iter()
        .find(|t| t.data.iter().any(|x| !x.is_finite()))
    {
        bail!(
            "tensor {} has non-finite values, which JSON cannot hold",
            t.name
        );
    }
    let text = serde_json::to_string(&e).context("cannot serialise the export")?;
    write_atomic(path, text.as_bytes())
}

/// Reads a `.safetensors` file of F64 tensors back (tensors in file order: by name).
pub fn read_safetensors(path: &Path) -> anyhow::Result<Export> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e}", path.display()))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let metadata: BTreeMap<String, String> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let mut tensors = Vec::new();
    for name in header.offset_keys() {
        let view = st
            .tensor(&name)
            .map_err(|e| anyhow::anyhow!("{}: tensor {name}: {e}", path.display()))?;
        if view.dtype() != safetensors::Dtype::F64 {
            bail!("tensor {name} is {:?}, expected F64", view.dtype());
        }
        let data = view
            .data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        tensors.push(NamedTensor::new(name, view.shape().to_vec(), data));
    }
    Ok(Export {
        format: metadata
            .get("format")
            .cloned()
            .unwrap_or_else(|| "unknown".into()),
        metadata,
        tensors,
    })
}

/// Whether `bytes` are an export rpb wrote (safetensors or JSON, [`EXPORT_FORMAT`]): what
/// `rpb export` may replace.
pub fn is_export(bytes: &[u8]) -> bool {
    let format_of = |v: &serde_json::Value, pointer: &str| {
        v.pointer(pointer).and_then(|f| f.as_str()) == Some(EXPORT_FORMAT)
    };
    if let Ok(v) = serde_json::from_slice::<serde_json::Value>(bytes) {
        return format_of(&v, "/format");
    }
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
    else {
        return false;
    };
    bytes
        .get(8..8usize.saturating_add(len))
        .and_then(|h| serde_json::from_slice::<serde_json::Value>(h).ok())
        .is_some_and(|v| format_of(&v, "/__metadata__/format"))
}

/// Reads an export of either format, by its content.
pub fn read_export(path: &Path) -> anyhow::Result<Export> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if serde_json::from_slice::<serde_json::Value>(&bytes).is_ok() {
        read_json(path)
    } else {
        read_safetensors(path)
    }
}

/// Reads a JSON export ([`write_json`]).
pub fn read_json(path: &Path) -> anyhow::Result<Export> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let e: Export = serde_json::from_str(&text)
        .with_context(|| format!("{} is not an rpb export", path.display()))?;
    for t in &e.tensors {
        if t.numel() != t.data.len() {
            bail!(
                "tensor {}: shape {:?} but {} values",
                t.name,
                t.shape,
                t.data.len()
            );
        }
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::controller::{ControllerSpec, M1Kind};
    use crate::core::plant::Robots;
    use crate::core::rng::Rng;

    fn robots(agents: usize) -> BuiltinPlant {
        BuiltinPlant::Robots(Robots::paper(agents))
    }

    fn controller(spec: &ControllerSpec, agents: usize, seed: u64) -> Controller {
        Controller::random(spec, 4 * agents, 2 * agents, &mut Rng::seed_from_u64(seed))
    }

    fn names(ts: &[NamedTensor]) -> Vec<String> {
        ts.iter().map(|t| t.name.clone()).collect()
    }

    fn shapes(ts: &[NamedTensor]) -> BTreeMap<String, Vec<usize>> {
        ts.iter()
            .map(|t| (t.name.clone(), t.shape.clone()))
            .collect()
    }

    #[test]
    fn paper_controller_has_the_paper_state_dict_keys_and_shapes() {
        let c = controller(&ControllerSpec::paper(Variant::Rpb), 2, 1);
        let ts = controller_tensors(&c);
        let want = [
            "c_ren.X",
            "c_ren.Y",
            "c_ren.B2",
            "c_ren.C2",
            "c_ren.D21",
            "c_ren.D22",
            "c_ren.D12",
            "c_ren.init_x",
            "c_ren.eye_mask_H",
            "c_ren.eye_mask_w",
            "MLP.mlp.0.weight",
            "MLP.mlp.0.bias",
            "MLP.mlp.2.weight",
            "MLP.mlp.2.bias",
            "MLP.mlp.4.weight",
            "MLP.mlp.4.bias",
            "MLP.mlp.6.weight",
            "MLP.mlp.6.bias",
        ];
        assert_eq!(names(&ts), want);
        let s = shapes(&ts);
        // n = l = 8, in = 8, out = 4; MLP 12 → 15 → 20 → 14 → 4.
        assert_eq!(s["c_ren.X"], [24, 24]);
        assert_eq!(s["c_ren.Y"], [8, 8]);
        assert_eq!(s["c_ren.B2"], [8, 8]);
        assert_eq!(s["c_ren.C2"], [4, 8]);
        assert_eq!(s["c_ren.D21"], [4, 8]);
        assert_eq!(s["c_ren.D22"], [4, 8]);
        assert_eq!(s["c_ren.D12"], [8, 8]);
        assert_eq!(s["c_ren.init_x"], [1, 1, 8]);
        assert_eq!(s["c_ren.eye_mask_H"], [24, 24]);
        assert_eq!(s["c_ren.eye_mask_w"], [8, 8]);
        assert_eq!(s["MLP.mlp.0.weight"], [15, 12]);
        assert_eq!(s["MLP.mlp.0.bias"], [15]);
        assert_eq!(s["MLP.mlp.2.weight"], [20, 15]);
        assert_eq!(s["MLP.mlp.4.weight"], [14, 20]);
        assert_eq!(s["MLP.mlp.6.weight"], [4, 14]);
        assert_eq!(s["MLP.mlp.6.bias"], [4]);
        // The values are rpb's, in PyTorch's (out, in) layout.
        let mlp = c.mlp.as_ref().unwrap();
        let w0 = &ts[10];
        assert_eq!(w0.data, mlp.layers[0].weight.as_slice());
        assert_eq!(w0.data[12], mlp.layers[0].weight[(1, 0)]);
        let m = metadata(&c, &robots(2));
        assert_eq!(m["naming"], "paper");
        assert_eq!(m["paper_compatible"], "true");
        assert_eq!(m["paper_incompatible"], "");
        assert_eq!(m["amplification"], "20");
        assert_eq!(m["output"], "updated_state");
        assert_eq!(m["mlp_widths"], "12,15,20,14,4");
        assert_eq!(m["h"], "0.05");
        assert_eq!(m["b2"], "0.1");
    }

    #[test]
    fn other_controllers_use_rpb_names_and_say_why() {
        let mut spec = ControllerSpec::paper(Variant::Rpb);
        spec.m1 = M1Kind::Lipschitz;
        spec.gamma = 0.7;
        spec.m1_bound = Some(2.0);
        spec.m2_lipschitz = Some(3.0);
        let c = controller(&spec, 2, 2);
        let ts = controller_tensors(&c);
        let want = [
            "m1.X",
            "m1.Y",
            "m1.X3",
            "m1.Y3",
            "m1.Z3",
            "m1.B2",
            "m1.C2",
            "m1.D21",
            "m1.D12",
            "m1.gamma",
            "m1.bound",
            "m2.lipschitz",
            "m2.0.weight",
            "m2.0.bias",
            "m2.1.weight",
            "m2.1.bias",
            "m2.2.weight",
            "m2.2.bias",
            "m2.3.weight",
            "m2.3.bias",
        ];
        assert_eq!(names(&ts), want);
        let s = shapes(&ts);
        // in = 8, out = 4: d = 4, Z3 is |8 − 4| × 4.
        assert_eq!(s["m1.X3"], [4, 4]);
        assert_eq!(s["m1.Z3"], [4, 4]);
        assert_eq!(s["m1.gamma"], Vec::<usize>::new());
        assert_eq!(ts[9].data, [0.7]);
        let m = metadata(&c, &robots(2));
        assert_eq!(m["naming"], "rpb");
        assert_eq!(m["paper_compatible"], "false");
        assert!(m["paper_incompatible"].contains("Lipschitz (γ-) REN"));
        assert!(m["paper_incompatible"].contains("m1_bound"));
        assert!(m["paper_incompatible"].contains("m2_lipschitz"));
        assert_eq!(m["gamma"], "0.7");
        assert_eq!(m["output"], "current_state");

        // A tanh MLP alone is enough for rpb names; other widths only for incompatibility.
        let mut spec = ControllerSpec::paper(Variant::Rpb);
        spec.mlp_activation = Activation::Tanh;
        let c = controller(&spec, 2, 3);
        assert!(!uses_paper_names(&c));
        assert_eq!(controller_tensors(&c)[0].name, "m1.X");
        let c = controller(&ControllerSpec::paper(Variant::Rpb), 3, 3);
        assert!(uses_paper_names(&c));
        assert!(paper_incompatibilities(&c, &robots(3))[0].contains("widths"));
        // bPB: the paper's names for its REN, but no paper module to load into.
        let c = controller(&ControllerSpec::paper(Variant::Bpb), 2, 4);
        assert_eq!(controller_tensors(&c).len(), 10);
        assert_eq!(metadata(&c, &robots(2))["paper_compatible"], "false");
        // The base controller: only the plant.
        let e = Export::new(&Controller::base(), &robots(2)).unwrap();
        assert_eq!(names(&e.tensors), ["plant.K_p", "plant.K_i"]);
        assert_eq!(e.metadata["m1"], "none");
    }

    #[test]
    fn safetensors_and_json_round_trip_bit_for_bit() {
        let tmp = tempfile::tempdir().unwrap();
        let mut spec = ControllerSpec::paper(Variant::Rpb);
        spec.m1 = M1Kind::Lipschitz;
        for (k, c) in [
            controller(&ControllerSpec::paper(Variant::Rpb), 2, 5),
            controller(&spec, 3, 6),
        ]
        .into_iter()
        .enumerate()
        {
            let plant = robots(c.ren.as_ref().unwrap().dims().input / 4);
            let e = Export::new(&c, &plant)
                .unwrap()
                .with_meta("experiment", "unit");
            let st = tmp.path().join(format!("c{k}.safetensors"));
            let js = tmp.path().join(format!("c{k}.json"));
            e.write_safetensors(&st).unwrap();
            e.write_json(&js).unwrap();
            for back in [read_safetensors(&st).unwrap(), read_json(&js).unwrap()] {
                assert_eq!(back.metadata, e.metadata);
                assert_eq!(back.tensors.len(), e.tensors.len());
                for t in &e.tensors {
                    let b = back.tensor(&t.name).unwrap_or_else(|| panic!("{}", t.name));
                    assert_eq!(b.shape, t.shape, "{}", t.name);
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&b.data), bits(&t.data), "{}", t.name);
                }
            }
            // The metadata's tensor list keeps the state_dict order the file does not.
            assert_eq!(e.metadata["tensors"], names(&e.tensors).join(","));
        }
        // The raw file is what the format says: 8-byte header length, JSON, F64 data.
        let bytes = std::fs::read(tmp.path().join("c0.safetensors")).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        assert_eq!(header["c_ren.X"]["dtype"], "F64");
        assert_eq!(header["c_ren.X"]["shape"], serde_json::json!([24, 24]));
        assert_eq!(header["__metadata__"]["format"], EXPORT_FORMAT);
        // Both formats are recognised as rpb's, nothing else is.
        assert!(is_export(&bytes));
        assert!(is_export(
            &std::fs::read(tmp.path().join("c0.json")).unwrap()
        ));
        assert!(!is_export(b"{\"format\": \"other\"}"));
        assert!(!is_export(b"hello"));
        assert!(!is_export(&bytes[..20]));
        let back = read_export(&tmp.path().join("c1.json")).unwrap();
        assert_eq!(back.metadata["m1"], "lipschitz");
    }

    #[test]
    fn refuses_duplicates_and_non_finite_json() {
        let tmp = tempfile::tempdir().unwrap();
        let t = NamedTensor::scalar("a", 1.0);
        let err = write_safetensors(&tmp.path().join("d"), &[t.clone(), t], &BTreeMap::new());
        assert!(err.unwrap_err().to_string().contains("twice"));
        let bad = NamedTensor::scalar("a", f64::NAN);
        let err = write_json(&tmp.path().join("n.json"), &[bad], &BTreeMap::new());
        assert!(err.unwrap_err().to_string().contains("non-finite"));
    }
}
