//! Closed-loop simulation under IMC, and its exact gradient by backpropagation through time.
//!
//! One closed-loop step t (the order of the paper's code and of the golden files), with
//! x₋₁ = 0, v₋₁ = 0, δ₋₁ = 0 and the initial state entering as the first disturbance
//! w₀ = x₀:
//!   1. (xₜ, vₜ) = f(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ) + (wₜ, 0)            — the true plant;
//!   2. ŵₜ = xₜ − f̂ₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ)                      — the controller's nominal
//!      model, fed the same reference the plant step used (eq. (10a) of the paper);
//!   3. δₜ = M(ŵₜ:₀, rₜ)                                         — see [`crate::controller`];
//!   4. ℓₜ = loss(xₜ, δₜ, rₜ).
//!
//! With no model mismatch ŵ = w exactly, and the loop is "open": δ depends only on (w, r).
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

use crate::controller::{
    CompiledController, Controller, ControllerGrads, ControllerTape, ControllerWork, CotMut,
    StepMut, StepRef,
};
use crate::linalg::{TapeView, copy_small, zero_small};
use crate::loss::{LossConfig, LossGrad, LossTerms};
use crate::plant::Plant;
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
    pub what: Vec<f64>,
    /// Loss terms per step (unscaled by 1/T).
    pub step_terms: Vec<LossTerms>,
}

