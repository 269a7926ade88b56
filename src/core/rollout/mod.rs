//! Closed-loop simulation under IMC, and its exact gradient by backpropagation through time.
//!
//! One closed-loop step t (the order of the paper's code and of the golden files), with
//! x₋₁ = 0, v₋₁ = 0, δ₋₁ = 0 and the initial state entering as the first disturbance
//! w₀ = x₀:
//!   1. (xₜ, vₜ) = f(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ) + (wₜ, 0)            — the true plant;
//!   2. ŵₜ = xₜ − f̂ₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁, rₜ)                      — the controller's nominal
//!      model, fed the same reference the plant step used (eq. (10a) of the paper);
//!   3. δₜ = M(ŵₜ:₀, rₜ)                                         — see [`crate::core::controller`]
//!      (an M2 that sees the agents' relative positions reads them from yₜ = h(xₜ));
//!   4. ℓₜ = loss(h(xₜ), xₜ, δₜ, rₜ), on the tracked outputs yₜ = h(xₜ)
//!      ([`Plant::output`]), the state and the offset.
//!
//! With no model mismatch ŵ = (f + w) − f = w (to rounding; exactly 0 where w = 0), and the
//! loop is "open": δ depends only on (w, r).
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
//! block; the weight-gradient sums of a block mix its lanes in a fixed order. Blocks are the
//! units of the parallel split ([`crate::core::parallel::map_units`]), each with its own tape
//! and gradient buffers (on the calling thread when rayon has only one), and the block
//! gradients are summed in block order, so the result is bit-identical whatever the number
//! of threads.
//!
//! The entry points of a block ([`ClosedLoop::gradient_block`], [`ClosedLoop::simulate_block`],
//! [`ClosedLoop::simulate`]) are compiled once per build of the kernels
//! ([`crate::core::lanes::Kernels`]), with the forward steps, the backward sweep and the
//! controller's step inlined into each, and run the build that `Kernels::active` names (a
//! batch's worker threads the caller's): the same bits in every build.
//!
//! Without model mismatch ŵₜ = (f + wₜ) − f is exactly 0 wherever wₜ = 0, i.e. after x₀
//! unless a scenario has disturbances: M2's input (ŵₜ, rₜ) then repeats while the reference
//! holds, and the controller tape shares one M2 evaluation among the steps of such a run
//! (forward: the same bits; backward: the run's output cotangents pulled back once — see
//! [`crate::core::controller::ControllerTape`]). A simulation shares whatever the model (only
//! the bits of each step's input decide); a gradient only when the model is the plant
//! itself (the same object), since otherwise the backward sweep needs ŵ's cotangent from M2
//! at every step.

pub mod tape;

pub use tape::{Tape, with_thread_tape};

use crate::core::controller::{CompiledController, Controller, ControllerGrads};
use crate::core::lanes::{Lane, kernels, lanes, lanes_mut, map2, map2_assign, per_element};
use crate::core::loss::{LossConfig, LossGradLanes, LossTerms};
use crate::core::parallel::map_units;
use crate::core::plant::Plant;

/// One closed-loop experiment: initial state, reference and disturbances.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // Two robots from rest at (−2, −2) and (2, −2) to (2, 2) and (−2, 2): states are
/// // [x₁, y₁, ẋ₁, ẏ₁, x₂, …], references [x₁, y₁, x₂, y₂].
/// let x0 = vec![-2.0, -2.0, 0.0, 0.0, 2.0, -2.0, 0.0, 0.0];
/// let sc = Scenario::constant(x0, vec![2.0, 2.0, -2.0, 2.0]);
/// assert_eq!(sc.reference_at(100), &[2.0, 2.0, -2.0, 2.0]);
/// # Ok(())
/// # }
/// ```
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
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let train_set = scenario_set(&exp.data, exp.seed, SetKind::Train)?;
/// let controller = Controller::random(&exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1));
/// let compiled = controller.compile();
/// let cl = ClosedLoop { plant: &exp.plant, model: &exp.plant, controller: &compiled, loss: &exp.loss };
/// // The mean loss of the set and its exact gradient (forward steps, then the backward sweep).
/// let g = cl.batch_gradient(&controller, &train_set[..4], exp.data.horizon);
/// assert_eq!(g.grad.len(), controller.num_params());
/// let loss = cl.batch_loss(&train_set[..4], exp.data.horizon).terms.total();
/// assert!((g.summary.terms.total() - loss).abs() <= 1e-12 * loss);
/// # Ok(())
/// # }
/// ```
pub struct ClosedLoop<'a, P: Plant, M: Plant> {
    pub plant: &'a P,
    pub model: &'a M,
    pub controller: &'a CompiledController,
    pub loss: &'a LossConfig,
}

