//! `[true_plant]` and `--mismatch`: the plant the controller actually runs on, when it
//! differs from the nominal model in `[plant]` (model mismatch, Theorem 2 of the paper).
//! Each constant of the plant ([`BuiltinPlant::parameter_names`]; for the robots mass, k, b,
//! b2) is given as a value or as a relative change (`mass_change = 0.1` is +10 %), not both.
//! `train = true` trains against the true plant too (default: train on the nominal model,
//! evaluate on the true plant).

use super::diagnostics::{Checker, S};
use crate::core::plant::BuiltinPlant;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTruePlant {
    pub mass: S<f64>,
    pub mass_change: S<f64>,
    pub k: S<f64>,
    pub k_change: S<f64>,
    pub b: S<f64>,
    pub b_change: S<f64>,
    pub b2: S<f64>,
    pub b2_change: S<f64>,
    /// Train against the true plant too.
    pub train: S<bool>,
}

impl RawTruePlant {
    /// (value, relative change) of each constant, in the plant's order.
    fn keys(&self) -> [(&'static str, &S<f64>, &S<f64>); 4] {
        [
            ("mass", &self.mass, &self.mass_change),
            ("k", &self.k, &self.k_change),
            ("b", &self.b, &self.b_change),
            ("b2", &self.b2, &self.b2_change),
        ]
    }

    /// (the true plant, whether to train on it).
    pub(super) fn validate(
        &self,
        checker: &mut Checker,
        nominal: &BuiltinPlant,
    ) -> (BuiltinPlant, bool) {
        let mut values = Vec::new();
        for (key, value, change) in self.keys() {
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
                (None, None) => nom,
            };
            let (floor, strict) = nominal.parameter_floor(key);
            let min = if strict { f64::MIN_POSITIVE } else { floor };
            if !out.is_finite() || out < min {
                let sp = value.as_ref().or(change.as_ref()).map(|s| s.span());
                checker.push(
                    sp,
                    &format!("true_plant.{key}"),
                    format!("is {out}, expected a finite value ≥ {min}"),
                    Some("give a value, or a relative change such as mass_change = 0.1 (+10 %)"),
                );
            }
            values.push((key, out));
        }
        let plant = nominal
            .with_parameters(&values)
            .unwrap_or_else(|_| nominal.clone());
        let train = self.train.as_ref().is_some_and(|t| *t.get_ref());
        (plant, train)
    }

    /// Where `train = true` is written (for the check against a plant family).
    pub(super) fn train_span(&self) -> Option<std::ops::Range<usize>> {
        self.train
            .as_ref()
            .filter(|t| *t.get_ref())
            .map(|t| t.span())
    }
}

/// Parses a mismatch given on the command line, e.g. `mass=+10%,b2=-30%` or `mass=1.3`:
/// relative changes of the nominal plant's constants, or values. `base` is the true plant
/// the change starts from (a config's `[true_plant]`), else the nominal plant.
pub fn parse_mismatch(
    nominal: &BuiltinPlant,
    base: Option<&BuiltinPlant>,
    spec: &str,
) -> Result<BuiltinPlant, String> {
    let mut values: Vec<(&str, f64)> = Vec::new();
    let names = nominal.parameter_names();
    if spec.split(',').all(|s| s.trim().is_empty()) {
        return Err(format!(
            "{spec:?} names no constant: expected KEY=VALUE[,KEY=VALUE…] with KEY one of {}",
            names.join(", ")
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
        let Some(&name) = names.iter().find(|n| **n == key) else {
            return Err(format!(
                "{key:?}: unknown plant constant (expected {})",
                names.join(", ")
            ));
        };
        let nom = nominal.parameter(name).unwrap_or(0.0);
        let x = if let Some(pct) = val.strip_suffix('%') {
            let p: f64 = pct
                .parse()
                .map_err(|_| format!("{item:?}: {pct:?} is not a number"))?;
            nom * (1.0 + p / 100.0)
        } else {
            val.parse()
                .map_err(|_| format!("{item:?}: {val:?} is not a number (or a change like +10%)"))?
        };
        let (floor, strict) = nominal.parameter_floor(name);
        if !x.is_finite() || x < floor || (strict && x <= floor) {
            return Err(format!(
                "{item:?}: gives {key} = {x}, expected a positive value"
            ));
        }
        if values.iter().any(|(n, _)| *n == name) {
            return Err(format!("{key} is given twice"));
        }
        values.push((name, x));
    }
    base.unwrap_or(nominal).with_parameters(&values)
}
