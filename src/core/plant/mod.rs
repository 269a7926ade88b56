//! Plants with their base (tracking) controller, behind the [`Plant`] trait — the extension
//! point for users' own systems.
//!
//! A plant here is the paper's "base system": plant state x, base-controller state v, and a
//! reference input r that the base controller tracks, shifted by the rPB offset δ (the
//! reference-governor form). One step is (x⁺, v⁺) = f(x, v, δ, r) + (w, 0); the trait also
//! gives the vector–Jacobian product of f, so that the closed loop can be differentiated
//! whatever the plant, and lets a plant keep values of its step that the VJP at the same
//! point would recompute ([`Plant::step_recorded`], [`Plant::step_vjp_recorded`]; by default
//! nothing is kept — [`Robots`] keeps tanh(q)). The plant knows nothing of controllers,
//! losses or configuration files.
//!
//! # Your own plant
//! The shortest way: write the step once over any [`Scalar`] ([`GenericPlant`]) and wrap it
//! in [`Derived`], which derives the exact VJP and the lockstep forms. For the last bit of
//! speed, implement [`Plant`] for a type of yours and pass it to
//! [`crate::core::rollout::ClosedLoop`], [`crate::experiment::train::fit::fit`] and
//! [`crate::experiment::eval::evaluate_plant`] as the true plant and as the controller's
//! model (the same object: no mismatch). What the closed loop relies on:
//! - **tracking**: for every constant r (in the range you use) and δ = 0, the noise-free loop
//!   (x, v) ↦ f(x, v, 0, r) has an equilibrium with y = r ([`Plant::output`]) that attracts
//!   the states you start from, exponentially — the base controller tracks. Then rPB keeps
//!   it for any δ ∈ ℓp, i.e. for any parameters of M (Theorem 1 of the paper). Integral
//!   action on r + δ − y is the usual way to get it.
//! - **dimensions**: x has [`Plant::state_dim`] components (the disturbance w too), v
//!   [`Plant::controller_dim`], r, δ and y [`Plant::reference_dim`].
//! - **differentiability**: [`Plant::step_vjp`] is the exact VJP of [`Plant::step`] with
//!   respect to (x, v, δ) — r is data, not differentiated — and *adds* into its output
//!   buffers; [`Plant::output_vjp`] is that of [`Plant::output`]. Check both with
//!   [`check::check_vjp`] before training.
//! - **purity**: `step` depends only on its arguments (no interior state), so that rollouts
//!   can run in parallel and give the same bits on any number of threads.
//! - **lockstep (optional)**: a batch runs its rollouts in blocks of up to 8 side by side
//!   ([`Plant::step_lanes`] and its companions, [`lanes`]). By default these call the methods
//!   above lane by lane; a plant may override them with code that works on all lanes at once
//!   (the built-in robots do), giving each lane the bits of the per-rollout methods —
//!   [`check::check_vjp`] compares them bit for bit.
//!
//! The plants rpb ships are the variants of [`BuiltinPlant`], each in its own folder:
//! - [`robots`]: the paper's N point-mass robots with an integral controller;
//! - [`linear`]: x⁺ = A x + B u, y = C x, any sizes, an integral controller designed by LQR,
//!   pole placement or given;
//! - [`pendulum`]: N damped pendulums (single-link arms) under PI-D control (Khalil);
//! - [`equations`]: any plant written as equations (continuous or discrete time) with an
//!   integral base controller designed on its linearisation, or given as equations.
//!
//! [`family`] holds what model mismatch needs of any built-in plant: its physical constants
//! by name, changes of them, and families of perturbed plants; [`error`] the refusals of a
//! plant specification.

pub mod check;
pub mod equations;
pub mod error;
pub mod family;
pub mod lanes;
pub mod linear;
pub mod pendulum;
pub mod robots;

pub use error::{PlantError, PlantErrorKind};

use crate::core::lanes::Lane;
pub use equations::EquationsPlant;
pub use equations::generic::{Derived, GenericPlant, Scalar};
pub use family::{Domain, PlantFamily};
pub use linear::LinearPlant;
pub use pendulum::{LinkGains, PendulumPhysics, Pendulums};
pub use robots::{PAPER_KI_AGENT, PAPER_KP_AGENT, RobotPhysics, Robots};

