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
}

/// The weighted loss terms (already multiplied by their weights).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossTerms {
    pub tracking: f64,
    pub speed: f64,
    pub control: f64,
    pub collision: f64,
    pub obstacle: f64,
}

impl LossTerms {
    pub fn total(&self) -> f64 {
        self.tracking + self.speed + self.control + self.collision + self.obstacle
    }

    pub fn add(&mut self, o: &LossTerms) {
        self.tracking += o.tracking;
        self.speed += o.speed;
        self.control += o.control;
        self.collision += o.collision;
        self.obstacle += o.obstacle;
    }

    pub fn scaled(&self, a: f64) -> LossTerms {
        LossTerms {
            tracking: a * self.tracking,
            speed: a * self.speed,
            control: a * self.control,
            collision: a * self.collision,
            obstacle: a * self.obstacle,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.total().is_finite()
    }

    /// (name, value) pairs in a fixed order, for CSV columns and summaries.
    pub fn named(&self) -> [(&'static str, f64); 5] {
        [
            ("tracking", self.tracking),
            ("speed", self.speed),
            ("control", self.control),
            ("collision", self.collision),
            ("obstacle", self.obstacle),
        ]
    }
}

/// Offset of the collision term's activation distance above `min_dist` (reference code).
pub const COLLISION_MARGIN: f64 = 0.2;
/// Regulariser in 1/(d² + ε) (reference code).
pub const COLLISION_EPS: f64 = 1e-3;
/// Pairs closer than this (squared) are the same robot and not counted (reference code).
pub const COLLISION_COUNT_FLOOR: f64 = 1e-4;

/// Where [`LossConfig::step`] adds `scale` × its gradient.
pub struct LossGrad<'a> {
    pub pos: &'a mut [f64],
    pub vel: &'a mut [f64],
    pub delta: &'a mut [f64],
    pub scale: f64,
}

impl LossConfig {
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
        let mut terms = LossTerms::default();
        let q = self.q.unwrap_or(0.0);
        let qs = self.q_speed.unwrap_or(0.0);
        let au = self.alpha_u.unwrap_or(0.0);
        let mut e2 = 0.0;
        for (p, rr) in pos.iter().zip(r) {
            e2 += (rr - p) * (rr - p);
        }
        let v2: f64 = vel.iter().map(|v| v * v).sum();
        let d2: f64 = delta.iter().map(|d| d * d).sum();
        terms.tracking = q * e2;
        terms.speed = qs * v2;
        terms.control = au * d2;
        let agents = pos.len() / 2;
        let col_thresh = (self.min_dist + COLLISION_MARGIN).powi(2);
        let mut grad = grad;
        if let Some(g) = grad.as_mut() {
            let s = g.scale;
            for i in 0..pos.len() {
                g.pos[i] += s * 2.0 * q * (pos[i] - r[i]);
            }
            for i in 0..vel.len() {
                g.vel[i] += s * 2.0 * qs * vel[i];
            }
            for i in 0..delta.len() {
                g.delta[i] += s * 2.0 * au * delta[i];
            }
        }
        if let Some(ac) = self.alpha_col {
            for i in 0..agents {
                for j in i + 1..agents {
                    let dx = pos[2 * i] - pos[2 * j];
                    let dy = pos[2 * i + 1] - pos[2 * j + 1];
                    let dd = dx * dx + dy * dy;
                    if dd < col_thresh {
                        let inv = 1.0 / (dd + COLLISION_EPS);
                        terms.collision += ac * inv;
                        if let Some(gr) = grad.as_mut() {
                            // d/d(d²) of 1/(d² + ε) is −1/(d² + ε)²; d(d²)/dpᵢ = 2(pᵢ − pⱼ).
                            let g = -gr.scale * ac * inv * inv * 2.0;
                            let gp = &mut *gr.pos;
                            gp[2 * i] += g * dx;
                            gp[2 * i + 1] += g * dy;
                            gp[2 * j] -= g * dx;
                            gp[2 * j + 1] -= g * dy;
                        }
                    }
                }
            }
        }
        if let Some(ao) = self.alpha_obst {
            // (obstacle, agent) pairs in chunks, lane by lane: offsets and covariances are
            // gathered first, then every per-pair quantity (exponent, exp, normalisation,
            // gradient factors) is one vectorised loop over the chunk — the padding lanes
            // compute finite garbage from unit covariances and are ignored — and finally the
            // sums run in pair order. The pairs are walked by an iterator: no division by the
            // number of agents.
            const CHUNK: usize = 8;
            let mut pairs = self
                .obstacles
                .iter()
                .flat_map(|ob| (0..agents).map(move |i| (ob, i)));
            let s = grad.as_ref().map_or(0.0, |g| g.scale);
            loop {
                let (mut dx, mut dy) = ([0.0; CHUNK], [0.0; CHUNK]);
                let (mut c0, mut c1) = ([1.0; CHUNK], [1.0; CHUNK]);
                let mut agent = [0; CHUNK];
                let mut len = 0;
                // The buffer first in the zip: when it is full, no pair is drawn and lost.
                for (q, (ob, i)) in (0..CHUNK).zip(pairs.by_ref()) {
                    dx[q] = pos[2 * i] - ob.center[0];
                    dy[q] = pos[2 * i + 1] - ob.center[1];
                    c0[q] = ob.cov[0];
                    c1[q] = ob.cov[1];
                    agent[q] = i;
                    len += 1;
                }
                if len == 0 {
                    break;
                }
                let mut dens = [0.0; CHUNK];
                let (mut gx, mut gy) = ([0.0; CHUNK], [0.0; CHUNK]);
                for q in 0..CHUNK {
                    // Reciprocals once: divisions are the slowest vector operation here.
                    let (i0, i1) = (1.0 / c0[q], 1.0 / c1[q]);
                    let e = -0.5 * (dx[q] * dx[q] * i0 + dy[q] * dy[q] * i1);
                    // N(p; c, diag(σ²)) = e^{…} / (2π √(σ²ₓ σ²ᵧ)).
                    let inv_norm = (i0 * i1).sqrt() * (1.0 / std::f64::consts::TAU);
                    dens[q] = crate::core::fastmath::exp(e) * inv_norm;
                    // ∂/∂p of ao·N is −ao·N·(p − c)/σ².
                    let g = s * ao * dens[q];
                    gx[q] = g * dx[q] * i0;
                    gy[q] = g * dy[q] * i1;
                }
                for q in 0..len {
                    terms.obstacle += ao * dens[q];
                }
                if let Some(gr) = grad.as_mut() {
                    for q in 0..len {
                        let i = agent[q];
                        gr.pos[2 * i] -= gx[q];
                        gr.pos[2 * i + 1] -= gy[q];
                    }
                }
                if len < CHUNK {
                    break;
                }
            }
        }
        terms
    }

