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

use crate::core::controller::Controller;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::core::rollout::Scenario;
use crate::experiment::budget;
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::checkpoint::check_fits;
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
use std::path::{Path, PathBuf};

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
    train_on::<BuiltinPlant>(exp, None, None, opts, watcher)
}

/// [`train`] from `controller` (read from `source`) instead of the experiment's random
/// initialisation: epoch 0's parameters. With `training.epochs = 0` the run holds the
/// controller as given, with its validation loss — what `rpb import` writes, so that eval,
/// compare, certify and export take an imported controller like a trained one; resuming that
/// run with more epochs (`rpb train CONFIG --out RUN --resume --epochs N`) fine-tunes it.
/// The run's provenance names `source` and its SHA-256. The controller must fit `exp`
/// (dimensions and architecture), as a checkpoint must.
pub fn train_from(
    exp: &Experiment,
    controller: &Controller,
    source: &Path,
    opts: &TrainOptions,
) -> Result<TrainReport> {
    check_fits(controller, exp, source)?;
    let initial = Initial { controller, source };
    train_on::<BuiltinPlant>(exp, None, Some(initial), opts, &mut |_| Ok(()))
}

/// A run's first controller when it is not the experiment's random one ([`train_from`]).
#[derive(Clone, Copy)]
struct Initial<'a> {
    controller: &'a Controller,
    source: &'a Path,
}

/// How a run begins: from the experiment's random initialisation, from a given controller,
/// or from its own checkpoint (`--resume`).
#[derive(Clone, Copy)]
enum Begin<'a> {
    Fresh,
    From(&'a Controller),
    Resume,
}

/// [`train`] on a plant of the program's own (a [`GenericPlant`](crate::core::plant::GenericPlant)
/// through [`Derived`](crate::core::plant::Derived), or any [`Plant`]) with `exp`'s data,
/// loss and training settings, into a run folder that `rpb eval`, `rpb compare` and
/// `rpb plot` read like any other. Those commands rebuild the plant from the run's
/// config.toml, so `exp`'s `[plant]` must describe the same plant (as equations, say): before
/// training, the two are stepped from every state of the base controller's rollouts of the
/// training set, and a difference above [`TWIN_TOLERANCE`] (relative) in any component of
/// x⁺, v⁺ or the output is an input error naming the first one. A plant family and
/// `[true_plant]` are refused (the plant is trained as given).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// let exp = Experiment::from_str_with(text, "quick.toml", "quick", &Overrides { epochs: Some(1), ..Overrides::default() })?;
/// // Here the "own" plant is the config's; in practice it is a type of the program's.
/// let own = exp.plant.clone();
/// let dir = tempfile::tempdir()?;
/// let opts = TrainOptions { out: dir.path().join("quick"), resume: false, force: false, quiet: true };
/// let report = train_plant(&exp, &own, &opts)?;
/// assert_eq!(report.epochs, 1);
/// # Ok(())
/// # }
/// ```
pub fn train_plant<P: Plant>(
    exp: &Experiment,
    plant: &P,
    opts: &TrainOptions,
) -> Result<TrainReport> {
    train_on(exp, Some(plant), None, opts, &mut |_| Ok(()))
}

/// The largest relative difference ([`train_plant`]) between a plant of the program's own
/// and the config's description of it: rounding differences (another order of the same
/// operations) stay far below it.
pub const TWIN_TOLERANCE: f64 = 1e-9;

