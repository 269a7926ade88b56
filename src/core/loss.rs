//! The training cost of the paper's code and the collision metric, per time step.
//!
//! For agents with positions pᵢ (the tracked components of x, in pairs), velocities qᵢ, the
//! offset δ and the tracking error e = r − p, one step costs
//!   ℓ = Q|e|² + Q_speed|q|² + α_u|δ|²
//!     + α_col · Σ_{i<j} 1[d²ᵢⱼ < (d_min + 0.2)²] / (d²ᵢⱼ + 10⁻³)
//!     + α_obst · Σ_obstacles Σ_agents N(pᵢ; c, diag(σ²)),
//! with the indicator treated as a constant (no gradient), as in the reference code, and
//! N(p; c, diag(σ²)) = exp(−½ Σₖ (pₖ − cₖ)²/σ²ₖ) / (2π √(σ²ₓ σ²ᵧ)). A rollout's loss is the
//! mean of ℓ over its horizon; a batch's is the mean over rollouts. Every term has its own
//! weight and can be switched off (weight `None`).
//!
//! For any plant, p are the tracked outputs y = h(x) ([`crate::core::plant::Plant::output`])
//! and q the components of x the plant lists as velocities; the collision and obstacle terms
//! need planar agents (`planar_agents`: the outputs are (x, y) positions, as for the robots).
//! Soft box constraints on chosen states add, for each [`StateLimit`] on xᵢ with margin m,
//!   α · (max(0, xᵢ − (max − m))² + max(0, (min + m) − xᵢ)²)
//! to ℓ (the `limit` term), a quadratic penalty that is zero inside the (shrunk) box and
//! differentiable everywhere; [`LossConfig::violation`] is the largest excess over the box
//! itself, for metrics.

use crate::core::lanes::{kernels, lanes, lanes_mut, per_element};
use serde::{Deserialize, Serialize};

/// A Gaussian obstacle bump. `radius` is used only by the metrics (obstacle intrusions).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub center: [f64; 2],
    /// Diagonal covariance (σ²ₓ, σ²ᵧ).
    pub cov: [f64; 2],
    pub radius: f64,
}

impl Obstacle {
    /// 1 / (2π √(σ²ₓ σ²ᵧ)), the normalisation of the density.
    #[inline]
    fn inv_norm(&self) -> f64 {
        1.0 / (std::f64::consts::TAU * (self.cov[0] * self.cov[1]).sqrt())
    }

    /// The Gaussian density N(p; c, diag(σ²)) at (px, py).
    pub fn density(&self, px: f64, py: f64) -> f64 {
        let dx = px - self.center[0];
        let dy = py - self.center[1];
        (-0.5 * (dx * dx / self.cov[0] + dy * dy / self.cov[1])).exp() * self.inv_norm()
    }
}

/// The training loss of a rollout: quadratic tracking, speed and offset terms, soft state
/// limits, and the robots' collision and obstacle terms.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // Tracking weight 10, speed 0.1, offset 10⁻³, and a soft limit on state 0.
/// let mut loss = LossConfig::quadratic(10.0, 0.1, 1e-3);
/// loss.limits.push(StateLimit { state: 0, min: Some(-1.0), max: Some(1.0), weight: 50.0, margin: 0.0 });
/// assert_eq!(loss.limits.len(), 1);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    /// Weight of the tracking error |e|² (Q).
    pub q: Option<f64>,
    /// Weight of the speed |q|² (the reference code uses Q here too).
    pub q_speed: Option<f64>,
    /// Weight of the control effort |δ|².
    pub alpha_u: Option<f64>,
    /// Weight of the robot–robot collision term.
    pub alpha_col: Option<f64>,
    /// Minimum distance between robots: the collision term is active below min_dist + 0.2,
    /// and a collision is counted below min_dist.
    pub min_dist: f64,
    /// Weight of the obstacle term.
    pub alpha_obst: Option<f64>,
    pub obstacles: Vec<Obstacle>,
    /// Whether the outputs are planar agents' positions (the robots): the collision and
    /// obstacle terms and their counts are defined only then.
    pub planar_agents: bool,
    /// Soft box constraints on states (empty: none).
    pub limits: Vec<StateLimit>,
}

