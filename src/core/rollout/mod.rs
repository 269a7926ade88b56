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
//! Rollouts are independent: [`ClosedLoop::batch_gradient`] runs them in parallel with rayon,
//! each with its own tape and gradient buffers (on the calling thread when rayon has only
//! one), and sums the per-rollout gradients in scenario order, so the result is bit-identical
//! whatever the number of threads.

pub mod tape;

pub use tape::{Tape, with_thread_tape};

use crate::core::controller::{CompiledController, Controller, ControllerGrads};
use crate::core::linalg::{copy_small, zero_small};
use crate::core::loss::{LossConfig, LossGrad, LossTerms};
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

/// Slot `prev` read-only and slot `cur` writable, of a buffer of `width`-long slots.
#[inline]
fn prev_and_cur(buf: &mut [f64], width: usize, prev: usize, cur: usize) -> (&[f64], &mut [f64]) {
    debug_assert_ne!(prev, cur);
    if prev < cur {
        let (before, from_cur) = buf.split_at_mut(cur * width);
        (
            &before[prev * width..(prev + 1) * width],
            &mut from_cur[..width],
        )
    } else {
        let (before, from_prev) = buf.split_at_mut(prev * width);
        (
            &from_prev[..width],
            &mut before[cur * width..(cur + 1) * width],
        )
    }
}

