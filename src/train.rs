//! The training executor: an explicit loop around one Adam step, with observers and
//! checkpoints that resume exactly.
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

use crate::config::Experiment;
use crate::controller::Controller;
use crate::error::{Error, Result};
use crate::io::{CHECKPOINT_FORMAT, CHECKPOINT_VERSION, Checkpoint, OutputDir};
use crate::loss::LossTerms;
use crate::optim::Adam;
use crate::plant::Robots;
use crate::rng::Rng;
use crate::rollout::{ClosedLoop, Scenario};
use crate::scenario::{SetKind, scenario_set};
use anyhow::Context;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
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
    pub final_val_loss: f64,
    pub wall_seconds: f64,
}

pub const LOSS_CURVE_HEADER: [&str; 16] = [
    "epoch",
    "train_loss",
    "val_loss",
    "train_tracking",
    "train_speed",
    "train_control",
    "train_collision",
    "train_obstacle",
    "val_tracking",
    "val_speed",
    "val_control",
    "val_collision",
    "val_obstacle",
    "best",
    "lr",
    "wall_seconds",
];

/// Prints to stderr (unless quiet), appends to `train.log`, and drives the progress bar.
struct Reporter {
    log: std::fs::File,
    bar: Option<indicatif::ProgressBar>,
    quiet: bool,
}

impl Reporter {
    fn new(log_path: &Path, epochs: usize, start: usize, quiet: bool) -> anyhow::Result<Self> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log_path)
            .with_context(|| format!("cannot open {}", log_path.display()))?;
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(epochs as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} epochs  {msg}  [{elapsed_precise} < {eta}]",
                )
                .expect("valid template"),
            );
            b.set_position(start as u64);
            b
        });
        Ok(Self { log, bar, quiet })
    }

    fn line(&mut self, msg: &str) -> anyhow::Result<()> {
        writeln!(self.log, "{msg}").context("cannot write train.log")?;
        match &self.bar {
            Some(b) => b.println(msg),
            None if !self.quiet => eprintln!("{msg}"),
            None => {}
        }
        Ok(())
    }

    fn epoch(&self, epoch: usize, loss: f64, best: f64) {
        if let Some(b) = &self.bar {
            b.set_position(epoch as u64);
            b.set_message(format!("loss {loss:.4e}  best val {best:.4e}"));
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Appends one row to `loss_curve.csv` (creating it with its header), flushed immediately
/// so that a killed run keeps its curve.
fn append_curve(path: &Path, row: &[String]) -> anyhow::Result<()> {
    let new = !path.exists();
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let mut w = csv::Writer::from_writer(file);
    if new {
        w.write_record(LOSS_CURVE_HEADER)?;
    }
    w.write_record(row)?;
    w.flush()?;
    Ok(())
}

/// Drops rows of `loss_curve.csv` beyond `epoch` (after a crash between a row and the
/// checkpoint of that epoch).
fn truncate_curve(path: &Path, epoch: usize) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = Vec::new();
    for rec in r.records() {
        let rec = rec.with_context(|| format!("{} is damaged", path.display()))?;
        let e: usize = rec
            .get(0)
            .and_then(|v| v.parse().ok())
            .unwrap_or(usize::MAX);
        if e <= epoch {
            rows.push(rec.iter().map(str::to_string).collect::<Vec<_>>());
        }
    }
    crate::io::write_csv(path, &LOSS_CURVE_HEADER, &rows)
}

fn curve_row(
    epoch: usize,
    train: &LossTerms,
    val: &LossTerms,
    best: bool,
    lr: f64,
    wall: f64,
) -> Vec<String> {
    let mut row = vec![
        epoch.to_string(),
        crate::io::num(train.total()),
        crate::io::num(val.total()),
    ];
    row.extend(train.named().iter().map(|(_, v)| crate::io::num(*v)));
    row.extend(val.named().iter().map(|(_, v)| crate::io::num(*v)));
    row.push(u8::from(best).to_string());
    row.push(crate::io::num(lr));
    row.push(format!("{wall:.3}"));
    row
}

/// The state the loop carries (what a checkpoint stores).
struct State {
    epoch: usize,
    controller: Controller,
    adam: Adam,
    rng: Rng,
    best_val: f64,
    best_epoch: usize,
    best_controller: Controller,
    wall: f64,
}

impl State {
    fn checkpoint(&self, exp: &Experiment, snapshot: bool) -> Checkpoint {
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
                self.controller.clone()
            },
            adam: self.adam.clone(),
            rng: self.rng.clone(),
            best_val_loss: Some(self.best_val),
            best_epoch: Some(self.best_epoch),
            wall_seconds: self.wall,
        }
    }
}

/// Rebuilds the experiment stored in a checkpoint.
pub fn experiment_of(ck: &Checkpoint, path: &Path) -> Result<Experiment> {
    Experiment::from_str(
        &ck.config,
        &format!("{} (embedded config)", path.display()),
        &ck.experiment,
    )
    .map_err(|e| {
        Error::checkpoint(
            path,
            format!("its embedded config is invalid: {e}"),
            "the file is damaged; retrain",
        )
    })
}

