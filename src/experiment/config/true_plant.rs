//! `[true_plant]` and `--mismatch`: the plant the controller actually runs on, when it
//! differs from the nominal model in `[plant]` (model mismatch, Theorem 2 of the paper). The
//! base controller is the nominal one; only the plant's constants change
//! ([`BuiltinPlant::parameter_names`]):
//! - robots: `mass`, `k`, `b`, `b2`; pendulums: `mass`, `length`, `b`, `g` — each as a value
//!   or as a relative change (`mass_change = 0.1` is +10 %), not both;
//! - linear: `A` and `B` as the true matrices, or `A_change` and `B_change` as matrices of
//!   relative changes of each entry (0: unchanged), not both.
//!
//! `train = true` trains against the true plant too (default: train on the nominal model,
//! evaluate on the true plant). A true plant on which the base controller no longer tracks
//! (an unstable base loop) is refused.

use super::diagnostics::{Checker, S};
use super::plant::matrix_of;
use crate::core::linalg::Matrix;
use crate::core::plant::BuiltinPlant;
use serde::{Deserialize, Serialize};
use std::ops::Range;

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawTruePlant {
    pub mass: S<f64>,
    pub mass_change: S<f64>,
    pub k: S<f64>,
    pub k_change: S<f64>,
    pub b: S<f64>,
    pub b_change: S<f64>,
    pub b2: S<f64>,
    pub b2_change: S<f64>,
    pub length: S<f64>,
    pub length_change: S<f64>,
    pub g: S<f64>,
    pub g_change: S<f64>,
    #[serde(rename = "A")]
    pub a_matrix: S<Vec<Vec<f64>>>,
    #[serde(rename = "A_change")]
    pub a_change: S<Vec<Vec<f64>>>,
    #[serde(rename = "B")]
    pub b_matrix: S<Vec<Vec<f64>>>,
    #[serde(rename = "B_change")]
    pub b_change_matrix: S<Vec<Vec<f64>>>,
    /// Train against the true plant too.
    pub train: S<bool>,
    /// An equations plant's named parameters: `name = value` or `name_change = c`.
    pub params: Option<
        toml::Spanned<
            std::collections::BTreeMap<String, toml::Spanned<super::plant::equations::Change>>,
        >,
    >,
}

/// The scalar constants: (name, kinds that have it).
const SCALARS: [(&str, &[&str]); 6] = [
    ("mass", &["robots", "pendulum"]),
    ("k", &["robots"]),
    ("b", &["robots", "pendulum"]),
    ("b2", &["robots"]),
    ("length", &["pendulum"]),
    ("g", &["pendulum"]),
];

impl RawTruePlant {
    /// (value, relative change) of each scalar constant, in [`SCALARS`] order.
    fn scalars(&self) -> [(&S<f64>, &S<f64>); 6] {
        [
            (&self.mass, &self.mass_change),
            (&self.k, &self.k_change),
            (&self.b, &self.b_change),
            (&self.b2, &self.b2_change),
            (&self.length, &self.length_change),
            (&self.g, &self.g_change),
        ]
    }

    /// The first key written (where a refusal of the whole true plant points).
    fn first_span(&self) -> Option<Range<usize>> {
        let mut spans: Vec<Range<usize>> = self
            .scalars()
            .iter()
            .flat_map(|(v, c)| [v.as_ref(), c.as_ref()])
            .flatten()
            .map(|s| s.span())
            .chain(
                [
                    &self.a_matrix,
                    &self.a_change,
                    &self.b_matrix,
                    &self.b_change_matrix,
                ]
                .into_iter()
                .flatten()
                .map(|s| s.span()),
            )
            .collect();
        spans.extend(self.params.iter().map(|s| s.span()));
        spans.sort_by_key(|s| s.start);
        spans.into_iter().next()
    }

