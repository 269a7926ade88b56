//! Plants written as equations: states, inputs and named parameters, the dynamics in
//! continuous time (dx/dt = f(x, u), integrated by explicit Euler or RK4 with sub-steps, the
//! input held over a step) or discrete time (x⁺ = f(x, u)), the tracked outputs y = h(x),
//! and a base controller — integral gains designed on the linearisation at an operating
//! point (LQR or pole placement, as for [`super::linear`]) or given, or the controller
//! written as equations too.
//!
//! The step (x, v, δ, r) ↦ (x⁺, v⁺) is compiled once into a flat [`tape::Tape`] (shared
//! subexpressions, constants and parameters folded in) that runs the L lanes of a lockstep
//! block together. Its VJP is derived from the same expressions, so every derivative is
//! exact and none is written by hand ([`check::check_vjp`](super::check::check_vjp) passes
//! for any equations): in discrete time with integral gains, a second tape of preaccumulated
//! partial derivatives that does the built-in robots' hand-written operations in their order
//! ([`EquationsPlant::build_vjp`]); otherwise the step tape's reverse sweep. With integral
//! gains the base controller is the linear kind's:
//!   v⁺ = v + (r + δ − y),   u = u_op − K (x − x_op) − K_i v⁺,
//! each component of u summed as K's row in column order with fused multiply-adds (what the
//! built-in robots compute), and x⁺ = f(x, u).
//!
//! Refusals ([`EquationsPlant::new`], [`EquationsPlant::check_base_loop`]): a loop that does
//! not track at the operating point — no equilibrium of the closed loop near it, a
//! linearisation there that is not Schur stable, or outputs that do not follow a change of
//! the reference with zero steady-state error (the DC gain from r to y is not the identity)
//! — each with the reason. Model mismatch changes the named parameters
//! ([`EquationsPlant::with_params`]); the base controller (gains and operating point) stays.
//!
//! Why not a crate: exmex parses and differentiates expressions, but its errors are a message
//! without a position (no file:line:column inside the string), its variables are ordered
//! alphabetically per expression, and each partial derivative is a separate expression — a
//! Jacobian of n² expressions evaluated one rollout at a time, no reverse mode, no sharing
//! across equations, RK4 stages and the controller, no lockstep lanes; num-dual's dual numbers
//! need one tangent per input for a VJP (see [`generic`]). The parser is ~400 lines and the
//! tape ~600, with the derivatives tested against central differences.
//!
//! [`expr`] is the expression language, [`model`] the resolved names and their lowering,
//! [`tape`] the graph and its tape, [`generic`] Rust plants written once over a scalar type.

pub mod expr;
pub mod generic;
pub mod model;
pub mod tape;
#[cfg(test)]
mod tests;

use super::Plant;
use super::error::{PlantError, PlantErrorKind};
use super::lanes::{output_tracked, output_vjp_tracked};
use super::linear::LinearPlant;
use crate::core::lanes::{Lane, lanes, lanes_mut};
use crate::core::linalg::spectral_radius;
use crate::core::linalg::{Matrix, inverse};
use faer::c64;
use model::{Model, ModelError};
use std::cell::RefCell;
use std::sync::Arc;
use tape::{Graph, Id, Tape};

fn err(kind: PlantErrorKind, message: impl Into<String>) -> PlantError {
    PlantError::new(kind, message)
}

/// How the base controller's integral gains are chosen.
#[derive(Clone, Debug, PartialEq)]
pub enum GainDesign {
    /// Discrete LQR on the augmented linearisation, weights Q ((n + p)²) and R (m²).
    Lqr { q: Matrix, r: Matrix },
    /// Pole placement (one input): the n + p poles of the linearised loop.
    Poles(Vec<c64>),
    /// Given K (m × n) and K_i (m × p).
    Explicit { k: Matrix, k_i: Matrix },
}

/// The base controller of an equations plant.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum BaseLaw {
    /// v⁺ = v + (r + δ − y), u = u_op − K (x − x_op) − K_i v⁺.
    Gains {
        k: Matrix,
        k_i: Matrix,
        x_op: Vec<f64>,
        u_op: Vec<f64>,
    },
    /// The model's controller equations.
    Equations,
}

/// An equations plant with its base controller (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct EquationsPlant {
    model: Arc<Model>,
    params: Vec<(String, f64)>,
    h: f64,
    law: BaseLaw,
    /// The operating point (x, u) of the design and of the tracking check.
    x_op: Vec<f64>,
    u_op: Vec<f64>,
    /// (x, v, δ, r) ↦ (x⁺, v⁺).
    step: Tape,
    /// With integral gains and discrete time, the step's VJP as a tape of its own (see
    /// [`Self::build_vjp`]); otherwise the VJP is the step tape's reverse sweep.
    vjp: Option<Tape>,
    /// (x, v, δ, r) ↦ u (reported only: [`Plant::input`]).
    input: Tape,
    /// x ↦ y.
    output: Tape,
    tracked: Vec<usize>,
    velocities: Vec<usize>,
}

