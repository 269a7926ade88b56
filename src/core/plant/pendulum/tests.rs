//! Tests of the pendulums: VJP, tracking over the stable set-point range, the placed poles
//! and every refusal.

use super::*;
use crate::core::rng::Rng;

/// Weak gains: poles exp(h·{−1, −1.5, −2}) about θ = 0 give k_p < 0 (gravity does part of
/// the work), so set-points far from hanging are unstable.
fn weak(links: usize) -> Pendulums {
    let phys = PendulumPhysics::DEFAULT;
    let poles = [-1.0, -1.5, -2.0].map(|s: f64| c64::new((s * phys.h).exp(), 0.0));
    Pendulums::new(links, phys, LinkGains::place(&phys, poles, 0.0).unwrap()).unwrap()
}

/// Parameter sets for the derivative tests.
fn variants() -> Vec<Pendulums> {
    let default = Pendulums::with_default_gains(3).unwrap();
    let heavy = default
        .with_physics(PendulumPhysics {
            mass: 1.7,
            length: 0.7,
            b: 1.5,
            ..PendulumPhysics::DEFAULT
        })
        .unwrap();
    let complex_poles = {
        let phys = PendulumPhysics {
            h: 0.02,
            b: 0.0,
            ..PendulumPhysics::DEFAULT
        };
        let (h, w) = (phys.h, 3.0);
        let poles = [
            c64::new(
                (-3.0 * h).exp() * (w * h).cos(),
                (-3.0 * h).exp() * (w * h).sin(),
            ),
            c64::new(
                (-3.0 * h).exp() * (w * h).cos(),
                -(-3.0 * h).exp() * (w * h).sin(),
            ),
            c64::new((-5.0 * h).exp(), 0.0),
        ];
        Pendulums::new(2, phys, LinkGains::place(&phys, poles, 1.0).unwrap()).unwrap()
    };
    vec![default, heavy, complex_poles, weak(1)]
}

fn simulate(plant: &Pendulums, x: &mut Vec<f64>, v: &mut Vec<f64>, r: &[f64], steps: usize) {
    let (mut xn, mut vn) = (vec![0.0; x.len()], vec![0.0; v.len()]);
    let zero = vec![0.0; r.len()];
    for _ in 0..steps {
        plant.step(x, v, &zero, r, &mut xn, &mut vn);
        std::mem::swap(x, &mut xn);
        std::mem::swap(v, &mut vn);
    }
}

#[test]
fn vjp_matches_central_differences() {
    let mut rng = Rng::seed_from_u64(9);
    for (set, plant) in variants().iter().enumerate() {
        let (nx, nv) = (plant.state_dim(), plant.controller_dim());
        for _ in 0..3 {
            let mut rand =
                |n: usize, s: f64| -> Vec<f64> { (0..n).map(|_| s * rng.normal()).collect() };
            let (x, v, d, r) = (rand(nx, 2.0), rand(nv, 1.0), rand(nv, 0.5), rand(nv, 1.0));
            let (cx, cv) = (rand(nx, 1.0), rand(nv, 1.0));
            let f = |x: &[f64], v: &[f64], d: &[f64]| {
                let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
                plant.step(x, v, d, &r, &mut xn, &mut vn);
                crate::core::linalg::dot(&xn, &cx) + crate::core::linalg::dot(&vn, &cv)
            };
            let (mut gx, mut gv, mut gd) = (vec![0.5; nx], vec![0.25; nv], vec![-1.0; nv]);
            plant.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
            let h = 1e-6;
            let mut worst: f64 = 0.0;
            for (which, len, base) in [(0, nx, 0.5), (1, nv, 0.25), (2, nv, -1.0)] {
                for j in 0..len {
                    let mut args = [x.clone(), v.clone(), d.clone()];
                    args[which][j] += h;
                    let fp = f(&args[0], &args[1], &args[2]);
                    args[which][j] -= 2.0 * h;
                    let fm = f(&args[0], &args[1], &args[2]);
                    let fd = (fp - fm) / (2.0 * h);
                    let an = [&gx, &gv, &gd][which][j] - base;
                    let rel = (fd - an).abs() / (1.0 + fd.abs());
                    worst = worst.max(rel);
                    assert!(rel < 1e-7, "set {set} arg{which}[{j}]: {fd} vs {an}");
                }
            }
            eprintln!("set {set}: worst relative FD error {worst:.2e}");
        }
    }
}