    /// Number of agent pairs at this step with 10⁻⁴ < d² < min_dist² (the paper code's count).
    pub fn collisions(&self, pos: &[f64]) -> usize {
        let agents = pos.len() / 2;
        let md2 = self.min_dist * self.min_dist;
        let mut n = 0;
        for i in 0..agents {
            for j in i + 1..agents {
                let dd =
                    (pos[2 * i] - pos[2 * j]).powi(2) + (pos[2 * i + 1] - pos[2 * j + 1]).powi(2);
                if COLLISION_COUNT_FLOOR < dd && dd < md2 {
                    n += 1;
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
        // 5 obstacles × 3 agents = 15 pairs: more than one chunk of the vectorised loop.
        let mut rng = Rng::seed_from_u64(8);
        let mut cfg = config();
        cfg.obstacles = (0..5)
            .map(|_| Obstacle {
                center: [rng.normal(), rng.normal()],
                cov: [0.2 + rng.uniform(), 0.2 + rng.uniform()],
                radius: 0.5,
            })
            .collect();
        let pos: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
        let p = &pos;
        let want: f64 = cfg
            .obstacles
            .iter()
            .flat_map(|ob| (0..3).map(move |i| ob.density(p[2 * i], p[2 * i + 1])))
            .sum::<f64>()
            * cfg.alpha_obst.unwrap();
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
}
