//! Arrays across the boundary: float64 values in C order with a shape, as little-endian
//! bytes (numpy's `tobytes()` of a contiguous float64 array, `frombuffer` back), so that
//! every value crosses bit for bit and no numpy C API is needed (the module is abi3).

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyTuple};
use rpb::experiment::error::{Error, Result};

/// float64 values in C order and their shape.
pub struct Array {
    pub data: Vec<f64>,
    pub shape: Vec<usize>,
}

impl Array {
    pub fn new(data: Vec<f64>, shape: Vec<usize>) -> Array {
        debug_assert_eq!(data.len(), shape.iter().product::<usize>());
        Array { data, shape }
    }

    /// `(bytes, shape)` for `rpb._array` to make a numpy array of.
    pub fn into_py(self, py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
        let mut bytes = Vec::with_capacity(self.data.len() * 8);
        for v in &self.data {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let shape = PyTuple::new(py, &self.shape)?;
        Ok((PyBytes::new(py, &bytes), shape)
            .into_pyobject(py)?
            .into_any())
    }

    /// The shape as `D` dimensions, or an error naming `name` and the `expected` shape.
    pub fn dims<const D: usize>(&self, name: &str, expected: &str) -> Result<[usize; D]> {
        <[usize; D]>::try_from(self.shape.as_slice()).map_err(|_| {
            Error::input(
                format!("{name} has shape {:?}", self.shape),
                format!("{name} is {expected}"),
            )
        })
    }
}

/// The array `name` from `(bytes, shape)` as `rpb._bytes_of` sends it.
pub fn read_array(name: &str, (bytes, shape): (Vec<u8>, Vec<usize>)) -> Result<Array> {
    let n: usize = shape.iter().product();
    if bytes.len() != n * 8 {
        return Err(Error::input(
            format!("{name}: {} bytes for shape {shape:?}", bytes.len()),
            "pass a numpy array or nested lists of numbers",
        ));
    }
    let data = bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("chunks of 8")))
        .collect();
    Ok(Array { data, shape })
}
