//! The training executor: an explicit loop around one Adam step ([`step::Trainer`]), with
//! observers ([`observe`]) and checkpoints that resume exactly ([`state`]).
//!
//! Order of one run (as in argmin's executor): load the checkpoint (resume) or initialise
//! (fresh run: random controller, epoch-0 evaluation) → for each epoch: shuffle the
//! training set, one Adam step per batch of the mean closed-loop loss (BPTT) → at every log
//! epoch: validation loss on the separate validation set, a row of `loss_curve.csv`, the last
//! checkpoint, and the best snapshot when the validation loss improves. A non-finite loss or
//! gradient stops the run with [`Error::Diverged`] and leaves the last good checkpoint.
//!
//! Everything random is drawn from streams derived from the experiment seed ("init",
//! "shuffle", the scenario sets), and the shuffling stream is saved in checkpoints, so that a
//! resumed run is identical to an uninterrupted one.
//!
//! [`fit()`](fit::fit) is the same Adam step over a training set in memory, for a library user's own
//! plant (no files).

pub mod fit;
pub mod observe;
pub mod state;
pub mod step;

pub use fit::{FitOptions, fit};

use crate::core::loss::LossTerms;
use crate::core::plant::BuiltinPlant;
use crate::core::rollout::{ClosedLoop, Scenario};
use crate::experiment::budget;
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::layout::run;
use crate::experiment::io::ownership::remove_stale_outputs;
use crate::experiment::io::run_files::{append_curve, truncate_curve};
use crate::experiment::io::schema::loss_curve_columns;
use crate::experiment::io::{OutputDir, OutputKind, memory_limit, write_atomic};
use crate::experiment::scenario::{SetKind, scenario_set};
use observe::{Reporter, curve_row, train_row};
use state::State;
use std::path::PathBuf;
use std::time::Instant;

/// How a run is started and reported.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub out: PathBuf,
    pub resume: bool,
    pub force: bool,
    pub quiet: bool,
}

/// What a finished run reports.
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub out: PathBuf,
    pub epochs: usize,
    pub best_epoch: usize,
    pub best_val_loss: f64,
    pub wall_seconds: f64,
}

