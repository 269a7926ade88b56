//! A check of a plant's hand-written derivatives against central differences, for users who
//! implement [`Plant`] themselves (and for the built-in plants' tests).
//!
//! At random points (x, v, δ, r) and random cotangents (ḡx⁺, ḡv⁺), the VJP of
//! [`Plant::step`] must equal the central difference of ⟨ḡx⁺, x⁺⟩ + ⟨ḡv⁺, v⁺⟩ with respect
//! to every component of x, v and δ, and must *add* into its buffers; the VJP of
//! [`Plant::output`] likewise; [`Plant::step_recorded`] must give the step's values and
//! [`Plant::step_vjp_recorded`] the VJP's, and the lockstep forms ([`Plant::step_lanes`] and
//! its companions) every lane's bits of the per-rollout methods. The first disagreement is returned with what it
//! concerns, so that a wrong partial derivative can be found.

use super::Plant;
use super::lanes::get_lane;
use crate::core::lanes::Lane;
use crate::core::linalg::dot;
use crate::core::rng::Rng;
use std::fmt;

/// Settings of [`check_vjp`].
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // Larger states than the default scale of 1, a looser step.
/// let settings = VjpCheck { scale: 3.0, step: 1e-5, ..VjpCheck::default() };
/// check_vjp(&exp.plant, &settings)?;
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VjpCheck {
    /// How many random points.
    pub points: usize,
    /// Standard deviation of the random x, v, δ and r (choose the size of the states your
    /// plant visits).
    pub scale: f64,
    /// Step of the central differences.
    pub step: f64,
    /// Largest accepted |analytic − central| / (1 + max(|analytic|, |central|)).
    pub tolerance: f64,
    pub seed: u64,
}

impl Default for VjpCheck {
    /// 5 points of scale 1, step 10⁻⁶, tolerance 10⁻⁶.
    fn default() -> Self {
        Self {
            points: 5,
            scale: 1.0,
            step: 1e-6,
            tolerance: 1e-6,
            seed: 0,
        }
    }
}

/// What a passed check measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VjpReport {
    /// The worst relative error over every checked partial derivative.
    pub worst_relative_error: f64,
    /// How many partial derivatives (of the step and of the output) were compared.
    pub compared: usize,
}

/// The first disagreement a check found.
#[derive(Clone, Debug, PartialEq)]
pub struct VjpMismatch {
    /// What disagrees, e.g. `step_vjp: d/dx[2]` or "step_vjp does not add into gx".
    pub what: String,
    /// The random point (0-based).
    pub point: usize,
    pub analytic: f64,
    pub central: f64,
}

impl fmt::Display for VjpMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} at random point {}: analytic {:.9e}, central difference {:.9e}",
            self.what, self.point, self.analytic, self.central
        )
    }
}

impl std::error::Error for VjpMismatch {}

fn rel(a: f64, b: f64) -> f64 {
    let e = (a - b).abs() / (1.0 + a.abs().max(b.abs()));
    if e.is_nan() { f64::INFINITY } else { e }
}

