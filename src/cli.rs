//! The command line: argument definitions (clap derive) and one function per subcommand,
//! each a recipe over the library (parse → validate → run → export); no domain logic here.
//!
//! `main.rs` calls [`main`], which maps [`Error`] to the exit-code contract:
//! 0 success, 1 the run failed, 2 bad usage, config, checkpoint or input.

use crate::core::controller::Controller;
use crate::experiment::compare::{Entry, compare};
use crate::experiment::config::Overrides;
use crate::experiment::config::overrides::Set;
use crate::experiment::error::{Error, Result};
use crate::experiment::eval::{TestSetup, evaluate, summary, with_mismatch};
use crate::experiment::io::run_dir::{OutputKind, resolve_checkpoint, resolve_run};
use crate::experiment::io::schema::{write_metrics, write_rollouts, write_scenarios};
use crate::experiment::io::{
    Checkpoint, OutputDir, check_own_file, read_config, write_atomic, write_json, write_own_file,
};
use crate::experiment::scenario::{SetKind, scenario_set};
use crate::experiment::sweep;
use crate::experiment::train::{TrainOptions, train};
use crate::report::certify::{
    SearchSettings, certify, is_certificate, mismatch, plant_gain, plant_gain::Scope,
    quantity::short_number,
};
use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "rpb",
    version,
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
}

/// `rpb train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// The experiment config (see configs/example.toml for every key).
    pub config: PathBuf,
    /// Run folder (default: results/<experiment.name>).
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
    /// The run: a name under results/, a run folder (its best.json is used) or a checkpoint
    /// file.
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
    /// Output folder (default: <run folder>/eval).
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
    /// Runs: names under results/, run folders, checkpoint files, sweep folders, or `rpb` /
    /// `bpb` (the run of that variant under results/ trained last).
    #[arg(required = true, value_name = "RUN")]
    pub runs: Vec<String>,
    /// Take the scenarios from this config (default: the first run's config).
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub test: TestArgs,
    /// Output folder (default: results/compare_<runs>).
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
    /// Sweep folder (default: results/sweep_<experiment.name>).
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
    /// The run: a name under results/, a run folder (its best.json is used) or a checkpoint
    /// file.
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
    /// Where to write the certificate (default: certificate.json next to the checkpoint).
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
    /// The run: a name under results/, a run folder (its best.json is used) or a checkpoint
    /// file.
    #[arg(value_name = "RUN_OR_CHECKPOINT")]
    pub run: String,
    /// Where to write (default: controller.safetensors, or controller.json, in the run
    /// folder).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// `safetensors` (default; `.json` in --out means json) or `json` (the same tensors and
    /// metadata, readable with no library).
    #[arg(long, value_name = "FORMAT", value_parser = ["safetensors", "json"])]
    pub format: Option<String>,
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
    fn setup(&self, exp: crate::experiment::config::Experiment) -> Result<TestSetup> {
        TestSetup::new(
            exp,
            self.scenarios,
            self.horizon,
            self.mismatch.as_deref(),
            self.trajectories,
        )
    }
}

/// More worker threads than this is refused (thread creation alone would take minutes).
const MAX_THREADS: usize = 256;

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
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = cli.threads {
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
    let pool = builder
        .build()
        .map_err(|e| Error::Run(anyhow::anyhow!("cannot start the thread pool: {e}")))?;
    pool.install(|| match cli.command {
        Command::Train(a) => train_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Compare(a) => compare_cmd(a),
        Command::Sweep(a) => sweep_cmd(a),
        Command::Bench(a) => bench_cmd(a),
        Command::Certify(a) => certify_cmd(a),
        Command::Plot(a) => plot_cmd(a),
        Command::Export(a) => export_cmd(a),
    })
}

fn train_cmd(a: TrainArgs) -> Result<()> {
    let sets = a
        .sets
        .iter()
        .map(|s| {
            Set::parse(s)
                .map_err(|e| Error::input(format!("--set {e}"), "e.g. --set loss.alpha_col=1000"))
        })
        .collect::<Result<Vec<_>>>()?;
    let overrides = Overrides {
        epochs: a.epochs,
        seed: a.seed,
        sets,
    };
    let exp = read_config(&a.config, &overrides)?;
    let out = a
        .out
        .unwrap_or_else(|| Path::new("results").join(&exp.name));
    let options = TrainOptions {
        out,
        resume: a.resume,
        force: a.force,
        quiet: a.quiet,
    };
    let report = train(&exp, &options)?;
    if !a.quiet {
        emit(&format!(
            "{}: {} epochs in {:.1} s, best validation loss {:.6e} at epoch {}\n",
            report.out.display(),
            report.epochs,
            report.wall_seconds,
            report.best_val_loss,
            report.best_epoch
        ))?;
    }
    Ok(())
}

