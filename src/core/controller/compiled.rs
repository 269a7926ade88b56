//! The operator M ready for time stepping: [`CompiledController`] is derived from a
//! [`Controller`] once per parameter update and runs one step forward
//! ([`CompiledController::step`]) or one step's vector–Jacobian product
//! ([`CompiledController::step_vjp`]); [`ControllerTape`] holds what a horizon of steps
//! records for the backward pass and for the parameter gradients
//! ([`ControllerTape::accumulate`]). The closed loop ([`crate::core::rollout`]) and the gain
//! searches of `rpb certify` use the same tape.

use super::{ControllerGrads, Variant};
use crate::core::lanes::{LaneView, lanes, lanes_mut, map1, map2, map2_assign, per_element};
use crate::core::linalg::TapeView;
use crate::core::mlp::CompiledMlp;
use crate::core::ren::{CompiledRen, RenLaneTape, RenTape};

/// The controller ready for time stepping.
pub struct CompiledController {
    pub variant: Variant,
    pub amplification: f64,
    pub m1_bound: Option<f64>,
    pub ren: Option<CompiledRen>,
    pub mlp: Option<CompiledMlp>,
    /// Whether M1's input is [ŵ, Δr] (Δrₜ = rₜ − rₜ₋₁, r₋₁ = 0) rather than ŵ alone
    /// ([`super::M1Inputs`]).
    pub m1_reference_change: bool,
    /// Whether M2's input is [ŵ, r, (pᵢ − pⱼ)_{i<j}] rather than [ŵ, r]
    /// ([`super::M2Inputs`]).
    pub m2_relative_positions: bool,
}

/// One step's controller buffers (views into a tape or into single-step scratch): the REN
/// step vector s = [ξ; ŵ; w] (s = [ξ; ŵ; Δr; w] for a reference-aware M1), ξ⁺, the REN output
/// y and the MLP activations (input [ŵ, r] first — [ŵ, r, pᵢ − pⱼ] for an M2 that sees the
/// relative positions —, output last).
pub struct StepMut<'a, const L: usize> {
    pub s: &'a mut [[f64; L]],
    pub xi_next: &'a mut [[f64; L]],
    pub y: &'a mut [[f64; L]],
    pub acts: &'a mut [[f64; L]],
}

/// Read-only view of what [`CompiledController::step`] recorded.
#[derive(Clone, Copy)]
pub struct StepRef<'a, const L: usize> {
    pub s: &'a [[f64; L]],
    pub xi_next: &'a [[f64; L]],
    pub y: &'a [[f64; L]],
    pub acts: &'a [[f64; L]],
}

/// One step's recorded cotangents (views into a tape): of the REN output y, the total of
/// the REN's next state ξ⁺, of the REN pre-activations, and of the MLP pre-activations.
pub struct CotMut<'a, const L: usize> {
    pub gy: &'a mut [[f64; L]],
    pub g_xi: &'a mut [[f64; L]],
    pub gz: &'a mut [[f64; L]],
    pub mlp_gz: &'a mut [[f64; L]],
}

/// Scratch for the controller's backward step; carries the cotangent of the REN state from
/// one step to the previous one. Sized for `lanes` rollouts in lockstep.
pub struct ControllerWork {
    lanes: usize,
    g_xi: Vec<f64>,
    g_s: Vec<f64>,
    gm: Vec<f64>,
    g_in: Vec<f64>,
    /// Per lane, the M2 output cotangents of the later steps of a run of repeated M2 inputs,
    /// summed until the step that evaluated M2 for the run ([`ControllerTape`]); the lanes
    /// with a sum pending.
    m2_run: Vec<f64>,
    m2_pending: u8,
}

impl CompiledController {
    /// Sizes of the per-step buffers: (s, ξ, y, acts).
    pub(crate) fn step_sizes(&self) -> (usize, usize, usize, usize) {
        let (k, n, p) = self.ren.as_ref().map_or((0, 0, 0), |r| {
            (r.step_len(), r.dims().state, r.dims().output)
        });
        let a = self.mlp.as_ref().map_or(0, CompiledMlp::activations_len);
        (k, n, p, a)
    }

