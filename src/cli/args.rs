//! The command line as clap parses it: every subcommand, flag, help text and default, and
//! nothing else (the recipes that run them are the sibling files).

use crate::experiment::error::Result;
use crate::experiment::eval::TestSetup;
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "rpb",
    version = env!("RPB_VERSION_LINE"),
    about = "Reference-tracking Performance Boosting: train neural-network controllers that keep a base controller's tracking while improving its transients",
    long_about = "Reference-tracking Performance Boosting (rPB).\n\nA base controller already makes the plant track references; rPB adds an offset to the reference, produced by a contractive REN times a bounded MLP of the disturbance reconstructed by an internal model. Tracking is kept for any parameter values; training (backpropagation through time, Adam) only shapes the transient.\n\nExit codes: 0 success, 1 the run failed (e.g. training diverged), 2 bad usage, config, checkpoint or input.",
    after_help = "Examples:\n  rpb train configs/quick.toml\n  rpb eval quick\n  rpb export quick\n  rpb compare corridor_bpb corridor --config configs/corridor.toml\n  rpb bench"
)]
pub struct Cli {
    /// Worker threads for parallel rollouts (default: all cores). Results do not depend on it.
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train a controller from a TOML experiment and write a run folder.
    Train(TrainArgs),
    /// Evaluate a trained controller on test scenarios: metrics.json, metrics.csv, trajectories.csv.
    Eval(EvalArgs),
    /// Evaluate several controllers and the base controller on identical scenarios; a sweep
    /// folder gives one controller per grid point, with statistics over its seeds.
    Compare(CompareArgs),
    /// Train one experiment over training seeds and a grid of config values: one run folder
    /// per (grid point, seed), resumable, in parallel or one task at a time.
    Sweep(SweepArgs),
    /// Time the numerical core (median of repeats) and write bench.csv.
    Bench(BenchArgs),
    /// Certificates of a trained controller: the LMI of its REN parametrization, certified
    /// incremental-gain bounds of M, of the plant map Fˣ (a Lur'e LMI) and of the mismatch Δ,
    /// each beside an empirical lower estimate and labelled as bound or estimate, and the
    /// verdict on Theorem 2's condition (certified, holds_with_estimates, fails,
    /// not_applicable).
    Certify(CertifyArgs),
    /// Draw SVG figures (trajectories, loss curves, δ over time) from a run, eval or compare
    /// folder, or a CSV file.
    Plot(PlotArgs),
    /// Write a trained controller as named float64 tensors for PyTorch (safetensors, or
    /// JSON): the paper code's state_dict keys where it can express the controller
    /// (scripts/rpb_torch.py loads either; docs/FORMATS.md describes both).
    Export(ExportArgs),
    /// Make a run folder from a controller's state_dict (an `rpb export`, or the paper code's
    /// PerfBoostController saved by torch.save or as safetensors) and the config it was trained with, so that
    /// eval, compare, certify, plot and export take it like a trained run.
    Import(ImportArgs),
}

/// `rpb train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// The experiment config (see configs/example.toml for every key).
    pub config: PathBuf,
    /// Run folder (default: runs/<experiment.name>; the environment variable RPB_RUNS moves
    /// runs/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Override training.epochs.
    #[arg(long, value_name = "N")]
    pub epochs: Option<usize>,
    /// Override experiment.seed (the training set, the initial parameters and the shuffling;
    /// the validation and test sets come from data.test_seed).
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Override any config key, e.g. `--set loss.alpha_col=1000` (repeatable; recorded in the
    /// run's config.toml).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Continue the run in the output folder from its checkpoint.json (same result as an
    /// uninterrupted run).
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Replace an existing run folder (the old one is kept until the new run completes).
    #[arg(long)]
    pub force: bool,
    /// Print nothing but errors (train.log is still written).
    #[arg(long)]
    pub quiet: bool,
}