fn eval_cmd(a: EvalArgs) -> Result<()> {
    let (ckpt_path, run_dir) = match (&a.run, &a.checkpoint) {
        (Some(run), _) => resolve_run(run)?,
        (None, Some(path)) => resolve_checkpoint(path)?,
        (None, None) => unreachable!("clap requires RUN or --checkpoint"),
    };
    let checkpoint = Checkpoint::load(&ckpt_path)?;
    let exp = match &a.config {
        Some(c) => read_config(c, &Overrides::default())?,
        None => checkpoint.experiment(&ckpt_path)?,
    };
    checkpoint.check_fits(&exp, &ckpt_path)?;
    let TestSetup {
        exp,
        set,
        eval_horizon,
        plant,
    } = a.test.setup(exp)?;
    let dir = OutputDir::create(
        &a.out.clone().unwrap_or_else(|| run_dir.join("eval")),
        a.force,
        OutputKind::Evaluation,
    )?;
    let (m, trs) = evaluate(
        &exp,
        &plant,
        &checkpoint.controller,
        &set,
        exp.data.horizon,
        eval_horizon,
        a.test.trajectories,
    );
    write_metrics(dir.path(), &m)?;
    write_scenarios(&dir.file("scenarios.csv"), &set)?;
    write_rollouts(
        dir.path(),
        "",
        &plant,
        &exp.loss,
        &trs,
        usize::from(a.test.precision),
    )?;
    let path = dir.commit()?;
    emit(&format!(
        "{} ({} controller, epoch {}) on {} test scenarios of {}:\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        checkpoint.epoch,
        m.scenarios,
        exp.name
    ))?;
    emit(&summary(&m))?;
    emit(&format!("wrote {}\n", path.display()))?;
    non_finite_is_failure(&[("", &m)])
}

/// Exit 1 when some rollouts diverged: their metrics are written (counted in
/// `non_finite_rollouts`), but a non-finite number is a failure, never a result.
fn non_finite_is_failure(metrics: &[(&str, &crate::experiment::eval::Metrics)]) -> Result<()> {
    let bad: Vec<String> = metrics
        .iter()
        .filter(|(_, m)| m.non_finite_rollouts > 0)
        .map(|(label, m)| {
            let who = if label.is_empty() {
                String::new()
            } else {
                format!("{label}: ")
            };
            format!("{who}{} of {}", m.non_finite_rollouts, m.scenarios)
        })
        .collect();
    if bad.is_empty() {
        return Ok(());
    }
    Err(Error::Run(anyhow::anyhow!(
        "rollouts produced non-finite states, offsets or losses ({}); they are counted in non_finite_rollouts and left out of every other metric",
        bad.join(", ")
    )))
}

