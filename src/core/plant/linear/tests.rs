//! Tests of the linear plant: its VJP, tracking, the designs, and every refusal.

use super::design::*;
use super::*;
use crate::core::linalg::frobenius;
use crate::core::plant::Robots;
use crate::core::rng::Rng;

fn rand_matrix(rng: &mut Rng, rows: usize, cols: usize, scale: f64) -> Matrix {
    Matrix::from_fn(rows, cols, |_, _| scale * rng.normal())
}

fn rand_vec(rng: &mut Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.normal()).collect()
}

/// A mass–spring–damper chain of `masses` bodies (explicit Euler, step h), forces on the
/// first `m` of them: state [positions; velocities].
fn chain(masses: usize, m: usize, h: f64) -> (Matrix, Matrix) {
    let n = 2 * masses;
    let mut a = Matrix::identity(n);
    for i in 0..masses {
        a[(i, masses + i)] = h;
        // spring to the left neighbour (or the wall) and to the right one
        a[(masses + i, i)] -= h * if i + 1 < masses { 2.0 } else { 1.0 };
        if i > 0 {
            a[(masses + i, i - 1)] += h;
        }
        if i + 1 < masses {
            a[(masses + i, i + 1)] += h;
        }
        a[(masses + i, masses + i)] -= h * 0.3;
    }
    let b = Matrix::from_fn(n, m, |i, j| if i == masses + j { h } else { 0.0 });
    (a, b)
}

fn selector(rows: &[usize], n: usize) -> Matrix {
    Matrix::from_fn(rows.len(), n, |i, j| if rows[i] == j { 1.0 } else { 0.0 })
}

/// Test plants: (name, plant). Several sizes, selector and general C, LQR and placement.
fn plants() -> Vec<(&'static str, LinearPlant)> {
    let mut rng = Rng::seed_from_u64(11);
    let mut out = Vec::new();
    // Chain of 2 masses, 2 forces, track both positions (selector C), LQR.
    let (a, b) = chain(2, 2, 0.05);
    let c = selector(&[0, 1], 4);
    let (p, _) = LinearPlant::lqr(
        &a,
        &b,
        &c,
        &Matrix::identity(6),
        &Matrix::identity(2),
        &[2, 3],
    )
    .unwrap();
    out.push(("chain2 selector lqr", p));
    // Chain of 3 masses, 3 forces, 2 general outputs, LQR with a weighted Q.
    let (a, b) = chain(3, 3, 0.05);
    let c = rand_matrix(&mut rng, 2, 6, 1.0);
    let q = Matrix::from_fn(8, 8, |i, j| if i == j { 1.0 + i as f64 } else { 0.0 });
    let (p, _) = LinearPlant::lqr(&a, &b, &c, &q, &Matrix::identity(3), &[3, 4, 5]).unwrap();
    out.push(("chain3 general lqr", p));
    // A random unstable plant, 5 states, 3 inputs, 3 general outputs.
    let a = rand_matrix(&mut rng, 5, 5, 0.6);
    let b = rand_matrix(&mut rng, 5, 3, 1.0);
    let c = rand_matrix(&mut rng, 3, 5, 1.0);
    let (p, _) =
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(8), &Matrix::identity(3), &[]).unwrap();
    out.push(("random 5x3x3 lqr", p));
    // Single mass, one force, track the position, placed poles (a complex pair).
    let (a, b) = chain(1, 1, 0.05);
    let c = selector(&[0], 2);
    let poles = [
        c64::new(0.9, 0.05),
        c64::new(0.9, -0.05),
        c64::new(0.85, 0.0),
    ];
    out.push((
        "mass placed",
        LinearPlant::place(&a, &b, &c, &poles, &[1]).unwrap(),
    ));
    out
}

/// Columns of the step map on (x, v) (δ = r = 0), by unit inputs through `step`.
fn simulated_jacobian(plant: &LinearPlant) -> Matrix {
    let (n, _, p) = plant.dims();
    let mut jac = Matrix::zeros(n + p, n + p);
    for j in 0..n + p {
        let mut z = vec![0.0; n + p];
        z[j] = 1.0;
        let (mut xn, mut vn) = (vec![0.0; n], vec![0.0; p]);
        plant.step(
            &z[..n],
            &z[n..],
            &vec![0.0; p],
            &vec![0.0; p],
            &mut xn,
            &mut vn,
        );
        for i in 0..n {
            jac[(i, j)] = xn[i];
        }
        for i in 0..p {
            jac[(n + i, j)] = vn[i];
        }
    }
    jac
}