/// Checks [`Plant::step_vjp`], [`Plant::output_vjp`] and the recorded variants of `plant`
/// against central differences (see the module doc).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let report = check_vjp(&exp.plant, &VjpCheck { points: 3, ..VjpCheck::default() })?;
/// assert!(report.compared > 0 && report.worst_relative_error < 1e-6);
/// # Ok(())
/// # }
/// ```
pub fn check_vjp<P: Plant>(plant: &P, settings: &VjpCheck) -> Result<VjpReport, VjpMismatch> {
    let (nx, nv, nr) = (
        plant.state_dim(),
        plant.controller_dim(),
        plant.reference_dim(),
    );
    let mut rng = Rng::seed_from_u64(settings.seed);
    let mut worst = 0.0f64;
    let mut compared = 0;
    let tol = settings.tolerance;
    let h = settings.step;
    for point in 0..settings.points {
        let mut rand =
            |n: usize, s: f64| -> Vec<f64> { (0..n).map(|_| s * rng.normal()).collect() };
        let s = settings.scale;
        let (x, v, d, r) = (rand(nx, s), rand(nv, s), rand(nr, s), rand(nr, s));
        let (cx, cv, cy) = (rand(nx, 1.0), rand(nv, 1.0), rand(nr, 1.0));
        let mismatch = |what: String, analytic: f64, central: f64| VjpMismatch {
            what,
            point,
            analytic,
            central,
        };
        let pairing = |x: &[f64], v: &[f64], d: &[f64]| {
            let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
            plant.step(x, v, d, &r, &mut xn, &mut vn);
            dot(&xn, &cx) + dot(&vn, &cv)
        };
        // The VJP adds: start from non-zero buffers and take the difference.
        let base = [0.5, -0.25, 0.125];
        let (mut gx, mut gv, mut gd) = (vec![base[0]; nx], vec![base[1]; nv], vec![base[2]; nr]);
        plant.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
        for (which, (name, len)) in [("x", nx), ("v", nv), ("δ", nr)].into_iter().enumerate() {
            for j in 0..len {
                let mut args = [x.clone(), v.clone(), d.clone()];
                args[which][j] += h;
                let fp = pairing(&args[0], &args[1], &args[2]);
                args[which][j] -= 2.0 * h;
                let fm = pairing(&args[0], &args[1], &args[2]);
                let central = (fp - fm) / (2.0 * h);
                let analytic = [&gx, &gv, &gd][which][j] - base[which];
                let e = rel(analytic, central);
                worst = worst.max(e);
                compared += 1;
                if e > tol {
                    return Err(mismatch(
                        format!("step_vjp: d⟨ḡ, (x⁺, v⁺)⟩/d{name}[{j}]"),
                        analytic,
                        central,
                    ));
                }
            }
        }
        // The recorded variants give the same values.
        let (mut xn, mut vn, mut xr, mut vr) =
            (vec![0.0; nx], vec![0.0; nv], vec![0.0; nx], vec![0.0; nv]);
        let mut record = vec![0.0; plant.record_len()];
        plant.step(&x, &v, &d, &r, &mut xn, &mut vn);
        plant.step_recorded(&x, &v, &d, &r, &mut xr, &mut vr, &mut record);
        for (i, (a, b)) in xn.iter().chain(&vn).zip(xr.iter().chain(&vr)).enumerate() {
            if rel(*a, *b) > tol {
                return Err(mismatch(
                    format!("step_recorded differs from step in output {i}"),
                    *b,
                    *a,
                ));
            }
        }
        let (mut hx, mut hv, mut hd) = (vec![base[0]; nx], vec![base[1]; nv], vec![base[2]; nr]);
        plant.step_vjp_recorded(&x, &v, &d, &r, &record, &cx, &cv, &mut hx, &mut hv, &mut hd);
        for (i, (a, b)) in gx
            .iter()
            .chain(&gv)
            .chain(&gd)
            .zip(hx.iter().chain(&hv).chain(&hd))
            .enumerate()
        {
            if rel(*a, *b) > tol {
                return Err(mismatch(
                    format!("step_vjp_recorded differs from step_vjp in cotangent {i}"),
                    *b,
                    *a,
                ));
            }
        }
        // The output map.
        let out = |x: &[f64]| {
            let mut y = vec![0.0; nr];
            plant.output(x, &mut y);
            dot(&y, &cy)
        };
        let mut gxo = vec![base[0]; nx];
        plant.output_vjp(&x, &cy, &mut gxo);
        for j in 0..nx {
            let mut xp = x.clone();
            xp[j] += h;
            let fp = out(&xp);
            xp[j] -= 2.0 * h;
            let fm = out(&xp);
            let central = (fp - fm) / (2.0 * h);
            let analytic = gxo[j] - base[0];
            let e = rel(analytic, central);
            worst = worst.max(e);
            compared += 1;
            if e > tol {
                return Err(mismatch(
                    format!("output_vjp: d⟨ḡ, y⟩/dx[{j}]"),
                    analytic,
                    central,
                ));
            }
        }
        // The lockstep forms give each lane the bits of the per-rollout methods.
        if let Err((what, lockstep, alone)) = check_lanes(plant, [&x, &v, &d, &r], [&cx, &cv, &cy])
        {
            return Err(mismatch(what, lockstep, alone));
        }
    }
    Ok(VjpReport {
        worst_relative_error: worst,
        compared,
    })
}

