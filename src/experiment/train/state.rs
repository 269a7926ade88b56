//! What the training loop carries from epoch to epoch, and its two ends: a fresh start from
//! the experiment's seed, or a resume from a run folder's checkpoint; and back to the
//! checkpoints (`checkpoint.json`: the last epoch, `best.json`: the best validation loss).

use super::step::Trainer;
use crate::core::controller::Controller;
use crate::core::rng::Rng;
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::checkpoint::check_fits;
use crate::experiment::io::layout::run;
use crate::experiment::io::{CHECKPOINT_FORMAT, CHECKPOINT_VERSION, Checkpoint};
use std::path::Path;

/// The state of a run (everything a checkpoint stores).
pub(crate) struct State {
    /// Completed epochs.
    pub epoch: usize,
    /// The controller and its Adam state.
    pub trainer: Trainer,
    /// The shuffling stream, positioned after `epoch`.
    pub rng: Rng,
    pub best_val: f64,
    pub best_epoch: usize,
    pub best_controller: Controller,
    /// Training wall time up to `epoch`, in seconds.
    pub wall: f64,
}

impl State {
    /// Epoch 0: a controller drawn from the stream "init" of the experiment's seed.
    pub fn fresh(exp: &Experiment) -> State {
        let mut init = Rng::derived(exp.seed, "init");
        let controller = Controller::random(
            &exp.controller,
            exp.state_dim(),
            exp.reference_dim(),
            &mut init,
        );
        Self::starting_from(exp, controller)
    }

    /// Epoch 0 with a given controller (an imported one), fresh Adam moments and the
    /// experiment's shuffling stream.
    pub fn starting_from(exp: &Experiment, controller: Controller) -> State {
        State {
            epoch: 0,
            best_controller: controller.clone(),
            trainer: Trainer::fresh(controller, exp.training.adam),
            rng: Rng::derived(exp.seed, "shuffle"),
            best_val: f64::INFINITY,
            best_epoch: 0,
            wall: 0.0,
        }
    }

    /// The state saved in `dir`'s checkpoint.json (with best.json's controller), after
    /// checking that `exp` is the config the run was trained with (only the number of epochs
    /// may differ).
    pub fn resume(exp: &Experiment, dir: &Path) -> Result<State> {
        let ck_path = dir.join(run::CHECKPOINT);
        let ck = Checkpoint::load(&ck_path)?;
        let stored = ck.experiment(&ck_path)?;
        if !stored.same_except_epochs(exp) {
            return Err(Error::input(
                format!(
                    "the config differs from the one {} was trained with",
                    dir.display()
                ),
                format!(
                    "resume with the same config (only training.epochs may change); the run's config is {}",
                    dir.join(run::CONFIG).display()
                ),
            ));
        }
        check_fits(&ck.controller, exp, &ck_path)?;
        if ck.epoch > exp.training.epochs {
            return Err(Error::input(
                format!(
                    "cannot resume {} to {} epochs: it is already trained to epoch {}",
                    dir.display(),
                    exp.training.epochs,
                    ck.epoch
                ),
                "pass --epochs at least as large as the run's, or start a new run",
            ));
        }
        let best = Checkpoint::load(&dir.join(run::BEST))?;
        Ok(State {
            epoch: ck.epoch,
            trainer: Trainer::new(ck.controller, ck.adam),
            rng: ck.rng,
            best_val: ck.best_val_loss.unwrap_or(f64::INFINITY),
            best_epoch: ck.best_epoch.unwrap_or(0),
            best_controller: best.controller,
            wall: ck.wall_seconds,
        })
    }

    /// The checkpoint of this state (`snapshot`: of the best epoch, for best.json).
    pub fn checkpoint(&self, exp: &Experiment, snapshot: bool) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            version: CHECKPOINT_VERSION,
            rpb_version: env!("CARGO_PKG_VERSION").into(),
            experiment: exp.name.clone(),
            config: exp.resolved_toml.clone(),
            epoch: if snapshot {
                self.best_epoch
            } else {
                self.epoch
            },
            controller: if snapshot {
                self.best_controller.clone()
            } else {
                self.trainer.controller.clone()
            },
            adam: self.trainer.adam.clone(),
            rng: self.rng.clone(),
            best_val_loss: Some(self.best_val),
            best_epoch: Some(self.best_epoch),
            wall_seconds: self.wall,
        }
    }
}
