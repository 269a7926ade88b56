//! The old paths of the output-folder API, which now lives in [`super::layout`] (names),
//! [`super::staging`] (the staging, lock and commit protocol), [`super::ownership`] (what is
//! rpb's) and [`super::resolve`] (RUN arguments): re-exported here for code not yet moved to
//! the new paths. New code imports from those modules.

pub use super::layout::{MARKER, OutputKind};
pub use super::ownership::{foreign_reason, remove_output};
pub use super::resolve::{latest_of_variant, resolve_checkpoint, resolve_run};
pub use super::staging::{OutputDir, WriteLock, clean_path};
