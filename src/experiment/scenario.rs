//! Seeded sampling of the scenario sets of an experiment: initial states and references.
//!
//! The training, validation and test sets each draw from their own stream
//! (`Rng::derived(seed, "train" | "validation" | "test")`), so they never share draws and
//! adding scenarios to one does not change the others.

use crate::core::rng::Rng;
use crate::core::rollout::Scenario;

/// How references are chosen for a set of scenarios.
#[derive(Clone, Debug, PartialEq)]
pub enum ReferenceSpec {
    /// Robots: the same targets for every scenario, one [x, y] per agent.
    Fixed(Vec<[f64; 2]>),
    /// Robots: each agent's target uniform in the box, redrawn until all pairs are at least
    /// `min_separation` apart.
    Box {
        x: [f64; 2],
        y: [f64; 2],
        min_separation: f64,
    },
    /// Any plant: the same reference r for every scenario.
    Value(Vec<f64>),
    /// Any plant: each component rᵢ uniform in [lowᵢ, highᵢ].
    Uniform { low: Vec<f64>, high: Vec<f64> },
}

impl ReferenceSpec {
    /// The largest |rᵢ| it can draw (what a plant with a limited range of stable set-points
    /// must accept).
    pub fn max_abs(&self) -> f64 {
        let m = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        match self {
            ReferenceSpec::Fixed(t) => m(&t.iter().flatten().copied().collect::<Vec<_>>()),
            ReferenceSpec::Box { x, y, .. } => m(&[x[0], x[1], y[0], y[1]]),
            ReferenceSpec::Value(v) => m(v),
            ReferenceSpec::Uniform { low, high } => m(low).max(m(high)),
        }
    }
}