/// A soft box constraint min ≤ `x[state]` ≤ max (either bound may be absent), penalised by
/// weight · (excess)² beyond the box shrunk by `margin` on each side (a safety margin in
/// training); violations are counted against the box itself.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // At most 0.5 for state 2, penalised from 0.4 on.
/// let limit = StateLimit { state: 2, min: None, max: Some(0.5), weight: 100.0, margin: 0.1 };
/// let loss = LossConfig { limits: vec![limit], ..LossConfig::quadratic(1.0, 0.0, 0.0) };
/// assert_eq!(loss.limits[0].state, 2);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateLimit {
    pub state: usize,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub weight: f64,
    /// How far inside the box the penalty starts (≥ 0).
    pub margin: f64,
}

impl StateLimit {
    /// How far `v` is outside [lo, hi] (0 inside), signed: > 0 above hi, < 0 below lo.
    #[inline]
    fn outside(v: f64, lo: Option<f64>, hi: Option<f64>) -> f64 {
        match (lo, hi) {
            (_, Some(hi)) if v > hi => v - hi,
            (Some(lo), _) if v < lo => v - lo,
            _ => 0.0,
        }
    }

    /// How far `x[state]` is outside the box (0 inside), signed: > 0 above max, < 0 below min.
    #[inline]
    pub fn excess(&self, x: &[f64]) -> f64 {
        Self::outside(x[self.state], self.min, self.max)
    }

    /// The excess the penalty weighs: beyond the box shrunk by the margin.
    #[inline]
    pub fn penalised_excess(&self, x: &[f64]) -> f64 {
        self.penalised_excess_of(x[self.state])
    }

    /// [`Self::penalised_excess`] of the value `v` of the limited state.
    #[inline]
    fn penalised_excess_of(&self, v: f64) -> f64 {
        let m = self.margin;
        Self::outside(v, self.min.map(|lo| lo + m), self.max.map(|hi| hi - m))
    }
}

/// The weighted loss terms (already multiplied by their weights).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let c = Controller::random(&exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1)).compile();
/// let cl = ClosedLoop { plant: &exp.plant, model: &exp.plant, controller: &c, loss: &exp.loss };
/// let terms: LossTerms = cl.batch_loss(&[Scenario::constant(vec![0.0; 8], vec![1.0, 2.0, -1.0, 2.0])], 30).terms;
/// assert!(terms.total().is_finite() && terms.total() > 0.0);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossTerms {
    pub tracking: f64,
    pub speed: f64,
    pub control: f64,
    pub collision: f64,
    pub obstacle: f64,
    /// The soft box constraints' penalty.
    pub limit: f64,
}

impl LossTerms {
    pub fn total(&self) -> f64 {
        self.tracking + self.speed + self.control + self.collision + self.obstacle + self.limit
    }

    pub fn add(&mut self, o: &LossTerms) {
        self.tracking += o.tracking;
        self.speed += o.speed;
        self.control += o.control;
        self.collision += o.collision;
        self.obstacle += o.obstacle;
        self.limit += o.limit;
    }

    pub fn scaled(&self, a: f64) -> LossTerms {
        LossTerms {
            tracking: a * self.tracking,
            speed: a * self.speed,
            control: a * self.control,
            collision: a * self.collision,
            obstacle: a * self.obstacle,
            limit: a * self.limit,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.total().is_finite()
    }

    /// (name, value) pairs in a fixed order, for CSV columns and summaries.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("tracking", self.tracking),
            ("speed", self.speed),
            ("control", self.control),
            ("collision", self.collision),
            ("obstacle", self.obstacle),
            ("limit", self.limit),
        ]
    }

    /// The values of the terms called `names`, in that order.
    pub fn values_of(&self, names: &[&str]) -> Vec<f64> {
        let all = self.named();
        names
            .iter()
            .map(|n| {
                all.iter()
                    .find(|(k, _)| k == n)
                    .map_or(f64::NAN, |(_, v)| *v)
            })
            .collect()
    }
}