/// A discrete-time plant with a base controller that tracks references.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// /// p⁺ = p + h u, u = −k_p p − k_i v⁺, with the integrator v⁺ = v + (r + δ − p): at rest
/// /// p = r + δ, so the base controller tracks every constant reference.
/// struct Integrator { h: f64, kp: f64, ki: f64 }
///
/// impl Plant for Integrator {
///     fn state_dim(&self) -> usize { 1 }
///     fn controller_dim(&self) -> usize { 1 }
///     fn reference_dim(&self) -> usize { 1 }
///     fn tracked(&self) -> &[usize] { &[0] }
///     fn velocities(&self) -> &[usize] { &[] }
///     fn step(&self, x: &[f64], v: &[f64], d: &[f64], r: &[f64], xn: &mut [f64], vn: &mut [f64]) {
///         vn[0] = v[0] + (r[0] + d[0] - x[0]);
///         xn[0] = x[0] + self.h * (-self.kp * x[0] - self.ki * vn[0]);
///     }
///     fn step_vjp(
///         &self, _x: &[f64], _v: &[f64], _d: &[f64], _r: &[f64],
///         gxn: &[f64], gvn: &[f64], gx: &mut [f64], gv: &mut [f64], gd: &mut [f64],
///     ) {
///         let g_vn = gvn[0] - self.h * self.ki * gxn[0];
///         gx[0] += (1.0 - self.h * self.kp) * gxn[0] - g_vn;
///         gv[0] += g_vn;
///         gd[0] += g_vn;
///     }
/// }
///
/// let plant = Integrator { h: 0.1, kp: 2.0, ki: -1.0 };
/// let report = check_vjp(&plant, &VjpCheck::default())?;
/// assert!(report.worst_relative_error < 1e-6);
/// # Ok(())
/// # }
/// ```
pub trait Plant: Send + Sync {
    /// Dimension of the plant state x (the disturbance w has the same dimension).
    fn state_dim(&self) -> usize;
    /// Dimension of the base controller's state v.
    fn controller_dim(&self) -> usize;
    /// Dimension of the reference r (and of the offset δ).
    fn reference_dim(&self) -> usize;
    /// Components of x that track r, in the order of r (e = r − `x[tracked]`), when the
    /// outputs are components of x; empty when they are not (then [`Plant::output`] is
    /// overridden).
    fn tracked(&self) -> &[usize];
    /// Components of x that are velocities (penalised by the speed term of the loss); may be
    /// empty.
    fn velocities(&self) -> &[usize];
    /// The tracked outputs y = h(x), in the order of r (length [`Plant::reference_dim`]): the
    /// tracking error is e = r − y. By default y = `x[tracked]`; a plant whose outputs are not
    /// components of x (a linear plant with a general C) overrides this and
    /// [`Plant::output_vjp`].
    #[inline]
    fn output(&self, x: &[f64], y: &mut [f64]) {
        for (yi, &i) in y.iter_mut().zip(self.tracked()) {
            *yi = x[i];
        }
    }
    /// Vector–Jacobian product of [`Plant::output`]: given the cotangent of y, *adds* that
    /// of x.
    #[inline]
    fn output_vjp(&self, x: &[f64], gy: &[f64], gx: &mut [f64]) {
        let _ = x;
        for (g, &i) in gy.iter().zip(self.tracked()) {
            gx[i] += *g;
        }
    }
    /// The noise-free step (x⁺, v⁺) = f(x, v, δ, r).
    fn step(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        x_next: &mut [f64],
        v_next: &mut [f64],
    );
    /// Vector–Jacobian product of [`Plant::step`]: given cotangents of (x⁺, v⁺), *adds* the
    /// cotangents of x, v and δ.
    #[allow(clippy::too_many_arguments)]
    fn step_vjp(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    );
    /// Dimension of the input u that the base controller applies to the plant, as
    /// [`Plant::input`] reports it; 0 (the default) when the plant does not say (a plant
    /// written as one step function, whose input stays inside it).
    fn input_dim(&self) -> usize {
        0
    }
    /// The base controller's input uₜ at the point of a [`Plant::step`] (length
    /// [`Plant::input_dim`]): the u with which that step moves x. Reported only (a rollout's
    /// `inputs`), never differentiated. The default, for `input_dim` 0, writes nothing.
    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        let _ = (x, v, delta, r, u);
    }
    /// Length of what [`Plant::step_recorded`] keeps for [`Plant::step_vjp_recorded`]: values
    /// of the step that its VJP would otherwise recompute (0, the default: nothing).
    fn record_len(&self) -> usize {
        0
    }
    /// [`Plant::step`], also writing `record` (length [`Plant::record_len`]).
    #[allow(clippy::too_many_arguments)]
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
        let _ = record;
        self.step(x, v, delta, r, x_next, v_next);
    }
    /// [`Plant::step_vjp`] at the point of a [`Plant::step_recorded`] call, given its record.
    #[allow(clippy::too_many_arguments)]
    fn step_vjp_recorded(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        record: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        let _ = record;
        self.step_vjp(x, v, delta, r, gx_next, gv_next, gx, gv, gdelta);
    }

    // The lockstep form ([`lanes`]): L rollouts side by side, each argument a slice of lane
    // vectors (element i of every rollout is one `[f64; L]`). Optional: by default each runs
    // the per-rollout method above lane by lane. Lane q must give exactly the bits of the
    // per-rollout call on lane q's values.

    /// [`Plant::step_recorded`] for L rollouts in lockstep.
    #[allow(clippy::too_many_arguments)]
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
    ) where
        Self: Sized,
    {
        lanes::step_per_lane(self, x, v, delta, r, x_next, v_next, record);
    }
    /// [`Plant::step_vjp_recorded`] for L rollouts in lockstep (adds, like it).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn step_vjp_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        record: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) where
        Self: Sized,
    {
        lanes::step_vjp_per_lane(
            self, x, v, delta, r, record, gx_next, gv_next, gx, gv, gdelta,
        );
    }
    /// [`Plant::output`] for L rollouts in lockstep.
    #[inline]
    fn output_lanes<const L: usize>(&self, x: &[Lane<L>], y: &mut [Lane<L>])
    where
        Self: Sized,
    {
        lanes::output_per_lane(self, x, y);
    }
    /// [`Plant::output_vjp`] for L rollouts in lockstep (adds, like it).
    #[inline]
    fn output_vjp_lanes<const L: usize>(&self, x: &[Lane<L>], gy: &[Lane<L>], gx: &mut [Lane<L>])
    where
        Self: Sized,
    {
        lanes::output_vjp_per_lane(self, x, gy, gx);
    }
}