/// Checks that a controller fits an experiment (dimensions and architecture).
pub fn check_fits(controller: &Controller, exp: &Experiment, path: &Path) -> Result<()> {
    controller
        .check(exp.state_dim(), exp.reference_dim())
        .map_err(|e| {
            Error::checkpoint(
                path,
                format!("does not fit the config: {e}"),
                "evaluate it with the config it was trained with (omit --config)",
            )
        })
}

fn mean_loss(cl: &ClosedLoop<'_, Robots, Robots>, set: &[Scenario], horizon: usize) -> LossTerms {
    cl.batch_loss(set, horizon).terms
}

/// Trains `exp` into `opts.out`.
pub fn train(exp: &Experiment, opts: &TrainOptions) -> Result<TrainReport> {
    let ck_path = opts.out.join("checkpoint.json");
    let out = if opts.resume {
        if !ck_path.exists() {
            return Err(Error::input(
                format!("cannot resume: {} does not exist", ck_path.display()),
                "start the run without --resume",
            ));
        }
        OutputDir::existing(&opts.out)
    } else {
        OutputDir::create(&opts.out, opts.force, "a run")?
    };
    // The controller's internal model is always the nominal plant; rollouts run on the true
    // plant only if the config asks to train against it.
    let robots = exp.robots();
    let true_robots = exp.true_robots();
    let plant = if exp.train_on_true_plant {
        &true_robots
    } else {
        &robots
    };
    // Same object when there is no mismatch, so the rollout evaluates the step once.
    let model = &robots;
    let set =
        |kind| scenario_set(exp, kind).map_err(|e| Error::input(e, "check the [data] section"));
    let train_set = set(SetKind::Train)?;
    let val_set = set(SetKind::Validation)?;
    let horizon = exp.data.horizon;
    let curve = out.file("loss_curve.csv");

    let mut state = if opts.resume {
        let ck = Checkpoint::load(&ck_path)?;
        let stored = experiment_of(&ck, &ck_path)?;
        if !stored.same_except_epochs(exp) {
            return Err(Error::input(
                format!(
                    "the config differs from the one {} was trained with",
                    opts.out.display()
                ),
                format!(
                    "resume with the same config (only training.epochs may change); the run's config is {}",
                    opts.out.join("config.toml").display()
                ),
            ));
        }
        check_fits(&ck.controller, exp, &ck_path)?;
        let best = Checkpoint::load(&out.file("best.json"))?;
        truncate_curve(&curve, ck.epoch)?;
        State {
            epoch: ck.epoch,
            controller: ck.controller,
            adam: ck.adam,
            rng: ck.rng,
            best_val: ck.best_val_loss.unwrap_or(f64::INFINITY),
            best_epoch: ck.best_epoch.unwrap_or(0),
            best_controller: best.controller,
            wall: ck.wall_seconds,
        }
    } else {
        let mut init = Rng::derived(exp.seed, "init");
        let controller = Controller::random(
            &exp.controller,
            exp.state_dim(),
            exp.reference_dim(),
            &mut init,
        );
        let n = controller.num_params();
        State {
            epoch: 0,
            best_controller: controller.clone(),
            controller,
            adam: Adam::new(exp.training.adam, n),
            rng: Rng::derived(exp.seed, "shuffle"),
            best_val: f64::INFINITY,
            best_epoch: 0,
            wall: 0.0,
        }
    };
    crate::io::write_atomic(&out.file("config.toml"), exp.resolved_toml.as_bytes())?;
    let mut rep = Reporter::new(
        &out.file("train.log"),
        exp.training.epochs,
        state.epoch,
        opts.quiet,
    )?;
    let started = Instant::now();
    let wall0 = state.wall;
    let wall = |_: ()| wall0 + started.elapsed().as_secs_f64();

    if !opts.resume {
        rep.line(&format!(
            "rpb {}: training {} ({} controller, {} parameters) on {} scenarios, {} validation, horizon {}, {} epochs, batch {}",
            env!("CARGO_PKG_VERSION"),
            exp.name,
            exp.controller.variant,
            state.controller.num_params(),
            train_set.len(),
            val_set.len(),
            horizon,
            exp.training.epochs,
            exp.training.batch_size
        ))?;
        if let Some(f) = &exp.training.plant_family {
            rep.line(&format!(
                "each Adam step on a plant drawn from the family mass ×(1 + U{:?}), k ×(1 + U{:?}), b ×(1 + U{:?}), b2 ×(1 + U{:?}); validation on the {} plant",
                f.mass,
                f.k,
                f.b,
                f.b2,
                if exp.train_on_true_plant { "true" } else { "nominal" }
            ))?;
        }
        let compiled = state.controller.compile();
        let cl = ClosedLoop {
            plant,
            model,
            controller: &compiled,
            loss: &exp.loss,
        };
        let tr = mean_loss(&cl, &train_set, horizon);
        let va = mean_loss(&cl, &val_set, horizon);
        if !(tr.is_finite() && va.is_finite()) {
            return Err(Error::Diverged {
                epoch: 0,
                what: "the untrained controller's loss is not finite".into(),
            });
        }
        state.best_val = va.total();
        append_curve(
            &curve,
            &curve_row(0, &tr, &va, true, exp.training.lr_at(1), wall(())),
        )?;
        rep.line(&format!(
            "epoch 0/{}  train {:.6e}  val {:.6e} (best)",
            exp.training.epochs,
            tr.total(),
            va.total()
        ))?;
        state.wall = wall(());
        state.checkpoint(exp, true).save(&out.file("best.json"))?;
        state
            .checkpoint(exp, false)
            .save(&out.file("checkpoint.json"))?;
    } else {
        rep.line(&format!(
            "resuming {} at epoch {} of {}",
            exp.name, state.epoch, exp.training.epochs
        ))?;
    }

    let mut params = state.controller.flat_params();
    let mut last_val = state.best_val;
    let mut order: Vec<usize> = (0..train_set.len()).collect();
    let mut batch: Vec<Scenario> = Vec::with_capacity(exp.training.batch_size);
    while state.epoch < exp.training.epochs {
        let epoch = state.epoch + 1;
        let lr = exp.training.lr_at(epoch);
        order.iter_mut().enumerate().for_each(|(i, o)| *o = i);
        if exp.training.shuffle {
            state.rng.shuffle(&mut order);
        }
        let mut epoch_terms = LossTerms::default();
        for (step, chunk) in order.chunks(exp.training.batch_size).enumerate() {
            batch.clear();
            batch.extend(chunk.iter().map(|&i| train_set[i].clone()));
            let compiled = state.controller.compile();
            // Training against a family of plants: this step's plant.
            let drawn = exp
                .training
                .plant_family
                .map(|f| robots.with_physics(f.draw(&exp.physics, exp.seed, epoch, step)));
            let cl = ClosedLoop {
                plant: drawn.as_ref().unwrap_or(plant),
                model,
                controller: &compiled,
                loss: &exp.loss,
            };
            let bg = cl.batch_gradient(&state.controller, &batch, horizon);
            if !bg.summary.terms.is_finite() {
                rep.finish();
                return Err(Error::Diverged {
                    epoch,
                    what: format!("the batch loss is {}", bg.summary.terms.total()),
                });
            }
            if let Some(i) = bg.grad.iter().position(|g| !g.is_finite()) {
                rep.finish();
                let blocks = state.controller.param_blocks();
                let mut k = i;
                let name = blocks
                    .iter()
                    .find_map(|(n, len)| {
                        if k < *len {
                            Some(n.clone())
                        } else {
                            k -= len;
                            None
                        }
                    })
                    .unwrap_or_default();
                return Err(Error::Diverged {
                    epoch,
                    what: format!("the gradient of {name} is {}", bg.grad[i]),
                });
            }
            state.adam.update(&mut params, &bg.grad, lr);
            state.controller.set_flat_params(&params);
            epoch_terms.add(&bg.summary.terms.scaled(chunk.len() as f64));
        }
        let train_terms = epoch_terms.scaled(1.0 / train_set.len() as f64);
        state.epoch = epoch;
        rep.epoch(epoch, train_terms.total(), state.best_val);
        if epoch % exp.training.log_interval == 0 || epoch == exp.training.epochs {
            let compiled = state.controller.compile();
            let cl = ClosedLoop {
                plant,
                model,
                controller: &compiled,
                loss: &exp.loss,
            };
            let va = mean_loss(&cl, &val_set, horizon);
            if !va.is_finite() {
                rep.finish();
                return Err(Error::Diverged {
                    epoch,
                    what: format!("the validation loss is {}", va.total()),
                });
            }
            last_val = va.total();
            let best = last_val < state.best_val;
            if best {
                state.best_val = last_val;
                state.best_epoch = epoch;
                state.best_controller = state.controller.clone();
            }
            state.wall = wall(());
            append_curve(
                &curve,
                &curve_row(epoch, &train_terms, &va, best, lr, state.wall),
            )?;
            rep.line(&format!(
                "epoch {epoch}/{}  train {:.6e}  val {:.6e}{}  lr {lr:.2e}  {:.1} s",
                exp.training.epochs,
                train_terms.total(),
                last_val,
                if best { " (best)" } else { "" },
                state.wall
            ))?;
            if best {
                state.checkpoint(exp, true).save(&out.file("best.json"))?;
            }
            state
                .checkpoint(exp, false)
                .save(&out.file("checkpoint.json"))?;
        }
    }
    rep.finish();
    rep.line(&format!(
        "done: {} epochs in {:.1} s; best validation loss {:.6e} at epoch {}",
        state.epoch, state.wall, state.best_val, state.best_epoch
    ))?;
    let path = out.commit()?;
    Ok(TrainReport {
        out: path,
        epochs: state.epoch,
        best_epoch: state.best_epoch,
        best_val_loss: state.best_val,
        final_val_loss: last_val,
        wall_seconds: state.wall,
    })
}
