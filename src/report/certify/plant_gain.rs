//! α(Fˣ): the incremental ℓ2 gain of the plant map Fˣ: (δ, w) ↦ x of the plant the
//! controller runs on. Theorem 2 defines it on the true (perturbed) plant.
//!
//! - A plant kind that can be written as a Lur'e system — the robots: linear dynamics and the
//!   drag b2·tanh(q), slope-restricted in [0, 1]
//!   ([`crate::core::plant::Robots::lurie_plant_map`]) — gets a certified upper bound from
//!   the dissipation LMI of [`crate::core::lurie`], solved by clarabel and verified in f64.
//!   Other kinds get an estimate, labelled as one.
//! - Beside every bound, an estimate: gradient ascent over input pairs of
//!   [`SearchSettings::plant_horizon`] steps, long enough to see slow modes (the robots' worst
//!   frequency, ≈ 0.085 rad/step, has a period of ≈ 74 steps), also started from sinusoids at
//!   the peak frequency of the small-signal linearisation ([`crate::core::lurie::peak_sinusoid`]).
//! - A plant family (`[training.plant_family]`): if only the drag varies, the bound of the
//!   member with the largest drag b2_max covers every member, since
//!   b2·tanh(q) = b2_max · ((b2/b2_max)·tanh(q)) and (b2/b2_max)·tanh is slope-restricted in
//!   [0, 1] too: each member is the same Lur'e system with another admissible nonlinearity.
//!   If the mass, k or b vary, a bound per plant does not cover the members in between (the
//!   gain is neither monotone nor convex in them), so the worst over the family's extreme
//!   members is reported as an estimate.

use super::SearchSettings;
use super::maps::PlantMap;
use super::quantity::{Kind, Quantity};
use crate::core::gain::{Start, empirical_gain_from};
use crate::core::lurie::{LurieSystem, incremental_gain_bound, peak_sinusoid};
use crate::core::plant::{BuiltinPlant, Plant, PlantFamily};
use crate::core::rng::Rng;
use serde::Serialize;

/// Which plant a reported α(Fˣ) is of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Scope {
    /// The true plant (`--mismatch` or the run's `[true_plant]`): what Theorem 2 needs.
    TruePlant,
    /// Every member of the run's plant family.
    Family,
    /// The controller's model (the true plant is not known): not what Theorem 2 needs.
    Model,
    /// Given by the user (`--plant-gain`).
    Given,
}

/// The solver's account of a certified bound.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolverReport {
    /// Wall time of the whole bound (solves and verification), and clarabel's time alone (s).
    pub seconds: f64,
    pub solver_seconds: f64,
    pub solves: u32,
    pub iterations: u32,
    /// clarabel's status of the verified point (informative: only the f64 check decides).
    pub status: String,
    /// √ of the optimal γ² the solver reported, not itself verified.
    pub solver_gamma: f64,
    /// Largest eigenvalue of the verified LMI and its rounding floor (it is below −floor).
    pub verified_max_eigenvalue: f64,
    pub rounding_floor: f64,
}

/// α(Fˣ) as `rpb certify` reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlantGain {
    /// The plant, in words.
    pub of: String,
    pub scope: Scope,
    /// What Theorem 2 uses: the certified bound where there is one, else the estimate.
    pub gain: Quantity,
    /// The empirical lower estimate, beside it.
    pub estimate: Quantity,
    pub solver: Option<SolverReport>,
}

/// The plant map of a built-in plant as a Lur'e system, for the kinds that have one.
pub(crate) fn lurie_form(plant: &BuiltinPlant) -> Option<LurieSystem> {
    plant.as_robots().map(|r| r.lurie_plant_map())
}