/// One of the plants rpb ships, as chosen by a config's `[plant]` section. It dispatches
/// [`Plant`] to its variant; the rollout is generic over [`Plant`], so a user's own plant
/// type is used the same way without going through this enum.
// One plant is built per experiment (and per plant-family draw): the size of the linear
// variant costs nothing, and a Box would add an indirection to every step's dispatch.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // The config's [plant] section, with its base controller.
/// let plant: &BuiltinPlant = &exp.plant;
/// assert_eq!((plant.state_dim(), plant.reference_dim()), (8, 4)); // two planar robots
/// # Ok(())
/// # }
/// ```
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum BuiltinPlant {
    Robots(Robots),
    Linear(LinearPlant),
    Pendulum(Pendulums),
    Equations(EquationsPlant),
}

impl BuiltinPlant {
    /// Its name in configs (`[plant] kind`).
    pub fn kind(&self) -> &'static str {
        match self {
            BuiltinPlant::Robots(_) => "robots",
            BuiltinPlant::Linear(_) => "linear",
            BuiltinPlant::Pendulum(_) => "pendulum",
            BuiltinPlant::Equations(_) => "equations",
        }
    }

    /// The names of the kinds, in the order of the variants.
    pub(crate) const KINDS: [&'static str; 4] = ["robots", "linear", "pendulum", "equations"];

    /// Duration of one step, in seconds.
    pub fn time_step(&self) -> f64 {
        match self {
            BuiltinPlant::Robots(r) => r.physics().h,
            BuiltinPlant::Linear(l) => l.time_step(),
            BuiltinPlant::Pendulum(p) => p.physics().h,
            BuiltinPlant::Equations(e) => e.time_step(),
        }
    }

    /// The robots, if this is the robots plant (the metrics of planar agents need them).
    pub fn as_robots(&self) -> Option<&Robots> {
        match self {
            BuiltinPlant::Robots(r) => Some(r),
            _ => None,
        }
    }

    /// Refuses a plant whose base loop does not track: a linear loop that is not Schur
    /// stable, pendulums whose hanging set-point is unstable (the robots' loop is checked
    /// where its gains are made).
    pub(crate) fn check_base_loop(&self) -> Result<(), PlantError> {
        match self {
            BuiltinPlant::Robots(_) => Ok(()),
            BuiltinPlant::Linear(l) => l.check_stable(),
            BuiltinPlant::Pendulum(p) => p.with_physics(p.physics()).map(|_| ()),
            BuiltinPlant::Equations(e) => e.check_base_loop(),
        }
    }
}

