//! N independent damped pendulums (single-link robot arms) with torque input and a PI-D base
//! controller with integral action, tracking constant angle set-points.
//!
//! The model is the pendulum equation of Khalil, *Nonlinear Systems* (3rd ed., Prentice Hall,
//! 2002), Section 1.2.1, with a torque input at the pivot and the friction written as a viscous
//! torque b θ̇ (Khalil's friction force k l θ̇ is the torque k l² θ̇, so b = k l²), which is also the single-link arm of Spong, Hutchinson & Vidyasagar, *Robot
//! Modeling and Control* (Wiley, 2006), with the link's mass at its tip:
//!   m l² θ̈ = −m g l sin θ − b θ̇ + τ,
//! θ the angle from the downward vertical (rad), ω = θ̇ (rad/s), τ the torque (N·m), m the
//! mass (kg), l the length (m), b the viscous friction (N·m·s/rad), g the gravity (m/s²).
//! Explicit Euler with step h (s), per link:
//!   θ⁺ = θ + h ω,
//!   ω⁺ = ω + h (−(g/l) sin θ − b/(m l²) ω + τ/(m l²)),
//! and the base controller in the reference-governor form of the robots (the rPB offset δ
//! shifts the set-point r, rad):
//!   v⁺ = v + (r + δ − θ),   τ = −k_p θ − k_d ω − k_i v⁺
//! (v in rad: the sum of the per-step errors; k_p in N·m/rad, k_d in N·m·s/rad, k_i in N·m/rad,
//! k_i < 0 for integral action that pulls θ up to r). Link i's state is x[2i..2i+2] = [θ, ω];
//! its set-point is `r[i]`; all links share the physics and the gains.
//!
//! Equilibria and their stability. For a set-point r the equilibrium is θ = r, ω = 0,
//! v = −(m g l sin r + k_p r)/k_i (the integrator supplies the gravity torque), for any r if
//! k_i ≠ 0. Its linearisation is the linear plant of [`crate::core::plant::linear`] with
//! A = [[1, h], [−h (g/l) cos r, 1 − h b/(m l²)]], B = [0; h/(m l²)], C = [1, 0],
//! K = `[k_p, k_d]`, K_i = `[k_i]`; it depends on r only through cos r. Where its spectral radius
//! is < 1 the equilibrium is locally exponentially stable (Lyapunov's indirect method for
//! maps), and the loop tracks r with zero steady-state error from nearby states.
//! [`Pendulums::stable_setpoint_range`] finds the largest R with ρ(r) < 1 for all |r| ≤ R (a
//! grid over [0, π], refined by bisection); R = π means every set-point.
//!
//! Defaults ([`PendulumPhysics::DEFAULT`], [`Pendulums::with_default_gains`]): h = 0.01 s,
//! m = 1 kg, l = 1 m, b = 0.5 N·m·s/rad, g = 9.81 m/s²; gains placed on the linearisation at
//! θ = 0 with poles exp(h·{−4, −5, −6}): k_p ≈ 59.44 N·m/rad (> m g l = 9.81, so gravity never
//! overcomes the proportional term), k_d ≈ 14.12 N·m·s/rad, k_i ≈ −1.114 N·m/rad. Every
//! set-point is then locally exponentially stable, the linearisation's spectral radius rising
//! from 0.9608 at r = 0 (hanging) to 0.9818 at r = ±π (upright). Weaker gains have a smaller
//! range: the poles exp(h·{−1, −1.5, −2}) give k_p ≈ −3.44 and |r| ≤ 1.1399 rad (65.3°).

#[cfg(test)]
mod tests;

use super::Plant;
use super::error::{PlantError, PlantErrorKind};
use super::linear::design::{ackermann, closed_loop_matrix};
use crate::core::linalg::{Matrix, spectral_radius};
use faer::c64;

/// Physical constants of one link (all links share them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PendulumPhysics {
    /// Time step h (s).
    pub h: f64,
    /// Mass m at the tip (kg).
    pub mass: f64,
    /// Length l (m).
    pub length: f64,
    /// Viscous friction b (N·m·s/rad).
    pub b: f64,
    /// Gravity g (m/s²).
    pub g: f64,
}

impl PendulumPhysics {
    /// h = 0.01 s, m = 1 kg, l = 1 m, b = 0.5 N·m·s/rad, g = 9.81 m/s².
    pub(crate) const DEFAULT: PendulumPhysics = PendulumPhysics {
        h: 0.01,
        mass: 1.0,
        length: 1.0,
        b: 0.5,
        g: 9.81,
    };

    /// The moment of inertia m l² (kg·m²).
    pub fn inertia(&self) -> f64 {
        self.mass * self.length * self.length
    }

