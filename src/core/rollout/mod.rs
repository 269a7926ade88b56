//! Closed-loop simulation under IMC, and its exact gradient by backpropagation through time.
//!
//! One closed-loop step t (the order of the paper's code and of the golden files), with
//! x₋₁ = 0, v₋₁ = 0, δ₋₁ = 0 and the initial state entering as the first disturbance
//! w₀ = x₀:
//!   1. (xₜ, vₜ) = f(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ) + (wₜ, 0)            — the true plant;
//!   2. ŵₜ = xₜ − f̂ₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ)                      — the controller's nominal
//!      model, fed the same reference the plant step used (eq. (10a) of the paper);
//!   3. δₜ = M(ŵₜ:₀, rₜ)                                         — see [`crate::core::controller`];
//!   4. ℓₜ = loss(h(xₜ), xₜ, δₜ, rₜ), on the tracked outputs yₜ = h(xₜ)
//!      ([`Plant::output`]), the state and the offset.
//!
//! With no model mismatch ŵ = w exactly, and the loop is "open": δ depends only on (w, r).
//!
//! Steps 1–4 are one function ([`ClosedLoop::forward_step`]), used by the simulation (which
//! keeps the last two steps on its [`Tape`] and optionally a [`Trajectory`]) and by the
//! gradient (which keeps them all).
//!
//! The gradient is hand-written reverse mode: the forward pass records a [`Tape`] (per step:
//! x, v, δ and the controller's REN/MLP buffers), the backward pass sweeps it in reverse,
//! carrying the cotangents of (x, v, δ) and of the REN state, through the loss, the
//! controller, the model (step 2, whose dependence on the past is differentiated too — it is
//! what makes the gradient exact under model mismatch) and the plant (step 1).
//!
//! Rollouts are independent, and a batch runs them in lockstep blocks of 8 (then 4, 2, 1;
//! [`block_widths`]): the plant and the loss step rollout by rollout, the controller steps
//! all rollouts of a block at once with its weights loaded once per block
//! ([`crate::core::lanes`]). A rollout's forward pass and cotangents are the same bits in any
//! block; the weight-gradient sums of a block mix its lanes in a fixed order. Blocks run in
//! parallel with rayon, each with its own tape and gradient buffers (on the calling thread
//! when rayon has only one), and the block gradients are summed in block order, so the
//! result is bit-identical whatever the number of threads.

pub mod tape;

pub use tape::{Tape, with_thread_tape};

use crate::core::controller::{CompiledController, Controller, ControllerGrads};
use crate::core::lanes::{lanes, lanes_mut};
use crate::core::linalg::{copy_small, zero_small};
use crate::core::loss::{LossConfig, LossGradLanes, LossTerms};
use crate::core::plant::Plant;
use rayon::prelude::*;

/// One closed-loop experiment: initial state, reference and disturbances.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Initial plant state x₀ (it enters as the disturbance w₀).
    pub x0: Vec<f64>,
    /// References: rₜ = reference[min(t, len − 1)] (one entry: a constant reference).
    pub reference: Vec<Vec<f64>>,
    /// Disturbances wₜ for t = 1, 2, … (entry t − 1); zero after the last entry.
    pub disturbances: Vec<Vec<f64>>,
}

impl Scenario {
    /// A constant reference and no disturbance after the initial state.
    pub fn constant(x0: Vec<f64>, reference: Vec<f64>) -> Self {
        Self {
            x0,
            reference: vec![reference],
            disturbances: Vec::new(),
        }
    }

    #[inline]
    pub fn reference_at(&self, t: usize) -> &[f64] {
        &self.reference[t.min(self.reference.len() - 1)]
    }

    /// wₜ, or `None` when it is zero.
    #[inline]
    pub fn disturbance_at(&self, t: usize) -> Option<&[f64]> {
        if t == 0 {
            Some(&self.x0)
        } else {
            self.disturbances.get(t - 1).map(Vec::as_slice)
        }
    }
}