/// Forwards every method of [`Plant`] to the variant.
macro_rules! dispatch {
    ($self:ident, $p:ident => $e:expr) => {
        match $self {
            BuiltinPlant::Robots($p) => $e,
            BuiltinPlant::Linear($p) => $e,
            BuiltinPlant::Pendulum($p) => $e,
            BuiltinPlant::Equations($p) => $e,
        }
    };
}

impl Plant for BuiltinPlant {
    #[inline]
    fn state_dim(&self) -> usize {
        dispatch!(self, p => p.state_dim())
    }
    #[inline]
    fn controller_dim(&self) -> usize {
        dispatch!(self, p => p.controller_dim())
    }
    #[inline]
    fn reference_dim(&self) -> usize {
        dispatch!(self, p => p.reference_dim())
    }
    #[inline]
    fn tracked(&self) -> &[usize] {
        dispatch!(self, p => p.tracked())
    }
    #[inline]
    fn velocities(&self) -> &[usize] {
        dispatch!(self, p => p.velocities())
    }
    #[inline]
    fn output(&self, x: &[f64], y: &mut [f64]) {
        dispatch!(self, p => p.output(x, y))
    }
    #[inline]
    fn output_vjp(&self, x: &[f64], gy: &[f64], gx: &mut [f64]) {
        dispatch!(self, p => p.output_vjp(x, gy, gx))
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
        dispatch!(self, p => p.step(x, v, delta, r, x_next, v_next))
    }
    #[inline]
    fn step_vjp(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        dispatch!(self, p => p.step_vjp(x, v, delta, r, gx_next, gv_next, gx, gv, gdelta))
    }
    #[inline]
    fn input_dim(&self) -> usize {
        dispatch!(self, p => p.input_dim())
    }
    #[inline]
    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        dispatch!(self, p => p.input(x, v, delta, r, u))
    }
    #[inline]
    fn record_len(&self) -> usize {
        dispatch!(self, p => p.record_len())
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
        dispatch!(self, p => p.step_recorded(x, v, delta, r, x_next, v_next, record))
    }
    #[inline]
    fn step_vjp_recorded(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        record: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        dispatch!(self, p => p.step_vjp_recorded(x, v, delta, r, record, gx_next, gv_next, gx, gv, gdelta))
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
        dispatch!(self, p => p.step_lanes(x, v, delta, r, x_next, v_next, record))
    }
    #[inline]
    fn step_vjp_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        record: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) {
        dispatch!(self, p => p.step_vjp_lanes(x, v, delta, r, record, gx_next, gv_next, gx, gv, gdelta))
    }
    #[inline]
    fn output_lanes<const L: usize>(&self, x: &[Lane<L>], y: &mut [Lane<L>]) {
        dispatch!(self, p => p.output_lanes(x, y))
    }
    #[inline]
    fn output_vjp_lanes<const L: usize>(&self, x: &[Lane<L>], gy: &[Lane<L>], gx: &mut [Lane<L>]) {
        dispatch!(self, p => p.output_vjp_lanes(x, gy, gx))
    }
}
