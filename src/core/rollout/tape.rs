//! The memory of a lockstep block of rollouts (one, or 2, 4, 8 side by side): what the forward
//! pass records for the backward sweep, and the scratch of one step. One [`Tape`] per thread
//! and block width is reused across blocks ([`with_thread_tape`]); a block overwrites
//! everything it reads.
//!
//! Every buffer is structure of arrays ([`crate::core::lanes`]): element i of the block's L
//! rollouts is one lane vector, so the plant ([`Plant::step_lanes`]), the controller and the
//! loss all run on the same layout. With one lane it is the plain per-step layout.

use crate::core::controller::{CompiledController, ControllerTape, ControllerWork};
use crate::core::loss::{LossConfig, ObstaclePair};
use crate::core::plant::Plant;
use crate::core::plant::lanes::set_lane;
use crate::core::rollout::Scenario;

/// The memory of a block of `lanes` rollouts. Step t of the plant state x, the base
/// controller's state v, the offset δ, the reference r, the plant's and the model's records
/// ([`Plant::record_len`]) and the controller's records live in slot t mod `slots`: a rollout
/// with its gradient keeps every step (slots ≥ horizon), a plain simulation only the last two
/// (step t reads step t − 1 alone). A buffer of `width` elements per step holds element i of
/// slot c in lane vector `c · width + i`.
pub struct Tape {
    pub(super) slots: usize,
    pub(super) lanes: usize,
    pub(super) nx: usize,
    pub(super) nv: usize,
    pub(super) nr: usize,
    pub(super) rec_len: usize,
    pub(super) model_rec_len: usize,
    pub(super) x: Vec<f64>,
    pub(super) v: Vec<f64>,
    pub(super) delta: Vec<f64>,
    pub(super) r: Vec<f64>,
    pub(super) plant_rec: Vec<f64>,
    pub(super) model_rec: Vec<f64>,
    pub(super) controller: ControllerTape,
    /// Loss gradient of each step with respect to xₜ and δₜ (recorded in the forward pass:
    /// it depends on nothing later); empty for a simulation.
    pub(super) gloss_x: Vec<f64>,
    pub(super) gloss_delta: Vec<f64>,
    pub(super) work: ControllerWork,
    // Scratch of one step, `lanes` wide.
    pub(super) zeros_x: Vec<f64>,
    pub(super) zeros_v: Vec<f64>,
    pub(super) zeros_r: Vec<f64>,
    pub(super) model_x: Vec<f64>,
    pub(super) model_v: Vec<f64>,
    pub(super) w_hat: Vec<f64>,
    /// The number of velocities.
    pub(super) nvel: usize,
    /// The outputs and velocities of step t for the loss, and the loss's gradients.
    pub(super) pos: Vec<f64>,
    pub(super) vel: Vec<f64>,
    pub(super) gpos: Vec<f64>,
    pub(super) gvel: Vec<f64>,
    /// The loss's obstacle pairs, their constants worked out once per block
    /// ([`Self::fit_loss`]).
    pub(super) obstacle_pairs: Vec<ObstaclePair>,
    // Cotangents carried by the backward sweep.
    pub(super) gx: Vec<f64>,
    pub(super) gv: Vec<f64>,
    pub(super) gdelta: Vec<f64>,
    pub(super) gx_prev: Vec<f64>,
    pub(super) gv_prev: Vec<f64>,
    pub(super) gdelta_prev: Vec<f64>,
    pub(super) g_w_hat: Vec<f64>,
    pub(super) neg_g_w_hat: Vec<f64>,
    /// For an M2 that sees the relative positions (else empty): its further inputs at the
    /// current step, their cotangent, and that of the outputs they come from.
    pub(super) m2_extra: Vec<f64>,
    pub(super) g_m2_extra: Vec<f64>,
    pub(super) g_pos_extra: Vec<f64>,
    /// The block's references rₜ and disturbances wₜ as lane vectors ([`Self::pack_block`]):
    /// the distinct references (nr lane vectors each) and, per step, which one holds; the
    /// disturbances of the steps where some rollout has one (nx lane vectors each, −0 where
    /// a rollout has none: x + (−0) = x for every x, so adding it is no operation) and, per
    /// step, which one holds, if any.
    pub(super) references: Vec<f64>,
    pub(super) reference_at: Vec<usize>,
    pub(super) disturbances: Vec<f64>,
    pub(super) disturbance_at: Vec<Option<usize>>,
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
        let steps = |w: usize| vec![0.0; slots * lanes * w];
        let one = |w: usize| vec![0.0; lanes * w];
        let nvel = plant.velocities().len();
        let extra = controller.m2_extra_len();
        let with_extra = |w: usize| if extra > 0 { one(w) } else { Vec::new() };
        Self {
            slots,
            lanes,
            nx,
            nv,
            nr,
            rec_len,
            model_rec_len: rec_len,
            x: steps(nx),
            v: steps(nv),
            delta: steps(nr),
            r: steps(nr),
            plant_rec: steps(rec_len),
            model_rec: steps(rec_len),
            controller: ControllerTape::new_lanes(controller, slots, backward, lanes),
            gloss_x: grad(nx),
            gloss_delta: grad(nr),
            work: controller.new_work_lanes(nx, nr, lanes),
            zeros_x: one(nx),
            zeros_v: one(nv),
            zeros_r: one(nr),
            model_x: one(nx),
            model_v: one(nv),
            w_hat: one(nx),
            nvel,
            pos: one(nr),
            vel: one(nvel),
            gpos: one(nr),
            gvel: one(nvel),
            obstacle_pairs: Vec::new(),
            gx: one(nx),
            gv: one(nv),
            gdelta: one(nr),
            gx_prev: one(nx),
            gv_prev: one(nv),
            gdelta_prev: one(nr),
            g_w_hat: one(nx),
            neg_g_w_hat: one(nx),
            m2_extra: one(extra),
            g_m2_extra: one(extra),
            g_pos_extra: with_extra(nr),
            references: Vec::new(),
            reference_at: Vec::new(),
            disturbances: Vec::new(),
            disturbance_at: Vec::new(),
        }
    }

    /// Lays out the references and disturbances of the block `scs` (lane q: `scs[q]`) for
    /// steps 0..`horizon` as lane vectors, before the block runs: the closed-loop step then
    /// takes a step's reference and adds its disturbances with whole-vector operations.
    /// Written lane by lane here, long before they are read; written lane by lane within the
    /// step, each store of one lane would stall the vector load that follows it. A reference
    /// that every rollout holds from the step before is laid out once.
    pub(super) fn pack_block<const L: usize>(&mut self, scs: &[&Scenario; L], horizon: usize) {
        let (nx, nr) = (self.nx, self.nr);
        self.references.clear();
        self.reference_at.clear();
        for t in 0..horizon {
            let held = t > 0
                && scs
                    .iter()
                    .all(|sc| std::ptr::eq(sc.reference_at(t), sc.reference_at(t - 1)));
            if held {
                let k = self.reference_at[t - 1];
                self.reference_at.push(k);
                continue;
            }
            let k = self.references.len() / (nr * L);
            self.references.resize((k + 1) * nr * L, 0.0);
            let slot = &mut crate::core::lanes::lanes_mut::<L>(&mut self.references)[k * nr..];
            for (q, sc) in scs.iter().enumerate() {
                set_lane(slot, sc.reference_at(t), q);
            }
            self.reference_at.push(k);
        }
        self.disturbances.clear();
        self.disturbance_at.clear();
        for t in 0..horizon {
            if scs.iter().all(|sc| sc.disturbance_at(t).is_none()) {
                self.disturbance_at.push(None);
                continue;
            }
            let k = self.disturbances.len() / (nx * L);
            self.disturbances.resize((k + 1) * nx * L, -0.0);
            let slot = &mut crate::core::lanes::lanes_mut::<L>(&mut self.disturbances)[k * nx..];
            for (q, sc) in scs.iter().enumerate() {
                if let Some(w) = sc.disturbance_at(t) {
                    // Entries past w's length stay −0 (no disturbance there).
                    set_lane(slot, w, q);
                }
            }
            self.disturbance_at.push(Some(k));
        }
    }

    /// The bytes of its per-step buffers, the controller's included
    /// ([`ControllerTape::step_bytes`]): for a block with its gradient, at most what the
    /// forward pass writes and the backward sweep reads back (less where M2's evaluations are
    /// shared, or where the model is the plant: the model's records are then not written). It
    /// grows with slots × lanes; `cargo bench --bench horizons` times steps on tapes smaller
    /// and larger than a core's L2 cache.
    pub fn step_bytes(&self) -> usize {
        let steps = [
            &self.x,
            &self.v,
            &self.delta,
            &self.r,
            &self.plant_rec,
            &self.model_rec,
            &self.gloss_x,
            &self.gloss_delta,
        ];
        steps.iter().map(|v| v.len()).sum::<usize>() * size_of::<f64>()
            + self.controller.step_bytes()
    }

    /// Whether this tape can hold `slots` steps of `lanes` rollouts of this problem (and
    /// their backward sweep).
    pub(crate) fn fits<P: Plant>(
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
            && self.nvel == plant.velocities().len()
            && self.slots >= slots
            && self.controller.fits(controller, slots, backward, lanes)
            && (!backward || self.gloss_x.len() == self.slots * self.lanes * self.nx)
    }

    /// Makes room for a nominal model whose record has `len` values per step.
    pub(super) fn fit_model(&mut self, len: usize) {
        if self.model_rec_len != len {
            self.model_rec_len = len;
            self.model_rec = vec![0.0; self.slots * self.lanes * len];
        }
    }

    /// Works out the obstacle term's pairs of `loss` for this tape's outputs, for the block
    /// about to run (with no obstacle term, none).
    pub(super) fn fit_loss(&mut self, loss: &LossConfig) {
        loss.obstacle_pairs_into(self.nr / 2, &mut self.obstacle_pairs);
    }

    /// How many of the first `steps` steps of the last block run on this tape evaluated M2
    /// (the others shared the step before's evaluation, [`ControllerTape`]).
    pub fn m2_evaluations(&self, steps: usize) -> usize {
        self.controller.m2_records(steps)
    }

    /// Step t's slot index.
    #[inline]
    pub(super) fn slot(&self, t: usize) -> usize {
        t % self.slots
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