fn compare_cmd(a: CompareArgs) -> Result<()> {
    // Each RUN is a checkpoint or run folder (one controller), or a sweep folder (one
    // controller per grid point, each over its seeds).
    let mut entries: Vec<Entry> = Vec::new();
    let mut checks: Vec<(PathBuf, usize, usize)> = Vec::new();
    let mut first_exp = None;
    let mut sweep_dir = None;
    for r in &a.runs {
        let dir = Path::new(r);
        if dir.is_dir() && sweep::is_sweep(dir) {
            let plan = sweep::SweepPlan::load(dir)?;
            sweep_dir.get_or_insert_with(|| dir.to_path_buf());
            for (point, runs) in plan.points() {
                let mut members = Vec::new();
                // This sweep's experiment (not the first run's of the command line).
                let mut sweep_name = None;
                for run in runs {
                    let Some(best) = sweep::best_of(dir, run) else {
                        return Err(Error::input(
                            format!("{}: run {} has not been trained", dir.display(), run.dir),
                            "finish the sweep first (the same `rpb sweep` command resumes it)",
                        ));
                    };
                    let checkpoint = Checkpoint::load(&best)?;
                    if first_exp.is_none() {
                        first_exp = Some(checkpoint.experiment(&best)?);
                    }
                    sweep_name.get_or_insert_with(|| checkpoint.experiment.clone());
                    checks.push((best, entries.len(), members.len()));
                    members.push((Some(run.seed), checkpoint.controller));
                }
                let name = if point.is_empty() {
                    sweep_name.unwrap_or_else(|| "sweep".to_string())
                } else {
                    point
                };
                let mut entry = Entry::new(&name, Controller::base(), &entries);
                entry.members = members;
                entries.push(entry);
            }
            continue;
        }
        let (ckpt_path, _) = resolve_run(r)?;
        let checkpoint = Checkpoint::load(&ckpt_path)?;
        if first_exp.is_none() {
            first_exp = Some(checkpoint.experiment(&ckpt_path)?);
        }
        checks.push((ckpt_path, entries.len(), 0));
        entries.push(Entry::new(
            &checkpoint.experiment,
            checkpoint.controller,
            &entries,
        ));
    }
    let exp = match (&a.config, first_exp) {
        (Some(c), _) => read_config(c, &Overrides::default())?,
        (None, Some(e)) => e,
        (None, None) => return Err(Error::input("no runs to compare", "name at least one run")),
    };
    for (path, e, m) in &checks {
        crate::experiment::io::checkpoint::check_fits(&entries[*e].members[*m].1, &exp, path)?;
    }
    let TestSetup {
        exp,
        set,
        eval_horizon,
        plant,
    } = a.test.setup(exp)?;
    let labels: Vec<String> = entries.iter().map(|e| e.label.clone()).collect();
    let out_dir = a.out.unwrap_or_else(|| match &sweep_dir {
        Some(d) if a.runs.len() == 1 => d.join("compare"),
        _ => Path::new("results").join(default_compare_name(&labels)),
    });
    let dir = OutputDir::create(&out_dir, a.force, OutputKind::Comparison)?;
    let cmp = compare(
        &exp,
        &plant,
        entries,
        &set,
        exp.data.horizon,
        eval_horizon,
        a.test.trajectories,
    );
    let md = cmp.markdown(&format!("{} — {} test scenarios", exp.name, set.len()));
    write_atomic(&dir.file("compare.md"), md.as_bytes())?;
    cmp.write_csv(&dir.file("compare.csv"))?;
    write_scenarios(&dir.file("scenarios.csv"), &set)?;
    if cmp.has_seeds() {
        cmp.write_seed_csvs(dir.path())?;
    }
    for g in &cmp.groups {
        write_rollouts(
            dir.path(),
            &format!("_{}", g.label),
            &plant,
            &exp.loss,
            &g.trajectories,
            usize::from(a.test.precision),
        )?;
        if let [(_, m)] = g.members.as_slice() {
            write_json(&dir.file(&format!("metrics_{}.json", g.label)), m)?;
        }
    }
    let path = dir.commit()?;
    emit(&md)?;
    emit(&format!("wrote {}\n", path.display()))?;
    let metrics: Vec<(&str, &crate::experiment::eval::Metrics)> = cmp
        .groups
        .iter()
        .flat_map(|g| g.members.iter().map(move |(_, m)| (g.label.as_str(), m)))
        .collect();
    non_finite_is_failure(&metrics)
}

/// `compare_<labels>`, shortened when there are many runs (a folder name must stay short).
fn default_compare_name(labels: &[String]) -> String {
    let name = format!("compare_{}", labels.join("_"));
    if name.len() <= 100 {
        return name;
    }
    format!("compare_{}_and_{}_more", labels[0], labels.len() - 1)
}

