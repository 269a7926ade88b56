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
//! The plants rpb ships are the variants of [`BuiltinPlant`], each in its own file:
//! - [`robots`]: the paper's N point-mass robots with an integral controller.
//!
//! [`family`] holds what model mismatch needs of any built-in plant: its physical constants
//! by name, relative changes of them, and families of perturbed plants.

pub mod family;
pub mod robots;

pub use family::PlantFamily;
pub use robots::{PAPER_KI_AGENT, PAPER_KP_AGENT, RobotPhysics, Robots};

/// A discrete-time plant with a base controller that tracks references.
pub trait Plant: Send + Sync {
    /// Dimension of the plant state x (the disturbance w has the same dimension).
    fn state_dim(&self) -> usize;
    /// Dimension of the base controller's state v.
    fn controller_dim(&self) -> usize;
    /// Dimension of the reference r (and of the offset δ).
    fn reference_dim(&self) -> usize;
    /// Components of x that track r, in the order of r: e = r − x[tracked].
    fn tracked(&self) -> &[usize];
    /// Components of x that are velocities (penalised by the speed term of the loss).
    fn velocities(&self) -> &[usize];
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
}

/// One of the plants rpb ships, as chosen by a config's `[plant]` section. It dispatches
/// [`Plant`] to its variant; the rollout is generic over [`Plant`], so a user's own plant
/// type is used the same way without going through this enum.
#[derive(Clone, Debug, PartialEq)]
pub enum BuiltinPlant {
    Robots(Robots),
}

impl BuiltinPlant {
    /// Its name in configs (`[plant] kind`).
    pub fn kind(&self) -> &'static str {
        match self {
            BuiltinPlant::Robots(_) => "robots",
        }
    }

    /// Duration of one step, in seconds.
    pub fn time_step(&self) -> f64 {
        match self {
            BuiltinPlant::Robots(r) => r.physics().h,
        }
    }

    /// The robots, if this is the robots plant (the metrics of planar agents need them).
    pub fn as_robots(&self) -> Option<&Robots> {
        match self {
            BuiltinPlant::Robots(r) => Some(r),
        }
    }
}

/// Forwards every method of [`Plant`] to the variant.
macro_rules! dispatch {
    ($self:ident, $p:ident => $e:expr) => {
        match $self {
            BuiltinPlant::Robots($p) => $e,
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
}