/// Coefficients c₀ … c_N of det(zI − M) (Faddeev–LeVerrier).
fn char_poly(m: &Matrix) -> Vec<f64> {
    let nn = m.rows();
    let mut c = vec![0.0; nn + 1];
    c[nn] = 1.0;
    let mut mk = Matrix::zeros(nn, nn);
    for k in 1..=nn {
        let mut next = m.matmul(&mk);
        for i in 0..nn {
            next[(i, i)] += c[nn + 1 - k];
        }
        mk = next;
        let amk = m.matmul(&mk);
        c[nn - k] = -(0..nn).map(|i| amk[(i, i)]).sum::<f64>() / k as f64;
    }
    c
}

/// |p(z)| / Σ |cₖ| |z|ᵏ.
fn rel_poly_at(c: &[f64], z: c64) -> f64 {
    let (mut val, mut scale, mut pow) = (c64::new(0.0, 0.0), 0.0, c64::new(1.0, 0.0));
    for &ck in c {
        val += pow * ck;
        scale += ck.abs() * pow.norm();
        pow *= z;
    }
    val.norm() / scale
}

#[test]
fn vjp_matches_central_differences() {
    for (name, plant) in plants() {
        let (n, _, p) = plant.dims();
        let mut rng = Rng::seed_from_u64(3);
        for _ in 0..3 {
            let (x, v, d, r) = (
                rand_vec(&mut rng, n),
                rand_vec(&mut rng, p),
                rand_vec(&mut rng, p),
                rand_vec(&mut rng, p),
            );
            let (cx, cv) = (rand_vec(&mut rng, n), rand_vec(&mut rng, p));
            let f = |x: &[f64], v: &[f64], d: &[f64]| {
                let (mut xn, mut vn) = (vec![0.0; n], vec![0.0; p]);
                plant.step(x, v, d, &r, &mut xn, &mut vn);
                crate::core::linalg::dot(&xn, &cx) + crate::core::linalg::dot(&vn, &cv)
            };
            // Cotangents are added to what is there.
            let (mut gx, mut gv, mut gd) = (vec![0.5; n], vec![0.25; p], vec![-1.0; p]);
            plant.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
            let h = 1e-6;
            let mut worst: f64 = 0.0;
            for (which, len, base) in [(0, n, 0.5), (1, p, 0.25), (2, p, -1.0)] {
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
                    assert!(rel < 1e-7, "{name} arg{which}[{j}]: {fd} vs {an}");
                }
            }
            // Output map and its VJP.
            let cy = rand_vec(&mut rng, p);
            let mut gxo = vec![0.0; n];
            plant.output_vjp(&x, &cy, &mut gxo);
            for j in 0..n {
                let mut y = vec![0.0; p];
                let mut xp = x.clone();
                xp[j] += h;
                plant.output(&xp, &mut y);
                let fp = crate::core::linalg::dot(&y, &cy);
                xp[j] -= 2.0 * h;
                plant.output(&xp, &mut y);
                let fm = crate::core::linalg::dot(&y, &cy);
                let fd = (fp - fm) / (2.0 * h);
                assert!(
                    (fd - gxo[j]).abs() < 1e-7 * (1.0 + fd.abs()),
                    "{name} output x[{j}]: {fd} vs {}",
                    gxo[j]
                );
            }
            eprintln!("{name}: worst relative FD error {worst:.2e}");
        }
    }
}

#[test]
fn base_loop_tracks_a_constant_reference() {
    for (name, plant) in plants() {
        let (n, _, p) = plant.dims();
        let mut rng = Rng::seed_from_u64(5);
        let r = rand_vec(&mut rng, p);
        let mut x: Vec<f64> = rand_vec(&mut rng, n);
        let mut v = rand_vec(&mut rng, p);
        let (mut xn, mut vn) = (vec![0.0; n], vec![0.0; p]);
        let zero = vec![0.0; p];
        let steps = 3000;
        for _ in 0..steps {
            plant.step(&x, &v, &zero, &r, &mut xn, &mut vn);
            std::mem::swap(&mut x, &mut xn);
            std::mem::swap(&mut v, &mut vn);
        }
        let mut y = vec![0.0; p];
        plant.output(&x, &mut y);
        let e = (0..p).map(|i| (r[i] - y[i]).abs()).fold(0.0, f64::max);
        eprintln!(
            "{name}: spectral radius {:.4}, |r − C x| after {steps} steps {e:.2e}",
            plant.spectral_radius()
        );
        assert!(e < 1e-8, "{name}: tracking error {e}");
    }
}

