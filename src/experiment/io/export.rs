//! The old path of the export, which now lives in [`crate::report::export`]: re-exported here
//! for code not yet moved to the new path.

pub use crate::report::export::{Export, is_export};
