//! The operators of Theorem 2 as causal sequence maps with their VJPs
//! ([`SequenceMap`]), for the empirical gain searches: the controller's M (ŵ ↦ δ), the plant
//! map Fˣ ((δ, w) ↦ x) and the model mismatch Δ = F − F̂.

use crate::core::controller::{CompiledController, ControllerTape};
use crate::core::gain::SequenceMap;
use crate::core::plant::Plant;

/// The operator M of a controller as a map ŵ ↦ δ, with the reference held at `r`.
pub(crate) struct ControllerMap<'a> {
    pub compiled: &'a CompiledController,
    pub state_dim: usize,
    pub r: Vec<f64>,
}

impl SequenceMap for ControllerMap<'_> {
    fn input_dim(&self) -> usize {
        self.state_dim
    }

    fn output_dim(&self) -> usize {
        self.r.len()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.run(u, None)
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut g = vec![vec![0.0; self.state_dim]; u.len()];
        self.run(u, Some((c, &mut g)));
        g
    }
}

/// Output cotangents and the input-cotangent buffer of a backward pass.
type SeqGrad<'a> = (&'a [Vec<f64>], &'a mut [Vec<f64>]);

impl ControllerMap<'_> {
    /// The controller's steps over `u` on its own tape; with `grad`, the backward sweep too.
    fn run(&self, u: &[Vec<f64>], grad: Option<SeqGrad<'_>>) -> Vec<Vec<f64>> {
        let nr = self.r.len();
        let t_len = u.len();
        let mut tape = ControllerTape::new(self.compiled, t_len.max(1), grad.is_some());
        let mut out = vec![vec![0.0; nr]; t_len];
        for t in 0..t_len {
            tape.step(self.compiled, t, &u[t], &self.r, &mut out[t]);
        }
        if let Some((c, g)) = grad {
            let mut work = self.compiled.new_work(self.state_dim, nr);
            self.compiled.reset_work(&mut work);
            for t in (0..t_len).rev() {
                tape.step_vjp(self.compiled, t, &c[t], &mut g[t], &mut work);
            }
        }
        out
    }
}

/// The plant state map Fˣ: (δ, w) ↦ x from rest, the reference held at `r`. Inputs per
/// step are [δₜ; wₜ]; outputs are xₜ (x₋₁ = 0, v₋₁ = 0, δ₋₁ = 0, as in the closed loop).
pub(crate) struct PlantMap<'a, P: Plant> {
    pub plant: &'a P,
    pub r: Vec<f64>,
}

impl<P: Plant> PlantMap<'_, P> {
    fn forward(&self, u: &[Vec<f64>]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let mut xs = Vec::with_capacity(u.len());
        let mut vs = Vec::with_capacity(u.len());
        let (mut x, mut v, mut d) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
        for ut in u {
            let (mut xn, mut vn) = (vec![0.0; nx], vec![0.0; nv]);
            self.plant.step(&x, &v, &d, &self.r, &mut xn, &mut vn);
            for (xi, wi) in xn.iter_mut().zip(&ut[nr..]) {
                *xi += wi;
            }
            d.copy_from_slice(&ut[..nr]);
            x = xn;
            v = vn;
            xs.push(x.clone());
            vs.push(v.clone());
        }
        (xs, vs)
    }
}

impl<P: Plant> SequenceMap for PlantMap<'_, P> {
    fn input_dim(&self) -> usize {
        self.plant.reference_dim() + self.plant.state_dim()
    }

    fn output_dim(&self) -> usize {
        self.plant.state_dim()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.forward(u).0
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let (xs, vs) = self.forward(u);
        let mut g = vec![vec![0.0; nr + nx]; u.len()];
        let (mut gx, mut gv) = (vec![0.0; nx], vec![0.0; nv]);
        for t in (0..u.len()).rev() {
            for (a, b) in gx.iter_mut().zip(&c[t]) {
                *a += b;
            }
            // xₜ = f(xₜ₋₁, vₜ₋₁, δₜ₋₁) + wₜ.
            g[t][nr..].copy_from_slice(&gx);
            if t == 0 {
                break;
            }
            let (xp, vp) = (&xs[t - 1], &vs[t - 1]);
            let dp = &u[t - 1][..nr];
            let (mut gxp, mut gvp, mut gdp) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
            self.plant
                .step_vjp(xp, vp, dp, &self.r, &gx, &gv, &mut gxp, &mut gvp, &mut gdp);
            for (a, b) in g[t - 1][..nr].iter_mut().zip(&gdp) {
                *a += b;
            }
            gx = gxp;
            gv = gvp;
        }
        g
    }
}

/// The model mismatch Δ = F − F̂ of Theorem 2 as a map of the plant's inputs: per step the
/// input is [xₜ; δₜ] (plant state and offset, `r` held), the base controller's state v is
/// driven by them as in the plant (v⁺ = v + r + δ − p), and the output is
/// Δₜ = fₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁) − f̂ₓ(xₜ₋₁, vₜ₋₁, δₜ₋₁).
pub(crate) struct MismatchMap<'a, P: Plant, M: Plant> {
    pub plant: &'a P,
    pub model: &'a M,
    pub r: Vec<f64>,
}