    /// Sizes of the per-step cotangent records: (REN pre-activations l, MLP pre-activations).
    pub(crate) fn cotangent_sizes(&self) -> (usize, usize) {
        (
            self.ren.as_ref().map_or(0, |r| r.dims().nl),
            self.mlp.as_ref().map_or(0, CompiledMlp::cotangents_len),
        )
    }

    /// How many inputs M2 receives after [ŵ, r]: the N(N − 1) relative coordinates pᵢ − pⱼ
    /// (i < j) of N planar agents for an M2 that sees them, else 0.
    pub(crate) fn m2_extra_len(&self) -> usize {
        match (&self.mlp, self.m2_relative_positions) {
            (Some(m), true) => super::M2Inputs::WITH_RELATIVE_POSITIONS.extra_len(m.output_dim()),
            _ => 0,
        }
    }

    /// The length of the reference change Δr that M1 receives: the reference's size for a
    /// reference-aware M1, else 0.
    pub(crate) fn reference_change_len(&self) -> usize {
        match (&self.ren, self.m1_reference_change) {
            (Some(r), true) => r.dims().output,
            _ => 0,
        }
    }

    pub fn new_work(&self, state_dim: usize, reference_dim: usize) -> ControllerWork {
        self.new_work_lanes(state_dim, reference_dim, 1)
    }

    /// Scratch for a lockstep block of `lanes` rollouts.
    pub(crate) fn new_work_lanes(
        &self,
        state_dim: usize,
        reference_dim: usize,
        lanes: usize,
    ) -> ControllerWork {
        let (k, n, _, _) = self.step_sizes();
        let m2_in = state_dim + reference_dim + self.m2_extra_len();
        ControllerWork {
            lanes,
            g_xi: vec![0.0; n * lanes],
            g_s: vec![0.0; k * lanes],
            gm: vec![0.0; reference_dim * lanes],
            g_in: vec![0.0; m2_in * lanes],
            m2_run: vec![0.0; reference_dim * lanes],
            m2_pending: 0,
        }
    }

    /// Resets the cotangent of the REN state (start of a backward sweep).
    pub fn reset_work(&self, work: &mut ControllerWork) {
        work.reset(work.lanes);
    }
}

impl ControllerWork {
    /// Resets the cotangent of the REN state (and the pending M2 sums) for a backward sweep
    /// of `lanes` rollouts.
    pub(crate) fn reset(&mut self, lanes: usize) {
        debug_assert_eq!(self.lanes, lanes);
        self.g_xi.fill(0.0);
        self.m2_run.fill(0.0);
        self.m2_pending = 0;
    }
}

/// The lanes (bit q for lane q) in which `a` and `b` hold the same bits in every element.
#[inline]
fn equal_lanes<const L: usize>(a: &[[f64; L]], b: &[[f64; L]]) -> u8 {
    let mut differ = 0u8;
    for (x, y) in a.iter().zip(b) {
        per_element::<L>();
        for q in 0..L {
            differ |= u8::from(x[q].to_bits() != y[q].to_bits()) << q;
        }
    }
    all_lanes::<L>() & !differ
}

/// Every lane of an L-wide block (L ≤ 8).
#[inline]
const fn all_lanes<const L: usize>() -> u8 {
    ((1u16 << L) - 1) as u8
}

