//! What rpb tells a user about results, reading what [`crate::experiment`] wrote or holds:
//! [`plot`] draws figures from the CSV files; [`certify`] states the guarantees of a trained
//! controller (certified bounds, empirical estimates, the Theorem 2 verdict); [`export`] writes
//! a controller as named tensors for PyTorch (safetensors or JSON).

pub mod certify;
pub mod export;
pub mod plot;
