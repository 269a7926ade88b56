//! The training executor: the one loop that both `rpb train` and [`super::fit()`] run, in
//! argmin's order — start from a loaded checkpoint or initialise (at epoch 0 only) → check
//! termination → one epoch of Adam steps ([`Trainer::step`](super::step::Trainer::step)) →
//! validation at the log epochs → observers on their [`Schedule`] → checkpoint at the log
//! epochs.
//!
//! An epoch visits the training set in batches ([`Visit`] says in which order), one Adam step
//! per batch of the mean closed-loop loss at the epoch's learning rate — computed once per
//! epoch from the schedule and handed to every observer — on the epoch's and step's plant of
//! a plant family, if any. The log epochs are the multiples of the log interval and the last
//! one: there the validation loss is taken, the best snapshot kept when it improves (only at
//! the multiples, so that a shorter run resumed to more epochs equals the uninterrupted one),
//! and the checkpoints written.
//!
//! The executor touches no file: observers ([`Observe`]) and the checkpoint writer
//! ([`SaveCheckpoint`]) do, and [`fit()`](super::fit()) runs it with neither. A run ends
//! with a [`Termination`] reason.

use super::state::State;
use crate::core::loss::{LossConfig, LossTerms};
use crate::core::optim::LrSchedule;
use crate::core::plant::Plant;
use crate::core::rollout::{ClosedLoop, Scenario};
use crate::experiment::error::Result;
use std::time::Instant;

/// How an epoch orders the training set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Visit {
    /// In the set's order.
    InOrder,
    /// The set's order shuffled afresh every epoch (`rpb train` with `training.shuffle`).
    Shuffled,
    /// The previous epoch's order shuffled again ([`super::fit()`]).
    Reshuffled,
}

/// What a run trains on: the plants, the loss, the scenario sets and the schedule.
pub struct Problem<'a, P: Plant, M: Plant> {
    /// The plant the rollouts run on.
    pub plant: &'a P,
    /// The controller's internal model (the same object as `plant` for no mismatch).
    pub model: &'a M,
    pub loss: &'a LossConfig,
    pub train_set: &'a [Scenario],
    /// The validation set, evaluated at epoch 0 and at the log epochs (`None`: no
    /// validation, no best snapshot, no checkpoints).
    pub validation: Option<&'a [Scenario]>,
    pub horizon: usize,
    pub batch_size: usize,
    /// The epochs to train to.
    pub epochs: usize,
    /// Every how many epochs the run is validated and checkpointed (and at the last).
    pub log_interval: usize,
    pub schedule: LrSchedule,
    pub visit: Visit,
    /// A plant family's plant of (epoch, step), used instead of `plant` for that step.
    pub family: Option<&'a (dyn Fn(usize, usize) -> P + Sync)>,
}

impl<P: Plant, M: Plant> Problem<'_, P, M> {
    /// Whether `epoch` is validated, logged and checkpointed (a multiple of the log
    /// interval, or the last epoch).
    pub(crate) fn logs(&self, epoch: usize) -> bool {
        epoch.is_multiple_of(self.log_interval.max(1)) || epoch == self.epochs
    }

    /// The learning rate of `epoch` (1-based); epoch 0 reports the rate of epoch 1.
    fn lr(&self, epoch: usize) -> f64 {
        self.schedule.at(epoch.max(1))
    }

    /// The mean loss terms of the current controller on `set` (no gradient).
    fn set_loss(&self, state: &State, set: &[Scenario]) -> LossTerms {
        let compiled = state.trainer.controller.compile();
        let closed_loop = ClosedLoop {
            plant: self.plant,
            model: self.model,
            controller: &compiled,
            loss: self.loss,
        };
        closed_loop.batch_loss(set, self.horizon).terms
    }
}

/// What the observers see after an epoch (and after the initialisation, epoch 0).
#[derive(Clone, Copy, Debug)]
pub(crate) struct EpochReport<'a> {
    pub epoch: usize,
    pub epochs: usize,
    /// The learning rate the epoch trained with (epoch 0: that of epoch 1).
    pub lr: f64,
    /// The epoch's mean training loss terms.
    pub train: &'a LossTerms,
    /// The validation loss terms, at epoch 0 and the log epochs.
    pub validation: Option<&'a LossTerms>,
    /// Whether this epoch's validation loss is the new best.
    pub best: bool,
    /// The best validation loss so far.
    pub best_val: f64,
    /// Training wall time so far, in seconds (resumed runs: with that before the resume).
    pub wall: f64,
}

/// When an observer is called.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Schedule {
    /// After every epoch (and epoch 0).
    EveryEpoch,
    /// At epoch 0 and the log epochs (those with a validation loss).
    Validated,
}