/// The empirical lower estimate of α(Fˣ) for `plant` with the reference held at `r`; with the
/// plant's Lur'e form, also from sinusoids at the peak frequency of its linearisation at the
/// largest slopes (for tanh, its small-signal one).
pub fn estimate<P: Plant>(
    plant: &P,
    lurie: Option<&LurieSystem>,
    r: &[f64],
    search: &SearchSettings,
) -> Quantity {
    let map = PlantMap {
        plant,
        r: r.to_vec(),
    };
    let horizon = search.plant_horizon;
    let m = plant.reference_dim() + plant.state_dim();
    let mut starts = Vec::new();
    let mut omega = None;
    if let Some(sys) = lurie {
        for amplitude in [0.01, 1.0] {
            if let Some((w, _, u)) = peak_sinusoid(sys, &sys.slopes, horizon, amplitude) {
                omega = Some(w);
                starts.push(Start {
                    u1: vec![vec![0.0; m]; horizon],
                    u2: u,
                    step: 0.02 * amplitude,
                });
            }
        }
    }
    let mut rng = Rng::derived(search.seed, "certify/plant_gain");
    let est = empirical_gain_from(
        &map,
        &starts,
        horizon,
        search.restarts,
        search.iterations,
        &mut rng,
    );
    if est.non_finite {
        return Quantity::not_available(
            "the plant map's output overflowed for some inputs (is the plant with its base controller unstable?): no estimate",
        );
    }
    let sinusoids = match omega {
        Some(w) => format!(
            " and {} sinusoids at ω = {w:.4} rad/step (the peak of the small-signal linearisation)",
            starts.len()
        ),
        None => String::new(),
    };
    Quantity::estimate(
        est.ratio,
        format!(
            "gradient ascent over input pairs of {horizon} steps from {} random starts{sinusoids}, {} iterations each: a lower estimate, not a bound",
            search.restarts, search.iterations
        ),
    )
}

/// α(Fˣ) of `plant`: the certified bound of its Lur'e form if it has one, with the estimate
/// beside it. `of` names the plant in the report.
pub fn of_plant(
    plant: &BuiltinPlant,
    scope: Scope,
    of: impl Into<String>,
    r: &[f64],
    search: &SearchSettings,
) -> PlantGain {
    let lurie = lurie_form(plant);
    let estimate = estimate(plant, lurie.as_ref(), r, search);
    let (bound, solver) = match &lurie {
        None => (
            Quantity::not_available(format!(
                "the {} plant has no Lur'e form in rpb: no certified bound",
                plant.kind()
            )),
            None,
        ),
        Some(sys) => match incremental_gain_bound(sys) {
            Ok(b) => {
                let what = if sys.slopes.is_empty() {
                    "the bounded-real LMI of the linear plant (b2 = 0)".to_string()
                } else {
                    format!(
                        "the Lur'e LMI with the drag tanh as {} channels slope-restricted in [0, 1] (diagonal S-procedure multiplier)",
                        sys.slopes.len()
                    )
                };
                (
                    Quantity::bound(
                        b.gamma,
                        format!(
                            "{what}, solved by clarabel and verified in f64: λ_max(L) = {:.3e} < −{:.3e} (rounding floor), P ⪰ 0, λ ≥ 0",
                            b.verified_margin, b.rounding_floor
                        ),
                    ),
                    Some(SolverReport {
                        seconds: b.total_seconds,
                        solver_seconds: b.solver_seconds,
                        solves: b.solves,
                        iterations: b.iterations,
                        status: b.solver_status.clone(),
                        solver_gamma: b.solver_gamma,
                        verified_max_eigenvalue: b.verified_margin,
                        rounding_floor: b.rounding_floor,
                    }),
                )
            }
            Err(e) => (
                Quantity::not_available(format!("no certified bound: {e}")),
                None,
            ),
        },
    };
    let gain = if bound.value.is_some() {
        bound
    } else if let Some(v) = estimate.value {
        Quantity::estimate(v, format!("{}; the estimate is used", bound.how))
    } else {
        Quantity::not_available(format!("{}; {}", bound.how, estimate.how))
    };
    PlantGain {
        of: of.into(),
        scope,
        gain,
        estimate,
        solver,
    }
}

/// α(Fˣ) given by the user, with an estimate for the plant it is presumably of (or not
/// available); a given value below the estimate cannot be a bound, and is said to be so.
pub fn given(value: f64, estimate: Quantity, of: impl Into<String>) -> PlantGain {
    let mut gain = Quantity::given(value, "--plant-gain: a bound on the user's word");
    if let Some(e) = estimate.value
        && value < e
    {
        gain.how = format!(
            "--plant-gain {value} is below the estimate {e:.6} that an input pair reaches: it is not a bound"
        );
        gain.kind = Kind::Estimate;
    }
    PlantGain {
        of: of.into(),
        scope: Scope::Given,
        gain,
        estimate,
        solver: None,
    }
}