/// What was logged along one rollout, row-major per step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    pub horizon: usize,
    pub state_dim: usize,
    pub controller_dim: usize,
    pub reference_dim: usize,
    /// xₜ (T × state_dim).
    pub x: Vec<f64>,
    /// vₜ (T × controller_dim).
    pub v: Vec<f64>,
    /// δₜ (T × reference_dim).
    pub delta: Vec<f64>,
    /// rₜ (T × reference_dim).
    pub r: Vec<f64>,
    /// ŵₜ (T × state_dim).
    pub w_hat: Vec<f64>,
    /// Loss terms per step (unscaled by 1/T).
    pub step_terms: Vec<LossTerms>,
}

impl Trajectory {
    pub fn x_at(&self, t: usize) -> &[f64] {
        &self.x[t * self.state_dim..(t + 1) * self.state_dim]
    }
    pub fn delta_at(&self, t: usize) -> &[f64] {
        &self.delta[t * self.reference_dim..(t + 1) * self.reference_dim]
    }
    pub fn r_at(&self, t: usize) -> &[f64] {
        &self.r[t * self.reference_dim..(t + 1) * self.reference_dim]
    }
    pub fn w_hat_at(&self, t: usize) -> &[f64] {
        &self.w_hat[t * self.state_dim..(t + 1) * self.state_dim]
    }
}

/// Loss (mean over the horizon) and collision count of one rollout or (mean loss, summed
/// count) of a batch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RolloutSummary {
    pub terms: LossTerms,
    pub collisions: usize,
}

/// Result of a batch gradient: mean loss, summed collisions, gradient of the mean loss with
/// respect to [`Controller::flat_params`].
#[derive(Clone, Debug, PartialEq)]
pub struct BatchGradient {
    pub summary: RolloutSummary,
    pub grad: Vec<f64>,
}

/// The true plant, the controller's nominal model, the controller and the loss.
pub struct ClosedLoop<'a, P: Plant, M: Plant> {
    pub plant: &'a P,
    pub model: &'a M,
    pub controller: &'a CompiledController,
    pub loss: &'a LossConfig,
}

#[inline]
fn gather(dst: &mut [f64], src: &[f64], idx: &[usize]) {
    for (d, &i) in dst.iter_mut().zip(idx) {
        *d = src[i];
    }
}

#[inline]
fn scatter_add(dst: &mut [f64], src: &[f64], idx: &[usize]) {
    for (s, &i) in src.iter().zip(idx) {
        dst[i] += *s;
    }
}

/// `width` values at `prev` read-only and `width` at `cur` writable (non-overlapping).
#[inline]
fn prev_and_cur(buf: &mut [f64], width: usize, prev: usize, cur: usize) -> (&[f64], &mut [f64]) {
    debug_assert!(prev + width <= cur || cur + width <= prev);
    if prev < cur {
        let (before, from_cur) = buf.split_at_mut(cur);
        (&before[prev..prev + width], &mut from_cur[..width])
    } else {
        let (before, from_prev) = buf.split_at_mut(prev);
        (&from_prev[..width], &mut before[cur..cur + width])
    }
}

/// Lane q's `width` values out of a lane buffer (element-major, lane-minor) into `dst`.
#[inline]
fn from_lanes<const L: usize>(dst: &mut [f64], src: &[f64], q: usize) {
    for (d, s) in dst.iter_mut().zip(src.chunks_exact(L)) {
        *d = s[q];
    }
}

/// `src` into lane q of a lane buffer.
#[inline]
fn to_lanes<const L: usize>(dst: &mut [f64], src: &[f64], q: usize) {
    for (d, s) in dst.chunks_exact_mut(L).zip(src) {
        d[q] = *s;
    }
}

/// Widths of the lockstep blocks a batch of `n` rollouts runs in, in order: as many blocks of
/// 8 as fit, then one of 4, 2, 1 each as needed. A function of `n` alone, so the sums over
/// blocks do not depend on the number of threads.
pub fn block_widths(n: usize) -> Vec<usize> {
    let mut widths = vec![8; n / 8];
    for w in [4, 2, 1] {
        if (n % 8) & w != 0 {
            widths.push(w);
        }
    }
    widths
}

