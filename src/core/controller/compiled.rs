//! The operator M ready for time stepping: [`CompiledController`] is derived from a
//! [`Controller`] once per parameter update and runs one step forward
//! ([`CompiledController::step`]) or one step's vector–Jacobian product
//! ([`CompiledController::step_vjp`]); [`ControllerTape`] holds what a horizon of steps
//! records for the backward pass and for the parameter gradients
//! ([`ControllerTape::accumulate`]). The closed loop ([`crate::core::rollout`]) and the gain
//! searches of `rpb certify` use the same tape.

use super::{ControllerGrads, Variant};
use crate::core::linalg::{TapeView, copy_small, zero_small};
use crate::core::mlp::CompiledMlp;
use crate::core::ren::{CompiledRen, RenTape};

/// The controller ready for time stepping.
pub struct CompiledController {
    pub variant: Variant,
    pub amplification: f64,
    pub m1_bound: Option<f64>,
    pub ren: Option<CompiledRen>,
    pub mlp: Option<CompiledMlp>,
}

/// One step's controller buffers (views into a tape or into single-step scratch): the REN
/// step vector s = [ξ; ŵ; w], ξ⁺, the REN output y and the MLP activations (input [ŵ, r]
/// first, output last).
pub struct StepMut<'a> {
    pub s: &'a mut [f64],
    pub xi_next: &'a mut [f64],
    pub y: &'a mut [f64],
    pub acts: &'a mut [f64],
}

/// Read-only view of what [`CompiledController::step`] recorded.
#[derive(Clone, Copy)]
pub struct StepRef<'a> {
    pub s: &'a [f64],
    pub xi_next: &'a [f64],
    pub y: &'a [f64],
    pub acts: &'a [f64],
}

/// One step's recorded cotangents (views into a tape): of the REN output y, the total of
/// the REN's next state ξ⁺, of the REN pre-activations, and of the MLP pre-activations.
pub struct CotMut<'a> {
    pub gy: &'a mut [f64],
    pub g_xi: &'a mut [f64],
    pub gz: &'a mut [f64],
    pub mlp_gz: &'a mut [f64],
}

/// Scratch for the controller's backward step; carries the cotangent of the REN state from
/// one step to the previous one.
pub struct ControllerWork {
    g_xi: Vec<f64>,
    g_s: Vec<f64>,
    gm: Vec<f64>,
    g_in: Vec<f64>,
}

impl CompiledController {
    /// Sizes of the per-step buffers: (s, ξ, y, acts).
    pub fn step_sizes(&self) -> (usize, usize, usize, usize) {
        let (k, n, p) = self.ren.as_ref().map_or((0, 0, 0), |r| {
            (r.step_len(), r.dims().state, r.dims().output)
        });
        let a = self.mlp.as_ref().map_or(0, CompiledMlp::activations_len);
        (k, n, p, a)
    }

    /// Sizes of the per-step cotangent records: (REN pre-activations l, MLP pre-activations).
    pub fn cotangent_sizes(&self) -> (usize, usize) {
        (
            self.ren.as_ref().map_or(0, |r| r.dims().nl),
            self.mlp.as_ref().map_or(0, CompiledMlp::cotangents_len),
        )
    }

    pub fn new_work(&self, state_dim: usize, reference_dim: usize) -> ControllerWork {
        let (k, n, _, _) = self.step_sizes();
        ControllerWork {
            g_xi: vec![0.0; n],
            g_s: vec![0.0; k],
            gm: vec![0.0; reference_dim],
            g_in: vec![0.0; state_dim + reference_dim],
        }
    }

    /// Resets the cotangent of the REN state (start of a backward sweep).
    pub fn reset_work(&self, work: &mut ControllerWork) {
        work.g_xi.fill(0.0);
    }