    fn check(&self) -> Result<(), PlantError> {
        let PendulumPhysics {
            h,
            mass,
            length,
            b,
            g,
        } = *self;
        for (name, v, positive) in [
            ("h", h, true),
            ("mass", mass, true),
            ("length", length, true),
            ("b", b, false),
            ("g", g, false),
        ] {
            if !v.is_finite() {
                return Err(PlantError::new(
                    PlantErrorKind::NonFinite,
                    format!("pendulum {name} is not finite ({v})"),
                ));
            }
            if (positive && v <= 0.0) || v < 0.0 {
                return Err(PlantError::new(
                    PlantErrorKind::Parameter,
                    format!(
                        "pendulum {name} must be {} (got {v})",
                        if positive { "positive" } else { "non-negative" }
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The base controller's gains: τ = −k_p θ − k_d ω − k_i v⁺.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkGains {
    pub kp: f64,
    pub kd: f64,
    pub ki: f64,
}

impl LinkGains {
    /// Places the three poles of the loop as simulated, linearised at the set-point `about`
    /// (rad), by Ackermann's formula on the augmented model (θ, ω, v) with the current
    /// integrator and the `ClosedLoop` mapping k_p = k_θ + k_v (see [`crate::core::plant::linear`]).
    /// The poles are real or a conjugate pair plus a real one.
    pub fn place(phys: &PendulumPhysics, poles: [c64; 3], about: f64) -> Result<Self, PlantError> {
        phys.check()?;
        let (a, b) = linearised_plant(phys, about);
        // Augmented (θ, ω, v): v⁺ = v − θ.
        let a_aug = Matrix::from_fn(3, 3, |i, j| match (i, j) {
            (2, 0) => -1.0,
            (2, 2) => 1.0,
            (2, _) | (_, 2) => 0.0,
            _ => a[(i, j)],
        });
        let k = ackermann(&a_aug, &[b[(0, 0)], b[(1, 0)], 0.0], &poles)?;
        Ok(Self {
            kp: k[0] + k[2],
            kd: k[1],
            ki: k[2],
        })
    }
}

/// A and B of the linearisation at θ = r (deviation coordinates).
fn linearised_plant(phys: &PendulumPhysics, r: f64) -> (Matrix, Matrix) {
    let PendulumPhysics {
        h, length, b, g, ..
    } = *phys;
    let inertia = phys.inertia();
    let a = Matrix::from_row_major(
        2,
        2,
        vec![1.0, h, -h * g / length * r.cos(), 1.0 - h * b / inertia],
    );
    let bm = Matrix::from_row_major(2, 1, vec![0.0, h / inertia]);
    (a, bm)
}

/// The set-points whose equilibria are locally exponentially stable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SetpointRange {
    /// Every |r| ≤ `max_abs` (rad) is stable; π means every set-point.
    pub max_abs: f64,
    /// The largest spectral radius of the linearisation over that range (on the grid).
    pub worst_radius: f64,
}

/// N independent pendulums with a PI-D base controller each (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Pendulums {
    links: usize,
    phys: PendulumPhysics,
    gains: LinkGains,
    tracked: Vec<usize>,
    velocities: Vec<usize>,
}

impl Pendulums {
    /// Refused unless the physics is finite and positive (b, g non-negative), the gains are
    /// finite and the hanging set-point r = 0 is locally exponentially stable.
    pub fn new(links: usize, phys: PendulumPhysics, gains: LinkGains) -> Result<Self, PlantError> {
        if links == 0 {
            return Err(PlantError::new(
                PlantErrorKind::Shape,
                "a pendulum plant needs at least one link",
            ));
        }
        phys.check()?;
        for (name, v) in [("k_p", gains.kp), ("k_d", gains.kd), ("k_i", gains.ki)] {
            if !v.is_finite() {
                return Err(PlantError::new(
                    PlantErrorKind::NonFinite,
                    format!("pendulum gain {name} is not finite ({v})"),
                ));
            }
        }
        let plant = Self {
            links,
            phys,
            gains,
            tracked: (0..links).map(|i| 2 * i).collect(),
            velocities: (0..links).map(|i| 2 * i + 1).collect(),
        };
        let rho = plant.spectral_radius_at(0.0)?;
        if rho.is_nan() || rho >= 1.0 {
            return Err(PlantError::new(
                PlantErrorKind::Unstable,
                format!(
                    "the pendulum's base loop is not Schur stable even at the hanging set-point \
                     r = 0: the linearisation's spectral radius is {rho:.6} ≥ 1 (k_i must be \
                     negative, and k_p, k_d large enough)"
                ),
            ));
        }
        Ok(plant)
    }

    /// The default physics with gains placed at exp(h·{−4, −5, −6}) about θ = 0.
    pub fn with_default_gains(links: usize) -> Result<Self, PlantError> {
        let phys = PendulumPhysics::DEFAULT;
        let h = phys.h;
        let poles = [-4.0, -5.0, -6.0].map(|s: f64| c64::new((s * h).exp(), 0.0));
        Self::new(links, phys, LinkGains::place(&phys, poles, 0.0)?)
    }

    pub(crate) fn links(&self) -> usize {
        self.links
    }

    pub fn physics(&self) -> PendulumPhysics {
        self.phys
    }

    pub fn gains(&self) -> LinkGains {
        self.gains
    }

    /// The same controller on pendulums with other physical constants (model mismatch),
    /// re-checked as by [`Self::new`].
    pub fn with_physics(&self, phys: PendulumPhysics) -> Result<Self, PlantError> {
        Self::new(self.links, phys, self.gains)
    }

    /// [`Self::with_physics`] without the checks (the constants must be admissible): the
    /// perturbed plants of a plant family.
    pub(crate) fn with_physics_unchecked(&self, phys: PendulumPhysics) -> Self {
        Self {
            phys,
            ..self.clone()
        }
    }

    /// The equilibrium (θ, ω, v) of one link for the set-point r (δ = 0).
    pub fn equilibrium(&self, r: f64) -> [f64; 3] {
        let PendulumPhysics {
            mass, length, g, ..
        } = self.phys;
        [
            r,
            0.0,
            -(mass * g * length * r.sin() + self.gains.kp * r) / self.gains.ki,
        ]
    }

    /// The closed-loop matrix of one link's (θ, ω, v), linearised at the set-point r.
    pub(crate) fn linearisation_at(&self, r: f64) -> Matrix {
        let (a, b) = linearised_plant(&self.phys, r);
        let c = Matrix::from_row_major(1, 2, vec![1.0, 0.0]);
        let k = Matrix::from_row_major(1, 2, vec![self.gains.kp, self.gains.kd]);
        let k_i = Matrix::from_row_major(1, 1, vec![self.gains.ki]);
        closed_loop_matrix(&a, &b, &c, &k, &k_i)
    }

    /// Spectral radius of [`Self::linearisation_at`].
    pub(crate) fn spectral_radius_at(&self, r: f64) -> Result<f64, PlantError> {
        Ok(spectral_radius(&self.linearisation_at(r))?.0)
    }

    /// The largest R with a locally exponentially stable equilibrium for every |r| ≤ R: ρ(r)
    /// on a grid of 3601 points over [0, π] (ρ is even and 2π-periodic in r), the first
    /// unstable point refined by 50 bisections.
    pub(crate) fn stable_setpoint_range(&self) -> Result<SetpointRange, PlantError> {
        const GRID: usize = 3600;
        let pi = std::f64::consts::PI;
        let mut worst: f64 = 0.0;
        let mut last_stable = 0.0;
        for i in 0..=GRID {
            let r = pi * i as f64 / GRID as f64;
            let rho = self.spectral_radius_at(r)?;
            if rho.is_nan() || rho >= 1.0 {
                if i == 0 {
                    return Ok(SetpointRange {
                        max_abs: 0.0,
                        worst_radius: rho,
                    });
                }
                let (mut lo, mut hi) = (last_stable, r);
                for _ in 0..50 {
                    let mid = 0.5 * (lo + hi);
                    if self.spectral_radius_at(mid)? < 1.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return Ok(SetpointRange {
                    max_abs: lo,
                    worst_radius: worst.max(self.spectral_radius_at(lo)?),
                });
            }
            worst = worst.max(rho);
            last_stable = r;
        }
        Ok(SetpointRange {
            max_abs: pi,
            worst_radius: worst,
        })
    }

    /// Refuses set-points beyond the stable range (for a configuration's reference range).
    pub(crate) fn check_setpoints(&self, max_abs_r: f64) -> Result<SetpointRange, PlantError> {
        let range = self.stable_setpoint_range()?;
        if max_abs_r.is_nan() || max_abs_r.abs() > range.max_abs {
            return Err(PlantError::new(
                PlantErrorKind::Unstable,
                format!(
                    "set-points up to |r| = {max_abs_r} rad are requested, but the pendulum's base \
                     loop has a locally stable equilibrium only for |r| ≤ {:.6} rad (beyond it the \
                     linearisation's spectral radius is ≥ 1: gravity, (g/l) cos r, outweighs k_p)",
                    range.max_abs
                ),
            ));
        }
        Ok(range)
    }
}

impl Pendulums {
    /// [`Plant::step`]; writes cos θ per link into `cos_theta` if given.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn step_impl(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        x_next: &mut [f64],
        v_next: &mut [f64],
        mut cos_theta: Option<&mut [f64]>,
    ) {
        let PendulumPhysics {
            h, length, b, g, ..
        } = self.phys;
        let inv_inertia = 1.0 / self.phys.inertia();
        let LinkGains { kp, kd, ki } = self.gains;
        for i in 0..self.links {
            let (theta, omega) = (x[2 * i], x[2 * i + 1]);
            let vn = v[i] + (r[i] + delta[i] - theta);
            v_next[i] = vn;
            let tau = -kp * theta - kd * omega - ki * vn;
            let s = match cos_theta.as_deref_mut() {
                Some(rec) => {
                    let (s, c) = theta.sin_cos();
                    rec[i] = c;
                    s
                }
                None => theta.sin(),
            };
            x_next[2 * i] = theta + h * omega;
            x_next[2 * i + 1] =
                omega + h * (-(g / length) * s - b * inv_inertia * omega + tau * inv_inertia);
        }
    }

    /// [`Plant::step_vjp`]; takes cos θ per link from `cos_theta` if given.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn step_vjp_impl(
        &self,
        x: &[f64],
        cos_theta: Option<&[f64]>,
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        let PendulumPhysics {
            h, length, b, g, ..
        } = self.phys;
        let inv_inertia = 1.0 / self.phys.inertia();
        let LinkGains { kp, kd, ki } = self.gains;
        for i in 0..self.links {
            let (g_theta_next, g_omega_next) = (gx_next[2 * i], gx_next[2 * i + 1]);
            let c = match cos_theta {
                Some(rec) => rec[i],
                None => x[2 * i].cos(),
            };
            // ω⁺ depends on τ through h τ/(m l²); τ on v⁺ through −k_i.
            let g_tau = h * inv_inertia * g_omega_next;
            let g_vn = gv_next[i] - ki * g_tau;
            gx[2 * i] += g_theta_next - h * (g / length) * c * g_omega_next - kp * g_tau - g_vn;
            gx[2 * i + 1] +=
                h * g_theta_next + (1.0 - h * b * inv_inertia) * g_omega_next - kd * g_tau;
            gv[i] += g_vn;
            gdelta[i] += g_vn;
        }
    }
}

impl Plant for Pendulums {
    fn state_dim(&self) -> usize {
        2 * self.links
    }

    fn controller_dim(&self) -> usize {
        self.links
    }

    fn reference_dim(&self) -> usize {
        self.links
    }

    /// The angles θ.
    fn tracked(&self) -> &[usize] {
        &self.tracked
    }

    /// The angular velocities ω.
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
        self.step_impl(x, v, delta, r, x_next, v_next, None);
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
        self.step_vjp_impl(x, None, gx_next, gv_next, gx, gv, gdelta);
    }

    /// The torque on each link, τ = −k_p θ − k_d ω − k_i v⁺.
    fn input_dim(&self) -> usize {
        self.links
    }

    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        let LinkGains { kp, kd, ki } = self.gains;
        for (i, tau) in u.iter_mut().enumerate().take(self.links) {
            let (theta, omega) = (x[2 * i], x[2 * i + 1]);
            let vn = v[i] + (r[i] + delta[i] - theta);
            *tau = -kp * theta - kd * omega - ki * vn;
        }
    }

    /// cos θ of every link (the VJP's derivative of sin θ).
    fn record_len(&self) -> usize {
        self.links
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
        self.step_impl(x, v, delta, r, x_next, v_next, Some(record));
    }

    #[inline]
    fn step_vjp_recorded(
        &self,
        x: &[f64],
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
        self.step_vjp_impl(x, Some(record), gx_next, gv_next, gx, gv, gdelta);
    }
}

/// The pendulums' constants that a model mismatch may change, in this order (the step h is
/// not one: it is the controller's too).
pub(crate) const PARAMETERS: [&str; 4] = ["mass", "length", "b", "g"];

impl PendulumPhysics {
    /// The constant called `name` ([`PARAMETERS`]).
    pub fn get(&self, name: &str) -> Option<f64> {
        match name {
            "mass" => Some(self.mass),
            "length" => Some(self.length),
            "b" => Some(self.b),
            "g" => Some(self.g),
            _ => None,
        }
    }

    /// Sets the constant called `name` (ignores other names).
    pub fn set(&mut self, name: &str, value: f64) {
        match name {
            "mass" => self.mass = value,
            "length" => self.length = value,
            "b" => self.b = value,
            "g" => self.g = value,
            _ => {}
        }
    }

    /// Whether a constant must be > 0 (mass, length) rather than ≥ 0 (b, g).
    pub(crate) fn strictly_positive(name: &str) -> bool {
        matches!(name, "mass" | "length")
    }
}