impl Trajectory {
    pub fn x_at(&self, t: usize) -> &[f64] {
        &self.x[t * self.state_dim..(t + 1) * self.state_dim]
    }
    pub fn v_at(&self, t: usize) -> &[f64] {
        &self.v[t * self.controller_dim..(t + 1) * self.controller_dim]
    }
    pub fn delta_at(&self, t: usize) -> &[f64] {
        &self.delta[t * self.reference_dim..(t + 1) * self.reference_dim]
    }
    pub fn r_at(&self, t: usize) -> &[f64] {
        &self.r[t * self.reference_dim..(t + 1) * self.reference_dim]
    }
    pub fn what_at(&self, t: usize) -> &[f64] {
        &self.what[t * self.state_dim..(t + 1) * self.state_dim]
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

/// Per-rollout reusable memory: the tape and scratch. One per rayon worker.
pub struct Workspace {
    horizon: usize,
    nx: usize,
    nv: usize,
    nr: usize,
    sizes: (usize, usize, usize, usize),
    x: Vec<f64>,
    v: Vec<f64>,
    delta: Vec<f64>,
    s: Vec<f64>,
    xi_next: Vec<f64>,
    y: Vec<f64>,
    acts: Vec<f64>,
    // recorded cotangents
    cot_sizes: (usize, usize),
    gy: Vec<f64>,
    g_xi: Vec<f64>,
    gz: Vec<f64>,
    mlp_gz: Vec<f64>,
    /// Loss gradient of each step with respect to xₜ and δₜ (computed in the forward pass:
    /// it depends on nothing later).
    gloss_x: Vec<f64>,
    gloss_delta: Vec<f64>,
    /// What the plant's step keeps for its VJP ([`Plant::record_len`] per step).
    plant_rec: Vec<f64>,
    work: ControllerWork,
    // scratch
    model_x: Vec<f64>,
    model_v: Vec<f64>,
    what: Vec<f64>,
    pos: Vec<f64>,
    vel: Vec<f64>,
    gpos: Vec<f64>,
    gvel: Vec<f64>,
    gx: Vec<f64>,
    gv: Vec<f64>,
    gdelta: Vec<f64>,
    gx_prev: Vec<f64>,
    gv_prev: Vec<f64>,
    gdelta_prev: Vec<f64>,
    g_what: Vec<f64>,
    neg_g_what: Vec<f64>,
    zeros_v: Vec<f64>,
}

impl Workspace {
    pub fn new<P: Plant>(plant: &P, controller: &CompiledController, horizon: usize) -> Self {
        let (nx, nv, nr) = (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
        );
        let sizes = controller.step_sizes();
        let (k, n, p, a) = sizes;
        let cot_sizes = controller.cotangent_sizes();
        Self {
            horizon,
            nx,
            nv,
            nr,
            sizes,
            x: vec![0.0; horizon * nx],
            v: vec![0.0; horizon * nv],
            delta: vec![0.0; horizon * nr],
            s: vec![0.0; horizon * k],
            xi_next: vec![0.0; horizon * n],
            y: vec![0.0; horizon * p],
            acts: vec![0.0; horizon * a],
            cot_sizes,
            gy: vec![0.0; horizon * p],
            g_xi: vec![0.0; horizon * n],
            gz: vec![0.0; horizon * cot_sizes.0],
            mlp_gz: vec![0.0; horizon * cot_sizes.1],
            gloss_x: vec![0.0; horizon * nx],
            gloss_delta: vec![0.0; horizon * nr],
            plant_rec: vec![0.0; horizon * plant.record_len()],
            work: controller.new_work(nx, nr),
            model_x: vec![0.0; nx],
            model_v: vec![0.0; nv],
            what: vec![0.0; nx],
            pos: vec![0.0; plant.tracked().len()],
            vel: vec![0.0; plant.velocities().len()],
            gpos: vec![0.0; plant.tracked().len()],
            gvel: vec![0.0; plant.velocities().len()],
            gx: vec![0.0; nx],
            gv: vec![0.0; nv],
            gdelta: vec![0.0; nr],
            gx_prev: vec![0.0; nx],
            gv_prev: vec![0.0; nv],
            gdelta_prev: vec![0.0; nr],
            g_what: vec![0.0; nx],
            neg_g_what: vec![0.0; nx],
            zeros_v: vec![0.0; nv],
        }
    }

    fn fits<P: Plant>(&self, plant: &P, controller: &CompiledController, horizon: usize) -> bool {
        self.nx == plant.state_dim()
            && self.nv == plant.controller_dim()
            && self.nr == plant.reference_dim()
            && self.sizes == controller.step_sizes()
            && self.cot_sizes == controller.cotangent_sizes()
            && self.plant_rec.len() == self.horizon * plant.record_len()
            && self.horizon >= horizon
    }
}

thread_local! {
    /// One reusable tape per thread (rayon's workers live for the whole run). A rollout
    /// overwrites everything it reads, so which thread's tape it gets does not matter.
    static WORKSPACE: std::cell::RefCell<Option<Workspace>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` with this thread's workspace, (re)sized for the problem if needed.
fn with_workspace<P: Plant, R>(
    plant: &P,
    controller: &CompiledController,
    horizon: usize,
    f: impl FnOnce(&mut Workspace) -> R,
) -> R {
    WORKSPACE.with(|cell| {
        let mut slot = cell.borrow_mut();
        if !slot
            .as_ref()
            .is_some_and(|ws| ws.fits(plant, controller, horizon))
        {
            *slot = Some(Workspace::new(plant, controller, horizon));
        }
        f(slot.as_mut().expect("workspace was just created"))
    })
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

impl<P: Plant, M: Plant> ClosedLoop<'_, P, M> {
    /// Simulates without a tape. Returns the loss (mean over the horizon) and collision count;
    /// fills `record` if given.
    pub fn simulate(
        &self,
        sc: &Scenario,
        horizon: usize,
        mut record: Option<&mut Trajectory>,
    ) -> RolloutSummary {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let (k, n, p, a) = self.controller.step_sizes();
        let (mut x, mut v, mut delta) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
        let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
        let (mut mx, mut mv, mut what) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nx]);
        let (mut s, mut xi_next, mut y, mut acts) =
            (vec![0.0; k], vec![0.0; n], vec![0.0; p], vec![0.0; a]);
        let mut pos = vec![0.0; self.plant.tracked().len()];
        let mut vel = vec![0.0; self.plant.velocities().len()];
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
            let r = sc.reference_at(t);
            self.plant.step(&x, &v, &delta, r, &mut xn, &mut vn);
            if let Some(w) = sc.disturbance_at(t) {
                for (xi, wi) in xn.iter_mut().zip(w) {
                    *xi += wi;
                }
            }
            self.model.step(&x, &v, &delta, r, &mut mx, &mut mv);
            for i in 0..nx {
                what[i] = xn[i] - mx[i];
            }
            std::mem::swap(&mut x, &mut xn);
            std::mem::swap(&mut v, &mut vn);
            if n > 0 {
                s[..n].copy_from_slice(&xi_next);
            }
            let bufs = StepMut {
                s: &mut s,
                xi_next: &mut xi_next,
                y: &mut y,
                acts: &mut acts,
            };
            self.controller.step(&what, r, bufs, &mut delta);
            gather(&mut pos, &x, self.plant.tracked());
            gather(&mut vel, &x, self.plant.velocities());
            let terms = self.loss.step(&pos, &vel, &delta, r, None);
            total.add(&terms);
            collisions += self.loss.collisions(&pos);
            if let Some(rec) = record.as_deref_mut() {
                rec.x.extend_from_slice(&x);
                rec.v.extend_from_slice(&v);
                rec.delta.extend_from_slice(&delta);
                rec.r.extend_from_slice(r);
                rec.what.extend_from_slice(&what);
                rec.step_terms.push(terms);
            }
        }
        RolloutSummary {
            terms: total.scaled(1.0 / horizon as f64),
            collisions,
        }
    }

    /// Whether the nominal model is the true plant itself (the same object): then ŵ = w and
    /// the model's step and VJP need not be evaluated twice.
    fn model_is_plant(&self) -> bool {
        std::ptr::addr_eq(self.plant as *const P, self.model as *const M)
    }

    /// Loss of one rollout and its gradient: the explicit-form gradients are *added* into
    /// `grads` (not yet pulled back to the free parameters).
    pub fn gradient(
        &self,
        sc: &Scenario,
        horizon: usize,
        ws: &mut Workspace,
        grads: &mut ControllerGrads,
    ) -> RolloutSummary {
        let plant = self.plant;
        if !ws.fits(plant, self.controller, horizon) {
            *ws = Workspace::new(plant, self.controller, horizon);
        }
        let (nx, nv, nr) = (ws.nx, ws.nv, ws.nr);
        let (k, n, p, a) = self.controller.step_sizes();
        let (l, g) = self.controller.cotangent_sizes();
        let tracked = plant.tracked();
        let velocities = plant.velocities();
        let rec_len = plant.record_len();
        let same_model = self.model_is_plant();
        let scale = 1.0 / horizon as f64;
        let zeros_x = vec![0.0; nx];
        let zeros_v = vec![0.0; nv];
        let zeros_r = vec![0.0; nr];

        // ---- forward, recording the tape ----
        let mut total = LossTerms::default();
        let mut collisions = 0;
        for t in 0..horizon {
            let r = sc.reference_at(t);
            let (before_x, cur_x) = ws.x.split_at_mut(t * nx);
            let (before_v, cur_v) = ws.v.split_at_mut(t * nv);
            let (before_d, cur_d) = ws.delta.split_at_mut(t * nr);
            let (xp, vp, dp): (&[f64], &[f64], &[f64]) = if t == 0 {
                (&zeros_x, &zeros_v, &zeros_r)
            } else {
                (
                    &before_x[(t - 1) * nx..],
                    &before_v[(t - 1) * nv..],
                    &before_d[(t - 1) * nr..],
                )
            };
            let (xt, vt, dt) = (&mut cur_x[..nx], &mut cur_v[..nv], &mut cur_d[..nr]);
            let rec_t = &mut ws.plant_rec[t * rec_len..(t + 1) * rec_len];
            plant.step_recorded(xp, vp, dp, r, xt, vt, rec_t);
            if same_model {
                // f̂(prev) = f(prev): keep it before the disturbance is added.
                copy_small(&mut ws.model_x, xt);
            } else {
                self.model
                    .step(xp, vp, dp, r, &mut ws.model_x, &mut ws.model_v);
            }
            if let Some(w) = sc.disturbance_at(t) {
                for (xi, wi) in xt.iter_mut().zip(w) {
                    *xi += wi;
                }
            }
            for i in 0..nx {
                ws.what[i] = xt[i] - ws.model_x[i];
            }
            // Controller, with the REN state carried over from the previous step.
            let s_t = &mut ws.s[t * k..(t + 1) * k];
            if n > 0 {
                if t == 0 {
                    zero_small(&mut s_t[..n]);
                } else {
                    copy_small(&mut s_t[..n], &ws.xi_next[(t - 1) * n..t * n]);
                }
            }
            let bufs = StepMut {
                s: s_t,
                xi_next: &mut ws.xi_next[t * n..(t + 1) * n],
                y: &mut ws.y[t * p..(t + 1) * p],
                acts: &mut ws.acts[t * a..(t + 1) * a],
            };
            self.controller.step(&ws.what, r, bufs, dt);
            // Loss at t and its gradient with respect to (xₜ, δₜ).
            gather(&mut ws.pos, xt, tracked);
            gather(&mut ws.vel, xt, velocities);
            zero_small(&mut ws.gpos);
            zero_small(&mut ws.gvel);
            let gdt = &mut ws.gloss_delta[t * nr..(t + 1) * nr];
            zero_small(gdt);
            let terms = self.loss.step(
                &ws.pos,
                &ws.vel,
                dt,
                r,
                Some(LossGrad {
                    pos: &mut ws.gpos,
                    vel: &mut ws.gvel,
                    delta: gdt,
                    scale,
                }),
            );
            let gxt = &mut ws.gloss_x[t * nx..(t + 1) * nx];
            zero_small(gxt);
            scatter_add(gxt, &ws.gpos, tracked);
            scatter_add(gxt, &ws.gvel, velocities);
            total.add(&terms);
            collisions += self.loss.collisions(&ws.pos);
        }

        // ---- backward ----
        let work = &mut ws.work;
        self.controller.reset_work(work);
        ws.gx.fill(0.0);
        ws.gv.fill(0.0);
        ws.gdelta.fill(0.0);
        for t in (0..horizon).rev() {
            let r = sc.reference_at(t);
            // Loss at t.
            for (g, &gl) in ws.gx.iter_mut().zip(&ws.gloss_x[t * nx..(t + 1) * nx]) {
                *g += gl;
            }
            for (g, &gl) in ws
                .gdelta
                .iter_mut()
                .zip(&ws.gloss_delta[t * nr..(t + 1) * nr])
            {
                *g += gl;
            }
            // Controller: δₜ = M(ŵₜ, rₜ).
            zero_small(&mut ws.g_what);
            let rec = StepRef {
                s: &ws.s[t * k..(t + 1) * k],
                xi_next: &ws.xi_next[t * n..(t + 1) * n],
                y: &ws.y[t * p..(t + 1) * p],
                acts: &ws.acts[t * a..(t + 1) * a],
            };
            let cot = CotMut {
                gy: &mut ws.gy[t * p..(t + 1) * p],
                g_xi: &mut ws.g_xi[t * n..(t + 1) * n],
                gz: &mut ws.gz[t * l..(t + 1) * l],
                mlp_gz: &mut ws.mlp_gz[t * g..(t + 1) * g],
            };
            self.controller
                .step_vjp(rec, &ws.gdelta, &mut ws.g_what, cot, work);
            if t == 0 {
                break;
            }
            let xp = &ws.x[(t - 1) * nx..t * nx];
            let vp = &ws.v[(t - 1) * nv..t * nv];
            let dp = &ws.delta[(t - 1) * nr..t * nr];
            let rec_t = &ws.plant_rec[t * rec_len..(t + 1) * rec_len];
            zero_small(&mut ws.gx_prev);
            zero_small(&mut ws.gv_prev);
            zero_small(&mut ws.gdelta_prev);
            // With model == plant, ŵₜ = xₜ − f(prev) and xₜ = f(prev) + wₜ: the two paths
            // through f cancel, so f's VJP takes only the other uses of xₜ (exact, by
            // linearity). Otherwise xₜ is also used through ŵₜ = xₜ − f̂ₓ(prev), and the model
            // term is pulled back after the plant step.
            if !same_model {
                for i in 0..nx {
                    ws.gx[i] += ws.g_what[i];
                    ws.neg_g_what[i] = -ws.g_what[i];
                }
            }
            plant.step_vjp_recorded(
                xp,
                vp,
                dp,
                r,
                rec_t,
                &ws.gx,
                &ws.gv,
                &mut ws.gx_prev,
                &mut ws.gv_prev,
                &mut ws.gdelta_prev,
            );
            if !same_model {
                self.model.step_vjp(
                    xp,
                    vp,
                    dp,
                    r,
                    &ws.neg_g_what,
                    &ws.zeros_v,
                    &mut ws.gx_prev,
                    &mut ws.gv_prev,
                    &mut ws.gdelta_prev,
                );
            }
            std::mem::swap(&mut ws.gx, &mut ws.gx_prev);
            std::mem::swap(&mut ws.gv, &mut ws.gv_prev);
            std::mem::swap(&mut ws.gdelta, &mut ws.gdelta_prev);
        }
        // Parameter gradients: Σₜ over the horizon, as small matrix products.
        self.controller.accumulate(
            grads,
            &ControllerTape {
                s: TapeView::full(&ws.s, horizon, k),
                xi_next: TapeView::full(&ws.xi_next, horizon, n),
                acts: TapeView::full(&ws.acts, horizon, a),
                gy: TapeView::full(&ws.gy, horizon, p),
                g_xi: TapeView::full(&ws.g_xi, horizon, n),
                gz: TapeView::full(&ws.gz, horizon, l),
                mlp_gz: TapeView::full(&ws.mlp_gz, horizon, g),
            },
        );
        RolloutSummary {
            terms: total.scaled(scale),
            collisions,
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
            with_workspace(self.plant, self.controller, horizon, |ws| {
                for sc in scenarios {
                    g.fill_zero();
                    let s = self.gradient(sc, horizon, ws, &mut g);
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
                    let summary = with_workspace(self.plant, self.controller, horizon, |ws| {
                        self.gradient(sc, horizon, ws, &mut g)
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
