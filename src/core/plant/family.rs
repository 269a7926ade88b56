//! Model mismatch for the built-in plants: their physical constants by name, changes of
//! them, and families of perturbed plants to train against.
//!
//! A plant kind lists its constants ([`BuiltinPlant::parameter_names`]: the robots' mass, k,
//! b, b2; the pendulums' mass, length, b, g; a linear plant's entries `A[i][j]` and
//! `B[i][j]`; an equations plant's named parameters) with the values each may take ([`Domain`]); a true plant that differs from the
//! controller's model is the nominal plant with some of them replaced
//! ([`BuiltinPlant::with_parameters`]), the base controller unchanged; a [`PlantFamily`]
//! draws one such plant per Adam step from ranges of relative changes.

use super::{BuiltinPlant, PlantError};
use crate::core::rng::Rng;

/// The values a named constant may take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    /// A mass, a length: > 0.
    Positive,
    /// A damping, a spring, gravity: ≥ 0.
    NonNegative,
    /// A matrix entry: any finite value.
    Any,
}

impl Domain {
    pub(crate) fn admits(self, v: f64) -> bool {
        v.is_finite()
            && match self {
                Domain::Positive => v > 0.0,
                Domain::NonNegative => v >= 0.0,
                Domain::Any => true,
            }
    }

    /// What [`Self::admits`], in words ("a finite value > 0").
    pub(crate) fn describe(self) -> &'static str {
        match self {
            Domain::Positive => "a finite value > 0",
            Domain::NonNegative => "a finite value ≥ 0",
            Domain::Any => "a finite value",
        }
    }
}

impl BuiltinPlant {
    /// The constants that a mismatch may change, in a fixed order.
    pub(crate) fn parameter_names(&self) -> Vec<String> {
        let fixed = |names: &[&str]| names.iter().map(|s| s.to_string()).collect();
        match self {
            BuiltinPlant::Robots(_) => fixed(&super::robots::PARAMETERS),
            BuiltinPlant::Pendulum(_) => fixed(&super::pendulum::PARAMETERS),
            BuiltinPlant::Linear(l) => l.parameter_names(),
            BuiltinPlant::Equations(e) => e.parameter_names(),
        }
    }

    /// The value of a constant, if the plant has one of that name.
    pub fn parameter(&self, name: &str) -> Option<f64> {
        match self {
            BuiltinPlant::Robots(r) => r.physics().get(name),
            BuiltinPlant::Pendulum(p) => p.physics().get(name),
            BuiltinPlant::Linear(l) => l.parameter(name),
            BuiltinPlant::Equations(e) => e.parameter(name),
        }
    }

    /// The values a constant may take.
    pub(crate) fn parameter_domain(&self, name: &str) -> Domain {
        match self {
            BuiltinPlant::Robots(_) if name == "mass" => Domain::Positive,
            BuiltinPlant::Robots(_) => Domain::NonNegative,
            BuiltinPlant::Pendulum(_) if super::PendulumPhysics::strictly_positive(name) => {
                Domain::Positive
            }
            BuiltinPlant::Pendulum(_) => Domain::NonNegative,
            BuiltinPlant::Linear(_) | BuiltinPlant::Equations(_) => Domain::Any,
        }
    }

    /// The same plant (and base controller) with some constants replaced, without any check:
    /// the names must be the plant's and the values admissible ([`Self::with_parameters`]
    /// checks both, and the base loop).
    pub fn perturbed(&self, values: &[(&str, f64)]) -> BuiltinPlant {
        match self {
            BuiltinPlant::Robots(r) => {
                let mut phys = r.physics();
                for &(name, v) in values {
                    phys.set(name, v);
                }
                BuiltinPlant::Robots(r.with_physics(phys))
            }
            BuiltinPlant::Pendulum(p) => {
                let mut phys = p.physics();
                for &(name, v) in values {
                    phys.set(name, v);
                }
                BuiltinPlant::Pendulum(p.with_physics_unchecked(phys))
            }
            BuiltinPlant::Linear(l) => BuiltinPlant::Linear(l.with_entries(values)),
            BuiltinPlant::Equations(e) => BuiltinPlant::Equations(e.with_params(values)),
        }
    }

