//! Model mismatch for the built-in plants: their physical constants by name, changes of
//! them, and families of perturbed plants to train against.
//!
//! A plant kind lists its constants ([`BuiltinPlant::parameter_names`]) with the range each
//! may take; a true plant that differs from the controller's model is the nominal plant
//! with some of them replaced ([`BuiltinPlant::with_parameters`]); a [`PlantFamily`] draws
//! one such plant per Adam step from ranges of relative changes.

use super::BuiltinPlant;
use crate::core::rng::Rng;

impl BuiltinPlant {
    /// The physical constants that a mismatch may change, in a fixed order.
    pub fn parameter_names(&self) -> &'static [&'static str] {
        match self {
            BuiltinPlant::Robots(_) => &super::robots::PARAMETERS,
        }
    }

    /// The value of a constant, if the plant has one of that name.
    pub fn parameter(&self, name: &str) -> Option<f64> {
        match self {
            BuiltinPlant::Robots(r) => r.physics().get(name),
        }
    }

    /// The smallest admissible value of a constant and whether it is excluded (a mass must
    /// be > 0, a damping ≥ 0).
    pub fn parameter_floor(&self, name: &str) -> (f64, bool) {
        match self {
            BuiltinPlant::Robots(_) => super::robots::RobotPhysics::floor(name),
        }
    }

    /// The same plant (and base controller) with some constants replaced; an unknown name or
    /// an inadmissible value is an error that says which and why.
    pub fn with_parameters(&self, values: &[(&str, f64)]) -> Result<BuiltinPlant, String> {
        for &(name, v) in values {
            if self.parameter(name).is_none() {
                return Err(format!(
                    "{name:?}: unknown constant of the {} plant (expected {})",
                    self.kind(),
                    self.parameter_names().join(", ")
                ));
            }
            let (floor, strict) = self.parameter_floor(name);
            if !v.is_finite() || v < floor || (strict && v <= floor) {
                return Err(format!(
                    "{name} = {v}: expected a finite value {} {floor}",
                    if strict { ">" } else { "≥" }
                ));
            }
        }
        Ok(match self {
            BuiltinPlant::Robots(r) => {
                let mut phys = r.physics();
                for &(name, v) in values {
                    phys.set(name, v);
                }
                BuiltinPlant::Robots(r.with_physics(phys))
            }
        })
    }
}

/// A family of perturbed plants: each constant is nominal · (1 + c), c uniform in its range
/// `[lo, hi]` (one range per [`BuiltinPlant::parameter_names`], `[0, 0]` keeps it nominal).
#[derive(Clone, Debug, PartialEq)]
pub struct PlantFamily {
    pub ranges: Vec<[f64; 2]>,
}

impl PlantFamily {
    /// The plant of Adam step `step` (0-based, counted within the epoch) of epoch `epoch`: a
    /// pure function of the seed, epoch and step, so that a resumed run draws the same plants
    /// whatever the number of threads.
    pub fn draw(
        &self,
        nominal: &BuiltinPlant,
        seed: u64,
        epoch: usize,
        step: usize,
    ) -> BuiltinPlant {
        let mut rng = Rng::derived(seed, &format!("plant_family/{epoch}/{step}"));
        let values: Vec<(&str, f64)> = nominal
            .parameter_names()
            .iter()
            .zip(&self.ranges)
            .map(|(&name, r)| {
                let scale = 1.0 + r[0] + (r[1] - r[0]) * rng.uniform();
                (name, nominal.parameter(name).unwrap_or(0.0) * scale)
            })
            .collect();
        // Ranges are checked when the family is configured (lo > −1 for a strictly positive
        // constant), so the drawn values are admissible.
        nominal
            .with_parameters(&values)
            .expect("a plant family draws admissible constants")
    }
}