/// [`train_watched`] on the config's plant (`own` = None) or on a plant of the program's own,
/// from the experiment's random initialisation or from `initial`.
fn train_on<P: Plant>(
    exp: &Experiment,
    own: Option<&P>,
    initial: Option<Initial<'_>>,
    opts: &TrainOptions,
    watcher: &mut dyn FnMut(&EpochProgress) -> Result<()>,
) -> Result<TrainReport> {
    budget::training(exp, rayon::current_num_threads()).check(memory_limit(), "training")?;
    let train_set = scenarios(exp, SetKind::Train)?;
    let val_set = scenarios(exp, SetKind::Validation)?;
    let twin = match own {
        Some(plant) => Some(check_twin(exp, plant, &train_set)?),
        None => None,
    };
    let out = open_run_folder(opts)?;
    let mut provenance = Provenance::now("run");
    if let Some(i) = initial {
        let folder = i.source.parent().unwrap_or(Path::new("."));
        provenance = provenance.input("imported", folder, i.source, None)?;
    }
    provenance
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
    let bar = Bar::new(exp.training.epochs, opts.quiet);
    let mut log = Log::open(&out.file(run::LOG), bar.clone(), opts.quiet)?;
    if let Some(worst) = twin {
        log.line(&format!(
            "trained on a plant of the program's own; the config's [plant] ({}) describes it to {worst:.1e} (relative) on the training set's base rollouts",
            exp.plant.kind()
        ))?;
    }
    let begin = match (opts.resume, initial) {
        (true, _) => Begin::Resume,
        (false, Some(i)) => Begin::From(i.controller),
        (false, None) => Begin::Fresh,
    };
    if let Some(i) = initial {
        log.line(&format!(
            "epoch 0's controller: imported from {}",
            i.source.display()
        ))?;
    }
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
    let result = run_epochs(exp, own, begin, sets, &mut folder, observers);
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

/// The problem of `exp` (on the config's plant, or on the program's own), its start (fresh
/// or resumed), then the executor's epochs. Returns the final state; a divergence is
/// [`Error::Diverged`].
fn run_epochs<P: Plant>(
    exp: &Experiment,
    own: Option<&P>,
    begin: Begin<'_>,
    sets: Sets<'_>,
    folder: &mut RunFolder<'_>,
    observers: Observers<'_, '_>,
) -> Result<State> {
    if let Some(plant) = own {
        let problem = problem(exp, plant, plant, sets, None);
        return run_problem(exp, begin, &problem, folder, observers);
    }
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
    let family = draw
        .as_ref()
        .map(|d| d as &(dyn Fn(usize, usize) -> BuiltinPlant + Sync));
    let problem = problem(exp, plant, &exp.plant, sets, family);
    run_problem(exp, begin, &problem, folder, observers)
}

/// What a run of `exp` trains on, with `plant` and `model`.
fn problem<'a, P: Plant, M: Plant>(
    exp: &'a Experiment,
    plant: &'a P,
    model: &'a M,
    sets: Sets<'a>,
    family: Option<&'a (dyn Fn(usize, usize) -> P + Sync)>,
) -> Problem<'a, P, M> {
    Problem {
        plant,
        model,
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
        family,
    }
}

/// The start (fresh or resumed), then the executor's epochs, with the run's observers and
/// checkpoints.
fn run_problem<P: Plant, M: Plant>(
    exp: &Experiment,
    begin: Begin<'_>,
    problem: &Problem<'_, P, M>,
    folder: &mut RunFolder<'_>,
    observers: Observers<'_, '_>,
) -> Result<State> {
    let Observers { log, bar, watch } = observers;
    let header = loss_curve_columns(&exp.loss.term_names());
    let mut state = start(exp, begin, problem, folder, &header, log)?;
    let mut curve = LossCurve::open(
        &folder.out.file(run::LOSS_CURVE),
        &header,
        exp.loss.term_names(),
    )?;
    bar.set(state.epoch, None);
    let mut progress = Progress { bar: bar.clone() };
    let mut executor = Executor {
        problem,
        observers: vec![watch, &mut progress, &mut curve, log],
        checkpoints: Some(folder),
    };
    let start = match begin {
        Begin::Resume => Start::Resumed,
        Begin::Fresh | Begin::From(_) => Start::Fresh,
    };
    match executor.run(&mut state, start)?.termination {
        Termination::EpochsDone => Ok(state),
        Termination::Diverged { epoch, what } => Err(Error::Diverged {
            epoch,
            what,
            kept: None,
        }),
    }
}

/// [`train_plant`]'s check that the config's plant is the program's: both stepped from every
/// state of the base controller's rollouts (δ = 0) of `set` on `own`, at the training
/// horizon. Returns the largest relative difference; above [`TWIN_TOLERANCE`], or with other
/// dimensions, tracked components or velocities, an input error.
fn check_twin<P: Plant>(exp: &Experiment, own: &P, set: &[Scenario]) -> Result<f64> {
    let fix = "describe the same plant in the config's [plant] (e.g. as equations), or train it with `fit`, which needs no config";
    if exp.training.plant_family.is_some() || exp.true_plant.is_some() {
        return Err(Error::input(
            "a plant of the program's own is trained as given: the config's plant family or [true_plant] would not apply to it",
            "remove [training.plant_family] and [true_plant] from the config",
        ));
    }
    let cfg = &exp.plant;
    let dims = |p: &dyn Plant| (p.state_dim(), p.controller_dim(), p.reference_dim());
    if dims(own) != dims(cfg)
        || own.tracked() != cfg.tracked()
        || own.velocities() != cfg.velocities()
    {
        return Err(Error::input(
            format!(
                "the config's [plant] is not the program's plant: (states, controller states, references) {:?} against the program's {:?}, tracked {:?} against {:?}, velocities {:?} against {:?}",
                dims(cfg),
                dims(own),
                cfg.tracked(),
                own.tracked(),
                cfg.velocities(),
                own.velocities()
            ),
            fix,
        ));
    }
    let (n, m, p) = dims(own);
    let delta = vec![0.0; p];
    let (mut xa, mut va, mut xb, mut vb) = (vec![0.0; n], vec![0.0; m], vec![0.0; n], vec![0.0; m]);
    let (mut ya, mut yb) = (vec![0.0; p], vec![0.0; p]);
    let mut worst = 0.0f64;
    for (k, sc) in set.iter().enumerate() {
        let (mut x, mut v) = (sc.x0.clone(), vec![0.0; m]);
        for t in 0..exp.data.horizon {
            let r = sc.reference_at(t);
            own.step(&x, &v, &delta, r, &mut xa, &mut va);
            cfg.step(&x, &v, &delta, r, &mut xb, &mut vb);
            own.output(&x, &mut ya);
            cfg.output(&x, &mut yb);
            let pairs = [("x⁺", &xa, &xb), ("v⁺", &va, &vb), ("y", &ya, &yb)];
            for (what, a, b) in pairs {
                for (i, (a, b)) in a.iter().zip(b.iter()).enumerate() {
                    let rel = (a - b).abs() / a.abs().max(b.abs()).max(1.0);
                    // A NaN (a non-finite step) fails too.
                    if rel.is_nan() || rel > TWIN_TOLERANCE {
                        return Err(Error::input(
                            format!(
                                "the config's [plant] is not the program's plant: {what}[{i}] is {b:e} by the config and {a:e} by the program (training scenario {k}, step {t})"
                            ),
                            fix,
                        ));
                    }
                    worst = worst.max(rel);
                }
            }
            x.clone_from(&xa);
            v.clone_from(&va);
            if let Some(w) = sc.disturbance_at(t + 1) {
                x.iter_mut().zip(w).for_each(|(x, w)| *x += w);
            }
        }
    }
    Ok(worst)
}