    /// (the true plant, whether to train on it); the nominal plant when it is refused (the
    /// problem is in `checker`).
    pub(super) fn validate(
        &self,
        checker: &mut Checker,
        nominal: &BuiltinPlant,
    ) -> (BuiltinPlant, bool) {
        let mut values = self.scalar_values(checker, nominal);
        values.extend(self.matrix_values(checker, nominal));
        if let Some(table) = &self.params {
            values.extend(super::plant::equations::true_params(
                checker, table, nominal,
            ));
        }
        let train = self.train.as_ref().is_some_and(|t| *t.get_ref());
        let named: Vec<(&str, f64)> = values.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        match nominal.with_parameters(&named) {
            Ok(plant) => (plant, train),
            Err(e) => {
                checker.push(
                    self.first_span(),
                    "true_plant",
                    e,
                    Some("the base controller must still track on the true plant: choose a smaller change"),
                );
                (nominal.clone(), train)
            }
        }
    }

    /// The true values of the scalar constants given (as values or relative changes), each
    /// in its parameter's domain; a constant of another kind of plant is an error.
    fn scalar_values(&self, checker: &mut Checker, nominal: &BuiltinPlant) -> Vec<(String, f64)> {
        let kind = nominal.kind();
        let mut values = Vec::new();
        for ((key, kinds), (value, change)) in SCALARS.iter().zip(self.scalars()) {
            if !kinds.contains(&kind) {
                for (k, v) in [(key.to_string(), value), (format!("{key}_change"), change)] {
                    if let Some(s) = v {
                        checker.foreign_key(s.span(), &format!("true_plant.{k}"), kinds, kind);
                    }
                }
                continue;
            }
            let Some(nom) = nominal.parameter(key) else {
                continue;
            };
            let out = match (value, change) {
                (Some(v), Some(c)) => {
                    checker.push(
                        Some(c.span()),
                        &format!("true_plant.{key}_change"),
                        format!("given together with true_plant.{key}"),
                        Some("give either the value or the relative change"),
                    );
                    *v.get_ref()
                }
                (Some(v), None) => *v.get_ref(),
                (None, Some(c)) => nom * (1.0 + c.get_ref()),
                (None, None) => continue,
            };
            let domain = nominal.parameter_domain(key);
            if !domain.admits(out) {
                let sp = value.as_ref().or(change.as_ref()).map(|s| s.span());
                checker.push(
                    sp,
                    &format!("true_plant.{key}"),
                    format!("is {out}, expected {}", domain.describe()),
                    Some(&format!(
                        "give a value, or a relative change such as {key}_change = 0.1 (+10 %)"
                    )),
                );
                continue;
            }
            values.push((key.to_string(), out));
        }
        values
    }

    /// The true entries `A[i][j]`, `B[i][j]` of a linear plant (given as matrices or as
    /// relative changes); A or B for another kind of plant is an error.
    fn matrix_values(&self, checker: &mut Checker, nominal: &BuiltinPlant) -> Vec<(String, f64)> {
        let kind = nominal.kind();
        let mut values = Vec::new();
        let matrices = [
            ("A", &self.a_matrix, &self.a_change),
            ("B", &self.b_matrix, &self.b_change_matrix),
        ];
        for (name, value, change) in matrices {
            if kind != "linear" {
                for (k, v) in [
                    (name.to_string(), value),
                    (format!("{name}_change"), change),
                ] {
                    if let Some(s) = v {
                        checker.foreign_key(
                            s.span(),
                            &format!("true_plant.{k}"),
                            &["linear"],
                            kind,
                        );
                    }
                }
                continue;
            }
            let BuiltinPlant::Linear(lin) = nominal else {
                continue;
            };
            let nom = if name == "A" { lin.a() } else { lin.b() };
            values.extend(true_entries(checker, name, value, change, nom));
        }
        values
    }

    /// Where `train = true` is written (for the check against a plant family).
    pub(super) fn train_span(&self) -> Option<std::ops::Range<usize>> {
        self.train
            .as_ref()
            .filter(|t| *t.get_ref())
            .map(|t| t.span())
    }
}