impl CompiledController {
    /// One step of L rollouts in lockstep (lane q of every buffer is rollout q;
    /// [`crate::core::lanes`]): given the REN state in `cur.s[..n]`, the reconstructed
    /// disturbance ŵ, the reference r, its change Δr (empty unless M1 is reference-aware,
    /// [`Self::reference_change_len`]) and M2's further inputs (the relative positions; empty
    /// unless M2 sees them, [`Self::m2_extra_len`]), fills the rest of `cur` and writes δ.
    /// Unless `m2_fresh`, `cur.acts` already holds M2's evaluation at this (ŵ, r) in every
    /// lane, and M2 is not evaluated again.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn step<const L: usize>(
        &self,
        w_hat: &[[f64; L]],
        r: &[[f64; L]],
        r_change: &[[f64; L]],
        m2_extra: &[[f64; L]],
        cur: StepMut<'_, L>,
        delta: &mut [[f64; L]],
        m2_fresh: bool,
    ) {
        let a = self.amplification;
        match self.variant {
            Variant::Base => delta.fill([0.0; L]),
            Variant::Bpb | Variant::Rpb => {
                let ren = self.ren.as_ref().expect("REN present for rPB/bPB");
                let n = ren.dims().state;
                let nx = w_hat.len();
                debug_assert_eq!(r_change.len(), self.reference_change_len());
                cur.s[n..n + nx].copy_from_slice(w_hat);
                cur.s[n + nx..n + nx + r_change.len()].copy_from_slice(r_change);
                // M1 and M2 are independent until their product: M2's pieces go between
                // the links of M1's tanh chain, so that the processor works on them while it
                // waits for each tanh (the same operations, so the same bits).
                let mut z = ren.chain_start(cur.s);
                debug_assert_eq!(m2_extra.len(), self.m2_extra_len());
                let mlp_pieces = match &self.mlp {
                    Some(mlp) if m2_fresh => {
                        let nr = r.len();
                        cur.acts[..nx].copy_from_slice(w_hat);
                        cur.acts[nx..nx + nr].copy_from_slice(r);
                        cur.acts[nx + nr..nx + nr + m2_extra.len()].copy_from_slice(m2_extra);
                        mlp.forward_pieces()
                    }
                    _ => 0,
                };
                let links = ren.dims().nl;
                for j in 0..links.max(mlp_pieces) {
                    if j < links {
                        z = ren.chain_link(cur.s, j, z);
                    }
                    if let Some(mlp) = &self.mlp
                        && j < mlp_pieces
                    {
                        mlp.forward_piece(cur.acts, j);
                    }
                }
                ren.chain_end(cur.s, cur.xi_next, cur.y);
                // The saturated output replaces y on the tape: its derivative 1 − (y/A)² is
                // a function of it.
                if let Some(bound) = self.m1_bound {
                    for y in cur.y.iter_mut().flatten() {
                        *y = bound * (*y / bound).tanh();
                    }
                }
                if self.mlp.is_some() {
                    let m = &cur.acts[cur.acts.len() - delta.len()..];
                    map2(delta, cur.y, m, |y, mi| a * y * mi);
                } else {
                    map1(delta, cur.y, |y| a * y);
                }
            }
        }
    }

    /// Vector–Jacobian product of one step: from the cotangent of δ (and, in `work`, that of
    /// the next REN state), *adds* the cotangent of ŵ into `g_w_hat` (if given) and that of
    /// M2's further inputs into `g_m2_extra` (if given), records this step's cotangents in
    /// `cot`, and leaves in `work` the cotangent of this step's REN state. The cotangent of a reference-aware M1's Δr is dropped: Δr is data (nothing
    /// learnable lies upstream of it); the REN's weight gradients see Δr through the tape.
    ///
    /// `m2_repeat` are the lanes whose M2 input is the previous step's (always none unless
    /// the tape shares M2's evaluations, [`ControllerTape`]; then there is no `g_w_hat`):
    /// their M2 output cotangent is added to the lane's pending sum instead of being pulled
    /// back through M2 here, and the first step of the run pulls back its own plus the sum —
    /// M2's pull-back is linear in the cotangent and its Jacobian the same along the run. With
    /// every lane repeating, M2's pull-back is skipped (`cot.mlp_gz` is then not written).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn step_vjp<const L: usize>(
        &self,
        rec: StepRef<'_, L>,
        g_delta: &[[f64; L]],
        mut g_w_hat: Option<&mut [[f64; L]]>,
        g_m2_extra: Option<&mut [[f64; L]]>,
        cot: CotMut<'_, L>,
        work: &mut ControllerWork,
        m2_repeat: u8,
    ) {
        debug_assert_eq!(work.lanes, L);
        debug_assert!(m2_repeat == 0 || g_w_hat.is_none());
        let a = self.amplification;
        let Some(ren) = &self.ren else { return };
        let g_s = lanes_mut::<L>(&mut work.g_s);
        match &self.mlp {
            Some(mlp) => {
                let m = &rec.acts[rec.acts.len() - g_delta.len()..];
                let gm = lanes_mut::<L>(&mut work.gm);
                for i in 0..g_delta.len() {
                    per_element::<L>();
                    let (gd, mi, yi) = (g_delta[i], m[i], rec.y[i]);
                    cot.gy[i] = std::array::from_fn(|q| a * gd[q] * mi[q]);
                    gm[i] = std::array::from_fn(|q| a * gd[q] * yi[q]);
                }
                if m2_repeat | work.m2_pending != 0 {
                    let run = lanes_mut::<L>(&mut work.m2_run);
                    for q in 0..L {
                        let bit = 1u8 << q;
                        if m2_repeat & bit != 0 {
                            for (s, g) in run.iter_mut().zip(gm.iter_mut()) {
                                per_element::<L>();
                                s[q] += g[q];
                                g[q] = 0.0;
                            }
                            work.m2_pending |= bit;
                        } else if work.m2_pending & bit != 0 {
                            for (s, g) in run.iter_mut().zip(gm.iter_mut()) {
                                per_element::<L>();
                                g[q] += s[q];
                                s[q] = 0.0;
                            }
                            work.m2_pending &= !bit;
                        }
                    }
                }
                if m2_repeat != all_lanes::<L>() {
                    let n_in = mlp.input_dim();
                    let g_in = &mut lanes_mut::<L>(&mut work.g_in)[..n_in];
                    let want_in = g_w_hat.is_some() || g_m2_extra.is_some();
                    mlp.backward_lanes(rec.acts, gm, want_in.then_some(&mut *g_in), cot.mlp_gz);
                    if let Some(g_w_hat) = g_w_hat.as_deref_mut() {
                        // M2's input is [ŵ, r, extra]: ŵ's block is the first.
                        let nx = g_w_hat.len();
                        map2_assign(g_w_hat, &g_in[..nx], |g, gi| g + gi);
                    }
                    if let Some(g_extra) = g_m2_extra {
                        // M2's input is [ŵ, r, extra]: the extra block is the last.
                        let off = n_in - g_extra.len();
                        map2_assign(g_extra, &g_in[off..], |g, gi| g + gi);
                    }
                }
            }
            None => {
                map1(cot.gy, g_delta, |gd| a * gd);
            }
        }
        if let Some(bound) = self.m1_bound {
            for (g, ys) in cot.gy.iter_mut().flatten().zip(rec.y.iter().flatten()) {
                let t = ys / bound;
                *g *= 1.0 - t * t;
            }
        }
        let g_xi = lanes_mut::<L>(&mut work.g_xi);
        cot.g_xi.copy_from_slice(g_xi);
        ren.step_vjp_lanes(rec.s, cot.gy, cot.g_xi, cot.gz, g_s);
        let n = ren.dims().state;
        if let Some(g_w_hat) = g_w_hat {
            let nx = g_w_hat.len();
            map2_assign(g_w_hat, &g_s[n..n + nx], |g, gi| g + gi);
        }
        g_xi.copy_from_slice(&g_s[..n]);
    }
}