/// Trains `exp` into `opts.out`: a recipe (as argmin's executor): open the run folder,
/// start (fresh or resumed), then epochs of Adam steps with a validation, a curve row and
/// checkpoints at every log epoch, then commit the folder.
pub fn train(exp: &Experiment, opts: &TrainOptions) -> Result<TrainReport> {
    budget::training(exp, rayon::current_num_threads()).check(memory_limit(), "training")?;
    let out = open_run_folder(opts)?;
    let mut run = Run::new(exp, opts, out)?;
    let result = run.run();
    let Run {
        mut reporter,
        out,
        saved,
        ..
    } = run;
    reporter.finish();
    match result {
        Ok(state) => {
            reporter.line(&format!(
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
            let _ = reporter.line(&format!("diverged in epoch {epoch}: {what}"));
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
            let _ = reporter.line(&format!("stopped: {e}"));
            Err(e)
        }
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

/// What stays fixed during a run: the experiment, its plant and scenario sets, where the
/// outputs go, and the observers.
struct Run<'a> {
    exp: &'a Experiment,
    resume: bool,
    /// The plant the rollouts run on: the true plant if the config trains against it, else
    /// the nominal one (the same object as the controller's model, so that the rollout
    /// evaluates the step once).
    plant: &'a BuiltinPlant,
    train_set: Vec<Scenario>,
    val_set: Vec<Scenario>,
    out: OutputDir,
    /// The loss terms the curve logs, and its header.
    terms: Vec<&'static str>,
    curve_header: Vec<String>,
    reporter: Reporter,
    /// The epoch of the last checkpoint written.
    saved: Option<usize>,
    /// Whether the outputs made from an older best.json (a resumed run's) are gone.
    stale_removed: bool,
    started: Instant,
    /// Wall time of the run before this process (resumed runs).
    wall0: f64,
    order: Vec<usize>,
}

impl<'a> Run<'a> {
    fn new(exp: &'a Experiment, opts: &TrainOptions, out: OutputDir) -> Result<Run<'a>> {
        let plant = if exp.train_on_true_plant {
            exp.true_plant()
        } else {
            &exp.plant
        };
        let set = |kind| {
            scenario_set(&exp.data, exp.seed, kind)
                .map_err(|e| Error::input(e, "check the [data] section"))
        };
        let train_set = set(SetKind::Train)?;
        let val_set = set(SetKind::Validation)?;
        let reporter = Reporter::new(&out.file(run::LOG), exp.training.epochs, opts.quiet)?;
        Ok(Run {
            exp,
            resume: opts.resume,
            plant,
            order: (0..train_set.len()).collect(),
            train_set,
            val_set,
            out,
            terms: exp.loss.term_names(),
            curve_header: loss_curve_columns(&exp.loss.term_names()),
            reporter,
            saved: None,
            stale_removed: !opts.resume,
            started: Instant::now(),
            wall0: 0.0,
        })
    }

    /// Start, then epochs of Adam steps with a validation, a curve row and checkpoints at
    /// every log epoch.
    fn run(&mut self) -> Result<State> {
        let mut state = self.start()?;
        while state.epoch < self.exp.training.epochs {
            let train_terms = self.epoch(&mut state)?;
            if self.logs(state.epoch) {
                self.log_epoch(&mut state, &train_terms)?;
            } else {
                // Every epoch has its training loss in the curve; validation and checkpoints
                // only at the log epochs.
                let lr = self.exp.training.schedule().at(state.epoch);
                append_curve(
                    &self.curve(),
                    &self.curve_header,
                    &train_row(&self.terms, state.epoch, &train_terms, lr, self.wall()),
                )?;
            }
        }
        Ok(state)
    }

    fn curve(&self) -> PathBuf {
        self.out.file(run::LOSS_CURVE)
    }

    fn wall(&self) -> f64 {
        self.wall0 + self.started.elapsed().as_secs_f64()
    }

    /// Epoch 0: a resumed run's state (its curve cut back to its checkpoint), or a fresh
    /// controller with its epoch-0 losses, curve row and checkpoints.
    fn start(&mut self) -> Result<State> {
        let exp = self.exp;
        let epochs = exp.training.epochs;
        let mut state = if self.resume {
            let state = State::resume(exp, self.out.path())?;
            // Rows beyond the checkpoint (a crash after the row) are not the uninterrupted
            // run's, nor is the validation of an epoch this schedule does not log (the last
            // epoch of a shorter run): it keeps its training loss only.
            truncate_curve(&self.curve(), &self.curve_header, |e| {
                (e <= state.epoch).then(|| self.logs(e))
            })?;
            self.saved = Some(state.epoch);
            state
        } else {
            State::fresh(exp)
        };
        write_atomic(&self.out.file(run::CONFIG), exp.resolved_toml.as_bytes())?;
        self.wall0 = state.wall;
        self.started = Instant::now();
        self.reporter.start_at(state.epoch);
        if self.resume {
            self.reporter.line(&format!(
                "resuming {} at epoch {} of {epochs}",
                exp.name, state.epoch
            ))?;
            return Ok(state);
        }
        self.reporter.line(&format!(
            "rpb {}: training {} ({} controller, {} parameters) on {} scenarios, {} validation, horizon {}, {epochs} epochs, batch {}",
            env!("CARGO_PKG_VERSION"),
            exp.name,
            exp.controller.variant,
            state.trainer.controller.num_params(),
            self.train_set.len(),
            self.val_set.len(),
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
            self.reporter.line(&format!(
                "each Adam step on a plant drawn from the family {}; validation on the {} plant",
                ranges.join(", "),
                if exp.train_on_true_plant {
                    "true"
                } else {
                    "nominal"
                }
            ))?;
        }
        let tr = self.set_loss(&state, &self.train_set);
        let va = self.set_loss(&state, &self.val_set);
        if !(tr.is_finite() && va.is_finite()) {
            return Err(Error::Diverged {
                epoch: 0,
                what: "the untrained controller's loss is not finite".into(),
                kept: None,
            });
        }
        state.best_val = va.total();
        let lr = exp.training.schedule().at(1);
        append_curve(
            &self.curve(),
            &self.curve_header,
            &curve_row(&self.terms, 0, &tr, &va, true, lr, self.wall()),
        )?;
        self.reporter.line(&format!(
            "epoch 0/{epochs}  train {:.6e}  val {:.6e} (best)",
            tr.total(),
            va.total()
        ))?;
        state.wall = self.wall();
        self.save(&state, true)?;
        // Resumable from here on: a new folder is moved into place now.
        self.out.publish_if_new()?;
        Ok(state)
    }

    /// One epoch: the training set shuffled, one Adam step per batch (on this step's plant
    /// of a plant family, if any). Returns the epoch's mean training loss terms.
    fn epoch(&mut self, state: &mut State) -> Result<LossTerms> {
        let exp = self.exp;
        let epoch = state.epoch + 1;
        let lr = exp.training.schedule().at(epoch);
        self.order.iter_mut().enumerate().for_each(|(i, o)| *o = i);
        if exp.training.shuffle {
            state.rng.shuffle(&mut self.order);
        }
        let mut epoch_terms = LossTerms::default();
        let mut batch: Vec<Scenario> = Vec::with_capacity(exp.training.batch_size);
        for (step, chunk) in self.order.chunks(exp.training.batch_size).enumerate() {
            batch.clear();
            batch.extend(chunk.iter().map(|&i| self.train_set[i].clone()));
            let drawn = exp
                .training
                .plant_family
                .as_ref()
                .map(|f| f.draw(&exp.plant, exp.seed, epoch, step));
            let plant = drawn.as_ref().unwrap_or(self.plant);
            let summary = state
                .trainer
                .step(plant, &exp.plant, &exp.loss, &batch, exp.data.horizon, lr)
                .map_err(|d| {
                    self.reporter.finish();
                    Error::Diverged {
                        epoch,
                        what: d.what,
                        kept: None,
                    }
                })?;
            epoch_terms.add(&summary.terms.scaled(chunk.len() as f64));
        }
        let train_terms = epoch_terms.scaled(1.0 / self.train_set.len() as f64);
        state.epoch = epoch;
        self.reporter
            .epoch(epoch, train_terms.total(), state.best_val);
        Ok(train_terms)
    }

    /// Whether `epoch` is validated, logged and checkpointed (a multiple of the log interval,
    /// or the last epoch).
    fn logs(&self, epoch: usize) -> bool {
        epoch.is_multiple_of(self.exp.training.log_interval) || epoch == self.exp.training.epochs
    }

    /// The validation loss, the best snapshot if it improved, a curve row, a log line and
    /// the checkpoints.
    fn log_epoch(&mut self, state: &mut State, train_terms: &LossTerms) -> Result<()> {
        let (epoch, epochs) = (state.epoch, self.exp.training.epochs);
        let lr = self.exp.training.schedule().at(epoch);
        let va = self.set_loss(state, &self.val_set);
        if !va.is_finite() {
            self.reporter.finish();
            return Err(Error::Diverged {
                epoch,
                what: format!("the validation loss is {}", va.total()),
                kept: None,
            });
        }
        let val = va.total();
        // Only the epochs of the log interval compete for best.json: the last epoch of a run
        // that stops between them is validated but cannot be best, so that a shorter run
        // resumed to more epochs equals the uninterrupted run.
        let best = val < state.best_val && epoch.is_multiple_of(self.exp.training.log_interval);
        if best {
            state.best_val = val;
            state.best_epoch = epoch;
            state.best_controller = state.trainer.controller.clone();
        }
        state.wall = self.wall();
        append_curve(
            &self.curve(),
            &self.curve_header,
            &curve_row(&self.terms, epoch, train_terms, &va, best, lr, state.wall),
        )?;
        self.reporter.line(&format!(
            "epoch {epoch}/{epochs}  train {:.6e}  val {val:.6e}{}  lr {lr:.2e}  {:.1} s",
            train_terms.total(),
            if best { " (best)" } else { "" },
            state.wall
        ))?;
        self.save(state, best)
    }

    /// checkpoint.json, and best.json when `best`.
    fn save(&mut self, state: &State, best: bool) -> Result<()> {
        if best && !self.stale_removed {
            for line in remove_stale_outputs(self.out.path())? {
                self.reporter.line(&line)?;
            }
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
        Ok(())
    }

    /// The mean loss terms of the controller on a scenario set (no gradient).
    fn set_loss(&self, state: &State, set: &[Scenario]) -> LossTerms {
        let compiled = state.trainer.controller.compile();
        let closed_loop = ClosedLoop {
            plant: self.plant,
            model: &self.exp.plant,
            controller: &compiled,
            loss: &self.exp.loss,
        };
        closed_loop.batch_loss(set, self.exp.data.horizon).terms
    }
}
