//! The command line: argument definitions (clap derive) and one function per subcommand,
//! each a recipe over the library (parse → validate → run → export); no domain logic here.
//!
//! `main.rs` calls [`main`], which maps [`Error`] to the exit-code contract:
//! 0 success, 1 the run failed, 2 bad usage, config, checkpoint or input.

use crate::experiment::compare::{Entry, compare};
use crate::experiment::config::Overrides;
use crate::experiment::error::{Error, Result};
use crate::experiment::eval::{TestSetup, evaluate, summary, with_mismatch};
use crate::experiment::io::run_dir::{resolve_checkpoint, resolve_run};
use crate::experiment::io::schema::{write_metrics, write_rollouts};
use crate::experiment::io::{Checkpoint, OutputDir, read_config, write_atomic, write_json};
use crate::experiment::scenario::{SetKind, scenario_set};
use crate::experiment::train::{TrainOptions, train};
use crate::report::certify::{Mismatch, SearchSettings, certify, mismatch_of};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "rpb",
    version,
    about = "Reference-tracking Performance Boosting: train neural-network controllers that keep a base controller's tracking while improving its transients",
    long_about = "Reference-tracking Performance Boosting (rPB).\n\nA base controller already makes the plant track references; rPB adds an offset to the reference, produced by a contractive REN times a bounded MLP of the disturbance reconstructed by an internal model. Tracking is kept for any parameter values; training (backpropagation through time, Adam) only shapes the transient.\n\nExit codes: 0 success, 1 the run failed (e.g. training diverged), 2 bad usage, config, checkpoint or input.",
    after_help = "Examples:\n  rpb train configs/quick.toml\n  rpb eval --checkpoint results/quick\n  rpb compare corridor_bpb corridor --config configs/corridor.toml\n  rpb bench"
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
    /// Evaluate several controllers and the base controller on identical scenarios.
    Compare(CompareArgs),
    /// Time the numerical core (median of repeats) and write bench.csv.
    Bench(BenchArgs),
    /// Certificates of a trained controller: the LMI of its REN parametrization, certified
    /// incremental-gain bounds of M1, M2 and M with empirical lower estimates, and the
    /// model-mismatch condition of Theorem 2.
    Certify(CertifyArgs),
    /// Draw SVG figures (trajectories, loss curves, δ over time) from a run, eval or compare
    /// folder, or a CSV file.
    Plot(PlotArgs),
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
    /// Override experiment.seed.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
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
    /// A checkpoint file, or a run folder (its best.json is used).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// Take the scenarios (test set, horizon, obstacles) from this config instead of the
    /// checkpoint's own.
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub test: TestArgs,
    /// Output folder (default: <run folder>/eval); replaced only when complete.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `rpb compare`.
#[derive(Args, Debug)]
pub struct CompareArgs {
    /// Runs: names under results/, run folders, or checkpoint files.
    #[arg(required = true, value_name = "RUN")]
    pub runs: Vec<String>,
    /// Take the scenarios from this config (default: the first run's config).
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub test: TestArgs,
    /// Output folder (default: results/compare_<runs>); replaced only when complete.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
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
    /// A checkpoint file, or a run folder (its best.json is used).
    pub checkpoint: PathBuf,
    /// α_Δ: incremental ℓ2 gain of the model mismatch, to check Theorem 2.
    #[arg(long, value_name = "ALPHA")]
    pub mismatch_gain: Option<f64>,
    /// Instead of --mismatch-gain: a true plant (e.g. `mass=+10%,b2=-30%`) whose α_Δ is
    /// estimated empirically.
    #[arg(long, value_name = "SPEC", conflicts_with = "mismatch_gain")]
    pub mismatch: Option<String>,
    /// α(Fˣ): incremental ℓ2 gain of the plant map (default: an empirical estimate).
    #[arg(long, value_name = "ALPHA")]
    pub plant_gain: Option<f64>,
    /// Steps of the input sequences of the empirical gain searches.
    #[arg(long, value_name = "T", default_value_t = 40)]
    pub horizon: usize,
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
    /// Run on a true plant that differs from the controllers' model, e.g.
    /// `mass=+10%,b2=-30%` or `mass=1.3` (robots: mass, k, b, b2; pendulum: mass, length,
    /// b, g; linear: entries of A and B, `A[1][0]=+20%`).
    #[arg(long, value_name = "SPEC")]
    pub mismatch: Option<String>,
}

