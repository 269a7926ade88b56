//! The paper's system: N point masses in the plane with a spring k, linear damping b and
//! nonlinear drag b2·tanh(velocity), explicit Euler with step h, and an integral controller
//! per agent:
//!   v⁺ = v + (r + δ − p),   F = −K_p x − K_i v⁺,
//!   p⁺ = p + h q,   q⁺ = q + h(−k/m p − b/m q) − h b2/m tanh(q) + h/m F   (per agent and axis).
//! Agent i's state is x[4i..4i+4] = [px, py, qx, qy]; its reference is r[2i..2i+2].
//! The gains are the paper code's, given explicitly, or placed per axis ([`poles`]).

#[cfg(feature = "certify")]
pub(crate) mod lurie;
pub(crate) mod poles;

pub use poles::{AxisGains, PolePlacement, place_axis};

use super::Plant;
use super::lanes::{output_tracked, output_vjp_tracked};
use crate::core::fastmath::{tanh, tanh_slice};
use crate::core::lanes::{Init, Lane, gemv, kernels, lanes, lanes_mut, per_element};
use crate::core::linalg::Matrix;
use serde::{Deserialize, Serialize};

/// Physical constants of one robot (all agents share them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotPhysics {
    /// Time step h.
    pub h: f64,
    pub mass: f64,
    /// Spring constant k.
    pub k: f64,
    /// Linear damping b.
    pub b: f64,
    /// Nonlinear drag b2 (0 gives the linear plant).
    pub b2: f64,
}

impl RobotPhysics {
    /// The paper's values: h = 0.05, m = 1, k = 1, b = 1, b2 = 0.1.
    pub const PAPER: RobotPhysics = RobotPhysics {
        h: 0.05,
        mass: 1.0,
        k: 1.0,
        b: 1.0,
        b2: 0.1,
    };

    /// The constant called `name` ([`PARAMETERS`]; the step h is not one: it is the
    /// controller's too).
    pub fn get(&self, name: &str) -> Option<f64> {
        match name {
            "mass" => Some(self.mass),
            "k" => Some(self.k),
            "b" => Some(self.b),
            "b2" => Some(self.b2),
            _ => None,
        }
    }

    /// Sets the constant called `name` (ignores other names).
    pub fn set(&mut self, name: &str, value: f64) {
        match name {
            "mass" => self.mass = value,
            "k" => self.k = value,
            "b" => self.b = value,
            "b2" => self.b2 = value,
            _ => {}
        }
    }

    /// (floor, strict): a mass must be > 0, the spring, damping and drag ≥ 0.
    pub fn floor(name: &str) -> (f64, bool) {
        (0.0, name == "mass")
    }
}

/// The robots' constants that a model mismatch may change, in this order.
pub(crate) const PARAMETERS: [&str; 4] = ["mass", "k", "b", "b2"];

/// The paper code's per-agent gains: scipy's `place_poles` on the augmented (x, v) model of
/// one agent with poles exp(h·{−3, −3.05, −4, −4.05, −2, −2.05}), cast to float32 as the
/// reference does. K_p (2 × 4, on [px, py, qx, qy]) and K_i (2 × 2). The same values appear
/// in every golden file.
pub const PAPER_KP_AGENT: [[f64; 4]; 2] = [
    [
        21.305723190307617,
        -0.052403524518013,
        7.315156936645508,
        -0.009350588545203209,
    ],
    [
        -0.05231349915266037,
        22.022701263427734,
        -0.009333138354122639,
        7.442849636077881,
    ],
];
pub const PAPER_KI_AGENT: [[f64; 2]; 2] = [
    [-0.9613757133483887, 0.0035580049734562635],
    [0.0035524622071534395, -1.0101261138916016],
];

/// N point-mass robots with an integral base controller.
#[derive(Clone, Debug, PartialEq)]
pub struct Robots {
    agents: usize,
    phys: RobotPhysics,
    /// K_p (2N × 4N) row-major and column-major; K_i (2N × 2N) likewise.
    kp_rm: Vec<f64>,
    kp_cm: Vec<f64>,
    ki_rm: Vec<f64>,
    ki_cm: Vec<f64>,
    tracked: Vec<usize>,
    velocities: Vec<usize>,
}

