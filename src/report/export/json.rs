//! The JSON format of an export: the same content as the safetensors file,
//! `{"format", "metadata", "tensors": [{"name", "shape", "data"}]}`, every float in shortest
//! round-trip form.

use super::{EXPORT_FORMAT, Export, NamedTensor};
use crate::experiment::io::write_atomic;
use anyhow::{Context, bail};
use std::collections::BTreeMap;
use std::path::Path;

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

/// Reads a JSON export ([`write_json`]).
pub fn read_json(path: &Path) -> anyhow::Result<Export> {
    let text = crate::experiment::io::read_input(path).map_err(|e| {
        crate::experiment::error::BadInput(format!("cannot read {}: {e}", path.display()))
    })?;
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
