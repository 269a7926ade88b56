//! Experiments: what a user describes in a TOML file and runs from the command line, built
//! on [`crate::core`].
//!
//! [`config`] turns TOML into a validated [`config::Experiment`]; [`scenario`] draws its
//! seeded scenario sets; [`train`] runs the training loop around one Adam step; [`eval`] and
//! [`compare`] roll trained controllers out on the test set and reduce the trajectories to
//! metrics; [`bench`] times the training step; [`budget`] refuses what would not fit in memory; [`io`] owns the filesystem (run folders,
//! checkpoints, CSV layouts); [`error`] is the error type with its exit codes; [`text`] formats numbers and
//! messages; [`signals`] names the plant's signals and their units.

pub mod bench;
pub(crate) mod budget;
pub mod compare;
pub mod config;
pub mod error;
pub mod eval;
pub mod io;
pub mod scenario;
pub mod signals;
pub mod sweep;
pub mod text;
pub mod train;