/// What a run of controller steps records for the backward pass: per step, the REN step
/// vector s = [ξ; ŵ; w], ξ⁺, the REN output y and the MLP activations (input [ŵ, r] first,
/// output last); and, filled by the backward sweep, each step's cotangents (of y, of ξ⁺ in
/// total, of the REN and of the MLP pre-activations), which [`Self::accumulate`] turns into
/// parameter gradients. `slots` steps are kept, step t in slot t mod slots: the whole horizon
/// for a gradient, two for a plain simulation (step t reads only step t − 1's ξ⁺).
///
/// A tape holds `lanes` rollouts in lockstep ([`crate::core::lanes`]): every element is
/// `lanes` wide (element-major, lane-minor); with one lane it is the plain per-step layout.
///
/// M2's evaluations can be shared ([`Self::share_m2`]): M2 is a function of its input
/// (ŵₜ, rₜ) alone, and without model mismatch or disturbances after x₀ its input repeats
/// step after step (ŵₜ = 0 for t ≥ 1 exactly, r constant or piecewise constant). A step whose
/// input has the bits of the previous step's in every lane then uses that step's M2 record
/// instead of evaluating M2 again (the same bits as evaluating it), and the backward sweep
/// pulls M2's output cotangents of a run of repeats back once, at the run's first step
/// ([`CompiledController::step_vjp`]); the parameter gradients sum over M2's records, not
/// over the steps. That needs no cotangent of ŵ from M2: it is for a simulation and for a
/// closed loop whose model is the plant (ŵ is data then).
///
/// For a reference-aware M1 the tape also keeps each step's reference and forms M1's Δrₜ =
/// rₜ − rₜ₋₁ from the slot of step t − 1 (r₋₁ = 0, so Δr₀ = r₀): the callers pass r as
/// before. M2's input, hence its sharing, does not involve Δr.
pub struct ControllerTape {
    slots: usize,
    lanes: usize,
    /// (s, ξ, y, acts) per step, in elements.
    sizes: (usize, usize, usize, usize),
    /// (REN pre-activations, MLP pre-activations) per step; empty without cotangents.
    cot_sizes: (usize, usize),
    s: Vec<f64>,
    xi_next: Vec<f64>,
    y: Vec<f64>,
    acts: Vec<f64>,
    gy: Vec<f64>,
    g_xi: Vec<f64>,
    gz: Vec<f64>,
    mlp_gz: Vec<f64>,
    /// Whether M2's evaluations are shared between steps with the same input.
    share_m2: bool,
    /// Per step slot: the M2 record (acts, mlp_gz) the step uses, and the lanes whose M2
    /// input is the previous step's (all of them: the record is the previous step's).
    m2_record: Vec<usize>,
    m2_repeat: Vec<u8>,
    /// For a reference-aware M1 (else empty): the reference of each step slot, and this
    /// step's change Δrₜ = rₜ − rₜ₋₁ (r₋₁ = 0), `r_change_len` elements per step.
    r_change_len: usize,
    r_slots: Vec<f64>,
    r_change: Vec<f64>,
    /// The number of M2's inputs after [ŵ, r] ([`CompiledController::m2_extra_len`]).
    m2_extra_len: usize,
}

