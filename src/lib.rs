//! `rpb`: reference-tracking Performance Boosting.
//!
//! A base controller already makes a plant track references; rPB adds an offset to the
//! reference produced by an operator M = a · M1(ŵ) ⊙ M2(ŵ, r), where ŵ is the disturbance
//! reconstructed by an internal copy of the model (Internal Model Control), M1 a contractive
//! REN and M2 a bounded MLP. Tracking is kept for any parameter values; training by
//! backpropagation through time only shapes the transient.
//!
//! Start from [`prelude`]: the names a library user needs (plants and the `Plant` trait, the
//! controller, the closed loop, the trainers, evaluation, checkpoints, configs, scenario sets,
//! certificates), each with an example.
//!
//! Three layers, each a folder, each depending only on the ones below it:
//! - [`core`]: the mathematics (RENs, MLP, plants, the controller, the loss, the closed loop
//!   and its exact gradient, Adam), knowing nothing of TOML, files or the command line;
//! - [`experiment`]: configs, scenario sets, the training loop, evaluation, comparison,
//!   benchmarks, run folders and checkpoints;
//! - [`report`]: figures and certificates.
//!
//! `cli` maps the command line onto them, one function per subcommand.
//!
//! Cargo features, all on by default: `cli` (the module `cli` and the `rpb` binary; it takes
//! the other three), `plot` (`report::plot`, SVG figures through plotters), `certify`
//! (`report::certify` and `core::lurie`: the dissipation SDP, solved by clarabel on the
//! BLAS/LAPACK routines of the `rpb-lapack` crate) and `progress` (the training progress bar).
//! With `default-features = false` the library is [`core`] and [`experiment`] — configs,
//! scenario sets, training (`experiment::train::fit` for a plant of your own), evaluation —
//! without command-line, plotting, terminal or solver crates.
//!
//! The data path of `rpb train`: [`experiment::config`] → [`experiment::train`] (the loop) →
//! [`experiment::train::step::Trainer`] → [`core::rollout::ClosedLoop::batch_gradient`]
//! (forward steps, backward sweep) → [`core::optim::Adam`] → [`experiment::io::Checkpoint`].

// Numerical kernels index several arrays with one loop variable; iterator chains over four
// zipped slices read worse than the formula they implement.
#![allow(clippy::needless_range_loop)]

#[cfg(feature = "cli")]
pub mod cli;
pub mod core;
pub mod experiment;
pub mod prelude;
pub mod report;

// clarabel's PSD cones call BLAS/LAPACK symbols (`dgemm_`, …) that rpb-lapack defines: naming
// the crate links it.
#[cfg(feature = "certify")]
use rpb_lapack as _;
