//! `rpb train`: a run folder around the training executor ([`executor`]) — the one loop of
//! Adam steps ([`step::Trainer`]) that [`fit()`](fit::fit) runs too — with the observers of
//! a run ([`observe`]: the log, the progress bar, the loss curve) and its checkpoints, which
//! resume exactly ([`state`]).
//!
//! Order of one run (as in argmin's executor): load the checkpoint (resume) or initialise
//! (fresh run: random controller, epoch-0 evaluation) → for each epoch: shuffle the
//! training set, one Adam step per batch of the mean closed-loop loss (BPTT) → at every log
//! epoch: validation loss on the separate validation set, a row of `loss_curve.csv`, the last
//! checkpoint, and the best snapshot when the validation loss improves. A non-finite loss or
//! gradient, or a loss above [`executor::DIVERGENCE_FACTOR`] (10⁶) times the best validation
//! loss so far, stops the run with [`Error::Diverged`] (exit 1) and leaves the last good
//! checkpoint.
//!
//! Everything random is drawn from streams derived from the experiment seed ("init",
//! "shuffle", the scenario sets), and the shuffling stream is saved in checkpoints, so that a
//! resumed run is identical to an uninterrupted one.

mod bar;
pub(crate) mod executor;
pub mod fit;
pub(crate) mod observe;
pub mod state;
pub mod step;

pub use fit::{FitOptions, fit};
pub use observe::EpochProgress;

use crate::core::plant::BuiltinPlant;
use crate::core::rollout::Scenario;
use crate::experiment::budget;
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::layout::run;
use crate::experiment::io::ownership::remove_stale_outputs;
use crate::experiment::io::provenance::Provenance;
use crate::experiment::io::run_files::truncate_curve;
use crate::experiment::io::schema::loss_curve_columns;
use crate::experiment::io::{OutputDir, OutputKind, memory_limit, write_atomic};
use crate::experiment::scenario::{SetKind, scenario_set};
use bar::Bar;
use executor::{Executor, Problem, SaveCheckpoint, Start, Termination, Visit};
use observe::{Log, LossCurve, Progress, Watch};
use state::State;
use std::path::PathBuf;

/// How a run is started and reported.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // As `rpb train configs/quick.toml --out runs/quick --resume`: continues a run killed
/// // part-way (a run already complete is left as it is).
/// let opts = TrainOptions { out: "runs/quick".into(), resume: true, force: false, quiet: false };
/// assert!(opts.resume && !opts.force);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub out: PathBuf,
    pub resume: bool,
    pub force: bool,
    pub quiet: bool,
}

/// What a finished run reports.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let dir = tempfile::tempdir()?;
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &Overrides { epochs: Some(1), ..Overrides::default() })?;
/// let opts = TrainOptions { out: dir.path().join("run"), resume: false, force: false, quiet: true };
/// let report = train(&exp, &opts)?;
/// assert!(report.best_epoch <= report.epochs && report.best_val_loss.is_finite());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub out: PathBuf,
    pub epochs: usize,
    pub best_epoch: usize,
    pub best_val_loss: f64,
    pub wall_seconds: f64,
}

/// Trains `exp` into `opts.out`: a recipe (as argmin's executor): open the run folder,
/// start (fresh or resumed), then the executor's epochs with the log, progress-bar and
/// loss-curve observers and the run's checkpoints, then commit the folder.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let dir = tempfile::tempdir()?;
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &Overrides { epochs: Some(1), ..Overrides::default() })?;
/// let opts = TrainOptions { out: dir.path().join("quick"), resume: false, force: false, quiet: true };
/// let report: TrainReport = train(&exp, &opts)?;
/// assert_eq!(report.epochs, 1);
/// let checkpoint = Checkpoint::load(&report.out.join("checkpoint.json"))?;
/// assert_eq!(checkpoint.epoch, 1);
/// # Ok(())
/// # }
/// ```
pub fn train(exp: &Experiment, opts: &TrainOptions) -> Result<TrainReport> {
    train_watched(exp, opts, &mut |_| Ok(()))
}