fn sweep_cmd(a: SweepArgs) -> Result<()> {
    let grid = a
        .grid
        .iter()
        .map(|g| {
            sweep::GridAxis::parse(g)
                .map_err(|e| Error::input(e, "e.g. --grid loss.alpha_col=100,1000"))
        })
        .collect::<Result<Vec<_>>>()?;
    let plan = sweep::SweepPlan::new(&a.config, &a.seeds, &grid)?;
    // Every run's config is checked before any run starts.
    let experiments = plan
        .runs
        .iter()
        .map(|r| plan.experiment(r))
        .collect::<Result<Vec<_>>>()?;
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(format!("sweep_{}", experiments[0].name)));
    // The sweep's own arguments, for the commands of its tasks.
    let mut args = vec![a.config.display().to_string(), "--seeds".into()];
    args.push(
        a.seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(","),
    );
    for g in &a.grid {
        args.push("--grid".into());
        args.push(g.clone());
    }
    args.push("--out".into());
    args.push(dir.display().to_string());
    let program = std::env::args().next().unwrap_or_else(|| "rpb".into());
    if a.list {
        for r in &plan.runs {
            emit(&format!(
                "{}\n",
                sweep::task_command(&program, &args, &r.index.to_string())
            ))?;
        }
        return Ok(());
    }
    sweep::open(&dir, &plan)?;
    if a.emit.is_some() {
        let path = dir.join("sbatch.sh");
        write_atomic(
            &path,
            sweep::slurm_script(&program, &args, &plan, &dir).as_bytes(),
        )?;
        emit(&format!(
            "wrote {} ({} array tasks): sbatch {}\n",
            path.display(),
            plan.runs.len(),
            path.display()
        ))?;
        return Ok(());
    }
    let cores = rayon::current_num_threads();
    let failed = match a.task {
        Some(i) => {
            let Some(run) = plan.runs.get(i) else {
                return Err(Error::input(
                    format!(
                        "--task {i}: the sweep has {} runs (0 to {})",
                        plan.runs.len(),
                        plan.runs.len().saturating_sub(1)
                    ),
                    "see --list",
                ));
            };
            let what = sweep::run_one(&dir, run, &experiments[i])?;
            note_line(&format!("[task {i}] {}: {what}", run.dir));
            Vec::new()
        }
        None => {
            let jobs = a
                .jobs
                .unwrap_or_else(|| sweep::default_jobs(&experiments[0], cores, plan.runs.len()))
                .clamp(1, plan.runs.len().max(1));
            let threads = (cores / jobs).max(1);
            note_line(&format!(
                "sweep {}: {} runs ({} grid points × {} seeds), {jobs} at a time, {threads} thread(s) each",
                dir.display(),
                plan.runs.len(),
                plan.points().len(),
                plan.seeds.len()
            ));
            sweep::run_all(&dir, &plan, &experiments, jobs, threads)
        }
    };
    if failed.is_empty() {
        emit(&format!(
            "{}: {} runs complete; `rpb compare {}` aggregates them\n",
            dir.display(),
            plan.runs.len(),
            dir.display()
        ))?;
        return Ok(());
    }
    let list: Vec<String> = failed
        .iter()
        .map(|(i, e)| format!("{}: {e}", plan.runs[*i].dir))
        .collect();
    Err(Error::Run(anyhow::anyhow!(
        "{} of {} runs failed:\n  {}",
        failed.len(),
        plan.runs.len(),
        list.join("\n  ")
    )))
}

fn bench_cmd(a: BenchArgs) -> Result<()> {
    use crate::experiment::bench::{
        Suite, csv_bytes, epochs_summary, is_bench_csv, run_all, run_epochs, table, table_rows,
    };
    let suite = match &a.config {
        Some(c) => Suite::from_experiment(&read_config(c, &Overrides::default())?)
            .map_err(|e| Error::input(e, "check the [data] section"))?,
        None => Suite::paper_default(),
    };
    let dir = a.out.unwrap_or_else(|| PathBuf::from("."));
    let path = dir.join("bench.csv");
    prepare_file_output(&path, "a bench.csv", is_bench_csv)?;
    let mut rows = run_all(&suite);
    emit(&table(&suite, &rows))?;
    if a.config.is_none() {
        // The paper's larger experiment, end to end the slowest config: its epoch time.
        let mountain = Suite::mountain();
        let label = "mountain config";
        let more = run_epochs(&mountain, label);
        emit(&table_rows(&more))?;
        emit(&epochs_summary(&mountain, label, &more))?;
        rows.extend(more);
    }
    std::fs::create_dir_all(&dir).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", dir.display()),
            "choose another --out",
        )
    })?;
    write_own_file(&path, &csv_bytes(&rows)?, "a bench.csv", is_bench_csv)?;
    emit(&format!("wrote {}\n", path.display()))?;
    Ok(())
}