#[test]
fn recorded_step_and_vjp_give_the_same_bits() {
    let mut rng = Rng::seed_from_u64(4);
    for plant in variants() {
        let (nx, nv) = (plant.state_dim(), plant.controller_dim());
        let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| 2.0 * rng.normal()).collect() };
        let (x, v, d, r, cx, cv) = (rand(nx), rand(nv), rand(nv), rand(nv), rand(nx), rand(nv));
        let (mut xn, mut vn, mut xr, mut vr) =
            (vec![0.0; nx], vec![0.0; nv], vec![0.0; nx], vec![0.0; nv]);
        let mut rec = vec![0.0; plant.record_len()];
        plant.step(&x, &v, &d, &r, &mut xn, &mut vn);
        plant.step_recorded(&x, &v, &d, &r, &mut xr, &mut vr, &mut rec);
        assert_eq!((&xn, &vn), (&xr, &vr));
        let (mut gx, mut gv, mut gd) = (vec![0.1; nx], vec![0.2; nv], vec![0.3; nv]);
        let (mut hx, mut hv, mut hd) = (gx.clone(), gv.clone(), gd.clone());
        plant.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
        plant.step_vjp_recorded(&x, &v, &d, &r, &rec, &cx, &cv, &mut hx, &mut hv, &mut hd);
        assert_eq!((gx, gv, gd), (hx, hv, hd));
    }
}

#[test]
fn default_gains_track_every_setpoint() {
    let plant = Pendulums::with_default_gains(4).unwrap();
    let range = plant.stable_setpoint_range().unwrap();
    let g = plant.gains();
    eprintln!(
        "default gains kp {} kd {} ki {}: stable for |r| ≤ {} (worst radius {:.6}); ρ(0) = \
         {:.6}, ρ(π) = {:.6}",
        g.kp,
        g.kd,
        g.ki,
        range.max_abs,
        range.worst_radius,
        plant.spectral_radius_at(0.0).unwrap(),
        plant.spectral_radius_at(std::f64::consts::PI).unwrap()
    );
    assert_eq!(range.max_abs, std::f64::consts::PI);
    assert!(range.worst_radius < 0.99, "{range:?}");
    // Set-points from hanging to upright (and past it), from perturbed states.
    let mut rng = Rng::seed_from_u64(8);
    for r in [[0.0, 0.5, -1.5, 3.0], [3.1, -3.1, 2.0, -0.3]] {
        let mut x: Vec<f64> = (0..8).map(|_| 0.5 * rng.normal()).collect();
        let mut v: Vec<f64> = (0..4).map(|_| rng.normal()).collect();
        simulate(&plant, &mut x, &mut v, &r, 2500);
        for i in 0..4 {
            let e = (r[i] - x[2 * i]).abs();
            assert!(e < 1e-8, "r = {}: error {e}", r[i]);
            assert!(x[2 * i + 1].abs() < 1e-8);
            let eq = plant.equilibrium(r[i]);
            assert!(
                (v[i] - eq[2]).abs() < 1e-8 * (1.0 + eq[2].abs()),
                "v {} vs {}",
                v[i],
                eq[2]
            );
        }
    }
}

#[test]
fn weak_gains_track_only_within_the_stated_range() {
    let plant = weak(1);
    let range = plant.stable_setpoint_range().unwrap();
    let g = plant.gains();
    eprintln!(
        "weak gains kp {} kd {} ki {}: stable for |r| ≤ {} (worst radius {:.6})",
        g.kp, g.kd, g.ki, range.max_abs, range.worst_radius
    );
    assert!(range.max_abs > 0.5 && range.max_abs < 1.5, "{range:?}");
    assert!(plant.spectral_radius_at(0.999 * range.max_abs).unwrap() < 1.0);
    assert!(plant.spectral_radius_at(1.001 * range.max_abs).unwrap() >= 1.0);
    // Inside the range: tracked from a perturbed state.
    for r in [0.0, 0.6 * range.max_abs, -0.8 * range.max_abs] {
        let eq = plant.equilibrium(r);
        let mut x = vec![eq[0] + 0.05, -0.1];
        let mut v = vec![eq[2] + 0.02];
        simulate(&plant, &mut x, &mut v, &[r], 20000);
        assert!(
            (r - x[0]).abs() < 1e-8,
            "r = {r}: error {}",
            (r - x[0]).abs()
        );
    }
    // Beyond it: the equilibrium repels a small perturbation.
    let r = 1.1 * range.max_abs;
    let eq = plant.equilibrium(r);
    let mut x = vec![eq[0] + 1e-6, 0.0];
    let mut v = vec![eq[2]];
    simulate(&plant, &mut x, &mut v, &[r], 20000);
    assert!((r - x[0]).abs() > 1e-3, "r = {r}: still at {}", x[0]);
    // The configuration check says so.
    assert!(plant.check_setpoints(0.5 * range.max_abs).is_ok());
    let e = plant.check_setpoints(r).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Unstable);
    assert!(
        e.message
            .contains("locally stable equilibrium only for |r| ≤"),
        "{e}"
    );
}