/// α(Fˣ) over every member of a plant family around `nominal` (see the module docs).
pub(crate) fn of_family(
    nominal: &BuiltinPlant,
    family: &PlantFamily,
    r: &[f64],
    search: &SearchSettings,
) -> PlantGain {
    let names = nominal.parameter_names();
    let changed: Vec<(&str, [f64; 2])> = names
        .iter()
        .zip(&family.ranges)
        .filter(|(_, r)| r[0] != 0.0 || r[1] != 0.0)
        .map(|(n, r)| (n.as_str(), *r))
        .collect();
    let value = |name: &str, change: f64| nominal.parameter(name).unwrap_or(0.0) * (1.0 + change);
    let member = |values: &[(&str, f64)]| {
        nominal
            .with_parameters(values)
            .expect("a plant family's extreme members are admissible plants")
    };
    if nominal.as_robots().is_some() && changed.iter().all(|(n, _)| *n == "b2") {
        let b2_max = changed.first().map_or(value("b2", 0.0), |(_, r)| {
            value("b2", r[0]).max(value("b2", r[1]))
        });
        let plant = member(&[("b2", b2_max)]);
        let mut g = of_plant(
            &plant,
            Scope::Family,
            format!("every member of the plant family (its largest drag b2 = {b2_max})"),
            r,
            search,
        );
        if g.gain.kind == Kind::Bound {
            g.gain.how = format!(
                "{}; it covers every b2 in [0, {b2_max}]: b2·tanh = {b2_max}·((b2/{b2_max})·tanh), slope in [0, 1] too",
                g.gain.how
            );
        }
        return g;
    }
    // The extreme members: every combination of the ranges' ends.
    let mut worst_gain: Option<f64> = Some(0.0);
    let mut worst_estimate: Option<f64> = Some(0.0);
    let mut seconds = 0.0;
    let k = changed.len();
    for corner in 0..1usize << k {
        let values: Vec<(&str, f64)> = changed
            .iter()
            .enumerate()
            .map(|(i, (n, r))| (*n, value(n, r[(corner >> i) & 1])))
            .collect();
        let g = of_plant(&member(&values), Scope::Family, "", r, search);
        seconds += g.solver.as_ref().map_or(0.0, |s| s.seconds);
        worst_gain = worst_gain.zip(g.gain.value).map(|(a, b)| a.max(b));
        worst_estimate = worst_estimate.zip(g.estimate.value).map(|(a, b)| a.max(b));
    }
    let names: Vec<&str> = changed.iter().map(|(n, _)| *n).collect();
    let how = format!(
        "the worst over the family's {} extreme members of their α(Fˣ) (certified bounds where they exist, {seconds:.1} s of LMIs): an estimate for the family, not a bound, since {} change(s) the plant's linear part and a bound per plant does not cover the members between them",
        1usize << k,
        names.join(", ")
    );
    PlantGain {
        of: format!(
            "every member of the plant family ({} varied)",
            names.join(", ")
        ),
        scope: Scope::Family,
        gain: match worst_gain {
            Some(v) => Quantity::estimate(v, how),
            None => Quantity::not_available(format!(
                "α(Fˣ) of an extreme member is not available; {how}"
            )),
        },
        estimate: match worst_estimate {
            Some(v) => Quantity::estimate(
                v,
                "the worst over the extreme members of their empirical estimates",
            ),
            None => Quantity::not_available("an extreme member's estimate is not available"),
        },
        solver: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::gain::SequenceMap;
    use crate::core::linalg::Matrix;
    use crate::core::plant::{RobotPhysics, Robots};
    use faer::c64;

    fn paper_with_b2(b2: f64) -> Robots {
        Robots::paper(2).with_physics(RobotPhysics {
            b2,
            ..RobotPhysics::PAPER
        })
    }

    fn search(plant_horizon: usize) -> SearchSettings {
        SearchSettings {
            plant_horizon,
            restarts: 4,
            iterations: 150,
            ..Default::default()
        }
    }

    #[test]
    fn robots_map_reproduces_the_plant_map() {
        let robots = Robots::paper(2);
        let sys = robots.lurie_plant_map();
        let pm = PlantMap {
            plant: &robots,
            r: vec![0.0; 4],
        };
        let mut rng = Rng::seed_from_u64(7);
        let u: Vec<Vec<f64>> = (0..40)
            .map(|_| (0..pm.input_dim()).map(|_| rng.normal()).collect())
            .collect();
        let want = pm.apply(&u);
        let got = sys.simulate(&u, |_, z| z.tanh());
        for (t, (a, b)) in want.iter().zip(&got).enumerate() {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-10 * (1.0 + x.abs()), "t{t}: {x} vs {y}");
            }
        }
        // And increments with a nonzero held reference (r drops out for b2 = 0).
        let lin = paper_with_b2(0.0);
        let pm = PlantMap {
            plant: &lin,
            r: vec![1.0, -2.0, 0.5, 3.0],
        };
        let zero = vec![vec![0.0; pm.input_dim()]; u.len()];
        let (y1, y0) = (pm.apply(&u), pm.apply(&zero));
        let got = lin.lurie_plant_map().simulate(&u, |_, z| z);
        for t in 0..u.len() {
            for j in 0..8 {
                let inc = y1[t][j] - y0[t][j];
                assert!((inc - got[t][j]).abs() < 1e-9 * (1.0 + inc.abs()));
            }
        }
    }

    /// The plant map linearised at a state whose velocities are all `q` (tanh' = 1 − tanh²q
    /// there), by central differences of `Robots::step` — independent of the Lur'e form. With
    /// s_t = (x_{t−1}, v_{t−1}, δ_{t−1}) and u_t = (δ_t, w_t): x_t = f_x(s_t) + w_t and
    /// s_{t+1} = (x_t, f_v(s_t), δ_t).
    fn linearised_by_differences(robots: &Robots, q: f64) -> (Matrix, Matrix, Matrix, Matrix) {
        let (nx, nv, nr) = (8, 4, 4);
        let ns = nx + nv + nr;
        let mut s0 = vec![0.0; ns];
        for &i in robots.velocities() {
            s0[i] = q;
        }
        let f = |s: &[f64]| {
            let (mut x, mut v) = (vec![0.0; nx], vec![0.0; nv]);
            robots.step(
                &s[..nx],
                &s[nx..nx + nv],
                &s[nx + nv..],
                &[0.0; 4],
                &mut x,
                &mut v,
            );
            [x, v].concat()
        };
        let mut jac = Matrix::zeros(nx + nv, ns);
        for j in 0..ns {
            let h = 1e-6;
            let (mut sp, mut sm) = (s0.clone(), s0.clone());
            sp[j] += h;
            sm[j] -= h;
            let (fp, fm) = (f(&sp), f(&sm));
            for i in 0..nx + nv {
                jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let mut a = Matrix::zeros(ns, ns);
        a.add_block(0, 0, &jac);
        let mut b = Matrix::zeros(ns, nr + nx);
        for i in 0..nx {
            b[(i, nr + i)] = 1.0;
        }
        for i in 0..nr {
            b[(nx + nv + i, i)] = 1.0;
        }
        let c = jac.block(0, 0, nx, ns);
        let mut d = Matrix::zeros(nx, nr + nx);
        for i in 0..nx {
            d[(i, nr + i)] = 1.0;
        }
        (a, b, c, d)
    }

    /// max over ω of σ_max(C (e^{iω} I − A)⁻¹ B + D) on a grid, zoomed twice around its
    /// maximum, in complex arithmetic (independent of `lurie::hinf_norm_sweep`).
    fn sweep(a: &Matrix, b: &Matrix, c: &Matrix, d: &Matrix) -> (f64, f64) {
        use faer::linalg::solvers::Solve;
        let n = a.rows();
        let gain = |w: f64| {
            let z = c64::new(w.cos(), w.sin());
            let pencil = faer::Mat::<c64>::from_fn(n, n, |i, j| {
                let diag = if i == j { z } else { c64::new(0.0, 0.0) };
                diag - c64::new(a[(i, j)], 0.0)
            });
            let rhs = faer::Mat::<c64>::from_fn(n, b.cols(), |i, j| c64::new(b[(i, j)], 0.0));
            let x = pencil.partial_piv_lu().solve(rhs);
            let g = faer::Mat::<c64>::from_fn(c.rows(), b.cols(), |i, j| {
                let mut s = c64::new(d[(i, j)], 0.0);
                for k in 0..n {
                    s += c64::new(c[(i, k)], 0.0) * x[(k, j)];
                }
                s
            });
            g.singular_values().unwrap()[0]
        };
        let (mut lo, mut hi) = (0.0, std::f64::consts::PI);
        let mut best = (0.0, 0.0);
        for _ in 0..3 {
            let points = 2000;
            for k in 0..=points {
                let w = lo + (hi - lo) * k as f64 / points as f64;
                let g = gain(w);
                if g > best.0 {
                    best = (g, w);
                }
            }
            let step = (hi - lo) / points as f64;
            (lo, hi) = ((best.1 - 2.0 * step).max(0.0), best.1 + 2.0 * step);
        }
        best
    }

    /// The certified α(Fˣ) is at least the worst-case gain of every linearisation of the
    /// nonlinear plant (tanh slopes 1, 1/2 and ≈ 0, by finite differences and a frequency
    /// sweep in complex arithmetic) and at least a long-horizon empirical estimate, which
    /// itself sees the slow mode (ω ≈ 0.085 rad/step, a period of ≈ 74 steps).
    #[test]
    fn certified_plant_gain_dominates_linearisations_and_the_search() {
        for b2 in [0.1, 0.13] {
            let robots = paper_with_b2(b2);
            let g = of_plant(
                &BuiltinPlant::Robots(robots.clone()),
                Scope::TruePlant,
                "test",
                &[1.0, 2.0, -1.0, 2.0],
                &search(400),
            );
            assert_eq!(g.gain.kind, Kind::Bound, "{:?}", g.gain);
            let bound = g.gain.value.unwrap();
            // q with tanh' = 1, 1/2, ≈ 0.
            for q in [0.0, 0.881_373_587_019_543, 20.0] {
                let (a, b, c, d) = linearised_by_differences(&robots, q);
                let (peak, w) = sweep(&a, &b, &c, &d);
                assert!(
                    bound >= peak,
                    "b2 {b2}: bound {bound} < linearisation at q = {q}: {peak} at ω = {w}"
                );
                if q == 0.0 {
                    assert!((w - 0.085).abs() < 0.005, "peak at ω = {w}");
                    assert!(peak > 27.6, "{peak}");
                }
            }
            let est = g.estimate.value.unwrap();
            assert_eq!(g.estimate.kind, Kind::Estimate);
            assert!(bound >= est, "b2 {b2}: bound {bound} < estimate {est}");
            assert!(
                est > 27.3,
                "b2 {b2}: the search misses the slow mode: {est}"
            );
            assert!(bound < 27.9, "b2 {b2}: bound {bound} looser than expected");
        }
    }

    /// For the linear plant (b2 = 0) the bound is the H∞ norm of the plant map, to 1e-6.
    #[test]
    fn linear_plant_bound_is_its_hinf_norm() {
        let robots = paper_with_b2(0.0);
        let g = of_plant(
            &BuiltinPlant::Robots(robots.clone()),
            Scope::TruePlant,
            "test",
            &[0.0; 4],
            &search(100),
        );
        let bound = g.gain.value.unwrap();
        let (a, b, c, d) = linearised_by_differences(&robots, 0.0);
        let (peak, _) = sweep(&a, &b, &c, &d);
        let rel = (bound - peak) / peak;
        assert!(
            (0.0..1e-6).contains(&rel),
            "bound {bound} vs H∞ {peak}: {rel:e}"
        );
    }

    /// A drag-only family is covered by its member with the largest drag (scope "family",
    /// a bound); a family that changes the mass gets an estimate only.
    #[test]
    fn plant_families_are_covered_only_where_that_is_sound() {
        let nominal = BuiltinPlant::Robots(Robots::paper(2));
        let r = [1.0, 2.0, -1.0, 2.0];
        let drag = PlantFamily {
            ranges: vec![[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [-0.3, 0.3]],
        };
        let g = of_family(&nominal, &drag, &r, &search(60));
        assert_eq!((g.scope, g.gain.kind), (Scope::Family, Kind::Bound));
        let top = of_plant(
            &BuiltinPlant::Robots(paper_with_b2(0.1 * 1.3)),
            Scope::TruePlant,
            "",
            &r,
            &search(60),
        );
        assert_eq!(g.gain.value, top.gain.value);
        assert!(g.gain.how.contains("covers every b2"), "{}", g.gain.how);
        let mass = PlantFamily {
            ranges: vec![[-0.3, 0.3], [0.0, 0.0], [0.0, 0.0], [-0.3, 0.3]],
        };
        let g = of_family(&nominal, &mass, &r, &search(60));
        assert_eq!((g.scope, g.gain.kind), (Scope::Family, Kind::Estimate));
        assert!(g.gain.how.contains("not a bound"), "{}", g.gain.how);
        // The heaviest, most dragged member is among the extremes: the worst is at least its bound.
        let heavy = nominal
            .with_parameters(&[("mass", 1.3), ("b2", 0.13)])
            .unwrap();
        let h = of_plant(&heavy, Scope::TruePlant, "", &r, &search(60));
        assert!(g.gain.value.unwrap() >= h.gain.value.unwrap());
    }
}
