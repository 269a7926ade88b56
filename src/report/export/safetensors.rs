//! The `.safetensors` format of an export: every tensor as F64 (little endian), the
//! metadata as the header's `__metadata__`.

use super::{Export, NamedTensor};
use crate::experiment::io::write_atomic;
use anyhow::{Context, bail};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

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

/// Reads a `.safetensors` file of F64 (or F32, widened exactly) tensors back (tensors in
/// file order: by name).
pub fn read_safetensors(path: &Path) -> anyhow::Result<Export> {
    let bytes = crate::experiment::io::read_input_bytes(path).map_err(|e| {
        crate::experiment::error::BadInput(format!("cannot read {}: {e}", path.display()))
    })?;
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
        // F32 (PyTorch's default dtype) is widened to f64, exactly.
        let data = match view.dtype() {
            safetensors::Dtype::F64 => view
                .data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            safetensors::Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
                .collect(),
            other => bail!("tensor {name} is {other:?}, expected F64 or F32"),
        };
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