#[test]
fn placed_poles_are_those_of_the_simulated_loop() {
    // Numerical Jacobian of the nonlinear step at the equilibrium of the design set-point.
    let plant = &variants()[2];
    let about = 1.0;
    let phys = plant.physics();
    let (h, w) = (phys.h, 3.0);
    let want = [
        c64::new(
            (-3.0 * h).exp() * (w * h).cos(),
            (-3.0 * h).exp() * (w * h).sin(),
        ),
        c64::new((-5.0 * h).exp(), 0.0),
    ];
    let eq = plant.equilibrium(about);
    let base = [eq[0], eq[1], eq[0], eq[1]];
    let vb = [eq[2], eq[2]];
    let f = |x: &[f64], v: &[f64]| {
        let (mut xn, mut vn) = ([0.0; 4], [0.0; 2]);
        plant.step(x, v, &[0.0; 2], &[about; 2], &mut xn, &mut vn);
        [xn[0], xn[1], vn[0]]
    };
    // The equilibrium is a fixed point.
    let at = f(&base, &vb);
    assert!((at[0] - eq[0]).abs() < 1e-12 && at[1].abs() < 1e-12 && (at[2] - eq[2]).abs() < 1e-12);
    let mut jac = Matrix::zeros(3, 3);
    let d = 1e-6;
    for j in 0..3 {
        let (mut xp, mut vp, mut xm, mut vm) = (base, vb, base, vb);
        if j < 2 {
            xp[j] += d;
            xm[j] -= d;
        } else {
            vp[0] += d;
            vm[0] -= d;
        }
        let (fp, fm) = (f(&xp, &vp), f(&xm, &vm));
        for i in 0..3 {
            jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * d);
        }
    }
    let ev = jac.to_faer().eigenvalues().unwrap();
    for z in want {
        let dist = ev
            .iter()
            .map(|e| (e - z).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            dist < 1e-6,
            "pole {z}: nearest eigenvalue {dist} away ({ev:?})"
        );
    }
    let lin = plant.linearisation_at(about);
    let diff = (0..9)
        .map(|k| (lin[(k / 3, k % 3)] - jac[(k / 3, k % 3)]).abs())
        .fold(0.0, f64::max);
    assert!(
        diff < 1e-8,
        "linearisation differs from the Jacobian by {diff}"
    );
}

#[test]
fn bad_specifications_are_refused() {
    let phys = PendulumPhysics::DEFAULT;
    let good = Pendulums::with_default_gains(1).unwrap().gains();
    let e = Pendulums::new(0, phys, good).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Shape);
    let e = Pendulums::new(
        1,
        PendulumPhysics {
            length: 0.0,
            ..phys
        },
        good,
    )
    .unwrap_err();
    assert!(e.message.contains("length must be positive"), "{e}");
    let e = Pendulums::new(
        1,
        PendulumPhysics {
            b: f64::NAN,
            ..phys
        },
        good,
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::NonFinite);
    // Integral gain of the wrong sign: unstable.
    let e = Pendulums::new(
        1,
        phys,
        LinkGains {
            ki: -good.ki,
            ..good
        },
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Unstable);
    assert!(
        e.message
            .contains("not Schur stable even at the hanging set-point"),
        "{e}"
    );
    let e = Pendulums::new(
        1,
        phys,
        LinkGains {
            kd: f64::INFINITY,
            ..good
        },
    )
    .unwrap_err();
    assert!(e.message.contains("k_d is not finite"), "{e}");
}