/// `rpb eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The run: a run folder (its best.json is used), a checkpoint file, a name (runs/NAME,
    /// else the shipped results/NAME), or `rpb` / `bpb` (your run of that variant under runs/
    /// trained last).
    #[arg(
        value_name = "RUN",
        required_unless_present = "checkpoint",
        conflicts_with = "checkpoint"
    )]
    pub run: Option<String>,
    /// The same as RUN (kept for older scripts).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: Option<PathBuf>,
    /// Take the scenarios (test set, horizon, obstacles) from this config instead of the
    /// checkpoint's own.
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub test: TestArgs,
    /// Output folder (default: <run folder>/eval; for a shipped result named by name,
    /// runs/results/NAME/eval).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Replace an existing evaluation folder (only one rpb wrote; kept until the new one is
    /// complete).
    #[arg(long)]
    pub force: bool,
}

/// `rpb compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// Runs: run folders, checkpoint files, sweep folders, names (runs/NAME, else the shipped
    /// results/NAME), or `rpb` / `bpb` (your run of that variant under runs/ trained last).
    /// The base controller alone is always compared (`base` may be named, and adds nothing).
    /// Columns are labelled by run folder name.
    #[arg(required = true, value_name = "RUN")]
    pub runs: Vec<String>,
    /// Take the scenarios from this config (default: the first run's config).
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub test: TestArgs,
    /// Output folder (default: runs/compare_<labels>, or a sweep folder's compare/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Replace an existing comparison folder (only one rpb wrote; kept until the new one is
    /// complete).
    #[arg(long)]
    pub force: bool,
}

/// `rpb sweep`.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// The experiment config.
    pub config: PathBuf,
    /// Training seeds, e.g. `1,2,3,4,5`.
    #[arg(long, value_name = "S1,S2,…", value_delimiter = ',', required = true)]
    pub seeds: Vec<u64>,
    /// A grid axis, `KEY=V1,V2,…` (any config key; repeatable: the grid is their product;
    /// separate list values by `;`).
    #[arg(long = "grid", value_name = "KEY=V1,V2,…")]
    pub grid: Vec<String>,
    /// Override a config key for every run, e.g. `--set loss.alpha_col=1000` (repeatable; not
    /// a grid axis, so not in the runs' labels).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Override training.epochs for every run (the same as `--set training.epochs=N`).
    #[arg(long, value_name = "N")]
    pub epochs: Option<usize>,
    /// Sweep folder (default: runs/sweep_<experiment.name>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Runs trained side by side (default: all cores when a batch is small, else 1).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Print one shell command per run (for GNU parallel, xargs, a job runner) and exit.
    #[arg(long, conflicts_with_all = ["task", "emit"])]
    pub list: bool,
    /// Run only run I (0-based, as --list numbers them), e.g. `--task $SLURM_ARRAY_TASK_ID`.
    #[arg(long, value_name = "I")]
    pub task: Option<usize>,
    /// Write a batch script for a job runner into the sweep folder and exit (`slurm`).
    #[arg(long, value_name = "RUNNER", value_parser = ["slurm"])]
    pub emit: Option<String>,
}

/// `rpb bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Take sizes, horizon and training set from this config (default: the paper's sizes).
    pub config: Option<PathBuf>,
    /// Where to write bench.csv (default: the current folder).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `rpb certify`.
#[derive(Args, Debug)]
pub struct CertifyArgs {
    /// The run: a run folder (its best.json is used), a checkpoint file, a name (runs/NAME,
    /// else the shipped results/NAME), or `rpb` / `bpb` (your run of that variant under runs/
    /// trained last).
    #[arg(value_name = "RUN")]
    pub checkpoint: PathBuf,
    /// α_Δ: a bound on the incremental ℓ2 gain of the model mismatch, to check Theorem 2
    /// (the true plant is then unknown: α(Fˣ) is the model's, or the plant family's).
    #[arg(long, value_name = "ALPHA", allow_hyphen_values = true)]
    pub mismatch_gain: Option<f64>,
    /// Instead of --mismatch-gain: a true plant (e.g. `mass=+10%,b2=-30%`). α(Fˣ) is then
    /// the true plant's; α_Δ is exact for a mismatch of the same mass, unbounded for a mass
    /// mismatch, estimated otherwise.
    #[arg(long, value_name = "SPEC", conflicts_with = "mismatch_gain")]
    pub mismatch: Option<String>,
    /// α(Fˣ): a bound on the incremental ℓ2 gain of the plant map (default: certified by a
    /// Lur'e LMI where the plant kind has one, else estimated).
    #[arg(long, value_name = "ALPHA", allow_hyphen_values = true)]
    pub plant_gain: Option<f64>,
    /// Steps of the input sequences of the empirical search for α(M).
    #[arg(long, value_name = "T", default_value_t = 40)]
    pub horizon: usize,
    /// Steps of the empirical searches for α(Fˣ) and α_Δ (long enough for the plant's slow
    /// modes).
    #[arg(long, value_name = "T", default_value_t = 400)]
    pub plant_horizon: usize,
    /// Random starts of each empirical search.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub restarts: usize,
    /// Where to write the certificate (default: certificate.json next to the checkpoint; for a
    /// shipped result named by name, in runs/results/NAME).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// `rpb plot`.
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Run folder, eval folder, compare folder, or a CSV written by rpb.
    pub path: PathBuf,
    /// Output folder (default: next to the input).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The scenarios to overlay, e.g. `0,3,7` (default: every one in the file, at most 25).
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub scenarios: Vec<u64>,
    /// A legend label instead of the method's name (base, bPB, rPB), e.g.
    /// `--label corridor="rPB, corridor"` (the controller's label in compare.csv; `=TEXT` alone
    /// for a single run's figures). Repeatable.
    #[arg(long = "label", value_name = "NAME=TEXT")]
    pub labels: Vec<String>,
}