impl Robots {
    /// With explicit gain matrices K_p (2N × 4N) and K_i (2N × 2N).
    pub fn new(agents: usize, phys: RobotPhysics, k_p: &Matrix, k_i: &Matrix) -> Self {
        assert_eq!(k_p.shape(), (2 * agents, 4 * agents), "K_p shape");
        assert_eq!(k_i.shape(), (2 * agents, 2 * agents), "K_i shape");
        Self {
            agents,
            phys,
            kp_rm: k_p.as_slice().to_vec(),
            kp_cm: k_p.col_major(),
            ki_rm: k_i.as_slice().to_vec(),
            ki_cm: k_i.col_major(),
            tracked: (0..agents).flat_map(|i| [4 * i, 4 * i + 1]).collect(),
            velocities: (0..agents).flat_map(|i| [4 * i + 2, 4 * i + 3]).collect(),
        }
    }

    /// Block-diagonal gains from per-axis gains (the same for every agent).
    pub(crate) fn gain_matrices(agents: usize, gx: AxisGains, gy: AxisGains) -> (Matrix, Matrix) {
        let mut k_p = Matrix::zeros(2 * agents, 4 * agents);
        let mut k_i = Matrix::zeros(2 * agents, 2 * agents);
        for i in 0..agents {
            for (axis, g) in [(0, gx), (1, gy)] {
                let row = 2 * i + axis;
                k_p[(row, 4 * i + axis)] = g.kp;
                k_p[(row, 4 * i + 2 + axis)] = g.kq;
                k_i[(row, row)] = g.ki;
            }
        }
        (k_p, k_i)
    }

    /// Block-diagonal K_p (2N × 4N) and K_i (2N × 2N) from one agent's blocks.
    pub(crate) fn tile_agent_gains(
        agents: usize,
        kp: &[[f64; 4]; 2],
        ki: &[[f64; 2]; 2],
    ) -> (Matrix, Matrix) {
        let mut k_p = Matrix::zeros(2 * agents, 4 * agents);
        let mut k_i = Matrix::zeros(2 * agents, 2 * agents);
        for a in 0..agents {
            for i in 0..2 {
                for j in 0..4 {
                    k_p[(2 * a + i, 4 * a + j)] = kp[i][j];
                }
                for j in 0..2 {
                    k_i[(2 * a + i, 2 * a + j)] = ki[i][j];
                }
            }
        }
        (k_p, k_i)
    }

    /// The paper's robots: its physics and its base controller's gains.
    pub fn paper(agents: usize) -> Self {
        let (kp, ki) = Self::tile_agent_gains(agents, &PAPER_KP_AGENT, &PAPER_KI_AGENT);
        Self::new(agents, RobotPhysics::PAPER, &kp, &ki)
    }

    pub fn agents(&self) -> usize {
        self.agents
    }

    pub fn physics(&self) -> RobotPhysics {
        self.phys
    }

    pub fn k_p(&self) -> Matrix {
        Matrix::from_row_major(2 * self.agents, 4 * self.agents, self.kp_rm.clone())
    }

    pub fn k_i(&self) -> Matrix {
        Matrix::from_row_major(2 * self.agents, 2 * self.agents, self.ki_rm.clone())
    }

    /// The same controller on a plant with other physical constants (model mismatch).
    pub fn with_physics(&self, phys: RobotPhysics) -> Self {
        Self {
            phys,
            ..self.clone()
        }
    }
}

// Fixed-size scratch for F and its cotangents: N ≤ MAX_AGENTS avoids allocation in the hot
// path. Larger teams fall back to a heap buffer.
const MAX_AGENTS: usize = 16;

/// Binds `$buf` to `$n` zeroed lane vectors of width `$l`: on the stack for up to
/// [`MAX_AGENTS`] agents' worth (a small buffer for the paper's two robots, whose zeroing is
/// part of every step). A macro, not a function taking a closure, so that the code using the
/// buffer stays in the function (and the build of the kernels) that declares it.
macro_rules! zeroed_lanes {
    ($buf:ident, $n:expr, $l:expr) => {
        let n: usize = $n;
        let (mut small, mut large, mut heap);
        let $buf: &mut [Lane<$l>] = if n <= 8 {
            small = [[0.0; $l]; 8];
            &mut small[..n]
        } else if n <= 4 * MAX_AGENTS {
            large = [[0.0; $l]; 4 * MAX_AGENTS];
            &mut large[..n]
        } else {
            heap = vec![[0.0; $l]; n];
            &mut heap[..]
        };
    };
}

