//! The robots' plant map Fˣ: (δ, w) ↦ x as a Lur'e system ([`LurieSystem`]): linear
//! dynamics with the drag b2·tanh(q) as 2N scalar nonlinearities slope-restricted in [0, 1],
//! so that `rpb certify` can bound its incremental ℓ2 gain by an LMI.
//!
//! The certificate is for the plant with the exact tanh; [`Robots`] evaluates it to a few ulp
//! ([`crate::core::fastmath::tanh`]).

use super::{RobotPhysics, Robots};
use crate::core::linalg::{Matrix, hcat};
use crate::core::lurie::LurieSystem;

impl Robots {
    /// This plant's map Fˣ as a Lur'e system (see [`plant_map`]).
    pub(crate) fn lurie_plant_map(&self) -> LurieSystem {
        plant_map(&self.physics(), &self.k_p(), &self.k_i())
    }
}

/// The plant map Fˣ of N robots (N = `k_p.rows() / 2` point masses with the integral base
/// controller; `report::certify::maps::PlantMap` over [`Robots`]) as a Lur'e system: input u_t = [δ_t; w_t] (2N + 4N), output y_t = x_t (4N), the reference held
/// (it drops out of increments; with r = 0 the map is reproduced exactly).
///
/// The plant: x_{−1} = 0, v_{−1} = 0, δ_{−1} = 0 and
/// (x_t, v_t) = f(x_{t−1}, v_{t−1}, δ_{t−1}, r) + (w_t, 0), per axis (p, q position and
/// velocity components of x, v the axis' integrator):
/// v⁺ = v + r + δ − p, F = K_p x + K_i v⁺, p⁺ = p + h q,
/// q⁺ = q + h(−k/m p − b/m q) − (h b2/m) tanh(q) − (h/m) F.
///
/// State ξ_t = (x_{t−1}, v_t) ∈ ℝ^{6N}: v_t = v_{t−1} + r + δ_{t−1} − p_{t−1} is the updated
/// integrator that the force computing x_t uses, so δ_t only enters ξ_{t+1} (it acts one step
/// later than w_t) and ξ_0 = (x_{−1}, v_0) = (0, r), increment 0. With x̄ = x_{t−1}, v̄ = v_t:
///
/// ```text
///   x_t     = G x̄ + H v̄ + E tanh(S_q x̄) + w_t,   G = I + h·(per-axis dynamics) − (h/m) S_qᵀ K_p,
///   v_{t+1} = v̄ + δ_t − S_p x_t,                  H = −(h/m) S_qᵀ K_i,  E = −(h b2/m) S_qᵀ,
/// ```
///
/// (S_p, S_q select the position and velocity components). So A = [[G, H], [−S_p G, I]],
/// B_u = [[0, I], [I, −S_p]], B_φ = [[E], [0]], C_z = [S_q, 0], D_zu = 0, C_y = [G, H],
/// D_yu = [0, I], D_yφ = E, with 2N channels φ = tanh (slope in [0, 1]); b2 = 0 gives the
/// linear system with no channel.
pub(crate) fn plant_map(physics: &RobotPhysics, k_p: &Matrix, k_i: &Matrix) -> LurieSystem {
    let RobotPhysics { h, mass, k, b, b2 } = *physics;
    let nr = k_p.rows();
    assert!(nr.is_multiple_of(2), "K_p has 2N rows");
    let agents = nr / 2;
    assert_eq!(k_p.shape(), (2 * agents, 4 * agents), "K_p shape");
    assert_eq!(k_i.shape(), (2 * agents, 2 * agents), "K_i shape");
    let nx = 4 * agents;
    let pos = |i: usize| 4 * (i / 2) + i % 2;
    let vel = |i: usize| pos(i) + 2;
    let mut g = Matrix::identity(nx);
    let mut hm = Matrix::zeros(nx, nr);
    let mut e = Matrix::zeros(nx, nr);
    for i in 0..nr {
        let (p, q) = (pos(i), vel(i));
        g[(p, q)] += h;
        g[(q, p)] -= h * k / mass;
        g[(q, q)] -= h * b / mass;
        for j in 0..nx {
            g[(q, j)] -= h / mass * k_p[(i, j)];
        }
        for j in 0..nr {
            hm[(q, j)] = -h / mass * k_i[(i, j)];
        }
        e[(q, i)] = -h * b2 / mass;
    }
    let n = nx + nr;
    let m = nr + nx;
    let mut a = Matrix::zeros(n, n);
    a.add_block(0, 0, &g);
    a.add_block(0, nx, &hm);
    for i in 0..nr {
        for j in 0..nx {
            a[(nx + i, j)] = -g[(pos(i), j)];
        }
        for j in 0..nr {
            a[(nx + i, nx + j)] = if i == j { 1.0 } else { 0.0 } - hm[(pos(i), j)];
        }
    }
    let mut b_u = Matrix::zeros(n, m);
    for j in 0..nx {
        b_u[(j, nr + j)] = 1.0;
    }
    for i in 0..nr {
        b_u[(nx + i, i)] = 1.0;
        b_u[(nx + i, nr + pos(i))] = -1.0;
    }
    let c_y = hcat(nx, &[&g, &hm]);
    let mut d_yu = Matrix::zeros(nx, m);
    for j in 0..nx {
        d_yu[(j, nr + j)] = 1.0;
    }
    let mut sys = LurieSystem::linear(a, b_u, c_y, d_yu);
    if b2 != 0.0 {
        let mut b_phi = Matrix::zeros(n, nr);
        b_phi.add_block(0, 0, &e);
        let mut c_z = Matrix::zeros(nr, n);
        for i in 0..nr {
            c_z[(i, vel(i))] = 1.0;
        }
        sys.b_phi = b_phi;
        sys.c_z = c_z;
        sys.d_zu = Matrix::zeros(nr, m);
        sys.d_yphi = e;
        sys.slopes = vec![1.0; nr];
    }
    sys
}
