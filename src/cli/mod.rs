//! The command line: argument definitions ([`args`], clap derive) and one recipe per
//! subcommand, each read as options → one call into the library → report (what it prints,
//! its exit code); no domain logic here.
//!
//! `main.rs` calls [`main`], which maps [`Error`] to the exit-code contract:
//! 0 success, 1 the run failed, 2 bad usage, config, checkpoint or input.

mod args;
mod bench;
mod certify;
mod compare;
mod eval;
mod export;
mod import;
mod plot;
mod sweep;
mod train;

pub use args::{
    BenchArgs, CertifyArgs, Cli, Command, CompareArgs, EvalArgs, ExportArgs, ImportArgs, PlotArgs,
    SweepArgs, TestArgs, TrainArgs,
};

use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::eval::Metrics;
use crate::experiment::io::Checkpoint;
use clap::Parser;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

/// More worker threads than this is refused (thread creation alone would take minutes).
const MAX_THREADS: usize = 256;

/// Entry point used by the binary.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // --help and --version are not errors.
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = writeln!(std::io::stderr(), "error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// Runs one parsed command line in a thread pool of the requested size.
pub fn run(cli: Cli) -> Result<()> {
    let pool = thread_pool(cli.threads)?;
    pool.install(|| match cli.command {
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Sweep(a) => sweep::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Certify(a) => certify::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Export(a) => export::run(a),
        Command::Import(a) => import::run(a),
    })
}

/// A pool of `--threads` workers (default: all cores).
fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 || n > MAX_THREADS {
            return Err(Error::input(
                format!("--threads {n}: expected 1 to {MAX_THREADS}"),
                format!(
                    "this machine has {} cores; omit --threads to use them all",
                    std::thread::available_parallelism().map_or(1, |n| n.get())
                ),
            ));
        }
        builder = builder.num_threads(n);
    }
    builder
        .build()
        .map_err(|e| Error::Run(anyhow::anyhow!("cannot start the thread pool: {e}")))
}

/// A checkpoint, the experiment it was trained on, checked to fit each other.
fn load_trained(ckpt_path: &Path) -> Result<(Checkpoint, Experiment)> {
    let checkpoint = Checkpoint::load(ckpt_path)?;
    let exp = checkpoint.experiment(ckpt_path)?;
    checkpoint.check_fits(&exp, ckpt_path)?;
    Ok((checkpoint, exp))
}

/// Writes to stdout. A closed pipe (`rpb … | head`) ends the output quietly; any other
/// failure (e.g. a full disk) is an I/O error of the command.
fn emit(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(Error::Run(anyhow::anyhow!(
            "cannot write to standard output: {e}"
        ))),
    }
}

/// A line on stderr; failing to write it is not the command's failure.
fn note_line(text: &str) {
    let _ = writeln!(std::io::stderr(), "{text}");
}

/// `label: k of n` for every labelled metrics whose `count` is not 0 (no label: `k of n`).
fn counted(metrics: &[(&str, &Metrics)], count: impl Fn(&Metrics) -> usize) -> Vec<String> {
    metrics
        .iter()
        .filter(|(_, m)| count(m) > 0)
        .map(|(label, m)| {
            let who = if label.is_empty() {
                String::new()
            } else {
                format!("{label}: ")
            };
            format!("{who}{} of {}", count(m), m.scenarios)
        })
        .collect()
}

/// Exit 1 when some rollouts diverged: their metrics are written (counted in
/// `non_finite_rollouts`), but a non-finite number is a failure, never a result. Rollouts
/// that left the envelope (finite, but diverging: `rollouts_outside_envelope`) are a
/// warning: a true plant far from the model may legitimately lose tracking.
fn non_finite_is_failure(metrics: &[(&str, &Metrics)]) -> Result<()> {
    let outside = counted(metrics, |m| m.rollouts_outside_envelope);
    if !outside.is_empty() {
        note_line(&format!(
            "warning: rollouts left the envelope |x|∞ ≤ {:.0e} · max(1, |x₀|∞, |r|∞) ({}): the controller diverges on them; they are counted in rollouts_outside_envelope and in every statistic",
            crate::experiment::eval::ENVELOPE_FACTOR,
            outside.join(", ")
        ));
    }
    let bad = counted(metrics, |m| m.non_finite_rollouts);
    if bad.is_empty() {
        return Ok(());
    }
    Err(Error::Run(anyhow::anyhow!(
        "rollouts produced non-finite states, offsets or losses ({}); they are counted in non_finite_rollouts and left out of every other metric",
        bad.join(", ")
    )))
}

/// The `--set KEY=VALUE` flags of `train` and `import`, parsed; a malformed one is an input
/// error showing `example`.
fn parse_sets(
    sets: &[String],
    example: &str,
) -> Result<Vec<crate::experiment::config::overrides::Set>> {
    sets.iter()
        .map(|s| {
            crate::experiment::config::overrides::Set::parse(s)
                .map_err(|e| Error::input(format!("--set {e}"), format!("e.g. --set {example}")))
        })
        .collect()
}