/// Something that watches a run: a log, a progress bar, a loss curve.
pub(crate) trait Observe {
    fn schedule(&self) -> Schedule;
    fn observe(&mut self, report: &EpochReport<'_>) -> Result<()>;
    /// A line the run reports besides the epochs (what a checkpoint removed, …).
    fn message(&mut self, _line: &str) -> Result<()> {
        Ok(())
    }
}

/// Writes the checkpoints of a run at epoch 0 and the log epochs.
pub(crate) trait SaveCheckpoint {
    /// The last checkpoint of `state`, and the best snapshot when `best`; returns lines to
    /// report (passed to the observers' [`Observe::message`]).
    fn save(&mut self, state: &State, best: bool) -> Result<Vec<String>>;
}

/// Why a run stopped.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Termination {
    /// The configured number of epochs is trained.
    EpochsDone,
    /// A loss, gradient or update was not finite in `epoch` (0: the untrained controller);
    /// the state is left as it was before the failing step.
    Diverged { epoch: usize, what: String },
}

/// A loss above this many times the best validation loss so far is divergence, not
/// training: the run stops there (exit 1) and keeps its last checkpoint and best.json. (The
/// untrained controller's validation loss is the first best; a healthy run's losses stay
/// within a few times of it.)
pub const DIVERGENCE_FACTOR: f64 = 1e6;

/// How a run ended: why, and the mean training loss terms of each epoch this run trained.
#[derive(Clone, Debug)]
pub(crate) struct Outcome {
    pub termination: Termination,
    pub train_curve: Vec<LossTerms>,
}

/// Whether the state comes from a checkpoint or is to be initialised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// A fresh state at epoch 0: initialised (the epoch-0 validation, observers and
    /// checkpoint) before the first epoch.
    Fresh,
    /// A state loaded from a checkpoint: continued as it is.
    Resumed,
}

/// The loop: a problem, its observers and (optionally) a checkpoint writer.
pub(crate) struct Executor<'a, 'p, P: Plant, M: Plant> {
    pub problem: &'a Problem<'p, P, M>,
    pub observers: Vec<&'a mut dyn Observe>,
    pub checkpoints: Option<&'a mut dyn SaveCheckpoint>,
}

impl<P: Plant, M: Plant> Executor<'_, '_, P, M> {
    /// Runs `state` to the end: initialised if `start` is fresh, then epochs until a
    /// [`Termination`]. An error is an observer's or the checkpoint writer's (a file).
    pub fn run(&mut self, state: &mut State, start: Start) -> Result<Outcome> {
        let clock = Clock::start(state.wall);
        let mut train_curve = Vec::new();
        if start == Start::Fresh
            && let Some(termination) = self.initialise(state, &clock)?
        {
            return Ok(Outcome {
                termination,
                train_curve,
            });
        }
        let mut order: Vec<usize> = (0..self.problem.train_set.len()).collect();
        loop {
            if state.epoch >= self.problem.epochs {
                return Ok(Outcome {
                    termination: Termination::EpochsDone,
                    train_curve,
                });
            }
            let epoch = state.epoch + 1;
            let lr = self.problem.lr(epoch);
            let train = match self.epoch(state, &mut order, epoch, lr) {
                Ok(train) => train,
                Err(termination) => {
                    return Ok(Outcome {
                        termination,
                        train_curve,
                    });
                }
            };
            if train.total() > DIVERGENCE_FACTOR * state.best_val {
                return Ok(Outcome {
                    termination: Termination::Diverged {
                        epoch,
                        what: format!(
                            "the training loss grew to {:.3e}, more than {DIVERGENCE_FACTOR:e} × the best validation loss so far ({:.3e})",
                            train.total(),
                            state.best_val
                        ),
                    },
                    train_curve,
                });
            }
            state.epoch = epoch;
            train_curve.push(train);
            let validated = self.problem.logs(epoch) && self.problem.validation.is_some();
            let (validation, best) = if validated {
                match self.validate(state) {
                    Ok(v) => v,
                    Err(termination) => {
                        return Ok(Outcome {
                            termination,
                            train_curve,
                        });
                    }
                }
            } else {
                (None, false)
            };
            state.wall = clock.wall();
            self.notify(&EpochReport {
                epoch,
                epochs: self.problem.epochs,
                lr,
                train: &train,
                validation: validation.as_ref(),
                best,
                best_val: state.best_val,
                wall: state.wall,
            })?;
            if validated {
                self.save(state, best)?;
            }
        }
    }