/// Runs the lockstep forms on 4 lanes (lane q at the point scaled by 1 + q/4) and compares
/// every lane, bit for bit, with the per-rollout methods: the first difference as (what,
/// lockstep value, per-rollout value).
fn check_lanes<P: Plant>(
    plant: &P,
    point: [&[f64]; 4],
    cot: [&[f64]; 3],
) -> Result<(), (String, f64, f64)> {
    const L: usize = 4;
    let (nx, nv, nr, nrec) = (
        plant.state_dim(),
        plant.controller_dim(),
        plant.reference_dim(),
        plant.record_len(),
    );
    let spread = |v: &[f64]| -> Vec<Lane<L>> {
        v.iter()
            .map(|&a| std::array::from_fn(|q| a * (1.0 + q as f64 / 4.0)))
            .collect()
    };
    let fill = |n: usize, a: f64| vec![[a; L]; n];
    let [x, v, d, r] = point.map(spread);
    let [cx, cv, cy] = cot.map(spread);
    let (mut xn, mut vn, mut rec) = (fill(nx, 0.0), fill(nv, 0.0), fill(nrec, 0.0));
    plant.step_lanes(&x, &v, &d, &r, &mut xn, &mut vn, &mut rec);
    let (mut gx, mut gv, mut gd) = (fill(nx, 0.5), fill(nv, -0.25), fill(nr, 0.125));
    plant.step_vjp_lanes(&x, &v, &d, &r, &rec, &cx, &cv, &mut gx, &mut gv, &mut gd);
    let mut y = fill(nr, 0.0);
    plant.output_lanes(&x, &mut y);
    let mut gxo = fill(nx, 0.5);
    plant.output_vjp_lanes(&x, &cy, &mut gxo);
    let lane = |src: &[Lane<L>], q: usize| {
        let mut out = vec![0.0; src.len()];
        get_lane(&mut out, src, q);
        out
    };
    for q in 0..L {
        let [xq, vq, dq, rq, cxq, cvq, cyq] = [&x, &v, &d, &r, &cx, &cv, &cy].map(|a| lane(a, q));
        let (mut xn1, mut vn1, mut rec1) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nrec]);
        plant.step_recorded(&xq, &vq, &dq, &rq, &mut xn1, &mut vn1, &mut rec1);
        let (mut gx1, mut gv1, mut gd1) = (vec![0.5; nx], vec![-0.25; nv], vec![0.125; nr]);
        plant.step_vjp_recorded(
            &xq, &vq, &dq, &rq, &rec1, &cxq, &cvq, &mut gx1, &mut gv1, &mut gd1,
        );
        let mut y1 = vec![0.0; nr];
        plant.output(&xq, &mut y1);
        let mut gxo1 = vec![0.5; nx];
        plant.output_vjp(&xq, &cyq, &mut gxo1);
        let pairs: [(&str, &[Lane<L>], &[f64]); 8] = [
            ("step_lanes (x⁺)", &xn, &xn1),
            ("step_lanes (v⁺)", &vn, &vn1),
            ("step_lanes (record)", &rec, &rec1),
            ("step_vjp_lanes (x)", &gx, &gx1),
            ("step_vjp_lanes (v)", &gv, &gv1),
            ("step_vjp_lanes (δ)", &gd, &gd1),
            ("output_lanes", &y, &y1),
            ("output_vjp_lanes", &gxo, &gxo1),
        ];
        for (what, lockstep, alone) in pairs {
            for (i, (a, b)) in lane(lockstep, q).iter().zip(alone).enumerate() {
                if a.to_bits() != b.to_bits() {
                    return Err((
                        format!(
                            "{what}: lane {q} of 4 differs from the per-rollout method in \
                             component {i}"
                        ),
                        *a,
                        *b,
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::plant::{BuiltinPlant, Pendulums, Robots};

    /// x⁺ = x + h(−x + u) with u = −x − v⁺, tracked x; `wrong` flips a sign in the VJP,
    /// `off_lane` puts lane 2 of the lockstep step one ulp off.
    struct Lag {
        wrong: bool,
        off_lane: bool,
    }

    impl Plant for Lag {
        fn state_dim(&self) -> usize {
            1
        }
        fn controller_dim(&self) -> usize {
            1
        }
        fn reference_dim(&self) -> usize {
            1
        }
        fn tracked(&self) -> &[usize] {
            &[0]
        }
        fn velocities(&self) -> &[usize] {
            &[]
        }
        fn step(&self, x: &[f64], v: &[f64], d: &[f64], r: &[f64], xn: &mut [f64], vn: &mut [f64]) {
            vn[0] = v[0] + r[0] + d[0] - x[0];
            xn[0] = x[0] + 0.1 * (-2.0 * x[0] + 0.5 * vn[0] * vn[0]);
        }
        fn step_vjp(
            &self,
            x: &[f64],
            v: &[f64],
            d: &[f64],
            r: &[f64],
            gxn: &[f64],
            gvn: &[f64],
            gx: &mut [f64],
            gv: &mut [f64],
            gd: &mut [f64],
        ) {
            let vn = v[0] + r[0] + d[0] - x[0];
            let sign = if self.wrong { -1.0 } else { 1.0 };
            let g_vn = gvn[0] + gxn[0] * 0.1 * vn * sign;
            gx[0] += gxn[0] * (1.0 - 0.2) - g_vn;
            gv[0] += g_vn;
            gd[0] += g_vn;
        }
        fn step_lanes<const L: usize>(
            &self,
            x: &[Lane<L>],
            v: &[Lane<L>],
            d: &[Lane<L>],
            r: &[Lane<L>],
            xn: &mut [Lane<L>],
            vn: &mut [Lane<L>],
            rec: &mut [Lane<L>],
        ) {
            super::super::lanes::step_per_lane(self, x, v, d, r, xn, vn, rec);
            if self.off_lane && L > 2 {
                xn[0][2] = f64::from_bits(xn[0][2].to_bits() + 1);
            }
        }
    }

    #[test]
    fn a_correct_vjp_passes_and_a_wrong_one_is_named() {
        let report = check_vjp(
            &Lag {
                wrong: false,
                off_lane: false,
            },
            &VjpCheck::default(),
        )
        .unwrap();
        assert!(report.worst_relative_error < 1e-8, "{report:?}");
        assert_eq!(report.compared, 5 * (3 + 1));
        let e = check_vjp(
            &Lag {
                wrong: true,
                off_lane: false,
            },
            &VjpCheck::default(),
        )
        .unwrap_err();
        assert!(e.what.starts_with("step_vjp: d⟨ḡ, (x⁺, v⁺)⟩/dx[0]"), "{e}");
    }

    #[test]
    fn a_lockstep_form_that_differs_from_the_plant_by_one_ulp_is_named() {
        let e = check_vjp(
            &Lag {
                wrong: false,
                off_lane: true,
            },
            &VjpCheck::default(),
        )
        .unwrap_err();
        assert!(e.what.starts_with("step_lanes (x⁺): lane 2 of 4"), "{e}");
    }

    #[test]
    fn the_built_in_plants_pass() {
        for plant in [
            BuiltinPlant::Robots(Robots::paper(2)),
            BuiltinPlant::Robots(Robots::paper(3)),
            BuiltinPlant::Pendulum(Pendulums::with_default_gains(2).unwrap()),
        ] {
            let r = check_vjp(&plant, &VjpCheck::default()).unwrap();
            assert!(r.worst_relative_error < 1e-7, "{}: {r:?}", plant.kind());
        }
    }
}