fn certify_cmd(a: CertifyArgs) -> Result<()> {
    for (name, v) in [
        ("--mismatch-gain", a.mismatch_gain),
        ("--plant-gain", a.plant_gain),
    ] {
        if let Some(x) = v
            && !(x.is_finite() && x >= 0.0)
        {
            return Err(Error::input(
                format!("{name} {x}: expected a gain ≥ 0"),
                "gains are non-negative numbers",
            ));
        }
    }
    if a.horizon == 0 || a.plant_horizon == 0 || a.restarts == 0 {
        return Err(Error::input(
            "--horizon, --plant-horizon and --restarts must be at least 1",
            "omit them for the defaults",
        ));
    }
    // Each search runs (restarts + 2 sinusoids) × iterations × 4 sequence maps: M's at 3
    // references of `horizon` steps, Fˣ's and Δ's of `plant_horizon` steps.
    let steps = (a.restarts as u128 + 2)
        * SearchSettings::default().iterations as u128
        * 4
        * (3 * a.horizon as u128 + 2 * a.plant_horizon as u128);
    if steps > 2_000_000_000 {
        return Err(Error::input(
            format!(
                "--restarts {} --horizon {} --plant-horizon {}: the gain searches would run {steps} map steps, hours of work",
                a.restarts, a.horizon, a.plant_horizon
            ),
            "use at most a few hundred restarts and a few thousand steps",
        ));
    }
    let (ckpt_path, run_dir) = resolve_run(&a.checkpoint.to_string_lossy())?;
    let checkpoint = Checkpoint::load(&ckpt_path)?;
    let exp = checkpoint.experiment(&ckpt_path)?;
    checkpoint.check_fits(&exp, &ckpt_path)?;
    // The references at which M's (reference-dependent) gain is estimated: the first test
    // scenarios'; the plant and mismatch searches hold the first of them.
    let mut data = exp.data.clone();
    data.n_test = data.n_test.min(3);
    let refs: Vec<Vec<f64>> = scenario_set(&data, exp.seed, SetKind::Test)
        .map_err(|m| Error::input(m, "check the [data] section"))?
        .iter()
        .flat_map(|s| {
            // Every target of waypoints, in order (one for a constant reference).
            let mut v: Vec<Vec<f64>> = Vec::new();
            for r in &s.reference {
                if v.last() != Some(r) {
                    v.push(r.clone());
                }
            }
            v
        })
        .collect();
    let r0 = refs
        .first()
        .cloned()
        .unwrap_or_else(|| vec![0.0; crate::core::plant::Plant::reference_dim(&exp.plant)]);
    let search = SearchSettings {
        horizon: a.horizon,
        plant_horizon: a.plant_horizon,
        restarts: a.restarts,
        ..Default::default()
    };
    // Where the certificate goes is checked before the searches run.
    let path = a
        .out
        .clone()
        .unwrap_or_else(|| run_dir.join("certificate.json"));
    prepare_file_output(&path, "a certificate", is_certificate)?;
    // The true plant: --mismatch, else the run's [true_plant], else unknown.
    let true_exp = with_mismatch(exp.clone(), a.mismatch.as_deref())?;
    let true_plant = true_exp.true_plant.as_ref();
    let describe = |p: &crate::core::plant::BuiltinPlant| {
        let values: Vec<String> = p
            .parameter_names()
            .iter()
            .filter_map(|n| p.parameter(n).map(|v| format!("{n} = {}", short_number(v))))
            .collect();
        format!("the true plant ({})", values.join(", "))
    };
    let plant_gain = match (a.plant_gain, true_plant, &exp.training.plant_family) {
        (Some(g), Some(tp), _) => {
            let est = plant_gain::estimate(tp, plant_gain::lurie_form(tp).as_ref(), &r0, &search);
            plant_gain::given(g, est, describe(tp))
        }
        (Some(g), None, _) => {
            let est = plant_gain::estimate(
                &exp.plant,
                plant_gain::lurie_form(&exp.plant).as_ref(),
                &r0,
                &search,
            );
            plant_gain::given(g, est, "the true plant (the estimate is the model's)")
        }
        (None, Some(tp), _) => {
            plant_gain::of_plant(tp, Scope::TruePlant, describe(tp), &r0, &search)
        }
        (None, None, Some(family)) => plant_gain::of_family(&exp.plant, family, &r0, &search),
        (None, None, None) => plant_gain::of_plant(
            &exp.plant,
            Scope::Model,
            "the controller's model (no true plant given)",
            &r0,
            &search,
        ),
    };
    let mismatch = match (a.mismatch_gain, true_plant) {
        (Some(g), _) => Some(mismatch::given(g)),
        (None, Some(tp)) => Some(mismatch::of_plants(&exp.plant, tp, &r0, &search)),
        (None, None) => None,
    };
    let mut cert = certify(
        &checkpoint.controller,
        &exp.plant,
        &refs,
        plant_gain,
        mismatch,
        search,
    );
    if exp.data.reference.switches()
        || exp
            .data
            .test_reference
            .as_ref()
            .is_some_and(|r| r.switches())
    {
        cert.notes
            .push(crate::report::certify::CHANGING_REFERENCE_NOTE.into());
    }
    let text = serde_json::to_string_pretty(&cert).map_err(anyhow::Error::from)?;
    write_own_file(&path, text.as_bytes(), "a certificate", is_certificate)?;
    emit(&format!(
        "{} ({} of {}, epoch {}):\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        exp.name,
        checkpoint.epoch
    ))?;
    emit(&cert.summary())?;
    emit(&format!("wrote {}\n", path.display()))?;
    Ok(())
}