/// Offset of the collision term's activation distance above `min_dist` (reference code).
pub(crate) const COLLISION_MARGIN: f64 = 0.2;
/// Regulariser in 1/(d² + ε) (reference code).
pub(crate) const COLLISION_EPS: f64 = 1e-3;
/// Pairs closer than this (squared) are the same robot and not counted (reference code).
pub(crate) const COLLISION_COUNT_FLOOR: f64 = 1e-4;

/// Where [`LossConfig::step_lanes`] adds `scale` × its gradient, lane by lane.
pub struct LossGradLanes<'a, const L: usize> {
    pub pos: &'a mut [[f64; L]],
    pub vel: &'a mut [[f64; L]],
    pub delta: &'a mut [[f64; L]],
    pub scale: f64,
}

/// Where [`LossConfig::step`] adds `scale` × its gradient.
pub struct LossGrad<'a> {
    pub pos: &'a mut [f64],
    pub vel: &'a mut [f64],
    pub delta: &'a mut [f64],
    pub scale: f64,
}

/// One (obstacle, agent) pair of the obstacle term, with the obstacle's constants worked out
/// once ([`LossConfig::obstacle_pairs_into`]) instead of at every step: its centre, 1/σ²ₓ,
/// 1/σ²ᵧ and the density's normalisation 1/(2π √(σ²ₓ σ²ᵧ)), as the step computed them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct ObstaclePair {
    center: [f64; 2],
    inv_cov: [f64; 2],
    inv_norm: f64,
    agent: usize,
}

impl LossConfig {
    /// Only the quadratic terms: tracking (weight `q`), speed (`q_speed`) and offset
    /// (`alpha_u`) — the loss for a plant without planar agents; add `limits` as needed.
    pub fn quadratic(q: f64, q_speed: f64, alpha_u: f64) -> Self {
        let on = |w: f64| (w > 0.0).then_some(w);
        Self {
            q: on(q),
            q_speed: on(q_speed),
            alpha_u: on(alpha_u),
            alpha_col: None,
            min_dist: 0.0,
            alpha_obst: None,
            obstacles: Vec::new(),
            planar_agents: false,
            limits: Vec::new(),
        }
    }

