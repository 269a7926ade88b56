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
//! | `plant_family.<constant>_change` | none | `[lo, hi]` relative changes (robots: mass, k, b, b2; pendulum: mass, length, b, g) |
//! | `plant_family.A_change`, `B_change` | none | linear: matrices of amplitudes a ≥ 0, entry (i, j) × (1 + U[−a, a]) |
//!
//! A family some of whose members the base controller does not stabilise (tried on the
//! corners of the ranges and on random members) is refused.

use super::diagnostics::{Checker, S, dflt};
use super::plant::matrix_of;
use crate::core::optim::{AdamConfig, LrSchedule};
use crate::core::plant::{BuiltinPlant, PlantFamily};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawTraining {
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
pub(crate) struct RawPlantFamily {
    pub mass_change: S<Vec<f64>>,
    pub k_change: S<Vec<f64>>,
    pub b_change: S<Vec<f64>>,
    pub b2_change: S<Vec<f64>>,
    pub length_change: S<Vec<f64>>,
    pub g_change: S<Vec<f64>>,
    #[serde(rename = "A_change")]
    pub a_change: S<Vec<Vec<f64>>>,
    #[serde(rename = "B_change")]
    pub b_change_matrix: S<Vec<Vec<f64>>>,
    /// An equations plant's named parameters: `name_change = [lo, hi]`.
    pub params: Option<toml::Spanned<std::collections::BTreeMap<String, toml::Spanned<Vec<f64>>>>>,
}

/// A scalar range of a plant family: (constant, kinds that have it, its key).
type ScalarRange<'a> = (&'static str, &'static [&'static str], &'a S<Vec<f64>>);

impl RawPlantFamily {
    /// The scalar ranges.
    fn scalars(&self) -> [ScalarRange<'_>; 6] {
        [
            ("mass", &["robots", "pendulum"], &self.mass_change),
            ("k", &["robots"], &self.k_change),
            ("b", &["robots", "pendulum"], &self.b_change),
            ("b2", &["robots"], &self.b2_change),
            ("length", &["pendulum"], &self.length_change),
            ("g", &["pendulum"], &self.g_change),
        ]
    }

    /// One range per constant of `plant`, in its order.
    fn validate(&self, checker: &mut Checker, plant: &BuiltinPlant) -> PlantFamily {
        let kind = plant.kind();
        let names = plant.parameter_names();
        let mut ranges = vec![[0.0, 0.0]; names.len()];
        for (name, kinds, v) in self.scalars() {
            if !kinds.contains(&kind) {
                if let Some(s) = v {
                    checker.foreign_key(
                        s.span(),
                        &format!("training.plant_family.{name}_change"),
                        kinds,
                        kind,
                    );
                }
                continue;
            }
            let positive = plant.parameter_domain(name) == crate::core::plant::Domain::Positive;
            if let Some(i) = names.iter().position(|n| n == name) {
                ranges[i] = change_range(checker, v, name, positive);
            }
        }
        for (name, v) in [("A", &self.a_change), ("B", &self.b_change_matrix)] {
            let Some(s) = v else { continue };
            let key = format!("training.plant_family.{name}_change");
            let BuiltinPlant::Linear(lin) = plant else {
                checker.foreign_key(s.span(), &key, &["linear"], kind);
                continue;
            };
            let nom = if name == "A" { lin.a() } else { lin.b() };
            let Some(m) = matrix_of(
                checker,
                s.get_ref(),
                Some(s.span()),
                &key,
                (Some(nom.rows()), Some(nom.cols())),
                "amplitudes a ≥ 0 of the relative change of each entry",
            ) else {
                continue;
            };
            if let Some(bad) = m.as_slice().iter().find(|a| **a < 0.0) {
                checker.push(
                    Some(s.span()),
                    &key,
                    format!(
                        "has the amplitude {bad}, expected amplitudes ≥ 0 (entry × (1 + U[−a, a]))"
                    ),
                    Some("e.g. 0.2 for ±20 %, 0 to keep an entry nominal"),
                );
                continue;
            }
            for i in 0..m.rows() {
                for j in 0..m.cols() {
                    let entry = format!("{name}[{i}][{j}]");
                    if let Some(k) = names.iter().position(|n| *n == entry) {
                        ranges[k] = [-m[(i, j)], m[(i, j)]];
                    }
                }
            }
        }
        if let Some(table) = &self.params {
            super::plant::equations::family_ranges(checker, table, plant, &mut ranges);
        }
        let family = PlantFamily { ranges };
        if let Err(e) = family.check(plant) {
            let sp = self
                .scalars()
                .iter()
                .filter_map(|(_, _, v)| v.as_ref().map(|s| s.span()))
                .chain(self.params.iter().map(|s| s.span()))
                .chain(
                    [&self.a_change, &self.b_change_matrix]
                        .into_iter()
                        .flatten()
                        .map(|s| s.span()),
                )
                .min_by_key(|s| s.start);
            checker.push(
                sp,
                "training.plant_family",
                e,
                Some("narrow the ranges: the base controller must track on every plant of the family"),
            );
        }
        family
    }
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
    pub(crate) fn schedule(&self) -> LrSchedule {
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

    /// `n_train` is the size of the training set (a batch cannot be larger); `plant` the
    /// nominal plant (what a plant family perturbs), if it could be built.
    pub(super) fn validate(
        &self,
        checker: &mut Checker,
        n_train: usize,
        plant: Option<&BuiltinPlant>,
    ) -> TrainingSpec {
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
            plant_family: match (t.plant_family.as_ref(), plant) {
                (Some(f), Some(p)) => Some(f.validate(checker, p)),
                (Some(_), None) => Some(PlantFamily { ranges: Vec::new() }),
                (None, _) => None,
            },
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
