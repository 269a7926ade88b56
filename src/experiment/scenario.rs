//! Seeded sampling of the scenario sets of an experiment: initial states and references.
//!
//! The training, validation and test sets each draw from their own stream
//! (`Rng::derived(seed, "train" | "validation" | "test")`), so they never share draws and
//! adding scenarios to one does not change the others.
//!
//! **Waypoints** ([`ReferenceSpec::Waypoints`]): each robot follows a sequence of targets,
//! one segment after another. A scenario's reference is then a sequence rₜ (one entry per step
//! up to the last switch, constant after it), which the rollout, the loss and the gradient
//! take step by step: the reference never depends on the controller's parameters, so the
//! gradient stays exact. Switching "after a target is reached" would make rₜ depend on the
//! state, hence on θ, and the reference non-differentiable at the switch; instead the switch
//! times are fixed per scenario by a *pre-rollout of the base controller alone* (δ = 0) on
//! the nominal plant: agent a moves on to its next target at the step after its distance to
//! the current one first falls below the tolerance. The trained controller then sees those
//! same switch times (it may reach a target earlier or later than the base controller).

use crate::core::plant::{BuiltinPlant, Plant};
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
    /// Robots: a sequence of targets per agent (see the module doc).
    Waypoints(Waypoints),
}

/// Robots: segment k's targets (drawn per scenario from a [`ReferenceSpec::Fixed`] or
/// [`ReferenceSpec::Box`]) become agent a's reference at its k-th switch.
#[derive(Clone, Debug, PartialEq)]
pub struct Waypoints {
    /// One target spec per segment (at least one), each `Fixed` or `Box`.
    pub segments: Vec<ReferenceSpec>,
    pub switching: Switching,
}

/// When an agent moves on to its next target.
#[derive(Clone, Debug, PartialEq)]
pub enum Switching {
    /// Every agent switches to segment k at step `steps[k − 1]` (strictly increasing).
    Steps(Vec<usize>),
    /// Agent a switches to segment k a whole number of steps uniform in [low, high] after its
    /// previous switch (step 0 for the first), drawn per scenario, agent and switch.
    Random { low: usize, high: usize },
    /// Agent a switches at the step after it comes within `tolerance` of its current target
    /// in a pre-rollout of the base controller alone on `plant` (the nominal plant, set by
    /// [`DataSpec::attach_plant`]) over the extended horizon.
    Reached {
        tolerance: f64,
        plant: Option<Box<BuiltinPlant>>,
    },
}

impl ReferenceSpec {
    /// The largest |rᵢ| it can draw (what a plant with a limited range of stable set-points
    /// must accept).
    pub(crate) fn max_abs(&self) -> f64 {
        let m = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        match self {
            ReferenceSpec::Fixed(t) => m(&t.iter().flatten().copied().collect::<Vec<_>>()),
            ReferenceSpec::Box { x, y, .. } => m(&[x[0], x[1], y[0], y[1]]),
            ReferenceSpec::Value(v) => m(v),
            ReferenceSpec::Uniform { low, high } => m(low).max(m(high)),
            ReferenceSpec::Waypoints(w) => w.segments.iter().map(Self::max_abs).fold(0.0, f64::max),
        }
    }

    /// Whether the reference changes during a rollout (waypoints with more than one
    /// segment).
    pub fn switches(&self) -> bool {
        matches!(self, ReferenceSpec::Waypoints(w) if w.segments.len() > 1)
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
        /// The number of planar agents the references are drawn for (1 for a plant
        /// without them).
        agents: usize,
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

impl DataSpec {
    /// Gives "switch after reaching a target" waypoints the plant of their pre-rollout (the
    /// experiment's nominal plant).
    pub(crate) fn attach_plant(&mut self, plant: &BuiltinPlant) {
        for r in std::iter::once(&mut self.reference).chain(self.test_reference.as_mut()) {
            if let ReferenceSpec::Waypoints(Waypoints {
                switching: Switching::Reached { plant: p, .. },
                ..
            }) = r
            {
                *p = Some(Box::new(plant.clone()));
            }
        }
    }
}

/// Which of an experiment's three scenario sets: training, validation or test (see
/// [`scenario_set`] for the seeds each is drawn from).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // The test set comes from `data.test_seed`, not the training seed: every training seed
/// // is tested on the same scenarios.
/// let test = scenario_set(&exp.data, exp.seed, SetKind::Test)?;
/// let train = scenario_set(&exp.data, exp.seed, SetKind::Train)?;
/// assert_eq!((train.len(), test.len()), (20, 20));
/// assert_ne!(train[0], test[0]);
/// # Ok(())
/// # }
/// ```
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
pub(crate) fn sample_separated(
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
                InitialSpec::State {
                    mean, velocities, ..
                } => mean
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
            let agents = match &data.initial {
                InitialSpec::Agents(p) => p.len(),
                InitialSpec::State { agents, .. } => *agents,
            };
            if let ReferenceSpec::Waypoints(w) = reference {
                let reference = waypoint_reference(data, w, &x0, agents, rng)?;
                return Ok(Scenario {
                    x0,
                    reference,
                    disturbances: Vec::new(),
                });
            }
            let r = draw_reference(reference, agents, rng)?;
            Ok(Scenario::constant(x0, r))
        })
        .collect()
}