impl<P: Plant, M: Plant> ClosedLoop<'_, P, M> {
    /// Whether the nominal model is the true plant itself (the same object): then ŵ = w and
    /// the model's step and VJP need not be evaluated twice.
    fn model_is_plant(&self) -> bool {
        std::ptr::addr_eq(self.plant as *const P, self.model as *const M)
    }

    /// Closed-loop step t (steps 1–4 of the module doc) of a block of L rollouts in lockstep
    /// (`scs[q]` is lane q) on `tape`: reads slot t − 1 (zeros at t = 0) and writes slot t:
    /// xₜ, vₜ, δₜ, the plant's record, the controller's records and ŵₜ. The plant and the
    /// loss run rollout by rollout, the controller on all lanes at once. With `grad_scale`,
    /// also records scale × the loss gradient at t with respect to (xₜ, δₜ). Returns each
    /// rollout's loss terms of step t and collision count.
    #[inline]
    pub fn forward_step<const L: usize>(
        &self,
        scs: &[&Scenario; L],
        t: usize,
        tape: &mut Tape,
        grad_scale: Option<f64>,
    ) -> [(LossTerms, usize); L] {
        debug_assert_eq!(tape.lanes, L);
        let plant = self.plant;
        let (nx, nv, nr, rl) = (tape.nx, tape.nv, tape.nr, tape.rec_len);
        for (q, sc) in scs.iter().enumerate() {
            let r = sc.reference_at(t);
            let (xo, vo, ro) = (tape.at(t, q, nx), tape.at(t, q, nv), tape.at(t, q, rl));
            // Step t − 1's offsets (unused at t = 0).
            let tp = t.max(1) - 1;
            let (xpo, vpo, dpo) = (tape.at(tp, q, nx), tape.at(tp, q, nv), tape.at(tp, q, nr));
            let (xp, xt): (&[f64], &mut [f64]) = if t == 0 {
                (&tape.zeros_x, &mut tape.x[xo..xo + nx])
            } else {
                prev_and_cur(&mut tape.x, nx, xpo, xo)
            };
            let (vp, vt): (&[f64], &mut [f64]) = if t == 0 {
                (&tape.zeros_v, &mut tape.v[vo..vo + nv])
            } else {
                prev_and_cur(&mut tape.v, nv, vpo, vo)
            };
            let dp: &[f64] = if t == 0 {
                &tape.zeros_r
            } else {
                &tape.delta[dpo..dpo + nr]
            };
            // 1. The true plant (keeping what its VJP would recompute).
            let rec_t = &mut tape.plant_rec[ro..ro + rl];
            plant.step_recorded(xp, vp, dp, r, xt, vt, rec_t);
            // 2. The nominal model's prediction, fed the same reference.
            if self.model_is_plant() {
                // f̂(prev) = f(prev): keep it before the disturbance is added.
                copy_small(&mut tape.model_x, xt);
            } else {
                self.model
                    .step(xp, vp, dp, r, &mut tape.model_x, &mut tape.model_v);
            }
            if let Some(w) = sc.disturbance_at(t) {
                for (xi, wi) in xt.iter_mut().zip(w) {
                    *xi += wi;
                }
            }
            for i in 0..nx {
                tape.w_hat_lanes[i * L + q] = xt[i] - tape.model_x[i];
            }
            to_lanes::<L>(&mut tape.r_lanes, r, q);
        }
        // 3. δₜ = M(ŵₜ:₀, rₜ), the REN state carried over from step t − 1.
        tape.controller.step_lanes::<L>(
            self.controller,
            t,
            lanes(&tape.w_hat_lanes),
            lanes(&tape.r_lanes),
            lanes_mut(&mut tape.delta_lanes),
        );
        // 4. The loss at t (and its gradient with respect to (xₜ, δₜ)): on the outputs
        //    yₜ = h(xₜ), the velocities and δₜ, plus the limits on xₜ. The outputs and
        //    velocities go into lanes, the loss runs on all lanes at once.
        let (np, nvel) = (tape.np, tape.nvel);
        for q in 0..L {
            let (xo, d_o) = (tape.at(t, q, nx), tape.at(t, q, nr));
            from_lanes::<L>(&mut tape.delta[d_o..d_o + nr], &tape.delta_lanes, q);
            let xt = &tape.x[xo..xo + nx];
            let pos = &mut tape.pos[q * np..(q + 1) * np];
            plant.output(xt, pos);
            to_lanes::<L>(&mut tape.pos_lanes, pos, q);
            let vel = &mut tape.vel[q * nvel..(q + 1) * nvel];
            gather(vel, xt, plant.velocities());
            to_lanes::<L>(&mut tape.vel_lanes, vel, q);
        }
        let (pos_l, vel_l) = (lanes::<L>(&tape.pos_lanes), lanes::<L>(&tape.vel_lanes));
        let (delta_l, r_l) = (lanes::<L>(&tape.delta_lanes), lanes::<L>(&tape.r_lanes));
        let mut terms = match grad_scale {
            None => self.loss.step_lanes::<L>(pos_l, vel_l, delta_l, r_l, None),
            Some(scale) => {
                tape.gpos_lanes.fill(0.0);
                tape.gvel_lanes.fill(0.0);
                tape.g_delta_lanes.fill(0.0);
                self.loss.step_lanes::<L>(
                    pos_l,
                    vel_l,
                    delta_l,
                    r_l,
                    Some(LossGradLanes {
                        pos: lanes_mut(&mut tape.gpos_lanes),
                        vel: lanes_mut(&mut tape.gvel_lanes),
                        delta: lanes_mut(&mut tape.g_delta_lanes),
                        scale,
                    }),
                )
            }
        };
        std::array::from_fn(|q| {
            let (xo, d_o) = (tape.at(t, q, nx), tape.at(t, q, nr));
            let xt = &tape.x[xo..xo + nx];
            if let Some(scale) = grad_scale {
                from_lanes::<L>(&mut tape.gloss_delta[d_o..d_o + nr], &tape.g_delta_lanes, q);
                from_lanes::<L>(&mut tape.gpos, &tape.gpos_lanes, q);
                from_lanes::<L>(&mut tape.gvel, &tape.gvel_lanes, q);
                let gxt = &mut tape.gloss_x[xo..xo + nx];
                zero_small(gxt);
                plant.output_vjp(xt, &tape.gpos, gxt);
                scatter_add(gxt, &tape.gvel, plant.velocities());
                if !self.loss.limits.is_empty() {
                    terms[q].limit = self.loss.limits_step(xt, Some((gxt, scale)));
                }
            } else if !self.loss.limits.is_empty() {
                terms[q].limit = self.loss.limits_step(xt, None);
            }
            let pos = &tape.pos[q * np..(q + 1) * np];
            (terms[q], self.loss.collisions(pos))
        })
    }

    /// Simulates one rollout without a gradient. Returns the loss (mean over the horizon) and
    /// collision count; fills `record` if given.
    pub fn simulate(
        &self,
        sc: &Scenario,
        horizon: usize,
        mut record: Option<&mut Trajectory>,
    ) -> RolloutSummary {
        let mut tape = Tape::new(self.plant, self.controller, 2, false, 1);
        let (nx, nv, nr) = (tape.nx, tape.nv, tape.nr);
        if let Some(rec) = record.as_deref_mut() {
            *rec = Trajectory {
                horizon,
                state_dim: nx,
                controller_dim: nv,
                reference_dim: nr,
                ..Trajectory::default()
            };
        }
        let mut total = LossTerms::default();
        let mut collisions = 0;
        for t in 0..horizon {
            let [(terms, c)] = self.forward_step::<1>(&[sc], t, &mut tape, None);
            total.add(&terms);
            collisions += c;
            if let Some(rec) = record.as_deref_mut() {
                let cur = tape.slot(t);
                rec.x.extend_from_slice(&tape.x[cur * nx..(cur + 1) * nx]);
                rec.v.extend_from_slice(&tape.v[cur * nv..(cur + 1) * nv]);
                rec.delta
                    .extend_from_slice(&tape.delta[cur * nr..(cur + 1) * nr]);
                rec.r.extend_from_slice(sc.reference_at(t));
                rec.w_hat.extend_from_slice(&tape.w_hat_lanes);
                rec.step_terms.push(terms);
            }
        }
        RolloutSummary {
            terms: total.scaled(1.0 / horizon as f64),
            collisions,
        }
    }

    /// Simulates a block of L rollouts in lockstep, without a gradient or a record: each
    /// rollout's summary, the same bits as [`Self::simulate`] of it alone.
    pub fn simulate_block<const L: usize>(
        &self,
        scs: &[&Scenario; L],
        horizon: usize,
    ) -> [RolloutSummary; L] {
        let mut tape = Tape::new(self.plant, self.controller, 2, false, L);
        let mut totals = [LossTerms::default(); L];
        let mut collisions = [0; L];
        for t in 0..horizon {
            let step = self.forward_step::<L>(scs, t, &mut tape, None);
            for (q, (terms, c)) in step.iter().enumerate() {
                totals[q].add(terms);
                collisions[q] += c;
            }
        }
        std::array::from_fn(|q| RolloutSummary {
            terms: totals[q].scaled(1.0 / horizon as f64),
            collisions: collisions[q],
        })
    }

    /// Loss of one rollout and its gradient: the explicit-form gradients are *added* into
    /// `grads` (not yet pulled back to the free parameters). `tape` is a one-lane tape
    /// (resized if it does not fit).
    pub fn gradient(
        &self,
        sc: &Scenario,
        horizon: usize,
        tape: &mut Tape,
        grads: &mut ControllerGrads,
    ) -> RolloutSummary {
        let [s] = self.gradient_block::<1>(&[sc], horizon, tape, grads);
        s
    }

    /// Losses of a block of L rollouts in lockstep and the gradient of their sum: the
    /// explicit-form gradients are *added* into `grads`. `tape` is resized if it does not fit.
    pub fn gradient_block<const L: usize>(
        &self,
        scs: &[&Scenario; L],
        horizon: usize,
        tape: &mut Tape,
        grads: &mut ControllerGrads,
    ) -> [RolloutSummary; L] {
        let plant = self.plant;
        if !tape.fits(plant, self.controller, horizon, true, L) {
            *tape = Tape::new(plant, self.controller, horizon, true, L);
        }
        let scale = 1.0 / horizon as f64;
        let mut totals = [LossTerms::default(); L];
        let mut collisions = [0; L];
        for t in 0..horizon {
            let step = self.forward_step::<L>(scs, t, tape, Some(scale));
            for (q, (terms, c)) in step.iter().enumerate() {
                totals[q].add(terms);
                collisions[q] += c;
            }
        }
        self.backward::<L>(scs, horizon, tape);
        tape.controller.accumulate(self.controller, grads, horizon);
        std::array::from_fn(|q| RolloutSummary {
            terms: totals[q].scaled(scale),
            collisions: collisions[q],
        })
    }

    /// The backward sweep over a recorded horizon: carries the cotangents of (x, v, δ) and of
    /// the REN state from the last step to the first, through the loss, the controller, the
    /// model and the plant, recording the controller's cotangents on the tape. The plant and
    /// the model run rollout by rollout, the controller on all lanes at once.
    fn backward<const L: usize>(&self, scs: &[&Scenario; L], horizon: usize, tape: &mut Tape) {
        let plant = self.plant;
        let (nx, nv, nr, rl) = (tape.nx, tape.nv, tape.nr, tape.rec_len);
        let same_model = self.model_is_plant();
        tape.work.reset(L);
        tape.gx.fill(0.0);
        tape.gv.fill(0.0);
        tape.gdelta.fill(0.0);
        for t in (0..horizon).rev() {
            // Loss at t.
            for q in 0..L {
                let (xo, d_o) = (tape.at(t, q, nx), tape.at(t, q, nr));
                let gx = &mut tape.gx[q * nx..(q + 1) * nx];
                for (g, &gl) in gx.iter_mut().zip(&tape.gloss_x[xo..xo + nx]) {
                    *g += gl;
                }
                let gd = &mut tape.gdelta[q * nr..(q + 1) * nr];
                for (g, &gl) in gd.iter_mut().zip(&tape.gloss_delta[d_o..d_o + nr]) {
                    *g += gl;
                }
                to_lanes::<L>(&mut tape.g_delta_lanes, gd, q);
            }
            // Controller: δₜ = M(ŵₜ, rₜ).
            tape.g_w_hat_lanes.fill(0.0);
            tape.controller.step_vjp_lanes::<L>(
                self.controller,
                t,
                lanes(&tape.g_delta_lanes),
                lanes_mut(&mut tape.g_w_hat_lanes),
                &mut tape.work,
            );
            if t == 0 {
                break;
            }
            zero_small(&mut tape.gx_prev);
            zero_small(&mut tape.gv_prev);
            zero_small(&mut tape.gdelta_prev);
            for (q, sc) in scs.iter().enumerate() {
                let r = sc.reference_at(t);
                let (xo, vo, d_o, ro) = (
                    tape.at(t - 1, q, nx),
                    tape.at(t - 1, q, nv),
                    tape.at(t - 1, q, nr),
                    tape.at(t, q, rl),
                );
                let xp = &tape.x[xo..xo + nx];
                let vp = &tape.v[vo..vo + nv];
                let dp = &tape.delta[d_o..d_o + nr];
                let rec_t = &tape.plant_rec[ro..ro + rl];
                let gx = &mut tape.gx[q * nx..(q + 1) * nx];
                // With model == plant, ŵₜ = xₜ − f(prev) and xₜ = f(prev) + wₜ: the two paths
                // through f cancel, so f's VJP takes only the other uses of xₜ (exact, by
                // linearity). Otherwise xₜ is also used through ŵₜ = xₜ − f̂ₓ(prev), and the
                // model term is pulled back after the plant step.
                if !same_model {
                    from_lanes::<L>(&mut tape.g_w_hat, &tape.g_w_hat_lanes, q);
                    for i in 0..nx {
                        gx[i] += tape.g_w_hat[i];
                        tape.neg_g_w_hat[i] = -tape.g_w_hat[i];
                    }
                }
                let (gxp, gvp, gdp) = (
                    &mut tape.gx_prev[q * nx..(q + 1) * nx],
                    &mut tape.gv_prev[q * nv..(q + 1) * nv],
                    &mut tape.gdelta_prev[q * nr..(q + 1) * nr],
                );
                plant.step_vjp_recorded(
                    xp,
                    vp,
                    dp,
                    r,
                    rec_t,
                    gx,
                    &tape.gv[q * nv..(q + 1) * nv],
                    gxp,
                    gvp,
                    gdp,
                );
                if !same_model {
                    self.model.step_vjp(
                        xp,
                        vp,
                        dp,
                        r,
                        &tape.neg_g_w_hat,
                        &tape.zeros_v,
                        gxp,
                        gvp,
                        gdp,
                    );
                }
            }
            std::mem::swap(&mut tape.gx, &mut tape.gx_prev);
            std::mem::swap(&mut tape.gv, &mut tape.gv_prev);
            std::mem::swap(&mut tape.gdelta, &mut tape.gdelta_prev);
        }
    }

    /// Runs one lockstep block on this thread's tape: each rollout's summary (in order) and
    /// the block's gradient, added into `grads`.
    fn run_block(
        &self,
        block: &[Scenario],
        horizon: usize,
        grads: &mut ControllerGrads,
        out: &mut Vec<RolloutSummary>,
    ) {
        let w = block.len();
        with_thread_tape(self.plant, self.controller, horizon, w, |tape| match w {
            8 => out.extend(self.gradient_block::<8>(&refs(block), horizon, tape, grads)),
            4 => out.extend(self.gradient_block::<4>(&refs(block), horizon, tape, grads)),
            2 => out.extend(self.gradient_block::<2>(&refs(block), horizon, tape, grads)),
            _ => out.extend(self.gradient_block::<1>(&refs(block), horizon, tape, grads)),
        })
    }

    /// Mean loss over a batch and its gradient with respect to the controller's free
    /// parameters. The batch runs in lockstep blocks ([`block_widths`]), in parallel over
    /// blocks; each block's gradient is computed from zero and the blocks are summed in
    /// order, so the result is bit-identical for any number of threads.
    pub fn batch_gradient(
        &self,
        controller: &Controller,
        scenarios: &[Scenario],
        horizon: usize,
    ) -> BatchGradient {
        let blocks = blocks(scenarios);
        let mut total = ControllerGrads::zeros(controller);
        let mut summaries = Vec::with_capacity(scenarios.len());
        if rayon::current_num_threads() <= 1 || blocks.len() <= 1 {
            // One thread: run here. Handing the batch to a one-thread pool from outside it
            // costs two thread wake-ups per call (~60 µs for a 5-rollout batch on the
            // benchmark machine).
            let mut g = ControllerGrads::zeros(controller);
            for block in &blocks {
                g.fill_zero();
                self.run_block(block, horizon, &mut g, &mut summaries);
                total.add(&g);
            }
        } else {
            let per_block: Vec<(Vec<RolloutSummary>, ControllerGrads)> = blocks
                .par_iter()
                .map(|block| {
                    let mut g = ControllerGrads::zeros(controller);
                    let mut out = Vec::with_capacity(block.len());
                    self.run_block(block, horizon, &mut g, &mut out);
                    (out, g)
                })
                .collect();
            for (out, g) in &per_block {
                total.add(g);
                summaries.extend_from_slice(out);
            }
        }
        let inv = 1.0 / scenarios.len().max(1) as f64;
        let mut grad = total.to_flat(controller, self.controller);
        grad.iter_mut().for_each(|g| *g *= inv);
        BatchGradient {
            summary: mean_summary(&summaries),
            grad,
        }
    }

    /// Simulates one lockstep block.
    fn simulate_run(&self, block: &[Scenario], horizon: usize) -> Vec<RolloutSummary> {
        match block.len() {
            8 => self.simulate_block::<8>(&refs(block), horizon).to_vec(),
            4 => self.simulate_block::<4>(&refs(block), horizon).to_vec(),
            2 => self.simulate_block::<2>(&refs(block), horizon).to_vec(),
            _ => self.simulate_block::<1>(&refs(block), horizon).to_vec(),
        }
    }

    /// Mean loss and summed collisions over scenarios, in lockstep blocks and in parallel
    /// over blocks (no gradient). Each rollout's loss is the bits of [`Self::simulate`] of it
    /// alone, summed in scenario order.
    pub fn batch_loss(&self, scenarios: &[Scenario], horizon: usize) -> RolloutSummary {
        let blocks = blocks(scenarios);
        let per: Vec<RolloutSummary> = if rayon::current_num_threads() <= 1 || blocks.len() <= 1 {
            // As in `batch_gradient`: no hand-over to a one-thread pool.
            blocks
                .iter()
                .flat_map(|block| self.simulate_run(block, horizon))
                .collect()
        } else {
            let per_block: Vec<Vec<RolloutSummary>> = blocks
                .par_iter()
                .map(|block| self.simulate_run(block, horizon))
                .collect();
            per_block.into_iter().flatten().collect()
        };
        mean_summary(&per)
    }
}

/// A batch cut into its lockstep blocks ([`block_widths`]), in order.
fn blocks(scenarios: &[Scenario]) -> Vec<&[Scenario]> {
    let mut rest = scenarios;
    block_widths(scenarios.len())
        .into_iter()
        .map(|w| {
            let (block, tail) = rest.split_at(w);
            rest = tail;
            block
        })
        .collect()
}

/// The block's scenarios as the array a lockstep function takes (`block.len() == L`).
fn refs<const L: usize>(block: &[Scenario]) -> [&Scenario; L] {
    std::array::from_fn(|q| &block[q])
}

/// Mean loss terms (in scenario order) and summed collisions of a batch's rollouts.
fn mean_summary(per_rollout: &[RolloutSummary]) -> RolloutSummary {
    let mut terms = LossTerms::default();
    let mut collisions = 0;
    for s in per_rollout {
        terms.add(&s.terms);
        collisions += s.collisions;
    }
    RolloutSummary {
        terms: terms.scaled(1.0 / per_rollout.len().max(1) as f64),
        collisions,
    }
}

#[cfg(test)]
mod tests;
