//! The bounds against H∞ sweeps, linearisations and simulations, and the verification
//! against certificates it must refuse.

use super::*;
use crate::core::linalg::{Matrix, spectral_radius};
use crate::core::plant::{RobotPhysics, Robots};
use crate::core::rng::Rng;

fn paper_map(b2: f64) -> LurieSystem {
    Robots::paper(2)
        .with_physics(RobotPhysics {
            b2,
            ..RobotPhysics::PAPER
        })
        .lurie_plant_map()
}

fn sweep(sys: &LurieSystem, sigma: f64) -> (f64, f64) {
    let s = vec![sigma; sys.slopes.len()];
    let (a, b, c, d) = sys.linearised(&s);
    hinf_norm_sweep(&a, &b, &c, &d, 2000)
}

#[test]
fn scalar_system_bound_is_its_hinf_norm() {
    // x⁺ = 0.5 x + u, y = x: |G(e^{iω})| = 1 / |e^{iω} − 0.5|, largest at ω = 0: 2.
    let one = |v: f64| Matrix::from_row_major(1, 1, vec![v]);
    let sys = LurieSystem::linear(one(0.5), one(1.0), one(1.0), one(0.0));
    let (peak, w) = hinf_norm_sweep(&sys.a, &sys.b_u, &sys.c_y, &sys.d_yu, 200);
    assert!(
        (peak - 2.0).abs() < 1e-12 && w.abs() < 1e-9,
        "{peak} at {w}"
    );
    let bound = incremental_gain_bound(&sys).unwrap();
    assert!(
        bound.gamma >= 2.0 && bound.gamma < 2.0 * (1.0 + 1e-6),
        "{bound:?}"
    );
}

#[test]
fn linear_robots_bound_matches_the_hinf_norm() {
    let sys = paper_map(0.0);
    assert_eq!(sys.slopes.len(), 0);
    let (peak, w) = hinf_norm_sweep(&sys.a, &sys.b_u, &sys.c_y, &sys.d_yu, 4000);
    let bound = incremental_gain_bound(&sys).unwrap();
    eprintln!(
        "b2 = 0: H∞ sweep {peak:.9} at ω = {w:.6}; certified {:.9} (solver {:.9}, raise {:e}, margin {:.3e}, floor {:.3e}, {} its, {:.3} s)",
        bound.gamma,
        bound.solver_gamma,
        bound.gamma_sq_raise,
        bound.verified_margin,
        bound.rounding_floor,
        bound.iterations,
        bound.total_seconds
    );
    let rel = (bound.gamma - peak) / peak;
    assert!(rel >= -1e-9, "bound below the sweep: {rel:e}");
    assert!(rel <= 1e-5, "bound above the sweep by {rel:e}");
}

/// ‖Δy‖/‖Δu‖ of the nonlinear map for u¹ = 0 and u² a small sinusoid at ω along the
/// top right-singular vector of the slope-1 linearisation there.
fn empirical_ratio(sys: &LurieSystem, amplitude: f64, steps: usize) -> f64 {
    let ones = vec![1.0; sys.slopes.len()];
    let (_, _, u2) = peak_sinusoid(sys, &ones, steps, amplitude).unwrap();
    let m = sys.b_u.cols();
    let u1 = vec![vec![0.0; m]; steps];
    let (y1, y2) = (
        sys.simulate(&u1, |_, z| z.tanh()),
        sys.simulate(&u2, |_, z| z.tanh()),
    );
    let num: f64 = y1
        .iter()
        .zip(&y2)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)))
        .sum();
    let den: f64 = u2.iter().flatten().map(|x| x * x).sum();
    (num / den).sqrt()
}

#[test]
fn nonlinear_robots_bound_dominates_linearisations_and_simulation() {
    for b2 in [0.1, 0.13] {
        let sys = paper_map(b2);
        let bound = incremental_gain_bound(&sys).unwrap();
        let sweeps: Vec<(f64, f64)> = [0.0, 0.5, 1.0].iter().map(|&s| sweep(&sys, s)).collect();
        // Small inputs see tanh' ≈ 1; large ones saturate it (slope → 0).
        let ratio = empirical_ratio(&sys, 1e-3, 8000);
        let ratio_large = empirical_ratio(&sys, 3.0, 8000);
        eprintln!(
            "b2 = {b2}: certified {:.6} (solver {:.6}, raise {:e}, margin SDP {}, margin {:.3e}, floor {:.3e}, {} its in {} solves, solver {:.3} s, total {:.3} s); sweeps σ=0 {:.6}@{:.4}, σ=0.5 {:.6}@{:.4}, σ=1 {:.6}@{:.4}; simulated {ratio:.6} (amplitude 1e-3), {ratio_large:.6} (amplitude 3); status {}; λ = {:?}",
            bound.gamma,
            bound.solver_gamma,
            bound.gamma_sq_raise,
            bound.margin_sdp_used,
            bound.verified_margin,
            bound.rounding_floor,
            bound.iterations,
            bound.solves,
            bound.solver_seconds,
            bound.total_seconds,
            sweeps[0].0,
            sweeps[0].1,
            sweeps[1].0,
            sweeps[1].1,
            sweeps[2].0,
            sweeps[2].1,
            bound.solver_status,
            bound.lambda
        );
        for (s, (g, _)) in [0.0, 0.5, 1.0].iter().zip(&sweeps) {
            assert!(
                bound.gamma >= *g,
                "b2 {b2}: bound {} < sweep {g} at slope {s}",
                bound.gamma
            );
        }
        assert!(
            bound.gamma >= ratio,
            "b2 {b2}: bound {} < simulated {ratio}",
            bound.gamma
        );
        assert!(
            bound.gamma <= 27.95,
            "b2 {b2}: bound {} looser than expected",
            bound.gamma
        );
    }
}