/// [`train`] with a watcher called after every epoch (and epoch 0) with the epoch's
/// [`EpochProgress`], before that epoch's loss-curve row and checkpoint are written: an
/// error it returns stops the run there and is returned (the run folder is then resumable
/// from its last checkpoint, or, if it had none yet, not left behind). The Python package
/// reports progress and stops on Ctrl-C through it.
///
/// # Example
///
/// ```
/// use rpb::experiment::train::train_watched;
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// let dir = tempfile::tempdir()?;
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &Overrides { epochs: Some(2), ..Overrides::default() })?;
/// let opts = TrainOptions { out: dir.path().join("quick"), resume: false, force: false, quiet: true };
/// let mut seen = Vec::new();
/// let report = train_watched(&exp, &opts, &mut |p| {
///     seen.push((p.epoch, p.train.total()));
///     Ok(())
/// })?;
/// assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), vec![0, 1, 2]);
/// assert_eq!(report.epochs, 2);
/// # Ok(())
/// # }
/// ```
pub fn train_watched(
    exp: &Experiment,
    opts: &TrainOptions,
    watcher: &mut dyn FnMut(&EpochProgress) -> Result<()>,
) -> Result<TrainReport> {
    budget::training(exp, rayon::current_num_threads()).check(memory_limit(), "training")?;
    let out = open_run_folder(opts)?;
    Provenance::now("run")
        .config(exp, None)
        .scenarios(
            SetKind::Validation.label(),
            exp.data.test_seed,
            exp.data.n_validation,
            exp.data.horizon,
            None,
        )
        .mismatch(
            exp.true_plant
                .as_ref()
                .map(|_| "[true_plant] of the config"),
        )
        .write_into(out.path())?;
    let train_set = scenarios(exp, SetKind::Train)?;
    let val_set = scenarios(exp, SetKind::Validation)?;
    let bar = Bar::new(exp.training.epochs, opts.quiet);
    let mut log = Log::open(&out.file(run::LOG), bar.clone(), opts.quiet)?;
    let mut folder = RunFolder {
        exp,
        out,
        saved: None,
        stale_removed: !opts.resume,
    };
    let sets = Sets {
        train: &train_set,
        validation: &val_set,
    };
    let mut watch = Watch { watcher };
    let observers = Observers {
        log: &mut log,
        bar: &bar,
        watch: &mut watch,
    };
    let result = run_epochs(exp, opts.resume, sets, &mut folder, observers);
    bar.finish();
    let RunFolder { out, saved, .. } = folder;
    match result {
        Ok(state) => {
            log.line(&format!(
                "done: {} epochs in {:.1} s; best validation loss {:.6e} at epoch {}",
                state.epoch, state.wall, state.best_val, state.best_epoch
            ))?;
            Ok(TrainReport {
                out: out.commit()?,
                epochs: state.epoch,
                best_epoch: state.best_epoch,
                best_val_loss: state.best_val,
                wall_seconds: state.wall,
            })
        }
        Err(Error::Diverged { epoch, what, .. }) => {
            // What is left: a run folder of its own keeps its last good checkpoint (it is
            // resumable); a run that was to replace another is discarded, the other kept.
            let kept = if out.path() == out.target() {
                saved.map(|e| (out.file(run::CHECKPOINT).display().to_string(), e))
            } else {
                None
            };
            let replaced = out.path() != out.target() && out.target().exists();
            let target = out.target().to_path_buf();
            let _ = log.line(&format!("diverged in epoch {epoch}: {what}"));
            if out.path() != out.target() {
                out.discard();
            }
            let what = if replaced {
                format!("{what}; {} was left as it was", target.display())
            } else {
                what
            };
            Err(Error::Diverged { epoch, what, kept })
        }
        Err(e) => {
            let _ = log.line(&format!("stopped: {e}"));
            // A new folder that never became resumable is not left behind.
            if out.path() != out.target() {
                out.discard();
            }
            Err(e)
        }
    }
}

/// A scenario set of the experiment.
fn scenarios(exp: &Experiment, kind: SetKind) -> Result<Vec<Scenario>> {
    scenario_set(&exp.data, exp.seed, kind).map_err(|e| Error::input(e, "check the [data] section"))
}

/// The training and validation sets of a run.
#[derive(Clone, Copy)]
struct Sets<'a> {
    train: &'a [Scenario],
    validation: &'a [Scenario],
}

/// The observers of a run besides its loss curve: the log, the progress bar and the
/// caller's watcher.
struct Observers<'a, 'w> {
    log: &'a mut Log,
    bar: &'a Bar,
    watch: &'a mut Watch<'w>,
}

/// The problem of `exp`, its start (fresh or resumed), then the executor's epochs. Returns
/// the final state; a divergence is [`Error::Diverged`].
fn run_epochs(
    exp: &Experiment,
    resume: bool,
    sets: Sets<'_>,
    folder: &mut RunFolder<'_>,
    observers: Observers<'_, '_>,
) -> Result<State> {
    let Observers { log, bar, watch } = observers;
    // The plant the rollouts run on: the true plant if the config trains against it, else
    // the nominal one (the same object as the controller's model, so that the rollout
    // evaluates the step once).
    let plant = if exp.train_on_true_plant {
        exp.true_plant()
    } else {
        &exp.plant
    };
    // A plant family: each Adam step on its plant of (epoch, step).
    let draw = exp.training.plant_family.as_ref().map(|f| {
        move |epoch: usize, step: usize| -> BuiltinPlant {
            f.draw(&exp.plant, exp.seed, epoch, step)
        }
    });
    let problem = Problem {
        plant,
        model: &exp.plant,
        loss: &exp.loss,
        train_set: sets.train,
        validation: Some(sets.validation),
        horizon: exp.data.horizon,
        batch_size: exp.training.batch_size,
        epochs: exp.training.epochs,
        log_interval: exp.training.log_interval,
        schedule: exp.training.schedule(),
        visit: if exp.training.shuffle {
            Visit::Shuffled
        } else {
            Visit::InOrder
        },
        family: draw
            .as_ref()
            .map(|d| d as &(dyn Fn(usize, usize) -> BuiltinPlant + Sync)),
    };
    let header = loss_curve_columns(&exp.loss.term_names());
    let mut state = start(exp, resume, &problem, folder, &header, log)?;
    let mut curve = LossCurve::open(
        &folder.out.file(run::LOSS_CURVE),
        &header,
        exp.loss.term_names(),
    )?;
    bar.set(state.epoch, None);
    let mut progress = Progress { bar: bar.clone() };
    let mut executor = Executor {
        problem: &problem,
        observers: vec![watch, &mut progress, &mut curve, log],
        checkpoints: Some(folder),
    };
    let start = if resume { Start::Resumed } else { Start::Fresh };
    match executor.run(&mut state, start)?.termination {
        Termination::EpochsDone => Ok(state),
        Termination::Diverged { epoch, what } => Err(Error::Diverged {
            epoch,
            what,
            kept: None,
        }),
    }
}

