//! Pole placement for the robots' base controller: exact per-axis placement (Ackermann's
//! formula) on the augmented model of one agent, so that the loop *as simulated* has the
//! requested poles, or the paper code's design model.

use super::RobotPhysics;
use crate::core::linalg::{Matrix, mat_vec};
use serde::{Deserialize, Serialize};

/// Which model the desired poles refer to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PolePlacement {
    /// The poles of the closed loop as simulated (F uses the updated integrator v⁺): the
    /// linearised base system has exactly these eigenvalues.
    #[default]
    ClosedLoop,
    /// The paper code's design model, u = −K [x; v] with the current v. Its gains are those
    /// the reference obtains; the simulated loop then has slightly different poles.
    ReferenceCode,
}

/// Gains of one axis: F = −kp·p − kq·q − ki·v⁺.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisGains {
    pub kp: f64,
    pub kq: f64,
    pub ki: f64,
}

/// Places the three poles (discrete time, real) of one axis by Ackermann's formula on the
/// augmented system (p, q, v): p⁺ = p + hq, q⁺ = −hk/m p + (1 − hb/m) q + h/m u, v⁺ = v − p.
/// The drag b2 is left out (its linearisation at rest adds b2 to b only if included; the paper
/// places poles on the drag-free model, and so do we).
pub fn place_axis(phys: &RobotPhysics, poles: [f64; 3], placement: PolePlacement) -> AxisGains {
    let RobotPhysics { h, mass, k, b, .. } = *phys;
    let a = Matrix::from_row_major(
        3,
        3,
        vec![
            1.0,
            h,
            0.0,
            -h * k / mass,
            1.0 - h * b / mass,
            0.0,
            -1.0,
            0.0,
            1.0,
        ],
    );
    let bvec = [0.0, h / mass, 0.0];
    // Controllability matrix [B, AB, A²B].
    let ab = mat_vec(&a, &bvec);
    let aab = mat_vec(&a, &ab);
    let ctrb = Matrix::from_fn(3, 3, |i, j| [&bvec[..], &ab, &aab][j][i]);
    // φ(A) = (A − λ1 I)(A − λ2 I)(A − λ3 I).
    let mut phi = Matrix::identity(3);
    for &lam in &poles {
        let mut shifted = a.clone();
        for i in 0..3 {
            shifted[(i, i)] -= lam;
        }
        phi = phi.matmul(&shifted);
    }
    // k = e3ᵀ C⁻¹ φ(A): solve Cᵀ z = e3, then k = zᵀ φ(A).
    let ctrb_t = ctrb.transpose();
    let z = solve3(&ctrb_t, [0.0, 0.0, 1.0]);
    let design: Vec<f64> = (0..3)
        .map(|j| (0..3).map(|i| z[i] * phi[(i, j)]).sum())
        .collect();
    match placement {
        // F = −k1 p − k2 q − k3 v with v the current integrator.
        PolePlacement::ReferenceCode => AxisGains {
            kp: design[0],
            kq: design[1],
            ki: design[2],
        },
        // F = −kp p − kq q − ki (v − p) = −(kp − ki) p − kq q − ki v must equal the design.
        PolePlacement::ClosedLoop => AxisGains {
            kp: design[0] + design[2],
            kq: design[1],
            ki: design[2],
        },
    }
}

fn solve3(a: &Matrix, rhs: [f64; 3]) -> [f64; 3] {
    use faer::linalg::solvers::Solve;
    let lu = a.to_faer().partial_piv_lu();
    let b = faer::Mat::from_fn(3, 1, |i, _| rhs[i]);
    let x = lu.solve(&b);
    [x[(0, 0)], x[(1, 0)], x[(2, 0)]]
}