    /// One step: given the REN state in `cur.s[..n]`, the reconstructed disturbance ŵ and the
    /// reference r, fills the rest of `cur` and writes δ.
    #[inline]
    pub fn step(&self, w_hat: &[f64], r: &[f64], cur: StepMut<'_>, delta: &mut [f64]) {
        let a = self.amplification;
        match self.variant {
            Variant::Base => delta.fill(0.0),
            Variant::Bpb | Variant::Rpb => {
                let ren = self.ren.as_ref().expect("REN present for rPB/bPB");
                let n = ren.dims().state;
                copy_small(&mut cur.s[n..n + w_hat.len()], w_hat);
                ren.step(cur.s, cur.xi_next, cur.y);
                // The saturated output replaces y on the tape: its derivative 1 − (y/A)² is
                // a function of it.
                if let Some(bound) = self.m1_bound {
                    for y in cur.y.iter_mut() {
                        *y = bound * (*y / bound).tanh();
                    }
                }
                if let Some(mlp) = &self.mlp {
                    copy_small(&mut cur.acts[..w_hat.len()], w_hat);
                    copy_small(&mut cur.acts[w_hat.len()..w_hat.len() + r.len()], r);
                    mlp.forward(cur.acts);
                    let m = &cur.acts[cur.acts.len() - delta.len()..];
                    for ((d, &y), &mi) in delta.iter_mut().zip(cur.y.iter()).zip(m) {
                        *d = a * y * mi;
                    }
                } else {
                    for (d, &y) in delta.iter_mut().zip(cur.y.iter()) {
                        *d = a * y;
                    }
                }
            }
        }
    }

    /// Vector–Jacobian product of one step: from the cotangent of δ (and, in `work`, that of
    /// the next REN state), *adds* the cotangent of ŵ into `g_w_hat`, records this step's
    /// cotangents in `cot`, and leaves in `work` the cotangent of this step's REN state.
    #[inline]
    pub fn step_vjp(
        &self,
        rec: StepRef<'_>,
        g_delta: &[f64],
        g_w_hat: &mut [f64],
        cot: CotMut<'_>,
        work: &mut ControllerWork,
    ) {
        let a = self.amplification;
        let Some(ren) = &self.ren else { return };
        let nx = g_w_hat.len();
        match &self.mlp {
            Some(mlp) => {
                let m = &rec.acts[rec.acts.len() - g_delta.len()..];
                for i in 0..g_delta.len() {
                    cot.gy[i] = a * g_delta[i] * m[i];
                    work.gm[i] = a * g_delta[i] * rec.y[i];
                }
                mlp.backward(rec.acts, &work.gm, &mut work.g_in, cot.mlp_gz);
                for (g, &gi) in g_w_hat.iter_mut().zip(&work.g_in[..nx]) {
                    *g += gi;
                }
            }
            None => {
                for (gy, &gd) in cot.gy.iter_mut().zip(g_delta) {
                    *gy = a * gd;
                }
            }
        }
        if let Some(bound) = self.m1_bound {
            for (g, &ys) in cot.gy.iter_mut().zip(rec.y) {
                let t = ys / bound;
                *g *= 1.0 - t * t;
            }
        }
        copy_small(cot.g_xi, &work.g_xi);
        ren.step_vjp(rec.s, cot.gy, cot.g_xi, cot.gz, &mut work.g_s);
        let n = ren.dims().state;
        for (g, &gi) in g_w_hat.iter_mut().zip(&work.g_s[n..n + nx]) {
            *g += gi;
        }
        copy_small(&mut work.g_xi, &work.g_s[..n]);
    }
}

/// What a run of controller steps records for the backward pass: per step, the REN step
/// vector s = [ξ; ŵ; w], ξ⁺, the REN output y and the MLP activations (input [ŵ, r] first,
/// output last); and, filled by the backward sweep, each step's cotangents (of y, of ξ⁺ in
/// total, of the REN and of the MLP pre-activations), which [`Self::accumulate`] turns into
/// parameter gradients. `slots` steps are kept, step t in slot t mod slots: the whole horizon
/// for a gradient, two for a plain simulation (step t reads only step t − 1's ξ⁺).
pub struct ControllerTape {
    slots: usize,
    /// (s, ξ, y, acts) per step.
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
}