impl ControllerTape {
    /// A tape of `slots` steps of one rollout for `c`; with room for the cotangents if
    /// `backward`.
    pub fn new(c: &CompiledController, slots: usize, backward: bool) -> Self {
        Self::new_lanes(c, slots, backward, 1)
    }

    /// A tape of `slots` steps of `lanes` rollouts in lockstep.
    pub fn new_lanes(c: &CompiledController, slots: usize, backward: bool, lanes: usize) -> Self {
        let (k, n, p, a) = c.step_sizes();
        let (l, g) = c.cotangent_sizes();
        let q = c.reference_change_len();
        let buf = |w: usize| vec![0.0; slots * w * lanes];
        let cot = |w: usize| {
            if backward { buf(w) } else { Vec::new() }
        };
        Self {
            slots,
            lanes,
            sizes: (k, n, p, a),
            cot_sizes: (l, g),
            s: buf(k),
            xi_next: buf(n),
            y: buf(p),
            acts: buf(a),
            gy: cot(p),
            g_xi: cot(n),
            gz: cot(l),
            mlp_gz: cot(g),
            share_m2: !backward && c.m2_extra_len() == 0,
            m2_record: (0..slots).collect(),
            m2_repeat: vec![0; slots],
            r_change_len: q,
            r_slots: buf(q),
            r_change: vec![0.0; q * lanes],
            m2_extra_len: c.m2_extra_len(),
        }
    }