    /// The names of the terms that are defined for this loss ([`LossTerms::named`]): the
    /// quadratic ones always, collision and obstacle for planar agents, limit when there are
    /// limits.
    pub fn term_names(&self) -> Vec<&'static str> {
        let mut names = vec!["tracking", "speed", "control"];
        if self.planar_agents {
            names.extend(["collision", "obstacle"]);
        }
        if !self.limits.is_empty() {
            names.push("limit");
        }
        names
    }

    /// Replaces `out` with the obstacle term's (obstacle, agent) pairs for `agents` planar
    /// agents, in the order the step sums them: obstacle by obstacle, agent by agent. None
    /// without an obstacle term. A block's tape keeps them for its steps.
    pub(crate) fn obstacle_pairs_into(&self, agents: usize, out: &mut Vec<ObstaclePair>) {
        out.clear();
        if self.alpha_obst.is_none() {
            return;
        }
        for ob in &self.obstacles {
            let inv_cov = [1.0 / ob.cov[0], 1.0 / ob.cov[1]];
            // N(p; c, diag(σ²)) = e^{…} / (2π √(σ²ₓ σ²ᵧ)).
            let inv_norm = (inv_cov[0] * inv_cov[1]).sqrt() * (1.0 / std::f64::consts::TAU);
            out.extend((0..agents).map(|agent| ObstaclePair {
                center: ob.center,
                inv_cov,
                inv_norm,
                agent,
            }));
        }
    }

    /// The soft box constraints' penalty at state x; with `grad`, adds scale × its gradient
    /// with respect to x into it.
    #[inline]
    pub fn limits_step(&self, x: &[f64], grad: Option<(&mut [f64], f64)>) -> f64 {
        let grad = grad.map(|(g, s)| (lanes_mut(g), s));
        let [total] = self.limits_step_lanes::<1>(lanes(x), grad);
        total
    }

    /// [`Self::limits_step`] for L rollouts in lockstep: lane q's penalty and gradient are
    /// the bits of a one-lane call. (Inlined into the closed loop's step, in each build of
    /// the kernels.)
    #[inline(always)]
    pub(crate) fn limits_step_lanes<const L: usize>(
        &self,
        x: &[[f64; L]],
        grad: Option<(&mut [[f64; L]], f64)>,
    ) -> [f64; L] {
        let mut total = [0.0; L];
        let mut grad = grad;
        for lim in &self.limits {
            for q in 0..L {
                let e = lim.penalised_excess_of(x[lim.state][q]);
                if e != 0.0 {
                    total[q] += lim.weight * e * e;
                    if let Some((g, scale)) = grad.as_mut() {
                        g[lim.state][q] += *scale * 2.0 * lim.weight * e;
                    }
                }
            }
        }
        total
    }

    /// The largest |excess| of x over the limits (0 inside every box, or without limits).
    pub(crate) fn violation(&self, x: &[f64]) -> f64 {
        self.limits
            .iter()
            .map(|l| l.excess(x).abs())
            .fold(0.0, f64::max)
    }

    /// One step's loss. `pos` are the agents' positions [p1x, p1y, p2x, p2y, …], `vel` the
    /// velocities in the same layout, `delta` the offset, `r` the reference. If `grad` is
    /// given, adds `scale` × the gradient with respect to (pos, vel, δ) into its buffers.
    #[inline]
    pub fn step(
        &self,
        pos: &[f64],
        vel: &[f64],
        delta: &[f64],
        r: &[f64],
        grad: Option<LossGrad<'_>>,
    ) -> LossTerms {
        let grad = grad.map(|g| LossGradLanes {
            pos: lanes_mut(g.pos),
            vel: lanes_mut(g.vel),
            delta: lanes_mut(g.delta),
            scale: g.scale,
        });
        let [terms] = self.step_lanes::<1>(lanes(pos), lanes(vel), lanes(delta), lanes(r), grad);
        terms
    }

    /// [`Self::step`] for L rollouts in lockstep ([`crate::core::lanes`]: element-major,
    /// lane-minor): lane q's terms and gradient are the bits of a one-lane step of it.
    pub fn step_lanes<const L: usize>(
        &self,
        pos: &[[f64; L]],
        vel: &[[f64; L]],
        delta: &[[f64; L]],
        r: &[[f64; L]],
        grad: Option<LossGradLanes<'_, L>>,
    ) -> [LossTerms; L] {
        let mut pairs = Vec::new();
        self.obstacle_pairs_into(pos.len() / 2, &mut pairs);
        self.step_lanes_paired(&pairs, pos, vel, delta, r, grad)
    }

    kernels::multiversion! {
        /// [`Self::step_lanes`] with the obstacle term's pairs worked out before
        /// ([`Self::obstacle_pairs_into`], for `pos.len() / 2` agents): a block's steps
        /// share them. Compiled once per build of the kernels
        /// ([`crate::core::lanes::Kernels`]).
        pub(crate) fn step_lanes_paired
            as [step_lanes_paired_generic, step_lanes_paired_avx2, step_lanes_paired_avx512]
            => step_lanes_body<const L: usize>
            (
                &self,
                pairs: &[ObstaclePair],
                pos: &[[f64; L]],
                vel: &[[f64; L]],
                delta: &[[f64; L]],
                r: &[[f64; L]],
                grad: Option<LossGradLanes<'_, L>>,
            ) -> [LossTerms; L];
    }

    #[inline(always)]
    fn step_lanes_body<const L: usize>(
        &self,
        pairs: &[ObstaclePair],
        pos: &[[f64; L]],
        vel: &[[f64; L]],
        delta: &[[f64; L]],
        r: &[[f64; L]],
        grad: Option<LossGradLanes<'_, L>>,
    ) -> [LossTerms; L] {
        let mut terms = [LossTerms::default(); L];
        let q = self.q.unwrap_or(0.0);
        let qs = self.q_speed.unwrap_or(0.0);
        let au = self.alpha_u.unwrap_or(0.0);
        let (mut e2, mut v2, mut d2) = ([0.0; L], [0.0; L], [0.0; L]);
        for (p, rr) in pos.iter().zip(r) {
            per_element::<L>();
            for l in 0..L {
                e2[l] += (rr[l] - p[l]) * (rr[l] - p[l]);
            }
        }
        for v in vel {
            per_element::<L>();
            for l in 0..L {
                v2[l] += v[l] * v[l];
            }
        }
        for d in delta {
            per_element::<L>();
            for l in 0..L {
                d2[l] += d[l] * d[l];
            }
        }
        for l in 0..L {
            terms[l].tracking = q * e2[l];
            terms[l].speed = qs * v2[l];
            terms[l].control = au * d2[l];
        }
        let agents = pos.len() / 2;
        let col_thresh = (self.min_dist + COLLISION_MARGIN).powi(2);
        let mut grad = grad;
        if let Some(g) = grad.as_mut() {
            let s = g.scale;
            for (gp, (p, rr)) in g.pos.iter_mut().zip(pos.iter().zip(r)) {
                per_element::<L>();
                let (gv, pv, rv) = (*gp, *p, *rr);
                *gp = std::array::from_fn(|l| gv[l] + s * 2.0 * q * (pv[l] - rv[l]));
            }
            for (gv, v) in g.vel.iter_mut().zip(vel) {
                per_element::<L>();
                let (g, vv) = (*gv, *v);
                *gv = std::array::from_fn(|l| g[l] + s * 2.0 * qs * vv[l]);
            }
            for (gd, d) in g.delta.iter_mut().zip(delta) {
                per_element::<L>();
                let (g, dv) = (*gd, *d);
                *gd = std::array::from_fn(|l| g[l] + s * 2.0 * au * dv[l]);
            }
        }
        if let Some(ac) = self.alpha_col {
            for i in 0..agents {
                for j in i + 1..agents {
                    per_element::<L>();
                    // The distances in whole lane vectors; the rare lanes within the
                    // threshold one by one.
                    let (xi, yi, xj, yj) = (pos[2 * i], pos[2 * i + 1], pos[2 * j], pos[2 * j + 1]);
                    let dxs: [f64; L] = std::array::from_fn(|l| xi[l] - xj[l]);
                    let dys: [f64; L] = std::array::from_fn(|l| yi[l] - yj[l]);
                    let dds: [f64; L] = std::array::from_fn(|l| dxs[l] * dxs[l] + dys[l] * dys[l]);
                    if !dds.iter().any(|&dd| dd < col_thresh) {
                        continue;
                    }
                    for l in 0..L {
                        let (dx, dy, dd) = (dxs[l], dys[l], dds[l]);
                        if dd < col_thresh {
                            let inv = 1.0 / (dd + COLLISION_EPS);
                            terms[l].collision += ac * inv;
                            if let Some(gr) = grad.as_mut() {
                                // d/d(d²) of 1/(d² + ε) is −1/(d² + ε)²; d(d²)/dpᵢ = 2(pᵢ − pⱼ).
                                let g = -gr.scale * ac * inv * inv * 2.0;
                                gr.pos[2 * i][l] += g * dx;
                                gr.pos[2 * i + 1][l] += g * dy;
                                gr.pos[2 * j][l] -= g * dx;
                                gr.pos[2 * j + 1][l] -= g * dy;
                            }
                        }
                    }
                }
            }
        }
        if let Some(ao) = self.alpha_obst {
            // (obstacle, agent) pairs in order, in chunks: the exponents of a chunk's pairs
            // first, then one exponential over the whole chunk (full vectors, independent
            // work for the processor to overlap), then the densities and their gradients.
            // The obstacles' reciprocals and normalisations come worked out (`pairs`):
            // divisions and square roots are the slowest operations here.
            debug_assert_eq!(pairs.len(), self.obstacles.len() * agents);
            let s = grad.as_ref().map_or(0.0, |g| g.scale);
            // Summed here and stored once: a lane vector, not a field of L structs.
            let mut total = [0.0; L];
            const CHUNK: usize = 16;
            for chunk in pairs.chunks(CHUNK) {
                let mut dens = [[0.0; L]; CHUNK];
                for (d, pair) in dens.iter_mut().zip(chunk) {
                    per_element::<L>();
                    let ([c0, c1], [i0, i1]) = (pair.center, pair.inv_cov);
                    let (px, py) = (pos[2 * pair.agent], pos[2 * pair.agent + 1]);
                    *d = std::array::from_fn(|l| {
                        let (dx, dy) = (px[l] - c0, py[l] - c1);
                        -0.5 * (dx * dx * i0 + dy * dy * i1)
                    });
                }
                crate::core::fastmath::exp_slice(dens[..chunk.len()].as_flattened_mut());
                for (d, pair) in dens.iter_mut().zip(chunk) {
                    per_element::<L>();
                    let ([c0, c1], [i0, i1]) = (pair.center, pair.inv_cov);
                    let i = pair.agent;
                    let (px, py) = (pos[2 * i], pos[2 * i + 1]);
                    let (mut gx, mut gy) = ([0.0; L], [0.0; L]);
                    for l in 0..L {
                        let (dx, dy) = (px[l] - c0, py[l] - c1);
                        d[l] *= pair.inv_norm;
                        // ∂/∂p of ao·N is −ao·N·(p − c)/σ².
                        let g = s * ao * d[l];
                        gx[l] = g * dx * i0;
                        gy[l] = g * dy * i1;
                        total[l] += ao * d[l];
                    }
                    if let Some(gr) = grad.as_mut() {
                        let (gpx, gpy) = (gr.pos[2 * i], gr.pos[2 * i + 1]);
                        gr.pos[2 * i] = std::array::from_fn(|l| gpx[l] - gx[l]);
                        gr.pos[2 * i + 1] = std::array::from_fn(|l| gpy[l] - gy[l]);
                    }
                }
            }
            for l in 0..L {
                terms[l].obstacle = total[l];
            }
        }
        terms
    }

    /// Number of agent pairs at this step with 10⁻⁴ < d² < min_dist² (the paper code's count).
    pub fn collisions(&self, pos: &[f64]) -> usize {
        let [n] = self.collisions_lanes::<1>(lanes(pos));
        n
    }

    /// [`Self::collisions`] of L rollouts in lockstep. (Inlined, as
    /// [`Self::limits_step_lanes`].)
    #[inline(always)]
    pub(crate) fn collisions_lanes<const L: usize>(&self, pos: &[[f64; L]]) -> [usize; L] {
        let mut n = [0; L];
        if !self.planar_agents {
            return n;
        }
        let agents = pos.len() / 2;
        let md2 = self.min_dist * self.min_dist;
        for i in 0..agents {
            for j in i + 1..agents {
                per_element::<L>();
                for q in 0..L {
                    let dd = (pos[2 * i][q] - pos[2 * j][q]).powi(2)
                        + (pos[2 * i + 1][q] - pos[2 * j + 1][q]).powi(2);
                    if COLLISION_COUNT_FLOOR < dd && dd < md2 {
                        n[q] += 1;
                    }
                }
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng::Rng;

    fn config() -> LossConfig {
        LossConfig {
            q: Some(3.0),
            q_speed: Some(2.0),
            alpha_u: Some(0.5),
            alpha_col: Some(7.0),
            min_dist: 1.0,
            alpha_obst: Some(11.0),
            planar_agents: true,
            limits: Vec::new(),
            obstacles: vec![
                Obstacle {
                    center: [0.3, -0.2],
                    cov: [0.2, 0.4],
                    radius: 0.5,
                },
                Obstacle {
                    center: [-0.5, 0.5],
                    cov: [0.3, 0.1],
                    radius: 0.5,
                },
            ],
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let cfg = config();
        let mut rng = Rng::seed_from_u64(3);
        for _ in 0..20 {
            // Three agents close together so that the collision term is active.
            let pos: Vec<f64> = (0..6).map(|_| 0.4 * rng.normal()).collect();
            let vel: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
            let del: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
            let r: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
            let (mut gp, mut gv, mut gd) = (vec![0.0; 6], vec![0.0; 6], vec![0.0; 6]);
            let grad = LossGrad {
                pos: &mut gp,
                vel: &mut gv,
                delta: &mut gd,
                scale: 1.0,
            };
            cfg.step(&pos, &vel, &del, &r, Some(grad));
            let f = |p: &[f64], v: &[f64], d: &[f64]| cfg.step(p, v, d, &r, None).total();
            let h = 1e-6;
            for which in 0..3 {
                for j in 0..6 {
                    let mut a = [pos.clone(), vel.clone(), del.clone()];
                    a[which][j] += h;
                    let fp = f(&a[0], &a[1], &a[2]);
                    a[which][j] -= 2.0 * h;
                    let fm = f(&a[0], &a[1], &a[2]);
                    let fd = (fp - fm) / (2.0 * h);
                    let an = [&gp, &gv, &gd][which][j];
                    // The indicator is piecewise constant; skip points where it flips.
                    assert!(
                        (fd - an).abs() < 1e-5 * (1.0 + fd.abs()),
                        "arg{which}[{j}]: fd {fd} vs {an}"
                    );
                }
            }
        }
    }

    #[test]
    fn obstacle_term_sums_every_pair_across_chunks() {
        // 6 obstacles × 3 agents = 18 pairs: more than one chunk (16) of the vectorised loop.
        let mut rng = Rng::seed_from_u64(8);
        let mut cfg = config();
        cfg.obstacles = (0..6)
            .map(|_| Obstacle {
                center: [rng.normal(), rng.normal()],
                cov: [0.2 + rng.uniform(), 0.2 + rng.uniform()],
                radius: 0.5,
            })
            .collect();
        let pos: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
        let p = &pos;
        // N(p; c, diag(σ²)) written out here, not through Obstacle::density.
        let gauss = |ob: &Obstacle, x: f64, y: f64| {
            let (dx, dy) = (x - ob.center[0], y - ob.center[1]);
            (-0.5 * (dx * dx / ob.cov[0] + dy * dy / ob.cov[1])).exp()
                / (2.0 * std::f64::consts::PI * (ob.cov[0] * ob.cov[1]).sqrt())
        };
        let want: f64 = cfg
            .obstacles
            .iter()
            .flat_map(|ob| (0..3).map(move |i| gauss(ob, p[2 * i], p[2 * i + 1])))
            .sum::<f64>()
            * cfg.alpha_obst.unwrap();
        // And a literal: at the centre of a bump with σ² = 0.2, 1/(2π·0.2).
        let ob = Obstacle {
            center: [1.0, 2.0],
            cov: [0.2, 0.2],
            radius: 0.5,
        };
        assert!((ob.density(1.0, 2.0) - 0.795_774_715_459_476_8).abs() < 1e-15);
        let got = cfg.step(&pos, &[0.0; 6], &[0.0; 6], &pos, None).obstacle;
        assert!((got - want).abs() <= 1e-14 * want, "{got} vs {want}");
    }

    #[test]
    fn switched_off_terms_are_zero_and_collisions_are_counted() {
        let mut cfg = config();
        cfg.alpha_col = None;
        cfg.alpha_obst = None;
        let pos = [0.0, 0.0, 0.5, 0.0, 5.0, 5.0];
        let t = cfg.step(&pos, &[0.0; 6], &[0.0; 6], &pos, None);
        assert_eq!(t.collision, 0.0);
        assert_eq!(t.obstacle, 0.0);
        assert_eq!(t.total(), 0.0);
        assert_eq!(cfg.collisions(&pos), 1);
        assert_eq!(
            cfg.collisions(&[0.0, 0.0, 0.0, 0.0]),
            0,
            "coincident robots are not counted"
        );
    }

    #[test]
    fn limit_penalty_has_the_gradient_of_central_differences_and_counts_violations() {
        let mut cfg = LossConfig::quadratic(1.0, 0.0, 0.0);
        cfg.limits = vec![
            StateLimit {
                state: 1,
                min: None,
                max: Some(0.5),
                weight: 30.0,
                margin: 0.0,
            },
            StateLimit {
                state: 0,
                min: Some(-0.2),
                max: Some(0.3),
                weight: 7.0,
                margin: 0.0,
            },
            StateLimit {
                state: 2,
                min: Some(1.0),
                max: None,
                weight: 2.0,
                margin: 0.0,
            },
        ];
        assert_eq!(cfg.term_names(), ["tracking", "speed", "control", "limit"]);
        // Inside the box: no penalty, no violation.
        let inside = [0.0, 0.4, 1.5];
        assert_eq!(cfg.limits_step(&inside, None), 0.0);
        assert_eq!(cfg.violation(&inside), 0.0);
        // Penalty by hand: 30·0.25² + 7·0.1² + 2·0.5².
        let outside = [-0.3, 0.75, 0.5];
        let want = 30.0 * 0.0625 + 7.0 * 0.01 + 2.0 * 0.25;
        assert!((cfg.limits_step(&outside, None) - want).abs() < 1e-12);
        assert!((cfg.violation(&outside) - 0.5).abs() < 1e-15);
        // A margin moves the penalty inside the box, not the violation.
        let mut shrunk = cfg.clone();
        shrunk.limits[1].margin = 0.05;
        let edge = [0.27, 0.4, 1.5];
        assert_eq!(shrunk.violation(&edge), 0.0);
        assert!((shrunk.limits_step(&edge, None) - 7.0 * 0.02f64.powi(2)).abs() < 1e-12);
        let mut rng = Rng::seed_from_u64(12);
        for cfg in [&cfg, &shrunk] {
            for _ in 0..50 {
                let x: Vec<f64> = (0..3).map(|_| rng.normal()).collect();
                let mut g = vec![0.0; 3];
                cfg.limits_step(&x, Some((&mut g, 0.5)));
                for j in 0..3 {
                    let h = 1e-6;
                    let mut xp = x.clone();
                    xp[j] += h;
                    let fp = cfg.limits_step(&xp, None);
                    xp[j] -= 2.0 * h;
                    let fm = cfg.limits_step(&xp, None);
                    let fd = 0.5 * (fp - fm) / (2.0 * h);
                    assert!(
                        (fd - g[j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "x[{j}]: {fd} vs {}",
                        g[j]
                    );
                }
            }
        }
    }

    #[test]
    fn collisions_are_not_counted_without_planar_agents() {
        let cfg = LossConfig::quadratic(1.0, 1.0, 1.0);
        assert_eq!(cfg.collisions(&[0.0, 0.0, 0.5, 0.0]), 0);
        assert_eq!(cfg.term_names(), ["tracking", "speed", "control"]);
        assert_eq!(
            config().term_names(),
            ["tracking", "speed", "control", "collision", "obstacle"]
        );
    }
}