impl Plant for Robots {
    fn state_dim(&self) -> usize {
        4 * self.agents
    }

    fn controller_dim(&self) -> usize {
        2 * self.agents
    }

    fn reference_dim(&self) -> usize {
        2 * self.agents
    }

    fn tracked(&self) -> &[usize] {
        &self.tracked
    }

    fn velocities(&self) -> &[usize] {
        &self.velocities
    }

    #[inline]
    fn step(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        x_next: &mut [f64],
        v_next: &mut [f64],
    ) {
        zeroed_lanes!(rec, 2 * self.agents, 1);
        self.step_lanes::<1>(
            lanes(x),
            lanes(v),
            lanes(delta),
            lanes(r),
            lanes_mut(x_next),
            lanes_mut(v_next),
            rec,
        );
    }

    #[inline]
    fn step_vjp(
        &self,
        x: &[f64],
        _v: &[f64],
        _delta: &[f64],
        _r: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        zeroed_lanes!(rec, 2 * self.agents, 1);
        for (i, th) in rec.iter_mut().enumerate() {
            *th = [tanh(x[4 * (i / 2) + i % 2 + 2])];
        }
        self.step_vjp_impl::<1>(
            rec,
            lanes(gx_next),
            lanes(gv_next),
            lanes_mut(gx),
            lanes_mut(gv),
            lanes_mut(gdelta),
        );
    }

    /// The force on each robot's axes, u = −(K_p x + K_i v⁺) (the step's velocity update
    /// adds (h/m)·u): the paper's F with the sign with which it enters the dynamics.
    fn input_dim(&self) -> usize {
        2 * self.agents
    }

    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        let nr = 2 * self.agents;
        let v_next: Vec<f64> = (0..nr)
            .map(|i| v[i] + (r[i] + delta[i] - x[4 * (i / 2) + i % 2]))
            .collect();
        let (nx, kp, ki) = (x.len(), &self.kp_cm, &self.ki_cm);
        for (i, ui) in u.iter_mut().enumerate().take(nr) {
            let f: f64 = (0..nx).map(|j| kp[j * nr + i] * x[j]).sum::<f64>()
                + (0..nr).map(|j| ki[j * nr + i] * v_next[j]).sum::<f64>();
            *ui = -f;
        }
    }

    /// tanh(q) of every axis: the drag term's, reused by the VJP (its derivative 1 − tanh²).
    fn record_len(&self) -> usize {
        2 * self.agents
    }

    #[inline]
    fn step_recorded(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        x_next: &mut [f64],
        v_next: &mut [f64],
        record: &mut [f64],
    ) {
        self.step_lanes::<1>(
            lanes(x),
            lanes(v),
            lanes(delta),
            lanes(r),
            lanes_mut(x_next),
            lanes_mut(v_next),
            lanes_mut(record),
        );
    }

    #[inline]
    fn step_vjp_recorded(
        &self,
        _x: &[f64],
        _v: &[f64],
        _delta: &[f64],
        _r: &[f64],
        record: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        self.step_vjp_impl::<1>(
            lanes(record),
            lanes(gx_next),
            lanes(gv_next),
            lanes_mut(gx),
            lanes_mut(gv),
            lanes_mut(gdelta),
        );
    }

    #[inline]
    fn step_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        x_next: &mut [Lane<L>],
        v_next: &mut [Lane<L>],
        record: &mut [Lane<L>],
    ) {
        self.step_impl(x, v, delta, r, x_next, v_next, record);
    }

    #[inline]
    fn step_vjp_lanes<const L: usize>(
        &self,
        _x: &[Lane<L>],
        _v: &[Lane<L>],
        _delta: &[Lane<L>],
        _r: &[Lane<L>],
        record: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) {
        self.step_vjp_impl(record, gx_next, gv_next, gx, gv, gdelta);
    }

    #[inline]
    fn output_lanes<const L: usize>(&self, x: &[Lane<L>], y: &mut [Lane<L>]) {
        output_tracked(&self.tracked, x, y);
    }

    #[inline]
    fn output_vjp_lanes<const L: usize>(&self, _x: &[Lane<L>], gy: &[Lane<L>], gx: &mut [Lane<L>]) {
        output_vjp_tracked(&self.tracked, gy, gx);
    }
}

