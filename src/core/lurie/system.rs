//! The Lur'e system itself (see [`super`] for the equations): its matrices and slope bounds,
//! their checks, its linearisations and a simulation. Light on purpose: a plant that can be
//! written as a Lur'e system ([`crate::core::plant::Robots::lurie_plant_map`]) depends on this
//! file alone, never on the SDP that bounds its gain.

use super::LurieError;
use crate::core::linalg::{Matrix, hcat, mat_vec};

/// A discrete-time Lur'e system (see the module docs). Shapes: A n×n, B_u n×m, B_φ n×q,
/// C_z q×n, D_zu q×m, C_y p×n, D_yu p×m, D_yφ p×q; `slopes` has q entries s_i ≥ 0.
#[derive(Clone, Debug, PartialEq)]
pub struct LurieSystem {
    pub a: Matrix,
    pub b_u: Matrix,
    pub b_phi: Matrix,
    pub c_z: Matrix,
    pub d_zu: Matrix,
    pub c_y: Matrix,
    pub d_yu: Matrix,
    pub d_yphi: Matrix,
    pub slopes: Vec<f64>,
}

/// The dimensions (n states, m inputs, p outputs, q nonlinearity channels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LurieDims {
    pub states: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub channels: usize,
}

impl LurieDims {
    /// d = n + m + q, the size of v = (Δξ, Δu, Δφ) and of the LMI block.
    pub(crate) fn lmi_size(&self) -> usize {
        self.states + self.inputs + self.channels
    }
}

impl LurieSystem {
    /// A linear system (no nonlinearity channel).
    pub fn linear(a: Matrix, b: Matrix, c: Matrix, d: Matrix) -> Self {
        let (n, m, p) = (a.rows(), b.cols(), c.rows());
        Self {
            a,
            b_u: b,
            b_phi: Matrix::zeros(n, 0),
            c_z: Matrix::zeros(0, n),
            d_zu: Matrix::zeros(0, m),
            c_y: c,
            d_yu: d,
            d_yphi: Matrix::zeros(p, 0),
            slopes: Vec::new(),
        }
    }

    pub fn dims(&self) -> LurieDims {
        LurieDims {
            states: self.a.rows(),
            inputs: self.b_u.cols(),
            outputs: self.c_y.rows(),
            channels: self.slopes.len(),
        }
    }

    /// Checks every shape, finiteness and s_i ≥ 0.
    pub(crate) fn validate(&self) -> Result<LurieDims, LurieError> {
        let d = self.dims();
        let (n, m, p, q) = (d.states, d.inputs, d.outputs, d.channels);
        let shapes = [
            ("A", &self.a, (n, n)),
            ("B_u", &self.b_u, (n, m)),
            ("B_phi", &self.b_phi, (n, q)),
            ("C_z", &self.c_z, (q, n)),
            ("D_zu", &self.d_zu, (q, m)),
            ("C_y", &self.c_y, (p, n)),
            ("D_yu", &self.d_yu, (p, m)),
            ("D_yphi", &self.d_yphi, (p, q)),
        ];
        for (name, mat, shape) in shapes {
            if mat.shape() != shape {
                return Err(LurieError::InvalidSystem(format!(
                    "{name} is {:?}, expected {shape:?} (n={n}, m={m}, p={p}, q={q})",
                    mat.shape()
                )));
            }
            if mat.as_slice().iter().any(|x| !x.is_finite()) {
                return Err(LurieError::InvalidSystem(format!(
                    "{name} has a non-finite entry"
                )));
            }
        }
        if let Some(s) = self.slopes.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
            return Err(LurieError::InvalidSystem(format!(
                "slope {s} is not a finite number ≥ 0"
            )));
        }
        Ok(d)
    }

    /// The linear system obtained with φ_i(z) = σ_i z (an admissible nonlinearity for
    /// σ_i ∈ [0, s_i]): (A + B_φ Σ C_z, B_u + B_φ Σ D_zu, C_y + D_yφ Σ C_z, D_yu + D_yφ Σ D_zu).
    pub(crate) fn linearised(&self, sigma: &[f64]) -> (Matrix, Matrix, Matrix, Matrix) {
        assert_eq!(sigma.len(), self.slopes.len(), "one slope per channel");
        let mut bs = self.b_phi.clone();
        let mut ds = self.d_yphi.clone();
        for (j, &s) in sigma.iter().enumerate() {
            for i in 0..bs.rows() {
                bs[(i, j)] *= s;
            }
            for i in 0..ds.rows() {
                ds[(i, j)] *= s;
            }
        }
        let add = |x: &Matrix, y: Matrix| {
            let mut r = x.clone();
            r.add_block(0, 0, &y);
            r
        };
        (
            add(&self.a, bs.matmul(&self.c_z)),
            add(&self.b_u, bs.matmul(&self.d_zu)),
            add(&self.c_y, ds.matmul(&self.c_z)),
            add(&self.d_yu, ds.matmul(&self.d_zu)),
        )
    }

    /// The output sequence for the input sequence `u` from ξ_0 = 0, with φ_i(z) = `phi(i, z)`.
    pub fn simulate(&self, u: &[Vec<f64>], phi: impl Fn(usize, f64) -> f64) -> Vec<Vec<f64>> {
        let LurieDims {
            states: n,
            outputs: p,
            channels: q,
            ..
        } = self.dims();
        let mut xi = vec![0.0; n];
        let mut out = Vec::with_capacity(u.len());
        for ut in u {
            let z = add(&mat_vec(&self.c_z, &xi), &mat_vec(&self.d_zu, ut));
            let ph: Vec<f64> = (0..q).map(|i| phi(i, z[i])).collect();
            let mut y = add(&mat_vec(&self.c_y, &xi), &mat_vec(&self.d_yu, ut));
            y = add(&y, &mat_vec(&self.d_yphi, &ph));
            debug_assert_eq!(y.len(), p);
            let mut next = add(&mat_vec(&self.a, &xi), &mat_vec(&self.b_u, ut));
            next = add(&next, &mat_vec(&self.b_phi, &ph));
            xi = next;
            out.push(y);
        }
        out
    }

    /// The rows of the increment equations in v = (Δξ, Δu, Δφ): Δξ⁺ = W v, Δy = C v,
    /// Δz = Z v, with W = [A B_u B_φ], C = [C_y D_yu D_yφ], Z = [C_z D_zu 0].
    pub(super) fn stacked(&self) -> (Matrix, Matrix, Matrix) {
        let LurieDims {
            states: n,
            outputs: p,
            channels: q,
            ..
        } = self.dims();
        let w = hcat(n, &[&self.a, &self.b_u, &self.b_phi]);
        let c = hcat(p, &[&self.c_y, &self.d_yu, &self.d_yphi]);
        let z = hcat(q, &[&self.c_z, &self.d_zu, &Matrix::zeros(q, q)]);
        (w, c, z)
    }
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}
