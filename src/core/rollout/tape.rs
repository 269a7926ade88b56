//! The memory of one rollout: what the forward pass records for the backward sweep, and the
//! scratch of one step. One [`Tape`] per thread is reused across rollouts
//! ([`with_thread_tape`]); a rollout overwrites everything it reads.

use crate::core::controller::{CompiledController, ControllerTape, ControllerWork};
use crate::core::plant::Plant;

/// Per-rollout memory. Step t of the plant state x, the base controller's state v, the
/// offset δ, the plant's own record ([`Plant::record_len`]) and the controller's records
/// live in slot t mod `slots`: a rollout with its gradient keeps every step (slots ≥
/// horizon), a plain simulation only the last two (step t reads step t − 1 alone).
pub struct Tape {
    pub(super) slots: usize,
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
    pub(super) w_hat: Vec<f64>,
    pub(super) pos: Vec<f64>,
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
}

impl Tape {
    /// A tape for `slots` steps; with room for the backward sweep if `backward`.
    pub fn new<P: Plant>(
        plant: &P,
        controller: &CompiledController,
        slots: usize,
        backward: bool,
    ) -> Self {
        let (nx, nv, nr) = (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
        );
        let rec_len = plant.record_len();
        let grad = |w: usize| {
            if backward {
                vec![0.0; slots * w]
            } else {
                Vec::new()
            }
        };
        let (nt, nvel) = (plant.reference_dim(), plant.velocities().len());
        Self {
            slots,
            nx,
            nv,
            nr,
            rec_len,
            x: vec![0.0; slots * nx],
            v: vec![0.0; slots * nv],
            delta: vec![0.0; slots * nr],
            plant_rec: vec![0.0; slots * rec_len],
            controller: ControllerTape::new(controller, slots, backward),
            gloss_x: grad(nx),
            gloss_delta: grad(nr),
            work: controller.new_work(nx, nr),
            zeros_x: vec![0.0; nx],
            zeros_v: vec![0.0; nv],
            zeros_r: vec![0.0; nr],
            model_x: vec![0.0; nx],
            model_v: vec![0.0; nv],
            w_hat: vec![0.0; nx],
            pos: vec![0.0; nt],
            vel: vec![0.0; nvel],
            gpos: vec![0.0; nt],
            gvel: vec![0.0; nvel],
            gx: vec![0.0; nx],
            gv: vec![0.0; nv],
            gdelta: vec![0.0; nr],
            gx_prev: vec![0.0; nx],
            gv_prev: vec![0.0; nv],
            gdelta_prev: vec![0.0; nr],
            g_w_hat: vec![0.0; nx],
            neg_g_w_hat: vec![0.0; nx],
        }
    }

    /// Whether this tape can hold `slots` steps of this problem (and its backward sweep).
    pub fn fits<P: Plant>(
        &self,
        plant: &P,
        controller: &CompiledController,
        slots: usize,
        backward: bool,
    ) -> bool {
        self.nx == plant.state_dim()
            && self.nv == plant.controller_dim()
            && self.nr == plant.reference_dim()
            && self.rec_len == plant.record_len()
            && self.pos.len() == plant.reference_dim()
            && self.vel.len() == plant.velocities().len()
            && self.slots >= slots
            && self.controller.fits(controller, slots, backward)
            && (!backward || self.gloss_x.len() == self.slots * self.nx)
    }

    /// Step t's slot index.
    #[inline]
    pub(super) fn slot(&self, t: usize) -> usize {
        t % self.slots
    }
}

thread_local! {
    /// One reusable tape per thread (rayon's workers live for the whole run). A rollout
    /// overwrites everything it reads, so which thread's tape it gets does not matter.
    static TAPE: std::cell::RefCell<Option<Tape>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` with this thread's tape, (re)sized for the problem if needed.
pub fn with_thread_tape<P: Plant, R>(
    plant: &P,
    controller: &CompiledController,
    horizon: usize,
    f: impl FnOnce(&mut Tape) -> R,
) -> R {
    TAPE.with(|cell| {
        let mut slot = cell.borrow_mut();
        if !slot
            .as_ref()
            .is_some_and(|tape| tape.fits(plant, controller, horizon, true))
        {
            *slot = Some(Tape::new(plant, controller, horizon, true));
        }
        f(slot.as_mut().expect("the tape was just created"))
    })
}