#[test]
fn lqr_solves_the_dare_and_is_the_simulated_loop() {
    for (name, plant) in plants().into_iter().filter(|(n, _)| n.contains("lqr")) {
        let (n, m, p) = plant.dims();
        let (a_aug, b_aug) = augmented_model(plant.a(), plant.b(), plant.c());
        let q = if name.contains("chain3") {
            Matrix::from_fn(8, 8, |i, j| if i == j { 1.0 + i as f64 } else { 0.0 })
        } else {
            Matrix::identity(n + p)
        };
        let r = Matrix::identity(m);
        let sol = solve_dare(&a_aug, &b_aug, &q, &r).unwrap();
        let res = dare_residual(&a_aug, &b_aug, &q, &r, &sol.x);
        eprintln!(
            "{name}: DARE relative residual {res:.2e} after {} doubling steps",
            sol.iterations
        );
        assert!(res < 1e-10, "{name}: residual {res}");
        assert_eq!(res, sol.residual);
        // The loop as simulated is A_aug − B_aug · gain.
        let jac = simulated_jacobian(&plant);
        let want = lin(&a_aug, 1.0, &b_aug.matmul(&sol.gain), -1.0);
        let diff = frobenius(&lin(&jac, 1.0, &want, -1.0)) / frobenius(&want);
        assert!(diff < 1e-13, "{name}: simulated loop differs by {diff}");
        assert_eq!(plant.closed_loop().shape(), jac.shape());
        let diff = frobenius(&lin(&plant.closed_loop(), 1.0, &jac, -1.0)) / frobenius(&jac);
        assert!(diff < 1e-13, "{name}: closed_loop() differs by {diff}");
    }
}

#[test]
fn lqr_without_a_weight_on_the_integrator_is_refused() {
    // Q = 0: the integrator's eigenvalue 1 is unobservable in the cost, so the DARE has
    // no stabilising solution.
    let (a, b) = chain(1, 1, 0.05);
    let c = selector(&[0], 2);
    let e =
        LinearPlant::lqr(&a, &b, &c, &Matrix::zeros(3, 3), &Matrix::identity(1), &[]).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Design, "{e}");
    assert!(e.message.contains("detectable"), "{e}");
}

#[test]
fn dare_solution_is_the_limit_of_the_riccati_recursion() {
    // Independent check: value iteration Xₖ₊₁ = Aᵀ Xₖ A − … + Q from X₀ = Q converges to
    // the stabilising solution for a stabilisable, detectable pair.
    let (a, b) = chain(2, 1, 0.1);
    let c = selector(&[0], 4);
    let (a_aug, b_aug) = augmented_model(&a, &b, &c);
    let q = Matrix::identity(5);
    let r = Matrix::from_fn(1, 1, |_, _| 0.5);
    let sol = solve_dare(&a_aug, &b_aug, &q, &r).unwrap();
    let mut x = q.clone();
    for _ in 0..20000 {
        let xb = x.matmul(&b_aug);
        let s = r[(0, 0)] + b_aug.transpose().matmul(&xb)[(0, 0)];
        let xa = x.matmul(&a_aug);
        let atxa = a_aug.transpose().matmul(&xa);
        let bxa = b_aug.transpose().matmul(&xa);
        let atxb = a_aug.transpose().matmul(&xb);
        x = Matrix::from_fn(5, 5, |i, j| {
            atxa[(i, j)] - atxb[(i, 0)] * bxa[(0, j)] / s + q[(i, j)]
        });
    }
    let diff = frobenius(&lin(&x, 1.0, &sol.x, -1.0)) / frobenius(&sol.x);
    assert!(diff < 1e-9, "value iteration differs by {diff}");
    assert!(sol.residual < 1e-10, "{}", sol.residual);
}

#[test]
fn placed_poles_are_those_of_the_simulated_loop() {
    let cases: Vec<(usize, Vec<c64>)> = vec![
        (
            1,
            vec![
                c64::new(0.9, 0.05),
                c64::new(0.9, -0.05),
                c64::new(0.85, 0.0),
            ],
        ),
        (
            2,
            vec![
                c64::new(0.95, 0.0),
                c64::new(0.9, 0.0),
                c64::new(0.8, 0.1),
                c64::new(0.8, -0.1),
                c64::new(0.7, 0.0),
            ],
        ),
    ];
    for (masses, poles) in cases {
        let (a, b) = chain(masses, 1, 0.05);
        let c = selector(&[0], 2 * masses);
        let plant = LinearPlant::place(&a, &b, &c, &poles, &[]).unwrap();
        let jac = simulated_jacobian(&plant);
        let cp = char_poly(&jac);
        for &z in &poles {
            let rel = rel_poly_at(&cp, z);
            eprintln!("{masses} masses, pole {z}: relative |det(zI − M)| {rel:.2e}");
            assert!(rel < 1e-9, "pole {z}: {rel}");
        }
        // And faer's eigenvalues of the simulated loop match them.
        let mut ev = jac.to_faer().eigenvalues().unwrap();
        for &z in &poles {
            let (i, d) = ev
                .iter()
                .enumerate()
                .map(|(i, e)| (i, (e - z).norm()))
                .fold((0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b });
            assert!(d < 1e-6, "pole {z}: nearest eigenvalue at {d}");
            ev.remove(i);
        }
    }
}

