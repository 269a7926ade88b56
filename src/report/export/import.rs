//! Import (`rpb import`): a state_dict — an rpb export, or a `PerfBoostController` of the
//! paper's code saved as safetensors — back into a controller of a config's architecture.
//! The inverse of [`Export::new`](super::Export::new) for both namings: the config gives the
//! architecture and [`controller_tensors`] the keys and shapes it expects; the file must hold
//! exactly those (as PyTorch's `load_state_dict(strict=True)` demands), with the paper's
//! buffers at their fixed values, the settings stored as tensors (`m1.gamma`, `m1.bound`,
//! `m2.lipschitz`) equal to the config's, and the `plant.` tensors of an rpb export equal to
//! the config's base controller. F64 tensors are taken bit for bit, F32 ones widened (exactly).
//! A ContractiveREN's state_dict alone (keys `X`, `Y`, …) is read as the controller's `c_ren`.

use super::naming::{NamedTensor, controller_tensors, plant_tensors};
use crate::core::controller::Controller;
use crate::core::linalg::Matrix;
use crate::core::plant::BuiltinPlant;
use crate::experiment::error::Error;
use std::collections::BTreeMap;
use std::path::Path;

/// The tensors of an export that hold settings or fixed buffers, not parameters.
const NOT_PARAMETERS: [&str; 6] = [
    "c_ren.init_x",
    "c_ren.eye_mask_H",
    "c_ren.eye_mask_w",
    "m1.gamma",
    "m1.bound",
    "m2.lipschitz",
];

/// The keys of the paper code's `ContractiveREN.state_dict()`.
const REN_KEYS: [&str; 10] = [
    "X",
    "Y",
    "B2",
    "C2",
    "D21",
    "D22",
    "D12",
    "init_x",
    "eye_mask_H",
    "eye_mask_w",
];