    /// Shares M2's evaluations between steps with the same M2 input (see the type's notes);
    /// on by default for a tape without a backward sweep. The caller of
    /// [`Self::step_vjp_lanes`] then takes no cotangent of ŵ. Never for an M2 that sees the
    /// relative positions (its input moves with the robots, and the backward sweep needs its
    /// input cotangent at every step).
    pub(crate) fn share_m2(&mut self, on: bool) {
        self.share_m2 = on && self.m2_extra_len == 0;
    }

    /// How many M2 records the first `steps` steps use: on a tape that keeps every step
    /// (slots ≥ steps), `steps` without sharing; on a ring of fewer slots at most the slots.
    pub(crate) fn m2_records(&self, steps: usize) -> usize {
        match steps {
            0 => 0,
            _ => self.m2_record[(steps - 1) % self.slots] + 1,
        }
    }

    /// Whether this tape can record `slots` steps of `c` (and their cotangents if `backward`)
    /// for `lanes` rollouts.
    pub(crate) fn fits(
        &self,
        c: &CompiledController,
        slots: usize,
        backward: bool,
        lanes: usize,
    ) -> bool {
        self.sizes == c.step_sizes()
            && self.cot_sizes == c.cotangent_sizes()
            && self.r_change_len == c.reference_change_len()
            && self.m2_extra_len == c.m2_extra_len()
            && self.lanes == lanes
            && self.slots >= slots
            && (!backward || self.gy.len() == self.slots * self.sizes.2 * self.lanes)
    }

    /// The bytes of its per-step records and cotangents: at most what a block writes and its
    /// backward sweep reads back (a shared M2 evaluation's records are written once).
    pub fn step_bytes(&self) -> usize {
        let records = [
            &self.s,
            &self.xi_next,
            &self.y,
            &self.acts,
            &self.gy,
            &self.g_xi,
            &self.gz,
            &self.mlp_gz,
            &self.r_slots,
        ];
        records.iter().map(|v| v.len()).sum::<usize>() * size_of::<f64>()
    }

    pub fn slots(&self) -> usize {
        self.slots
    }

    /// Step t of `c` for one rollout (a one-lane tape): the REN state carried over from step
    /// t − 1 (zero at t = 0), the reconstructed disturbance ŵ and the reference r give δ (a
    /// reference-aware M1 also reads step t − 1's reference: steps run in order from t = 0).
    /// For a controller whose M2 takes no further inputs (an operator of (ŵ, r) alone).
    #[inline]
    pub fn step(
        &mut self,
        c: &CompiledController,
        t: usize,
        w_hat: &[f64],
        r: &[f64],
        delta: &mut [f64],
    ) {
        assert_eq!(
            c.m2_extra_len(),
            0,
            "an M2 that sees the relative positions needs them: step_lanes"
        );
        self.step_lanes::<1>(c, t, lanes(w_hat), lanes(r), &[], lanes_mut(delta));
    }