/// One draw of a constant reference (for waypoints: of one segment's targets).
fn draw_reference(
    reference: &ReferenceSpec,
    agents: usize,
    rng: &mut Rng,
) -> Result<Vec<f64>, String> {
    Ok(match reference {
        ReferenceSpec::Fixed(t) => t.iter().flatten().copied().collect(),
        ReferenceSpec::Box {
            x,
            y,
            min_separation,
        } => sample_separated(rng, *x, *y, *min_separation, agents, 1_000_000)
            .ok_or_else(|| {
                format!(
                    "could not draw {agents} targets at least {min_separation} apart in the reference box"
                )
            })?
            .into_iter()
            .flatten()
            .collect(),
        ReferenceSpec::Value(v) => v.clone(),
        ReferenceSpec::Uniform { low, high } => low
            .iter()
            .zip(high)
            .map(|(&lo, &hi)| rng.uniform_in(lo, hi))
            .collect(),
        ReferenceSpec::Waypoints(_) => {
            return Err("a waypoint segment cannot itself be waypoints".into());
        }
    })
}

/// The reference sequence of one waypoint scenario: rₜ for t up to the last switch (the
/// rollout holds the last entry after it).
fn waypoint_reference(
    data: &DataSpec,
    w: &Waypoints,
    x0: &[f64],
    agents: usize,
    rng: &mut Rng,
) -> Result<Vec<Vec<f64>>, String> {
    let targets = w
        .segments
        .iter()
        .map(|s| draw_reference(s, agents, rng))
        .collect::<Result<Vec<_>, _>>()?;
    let k = targets.len();
    // switches[a][j]: the step from which agent a follows segment j + 1.
    let switches: Vec<Vec<usize>> = match &w.switching {
        Switching::Steps(steps) => vec![steps.clone(); agents],
        Switching::Random { low, high } => (0..agents)
            .map(|_| {
                let mut t = 0;
                (1..k)
                    .map(|_| {
                        t += low + rng.below(high - low + 1);
                        t
                    })
                    .collect()
            })
            .collect(),
        Switching::Reached { tolerance, plant } => {
            let plant = plant.as_deref().ok_or(
                "waypoints switching on reaching a target need the plant of their pre-rollout",
            )?;
            let horizon = data.eval_horizon.max(data.horizon);
            return Ok(reached_reference(plant, x0, &targets, *tolerance, horizon));
        }
    };
    let last = switches.iter().flatten().copied().max().unwrap_or(0);
    Ok((0..=last)
        .map(|t| {
            segment_reference(&targets, |a| {
                switches[a].iter().filter(|&&s| s <= t).count()
            })
        })
        .collect())
}

/// The reference with agent a on segment `segment(a)`.
fn segment_reference(targets: &[Vec<f64>], segment: impl Fn(usize) -> usize) -> Vec<f64> {
    let agents = targets[0].len() / 2;
    (0..agents)
        .flat_map(|a| {
            let t = &targets[segment(a)];
            [t[2 * a], t[2 * a + 1]]
        })
        .collect()
}

/// The pre-rollout of the base controller alone (δ = 0, the rollout's step order with
/// w₀ = x₀): agent a switches to its next target at the step after its position comes
/// within `tolerance` of the current one. Returns rₜ up to the last switch.
fn reached_reference(
    plant: &BuiltinPlant,
    x0: &[f64],
    targets: &[Vec<f64>],
    tolerance: f64,
    horizon: usize,
) -> Vec<Vec<f64>> {
    let (nx, nv, nr) = (
        plant.state_dim(),
        plant.controller_dim(),
        plant.reference_dim(),
    );
    let agents = nr / 2;
    let (mut x, mut v) = (vec![0.0; nx], vec![0.0; nv]);
    let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
    let (delta, mut y) = (vec![0.0; nr], vec![0.0; nr]);
    let mut segment = vec![0usize; agents];
    let mut refs: Vec<Vec<f64>> = Vec::new();
    let mut last_change = 0;
    for t in 0..horizon {
        let r = segment_reference(targets, |a| segment[a]);
        plant.step(&x, &v, &delta, &r, &mut xn, &mut vn);
        if t == 0 {
            xn.iter_mut().zip(x0).for_each(|(a, b)| *a += b);
        }
        std::mem::swap(&mut x, &mut xn);
        std::mem::swap(&mut v, &mut vn);
        plant.output(&x, &mut y);
        for (a, s) in segment.iter_mut().enumerate() {
            let d = (y[2 * a] - r[2 * a]).hypot(y[2 * a + 1] - r[2 * a + 1]);
            if *s + 1 < targets.len() && d < tolerance {
                *s += 1;
                last_change = t + 1;
            }
        }
        refs.push(r);
    }
    refs.push(segment_reference(targets, |a| segment[a]));
    refs.truncate(last_change + 1);
    refs
}

/// One of an experiment's scenario sets: the training set from the stream
/// `seed`/"train" (`seed` the experiment's, so it moves with `--seed`), the validation and
/// test sets from `data.test_seed`/"validation" and `data.test_seed`/"test" (the same for
/// every training seed).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let a = scenario_set(&exp.data, exp.seed, SetKind::Validation)?;
/// let b = scenario_set(&exp.data, exp.seed, SetKind::Validation)?;
/// assert_eq!(a, b);
/// assert_eq!(a.len(), 10);
/// # Ok(())
/// # }
/// ```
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