/// An output file: its folder is created (an ancestor that is a file is bad input), and an
/// existing file must be one rpb wrote.
fn prepare_file_output(path: &Path, what: &str, is_ours: impl Fn(&[u8]) -> bool) -> Result<()> {
    let parent = crate::experiment::io::parent_of(path);
    let mut p = Some(parent);
    while let Some(dir) = p {
        if let Ok(meta) = std::fs::metadata(dir) {
            if !meta.is_dir() {
                return Err(Error::input(
                    format!("{} is not a folder", dir.display()),
                    "choose an output path whose folders exist or can be created",
                ));
            }
            break;
        }
        p = dir.parent();
    }
    std::fs::create_dir_all(parent).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", parent.display()),
            "choose another output path",
        )
    })?;
    check_own_file(path, what, is_ours)
}

fn export_cmd(a: ExportArgs) -> Result<()> {
    use crate::experiment::io::export::{Export, is_export};
    let (ckpt_path, run_dir) = resolve_run(&a.run)?;
    let checkpoint = Checkpoint::load(&ckpt_path)?;
    let exp = checkpoint.experiment(&ckpt_path)?;
    checkpoint.check_fits(&exp, &ckpt_path)?;
    let json = match (a.format.as_deref(), &a.out) {
        (Some(f), _) => f == "json",
        (None, Some(out)) => out.extension().is_some_and(|e| e == "json"),
        (None, None) => false,
    };
    let path = a.out.clone().unwrap_or_else(|| {
        run_dir.join(if json {
            "controller.json"
        } else {
            "controller.safetensors"
        })
    });
    prepare_file_output(&path, "an export", is_export)?;
    let export = Export::new(&checkpoint.controller, &exp.plant)?
        .with_meta("experiment", checkpoint.experiment.clone())
        .with_meta("epoch", checkpoint.epoch.to_string())
        .with_meta(
            "checkpoint",
            ckpt_path
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
        );
    if json {
        export.write_json(&path)
    } else {
        export.write_safetensors(&path)
    }
    .map_err(Error::from)?;
    let m = &export.metadata;
    emit(&format!(
        "{} ({} of {}, epoch {}): {} tensors, float64, {} names\n",
        ckpt_path.display(),
        checkpoint.controller.variant,
        exp.name,
        checkpoint.epoch,
        export.tensors.len(),
        m["naming"]
    ))?;
    if m["paper_compatible"] == "true" {
        emit(
            "loads with strict=True into the paper code's PerfBoostController (drop the plant.* keys)\n",
        )?;
    } else {
        emit(&format!(
            "not loadable into the paper code's PerfBoostController: {}\n",
            m["paper_incompatible"]
        ))?;
    }
    emit(&format!(
        "wrote {}; replay it with: python3 scripts/rpb_torch.py {}\n",
        path.display(),
        path.display()
    ))?;
    Ok(())
}

fn plot_cmd(a: PlotArgs) -> Result<()> {
    let labels = a
        .labels
        .iter()
        .map(|l| {
            l.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.to_string()))
                .ok_or_else(|| {
                    Error::input(
                        format!("--label {l}: expected NAME=TEXT"),
                        "e.g. --label corridor=rPB",
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let options = crate::report::plot::PlotOptions {
        out_dir: a.out.clone(),
        scenarios: a.scenarios.clone(),
        labels,
    };
    // Bad input (exit 2) or a failure to draw or write (exit 1), see plot::plot_with.
    let written =
        crate::report::plot::plot_with(&a.path, &options).map_err(|e| match Error::from(e) {
            Error::Input { what, .. } => Error::input(
                what,
                "pass a run, eval or compare folder, or a CSV written by rpb",
            ),
            other => other,
        })?;
    for w in written {
        emit(&format!("wrote {}\n", w.display()))?;
    }
    Ok(())
}