impl TestArgs {
    fn setup(&self, exp: crate::experiment::config::Experiment) -> Result<TestSetup> {
        TestSetup::new(exp, self.scenarios, self.horizon, self.mismatch.as_deref())
    }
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
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// Runs one parsed command line in a thread pool of the requested size.
pub fn run(cli: Cli) -> Result<()> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = cli.threads {
        if n == 0 {
            return Err(Error::input(
                "--threads 0: at least one thread is needed",
                "pass --threads 1 or more, or omit it",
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
        Command::Bench(a) => bench_cmd(a),
        Command::Certify(a) => certify_cmd(a),
        Command::Plot(a) => plot_cmd(a),
    })
}

fn train_cmd(a: TrainArgs) -> Result<()> {
    let overrides = Overrides {
        epochs: a.epochs,
        seed: a.seed,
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
        println!(
            "{}: {} epochs in {:.1} s, best validation loss {:.6e} at epoch {}",
            report.out.display(),
            report.epochs,
            report.wall_seconds,
            report.best_val_loss,
            report.best_epoch
        );
    }
    Ok(())
}

fn eval_cmd(a: EvalArgs) -> Result<()> {
    let (ckpt_path, run_dir) = resolve_checkpoint(&a.checkpoint)?;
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
    let (m, trs) = evaluate(
        &exp,
        &plant,
        &checkpoint.controller,
        &set,
        exp.data.horizon,
        eval_horizon,
        a.test.trajectories,
    );
    let dir = OutputDir::create(
        &a.out.unwrap_or_else(|| run_dir.join("eval")),
        true,
        "an evaluation",
    )?;
    write_metrics(dir.path(), &m)?;
    write_rollouts(dir.path(), "", &plant, &exp.loss, &trs)?;
    let path = dir.commit()?;
    println!(
        "{} ({} controller, epoch {}) on {} test scenarios of {}:",
        ckpt_path.display(),
        checkpoint.controller.variant,
        checkpoint.epoch,
        m.scenarios,
        exp.name
    );
    print!("{}", summary(&m));
    println!("wrote {}", path.display());
    Ok(())
}

fn compare_cmd(a: CompareArgs) -> Result<()> {
    let mut entries: Vec<Entry> = Vec::new();
    let mut paths = Vec::new();
    let mut first_exp = None;
    for r in &a.runs {
        let (ckpt_path, _) = resolve_run(r)?;
        let checkpoint = Checkpoint::load(&ckpt_path)?;
        if first_exp.is_none() {
            first_exp = Some(checkpoint.experiment(&ckpt_path)?);
        }
        entries.push(Entry::new(
            &checkpoint.experiment,
            checkpoint.controller,
            &entries,
        ));
        paths.push(ckpt_path);
    }
    let exp = match (&a.config, first_exp) {
        (Some(c), _) => read_config(c, &Overrides::default())?,
        (None, Some(e)) => e,
        (None, None) => return Err(Error::input("no runs to compare", "name at least one run")),
    };
    for (path, e) in paths.iter().zip(&entries) {
        crate::experiment::io::checkpoint::check_fits(&e.controller, &exp, path)?;
    }
    let TestSetup {
        exp,
        set,
        eval_horizon,
        plant,
    } = a.test.setup(exp)?;
    let labels: Vec<String> = entries.iter().map(|e| e.label.clone()).collect();
    let cmp = compare(
        &exp,
        &plant,
        entries,
        &set,
        exp.data.horizon,
        eval_horizon,
        a.test.trajectories,
    );
    let out_dir = a
        .out
        .unwrap_or_else(|| Path::new("results").join(format!("compare_{}", labels.join("_"))));
    let dir = OutputDir::create(&out_dir, true, "a comparison")?;
    let md = cmp.markdown(&format!("{} — {} test scenarios", exp.name, set.len()));
    write_atomic(&dir.file("compare.md"), md.as_bytes())?;
    cmp.write_csv(&dir.file("compare.csv"))?;
    for (label, m, trs) in &cmp.rows {
        write_rollouts(dir.path(), &format!("_{label}"), &plant, &exp.loss, trs)?;
        write_json(&dir.file(&format!("metrics_{label}.json")), m)?;
    }
    let path = dir.commit()?;
    print!("{md}");
    println!("wrote {}", path.display());
    Ok(())
}

fn bench_cmd(a: BenchArgs) -> Result<()> {
    use crate::experiment::bench::{Suite, run_all, table, write_csv};
    let suite = match &a.config {
        Some(c) => Suite::from_experiment(&read_config(c, &Overrides::default())?)
            .map_err(|e| Error::input(e, "check the [data] section"))?,
        None => Suite::paper_default(),
    };
    let rows = run_all(&suite);
    print!("{}", table(&suite, &rows));
    let dir = a.out.unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&dir).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", dir.display()),
            "choose another --out",
        )
    })?;
    let path = dir.join("bench.csv");
    write_csv(&path, &rows)?;
    println!("wrote {}", path.display());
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
    if a.horizon == 0 || a.restarts == 0 {
        return Err(Error::input(
            "--horizon and --restarts must be at least 1",
            "omit them for the defaults",
        ));
    }
    let (ckpt_path, run_dir) = resolve_checkpoint(&a.checkpoint)?;
    let checkpoint = Checkpoint::load(&ckpt_path)?;
    let exp = checkpoint.experiment(&ckpt_path)?;
    checkpoint.check_fits(&exp, &ckpt_path)?;
    // The references at which M's (reference-dependent) gain is estimated: the first test
    // scenarios'.
    let mut data = exp.data.clone();
    data.n_test = data.n_test.min(3);
    let refs: Vec<Vec<f64>> = scenario_set(&data, exp.seed, SetKind::Test)
        .map_err(|m| Error::input(m, "check the [data] section"))?
        .iter()
        .map(|s| s.reference_at(0).to_vec())
        .collect();
    let search = SearchSettings {
        horizon: a.horizon,
        restarts: a.restarts,
        ..Default::default()
    };
    let true_exp = with_mismatch(exp.clone(), a.mismatch.as_deref())?;
    let (mismatch, note) = match (a.mismatch_gain, &a.mismatch) {
        (Some(g), _) => (Mismatch::Gain(g), None),
        (None, Some(_)) => mismatch_of(&exp.plant, true_exp.true_plant()),
        (None, None) => (Mismatch::None, None),
    };
    let mut cert = certify(
        &checkpoint.controller,
        &exp.plant,
        &refs,
        mismatch,
        a.plant_gain,
        search,
    );
    cert.notes.extend(note);
    let path = a.out.unwrap_or_else(|| run_dir.join("certificate.json"));
    write_json(&path, &cert)?;
    println!(
        "{} ({} of {}, epoch {}):",
        ckpt_path.display(),
        checkpoint.controller.variant,
        exp.name,
        checkpoint.epoch
    );
    print!("{}", cert.summary());
    println!("wrote {}", path.display());
    Ok(())
}

fn plot_cmd(a: PlotArgs) -> Result<()> {
    let written = crate::report::plot::plot_path(&a.path, a.out.as_deref()).map_err(|e| {
        if a.path.exists() {
            Error::Run(e)
        } else {
            Error::input(
                format!("{e:#}"),
                "pass a run, eval or compare folder, or a CSV written by rpb",
            )
        }
    })?;
    for w in written {
        println!("wrote {}", w.display());
    }
    Ok(())
}