    /// Step t of the tape's L rollouts in lockstep; `m2_extra` are M2's further inputs (the
    /// relative positions, [`CompiledController::m2_extra_len`] lane vectors; empty without).
    #[inline(always)]
    pub fn step_lanes<const L: usize>(
        &mut self,
        c: &CompiledController,
        t: usize,
        w_hat: &[[f64; L]],
        r: &[[f64; L]],
        m2_extra: &[[f64; L]],
        delta: &mut [[f64; L]],
    ) {
        debug_assert_eq!(self.lanes, L);
        let (k, n, p, a) = self.sizes;
        let cur = t % self.slots;
        let s = lanes_mut::<L>(&mut self.s);
        let xi_next = lanes_mut::<L>(&mut self.xi_next);
        if n > 0 {
            if t == 0 {
                s[cur * k..cur * k + n].fill([0.0; L]);
            } else {
                let prev = (t - 1) % self.slots;
                s[cur * k..cur * k + n].copy_from_slice(&xi_next[prev * n..(prev + 1) * n]);
            }
        }
        let q = self.r_change_len;
        if q > 0 {
            let r_slots = lanes_mut::<L>(&mut self.r_slots);
            let dr = lanes_mut::<L>(&mut self.r_change);
            if t == 0 {
                dr.copy_from_slice(r);
            } else {
                let prev = (t - 1) % self.slots;
                map2(dr, r, &r_slots[prev * q..], |now, before| now - before);
            }
            // After reading step t − 1's slot (the same one when slots = 1).
            r_slots[cur * q..(cur + 1) * q].copy_from_slice(r);
        }
        let acts = lanes_mut::<L>(&mut self.acts);
        let (record, repeat) = if !self.share_m2 || a == 0 {
            (cur, 0)
        } else if t == 0 {
            (0, 0)
        } else {
            let before = self.m2_record[(t - 1) % self.slots];
            let input = &acts[before * a..before * a + w_hat.len() + r.len()];
            let (w_before, r_before) = input.split_at(w_hat.len());
            let same = equal_lanes(w_before, w_hat) & equal_lanes(r_before, r);
            if same == all_lanes::<L>() {
                (before, same)
            } else {
                ((before + 1) % self.slots, same)
            }
        };
        self.m2_record[cur] = record;
        self.m2_repeat[cur] = repeat;
        let bufs = StepMut {
            s: &mut s[cur * k..(cur + 1) * k],
            xi_next: &mut xi_next[cur * n..(cur + 1) * n],
            y: &mut lanes_mut::<L>(&mut self.y)[cur * p..(cur + 1) * p],
            acts: &mut acts[record * a..(record + 1) * a],
        };
        c.step(
            w_hat,
            r,
            lanes::<L>(&self.r_change),
            m2_extra,
            bufs,
            delta,
            repeat != all_lanes::<L>(),
        );
    }

    /// The VJP of step t for one rollout (recorded in full: slots ≥ horizon): from the
    /// cotangent of δₜ (and, in `work`, that of ξₜ₊₁) *adds* the cotangent of ŵₜ into
    /// `g_w_hat` and records this step's cotangents.
    #[inline]
    pub fn step_vjp(
        &mut self,
        c: &CompiledController,
        t: usize,
        g_delta: &[f64],
        g_w_hat: &mut [f64],
        work: &mut ControllerWork,
    ) {
        assert_eq!(c.m2_extra_len(), 0, "use step_vjp_lanes");
        self.step_vjp_lanes::<1>(c, t, lanes(g_delta), Some(lanes_mut(g_w_hat)), None, work);
    }

    /// [`Self::step_vjp`] for the tape's L rollouts in lockstep; *adds* the cotangent of M2's
    /// further inputs into `g_m2_extra` (if given).
    #[inline(always)]
    pub(crate) fn step_vjp_lanes<const L: usize>(
        &mut self,
        c: &CompiledController,
        t: usize,
        g_delta: &[[f64; L]],
        g_w_hat: Option<&mut [[f64; L]]>,
        g_m2_extra: Option<&mut [[f64; L]]>,
        work: &mut ControllerWork,
    ) {
        debug_assert!(
            t < self.slots,
            "step_vjp needs the whole horizon on the tape"
        );
        debug_assert_eq!(self.lanes, L);
        assert!(
            !(self.share_m2 && g_w_hat.is_some()),
            "a tape that shares M2's evaluations has no cotangent of ŵ"
        );
        let (k, n, p, a) = self.sizes;
        let (l, g) = self.cot_sizes;
        let m = self.m2_record[t];
        let rec = StepRef {
            s: &lanes::<L>(&self.s)[t * k..(t + 1) * k],
            xi_next: &lanes::<L>(&self.xi_next)[t * n..(t + 1) * n],
            y: &lanes::<L>(&self.y)[t * p..(t + 1) * p],
            acts: &lanes::<L>(&self.acts)[m * a..(m + 1) * a],
        };
        let cot = CotMut {
            gy: &mut lanes_mut::<L>(&mut self.gy)[t * p..(t + 1) * p],
            g_xi: &mut lanes_mut::<L>(&mut self.g_xi)[t * n..(t + 1) * n],
            gz: &mut lanes_mut::<L>(&mut self.gz)[t * l..(t + 1) * l],
            mlp_gz: &mut lanes_mut::<L>(&mut self.mlp_gz)[m * g..(m + 1) * g],
        };
        c.step_vjp(
            rec,
            g_delta,
            g_w_hat,
            g_m2_extra,
            cot,
            work,
            self.m2_repeat[t],
        );
    }