thread_local! {
    /// Slot values and cotangents of the tapes, grown as needed and kept: no allocation per
    /// step.
    static SCRATCH: RefCell<(Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` on two scratch lane buffers of `slots` lane vectors each (contents undefined).
#[inline]
fn with_scratch<const L: usize, R>(
    slots: usize,
    f: impl FnOnce(&mut [[f64; L]], &mut [[f64; L]]) -> R,
) -> R {
    let len = slots * L;
    SCRATCH.with(|s| match s.try_borrow_mut() {
        Ok(mut s) => {
            let (a, b) = &mut *s;
            if a.len() < len {
                a.resize(len, 0.0);
                b.resize(len, 0.0);
            }
            f(lanes_mut(&mut a[..len]), lanes_mut(&mut b[..len]))
        }
        Err(_) => {
            let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
            f(lanes_mut(&mut a), lanes_mut(&mut b))
        }
    })
}

/// What [`EquationsPlant::new`] needs besides the model.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantOptions {
    pub params: Vec<(String, f64)>,
    /// Duration of one step (s).
    pub h: f64,
    pub velocities: Vec<usize>,
    /// The operating point's state (default 0) and input (default: solved so that x_op is
    /// an equilibrium).
    pub x_op: Option<Vec<f64>>,
    pub u_op: Option<Vec<f64>>,
}

impl EquationsPlant {
    /// The plant with its base controller: gains by `design` (`None`: the model's controller
    /// equations). Refused unless the closed loop tracks at the operating point.
    pub fn new(
        model: Arc<Model>,
        options: &PlantOptions,
        design: Option<&GainDesign>,
    ) -> Result<Self, PlantError> {
        let (n, m, p) = (model.state_dim(), model.input_dim(), model.output_dim());
        let x_op = options.x_op.clone().unwrap_or_else(|| vec![0.0; n]);
        if x_op.len() != n {
            return Err(err(
                PlantErrorKind::Shape,
                format!(
                    "the operating point has {} states, expected n = {n}",
                    x_op.len()
                ),
            ));
        }
        if let Some(u) = &options.u_op
            && u.len() != m
        {
            return Err(err(
                PlantErrorKind::Shape,
                format!(
                    "the operating input has {} entries, expected m = {m}",
                    u.len()
                ),
            ));
        }
        if design.is_none() && model.controller.is_none() {
            return Err(err(
                PlantErrorKind::Design,
                "the base controller is neither designed nor written as equations",
            ));
        }
        let mut plant = Self {
            model: model.clone(),
            params: options.params.clone(),
            h: options.h,
            law: BaseLaw::Equations,
            u_op: options.u_op.clone().unwrap_or_else(|| vec![0.0; m]),
            x_op,
            step: Graph::new(1).compile(&[]),
            vjp: None,
            input: Graph::new(1).compile(&[]),
            output: Graph::new(1).compile(&[]),
            tracked: model.output_states().unwrap_or_default(),
            velocities: options.velocities.clone(),
        };
        plant.output = plant.build_output();
        if design.is_some() && options.u_op.is_none() {
            plant.u_op = plant.solve_operating_input()?;
        }
        if let Some(d) = design {
            let (a, b, c) = plant.linearisation();
            for (name, mat) in [("A", &a), ("B", &b), ("C", &c)] {
                if mat.as_slice().iter().any(|v| !v.is_finite()) {
                    return Err(err(
                        PlantErrorKind::NonFinite,
                        format!(
                            "the linearisation at the operating point is not finite (∂{} has a NaN or infinite entry): is a denominator 0 there, or h or a parameter so large that a value overflows?",
                            match name {
                                "A" => "x⁺/∂x",
                                "B" => "x⁺/∂u",
                                _ => "y/∂x",
                            }
                        ),
                    ));
                }
            }
            let (k, k_i) = match d {
                GainDesign::Lqr { q, r } => LinearPlant::lqr(&a, &b, &c, q, r, &[])
                    .map(|(l, _)| (l.k().clone(), l.k_i().clone())),
                GainDesign::Poles(poles) => LinearPlant::place(&a, &b, &c, poles, &[])
                    .map(|l| (l.k().clone(), l.k_i().clone())),
                GainDesign::Explicit { k, k_i } => {
                    if k.shape() != (m, n) || k_i.shape() != (m, p) {
                        return Err(err(
                            PlantErrorKind::Shape,
                            format!(
                                "K is {} × {} and K_i {} × {}, expected m × n = {m} × {n} and m × p = {m} × {p}",
                                k.rows(),
                                k.cols(),
                                k_i.rows(),
                                k_i.cols()
                            ),
                        ));
                    }
                    Ok((k.clone(), k_i.clone()))
                }
            }
            .map_err(|e| PlantError {
                message: format!("on the linearisation at the operating point: {}", e.message),
                ..e
            })?;
            plant.law = BaseLaw::Gains {
                k,
                k_i,
                x_op: plant.x_op.clone(),
                u_op: plant.u_op.clone(),
            };
        }
        plant.step = plant.build_step();
        plant.vjp = plant.build_vjp();
        plant.input = plant.build_input();
        plant.check_base_loop()?;
        Ok(plant)
    }

    /// The same plant and base controller with some parameters replaced (names that are not
    /// parameters are ignored), without re-checking the loop.
    pub(crate) fn with_params(&self, values: &[(&str, f64)]) -> Self {
        let mut p = self.clone();
        for &(name, v) in values {
            if let Some(slot) = p.params.iter_mut().find(|(n, _)| n == name) {
                slot.1 = v;
            }
        }
        p.output = p.build_output();
        p.step = p.build_step();
        p.vjp = p.build_vjp();
        p.input = p.build_input();
        p
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    pub fn params(&self) -> &[(String, f64)] {
        &self.params
    }

    pub fn parameter(&self, name: &str) -> Option<f64> {
        self.params.iter().find(|p| p.0 == name).map(|p| p.1)
    }

    pub(crate) fn parameter_names(&self) -> Vec<String> {
        self.params.iter().map(|p| p.0.clone()).collect()
    }

    pub(crate) fn law(&self) -> &BaseLaw {
        &self.law
    }

    /// Duration of one step (s).
    pub fn time_step(&self) -> f64 {
        self.h
    }

    pub fn operating_point(&self) -> (&[f64], &[f64]) {
        (&self.x_op, &self.u_op)
    }

    /// The step's tape (for statistics and benchmarks).
    pub fn step_tape(&self) -> &Tape {
        &self.step
    }

    fn build_output(&self) -> Tape {
        let n = self.model.state_dim();
        let mut g = Graph::new(n);
        let x: Vec<Id> = (0..n).map(|i| g.input(i)).collect();
        let y = self
            .model
            .lower_outputs(&mut g, &self.params, self.h, false, &x)
            .expect("a resolved model lowers");
        g.compile(&y)
    }

    /// (x, u) ↦ x⁺: the plant alone.
    fn build_plant(&self) -> Tape {
        let (n, m) = (self.model.state_dim(), self.model.input_dim());
        let mut g = Graph::new(n + m);
        let x: Vec<Id> = (0..n).map(|i| g.input(i)).collect();
        let u: Vec<Id> = (0..m).map(|i| g.input(n + i)).collect();
        let xn = self
            .model
            .lower_step(&mut g, &self.params, self.h, &x, &u)
            .expect("a resolved model lowers");
        g.compile(&xn)
    }

    /// The graph of the base law on the step's inputs (x, v, δ, r): it and the ids of x, v⁺
    /// and u. [`Self::build_step`] continues it with the model's step; [`Self::build_input`]
    /// stops at u.
    /// `extra` more inputs follow (x, v, δ, r).
    fn lower_law(&self, extra: usize) -> (Graph, Vec<Id>, Vec<Id>, Vec<Id>) {
        let model = &self.model;
        let (n, p) = (model.state_dim(), model.output_dim());
        let nv = self.controller_dim();
        let mut g = Graph::new(n + nv + 2 * p + extra);
        let x: Vec<Id> = (0..n).map(|i| g.input(i)).collect();
        let v: Vec<Id> = (0..nv).map(|i| g.input(n + i)).collect();
        let d: Vec<Id> = (0..p).map(|i| g.input(n + nv + i)).collect();
        let r: Vec<Id> = (0..p).map(|i| g.input(n + nv + p + i)).collect();
        let y = model
            .lower_outputs(&mut g, &self.params, self.h, false, &x)
            .expect("a resolved model lowers");
        let (vn, u) = match &self.law {
            BaseLaw::Gains { k, k_i, x_op, u_op } => {
                // v⁺ = v + ((r + δ) − y)
                let vn: Vec<Id> = (0..p)
                    .map(|i| {
                        let rd = g.add(r[i], d[i]);
                        let e = g.sub(rd, y[i]);
                        g.add(v[i], e)
                    })
                    .collect();
                let dx: Vec<Id> = x
                    .iter()
                    .zip(x_op)
                    .map(|(&xi, &o)| {
                        let o = g.constant(o);
                        g.sub(xi, o)
                    })
                    .collect();
                let u: Vec<Id> = (0..k.rows())
                    .map(|j| {
                        // K (x − x_op) + K_i v⁺ in column order, fused multiply-adds.
                        let mut acc: Option<Id> = None;
                        let terms = (0..n)
                            .map(|l| (k[(j, l)], dx[l]))
                            .chain((0..p).map(|l| (k_i[(j, l)], vn[l])));
                        for (c, operand) in terms {
                            if c == 0.0 {
                                continue;
                            }
                            let c = g.constant(c);
                            acc = Some(match acc {
                                None => g.mul(c, operand),
                                Some(a) => g.fma(c, operand, a),
                            });
                        }
                        let acc = acc.unwrap_or_else(|| g.constant(0.0));
                        if u_op[j] == 0.0 {
                            g.neg(acc)
                        } else {
                            let u0 = g.constant(u_op[j]);
                            g.sub(u0, acc)
                        }
                    })
                    .collect();
                (vn, u)
            }
            BaseLaw::Equations => {
                let c = model
                    .lower_controller(&mut g, &self.params, self.h, &x, &v, &r, &d, &y, false)
                    .expect("a resolved model lowers");
                (c.next, c.inputs)
            }
        };
        (g, x, vn, u)
    }

    /// (x, v, δ, r) ↦ (x⁺, v⁺).
    fn build_step(&self) -> Tape {
        let (mut g, x, vn, u) = self.lower_law(0);
        let xn = self
            .model
            .lower_step(&mut g, &self.params, self.h, &x, &u)
            .expect("a resolved model lowers");
        let outs: Vec<Id> = xn.into_iter().chain(vn).collect();
        g.compile(&outs)
    }

    /// (x, v, δ, r) ↦ u, the input the step applies.
    fn build_input(&self) -> Tape {
        let (g, _, _, u) = self.lower_law(0);
        g.compile(&u)
    }

    /// With integral gains and discrete time: the step's VJP compiled as a tape that runs
    /// forward, (x, v, δ, r, ḡx⁺, ḡv⁺, gx, gv, gδ) ↦ (gx, gv, gδ) after adding. It is the
    /// chain rule in the order of the step's three parts — v⁺ = v + (r + δ − y(x)), the law
    /// u = u_op − K (x − x_op) − K_i v⁺, the equations x⁺ = f(x, u) — with each part's
    /// partial derivatives preaccumulated (derived from its expressions by
    /// [`Graph::tangents`], so a constant factor such as h·(−k/m) is one constant and
    /// ∂x⁺ᵢ/∂xⱼ one expression):
    ///  1. ḡuⱼ = Σᵢ (∂x⁺ᵢ/∂uⱼ) ḡx⁺ᵢ, summed over the equations i in order;
    ///  2. the law transposed, fused multiply-adds over K's rows in order (K's zeros
    ///     skipped): the total cotangent of v⁺, ḡv⁺ₗ + Σⱼ K_i[j, l] (−ḡuⱼ), and
    ///     gxₗ + Σⱼ K[j, l] (−ḡuⱼ);
    ///  3. the partial derivatives of (x⁺, v⁺) at fixed u, each input's terms
    ///     (∂x⁺ᵢ/∂xₗ) ḡx⁺ᵢ, then (∂v⁺ᵢ/∂xₗ) times v⁺ᵢ's total cotangent, summed over i in
    ///     output order (x⁺ then v⁺), and that sum added to the input's cotangent.
    ///
    /// A product with a partial 1 is not formed and one with −1 subtracts. This is the
    /// order of operations of the built-in robots' hand-written VJP (their gains enter the
    /// same way), so an equations plant that computes their step gives their gradients to
    /// the bit. Continuous time keeps the reverse sweep: an integrator's ∂x⁺/∂x is a
    /// product through every stage, dearer to preaccumulate than to sweep; and so do
    /// equations with min, max or a variable exponent (see [`Graph::tangents`]).
    fn build_vjp(&self) -> Option<Tape> {
        let BaseLaw::Gains { k, k_i, .. } = &self.law else {
            return None;
        };
        if !matches!(self.model.time, model::Time::Discrete) {
            return None;
        }
        let (n, p, m) = (
            self.model.state_dim(),
            self.model.output_dim(),
            self.model.input_dim(),
        );
        let nv = p;
        let base = n + nv + 2 * p;
        let (mut g, x, vn, u) = self.lower_law(2 * n + 2 * nv + p);
        let xn = self
            .model
            .lower_step(&mut g, &self.params, self.h, &x, &u)
            .expect("a resolved model lowers");
        let input = |g: &Graph, i: usize| g.input(base + i);
        let gxn: Vec<Id> = (0..n).map(|i| input(&g, i)).collect();
        let gvn: Vec<Id> = (0..nv).map(|i| input(&g, n + i)).collect();
        let seeds: Vec<Id> = (0..n + nv + p).map(|i| input(&g, n + nv + i)).collect();
        // The vars: x, v, δ (inputs 0 … n + nv + p − 1), then u.
        let vars: Vec<Id> = (0..n + nv + p)
            .map(|i| g.input(i))
            .chain(u.iter().copied())
            .collect();
        let outs: Vec<Id> = xn.iter().chain(&vn).copied().collect();
        let jac = g.tangents(&vars, &outs)?;
        let nin = n + nv + p;
        // 1. ḡu
        let neg_gu: Vec<Option<Id>> = (0..m)
            .map(|j| {
                let mut s: Option<Id> = None;
                for (i, row) in jac[..n].iter().enumerate() {
                    if let Some(&(_, d)) = row.iter().find(|(w, _)| *w == nin + j) {
                        let t = g.mul(d, gxn[i]);
                        s = Some(match s {
                            None => t,
                            Some(a) => g.add(a, t),
                        });
                    }
                }
                s.map(|s| g.neg(s))
            })
            .collect();
        // 2. The law transposed.
        let transposed = |g: &mut Graph, gains: &Matrix, l: usize, start: Id| {
            let mut acc = start;
            for (j, gu) in neg_gu.iter().enumerate() {
                if let Some(gu) = *gu
                    && gains[(j, l)] != 0.0
                {
                    let c = g.constant(gains[(j, l)]);
                    acc = g.fma(c, gu, acc);
                }
            }
            acc
        };
        let gv_total: Vec<Id> = (0..p).map(|l| transposed(&mut g, k_i, l, gvn[l])).collect();
        let mut result: Vec<Id> = seeds.clone();
        for (l, r) in result.iter_mut().enumerate().take(n) {
            *r = transposed(&mut g, k, l, *r);
        }
        // 3. The partial derivatives at fixed u, in output order.
        let cot: Vec<Id> = gxn.iter().chain(&gv_total).copied().collect();
        let mut local: Vec<Option<Id>> = vec![None; nin];
        for (row, &c) in jac.iter().zip(&cot) {
            for &(w, d) in row {
                if w >= nin {
                    continue;
                }
                let one = g.as_const(d) == Some(1.0);
                let minus = g.as_const(d) == Some(-1.0);
                local[w] = Some(match (local[w], one, minus) {
                    (None, true, _) => c,
                    (None, _, true) => g.neg(c),
                    (None, _, _) => g.mul(d, c),
                    (Some(s), true, _) => g.add(s, c),
                    (Some(s), _, true) => g.sub(s, c),
                    (Some(s), _, _) => {
                        let t = g.mul(d, c);
                        g.add(s, t)
                    }
                });
            }
        }
        for (r, l) in result.iter_mut().zip(local) {
            if let Some(l) = l {
                *r = g.add(*r, l);
            }
        }
        Some(g.compile(&result))
    }

    /// ∂(outputs)/∂(inputs) of a tape at one point, by one reverse sweep per output.
    fn tape_jacobian(tape: &Tape, inputs: &[f64]) -> (Vec<f64>, Matrix) {
        let (ni, no) = (tape.inputs(), tape.outputs().len());
        with_scratch::<1, _>(tape.slots(), |vals, adj| {
            for (v, &x) in vals.iter_mut().zip(inputs) {
                *v = [x];
            }
            tape.forward(vals);
            let out: Vec<f64> = tape
                .outputs()
                .iter()
                .map(|&o| vals[o as usize][0])
                .collect();
            let mut jac = Matrix::zeros(no, ni);
            for (row, &o) in tape.outputs().iter().enumerate() {
                adj[..tape.slots()].fill([0.0]);
                adj[o as usize] = [1.0];
                tape.backward(vals, adj);
                for j in 0..ni {
                    jac[(row, j)] = adj[j][0];
                }
            }
            (out, jac)
        })
    }

    /// (A, B, C) of the plant linearised at the operating point: ∂x⁺/∂x, ∂x⁺/∂u, ∂y/∂x.
    pub(crate) fn linearisation(&self) -> (Matrix, Matrix, Matrix) {
        let (n, m) = (self.model.state_dim(), self.model.input_dim());
        let point: Vec<f64> = self.x_op.iter().chain(&self.u_op).copied().collect();
        let (_, j) = Self::tape_jacobian(&self.build_plant(), &point);
        let a = j.block(0, 0, n, n);
        let b = j.block(0, n, n, m);
        let (_, c) = Self::tape_jacobian(&self.output, &self.x_op);
        (a, b, c)
    }

    /// The input that makes x_op an equilibrium (x⁺ = x_op), by Gauss–Newton; refused when
    /// none does.
    fn solve_operating_input(&self) -> Result<Vec<f64>, PlantError> {
        let (n, m) = (self.model.state_dim(), self.model.input_dim());
        let tape = self.build_plant();
        let mut u = vec![0.0; m];
        let scale = 1.0 + self.x_op.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        let mut worst = f64::INFINITY;
        for _ in 0..50 {
            let point: Vec<f64> = self.x_op.iter().chain(&u).copied().collect();
            let (xn, j) = Self::tape_jacobian(&tape, &point);
            let res: Vec<f64> = xn.iter().zip(&self.x_op).map(|(a, b)| a - b).collect();
            worst = res.iter().fold(0.0f64, |s, v| s.max(v.abs()));
            if !worst.is_finite() {
                break;
            }
            if worst <= 1e-13 * scale {
                return Ok(u);
            }
            let b = j.block(0, n, n, m);
            let btb = b.transpose().matmul(&b);
            let btr: Vec<f64> = (0..m)
                .map(|k| (0..n).map(|i| b[(i, k)] * res[i]).sum())
                .collect();
            let inv = inverse(&btb);
            let step: Vec<f64> = (0..m)
                .map(|k| (0..m).map(|l| inv[(k, l)] * btr[l]).sum())
                .collect();
            if step.iter().any(|s| !s.is_finite()) {
                break;
            }
            for (uk, s) in u.iter_mut().zip(&step) {
                *uk -= s;
            }
        }
        if worst <= 1e-9 * scale {
            return Ok(u);
        }
        Err(err(
            PlantErrorKind::Design,
            format!(
                "the operating point x_op = {:?} is not an equilibrium for any input: the best input found leaves |x⁺ − x_op| = {worst:.3e}",
                self.x_op
            ),
        ))
    }

    /// The closed loop's equilibrium (x*, v*) for the reference r and δ = 0, by Newton's
    /// method from (x_op, 0), with the step's Jacobians there with respect to (x, v) and r.
    fn equilibrium(&self, r: &[f64]) -> Result<(Vec<f64>, Matrix, Matrix), PlantError> {
        let (n, p) = (self.model.state_dim(), self.model.output_dim());
        let nv = self.controller_dim();
        let nz = n + nv;
        let mut z: Vec<f64> = self
            .x_op
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, nv))
            .collect();
        let scale = 1.0 + z.iter().chain(r).fold(0.0f64, |s, v| s.max(v.abs()));
        let mut worst = f64::INFINITY;
        for _ in 0..60 {
            let point: Vec<f64> = z
                .iter()
                .copied()
                .chain(std::iter::repeat_n(0.0, p))
                .chain(r.iter().copied())
                .collect();
            let (f, j) = Self::tape_jacobian(&self.step, &point);
            let res: Vec<f64> = f.iter().zip(&z).map(|(a, b)| a - b).collect();
            worst = res.iter().fold(0.0f64, |s, v| s.max(v.abs()));
            let jz = j.block(0, 0, nz, nz);
            if !worst.is_finite() || jz.as_slice().iter().any(|v| !v.is_finite()) {
                return Err(err(
                    PlantErrorKind::NonFinite,
                    "the closed loop's step is not finite near the operating point (a division by zero or an overflow in the equations?)",
                ));
            }
            if worst <= 1e-12 * scale {
                let jr = j.block(0, nz + p, nz, p);
                return Ok((z, jz, jr));
            }
            let a = Matrix::from_fn(nz, nz, |i, k| jz[(i, k)] - if i == k { 1.0 } else { 0.0 });
            let inv = inverse(&a);
            let step: Vec<f64> = (0..nz)
                .map(|i| (0..nz).map(|k| inv[(i, k)] * res[k]).sum())
                .collect();
            if step.iter().any(|s| !s.is_finite()) {
                break;
            }
            for (zi, s) in z.iter_mut().zip(&step) {
                *zi -= s;
            }
        }
        Err(err(
            PlantErrorKind::Untrackable,
            format!(
                "the closed loop has no equilibrium near the operating point for the reference r = {r:?} (Newton's method stopped at |z⁺ − z| = {worst:.3e}): the base controller does not hold the outputs there"
            ),
        ))
    }

    /// Refuses a base loop that does not track at the operating point (see the module doc).
    pub(crate) fn check_base_loop(&self) -> Result<(), PlantError> {
        let n = self.model.state_dim();
        let p = self.model.output_dim();
        let r = self.eval_output(&self.x_op);
        let (z, jz, jr) = self.equilibrium(&r)?;
        let (radius, worst) = spectral_radius(&jz)?;
        if radius.is_nan() || radius >= 1.0 {
            return Err(err(
                PlantErrorKind::Unstable,
                format!(
                    "the base loop is not Schur stable at the operating point: the Jacobian of its step with respect to (x, v) has spectral radius {radius:.6} ≥ 1 (eigenvalue {:.6} {:+.6}i)",
                    worst.re, worst.im
                ),
            ));
        }
        // DC gain from r to y: Δz = (I − J_z)⁻¹ J_r Δr, Δy = C Δx.
        let nz = jz.rows();
        let a = Matrix::from_fn(nz, nz, |i, k| if i == k { 1.0 } else { 0.0 } - jz[(i, k)]);
        let dz = inverse(&a).matmul(&jr);
        let (y, c) = Self::tape_jacobian(&self.output, &z[..n]);
        let gain = c.matmul(&dz.block(0, 0, n, p));
        for i in 0..p {
            if (y[i] - r[i]).abs() > 1e-8 * (1.0 + r[i].abs()) {
                return Err(err(
                    PlantErrorKind::Untrackable,
                    format!(
                        "the base loop does not track output {i} at the operating point: its equilibrium has y = {:.6}, the reference is {:.6}",
                        y[i], r[i]
                    ),
                ));
            }
            for k in 0..p {
                let want = if i == k { 1.0 } else { 0.0 };
                if (gain[(i, k)] - want).abs() > 1e-6 {
                    return Err(err(
                        PlantErrorKind::Untrackable,
                        format!(
                            "the base loop does not track: at the operating point a constant change of reference {k} moves output {i} by {:.6} times as much at steady state (expected {want}: zero steady-state error needs integral action on every output, and inputs that can hold them)",
                            gain[(i, k)]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The step in words: the equations as written, the integrator and the base controller.
    pub(crate) fn describe(&self) -> String {
        let time = match self.model.time {
            model::Time::Discrete => "discrete time".to_string(),
            model::Time::Continuous {
                integrator,
                substeps,
            } => format!(
                "continuous time, {} with {substeps} sub-step{} per h = {}",
                integrator.name(),
                if substeps == 1 { "" } else { "s" },
                self.h
            ),
        };
        let law = match self.law {
            BaseLaw::Gains { .. } => "v+ = v + (r + delta - y); u = u_op - K (x - x_op) - K_i v+",
            BaseLaw::Equations => "the base controller's equations",
        };
        let params: Vec<String> = self
            .params
            .iter()
            .map(|(n, v)| format!("{n} = {v}"))
            .collect();
        format!(
            "{}; {time}; {law}; parameters {}",
            self.model.source.join("; "),
            params.join(", ")
        )
    }

    /// The state layout in words.
    pub(crate) fn describe_layout(&self) -> String {
        let c = match &self.model.controller {
            Some(c) if matches!(self.law, BaseLaw::Equations) => c.states.join(" "),
            _ => "one integrator per output".to_string(),
        };
        format!(
            "x = [{}]; u = [{}]; v = [{c}]; r and delta = one entry per output",
            self.model.states.join(" "),
            self.model.inputs.join(" ")
        )
    }

    /// y = h(x) at one point.
    pub(crate) fn eval_output(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.model.output_dim()];
        self.output(x, &mut y);
        y
    }

    /// The input the base controller applies at x with v = 0, δ = 0 and r = y(x) (for the
    /// finite check at x₀): u_op − K (x − x_op) for gains.
    pub(crate) fn input_at(&self, x: &[f64]) -> Vec<f64> {
        match &self.law {
            BaseLaw::Gains { k, x_op, u_op, .. } => (0..k.rows())
                .map(|j| {
                    u_op[j]
                        - (0..x.len())
                            .map(|l| k[(j, l)] * (x[l] - x_op[l]))
                            .sum::<f64>()
                })
                .collect(),
            BaseLaw::Equations => self.u_op.clone(),
        }
    }

    /// Refuses a non-finite value at the initial state x₀ (see [`Model::check_finite_at`]).
    pub(crate) fn check_finite_at(&self, x0: &[f64]) -> Result<(), Vec<ModelError>> {
        let u = self.input_at(x0);
        self.model.check_finite_at(&self.params, self.h, x0, &u)
    }
}

impl Plant for EquationsPlant {
    fn state_dim(&self) -> usize {
        self.model.state_dim()
    }

    fn controller_dim(&self) -> usize {
        match self.law {
            BaseLaw::Gains { .. } => self.model.output_dim(),
            BaseLaw::Equations => self.model.controller_states(),
        }
    }

    fn reference_dim(&self) -> usize {
        self.model.output_dim()
    }

    fn tracked(&self) -> &[usize] {
        &self.tracked
    }

    fn velocities(&self) -> &[usize] {
        &self.velocities
    }

    #[inline]
    fn output(&self, x: &[f64], y: &mut [f64]) {
        self.output_lanes::<1>(lanes(x), lanes_mut(y));
    }

    #[inline]
    fn output_vjp(&self, x: &[f64], gy: &[f64], gx: &mut [f64]) {
        self.output_vjp_lanes::<1>(lanes(x), lanes(gy), lanes_mut(gx));
    }

    /// The model's `inputs`, as the base law gives them.
    fn input_dim(&self) -> usize {
        self.model.input_dim()
    }

    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        let tape = &self.input;
        with_scratch::<1, _>(tape.slots(), |vals, _| {
            load_inputs(vals, [lanes(x), lanes(v), lanes(delta), lanes(r)]);
            tape.forward(vals);
            for (d, &o) in u.iter_mut().zip(tape.outputs()) {
                *d = vals[o as usize][0];
            }
        });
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
        self.step_lanes::<1>(
            lanes(x),
            lanes(v),
            lanes(delta),
            lanes(r),
            lanes_mut(x_next),
            lanes_mut(v_next),
            &mut [],
        );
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
        self.step_vjp_lanes::<1>(
            lanes(x),
            lanes(v),
            lanes(delta),
            lanes(r),
            &[],
            lanes(gx_next),
            lanes(gv_next),
            lanes_mut(gx),
            lanes_mut(gv),
            lanes_mut(gdelta),
        );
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
        _record: &mut [Lane<L>],
    ) {
        tape_step_lanes(&self.step, [x, v, delta, r], x_next, v_next);
    }

    #[inline]
    fn step_vjp_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        _record: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) {
        match &self.vjp {
            Some(tape) => {
                with_scratch::<L, _>(tape.slots(), |vals, _| {
                    load_inputs(
                        vals,
                        [x, v, delta, r, gx_next, gv_next, &*gx, &*gv, &*gdelta],
                    );
                    tape.forward(vals);
                    let outs = tape.outputs();
                    let (ox, rest) = outs.split_at(gx.len());
                    let (ov, od) = rest.split_at(gv.len());
                    for (dst, o) in [(gx, ox), (gv, ov), (gdelta, od)] {
                        for (d, &o) in dst.iter_mut().zip(o) {
                            *d = vals[o as usize];
                        }
                    }
                });
            }
            None => tape_step_vjp_lanes(
                &self.step,
                [x, v, delta, r],
                [gx_next, gv_next],
                gx,
                gv,
                gdelta,
            ),
        }
    }

    #[inline]
    fn output_lanes<const L: usize>(&self, x: &[Lane<L>], y: &mut [Lane<L>]) {
        if self.tracked.is_empty() {
            tape_output_lanes(&self.output, x, y);
        } else {
            output_tracked(&self.tracked, x, y);
        }
    }

    #[inline]
    fn output_vjp_lanes<const L: usize>(&self, x: &[Lane<L>], gy: &[Lane<L>], gx: &mut [Lane<L>]) {
        if self.tracked.is_empty() {
            tape_output_vjp_lanes(&self.output, x, gy, gx);
        } else {
            output_vjp_tracked(&self.tracked, gy, gx);
        }
    }
}

/// A step tape (x, v, δ, r) ↦ (x⁺, v⁺) on L lanes.
#[inline]
pub(crate) fn tape_step_lanes<const L: usize>(
    tape: &Tape,
    inputs: [&[Lane<L>]; 4],
    x_next: &mut [Lane<L>],
    v_next: &mut [Lane<L>],
) {
    with_scratch::<L, _>(tape.slots(), |vals, _| {
        load_inputs(vals, inputs);
        tape.forward(vals);
        let (ox, ov) = tape.outputs().split_at(x_next.len());
        for (d, &o) in x_next.iter_mut().zip(ox) {
            *d = vals[o as usize];
        }
        for (d, &o) in v_next.iter_mut().zip(ov) {
            *d = vals[o as usize];
        }
    });
}

/// The VJP of a step tape on L lanes: adds the cotangents of x, v and δ.
#[inline]
pub(crate) fn tape_step_vjp_lanes<const L: usize>(
    tape: &Tape,
    inputs: [&[Lane<L>]; 4],
    cotangents: [&[Lane<L>]; 2],
    gx: &mut [Lane<L>],
    gv: &mut [Lane<L>],
    gdelta: &mut [Lane<L>],
) {
    with_scratch::<L, _>(tape.slots(), |vals, adj| {
        load_inputs(vals, inputs);
        tape.forward(vals);
        let adj = &mut adj[..tape.slots()];
        adj.fill([0.0; L]);
        for (g, &o) in cotangents[0]
            .iter()
            .chain(cotangents[1])
            .zip(tape.outputs())
        {
            for q in 0..L {
                adj[o as usize][q] += g[q];
            }
        }
        tape.backward(vals, adj);
        let (nx, nv) = (gx.len(), gv.len());
        for (dst, src) in [(gx, 0), (gv, nx), (gdelta, nx + nv)] {
            for (d, s) in dst.iter_mut().zip(&adj[src..]) {
                for q in 0..L {
                    d[q] += s[q];
                }
            }
        }
    });
}

/// An output tape x ↦ y on L lanes.
#[inline]
pub(crate) fn tape_output_lanes<const L: usize>(tape: &Tape, x: &[Lane<L>], y: &mut [Lane<L>]) {
    with_scratch::<L, _>(tape.slots(), |vals, _| {
        load_inputs(vals, [x]);
        tape.forward(vals);
        for (d, &o) in y.iter_mut().zip(tape.outputs()) {
            *d = vals[o as usize];
        }
    });
}

/// The VJP of an output tape on L lanes: adds the cotangent of x.
#[inline]
pub(crate) fn tape_output_vjp_lanes<const L: usize>(
    tape: &Tape,
    x: &[Lane<L>],
    gy: &[Lane<L>],
    gx: &mut [Lane<L>],
) {
    with_scratch::<L, _>(tape.slots(), |vals, adj| {
        load_inputs(vals, [x]);
        tape.forward(vals);
        let adj = &mut adj[..tape.slots()];
        adj.fill([0.0; L]);
        for (g, &o) in gy.iter().zip(tape.outputs()) {
            for q in 0..L {
                adj[o as usize][q] += g[q];
            }
        }
        tape.backward(vals, adj);
        for (d, s) in gx.iter_mut().zip(adj.iter()) {
            for q in 0..L {
                d[q] += s[q];
            }
        }
    });
}

/// Copies the input vectors, in order, into the first slots.
#[inline(always)]
fn load_inputs<const L: usize, const N: usize>(vals: &mut [[f64; L]], inputs: [&[Lane<L>]; N]) {
    let mut k = 0;
    for s in inputs {
        vals[k..k + s.len()].copy_from_slice(s);
        k += s.len();
    }
}
