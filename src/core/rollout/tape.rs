//! The memory of a lockstep block of rollouts (one, or 2, 4, 8 side by side): what the forward
//! pass records for the backward sweep, and the scratch of one step. One [`Tape`] per thread
//! and block width is reused across blocks ([`with_thread_tape`]); a block overwrites
//! everything it reads.
//!
//! The plant side keeps each rollout's vectors contiguous (slot, then lane, then element: the
//! [`Plant`] trait works on one rollout's slices); the controller side is structure of arrays
//! ([`crate::core::lanes`]), and each step moves ŵ, r and δ between the two layouts.

use crate::core::controller::{CompiledController, ControllerTape, ControllerWork};
use crate::core::plant::Plant;

/// The memory of a block of `lanes` rollouts. Step t of the plant state x, the base
/// controller's state v, the offset δ, the plant's own record ([`Plant::record_len`]) and the
/// controller's records live in slot t mod `slots`: a rollout with its gradient keeps every
/// step (slots ≥ horizon), a plain simulation only the last two (step t reads step t − 1
/// alone). Plant-side buffers hold lane q of slot c at `(c · lanes + q) · width`.
pub struct Tape {
    pub(super) slots: usize,
    pub(super) lanes: usize,
    pub(super) nx: usize,
    pub(super) nv: usize,
    pub(super) nr: usize,
    pub(super) rec_len: usize,
    pub(super) x: Vec<f64>,
    pub(super) v: Vec<f64>,
    pub(super) delta: Vec<f64>,
    pub(super) plant_rec: Vec<f64>,
    pub(super) controller: ControllerTape,
    /// Loss gradient of each step with respect to xₜ and δₜ (recorded in the forward pass:
    /// it depends on nothing later); empty for a simulation.
    pub(super) gloss_x: Vec<f64>,
    pub(super) gloss_delta: Vec<f64>,
    pub(super) work: ControllerWork,
    // Scratch of one step.
    pub(super) zeros_x: Vec<f64>,
    pub(super) zeros_v: Vec<f64>,
    pub(super) zeros_r: Vec<f64>,
    pub(super) model_x: Vec<f64>,
    pub(super) model_v: Vec<f64>,
    /// ŵ, r and δ of the block in lanes (structure of arrays), for the controller.
    pub(super) w_hat_lanes: Vec<f64>,
    pub(super) r_lanes: Vec<f64>,
    pub(super) delta_lanes: Vec<f64>,
    /// Sizes of the tracked outputs and of the velocities.
    pub(super) np: usize,
    pub(super) nvel: usize,
    /// Each lane's outputs and velocities (lane-major), and the same in lanes for the loss,
    /// with the loss's gradients.
    pub(super) pos: Vec<f64>,
    pub(super) pos_lanes: Vec<f64>,
    pub(super) vel_lanes: Vec<f64>,
    pub(super) gpos_lanes: Vec<f64>,
    pub(super) gvel_lanes: Vec<f64>,
    pub(super) vel: Vec<f64>,
    pub(super) gpos: Vec<f64>,
    pub(super) gvel: Vec<f64>,
    // Cotangents carried by the backward sweep.
    pub(super) gx: Vec<f64>,
    pub(super) gv: Vec<f64>,
    pub(super) gdelta: Vec<f64>,
    pub(super) gx_prev: Vec<f64>,
    pub(super) gv_prev: Vec<f64>,
    pub(super) gdelta_prev: Vec<f64>,
    pub(super) g_w_hat: Vec<f64>,
    pub(super) neg_g_w_hat: Vec<f64>,
    pub(super) g_w_hat_lanes: Vec<f64>,
    pub(super) g_delta_lanes: Vec<f64>,
}