#[test]
fn pole_placement_needs_one_input_and_conjugate_pairs() {
    let (a, b) = chain(1, 1, 0.05);
    let c = selector(&[0], 2);
    let e =
        LinearPlant::place(&a, &b, &c, &[c64::new(0.9, 0.1), c64::new(0.9, 0.0)], &[]).unwrap_err();
    assert!(e.message.contains("needs n + p = 3 poles"), "{e}");
    let e = LinearPlant::place(
        &a,
        &b,
        &c,
        &[c64::new(0.9, 0.1), c64::new(0.9, 0.0), c64::new(0.8, 0.0)],
        &[],
    )
    .unwrap_err();
    assert!(e.message.contains("complex-conjugate pairs"), "{e}");
    // Poles outside the unit circle: placed, then refused as unstable.
    let e = LinearPlant::place(
        &a,
        &b,
        &c,
        &[c64::new(1.2, 0.0), c64::new(0.9, 0.0), c64::new(0.8, 0.0)],
        &[],
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Unstable, "{e}");
    assert!(e.message.contains("spectral radius 1.2"), "{e}");
    let (a2, b2) = chain(2, 2, 0.05);
    let e = LinearPlant::place(&a2, &b2, &selector(&[0], 4), &[c64::new(0.5, 0.0); 5], &[])
        .unwrap_err();
    assert!(e.message.contains("single input (m = 1)"), "{e}");
}

#[test]
fn unstable_loops_are_refused_with_the_spectral_radius() {
    let scalar = |v: f64| Matrix::from_fn(1, 1, |_, _| v);
    let e = LinearPlant::new(
        &scalar(1.1),
        &scalar(1.0),
        &scalar(1.0),
        &scalar(0.0),
        &scalar(0.0),
        &[],
    )
    .unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Unstable);
    assert!(
        e.message.contains("not Schur stable") && e.message.contains("spectral radius 1.100000"),
        "{e}"
    );
    // The same plant with stabilising gains is accepted: M = [[1.1 − k + kᵢ, −kᵢ], [−1, 1]].
    let plant = LinearPlant::new(
        &scalar(1.1),
        &scalar(1.0),
        &scalar(1.0),
        &scalar(0.9),
        &scalar(-0.2),
        &[],
    )
    .unwrap();
    assert!(plant.spectral_radius() < 1.0);
}

#[test]
fn untrackable_outputs_are_refused_with_the_reason() {
    // Double integrator tracking its velocity: a constant non-zero velocity has no
    // equilibrium.
    let h = 0.1;
    let a = Matrix::from_row_major(2, 2, vec![1.0, h, 0.0, 1.0]);
    let b = Matrix::from_row_major(2, 1, vec![0.0, h]);
    let c = Matrix::from_row_major(1, 2, vec![0.0, 1.0]);
    let k = Matrix::from_row_major(1, 2, vec![1.0, 1.0]);
    let k_i = Matrix::from_row_major(1, 1, vec![-0.1]);
    let e = LinearPlant::new(&a, &b, &c, &k, &k_i, &[]).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Untrackable);
    assert!(
        e.message.contains("C is not trackable")
            && e.message
                .contains("rank [[A − I, B], [C, 0]] = 2 < n + p = 3")
            && e.message.contains("zero steady-state error"),
        "{e}"
    );
    let e =
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(3), &Matrix::identity(1), &[]).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Untrackable, "{e}");
    let poles = [c64::new(0.5, 0.0); 3];
    let e = LinearPlant::place(&a, &b, &c, &poles, &[]).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Untrackable, "{e}");
    // More outputs than inputs.
    let c2 = Matrix::identity(2);
    let e =
        LinearPlant::lqr(&a, &b, &c2, &Matrix::identity(4), &Matrix::identity(1), &[]).unwrap_err();
    assert_eq!(e.kind, PlantErrorKind::Untrackable);
    assert!(
        e.message
            .contains("p = 2 tracked outputs but only m = 1 inputs"),
        "{e}"
    );
    // The position is trackable.
    let c3 = Matrix::from_row_major(1, 2, vec![1.0, 0.0]);
    assert!(check_trackable(&a, &b, &c3).is_ok());
}

