//! The command line: argument definitions (clap derive) and one function per subcommand.
//!
//! `main.rs` calls [`main`], which maps [`crate::error::Error`] to the exit-code contract:
//! 0 success, 1 the run failed, 2 bad usage, config, checkpoint or input.

use crate::compare::{Entry, compare};
use crate::config::{Experiment, Overrides};
use crate::error::{Error, Result};
use crate::eval::{evaluate, summary, write_metrics, write_obstacles, write_trajectories};
use crate::io::{Checkpoint, OutputDir};
use crate::scenario::{SetKind, scenario_set};
use crate::train::{TrainOptions, check_fits, experiment_of, train};
use clap::{Parser, Subcommand};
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
    Train {
        /// The experiment config (see configs/example.toml for every key).
        config: PathBuf,
        /// Run folder (default: results/<experiment.name>).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Override training.epochs.
        #[arg(long, value_name = "N")]
        epochs: Option<usize>,
        /// Override experiment.seed.
        #[arg(long, value_name = "S")]
        seed: Option<u64>,
        /// Continue the run in the output folder from its checkpoint.json (same result as an
        /// uninterrupted run).
        #[arg(long, conflicts_with = "force")]
        resume: bool,
        /// Replace an existing run folder (the old one is kept until the new run completes).
        #[arg(long)]
        force: bool,
        /// Print nothing but errors (train.log is still written).
        #[arg(long)]
        quiet: bool,
    },
    /// Evaluate a trained controller on test scenarios: metrics.json, metrics.csv, trajectories.csv.
    Eval {
        /// A checkpoint file, or a run folder (its best.json is used).
        #[arg(long, value_name = "PATH")]
        checkpoint: PathBuf,
        /// Take the scenarios (test set, horizon, obstacles) from this config instead of the
        /// checkpoint's own.
        #[arg(long, value_name = "CONFIG")]
        config: Option<PathBuf>,
        #[command(flatten)]
        test: TestArgs,
        /// Output folder (default: <run folder>/eval); replaced only when complete.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Evaluate several controllers and the base controller on identical scenarios.
    Compare {
        /// Runs: names under results/, run folders, or checkpoint files.
        #[arg(required = true, value_name = "RUN")]
        runs: Vec<String>,
        /// Take the scenarios from this config (default: the first run's config).
        #[arg(long, value_name = "CONFIG")]
        config: Option<PathBuf>,
        #[command(flatten)]
        test: TestArgs,
        /// Output folder (default: results/compare_<runs>); replaced only when complete.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Time the numerical core (median of repeats) and write bench.csv.
    Bench {
        /// Take sizes, horizon and training set from this config (default: the paper's sizes).
        config: Option<PathBuf>,
        /// Where to write bench.csv (default: the current folder).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Certificates of a trained controller: the LMI of its REN parametrization, certified
    /// incremental-gain bounds of M1, M2 and M with empirical lower estimates, and the
    /// model-mismatch condition of Theorem 2.
    Certify {
        /// A checkpoint file, or a run folder (its best.json is used).
        checkpoint: PathBuf,
        /// α_Δ: incremental ℓ2 gain of the model mismatch, to check Theorem 2.
        #[arg(long, value_name = "ALPHA")]
        mismatch_gain: Option<f64>,
        /// Instead of --mismatch-gain: a true plant (e.g. `mass=+10%,b2=-30%`) whose α_Δ is
        /// estimated empirically.
        #[arg(long, value_name = "SPEC", conflicts_with = "mismatch_gain")]
        mismatch: Option<String>,
        /// α(Fˣ): incremental ℓ2 gain of the plant map (default: an empirical estimate).
        #[arg(long, value_name = "ALPHA")]
        plant_gain: Option<f64>,
        /// Steps of the input sequences of the empirical gain searches.
        #[arg(long, value_name = "T", default_value_t = 40)]
        horizon: usize,
        /// Random starts of each empirical search.
        #[arg(long, value_name = "N", default_value_t = 8)]
        restarts: usize,
        /// Where to write the certificate (default: certificate.json next to the checkpoint).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Draw SVG figures (trajectories, loss curves, δ over time) from a run, eval or compare
    /// folder, or a CSV file.
    Plot {
        /// Run folder, eval folder, compare folder, or a CSV written by rpb.
        path: PathBuf,
        /// Output folder (default: next to the input).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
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
    /// `mass=+10%,b2=-30%` or `mass=1.3` (keys: mass, k, b, b2).
    #[arg(long, value_name = "SPEC")]
    pub mismatch: Option<String>,
}

/// What `eval` and `compare` run on: the experiment with the mismatch applied, its test set,
/// the extended horizon and the (true) plant.
struct TestSetup {
    exp: Experiment,
    set: Vec<crate::rollout::Scenario>,
    eval_horizon: usize,
    plant: crate::plant::Robots,
}

impl TestArgs {
    fn setup(&self, exp: Experiment) -> Result<TestSetup> {
        let exp = with_mismatch(exp, self.mismatch.as_deref())?;
        let set = test_set(&exp, self.scenarios)?;
        let eval_horizon = eval_horizon(&exp, self.horizon)?;
        let plant = exp.true_robots();
        Ok(TestSetup {
            exp,
            set,
            eval_horizon,
            plant,
        })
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
    pool.install(|| dispatch(cli.command))
}

fn dispatch(cmd: Command) -> Result<()> {
    match cmd {
        Command::Train {
            config,
            out,
            epochs,
            seed,
            resume,
            force,
            quiet,
        } => {
            let exp = Experiment::from_file_with(&config, &Overrides { epochs, seed })?;
            let out = out.unwrap_or_else(|| Path::new("results").join(&exp.name));
            let report = train(
                &exp,
                &TrainOptions {
                    out,
                    resume,
                    force,
                    quiet,
                },
            )?;
            if !quiet {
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
        Command::Eval {
            checkpoint,
            config,
            test,
            out,
        } => {
            let (ck_path, run_dir) = resolve_checkpoint(&checkpoint)?;
            let ck = Checkpoint::load(&ck_path)?;
            let exp = match &config {
                Some(c) => Experiment::from_file(c)?,
                None => experiment_of(&ck, &ck_path)?,
            };
            check_fits(&ck.controller, &exp, &ck_path)?;
            let TestSetup {
                exp,
                set,
                eval_horizon,
                plant,
            } = test.setup(exp)?;
            let (m, trs) = evaluate(
                &exp,
                &plant,
                &ck.controller,
                &set,
                exp.data.horizon,
                eval_horizon,
                test.trajectories,
            );
            let out_dir = out.unwrap_or_else(|| run_dir.join("eval"));
            let dir = OutputDir::create(&out_dir, true, "an evaluation")?;
            write_metrics(dir.path(), &m)?;
            write_trajectories(&dir.file("trajectories.csv"), &plant, &trs)?;
            write_obstacles(&dir.file("obstacles.csv"), &exp.loss)?;
            let path = dir.commit()?;
            println!(
                "{} ({} controller, epoch {}) on {} test scenarios of {}:",
                ck_path.display(),
                ck.controller.variant,
                ck.epoch,
                m.scenarios,
                exp.name
            );
            print!("{}", summary(&m));
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Compare {
            runs,
            config,
            test,
            out,
        } => {
            let mut entries = Vec::new();
            let mut first_exp = None;
            for r in &runs {
                let (ck_path, _) = resolve_run(r)?;
                let ck = Checkpoint::load(&ck_path)?;
                if first_exp.is_none() {
                    first_exp = Some(experiment_of(&ck, &ck_path)?);
                }
                let mut label = ck.experiment.clone();
                while label == "base"
                    || entries
                        .iter()
                        .any(|(_, e): &(PathBuf, Entry)| e.label == label)
                {
                    label.push('\'');
                }
                entries.push((
                    ck_path,
                    Entry {
                        label,
                        controller: ck.controller,
                    },
                ));
            }
            let exp = match &config {
                Some(c) => Experiment::from_file(c)?,
                None => first_exp.expect("at least one run"),
            };
            for (path, e) in &entries {
                check_fits(&e.controller, &exp, path)?;
            }
            let TestSetup {
                exp,
                set,
                eval_horizon,
                plant,
            } = test.setup(exp)?;
            let entries: Vec<Entry> = entries.into_iter().map(|(_, e)| e).collect();
            let labels: Vec<String> = entries.iter().map(|e| e.label.clone()).collect();
            let cmp = compare(
                &exp,
                &plant,
                entries,
                &set,
                exp.data.horizon,
                eval_horizon,
                test.trajectories,
            );
            let out_dir = out.unwrap_or_else(|| {
                Path::new("results").join(format!("compare_{}", labels.join("_")))
            });
            let dir = OutputDir::create(&out_dir, true, "a comparison")?;
            let md = cmp.markdown(&format!("{} — {} test scenarios", exp.name, set.len()));
            crate::io::write_atomic(&dir.file("compare.md"), md.as_bytes())?;
            cmp.write_csv(&dir.file("compare.csv"))?;
            write_obstacles(&dir.file("obstacles.csv"), &exp.loss)?;
            for (label, m, trs) in &cmp.rows {
                write_trajectories(&dir.file(&format!("trajectories_{label}.csv")), &plant, trs)?;
                crate::io::write_json(&dir.file(&format!("metrics_{label}.json")), m)?;
            }
            let path = dir.commit()?;
            print!("{md}");
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Bench { config, out } => {
            let suite = match &config {
                Some(c) => crate::benchsuite::Suite::from_experiment(&Experiment::from_file(c)?)
                    .map_err(|e| Error::input(e, "check the [data] section"))?,
                None => crate::benchsuite::Suite::paper_default(),
            };
            let rows = crate::benchsuite::run_all(&suite);
            print!("{}", crate::benchsuite::table(&suite, &rows));
            let dir = out.unwrap_or_else(|| PathBuf::from("."));
            std::fs::create_dir_all(&dir).map_err(|e| {
                Error::input(
                    format!("cannot create {}: {e}", dir.display()),
                    "choose another --out",
                )
            })?;
            let path = dir.join("bench.csv");
            crate::benchsuite::write_csv(&path, &rows)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Certify {
            checkpoint,
            mismatch_gain,
            mismatch,
            plant_gain,
            horizon,
            restarts,
            out,
        } => {
            for (name, v) in [
                ("--mismatch-gain", mismatch_gain),
                ("--plant-gain", plant_gain),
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
            if horizon == 0 || restarts == 0 {
                return Err(Error::input(
                    "--horizon and --restarts must be at least 1",
                    "omit them for the defaults",
                ));
            }
            let (ck_path, run_dir) = resolve_checkpoint(&checkpoint)?;
            let ck = Checkpoint::load(&ck_path)?;
            let exp = experiment_of(&ck, &ck_path)?;
            check_fits(&ck.controller, &exp, &ck_path)?;
            let mut e = exp.clone();
            e.data.n_test = e.data.n_test.min(3);
            let refs: Vec<Vec<f64>> = scenario_set(&e, SetKind::Test)
                .map_err(|m| Error::input(m, "check the [data] section"))?
                .iter()
                .map(|s| s.reference_at(0).to_vec())
                .collect();
            let search = crate::certify::SearchSettings {
                horizon,
                restarts,
                ..Default::default()
            };
            let true_exp = with_mismatch(exp.clone(), mismatch.as_deref())?;
            let true_plant = true_exp.true_robots();
            let (nom, tru) = (exp.physics, true_plant.physics());
            let drag_only = nom.mass == tru.mass && nom.k == tru.k && nom.b == tru.b;
            let mm = match (mismatch_gain, &mismatch) {
                (Some(g), _) => crate::certify::Mismatch::Gain(g),
                // Δₜ = −h (b2 − b̂2)/m tanh(qₜ₋₁): static and (h|Δb2|/m)-Lipschitz, exactly.
                (None, Some(_)) if drag_only => {
                    crate::certify::Mismatch::Gain(tru.h * (tru.b2 - nom.b2).abs() / tru.mass)
                }
                (None, Some(_)) => crate::certify::Mismatch::Plant(&true_plant),
                (None, None) => crate::certify::Mismatch::None,
            };
            let exact_drag = mismatch_gain.is_none() && mismatch.is_some() && drag_only;
            let mut cert = crate::certify::certify(
                &ck.controller,
                &exp.robots(),
                &refs,
                mm,
                plant_gain,
                search,
            );
            if exact_drag {
                cert.notes.push("α_Δ = h|b2 − b̂2|/m is exact for a drag-only mismatch: Δₜ = −h(b2 − b̂2)/m · tanh(qₜ₋₁) is static and tanh is 1-Lipschitz".into());
            }
            let path = out.unwrap_or_else(|| run_dir.join("certificate.json"));
            crate::io::write_json(&path, &cert)?;
            println!(
                "{} ({} of {}, epoch {}):",
                ck_path.display(),
                ck.controller.variant,
                exp.name,
                ck.epoch
            );
            print!("{}", cert.summary());
            println!("wrote {}", path.display());
            Ok(())
        }
        Command::Plot { path, out } => {
            let written = crate::plot::plot_path(&path, out.as_deref()).map_err(|e| {
                if path.exists() {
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
    }
}

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is.
fn resolve_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if path.is_dir() {
        for name in ["best.json", "checkpoint.json"] {
            let p = path.join(name);
            if p.exists() {
                return Ok((p, path.to_path_buf()));
            }
        }
        return Err(Error::input(
            format!("{} has no best.json or checkpoint.json", path.display()),
            "pass a run folder written by `rpb train`, or a checkpoint file",
        ));
    }
    if !path.exists() {
        return Err(Error::input(
            format!("{} does not exist", path.display()),
            "pass a checkpoint file or a run folder",
        ));
    }
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok((path.to_path_buf(), dir))
}

/// A RUN argument of `compare`: a checkpoint, a folder, or a name under results/.
fn resolve_run(run: &str) -> Result<(PathBuf, PathBuf)> {
    let p = Path::new(run);
    if p.exists() {
        return resolve_checkpoint(p);
    }
    let under = Path::new("results").join(run);
    if under.exists() {
        return resolve_checkpoint(&under);
    }
    Err(Error::input(
        format!("no run {run:?}: it is neither a file, a folder, nor results/{run}"),
        "train it first (`rpb train CONFIG`), or pass the path of its run folder",
    ))
}

fn test_set(exp: &Experiment, n: Option<usize>) -> Result<Vec<crate::rollout::Scenario>> {
    if n == Some(0) {
        return Err(Error::input(
            "--scenarios 0: nothing to evaluate",
            "pass --scenarios 1 or more",
        ));
    }
    let mut e = exp.clone();
    if let Some(n) = n {
        e.data.n_test = n;
    }
    scenario_set(&e, SetKind::Test)
        .map_err(|m| Error::input(m, "check [data.test_reference] / [data.reference]"))
}

fn with_mismatch(exp: Experiment, spec: Option<&str>) -> Result<Experiment> {
    match spec {
        None => Ok(exp),
        Some(s) => crate::config::apply_mismatch(&exp, s).map_err(|e| {
            Error::input(
                format!("--mismatch {s}: {e}"),
                "e.g. --mismatch mass=+10%,b2=-30%",
            )
        }),
    }
}

fn eval_horizon(exp: &Experiment, h: Option<usize>) -> Result<usize> {
    match h {
        Some(0) => Err(Error::input(
            "--horizon 0: the extended horizon must be at least one step",
            "omit --horizon to use 4 × the training horizon",
        )),
        Some(h) => Ok(h),
        None => Ok(exp.data.eval_horizon),
    }
}