    /// Adds the parameter gradients of steps 0..`steps` (forward and backward recorded) of
    /// every rollout on the tape into `grads`: Σₜ over the horizon (and the lanes), as small
    /// matrix products — faer's for one rollout, the lane kernels for a lockstep block.
    pub(crate) fn accumulate(
        &self,
        c: &CompiledController,
        grads: &mut ControllerGrads,
        steps: usize,
    ) {
        match self.lanes {
            1 => self.accumulate_one(c, grads, steps),
            2 => self.accumulate_lanes::<2>(c, grads, steps),
            4 => self.accumulate_lanes::<4>(c, grads, steps),
            8 => self.accumulate_lanes::<8>(c, grads, steps),
            other => unreachable!("lockstep blocks are 1, 2, 4 or 8 wide, not {other}"),
        }
    }

    fn accumulate_one(&self, c: &CompiledController, grads: &mut ControllerGrads, steps: usize) {
        let (k, n, p, a) = self.sizes;
        let (l, g) = self.cot_sizes;
        if let (Some(ren), Some(gr)) = (&c.ren, grads.ren.as_mut()) {
            ren.accumulate(
                gr,
                &RenTape {
                    s: TapeView::full(&self.s, steps, k),
                    xi_next: TapeView::full(&self.xi_next, steps, n),
                    gy: TapeView::full(&self.gy, steps, p),
                    g_xi: TapeView::full(&self.g_xi, steps, n),
                    gz: TapeView::full(&self.gz, steps, l),
                },
            );
        }
        if let (Some(mlp), Some(gm)) = (&c.mlp, grads.mlp.as_mut()) {
            let records = self.m2_records(steps);
            mlp.accumulate(
                gm,
                TapeView::full(&self.acts, records, a),
                TapeView::full(&self.mlp_gz, records, g),
            );
        }
    }

    fn accumulate_lanes<const L: usize>(
        &self,
        c: &CompiledController,
        grads: &mut ControllerGrads,
        steps: usize,
    ) {
        let (k, n, p, a) = self.sizes;
        let (l, g) = self.cot_sizes;
        fn view<const L: usize>(v: &[f64], steps: usize, w: usize) -> LaneView<'_, L> {
            LaneView::full(lanes::<L>(v), steps, w)
        }
        if let (Some(ren), Some(gr)) = (&c.ren, grads.ren.as_mut()) {
            ren.accumulate_lanes(
                gr,
                &RenLaneTape {
                    s: view::<L>(&self.s, steps, k),
                    xi_next: view::<L>(&self.xi_next, steps, n),
                    gy: view::<L>(&self.gy, steps, p),
                    g_xi: view::<L>(&self.g_xi, steps, n),
                    gz: view::<L>(&self.gz, steps, l),
                },
            );
        }
        if let (Some(mlp), Some(gm)) = (&c.mlp, grads.mlp.as_mut()) {
            let records = self.m2_records(steps);
            mlp.accumulate_lanes(
                gm,
                view::<L>(&self.acts, records, a),
                view::<L>(&self.mlp_gz, records, g),
            );
        }
    }
}