/// `rpb export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The run: a run folder (its best.json is used), a checkpoint file, a name (runs/NAME,
    /// else the shipped results/NAME), or `rpb` / `bpb` (your run of that variant under runs/
    /// trained last).
    #[arg(value_name = "RUN_OR_CHECKPOINT")]
    pub run: String,
    /// Where to write (default: controller.safetensors, or controller.json, in the run
    /// folder; for a shipped result named by name, in runs/results/NAME).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// `safetensors` (default; `.json` in --out means json) or `json` (the same tensors and
    /// metadata, readable with no library).
    #[arg(long, value_name = "FORMAT", value_parser = ["safetensors", "json"])]
    pub format: Option<String>,
}

/// `rpb import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// The state_dict: a .pth (`torch.save(model.state_dict(), …)`), a .safetensors file (rpb
    /// export, or `safetensors.torch.save_file`), float64 or float32, or rpb's JSON export.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// The experiment the controller belongs to: its [controller] section gives the
    /// architecture (and so the keys and shapes the file must hold), the rest the plant, data
    /// and loss of the run.
    #[arg(long, value_name = "CONFIG")]
    pub config: PathBuf,
    /// Run folder (default: runs/<experiment.name>_imported).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Override any config key, as `rpb train --set` (recorded in the run's config.toml).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Replace an existing run folder (only one rpb wrote).
    #[arg(long)]
    pub force: bool,
}

/// The test scenarios of `eval` and `compare`.
#[derive(clap::Args, Debug)]
pub struct TestArgs {
    /// Number of test scenarios (default: data.test).
    #[arg(long, value_name = "N")]
    pub scenarios: Option<usize>,
    /// Extended horizon for the tracking metrics (default: data.eval_horizon, 4 × the
    /// training horizon).
    #[arg(long, value_name = "H")]
    pub horizon: Option<usize>,
    /// How many scenarios to write to each trajectory file.
    #[arg(long, value_name = "K", default_value_t = 10)]
    pub trajectories: usize,
    /// Significant digits of the trajectory files, 1 to 17 (17: the exact values; metrics
    /// and scenarios.csv always have full precision).
    #[arg(long, value_name = "DIGITS", default_value_t = 8, value_parser = clap::value_parser!(u8).range(1..=17))]
    pub precision: u8,
    /// Run on a true plant that differs from the controllers' model, e.g.
    /// `mass=+10%,b2=-30%` or `mass=1.3` (robots: mass, k, b, b2; pendulum: mass, length,
    /// b, g; linear: entries of A and B, `A[1][0]=+20%`).
    #[arg(long, value_name = "SPEC")]
    pub mismatch: Option<String>,
}

impl TestArgs {
    /// The test scenarios of these options for `exp`.
    pub(super) fn setup(&self, exp: crate::experiment::config::Experiment) -> Result<TestSetup> {
        TestSetup::new(
            exp,
            self.scenarios,
            self.horizon,
            self.mismatch.as_deref(),
            self.trajectories,
        )
    }
}
