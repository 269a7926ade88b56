//! What rpb tells a user about results, reading what [`crate::experiment`] wrote or holds:
//! [`plot`] draws figures from the CSV files; [`certify`] states the guarantees of a trained
//! controller (certified bounds, empirical estimates, the Theorem 2 verdict).

#[cfg(feature = "certify")]
pub mod certify;
#[cfg(feature = "plot")]
pub mod plot;