    /// Epoch 0 of a fresh run with a validation set: the untrained controller's training and
    /// validation losses (the first best), the observers and the first checkpoint. Returns
    /// a termination if those losses are not finite.
    fn initialise(&mut self, state: &mut State, clock: &Clock) -> Result<Option<Termination>> {
        let Some(validation) = self.problem.validation else {
            return Ok(None);
        };
        let train = self.problem.set_loss(state, self.problem.train_set);
        let val = self.problem.set_loss(state, validation);
        if !(train.is_finite() && val.is_finite()) {
            return Ok(Some(Termination::Diverged {
                epoch: 0,
                what: "the untrained controller's loss is not finite".into(),
            }));
        }
        state.best_val = val.total();
        state.wall = clock.wall();
        self.notify(&EpochReport {
            epoch: 0,
            epochs: self.problem.epochs,
            lr: self.problem.lr(0),
            train: &train,
            validation: Some(&val),
            best: true,
            best_val: state.best_val,
            wall: state.wall,
        })?;
        self.save(state, true)?;
        Ok(None)
    }

    /// One epoch: the training set in the order of [`Visit`], one Adam step per batch.
    /// Returns the epoch's mean training loss terms.
    fn epoch(
        &self,
        state: &mut State,
        order: &mut [usize],
        epoch: usize,
        lr: f64,
    ) -> std::result::Result<LossTerms, Termination> {
        let p = self.problem;
        match p.visit {
            Visit::InOrder => order.iter_mut().enumerate().for_each(|(i, o)| *o = i),
            Visit::Shuffled => {
                order.iter_mut().enumerate().for_each(|(i, o)| *o = i);
                state.rng.shuffle(order);
            }
            Visit::Reshuffled => state.rng.shuffle(order),
        }
        let mut epoch_terms = LossTerms::default();
        let mut batch: Vec<Scenario> = Vec::with_capacity(p.batch_size);
        for (step, chunk) in order.chunks(p.batch_size.max(1)).enumerate() {
            batch.clear();
            batch.extend(chunk.iter().map(|&i| p.train_set[i].clone()));
            let drawn = p.family.map(|draw| draw(epoch, step));
            let plant = drawn.as_ref().unwrap_or(p.plant);
            let summary = state
                .trainer
                .step(plant, p.model, p.loss, &batch, p.horizon, lr)
                .map_err(|d| Termination::Diverged {
                    epoch,
                    what: d.what,
                })?;
            epoch_terms.add(&summary.terms.scaled(chunk.len() as f64));
        }
        Ok(epoch_terms.scaled(1.0 / p.train_set.len().max(1) as f64))
    }

    /// The validation loss of a log epoch, and whether it is the new best (then kept as the
    /// best snapshot).
    fn validate(
        &self,
        state: &mut State,
    ) -> std::result::Result<(Option<LossTerms>, bool), Termination> {
        let p = self.problem;
        let Some(validation) = p.validation else {
            return Ok((None, false));
        };
        let val = p.set_loss(state, validation);
        if !val.is_finite() {
            return Err(Termination::Diverged {
                epoch: state.epoch,
                what: format!("the validation loss is {}", val.total()),
            });
        }
        if val.total() > DIVERGENCE_FACTOR * state.best_val {
            return Err(Termination::Diverged {
                epoch: state.epoch,
                what: format!(
                    "the validation loss grew to {:.3e}, more than {DIVERGENCE_FACTOR:e} × the best so far ({:.3e})",
                    val.total(),
                    state.best_val
                ),
            });
        }
        // Only the epochs of the log interval compete for the best snapshot: the last epoch
        // of a run that stops between them is validated but cannot be best, so that a shorter
        // run resumed to more epochs equals the uninterrupted run.
        let best =
            val.total() < state.best_val && state.epoch.is_multiple_of(p.log_interval.max(1));
        if best {
            state.best_val = val.total();
            state.best_epoch = state.epoch;
            state.best_controller = state.trainer.controller.clone();
        }
        Ok((Some(val), best))
    }

    /// Calls the observers whose schedule includes this report.
    fn notify(&mut self, report: &EpochReport<'_>) -> Result<()> {
        for o in &mut self.observers {
            if o.schedule() == Schedule::EveryEpoch || report.validation.is_some() {
                o.observe(report)?;
            }
        }
        Ok(())
    }

    /// Writes the checkpoints (if there is a writer) and passes on what it reports.
    fn save(&mut self, state: &State, best: bool) -> Result<()> {
        let Some(writer) = self.checkpoints.as_deref_mut() else {
            return Ok(());
        };
        for line in writer.save(state, best)? {
            for o in &mut self.observers {
                o.message(&line)?;
            }
        }
        Ok(())
    }
}

/// Training wall time: that of the run before this process plus this process's.
struct Clock {
    before: f64,
    started: Instant,
}

impl Clock {
    fn start(before: f64) -> Self {
        Self {
            before,
            started: Instant::now(),
        }
    }

    fn wall(&self) -> f64 {
        self.before + self.started.elapsed().as_secs_f64()
    }
}