    /// The same plant (and base controller) with some constants replaced; an unknown name,
    /// an inadmissible value or a base loop that no longer tracks is an error that says which
    /// and why.
    pub fn with_parameters(&self, values: &[(&str, f64)]) -> Result<BuiltinPlant, String> {
        for &(name, v) in values {
            if self.parameter(name).is_none() {
                return Err(format!(
                    "{name:?}: unknown constant of the {} plant (expected {})",
                    self.kind(),
                    self.describe_names()
                ));
            }
            let domain = self.parameter_domain(name);
            if !domain.admits(v) {
                return Err(format!("{name} = {v}: expected {}", domain.describe()));
            }
        }
        let plant = self.perturbed(values);
        plant.check_base_loop().map_err(|e: PlantError| {
            format!("with these constants the base controller no longer tracks: {e}")
        })?;
        Ok(plant)
    }

    /// The constants' names for a message (the first few of a long list).
    pub(crate) fn describe_names(&self) -> String {
        let names = self.parameter_names();
        if names.len() <= 8 {
            names.join(", ")
        } else {
            format!(
                "{}, … {}",
                names[..6].join(", "),
                names.last().expect("more than 8 names")
            )
        }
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
        let names = nominal.parameter_names();
        let values: Vec<(&str, f64)> = names
            .iter()
            .zip(&self.ranges)
            .map(|(name, r)| {
                let scale = 1.0 + r[0] + (r[1] - r[0]) * rng.uniform();
                (
                    name.as_str(),
                    nominal.parameter(name).unwrap_or(0.0) * scale,
                )
            })
            .collect();
        // Ranges are checked when the family is configured (lo > −1 for a strictly positive
        // constant; the base loop of the corners and of random members: [`Self::check`]), so
        // the drawn values are admissible.
        nominal.perturbed(&values)
    }