fn random_stable(rng: &mut Rng, n: usize, m: usize, p: usize, q: usize) -> LurieSystem {
    let mut r =
        |rows: usize, cols: usize, s: f64| Matrix::from_fn(rows, cols, |_, _| s * rng.normal());
    let mut a = r(n, n, 1.0);
    let (rho, _) = spectral_radius(&a).unwrap();
    a.scale(0.8 / rho);
    LurieSystem {
        a,
        b_u: r(n, m, 1.0),
        b_phi: r(n, q, 0.1),
        c_z: r(q, n, 1.0),
        d_zu: r(q, m, 0.2),
        c_y: r(p, n, 1.0),
        d_yu: r(p, m, 0.3),
        d_yphi: r(p, q, 0.3),
        slopes: (0..q).map(|i| 0.5 + 0.5 * i as f64).collect(),
    }
}

#[test]
fn random_stable_lurie_bound_dominates_the_sweeps() {
    let mut rng = Rng::seed_from_u64(11);
    for trial in 0..3 {
        let sys = random_stable(&mut rng, 4, 2, 2, 2);
        let bound = incremental_gain_bound(&sys).unwrap_or_else(|e| panic!("trial {trial}: {e}"));
        for s in [0.0, 0.5, 1.0] {
            let sigma: Vec<f64> = sys.slopes.iter().map(|x| s * x).collect();
            let (a, b, c, d) = sys.linearised(&sigma);
            let (g, _) = hinf_norm_sweep(&a, &b, &c, &d, 1000);
            assert!(
                bound.gamma >= g,
                "trial {trial}: {} < {g} at {s}",
                bound.gamma
            );
        }
        let v = verify_certificate(&sys, &bound.p, &bound.lambda, bound.gamma_sq).unwrap();
        assert!(v.holds, "{v:?}");
    }
}

#[test]
fn dead_channels_give_the_linear_bound() {
    // b2 = 0 but the four tanh channels kept, with zero weight: the multipliers must go
    // to ~0 and the bound to the H∞ norm of the linear map.
    let mut sys = paper_map(1e-300);
    sys.b_phi.scale(0.0);
    sys.d_yphi.scale(0.0);
    let lin = paper_map(0.0);
    let (peak, _) = hinf_norm_sweep(&lin.a, &lin.b_u, &lin.c_y, &lin.d_yu, 4000);
    let bound = incremental_gain_bound(&sys).unwrap();
    let rel = (bound.gamma - peak) / peak;
    assert!(
        (-1e-9..=1e-5).contains(&rel),
        "{} vs {peak}: {rel:e}",
        bound.gamma
    );
}

#[test]
fn unstable_a_is_refused() {
    let mut rng = Rng::seed_from_u64(3);
    let mut sys = random_stable(&mut rng, 3, 1, 1, 1);
    sys.a.scale(1.3 / 0.8);
    let err = incremental_gain_bound(&sys).unwrap_err();
    assert!(
        matches!(err, LurieError::NotSchurStable { spectral_radius } if spectral_radius > 1.0),
        "{err:?}"
    );
    assert!(err.to_string().contains("not Schur stable"), "{err}");
}

#[test]
fn verification_rejects_a_too_small_gamma() {
    let sys = paper_map(0.1);
    let bound = incremental_gain_bound(&sys).unwrap();
    let ok = verify_certificate(&sys, &bound.p, &bound.lambda, bound.gamma_sq).unwrap();
    assert!(ok.holds, "{ok:?}");
    let bad = verify_certificate(&sys, &bound.p, &bound.lambda, 0.9 * bound.gamma_sq).unwrap();
    assert!(!bad.holds, "{bad:?}");
    // A negative multiplier is refused too.
    let mut lam = bound.lambda.clone();
    lam[0] = -1e-3;
    assert!(
        !verify_certificate(&sys, &bound.p, &lam, bound.gamma_sq)
            .unwrap()
            .holds
    );
}