impl<P: Plant, M: Plant> MismatchMap<'_, P, M> {
    fn forward(&self, u: &[Vec<f64>]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let (nx, nv) = (self.plant.state_dim(), self.plant.controller_dim());
        let mut out = Vec::with_capacity(u.len());
        let mut vs = Vec::with_capacity(u.len());
        let mut v = vec![0.0; nv];
        for t in 0..u.len() {
            let mut y = vec![0.0; nx];
            if t > 0 {
                let (x, d) = (&u[t - 1][..nx], &u[t - 1][nx..]);
                let (mut a, mut b, mut vn) = (vec![0.0; nx], vec![0.0; nx], vec![0.0; nv]);
                self.plant.step(x, &v, d, &self.r, &mut a, &mut vn);
                self.model.step(x, &v, d, &self.r, &mut b, &mut vn);
                for i in 0..nx {
                    y[i] = a[i] - b[i];
                }
                v = vn;
            }
            vs.push(v.clone());
            out.push(y);
        }
        (out, vs)
    }
}

impl<P: Plant, M: Plant> SequenceMap for MismatchMap<'_, P, M> {
    fn input_dim(&self) -> usize {
        self.plant.state_dim() + self.plant.reference_dim()
    }

    fn output_dim(&self) -> usize {
        self.plant.state_dim()
    }

    fn apply(&self, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.forward(u).0
    }

    fn vjp(&self, u: &[Vec<f64>], c: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let (nx, nv, nr) = (
            self.plant.state_dim(),
            self.plant.controller_dim(),
            self.plant.reference_dim(),
        );
        let (_, vs) = self.forward(u);
        let mut g = vec![vec![0.0; nx + nr]; u.len()];
        // gv: cotangent of vₜ₋₁ carried backwards through the integrator.
        let mut gv = vec![0.0; nv];
        let neg: Vec<Vec<f64>> = c.iter().map(|r| r.iter().map(|x| -x).collect()).collect();
        for t in (1..u.len()).rev() {
            let (x, d) = (&u[t - 1][..nx], &u[t - 1][nx..]);
            let v = &vs[t - 1];
            let (mut gx, mut gvp, mut gd) = (vec![0.0; nx], vec![0.0; nv], vec![0.0; nr]);
            // yₜ = fₓ − f̂ₓ; vₜ (carried in gv) = v⁺ of the same step (identical in both).
            self.plant
                .step_vjp(x, v, d, &self.r, &c[t], &gv, &mut gx, &mut gvp, &mut gd);
            self.model.step_vjp(
                x,
                v,
                d,
                &self.r,
                &neg[t],
                &vec![0.0; nv],
                &mut gx,
                &mut gvp,
                &mut gd,
            );
            for (a, b) in g[t - 1][..nx].iter_mut().zip(&gx) {
                *a += b;
            }
            for (a, b) in g[t - 1][nx..].iter_mut().zip(&gd) {
                *a += b;
            }
            gv = gvp;
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::controller::{Controller, ControllerSpec, Variant};
    use crate::core::rng::Rng;

    #[test]
    fn vjps_of_the_sequence_maps_match_central_differences() {
        let plant = crate::core::plant::Robots::paper(2);
        let spec = ControllerSpec {
            ren_init_std: 0.5,
            mlp_init_std: 0.5,
            ..ControllerSpec::paper(Variant::Rpb)
        };
        let ctrl = Controller::random(&spec, 8, 4, &mut Rng::seed_from_u64(1));
        let compiled = ctrl.compile();
        let cm = ControllerMap {
            compiled: &compiled,
            state_dim: 8,
            r: vec![1.0, 2.0, -1.0, 2.0],
        };
        let pm = PlantMap {
            plant: &plant,
            r: vec![1.0, 2.0, -1.0, 2.0],
        };
        let mut rng = Rng::seed_from_u64(2);
        for map in [&cm as &dyn SequenceMap, &pm] {
            let t = 6;
            let u: Vec<Vec<f64>> = (0..t)
                .map(|_| (0..map.input_dim()).map(|_| rng.normal()).collect())
                .collect();
            let c: Vec<Vec<f64>> = (0..t)
                .map(|_| (0..map.output_dim()).map(|_| rng.normal()).collect())
                .collect();
            let g = map.vjp(&u, &c);
            let f = |u: &[Vec<f64>]| -> f64 {
                map.apply(u)
                    .iter()
                    .zip(&c)
                    .map(|(y, cc)| crate::core::linalg::dot(y, cc))
                    .sum()
            };
            for tt in 0..t {
                for j in 0..map.input_dim() {
                    let h = 1e-6;
                    let mut up = u.clone();
                    up[tt][j] += h;
                    let mut um = u.clone();
                    um[tt][j] -= h;
                    let fd = (f(&up) - f(&um)) / (2.0 * h);
                    assert!(
                        (fd - g[tt][j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "t{tt} j{j}: {fd} vs {}",
                        g[tt][j]
                    );
                }
            }
        }
    }
}