impl ControllerTape {
    /// A tape of `slots` steps for `c`; with room for the cotangents if `backward`.
    pub fn new(c: &CompiledController, slots: usize, backward: bool) -> Self {
        let (k, n, p, a) = c.step_sizes();
        let (l, g) = c.cotangent_sizes();
        let cot = |w: usize| {
            if backward {
                vec![0.0; slots * w]
            } else {
                Vec::new()
            }
        };
        Self {
            slots,
            sizes: (k, n, p, a),
            cot_sizes: (l, g),
            s: vec![0.0; slots * k],
            xi_next: vec![0.0; slots * n],
            y: vec![0.0; slots * p],
            acts: vec![0.0; slots * a],
            gy: cot(p),
            g_xi: cot(n),
            gz: cot(l),
            mlp_gz: cot(g),
        }
    }

    /// Whether this tape can record `slots` steps of `c` (and their cotangents if `backward`).
    pub fn fits(&self, c: &CompiledController, slots: usize, backward: bool) -> bool {
        self.sizes == c.step_sizes()
            && self.cot_sizes == c.cotangent_sizes()
            && self.slots >= slots
            && (!backward || self.gy.len() == self.slots * self.sizes.2)
    }

    pub fn slots(&self) -> usize {
        self.slots
    }

    /// Step t of `c`: the REN state carried over from step t − 1 (zero at t = 0), the
    /// reconstructed disturbance ŵ and the reference r give δ.
    #[inline]
    pub fn step(
        &mut self,
        c: &CompiledController,
        t: usize,
        w_hat: &[f64],
        r: &[f64],
        delta: &mut [f64],
    ) {
        let (k, n, p, a) = self.sizes;
        let cur = t % self.slots;
        if n > 0 {
            let (s_cur, xi_prev) = if t == 0 {
                (&mut self.s[cur * k..(cur + 1) * k], None)
            } else {
                let prev = (t - 1) % self.slots;
                (
                    &mut self.s[cur * k..(cur + 1) * k],
                    Some(&self.xi_next[prev * n..(prev + 1) * n]),
                )
            };
            match xi_prev {
                Some(xi) => copy_small(&mut s_cur[..n], xi),
                None => zero_small(&mut s_cur[..n]),
            }
        }
        let bufs = StepMut {
            s: &mut self.s[cur * k..(cur + 1) * k],
            xi_next: &mut self.xi_next[cur * n..(cur + 1) * n],
            y: &mut self.y[cur * p..(cur + 1) * p],
            acts: &mut self.acts[cur * a..(cur + 1) * a],
        };
        c.step(w_hat, r, bufs, delta);
    }

    /// The VJP of step t (recorded in full: slots ≥ horizon): from the cotangent of δₜ (and,
    /// in `work`, that of ξₜ₊₁) *adds* the cotangent of ŵₜ into `g_w_hat` and records this
    /// step's cotangents.
    #[inline]
    pub fn step_vjp(
        &mut self,
        c: &CompiledController,
        t: usize,
        g_delta: &[f64],
        g_w_hat: &mut [f64],
        work: &mut ControllerWork,
    ) {
        debug_assert!(
            t < self.slots,
            "step_vjp needs the whole horizon on the tape"
        );
        let (k, n, p, a) = self.sizes;
        let (l, g) = self.cot_sizes;
        let rec = StepRef {
            s: &self.s[t * k..(t + 1) * k],
            xi_next: &self.xi_next[t * n..(t + 1) * n],
            y: &self.y[t * p..(t + 1) * p],
            acts: &self.acts[t * a..(t + 1) * a],
        };
        let cot = CotMut {
            gy: &mut self.gy[t * p..(t + 1) * p],
            g_xi: &mut self.g_xi[t * n..(t + 1) * n],
            gz: &mut self.gz[t * l..(t + 1) * l],
            mlp_gz: &mut self.mlp_gz[t * g..(t + 1) * g],
        };
        c.step_vjp(rec, g_delta, g_w_hat, cot, work);
    }

    /// Adds the parameter gradients of steps 0..`steps` (forward and backward recorded) into
    /// `grads`: Σₜ over the horizon, as small matrix products.
    pub fn accumulate(&self, c: &CompiledController, grads: &mut ControllerGrads, steps: usize) {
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
            mlp.accumulate(
                gm,
                TapeView::full(&self.acts, steps, a),
                TapeView::full(&self.mlp_gz, steps, g),
            );
        }
    }
}