impl<P: Plant, M: Plant> ClosedLoop<'_, P, M> {
    /// Whether the nominal model is the true plant itself (the same object): then ŵ = w and
    /// the model's step and VJP need not be evaluated twice.
    fn model_is_plant(&self) -> bool {
        std::ptr::addr_eq(self.plant as *const P, self.model as *const M)
    }

    /// Closed-loop step t (steps 1–4 of the module doc) on `tape`: reads slot t − 1 (zeros at
    /// t = 0) and writes slot t: xₜ, vₜ, δₜ, the plant's record, the controller's records and
    /// ŵₜ (in `tape.w_hat`). With `grad_scale`, also records scale × the loss gradient at t
    /// with respect to (xₜ, δₜ). Returns the loss terms of step t and its collision count.
    #[inline]
    pub fn forward_step(
        &self,
        sc: &Scenario,
        t: usize,
        tape: &mut Tape,
        grad_scale: Option<f64>,
    ) -> (LossTerms, usize) {
        let plant = self.plant;
        let (nx, nv, nr, rl) = (tape.nx, tape.nv, tape.nr, tape.rec_len);
        let cur = tape.slot(t);
        let prev = tape.slot(t + tape.slots - 1);
        let r = sc.reference_at(t);
        {
            let (xp, xt): (&[f64], &mut [f64]) = if t == 0 {
                (&tape.zeros_x, &mut tape.x[cur * nx..(cur + 1) * nx])
            } else {
                prev_and_cur(&mut tape.x, nx, prev, cur)
            };
            let (vp, vt): (&[f64], &mut [f64]) = if t == 0 {
                (&tape.zeros_v, &mut tape.v[cur * nv..(cur + 1) * nv])
            } else {
                prev_and_cur(&mut tape.v, nv, prev, cur)
            };
            let dp: &[f64] = if t == 0 {
                &tape.zeros_r
            } else {
                &tape.delta[prev * nr..(prev + 1) * nr]
            };
            // 1. The true plant (keeping what its VJP would recompute).
            let rec_t = &mut tape.plant_rec[cur * rl..(cur + 1) * rl];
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
                tape.w_hat[i] = xt[i] - tape.model_x[i];
            }
        }
        // 3. δₜ = M(ŵₜ:₀, rₜ), the REN state carried over from step t − 1.
        let dt = &mut tape.delta[cur * nr..(cur + 1) * nr];
        tape.controller.step(self.controller, t, &tape.w_hat, r, dt);
        // 4. The loss at t (and its gradient with respect to (xₜ, δₜ)): on the outputs
        //    yₜ = h(xₜ), the velocities and δₜ, plus the limits on xₜ.
        let xt = &tape.x[cur * nx..(cur + 1) * nx];
        plant.output(xt, &mut tape.pos);
        gather(&mut tape.vel, xt, plant.velocities());
        let terms = match grad_scale {
            None => {
                let mut terms = self.loss.step(&tape.pos, &tape.vel, dt, r, None);
                if !self.loss.limits.is_empty() {
                    terms.limit = self.loss.limits_step(xt, None);
                }
                terms
            }
            Some(scale) => {
                zero_small(&mut tape.gpos);
                zero_small(&mut tape.gvel);
                let gdt = &mut tape.gloss_delta[cur * nr..(cur + 1) * nr];
                zero_small(gdt);
                let mut terms = self.loss.step(
                    &tape.pos,
                    &tape.vel,
                    dt,
                    r,
                    Some(LossGrad {
                        pos: &mut tape.gpos,
                        vel: &mut tape.gvel,
                        delta: gdt,
                        scale,
                    }),
                );
                let gxt = &mut tape.gloss_x[cur * nx..(cur + 1) * nx];
                zero_small(gxt);
                plant.output_vjp(xt, &tape.gpos, gxt);
                scatter_add(gxt, &tape.gvel, plant.velocities());
                if !self.loss.limits.is_empty() {
                    terms.limit = self.loss.limits_step(xt, Some((gxt, scale)));
                }
                terms
            }
        };
        (terms, self.loss.collisions(&tape.pos))
    }

    /// Simulates without a gradient. Returns the loss (mean over the horizon) and collision
    /// count; fills `record` if given.
    pub fn simulate(
        &self,
        sc: &Scenario,
        horizon: usize,
        mut record: Option<&mut Trajectory>,
    ) -> RolloutSummary {
        let mut tape = Tape::new(self.plant, self.controller, 2, false);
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
            let (terms, c) = self.forward_step(sc, t, &mut tape, None);
            total.add(&terms);
            collisions += c;
            if let Some(rec) = record.as_deref_mut() {
                let cur = tape.slot(t);
                rec.x.extend_from_slice(&tape.x[cur * nx..(cur + 1) * nx]);
                rec.v.extend_from_slice(&tape.v[cur * nv..(cur + 1) * nv]);
                rec.delta
                    .extend_from_slice(&tape.delta[cur * nr..(cur + 1) * nr]);
                rec.r.extend_from_slice(sc.reference_at(t));
                rec.w_hat.extend_from_slice(&tape.w_hat);
                rec.step_terms.push(terms);
            }
        }
        RolloutSummary {
            terms: total.scaled(1.0 / horizon as f64),
            collisions,
        }
    }

    /// Loss of one rollout and its gradient: the explicit-form gradients are *added* into
    /// `grads` (not yet pulled back to the free parameters).
    pub fn gradient(
        &self,
        sc: &Scenario,
        horizon: usize,
        tape: &mut Tape,
        grads: &mut ControllerGrads,
    ) -> RolloutSummary {
        let plant = self.plant;
        if !tape.fits(plant, self.controller, horizon, true) {
            *tape = Tape::new(plant, self.controller, horizon, true);
        }
        let scale = 1.0 / horizon as f64;
        let mut total = LossTerms::default();
        let mut collisions = 0;
        for t in 0..horizon {
            let (terms, c) = self.forward_step(sc, t, tape, Some(scale));
            total.add(&terms);
            collisions += c;
        }
        self.backward(sc, horizon, tape);
        tape.controller.accumulate(self.controller, grads, horizon);
        RolloutSummary {
            terms: total.scaled(scale),
            collisions,
        }
    }

    /// The backward sweep over a recorded horizon: carries the cotangents of (x, v, δ) and of
    /// the REN state from the last step to the first, through the loss, the controller, the
    /// model and the plant, recording the controller's cotangents on the tape.
    fn backward(&self, sc: &Scenario, horizon: usize, tape: &mut Tape) {
        let plant = self.plant;
        let (nx, nv, nr, rl) = (tape.nx, tape.nv, tape.nr, tape.rec_len);
        let same_model = self.model_is_plant();
        self.controller.reset_work(&mut tape.work);
        tape.gx.fill(0.0);
        tape.gv.fill(0.0);
        tape.gdelta.fill(0.0);
        for t in (0..horizon).rev() {
            let r = sc.reference_at(t);
            // Loss at t.
            for (g, &gl) in tape.gx.iter_mut().zip(&tape.gloss_x[t * nx..(t + 1) * nx]) {
                *g += gl;
            }
            for (g, &gl) in tape
                .gdelta
                .iter_mut()
                .zip(&tape.gloss_delta[t * nr..(t + 1) * nr])
            {
                *g += gl;
            }
            // Controller: δₜ = M(ŵₜ, rₜ).
            zero_small(&mut tape.g_w_hat);
            tape.controller.step_vjp(
                self.controller,
                t,
                &tape.gdelta,
                &mut tape.g_w_hat,
                &mut tape.work,
            );
            if t == 0 {
                break;
            }
            let xp = &tape.x[(t - 1) * nx..t * nx];
            let vp = &tape.v[(t - 1) * nv..t * nv];
            let dp = &tape.delta[(t - 1) * nr..t * nr];
            let rec_t = &tape.plant_rec[t * rl..(t + 1) * rl];
            zero_small(&mut tape.gx_prev);
            zero_small(&mut tape.gv_prev);
            zero_small(&mut tape.gdelta_prev);
            // With model == plant, ŵₜ = xₜ − f(prev) and xₜ = f(prev) + wₜ: the two paths
            // through f cancel, so f's VJP takes only the other uses of xₜ (exact, by
            // linearity). Otherwise xₜ is also used through ŵₜ = xₜ − f̂ₓ(prev), and the model
            // term is pulled back after the plant step.
            if !same_model {
                for i in 0..nx {
                    tape.gx[i] += tape.g_w_hat[i];
                    tape.neg_g_w_hat[i] = -tape.g_w_hat[i];
                }
            }
            plant.step_vjp_recorded(
                xp,
                vp,
                dp,
                r,
                rec_t,
                &tape.gx,
                &tape.gv,
                &mut tape.gx_prev,
                &mut tape.gv_prev,
                &mut tape.gdelta_prev,
            );
            if !same_model {
                self.model.step_vjp(
                    xp,
                    vp,
                    dp,
                    r,
                    &tape.neg_g_w_hat,
                    &tape.zeros_v,
                    &mut tape.gx_prev,
                    &mut tape.gv_prev,
                    &mut tape.gdelta_prev,
                );
            }
            std::mem::swap(&mut tape.gx, &mut tape.gx_prev);
            std::mem::swap(&mut tape.gv, &mut tape.gv_prev);
            std::mem::swap(&mut tape.gdelta, &mut tape.gdelta_prev);
        }
    }

    /// Mean loss over a batch and its gradient with respect to the controller's free
    /// parameters. Parallel over rollouts; bit-identical for any number of threads.
    pub fn batch_gradient(
        &self,
        controller: &Controller,
        scenarios: &[Scenario],
        horizon: usize,
    ) -> BatchGradient {
        // Either way the per-rollout gradients are computed from zero and summed in scenario
        // order, so both paths give the same bits.
        let mut total = ControllerGrads::zeros(controller);
        let mut terms = LossTerms::default();
        let mut collisions = 0;
        if rayon::current_num_threads() <= 1 || scenarios.len() <= 1 {
            // One thread: run here. Handing the batch to a one-thread pool from outside it
            // costs two thread wake-ups per call (~60 µs for a 5-rollout batch on the
            // benchmark machine, more than a third of a rollout).
            let mut g = ControllerGrads::zeros(controller);
            with_thread_tape(self.plant, self.controller, horizon, |tape| {
                for sc in scenarios {
                    g.fill_zero();
                    let s = self.gradient(sc, horizon, tape, &mut g);
                    total.add(&g);
                    terms.add(&s.terms);
                    collisions += s.collisions;
                }
            });
        } else {
            let per_rollout: Vec<(RolloutSummary, ControllerGrads)> = scenarios
                .par_iter()
                .map(|sc| {
                    let mut g = ControllerGrads::zeros(controller);
                    let summary = with_thread_tape(self.plant, self.controller, horizon, |tape| {
                        self.gradient(sc, horizon, tape, &mut g)
                    });
                    (summary, g)
                })
                .collect();
            for (s, g) in &per_rollout {
                total.add(g);
                terms.add(&s.terms);
                collisions += s.collisions;
            }
        }
        let inv = 1.0 / scenarios.len().max(1) as f64;
        let mut grad = total.to_flat(controller, self.controller);
        grad.iter_mut().for_each(|g| *g *= inv);
        BatchGradient {
            summary: RolloutSummary {
                terms: terms.scaled(inv),
                collisions,
            },
            grad,
        }
    }

    /// Mean loss and summed collisions over scenarios, in parallel (no gradient).
    pub fn batch_loss(&self, scenarios: &[Scenario], horizon: usize) -> RolloutSummary {
        let mut terms = LossTerms::default();
        let mut collisions = 0;
        let mut add = |s: &RolloutSummary| {
            terms.add(&s.terms);
            collisions += s.collisions;
        };
        if rayon::current_num_threads() <= 1 || scenarios.len() <= 1 {
            // As in `batch_gradient`: no hand-over to a one-thread pool.
            for sc in scenarios {
                add(&self.simulate(sc, horizon, None));
            }
        } else {
            let per: Vec<RolloutSummary> = scenarios
                .par_iter()
                .map(|sc| self.simulate(sc, horizon, None))
                .collect();
            per.iter().for_each(add);
        }
        RolloutSummary {
            terms: terms.scaled(1.0 / scenarios.len().max(1) as f64),
            collisions,
        }
    }
}

#[cfg(test)]
mod tests;