/// `width` values at `prev` read-only and `width` at `cur` writable (non-overlapping).
#[inline]
fn prev_and_cur<T>(buf: &mut [T], width: usize, prev: usize, cur: usize) -> (&[T], &mut [T]) {
    debug_assert!(prev + width <= cur || cur + width <= prev);
    if prev < cur {
        let (before, from_cur) = buf.split_at_mut(cur);
        (&before[prev..prev + width], &mut from_cur[..width])
    } else {
        let (before, from_prev) = buf.split_at_mut(prev);
        (&from_prev[..width], &mut before[cur..cur + width])
    }
}

/// `acc[i] += src[off + i]` lane by lane for the `width` lane vectors of one step.
#[inline]
fn add_lanes<const L: usize>(acc: &mut [f64], src: &[f64], off: usize, width: usize) {
    let src = &lanes::<L>(src)[off..off + width];
    map2_assign(lanes_mut::<L>(acc), src, |a, s| a + s);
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

    /// Readies `tape` for a block of the rollouts `scs`: room for the model's records, the
    /// loss's obstacle pairs ([`Tape::fit_loss`]), and the block's references and
    /// disturbances laid out as lane vectors ([`Tape::pack_block`]).
    #[inline(always)]
    fn ready_tape<const L: usize>(&self, tape: &mut Tape, scs: &[&Scenario; L], horizon: usize) {
        tape.fit_model(self.model.record_len());
        tape.fit_loss(self.loss);
        tape.pack_block::<L>(scs, horizon);
    }

    /// Closed-loop step t (steps 1–4 of the module doc) of a block of L rollouts in lockstep
    /// on `tape`, whose references and disturbances [`Tape::pack_block`] laid out: reads
    /// slot t − 1 (zeros at t = 0) and writes slot t:
    /// rₜ, xₜ, vₜ, δₜ, the plant's (and the model's) record, the controller's records and ŵₜ.
    /// Plant, controller and loss run on all lanes at once. With `grad_scale`, also records
    /// scale × the loss gradient at t with respect to (xₜ, δₜ). Returns each rollout's loss
    /// terms of step t and collision count.
    ///
    /// Inlined into every build of the entry points ([`Self::gradient_block`],
    /// [`Self::simulate_block`], [`Self::simulate`]), so that it is compiled with each build's
    /// instructions ([`crate::core::lanes::kernels`]).
    #[inline(always)]
    pub(crate) fn forward_step<const L: usize>(
        &self,
        t: usize,
        tape: &mut Tape,
        grad_scale: Option<f64>,
    ) -> [(LossTerms, usize); L] {
        debug_assert_eq!(tape.lanes, L);
        let plant = self.plant;
        let (nx, nv, nr, rl, ml) = (tape.nx, tape.nv, tape.nr, tape.rec_len, tape.model_rec_len);
        // Lane-vector offsets of slots t and t − 1 (the latter unused at t = 0).
        let (c, p) = (tape.slot(t), tape.slot(t.max(1) - 1));
        // rₜ, as laid out before the block ran (Tape::pack_block).
        lanes_mut::<L>(&mut tape.r)[c * nr..(c + 1) * nr]
            .copy_from_slice(&lanes::<L>(&tape.references)[tape.reference_at[t] * nr..][..nr]);
        let rt = &lanes::<L>(&tape.r)[c * nr..(c + 1) * nr];
        {
            let x_all = lanes_mut::<L>(&mut tape.x);
            let (xp, xt): (&[Lane<L>], &mut [Lane<L>]) = if t == 0 {
                (lanes(&tape.zeros_x), &mut x_all[c * nx..(c + 1) * nx])
            } else {
                prev_and_cur(x_all, nx, p * nx, c * nx)
            };
            let v_all = lanes_mut::<L>(&mut tape.v);
            let (vp, vt): (&[Lane<L>], &mut [Lane<L>]) = if t == 0 {
                (lanes(&tape.zeros_v), &mut v_all[c * nv..(c + 1) * nv])
            } else {
                prev_and_cur(v_all, nv, p * nv, c * nv)
            };
            let dp: &[Lane<L>] = if t == 0 {
                lanes(&tape.zeros_r)
            } else {
                &lanes(&tape.delta)[p * nr..(p + 1) * nr]
            };
            // 1. The true plant (keeping what its VJP would recompute).
            let rec = &mut lanes_mut::<L>(&mut tape.plant_rec)[c * rl..(c + 1) * rl];
            plant.step_lanes(xp, vp, dp, rt, xt, vt, rec);
            // 2. The nominal model's prediction, fed the same reference.
            let model_x = lanes_mut::<L>(&mut tape.model_x);
            if self.model_is_plant() {
                // f̂(prev) = f(prev): keep it before the disturbance is added.
                model_x.copy_from_slice(xt);
            } else {
                let mrec = &mut lanes_mut::<L>(&mut tape.model_rec)[c * ml..(c + 1) * ml];
                let model_v = lanes_mut::<L>(&mut tape.model_v);
                self.model
                    .step_lanes(xp, vp, dp, rt, model_x, model_v, mrec);
            }
            // wₜ, as laid out before the block ran (Tape::pack_block).
            if let Some(k) = tape.disturbance_at[t] {
                let w = &lanes::<L>(&tape.disturbances)[k * nx..(k + 1) * nx];
                map2_assign(xt, w, |x, w| x + w);
            }
            let w_hat = lanes_mut::<L>(&mut tape.w_hat);
            map2(w_hat, xt, model_x, |x, m| x - m);
        }
        // 3. δₜ = M(ŵₜ:₀, rₜ), the REN state carried over from step t − 1; an M2 that sees
        //    the relative positions gets them from the outputs yₜ = h(xₜ).
        if !tape.m2_extra.is_empty() {
            let xt = &lanes::<L>(&tape.x)[c * nx..(c + 1) * nx];
            let pos = lanes_mut::<L>(&mut tape.pos);
            plant.output_lanes(xt, pos);
            relative_positions(pos, lanes_mut::<L>(&mut tape.m2_extra));
        }
        let dt = &mut lanes_mut::<L>(&mut tape.delta)[c * nr..(c + 1) * nr];
        tape.controller.step_lanes::<L>(
            self.controller,
            t,
            lanes(&tape.w_hat),
            rt,
            lanes(&tape.m2_extra),
            dt,
        );
        // 4. The loss at t (and its gradient with respect to (xₜ, δₜ)): on the outputs
        //    yₜ = h(xₜ), the velocities and δₜ, plus the limits on xₜ.
        let xt = &lanes::<L>(&tape.x)[c * nx..(c + 1) * nx];
        let dt = &lanes::<L>(&tape.delta)[c * nr..(c + 1) * nr];
        let pos = lanes_mut::<L>(&mut tape.pos);
        plant.output_lanes(xt, pos);
        let vel = lanes_mut::<L>(&mut tape.vel);
        for (v, &i) in vel.iter_mut().zip(plant.velocities()) {
            *v = xt[i];
        }
        let (pos, vel) = (lanes::<L>(&tape.pos), lanes::<L>(&tape.vel));
        let terms = match grad_scale {
            None => {
                let pairs = &tape.obstacle_pairs;
                let mut terms = self
                    .loss
                    .step_lanes_paired::<L>(pairs, pos, vel, dt, rt, None);
                if !self.loss.limits.is_empty() {
                    let lim = self.loss.limits_step_lanes::<L>(xt, None);
                    for q in 0..L {
                        terms[q].limit = lim[q];
                    }
                }
                terms
            }
            Some(scale) => {
                tape.gpos.fill(0.0);
                tape.gvel.fill(0.0);
                let gdt = &mut lanes_mut::<L>(&mut tape.gloss_delta)[c * nr..(c + 1) * nr];
                gdt.fill([0.0; L]);
                let mut terms = self.loss.step_lanes_paired::<L>(
                    &tape.obstacle_pairs,
                    pos,
                    vel,
                    dt,
                    rt,
                    Some(LossGradLanes {
                        pos: lanes_mut(&mut tape.gpos),
                        vel: lanes_mut(&mut tape.gvel),
                        delta: gdt,
                        scale,
                    }),
                );
                let gxt = &mut lanes_mut::<L>(&mut tape.gloss_x)[c * nx..(c + 1) * nx];
                gxt.fill([0.0; L]);
                plant.output_vjp_lanes(xt, lanes(&tape.gpos), gxt);
                for (g, &i) in lanes::<L>(&tape.gvel).iter().zip(plant.velocities()) {
                    per_element::<L>();
                    let (gv, cur) = (*g, gxt[i]);
                    gxt[i] = std::array::from_fn(|q| cur[q] + gv[q]);
                }
                if !self.loss.limits.is_empty() {
                    let lim = self.loss.limits_step_lanes::<L>(xt, Some((gxt, scale)));
                    for q in 0..L {
                        terms[q].limit = lim[q];
                    }
                }
                terms
            }
        };
        let collisions = self.loss.collisions_lanes::<L>(pos);
        std::array::from_fn(|q| (terms[q], collisions[q]))
    }

    kernels::multiversion! {
        /// Simulates one rollout without a gradient. Returns the loss (mean over the horizon)
        /// and collision count; fills `record` if given. Runs the build of the kernels that
        /// [`crate::core::lanes::Kernels::active`] names (the same bits in every build).
        pub fn simulate as [simulate_generic, simulate_avx2, simulate_avx512] => simulate_body
            (&self, sc: &Scenario, horizon: usize, record: Option<&mut Trajectory>)
            -> RolloutSummary;
    }

    #[inline(always)]
    fn simulate_body(
        &self,
        sc: &Scenario,
        horizon: usize,
        mut record: Option<&mut Trajectory>,
    ) -> RolloutSummary {
        let mut tape = Tape::new(self.plant, self.controller, 2, false, 1);
        self.ready_tape::<1>(&mut tape, &[sc], horizon);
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
            let [(terms, c)] = self.forward_step::<1>(t, &mut tape, None);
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

    kernels::multiversion! {
        /// Simulates a block of L rollouts in lockstep, without a gradient or a record: each
        /// rollout's summary, the same bits as [`Self::simulate`] of it alone. Runs the build
        /// of the kernels that [`crate::core::lanes::Kernels::active`] names.
        pub(crate) fn simulate_block
            as [simulate_block_generic, simulate_block_avx2, simulate_block_avx512]
            => simulate_block_body<const L: usize>
            (&self, scs: &[&Scenario; L], horizon: usize) -> [RolloutSummary; L];
    }

    #[inline(always)]
    fn simulate_block_body<const L: usize>(
        &self,
        scs: &[&Scenario; L],
        horizon: usize,
    ) -> [RolloutSummary; L] {
        let mut tape = Tape::new(self.plant, self.controller, 2, false, L);
        self.ready_tape::<L>(&mut tape, scs, horizon);
        let mut totals = [LossTerms::default(); L];
        let mut collisions = [0; L];
        for t in 0..horizon {
            let step = self.forward_step::<L>(t, &mut tape, None);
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

    kernels::multiversion! {
        /// Losses of a block of L rollouts in lockstep and the gradient of their sum: the
        /// explicit-form gradients are *added* into `grads`. `tape` is resized if it does not
        /// fit. Runs the build of the kernels that [`crate::core::lanes::Kernels::active`] names (the same bits in
        /// every build).
        pub(crate) fn gradient_block
            as [gradient_block_generic, gradient_block_avx2, gradient_block_avx512]
            => gradient_block_body<const L: usize>
            (
                &self,
                scs: &[&Scenario; L],
                horizon: usize,
                tape: &mut Tape,
                grads: &mut ControllerGrads,
            ) -> [RolloutSummary; L];
    }

    #[inline(always)]
    fn gradient_block_body<const L: usize>(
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
        self.ready_tape::<L>(tape, scs, horizon);
        // With the model the plant, the backward sweep needs no cotangent of ŵ (ŵ = w is
        // data), so M2's evaluations can be shared between steps with the same input.
        tape.controller.share_m2(self.model_is_plant());
        let scale = 1.0 / horizon as f64;
        let mut totals = [LossTerms::default(); L];
        let mut collisions = [0; L];
        for t in 0..horizon {
            let step = self.forward_step::<L>(t, tape, Some(scale));
            for (q, (terms, c)) in step.iter().enumerate() {
                totals[q].add(terms);
                collisions[q] += c;
            }
        }
        self.backward::<L>(horizon, tape);
        tape.controller.accumulate(self.controller, grads, horizon);
        std::array::from_fn(|q| RolloutSummary {
            terms: totals[q].scaled(scale),
            collisions: collisions[q],
        })
    }

    /// The backward sweep over a recorded horizon: carries the cotangents of (x, v, δ) and of
    /// the REN state from the last step to the first, through the loss, the controller, the
    /// model and the plant, recording the controller's cotangents on the tape; on all lanes
    /// at once. Inlined, as [`Self::forward_step`] is.
    #[inline(always)]
    fn backward<const L: usize>(&self, horizon: usize, tape: &mut Tape) {
        let plant = self.plant;
        let (nx, nv, nr, rl, ml) = (tape.nx, tape.nv, tape.nr, tape.rec_len, tape.model_rec_len);
        let same_model = self.model_is_plant();
        tape.work.reset(L);
        tape.gx.fill(0.0);
        tape.gv.fill(0.0);
        tape.gdelta.fill(0.0);
        for t in (0..horizon).rev() {
            let c = tape.slot(t);
            // Loss at t.
            add_lanes::<L>(&mut tape.gx, &tape.gloss_x, c * nx, nx);
            add_lanes::<L>(&mut tape.gdelta, &tape.gloss_delta, c * nr, nr);
            // Controller: δₜ = M(ŵₜ, rₜ); the cotangent of ŵₜ only under model mismatch, that
            // of M2's relative positions whenever it sees them.
            let g_w_hat = if same_model {
                None
            } else {
                tape.g_w_hat.fill(0.0);
                Some(lanes_mut::<L>(&mut tape.g_w_hat))
            };
            let g_extra = if tape.g_m2_extra.is_empty() {
                None
            } else {
                tape.g_m2_extra.fill(0.0);
                Some(lanes_mut::<L>(&mut tape.g_m2_extra))
            };
            tape.controller.step_vjp_lanes::<L>(
                self.controller,
                t,
                lanes(&tape.gdelta),
                g_w_hat,
                g_extra,
                &mut tape.work,
            );
            if t == 0 {
                break;
            }
            if !tape.g_m2_extra.is_empty() {
                // M2's pᵢ − pⱼ are outputs of xₜ: their cotangent joins xₜ's (before the plant
                // step pulls it back to step t − 1).
                let gpos = lanes_mut::<L>(&mut tape.g_pos_extra);
                gpos.fill([0.0; L]);
                relative_positions_vjp(lanes(&tape.g_m2_extra), gpos);
                let xt = &lanes::<L>(&tape.x)[c * nx..(c + 1) * nx];
                plant.output_vjp_lanes(xt, lanes(&tape.g_pos_extra), lanes_mut(&mut tape.gx));
            }
            tape.gx_prev.fill(0.0);
            tape.gv_prev.fill(0.0);
            tape.gdelta_prev.fill(0.0);
            let p = tape.slot(t - 1);
            let xp = &lanes::<L>(&tape.x)[p * nx..(p + 1) * nx];
            let vp = &lanes::<L>(&tape.v)[p * nv..(p + 1) * nv];
            let dp = &lanes::<L>(&tape.delta)[p * nr..(p + 1) * nr];
            let rt = &lanes::<L>(&tape.r)[c * nr..(c + 1) * nr];
            let rec = &lanes::<L>(&tape.plant_rec)[c * rl..(c + 1) * rl];
            let gx = lanes_mut::<L>(&mut tape.gx);
            // With model == plant, ŵₜ = xₜ − f(prev) and xₜ = f(prev) + wₜ: the two paths
            // through f cancel, so f's VJP takes only the other uses of xₜ (exact, by
            // linearity). Otherwise xₜ is also used through ŵₜ = xₜ − f̂ₓ(prev), and the model
            // term is pulled back after the plant step.
            if !same_model {
                let neg = lanes_mut::<L>(&mut tape.neg_g_w_hat);
                for ((g, n), gw) in gx.iter_mut().zip(neg).zip(lanes::<L>(&tape.g_w_hat)) {
                    per_element::<L>();
                    let (gv, gwv) = (*g, *gw);
                    *g = std::array::from_fn(|q| gv[q] + gwv[q]);
                    *n = std::array::from_fn(|q| -gwv[q]);
                }
            }
            let (gxp, gvp, gdp) = (
                lanes_mut::<L>(&mut tape.gx_prev),
                lanes_mut::<L>(&mut tape.gv_prev),
                lanes_mut::<L>(&mut tape.gdelta_prev),
            );
            plant.step_vjp_lanes(xp, vp, dp, rt, rec, gx, lanes(&tape.gv), gxp, gvp, gdp);
            if !same_model {
                let mrec = &lanes::<L>(&tape.model_rec)[c * ml..(c + 1) * ml];
                self.model.step_vjp_lanes(
                    xp,
                    vp,
                    dp,
                    rt,
                    mrec,
                    lanes(&tape.neg_g_w_hat),
                    lanes(&tape.zeros_v),
                    gxp,
                    gvp,
                    gdp,
                );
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
            // One thread: one gradient buffer, reused block after block.
            let mut g = ControllerGrads::zeros(controller);
            for block in &blocks {
                g.fill_zero();
                self.run_block(block, horizon, &mut g, &mut summaries);
                total.add(&g);
            }
        } else {
            let per_block = map_units(blocks.len(), |b| {
                let mut g = ControllerGrads::zeros(controller);
                let mut out = Vec::with_capacity(blocks[b].len());
                self.run_block(blocks[b], horizon, &mut g, &mut out);
                (out, g)
            });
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
        let per: Vec<RolloutSummary> =
            map_units(blocks.len(), |b| self.simulate_run(blocks[b], horizon))
                .into_iter()
                .flatten()
                .collect();
        mean_summary(&per)
    }
}

/// The relative positions pᵢ − pⱼ (i < j, x then y) of the planar agents whose positions are
/// `pos` = [p₀; p₁; …] (2 per agent), lane by lane: what an M2 that sees them receives.
#[inline]
pub fn relative_positions<const L: usize>(pos: &[[f64; L]], out: &mut [[f64; L]]) {
    let agents = pos.len() / 2;
    let mut k = 0;
    for i in 0..agents {
        for j in i + 1..agents {
            per_element::<L>();
            for c in 0..2 {
                let (pi, pj) = (pos[2 * i + c], pos[2 * j + c]);
                out[k] = std::array::from_fn(|q| pi[q] - pj[q]);
                k += 1;
            }
        }
    }
    debug_assert_eq!(k, out.len());
}

/// The VJP of [`relative_positions`]: *adds* the cotangent of the positions into `g_pos`.
#[inline]
fn relative_positions_vjp<const L: usize>(g_rel: &[[f64; L]], g_pos: &mut [[f64; L]]) {
    let agents = g_pos.len() / 2;
    let mut k = 0;
    for i in 0..agents {
        for j in i + 1..agents {
            per_element::<L>();
            for c in 0..2 {
                let (g, gi, gj) = (g_rel[k], g_pos[2 * i + c], g_pos[2 * j + c]);
                g_pos[2 * i + c] = std::array::from_fn(|q| gi[q] + g[q]);
                g_pos[2 * j + c] = std::array::from_fn(|q| gj[q] - g[q]);
                k += 1;
            }
        }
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