/// How initial states are chosen.
#[derive(Clone, Debug, PartialEq)]
pub enum InitialSpec {
    /// Robots: one [x, y] per agent at rest; `initial_noise` on the positions,
    /// `initial_velocity_noise` on the velocities.
    Agents(Vec<[f64; 2]>),
    /// Any plant: the mean state; `initial_velocity_noise` on the components listed in
    /// `velocities`, `initial_noise` on the others.
    State {
        mean: Vec<f64>,
        velocities: Vec<usize>,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct DataSpec {
    pub horizon: usize,
    pub eval_horizon: usize,
    pub n_train: usize,
    pub n_validation: usize,
    pub n_test: usize,
    /// Seed of the validation and test sets (the training set uses the experiment's seed).
    pub test_seed: u64,
    pub initial: InitialSpec,
    pub initial_noise: f64,
    pub initial_velocity_noise: f64,
    pub target_tolerance: f64,
    pub reference: ReferenceSpec,
    pub test_reference: Option<ReferenceSpec>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SetKind {
    Train,
    Validation,
    Test,
}

impl SetKind {
    pub fn label(self) -> &'static str {
        match self {
            SetKind::Train => "train",
            SetKind::Validation => "validation",
            SetKind::Test => "test",
        }
    }
}

/// Draws `agents` points uniformly in the box until every pair is at least `min_sep` apart;
/// `None` after `max_tries` failed draws.
pub fn sample_separated(
    rng: &mut Rng,
    x: [f64; 2],
    y: [f64; 2],
    min_sep: f64,
    agents: usize,
    max_tries: usize,
) -> Option<Vec<[f64; 2]>> {
    for _ in 0..max_tries.max(1) {
        let pts: Vec<[f64; 2]> = (0..agents)
            .map(|_| [rng.uniform_in(x[0], x[1]), rng.uniform_in(y[0], y[1])])
            .collect();
        let ok = (0..agents).all(|i| {
            (i + 1..agents).all(|j| {
                let d = ((pts[i][0] - pts[j][0]).powi(2) + (pts[i][1] - pts[j][1]).powi(2)).sqrt();
                d >= min_sep
            })
        });
        if ok {
            return Some(pts);
        }
    }
    None
}

/// `n` scenarios: initial states from `data.initial` (plus N(0, noise²) per component), and
/// references from `reference`.
pub fn sample(
    data: &DataSpec,
    reference: &ReferenceSpec,
    n: usize,
    rng: &mut Rng,
) -> Result<Vec<Scenario>, String> {
    (0..n)
        .map(|_| {
            let x0 = match &data.initial {
                InitialSpec::Agents(positions) => {
                    let mut x0 = Vec::with_capacity(4 * positions.len());
                    for p in positions {
                        x0.push(p[0] + data.initial_noise * rng.normal());
                        x0.push(p[1] + data.initial_noise * rng.normal());
                        x0.push(data.initial_velocity_noise * rng.normal());
                        x0.push(data.initial_velocity_noise * rng.normal());
                    }
                    x0
                }
                InitialSpec::State { mean, velocities } => mean
                    .iter()
                    .enumerate()
                    .map(|(i, m)| {
                        let std = if velocities.contains(&i) {
                            data.initial_velocity_noise
                        } else {
                            data.initial_noise
                        };
                        m + std * rng.normal()
                    })
                    .collect(),
            };
            let r = match reference {
                ReferenceSpec::Fixed(t) => t.iter().flatten().copied().collect(),
                ReferenceSpec::Box { x, y, min_separation } => {
                    let agents = match &data.initial {
                        InitialSpec::Agents(p) => p.len(),
                        InitialSpec::State { .. } => 1,
                    };
                    sample_separated(rng, *x, *y, *min_separation, agents, 1_000_000).ok_or_else(|| {
                        format!("could not draw {agents} targets at least {min_separation} apart in the reference box")
                    })?.into_iter().flatten().collect()
                }
                ReferenceSpec::Value(v) => v.clone(),
                ReferenceSpec::Uniform { low, high } => low
                    .iter()
                    .zip(high)
                    .map(|(&lo, &hi)| rng.uniform_in(lo, hi))
                    .collect(),
            };
            Ok(Scenario::constant(x0, r))
        })
        .collect()
}

/// One of an experiment's scenario sets: the training set from the stream
/// `seed`/"train" (`seed` the experiment's, so it moves with `--seed`), the validation and
/// test sets from `data.test_seed`/"validation" and `data.test_seed`/"test" (the same for
/// every training seed).
pub fn scenario_set(data: &DataSpec, seed: u64, kind: SetKind) -> Result<Vec<Scenario>, String> {
    let stream_seed = match kind {
        SetKind::Train => seed,
        SetKind::Validation | SetKind::Test => data.test_seed,
    };
    let mut rng = Rng::derived(stream_seed, kind.label());
    let (n, reference) = match kind {
        SetKind::Train => (data.n_train, &data.reference),
        SetKind::Validation => (data.n_validation, &data.reference),
        SetKind::Test => (
            data.n_test,
            data.test_reference.as_ref().unwrap_or(&data.reference),
        ),
    };
    sample(data, reference, n, &mut rng)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separated_targets_respect_the_box_and_the_distance() {
        let mut rng = Rng::seed_from_u64(1);
        for _ in 0..200 {
            let p = sample_separated(&mut rng, [-1.0, 5.0], [4.0, 4.1], 2.0, 2, 10_000).unwrap();
            assert!(
                p.iter()
                    .all(|q| (-1.0..=5.0).contains(&q[0]) && (4.0..=4.1).contains(&q[1]))
            );
            let d = ((p[0][0] - p[1][0]).powi(2) + (p[0][1] - p[1][1]).powi(2)).sqrt();
            assert!(d >= 2.0);
        }
        assert!(sample_separated(&mut rng, [0.0, 0.5], [0.0, 0.0], 1.0, 2, 1000).is_none());
    }

    #[test]
    fn sets_are_seeded_separately_and_reproducibly() {
        let data = DataSpec {
            horizon: 10,
            eval_horizon: 40,
            n_train: 4,
            n_validation: 4,
            n_test: 4,
            test_seed: 5,
            initial: InitialSpec::Agents(vec![[-2.0, -2.0], [2.0, -2.0]]),
            initial_noise: 0.5,
            initial_velocity_noise: 0.0,
            target_tolerance: 0.1,
            reference: ReferenceSpec::Box {
                x: [-2.0, 2.0],
                y: [2.0, 2.0],
                min_separation: 1.0,
            },
            test_reference: None,
        };
        let a = scenario_set(&data, 5, SetKind::Train).unwrap();
        let b = scenario_set(&data, 5, SetKind::Train).unwrap();
        let v = scenario_set(&data, 5, SetKind::Validation).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, v);
        assert_eq!(a.len(), 4);
        assert_eq!(a[0].x0.len(), 8);
        // Another training seed moves the training set only.
        assert_ne!(scenario_set(&data, 6, SetKind::Train).unwrap(), a);
        for kind in [SetKind::Validation, SetKind::Test] {
            assert_eq!(
                scenario_set(&data, 6, kind).unwrap(),
                scenario_set(&data, 5, kind).unwrap()
            );
        }
        let other = DataSpec {
            test_seed: 7,
            ..data.clone()
        };
        assert_ne!(
            scenario_set(&other, 5, SetKind::Test).unwrap(),
            scenario_set(&data, 5, SetKind::Test).unwrap()
        );
    }
}