/// The state to start from: a resumed run's (its curve cut back to its checkpoint), or a
/// fresh controller; then the run's config.toml and its first lines in the log.
fn start<P: Plant, M: Plant>(
    exp: &Experiment,
    begin: Begin<'_>,
    problem: &Problem<'_, P, M>,
    folder: &mut RunFolder<'_>,
    curve_header: &[String],
    log: &mut Log,
) -> Result<State> {
    let epochs = exp.training.epochs;
    let resume = matches!(begin, Begin::Resume);
    let state = if let Begin::From(c) = begin {
        State::starting_from(exp, c.clone())
    } else if resume {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::config::Overrides;
    use crate::experiment::config::overrides::Set;

    fn quick(sets: &[&str]) -> Experiment {
        let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
        let overrides = Overrides {
            epochs: Some(2),
            sets: sets.iter().map(|s| Set::parse(s).unwrap()).collect(),
            ..Overrides::default()
        };
        Experiment::from_str_with(text, "quick.toml", "quick", &overrides).unwrap()
    }

    fn opts(dir: &std::path::Path) -> TrainOptions {
        TrainOptions {
            out: dir.join("run"),
            resume: false,
            force: false,
            quiet: true,
        }
    }

    /// The config's own plant passes the check and trains the config's run to the bit.
    #[test]
    fn the_configs_own_plant_trains_the_same_run() {
        let exp = quick(&[]);
        let dir = tempfile::tempdir().unwrap();
        let own = train_plant(&exp, &exp.plant.clone(), &opts(dir.path())).unwrap();
        let cli = train(
            &exp,
            &TrainOptions {
                out: dir.path().join("cli"),
                ..opts(dir.path())
            },
        )
        .unwrap();
        // Everything but the wall-clock time the run took.
        let read = |p: &std::path::Path| {
            let text = std::fs::read_to_string(p.join(run::BEST)).unwrap();
            let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
            v.as_object_mut().unwrap().remove("wall_seconds").unwrap();
            v
        };
        assert_eq!(read(&own.out), read(&cli.out));
        let log = std::fs::read_to_string(own.out.join(run::LOG)).unwrap();
        assert!(log.contains("a plant of the program's own"), "{log}");
    }

    /// Another mass: the config does not describe the plant, refused before anything is written.
    #[test]
    fn a_config_that_describes_another_plant_is_refused() {
        let exp = quick(&[]);
        let heavier = quick(&["plant.mass=1.1"]);
        let dir = tempfile::tempdir().unwrap();
        let err = train_plant(&exp, &heavier.plant, &opts(dir.path()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("is not the program's plant: x⁺["), "{err}");
        assert!(!dir.path().join("run").exists());
        // Other dimensions: a single robot against the config's two.
        let one = quick(&["plant.agents=1", "data.initial_positions=[[1.0, 1.0]]"]);
        let err = train_plant(&exp, &one.plant, &opts(dir.path()))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("(states, controller states, references)"),
            "{err}"
        );
    }

    /// A plant family would not apply to the program's plant: refused.
    #[test]
    fn a_plant_family_is_refused() {
        let exp = quick(&["training.plant_family.mass_change=[-0.1, 0.1]"]);
        let dir = tempfile::tempdir().unwrap();
        let err = train_plant(&exp, &exp.plant.clone(), &opts(dir.path()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("plant family"), "{err}");
    }
}