    /// Refuses a family some of whose plants the base controller does not stabilise, tried
    /// on every corner of the box of ranges (up to 2¹⁰ of them) and on 256 random members:
    /// a check, not a proof, for plants whose stable set of constants is not a box.
    pub fn check(&self, nominal: &BuiltinPlant) -> Result<(), String> {
        let names = nominal.parameter_names();
        let varied: Vec<usize> = (0..self.ranges.len().min(names.len()))
            .filter(|&i| self.ranges[i][0] != 0.0 || self.ranges[i][1] != 0.0)
            .collect();
        if varied.is_empty() || nominal.as_robots().is_some() {
            return Ok(());
        }
        let member = |pick: &dyn Fn(usize) -> f64| -> Result<(), String> {
            let values: Vec<(&str, f64)> = varied
                .iter()
                .map(|&i| {
                    let nom = nominal.parameter(&names[i]).unwrap_or(0.0);
                    (names[i].as_str(), nom * (1.0 + pick(i)))
                })
                .collect();
            nominal.perturbed(&values).check_base_loop().map_err(|e| {
                let shown: Vec<String> = values
                    .iter()
                    .take(6)
                    .map(|(n, v)| format!("{n} = {v:.6}"))
                    .collect();
                format!(
                    "the family contains a plant ({}) on which {e}",
                    shown.join(", ")
                )
            })
        };
        let corners = 1usize << varied.len().min(10);
        for corner in 0..corners {
            member(&|i| {
                let bit = varied.iter().position(|&j| j == i).unwrap_or(0);
                self.ranges[i][usize::from(bit < 10 && corner >> bit & 1 == 1)]
            })?;
        }
        let mut rng = Rng::derived(0, "plant_family/check");
        for _ in 0..256 {
            let draws: Vec<f64> = (0..self.ranges.len()).map(|_| rng.uniform()).collect();
            member(&|i| self.ranges[i][0] + (self.ranges[i][1] - self.ranges[i][0]) * draws[i])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::linalg::Matrix;
    use crate::core::plant::{LinearPlant, Pendulums, Plant, Robots};

    fn linear() -> BuiltinPlant {
        let h = 0.1;
        let a = Matrix::from_row_major(2, 2, vec![1.0, h, 0.0, 1.0 - 0.2 * h]);
        let b = Matrix::from_row_major(2, 1, vec![0.0, h]);
        let c = Matrix::from_row_major(1, 2, vec![1.0, 0.0]);
        let (p, _) =
            LinearPlant::lqr(&a, &b, &c, &Matrix::identity(3), &Matrix::identity(1), &[1]).unwrap();
        BuiltinPlant::Linear(p)
    }

    #[test]
    fn every_kind_names_its_constants_and_replaces_them() {
        let robots = BuiltinPlant::Robots(Robots::paper(2));
        assert_eq!(robots.parameter_names(), ["mass", "k", "b", "b2"]);
        let moved = robots
            .with_parameters(&[("mass", 1.1), ("b2", 0.05)])
            .unwrap();
        let p = moved.as_robots().unwrap().physics();
        assert_eq!((p.mass, p.b2, p.k, p.b), (1.1, 0.05, 1.0, 1.0));
        assert_eq!(
            moved.as_robots().unwrap().k_p(),
            robots.as_robots().unwrap().k_p()
        );

        let pend = BuiltinPlant::Pendulum(Pendulums::with_default_gains(2).unwrap());
        assert_eq!(pend.parameter_names(), ["mass", "length", "b", "g"]);
        assert_eq!(pend.parameter("g"), Some(9.81));
        assert_eq!(pend.parameter("h"), None);
        let BuiltinPlant::Pendulum(moved) = pend.with_parameters(&[("g", 8.0)]).unwrap() else {
            panic!("kind changed")
        };
        assert_eq!(moved.physics().g, 8.0);
        let msg = pend.with_parameters(&[("length", 0.0)]).unwrap_err();
        assert!(
            msg.contains("length = 0: expected a finite value > 0"),
            "{msg}"
        );

        let lin = linear();
        let names = lin.parameter_names();
        assert_eq!(
            names,
            [
                "A[0][0]", "A[0][1]", "A[1][0]", "A[1][1]", "B[0][0]", "B[1][0]"
            ]
        );
        assert_eq!(lin.parameter("A[0][1]"), Some(0.1));
        assert_eq!(lin.parameter("A[2][0]"), None);
        assert_eq!(lin.parameter("C[0][0]"), None);
        let BuiltinPlant::Linear(moved) = lin.with_parameters(&[("B[1][0]", 0.12)]).unwrap() else {
            panic!("kind changed")
        };
        assert_eq!(moved.b()[(1, 0)], 0.12);
        let BuiltinPlant::Linear(nom) = &lin else {
            unreachable!()
        };
        assert_eq!((moved.k(), moved.k_i()), (nom.k(), nom.k_i()));
        // A change that destabilises the base loop is refused, naming the spectral radius.
        let msg = lin.with_parameters(&[("B[1][0]", -0.1)]).unwrap_err();
        assert!(
            msg.contains("no longer tracks") && msg.contains("spectral radius"),
            "{msg}"
        );
        let msg = lin.with_parameters(&[("A[9][9]", 0.1)]).unwrap_err();
        assert!(
            msg.contains("unknown constant of the linear plant"),
            "{msg}"
        );
    }

    #[test]
    fn a_family_that_contains_unstable_plants_is_refused() {
        let lin = linear();
        let names = lin.parameter_names();
        let mut ranges = vec![[0.0, 0.0]; names.len()];
        ranges[5] = [-0.5, 0.5]; // B[1][0] ± 50 %: stable
        let family = PlantFamily { ranges };
        assert!(family.check(&lin).is_ok());
        let drawn = family.draw(&lin, 3, 1, 0);
        let b = drawn.parameter("B[1][0]").unwrap();
        assert!((b / 0.1 - 1.0).abs() <= 0.5 && b != 0.1, "{b}");
        assert_eq!(drawn.parameter("A[0][1]"), Some(0.1));
        let mut ranges = vec![[0.0, 0.0]; names.len()];
        ranges[5] = [-1.5, 0.5]; // the input's sign flips: unstable
        let msg = PlantFamily { ranges }.check(&lin).unwrap_err();
        assert!(
            msg.contains("B[1][0] = -0.05") && msg.contains("Schur"),
            "{msg}"
        );
        // Drawn plants step like the nominal one with the same constants.
        let same = PlantFamily {
            ranges: vec![[0.0, 0.0]; names.len()],
        }
        .draw(&lin, 1, 1, 1);
        let (mut x1, mut v1, mut x2, mut v2) = ([0.0; 2], [0.0; 1], [0.0; 2], [0.0; 1]);
        lin.step(&[0.3, -0.2], &[0.1], &[0.0], &[1.0], &mut x1, &mut v1);
        same.step(&[0.3, -0.2], &[0.1], &[0.0], &[1.0], &mut x2, &mut v2);
        assert_eq!((x1, v1), (x2, v2));
    }
}