impl Robots {
    kernels::multiversion! {
        /// [`Plant::step_lanes`]: L rollouts side by side; writes tanh(q) per axis into
        /// `tanh_q`. The per-rollout step is its one-lane case. Compiled once per build of
        /// the kernels ([`crate::core::lanes::Kernels`]).
        #[allow(clippy::too_many_arguments)]
        fn step_impl as [step_impl_generic, step_impl_avx2, step_impl_avx512]
            => step_impl_body<const L: usize>
            (
                &self,
                x: &[Lane<L>],
                v: &[Lane<L>],
                delta: &[Lane<L>],
                r: &[Lane<L>],
                x_next: &mut [Lane<L>],
                v_next: &mut [Lane<L>],
                tanh_q: &mut [Lane<L>],
            );
    }

    kernels::multiversion! {
        /// [`Plant::step_vjp_lanes`], given tanh(q) per axis as [`Self::step_impl`] left it;
        /// compiled once per build of the kernels.
        fn step_vjp_impl as [step_vjp_impl_generic, step_vjp_impl_avx2, step_vjp_impl_avx512]
            => step_vjp_impl_body<const L: usize>
            (
                &self,
                tanh_q: &[Lane<L>],
                gx_next: &[Lane<L>],
                gv_next: &[Lane<L>],
                gx: &mut [Lane<L>],
                gv: &mut [Lane<L>],
                gdelta: &mut [Lane<L>],
            );
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn step_impl_body<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        x_next: &mut [Lane<L>],
        v_next: &mut [Lane<L>],
        tanh_q: &mut [Lane<L>],
    ) {
        let nr = 2 * self.agents;
        let RobotPhysics { h, mass, k, b, b2 } = self.phys;
        // v⁺ = v + (r + δ − p)
        for i in 0..nr {
            per_element::<L>();
            let (p, vi, ri, di) = (x[4 * (i / 2) + i % 2], v[i], r[i], delta[i]);
            v_next[i] = std::array::from_fn(|q| vi[q] + (ri[q] + di[q] - p[q]));
        }
        zeroed_lanes!(force, nr, L);
        // F = −K_p x − K_i v⁺ (the sign is carried by the gains)
        gemv(force, Init::Zero, &self.kp_cm, x);
        gemv(force, Init::Add, &self.ki_cm, v_next);
        // tanh(q) of every axis and lane at once, in block kernels.
        for (i, th) in tanh_q.iter_mut().enumerate() {
            per_element::<L>();
            *th = x[4 * (i / 2) + i % 2 + 2];
        }
        tanh_slice(tanh_q.as_flattened_mut());
        for i in 0..nr {
            per_element::<L>();
            let base = 4 * (i / 2) + i % 2;
            let (p, q, th, f) = (x[base], x[base + 2], tanh_q[i], force[i]);
            x_next[base] = std::array::from_fn(|l| p[l] + h * q[l]);
            x_next[base + 2] = std::array::from_fn(|l| {
                q[l] + h * (-k / mass * p[l] - b / mass * q[l])
                    - h * b2 / mass * th[l]
                    - h / mass * f[l]
            });
        }
    }

