//! What rpb tells a user about results, reading what [`crate::experiment`] wrote or holds:
//! [`plot`] draws figures from the CSV files; [`certify`] states the guarantees of a trained
//! controller (certified bounds, empirical estimates, the Theorem 2 verdict); [`export`] writes
//! a controller as named tensors for PyTorch (safetensors or JSON).

#[cfg(feature = "certify")]
pub mod certify;
pub mod export;
#[cfg(feature = "plot")]
pub mod plot;