/// The state to start from: a resumed run's (its curve cut back to its checkpoint), or a
/// fresh controller; then the run's config.toml and its first lines in the log.
fn start(
    exp: &Experiment,
    resume: bool,
    problem: &Problem<'_, BuiltinPlant, BuiltinPlant>,
    folder: &mut RunFolder<'_>,
    curve_header: &[String],
    log: &mut Log,
) -> Result<State> {
    let epochs = exp.training.epochs;
    let state = if resume {
        let state = State::resume(exp, folder.out.path())?;
        // Rows beyond the checkpoint (a crash after the row) are not the uninterrupted
        // run's, nor is the validation of an epoch this schedule does not log (the last
        // epoch of a shorter run): it keeps its training loss only.
        truncate_curve(&folder.out.file(run::LOSS_CURVE), curve_header, |e| {
            (e <= state.epoch).then(|| problem.logs(e))
        })?;
        folder.saved = Some(state.epoch);
        state
    } else {
        State::fresh(exp)
    };
    write_atomic(&folder.out.file(run::CONFIG), exp.resolved_toml.as_bytes())?;
    if resume {
        log.line(&format!(
            "resuming {} at epoch {} of {epochs}",
            exp.name, state.epoch
        ))?;
        return Ok(state);
    }
    log.line(&format!(
        "rpb {}: training {} ({} controller, {} parameters) on {} scenarios, {} validation, horizon {}, {epochs} epochs, batch {}",
        env!("CARGO_PKG_VERSION"),
        exp.name,
        exp.controller.variant,
        state.trainer.controller.num_params(),
        problem.train_set.len(),
        problem.validation.map_or(0, <[Scenario]>::len),
        exp.data.horizon,
        exp.training.batch_size
    ))?;
    if let Some(f) = &exp.training.plant_family {
        let ranges: Vec<String> = exp
            .plant
            .parameter_names()
            .iter()
            .zip(&f.ranges)
            .map(|(name, r)| format!("{name} ×(1 + U{r:?})"))
            .collect();
        log.line(&format!(
            "each Adam step on a plant drawn from the family {}; validation on the {} plant",
            ranges.join(", "),
            if exp.train_on_true_plant {
                "true"
            } else {
                "nominal"
            }
        ))?;
    }
    Ok(state)
}

/// The run folder as the executor's checkpoint writer: checkpoint.json at every log epoch,
/// best.json when the validation loss improves (after removing what a resumed run made from
/// the older best.json), and a new folder moved into place once it is resumable.
struct RunFolder<'a> {
    exp: &'a Experiment,
    out: OutputDir,
    /// The epoch of the last checkpoint written.
    saved: Option<usize>,
    /// Whether the outputs made from an older best.json (a resumed run's) are gone.
    stale_removed: bool,
}

impl SaveCheckpoint for RunFolder<'_> {
    fn save(&mut self, state: &State, best: bool) -> Result<Vec<String>> {
        let mut lines = Vec::new();
        if best && !self.stale_removed {
            lines = remove_stale_outputs(self.out.path())?;
            self.stale_removed = true;
        }
        if best {
            state
                .checkpoint(self.exp, true)
                .save(&self.out.file(run::BEST))?;
        }
        state
            .checkpoint(self.exp, false)
            .save(&self.out.file(run::CHECKPOINT))?;
        self.saved = Some(state.epoch);
        // Resumable from here on: a new folder is moved into place now.
        self.out.publish_if_new()?;
        Ok(lines)
    }
}

/// The run folder: the existing one (`--resume`), or a new one, staged until it is
/// resumable (and, replacing an old run with `--force`, until it is complete).
fn open_run_folder(opts: &TrainOptions) -> Result<OutputDir> {
    if !opts.resume {
        return OutputDir::create(&opts.out, opts.force, OutputKind::Run);
    }
    let dir = OutputDir::existing(&opts.out, OutputKind::Run).map_err(|e| match e {
        Error::Input { .. } if !opts.out.exists() => Error::input(
            format!("cannot resume: {} does not exist", opts.out.display()),
            "start the run without --resume",
        ),
        e => e,
    })?;
    let ck = opts.out.join(run::CHECKPOINT);
    if !ck.exists() {
        return Err(Error::input(
            format!("cannot resume: {} does not exist", ck.display()),
            "start the run without --resume",
        ));
    }
    Ok(dir)
}