impl Tape {
    /// A tape for `slots` steps of `lanes` rollouts; with room for the backward sweep if
    /// `backward`.
    pub fn new<P: Plant>(
        plant: &P,
        controller: &CompiledController,
        slots: usize,
        backward: bool,
        lanes: usize,
    ) -> Self {
        let (nx, nv, nr) = (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
        );
        let rec_len = plant.record_len();
        let grad = |w: usize| {
            if backward {
                vec![0.0; slots * lanes * w]
            } else {
                Vec::new()
            }
        };
        let per_lane = |w: usize| vec![0.0; lanes * w];
        let (nt, nvel) = (plant.reference_dim(), plant.velocities().len());
        Self {
            slots,
            lanes,
            nx,
            nv,
            nr,
            rec_len,
            x: vec![0.0; slots * lanes * nx],
            v: vec![0.0; slots * lanes * nv],
            delta: vec![0.0; slots * lanes * nr],
            plant_rec: vec![0.0; slots * lanes * rec_len],
            controller: ControllerTape::new_lanes(controller, slots, backward, lanes),
            gloss_x: grad(nx),
            gloss_delta: grad(nr),
            work: controller.new_work_lanes(nx, nr, lanes),
            zeros_x: vec![0.0; nx],
            zeros_v: vec![0.0; nv],
            zeros_r: vec![0.0; nr],
            model_x: vec![0.0; nx],
            model_v: vec![0.0; nv],
            w_hat_lanes: per_lane(nx),
            r_lanes: per_lane(nr),
            delta_lanes: per_lane(nr),
            np: nt,
            nvel,
            pos: per_lane(nt),
            pos_lanes: per_lane(nt),
            vel_lanes: per_lane(nvel),
            gpos_lanes: per_lane(nt),
            gvel_lanes: per_lane(nvel),
            vel: per_lane(nvel),
            gpos: vec![0.0; nt],
            gvel: vec![0.0; nvel],
            gx: per_lane(nx),
            gv: per_lane(nv),
            gdelta: per_lane(nr),
            gx_prev: per_lane(nx),
            gv_prev: per_lane(nv),
            gdelta_prev: per_lane(nr),
            g_w_hat: vec![0.0; nx],
            neg_g_w_hat: vec![0.0; nx],
            g_w_hat_lanes: per_lane(nx),
            g_delta_lanes: per_lane(nr),
        }
    }

    /// Whether this tape can hold `slots` steps of `lanes` rollouts of this problem (and
    /// their backward sweep).
    pub fn fits<P: Plant>(
        &self,
        plant: &P,
        controller: &CompiledController,
        slots: usize,
        backward: bool,
        lanes: usize,
    ) -> bool {
        self.lanes == lanes
            && self.nx == plant.state_dim()
            && self.nv == plant.controller_dim()
            && self.nr == plant.reference_dim()
            && self.rec_len == plant.record_len()
            && self.np == plant.reference_dim()
            && self.nvel == plant.velocities().len()
            && self.slots >= slots
            && self.controller.fits(controller, slots, backward, lanes)
            && (!backward || self.gloss_x.len() == self.slots * self.lanes * self.nx)
    }

    /// Step t's slot index.
    #[inline]
    pub(super) fn slot(&self, t: usize) -> usize {
        t % self.slots
    }

    /// Where lane q of step t's slot starts in a plant-side buffer of `width` per rollout.
    #[inline]
    pub(super) fn at(&self, t: usize, q: usize, width: usize) -> usize {
        (self.slot(t) * self.lanes + q) * width
    }
}

thread_local! {
    /// One reusable tape per thread and block width (1, 2, 4, 8; rayon's workers live for the
    /// whole run). A block overwrites everything it reads, so which thread's tape it gets does
    /// not matter.
    static TAPES: std::cell::RefCell<[Option<Tape>; 4]> =
        const { std::cell::RefCell::new([None, None, None, None]) };
}

/// Runs `f` with this thread's tape for blocks of `lanes` rollouts, (re)sized for the problem
/// if needed.
pub fn with_thread_tape<P: Plant, R>(
    plant: &P,
    controller: &CompiledController,
    horizon: usize,
    lanes: usize,
    f: impl FnOnce(&mut Tape) -> R,
) -> R {
    debug_assert!(matches!(lanes, 1 | 2 | 4 | 8));
    TAPES.with(|cell| {
        let mut tapes = cell.borrow_mut();
        let slot = &mut tapes[lanes.trailing_zeros() as usize];
        if !slot
            .as_ref()
            .is_some_and(|tape| tape.fits(plant, controller, horizon, true, lanes))
        {
            *slot = Some(Tape::new(plant, controller, horizon, true, lanes));
        }
        f(slot.as_mut().expect("the tape was just created"))
    })
}