    #[inline(always)]
    fn step_vjp_impl_body<const L: usize>(
        &self,
        tanh_q: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) {
        let nr = 2 * self.agents;
        let RobotPhysics { h, mass, k, b, b2 } = self.phys;
        zeroed_lanes!(buf, 2 * nr, L);
        let (g_force, gv_total) = buf.split_at_mut(nr);
        // x⁺ depends on F through −h/m F (the sign of F = −K… is carried by the gains).
        for i in 0..nr {
            per_element::<L>();
            let gq = gx_next[4 * (i / 2) + i % 2 + 2];
            g_force[i] = std::array::from_fn(|q| -h / mass * gq[q]);
        }
        // F = K_p x + K_i v⁺ up to the sign folded above: gx += K_pᵀ gF, gv⁺ += K_iᵀ gF.
        gv_total.copy_from_slice(gv_next);
        gemv(gv_total, Init::Add, &self.ki_rm, g_force);
        gemv(gx, Init::Add, &self.kp_rm, g_force);
        for i in 0..nr {
            per_element::<L>();
            let base = 4 * (i / 2) + i % 2;
            let (gp_next, gq_next, th, gt) =
                (gx_next[base], gx_next[base + 2], tanh_q[i], gv_total[i]);
            let (gp, gq, gvi, gdi) = (gx[base], gx[base + 2], gv[i], gdelta[i]);
            gx[base] =
                std::array::from_fn(|q| gp[q] + (gp_next[q] - h * k / mass * gq_next[q] - gt[q]));
            gx[base + 2] = std::array::from_fn(|q| {
                let th = th[q];
                gq[q]
                    + (h * gp_next[q]
                        + gq_next[q] * (1.0 - h * b / mass - h * b2 / mass * (1.0 - th * th)))
            });
            gv[i] = std::array::from_fn(|q| gvi[q] + gt[q]);
            gdelta[i] = std::array::from_fn(|q| gdi[q] + gt[q]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng::Rng;

    fn paper_robots(agents: usize, b2: f64) -> Robots {
        let phys = RobotPhysics {
            b2,
            ..RobotPhysics::PAPER
        };
        let h = phys.h;
        let gx = place_axis(
            &phys,
            [(-3.0 * h).exp(), (-4.0 * h).exp(), (-2.0 * h).exp()],
            PolePlacement::ClosedLoop,
        );
        let gy = place_axis(
            &phys,
            [(-3.05 * h).exp(), (-4.05 * h).exp(), (-2.05 * h).exp()],
            PolePlacement::ClosedLoop,
        );
        let (kp, ki) = Robots::gain_matrices(agents, gx, gy);
        Robots::new(agents, phys, &kp, &ki)
    }

    /// det(zI − A) for a 3×3 matrix.
    fn char_poly_at(a: &Matrix, z: f64) -> f64 {
        let m = Matrix::from_fn(3, 3, |i, j| if i == j { z } else { 0.0 } - a[(i, j)]);
        m[(0, 0)] * (m[(1, 1)] * m[(2, 2)] - m[(1, 2)] * m[(2, 1)])
            - m[(0, 1)] * (m[(1, 0)] * m[(2, 2)] - m[(1, 2)] * m[(2, 0)])
            + m[(0, 2)] * (m[(1, 0)] * m[(2, 1)] - m[(1, 1)] * m[(2, 0)])
    }

    #[test]
    fn closed_loop_placement_gives_the_requested_poles_of_the_simulated_loop() {
        // Linear plant: the Jacobian of one closed-loop step per axis is exactly A_cl.
        let robots = paper_robots(1, 0.0);
        let poles = [
            (-3.0 * 0.05f64).exp(),
            (-4.0 * 0.05f64).exp(),
            (-2.0 * 0.05f64).exp(),
        ];
        // Columns of the step map on (p, q, v) for the x axis, by unit inputs.
        let mut a = Matrix::zeros(3, 3);
        for (j, unit) in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            .iter()
            .enumerate()
        {
            let x = [unit[0], 0.0, unit[1], 0.0];
            let v = [unit[2], 0.0];
            let mut xn = [0.0; 4];
            let mut vn = [0.0; 2];
            robots.step(&x, &v, &[0.0; 2], &[0.0; 2], &mut xn, &mut vn);
            a[(0, j)] = xn[0];
            a[(1, j)] = xn[2];
            a[(2, j)] = vn[0];
        }
        for &z in &poles {
            assert!(
                char_poly_at(&a, z).abs() < 1e-12,
                "pole {z}: {}",
                char_poly_at(&a, z)
            );
        }
    }

    #[test]
    fn reference_code_placement_is_close_to_the_paper_gains() {
        // The reference code's gains (scipy, MIMO placement of both axes together) are
        // K_p[0][0] = 21.3057, K_p[0][2] = 7.31516, K_i[0][0] = −0.961376 (from the golden
        // files); the per-axis placement of the same poles differs only by the cross-axis
        // coupling scipy introduces.
        let phys = RobotPhysics::PAPER;
        let h = phys.h;
        let g = place_axis(
            &phys,
            [(-3.0 * h).exp(), (-4.0 * h).exp(), (-2.0 * h).exp()],
            PolePlacement::ReferenceCode,
        );
        // Measured gaps to the reference code: 3.8e-3, 6.8e-4, 2.6e-4.
        assert!((g.kp - 21.305723190307617).abs() < 5e-3, "{g:?}");
        assert!((g.kq - 7.315156936645508).abs() < 1e-3, "{g:?}");
        assert!((g.ki + 0.9613757133483887).abs() < 4e-4, "{g:?}");
        // Ackermann's formula for the same system and poles, computed separately (Python,
        // plain floats): k = e₃ᵀ C⁻¹ φ(A).
        for (got, want) in [g.kp, g.kq, g.ki].iter().zip([
            21.30191935753508,
            7.314477049220013,
            -0.961117724425455,
        ]) {
            assert!((got - want).abs() < 1e-9 * want.abs(), "{g:?}");
        }
    }

    #[test]
    fn recorded_step_and_vjp_give_the_same_bits() {
        let robots = paper_robots(3, 0.3);
        let mut rng = Rng::seed_from_u64(6);
        let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.normal()).collect() };
        let (x, v, d, r, cx, cv) = (rand(12), rand(6), rand(6), rand(6), rand(12), rand(6));
        let (mut xn, mut vn) = (vec![0.0; 12], vec![0.0; 6]);
        let (mut xr, mut vr) = (vec![0.0; 12], vec![0.0; 6]);
        let mut rec = vec![0.0; robots.record_len()];
        robots.step(&x, &v, &d, &r, &mut xn, &mut vn);
        robots.step_recorded(&x, &v, &d, &r, &mut xr, &mut vr, &mut rec);
        assert_eq!((&xn, &vn), (&xr, &vr));
        let (mut gx, mut gv, mut gd) = (vec![0.1; 12], vec![0.2; 6], vec![0.3; 6]);
        let (mut hx, mut hv, mut hd) = (gx.clone(), gv.clone(), gd.clone());
        robots.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
        robots.step_vjp_recorded(&x, &v, &d, &r, &rec, &cx, &cv, &mut hx, &mut hv, &mut hd);
        assert_eq!((gx, gv, gd), (hx, hv, hd));
    }

    #[test]
    fn vjp_matches_central_differences() {
        for b2 in [0.0, 0.1, 2.0] {
            let robots = paper_robots(3, b2);
            let mut rng = Rng::seed_from_u64(2);
            let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.normal()).collect() };
            let (x, v, d, r) = (rand(12), rand(6), rand(6), rand(6));
            let (cx, cv) = (rand(12), rand(6));
            let f = |x: &[f64], v: &[f64], d: &[f64]| {
                let mut xn = vec![0.0; 12];
                let mut vn = vec![0.0; 6];
                robots.step(x, v, d, &r, &mut xn, &mut vn);
                crate::core::linalg::dot(&xn, &cx) + crate::core::linalg::dot(&vn, &cv)
            };
            let (mut gx, mut gv, mut gd) = (vec![0.0; 12], vec![0.0; 6], vec![0.0; 6]);
            robots.step_vjp(&x, &v, &d, &r, &cx, &cv, &mut gx, &mut gv, &mut gd);
            let h = 1e-6;
            for (which, n) in [(0, 12), (1, 6), (2, 6)] {
                for j in 0..n {
                    let mut args = [x.clone(), v.clone(), d.clone()];
                    args[which][j] += h;
                    let fp = f(&args[0], &args[1], &args[2]);
                    args[which][j] -= 2.0 * h;
                    let fm = f(&args[0], &args[1], &args[2]);
                    let fd = (fp - fm) / (2.0 * h);
                    let an = [&gx, &gv, &gd][which][j];
                    assert!(
                        (fd - an).abs() < 1e-7 * (1.0 + fd.abs()),
                        "b2={b2} arg{which}[{j}]: {fd} vs {an}"
                    );
                }
            }
        }
    }
}