/// The true entries `{name}[i][j]` of one matrix, from the true matrix `value` or the
/// relative changes `change` of the nominal `nom` (not both).
fn true_entries(
    checker: &mut Checker,
    name: &str,
    value: &S<Vec<Vec<f64>>>,
    change: &S<Vec<Vec<f64>>>,
    nom: &Matrix,
) -> Vec<(String, f64)> {
    let shape = (Some(nom.rows()), Some(nom.cols()));
    let (given, relative) = match (value, change) {
        (Some(_), Some(c)) => {
            checker.push(
                Some(c.span()),
                &format!("true_plant.{name}_change"),
                format!("given together with true_plant.{name}"),
                Some("give either the true matrix or the relative changes of its entries"),
            );
            return Vec::new();
        }
        (Some(v), None) => (v, false),
        (None, Some(c)) => (c, true),
        (None, None) => return Vec::new(),
    };
    let key = if relative {
        format!("true_plant.{name}_change")
    } else {
        format!("true_plant.{name}")
    };
    let what = if relative {
        "relative changes of the entries (0.1 is +10 %), the nominal matrix's size"
    } else {
        "the true matrix, of the nominal one's size"
    };
    let Some(m) = matrix_of(
        checker,
        given.get_ref(),
        Some(given.span()),
        &key,
        shape,
        what,
    ) else {
        return Vec::new();
    };
    let mut values = Vec::new();
    for i in 0..m.rows() {
        for j in 0..m.cols() {
            let v = if relative {
                nom[(i, j)] * (1.0 + m[(i, j)])
            } else {
                m[(i, j)]
            };
            values.push((format!("{name}[{i}][{j}]"), v));
        }
    }
    values
}

/// Parses a mismatch given on the command line, e.g. `mass=+10%,b2=-30%`, `mass=1.3` or, for
/// a linear plant, `A[1][0]=+20%`: relative changes of the nominal plant's constants, or
/// values. `base` is the true plant the change starts from (a config's `[true_plant]`), else
/// the nominal plant.
pub fn parse_mismatch(
    nominal: &BuiltinPlant,
    base: Option<&BuiltinPlant>,
    spec: &str,
) -> Result<BuiltinPlant, String> {
    let mut values: Vec<(String, f64)> = Vec::new();
    if spec.split(',').all(|s| s.trim().is_empty()) {
        return Err(format!(
            "{spec:?} names no constant: expected KEY=VALUE[,KEY=VALUE…] with KEY one of {}",
            nominal.describe_names()
        ));
    }
    for item in spec.split(',').map(str::trim) {
        if item.is_empty() {
            return Err(format!("{spec:?} has an empty item between commas"));
        }
        let (key, val) = item
            .split_once('=')
            .ok_or_else(|| format!("{item:?}: expected KEY=VALUE, e.g. mass=+10%"))?;
        let (key, val) = (key.trim(), val.trim());
        let Some(nom) = nominal.parameter(key) else {
            let names = nominal.parameter_names();
            let guess = super::diagnostics::closest(key, &names)
                .map_or(String::new(), |b| format!("; did you mean {b:?}?"));
            return Err(format!(
                "{key:?}: unknown constant of the {} plant (expected {}){guess}",
                nominal.kind(),
                nominal.describe_names()
            ));
        };
        let x = if let Some(pct) = val.strip_suffix('%') {
            let p: f64 = pct
                .parse()
                .map_err(|_| format!("{item:?}: {pct:?} is not a number"))?;
            nom * (1.0 + p / 100.0)
        } else {
            val.parse()
                .map_err(|_| format!("{item:?}: {val:?} is not a number (or a change like +10%)"))?
        };
        let domain = nominal.parameter_domain(key);
        if !domain.admits(x) {
            return Err(format!(
                "{item:?}: gives {key} = {x}, expected {}",
                domain.describe()
            ));
        }
        if values.iter().any(|(n, _)| n == key) {
            return Err(format!("{key} is given twice"));
        }
        values.push((key.to_string(), x));
    }
    let named: Vec<(&str, f64)> = values.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    base.unwrap_or(nominal).with_parameters(&named)
}
