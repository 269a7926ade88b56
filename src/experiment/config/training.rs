//! `[training]` and `[training.plant_family]`: epochs, batches, Adam and its learning-rate
//! schedule, and optionally a family of perturbed plants to train against.
//!
//! | key | default | |
//! |---|---|---|
//! | `epochs`, `batch_size` | 300, 5 | |
//! | `learning_rate`, `lr_final` | 2·10⁻³, none | `lr_final`: linear decay to it at the last epoch |
//! | `log_interval` | 10 | epochs between validations, curve rows and checkpoints |
//! | `shuffle` | true | reshuffle the training set every epoch |
//! | `adam_beta1`, `adam_beta2`, `adam_eps` | 0.9, 0.999, 10⁻⁸ | PyTorch's |
//! | `plant_family.<constant>_change` | none | `[lo, hi]` relative changes (mass, k, b, b2) |

use super::diagnostics::{Checker, S, dflt};
use crate::core::optim::{AdamConfig, LrSchedule};
use crate::core::plant::PlantFamily;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTraining {
    pub epochs: S<usize>,
    pub batch_size: S<usize>,
    pub learning_rate: S<f64>,
    pub lr_final: S<f64>,
    pub log_interval: S<usize>,
    pub shuffle: S<bool>,
    pub adam_beta1: S<f64>,
    pub adam_beta2: S<f64>,
    pub adam_eps: S<f64>,
    /// Train against a family of perturbed plants (one drawn per Adam step).
    pub plant_family: Option<RawPlantFamily>,
}

/// Ranges `[lo, hi]` of relative changes of the plant's constants (`mass_change = [-0.3, 0.3]`
/// is mass · (1 + U[−0.3, 0.3])); the constants not given keep their nominal value.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlantFamily {
    pub mass_change: S<Vec<f64>>,
    pub k_change: S<Vec<f64>>,
    pub b_change: S<Vec<f64>>,
    pub b2_change: S<Vec<f64>>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrainingSpec {
    pub epochs: usize,
    pub batch_size: usize,
    pub adam: AdamConfig,
    /// Linear decay of the learning rate to this value at the last epoch (none: constant).
    pub lr_final: Option<f64>,
    pub log_interval: usize,
    pub shuffle: bool,
    /// If set, every Adam step's rollouts run on a plant drawn from this family (the
    /// controller's internal model stays the nominal plant).
    pub plant_family: Option<PlantFamily>,
}

impl TrainingSpec {
    /// The learning rate over the run.
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            initial: self.adam.lr,
            final_lr: self.lr_final,
            epochs: self.epochs,
        }
    }
}

impl RawTraining {
    pub(super) fn resolve(&mut self) {
        let t = self;
        let adam = AdamConfig::default();
        dflt(&mut t.epochs, 300);
        dflt(&mut t.batch_size, 5);
        dflt(&mut t.learning_rate, 2e-3);
        dflt(&mut t.log_interval, 10);
        dflt(&mut t.shuffle, true);
        dflt(&mut t.adam_beta1, adam.beta1);
        dflt(&mut t.adam_beta2, adam.beta2);
        dflt(&mut t.adam_eps, adam.eps);
    }

    /// `n_train` is the size of the training set (a batch cannot be larger).
    pub(super) fn validate(&self, checker: &mut Checker, n_train: usize) -> TrainingSpec {
        let t = self;
        let batch_s = checker.get(&t.batch_size, "training.batch_size").cloned();
        let batch_size = checker.count(&t.batch_size, "training.batch_size", 1);
        if let Some(s) = &batch_s
            && batch_size > n_train
        {
            checker.push(
                Some(s.span()),
                "training.batch_size",
                format!("is {batch_size}, larger than the training set ({n_train} scenarios)"),
                Some("lower training.batch_size or raise data.train"),
            );
        }
        let lr = checker.float(
            &t.learning_rate,
            "training.learning_rate",
            |x| x > 0.0,
            "a positive learning rate",
        );
        let lr_final = t.lr_final.as_ref().map(|s| {
            let x = *s.get_ref();
            if !(x.is_finite() && x >= 0.0) {
                checker.push(
                    Some(s.span()),
                    "training.lr_final",
                    format!("is {x}, expected a learning rate ≥ 0"),
                    Some("e.g. lr_final = 1e-4, or remove it for a constant learning rate"),
                );
            }
            x
        });
        TrainingSpec {
            epochs: checker.count(&t.epochs, "training.epochs", 0),
            batch_size,
            adam: AdamConfig {
                lr,
                beta1: checker.float(
                    &t.adam_beta1,
                    "training.adam_beta1",
                    |x| (0.0..1.0).contains(&x),
                    "a number in [0, 1)",
                ),
                beta2: checker.float(
                    &t.adam_beta2,
                    "training.adam_beta2",
                    |x| (0.0..1.0).contains(&x),
                    "a number in [0, 1)",
                ),
                eps: checker.float(
                    &t.adam_eps,
                    "training.adam_eps",
                    |x| x > 0.0,
                    "a positive number",
                ),
            },
            lr_final,
            log_interval: checker.count(&t.log_interval, "training.log_interval", 1),
            shuffle: checker
                .get(&t.shuffle, "training.shuffle")
                .is_none_or(|s| *s.get_ref()),
            plant_family: t.plant_family.as_ref().map(|f| PlantFamily {
                ranges: vec![
                    change_range(checker, &f.mass_change, "mass", true),
                    change_range(checker, &f.k_change, "k", false),
                    change_range(checker, &f.b_change, "b", false),
                    change_range(checker, &f.b2_change, "b2", false),
                ],
            }),
        }
    }
}

/// A range `[lo, hi]` of relative changes of one constant in `[training.plant_family]`
/// (`[0, 0]` when not given).
fn change_range(checker: &mut Checker, v: &S<Vec<f64>>, key: &str, positive: bool) -> [f64; 2] {
    let Some(s) = v.as_ref() else {
        return [0.0, 0.0];
    };
    let r = s.get_ref();
    let ok = r.len() == 2
        && r.iter().all(|x| x.is_finite())
        && r[0] <= r[1]
        && if positive { r[0] > -1.0 } else { r[0] >= -1.0 };
    if !ok {
        checker.push(
            Some(s.span()),
            &format!("training.plant_family.{key}_change"),
            format!(
                "is {r:?}, expected [lo, hi] with {} lo ≤ hi (relative changes: -0.3 is −30 %)",
                if positive { "-1 <" } else { "-1 ≤" }
            ),
            Some("e.g. [-0.3, 0.3] for ±30 %"),
        );
        return [0.0, 0.0];
    }
    [r[0], r[1]]
}
