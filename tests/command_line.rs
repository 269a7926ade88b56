//! The tests that run the `rpb` binary, each file a module of this one test binary (a release
//! build links each test binary with the whole library: one link instead of eight). Run one
//! file's tests with `cargo test --release --test command_line sweep_cluster::`.

mod common;

#[path = "cli.rs"]
mod cli;
#[path = "equations.rs"]
mod equations;
#[path = "export.rs"]
mod export;
#[path = "faults.rs"]
mod faults;
#[path = "formats.rs"]
mod formats;
#[path = "readme.rs"]
mod readme;
#[path = "sweep.rs"]
mod sweep;
#[path = "sweep_cluster.rs"]
mod sweep_cluster;
