//! Export of a controller to PyTorch (`rpb export`): named float64 tensors in PyTorch's
//! layout with a string metadata map, written as a `.safetensors` file
//! ([`Export::write_safetensors`], [`safetensors`]) or the same content as JSON
//! ([`Export::write_json`], [`json`]); [`naming`] names the tensors and [`metadata`] lists the
//! settings, for both formats.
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

pub mod import;
pub mod json;
pub mod metadata;
pub mod naming;
pub mod safetensors;
pub mod torch_pickle;

pub use crate::experiment::io::{EXPORT_FORMAT, is_export};
pub use import::{controller_from_tensors, read_state_dict};
pub use json::{read_json, write_json};
pub use metadata::metadata;
pub use naming::{
    NamedTensor, controller_tensors, paper_incompatibilities, paper_naming_obstacles,
    plant_tensors, uses_paper_names,
};
pub use safetensors::{read_safetensors, safetensors_bytes, write_safetensors};

use crate::core::controller::{Controller, Variant};
use crate::core::plant::BuiltinPlant;
use crate::experiment::error::Error;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Value of the `format_version` metadata key.
pub(crate) const EXPORT_VERSION: u32 = 1;
/// The paper code's MLP hidden widths (`controllers/MLP.py`).
pub(crate) const PAPER_MLP_HIDDEN: [usize; 3] = [15, 20, 14];
/// The paper code's MLP input width (`MLP(dim_in = 12)`: ŵ and r of two robots).
pub(crate) const PAPER_MLP_INPUT: usize = 12;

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

/// Reads an export of either format, by its content.
pub fn read_export(path: &Path) -> anyhow::Result<Export> {
    let bytes = crate::experiment::io::read_input_bytes(path).map_err(|e| {
        crate::experiment::error::BadInput(format!("cannot read {}: {e}", path.display()))
    })?;
    if serde_json::from_slice::<serde_json::Value>(&bytes).is_ok() {
        read_json(path)
    } else {
        read_safetensors(path)
    }
}

#[cfg(test)]
mod tests;