#[test]
fn mis_sized_and_non_finite_matrices_are_refused() {
    let (a, b) = chain(1, 1, 0.05);
    let c = selector(&[0], 2);
    let k = Matrix::zeros(1, 2);
    let k_i = Matrix::zeros(1, 1);
    let check = |r: Result<LinearPlant, PlantError>, kind: PlantErrorKind, text: &str| {
        let e = r.unwrap_err();
        assert_eq!(e.kind, kind, "{e}");
        assert!(e.message.contains(text), "{e} (wanted {text})");
    };
    use PlantErrorKind::{NonFinite, Shape};
    check(
        LinearPlant::new(&Matrix::zeros(2, 3), &b, &c, &k, &k_i, &[]),
        Shape,
        "A is 2 × 3 but must be square",
    );
    check(
        LinearPlant::new(&a, &Matrix::zeros(3, 1), &c, &k, &k_i, &[]),
        Shape,
        "B is 3 × 1 but must be n × m = 2 × m",
    );
    check(
        LinearPlant::new(&a, &b, &Matrix::zeros(1, 3), &k, &k_i, &[]),
        Shape,
        "C is 1 × 3 but must be p × n = p × 2",
    );
    check(
        LinearPlant::new(&a, &b, &c, &Matrix::zeros(2, 2), &k_i, &[]),
        Shape,
        "K is 2 × 2 but must be m × n = 1 × 2",
    );
    check(
        LinearPlant::new(&a, &b, &c, &k, &Matrix::zeros(1, 2), &[]),
        Shape,
        "K_i is 1 × 2 but must be m × p = 1 × 1",
    );
    check(
        LinearPlant::new(&a, &b, &c, &k, &k_i, &[2]),
        Shape,
        "velocity component 2 is out of range",
    );
    check(
        LinearPlant::new(&a, &b, &c, &k, &k_i, &[1, 1]),
        Shape,
        "listed twice",
    );
    let mut bad = a.clone();
    bad[(1, 0)] = f64::NAN;
    check(
        LinearPlant::new(&bad, &b, &c, &k, &k_i, &[]),
        NonFinite,
        "A[1][0] is not finite",
    );
    check(
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(2), &Matrix::identity(1), &[])
            .map(|(p, _)| p),
        Shape,
        "Q is 2 × 2 but must be 3 × 3",
    );
    check(
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(3), &Matrix::identity(2), &[])
            .map(|(p, _)| p),
        Shape,
        "R is 2 × 2 but must be m × m = 1 × 1",
    );
    let mut r_bad = Matrix::identity(1);
    r_bad[(0, 0)] = -1.0;
    check(
        LinearPlant::lqr(&a, &b, &c, &Matrix::identity(3), &r_bad, &[]).map(|(p, _)| p),
        PlantErrorKind::Design,
        "R must be positive definite",
    );
    let mut q_bad = Matrix::identity(3);
    q_bad[(0, 0)] = -1.0;
    check(
        LinearPlant::lqr(&a, &b, &c, &q_bad, &Matrix::identity(1), &[]).map(|(p, _)| p),
        PlantErrorKind::Design,
        "Q must be positive semi-definite",
    );
}

#[test]
fn outputs_of_selections_and_general_c() {
    let all = plants();
    let sel = &all[0].1;
    assert!(sel.output_is_selection());
    assert_eq!(sel.tracked(), &[0, 1]);
    let general = &all[1].1;
    assert!(!general.output_is_selection());
    assert!(general.tracked().is_empty());
    // The selection's output is the gather, bit for bit.
    let x = [0.3, -1.7, 2.5, 0.1];
    let mut y = [0.0; 2];
    sel.output(&x, &mut y);
    assert_eq!(y, [0.3, -1.7]);
    // The robots' default output is their gather of tracked components, and its VJP the
    // scatter.
    let robots = Robots::paper(2);
    let xr: Vec<f64> = (0..8).map(|i| i as f64 * 0.37 - 1.0).collect();
    let mut yr = vec![0.0; 4];
    robots.output(&xr, &mut yr);
    let want: Vec<f64> = robots.tracked().iter().map(|&i| xr[i]).collect();
    assert_eq!(yr, want);
    let mut gx = vec![1.0; 8];
    robots.output_vjp(&xr, &[1.0, 2.0, 3.0, 4.0], &mut gx);
    assert_eq!(gx, [2.0, 3.0, 1.0, 1.0, 4.0, 5.0, 1.0, 1.0]);
}