/// `template` (the config's controller: its architecture and settings) with its parameters
/// replaced by those of `tensors`, read from `file` (named in the errors). An input error
/// says what does not match: a missing key (with the reason when the MLP is missing
/// altogether), an unexpected key, a shape, a buffer or setting that differs, a non-finite
/// value, or a base controller other than the config's.
pub fn controller_from_tensors(
    template: &Controller,
    plant: &BuiltinPlant,
    tensors: &[NamedTensor],
    file: &Path,
) -> Result<Controller, Error> {
    let refuse = |what: String, help: &str| {
        Error::input(format!("cannot import {}: {what}", file.display()), help)
    };
    // A ContractiveREN's own state_dict (the paper code's `c_ren` saved alone, as the
    // authors' experiments/robots/best_model.pth): its keys lack the `c_ren.` prefix.
    let prefixed: Vec<NamedTensor>;
    let alone = |t: &NamedTensor| REN_KEYS.contains(&t.name.as_str());
    let tensors = if !tensors.is_empty() && tensors.iter().all(alone) {
        prefixed = tensors
            .iter()
            .map(|t| NamedTensor {
                name: format!("c_ren.{}", t.name),
                ..t.clone()
            })
            .collect();
        &prefixed[..]
    } else {
        tensors
    };
    let expected = controller_tensors(template);
    let plant_expected = plant_tensors(plant);
    let given: BTreeMap<&str, &NamedTensor> =
        tensors.iter().map(|t| (t.name.as_str(), t)).collect();
    let known = |name: &str| {
        expected.iter().any(|t| t.name == name) || plant_expected.iter().any(|t| t.name == name)
    };
    let unexpected: Vec<&str> = tensors
        .iter()
        .map(|t| t.name.as_str())
        .filter(|n| !known(n))
        .collect();
    let missing: Vec<&str> = expected
        .iter()
        .map(|t| t.name.as_str())
        .filter(|n| !given.contains_key(n))
        .collect();
    let is_mlp = |n: &str| n.starts_with("MLP.") || n.starts_with("m2.");
    if !missing.is_empty()
        && template.mlp.is_some()
        && expected
            .iter()
            .filter(|t| is_mlp(&t.name))
            .all(|t| !given.contains_key(t.name.as_str()))
        && given
            .keys()
            .any(|n| n.starts_with("c_ren.") || n.starts_with("m1."))
    {
        return Err(refuse(
            format!(
                "it holds M1 (the REN) but not M2 (the MLP: {} …): an rPB controller needs both, and without the MLP its δ = a · M1 ⊙ M2 cannot be replayed (the paper authors' best_model.pth is such a file)",
                expected
                    .iter()
                    .find(|t| is_mlp(&t.name))
                    .map_or("", |t| t.name.as_str())
            ),
            "import a state_dict of the whole PerfBoostController (model.state_dict(), with its MLP.mlp.* keys), or a bPB config (controller.variant = \"bpb\") if the file is a bPB controller",
        ));
    }
    if !missing.is_empty() || !unexpected.is_empty() {
        let mut what = Vec::new();
        if !missing.is_empty() {
            what.push(format!("missing keys {}", missing.join(", ")));
        }
        if !unexpected.is_empty() {
            what.push(format!("unexpected keys {}", unexpected.join(", ")));
        }
        return Err(refuse(
            format!(
                "its keys do not match the config's controller ({}; the config expects {})",
                what.join("; "),
                expected
                    .iter()
                    .map(|t| t.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            "give the config the controller was trained with (its [controller] section decides the keys: docs/FORMATS.md, controller.safetensors)",
        ));
    }
    for want in expected.iter().chain(&plant_expected) {
        let Some(got) = given.get(want.name.as_str()) else {
            continue; // a plant tensor: optional (the paper's state_dict has none)
        };
        if got.shape != want.shape {
            return Err(refuse(
                format!(
                    "{} has shape {:?}, the config's controller {:?}",
                    want.name, got.shape, want.shape
                ),
                "give the config the controller was trained with (REN sizes controller.ren_state and ren_nl, MLP widths controller.mlp_hidden)",
            ));
        }
        if let Some(i) = got.data.iter().position(|x| !x.is_finite()) {
            return Err(refuse(
                format!("{}[{i}] is {}", want.name, got.data[i]),
                "import a controller whose parameters are all finite",
            ));
        }
        let fixed = NOT_PARAMETERS.contains(&want.name.as_str()) || want.name.starts_with("plant.");
        if fixed && got.data != want.data {
            let i = (0..want.data.len())
                .find(|&i| got.data[i].to_bits() != want.data[i].to_bits())
                .unwrap_or(0);
            let help = if want.name.starts_with("plant.") {
                "the file's controller was exported for another base controller or plant: give the config it was trained with"
            } else if want.name.starts_with("c_ren.") {
                "rpb's REN starts at ξ = 0 with the identity masks the paper's code registers; a state_dict with other buffers is another model"
            } else {
                "set the config's value to the file's (e.g. --set in the config: controller.gamma, controller.m1_bound, controller.m2_lipschitz)"
            };
            return Err(refuse(
                format!(
                    "{}[{i}] is {:e} in the file, {:e} in the config",
                    want.name, got.data[i], want.data[i]
                ),
                help,
            ));
        }
    }
    let mut c = template.clone();
    let names: Vec<&str> = expected
        .iter()
        .map(|t| t.name.as_str())
        .filter(|n| !NOT_PARAMETERS.contains(n))
        .collect();
    let mut slots: Vec<&mut [f64]> = Vec::new();
    if let Some(ren) = &mut c.ren {
        slots.extend(ren.tensors_mut().into_iter().map(Matrix::as_mut_slice));
    }
    if let Some(mlp) = &mut c.mlp {
        slots.extend(mlp.tensors_mut());
    }
    assert_eq!(names.len(), slots.len(), "export names and parameters");
    for (name, slot) in names.into_iter().zip(slots) {
        // An empty tensor (a Lipschitz REN's Z3 when it has no entries) may be stored with
        // its nominal shape: nothing to copy.
        let data = &given[name].data;
        if slot.len() == data.len() {
            slot.copy_from_slice(data);
        } else {
            assert!(
                slot.is_empty() && data.is_empty(),
                "{name}: shape checked above"
            );
        }
    }
    Ok(c)
}

/// The tensors of a state_dict file: safetensors or JSON (both as `rpb export` writes them;
/// safetensors also as `safetensors.torch.save_file` does), or a `torch.save` archive
/// (`.pth`, read by [`super::torch_pickle`]). The pickle format before PyTorch 1.6 is refused
/// with the line that converts it.
pub fn read_state_dict(path: &Path) -> Result<Vec<NamedTensor>, Error> {
    let bytes = crate::experiment::io::read_input_bytes(path).map_err(|e| {
        Error::input(
            format!("cannot read {}: {e}", path.display()),
            "give the path of a .pth, .safetensors or JSON file",
        )
    })?;
    let p = path.display();
    // torch.save writes a zip archive (since PyTorch 1.6) ...
    if bytes.starts_with(b"PK\x03\x04") {
        return super::torch_pickle::read_torch_archive(&bytes).map_err(|e| {
            Error::input(
                format!("cannot import {p}: {e}"),
                "give a state_dict saved by torch.save(model.state_dict(), …) (float64 or float32 tensors), or the same as safetensors",
            )
        });
    }
    // ... or, before, a bare pickle (0x80 is the pickle protocol opcode).
    if bytes.first() == Some(&0x80) {
        return Err(Error::input(
            format!(
                "{p} is a PyTorch pickle in the format before PyTorch 1.6 (or torch.save with _use_new_zipfile_serialization=False), which rpb does not read"
            ),
            format!(
                "convert it with PyTorch and the safetensors package: python -c \"import torch; from safetensors.torch import save_file; sd = torch.load('{p}', map_location='cpu'); save_file({{k: v.contiguous() for k, v in sd.items()}}, '{p}.safetensors')\", then import {p}.safetensors"
            ),
        ));
    }
    super::read_export(path).map(|e| e.tensors).map_err(|e| {
        Error::input(
            format!("cannot import {p}: {e:#}"),
            "give a .pth (torch.save of a state_dict), a .safetensors file (rpb export, or safetensors.torch.save_file(model.state_dict(), …)) or rpb's JSON export",
        )
    })
}
