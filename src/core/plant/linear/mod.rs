//! Linear plants x⁺ = A x + B u with an integral base controller on the outputs y = C x.
//!
//! The model (n states, m inputs, p tracked outputs, any sizes), in the reference-governor form
//! of the paper's robots (the rPB offset δ shifts the reference):
//!   v⁺ = v + (r + δ − C x),   u = −K x − K_i v⁺,   x⁺ = A x + B u      (v, r, δ ∈ Rᵖ),
//! plus the disturbance w on x⁺ (added by the closed loop, not here). The base loop as
//! simulated, on z = (x, v), is z⁺ = M z + [−B K_i; I] (r + δ) with
//!   M = [[A − B K + B K_i C, −B K_i], [−C, I]]
//! (substitute v⁺ = v − C x + r + δ into u). A constant reference is tracked with zero
//! steady-state error whenever M is Schur stable: at a fixed point v⁺ = v, so C x = r + δ.
//!
//! Design. Write the loop with the *current* integrator: u = −K_x x − K_v v − K_v (r + δ) with
//! K_x = K − K_i C, K_v = K_i. Then z⁺ = (A_aug − B_aug [K_x K_v]) z + … for the augmented
//! model A_aug = [[A, 0], [−C, I]], B_aug = [B; 0] ([`design::augmented_model`]), so a state
//! feedback K_aug = [K_x K_v] designed on (A_aug, B_aug) — by LQR ([`design::solve_dare`]) or, for
//! m = 1, by Ackermann's formula ([`design::ackermann`]) — is turned into the simulated gains by
//! K = K_x + K_v C, K_i = K_v ([`design::gains_from_augmented`]), and the loop as simulated has
//! exactly the closed-loop matrix A_aug − B_aug K_aug: the designed poles, or the LQR
//! optimum for the cost Σ zₜᵀ Q zₜ + uₜᵀ R uₜ with zₜ = (xₜ, vₜ). This is the
//! `PolePlacement::ClosedLoop` convention of the robots ([`crate::core::plant::robots::poles`]).
//!
//! Checks ([`LinearPlant::new`], refused with a [`PlantError`]): sizes; finite entries;
//! trackability, rank [[A − I, B], [C, 0]] = n + p (otherwise some constant reference has no
//! equilibrium with C x = r: a transmission zero at z = 1, or fewer inputs than outputs);
//! Schur stability of M (spectral radius < 1, faer's eigenvalues).
//!
//! Outputs. When C selects components of x (its rows are rows of the identity),
//! [`Plant::tracked`] lists them, and the default [`Plant::output`] (a gather) is exact. For a
//! general C, [`Plant::tracked`] is empty and [`Plant::output`] / [`Plant::output_vjp`] give
//! y = C x and its VJP: a closed loop must use those for the tracking error e = r − y.
//!
//! Model mismatch: the named parameters are the entries of A and B, `"A[i][j]"` and
//! `"B[i][j]"` ([`LinearPlant::parameter_names`]); a changed plant keeps C and the gains.

pub mod design;
#[cfg(test)]
mod tests;

use super::Plant;
use super::error::{PlantError, PlantErrorKind};
use crate::core::linalg::{Matrix, gemv_cm, gemv_cm_set, gemv_rm_t, spectral_radius};
use design::{
    DareSolution, ackermann, augmented_model, check_trackable, closed_loop_matrix,
    gains_from_augmented, solve_dare,
};
use faer::c64;

fn err(kind: PlantErrorKind, message: impl Into<String>) -> PlantError {
    PlantError::new(kind, message)
}

/// A linear plant with its integral base controller (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct LinearPlant {
    a: Matrix,
    b: Matrix,
    c: Matrix,
    k: Matrix,
    k_i: Matrix,
    /// The components C selects, or empty when C is not a selection.
    tracked: Vec<usize>,
    velocities: Vec<usize>,
    /// Spectral radius of the closed-loop matrix M of (x, v).
    radius: f64,
    /// Duration of one step in seconds (1 unless given: it only labels time axes).
    h: f64,
    /// Hot path: x⁺ = (A − B K) x + (−B K_i) v⁺, column- and row-major.
    acl_cm: Vec<f64>,
    acl_rm: Vec<f64>,
    nbki_cm: Vec<f64>,
    nbki_rm: Vec<f64>,
    /// C, column- and row-major.
    c_cm: Vec<f64>,
    c_rm: Vec<f64>,
}

impl LinearPlant {
    /// A plant with explicit gains: A (n × n), B (n × m), C (p × n), K (m × n), K_i (m × p);
    /// `velocities` lists the components of x penalised by the loss's speed term (may be
    /// empty). Refused unless the sizes fit, every entry is finite, C is trackable and the
    /// base loop is Schur stable.
    pub fn new(
        a: &Matrix,
        b: &Matrix,
        c: &Matrix,
        k: &Matrix,
        k_i: &Matrix,
        velocities: &[usize],
    ) -> Result<Self, PlantError> {
        let (n, m, p) = check_plant_shapes(a, b, c)?;
        if k.shape() != (m, n) {
            return Err(err(
                PlantErrorKind::Shape,
                format!(
                    "K is {} × {} but must be m × n = {m} × {n} (inputs × states)",
                    k.rows(),
                    k.cols()
                ),
            ));
        }
        if k_i.shape() != (m, p) {
            return Err(err(
                PlantErrorKind::Shape,
                format!(
                    "K_i is {} × {} but must be m × p = {m} × {p} (inputs × tracked outputs)",
                    k_i.rows(),
                    k_i.cols()
                ),
            ));
        }
        check_finite("K", k)?;
        check_finite("K_i", k_i)?;
        for (i, &j) in velocities.iter().enumerate() {
            if j >= n {
                return Err(err(
                    PlantErrorKind::Shape,
                    format!("velocity component {j} is out of range: the plant has n = {n} states"),
                ));
            }
            if velocities[..i].contains(&j) {
                return Err(err(
                    PlantErrorKind::Shape,
                    format!("velocity component {j} is listed twice"),
                ));
            }
        }
        check_trackable(a, b, c)?;
        let plant = Self::build(a, b, c, k, k_i, velocities);
        plant.check_stable()?;
        Ok(plant)
    }

    /// The plant without any check (the sizes must fit): what [`Self::new`] returns once its
    /// checks pass, and the perturbed plants of a plant family ([`Self::with_entries`]).
    fn build(
        a: &Matrix,
        b: &Matrix,
        c: &Matrix,
        k: &Matrix,
        k_i: &Matrix,
        velocities: &[usize],
    ) -> Self {
        let n = a.rows();
        let radius =
            spectral_radius(&closed_loop_matrix(a, b, c, k, k_i)).map_or(f64::NAN, |r| r.0);
        // A − B K and −B K_i.
        let bk = b.matmul(k);
        let acl = Matrix::from_fn(n, n, |i, j| a[(i, j)] - bk[(i, j)]);
        let mut nbki = b.matmul(k_i);
        nbki.scale(-1.0);
        Self {
            a: a.clone(),
            b: b.clone(),
            c: c.clone(),
            k: k.clone(),
            k_i: k_i.clone(),
            tracked: selected_components(c).unwrap_or_default(),
            velocities: velocities.to_vec(),
            radius,
            h: 1.0,
            acl_cm: acl.col_major(),
            acl_rm: acl.as_slice().to_vec(),
            nbki_cm: nbki.col_major(),
            nbki_rm: nbki.as_slice().to_vec(),
            c_cm: c.col_major(),
            c_rm: c.as_slice().to_vec(),
        }
    }

    /// Refuses a base loop that is not Schur stable, with its spectral radius and the
    /// eigenvalue of that modulus.
    pub(crate) fn check_stable(&self) -> Result<(), PlantError> {
        let (radius, worst) = spectral_radius(&self.closed_loop())?;
        if radius.is_nan() || radius >= 1.0 {
            return Err(err(
                PlantErrorKind::Unstable,
                format!(
                    "the base loop is not Schur stable: the closed-loop matrix of (x, v), \
                     [[A − B K + B K_i C, −B K_i], [−C, I]], has spectral radius {radius:.6} ≥ 1 \
                     (eigenvalue {:.6} {:+.6}i)",
                    worst.re, worst.im
                ),
            ));
        }
        Ok(())
    }

    /// Gains by discrete LQR on the augmented model (A_aug, B_aug) of the loop as simulated,
    /// for the cost Σ zᵀ Q z + uᵀ R u, z = (x, v): Q is (n + p) × (n + p) symmetric positive
    /// semi-definite, R is m × m symmetric positive definite. Also returns the DARE solution
    /// (with its residual).
    pub fn lqr(
        a: &Matrix,
        b: &Matrix,
        c: &Matrix,
        q: &Matrix,
        r: &Matrix,
        velocities: &[usize],
    ) -> Result<(Self, DareSolution), PlantError> {
        check_plant_shapes(a, b, c)?;
        check_trackable(a, b, c)?;
        let (a_aug, b_aug) = augmented_model(a, b, c);
        let sol = solve_dare(&a_aug, &b_aug, q, r)?;
        let (k, k_i) = gains_from_augmented(&sol.gain, c);
        let plant = Self::new(a, b, c, &k, &k_i, velocities).map_err(|e| {
            if e.kind == PlantErrorKind::Unstable {
                err(
                    PlantErrorKind::Design,
                    format!(
                        "the LQR gains do not stabilise the loop ({}); is (A_aug, Q) detectable?",
                        e.message
                    ),
                )
            } else {
                e
            }
        })?;
        Ok((plant, sol))
    }

    /// Gains by pole placement (Ackermann's formula) on the augmented model, for a single
    /// input (m = 1, hence p = 1 for a trackable C): `poles` are the n + 1 eigenvalues of the
    /// loop as simulated, real or in complex-conjugate pairs, inside the unit circle.
    pub fn place(
        a: &Matrix,
        b: &Matrix,
        c: &Matrix,
        poles: &[c64],
        velocities: &[usize],
    ) -> Result<Self, PlantError> {
        let (n, m, p) = check_plant_shapes(a, b, c)?;
        if m != 1 {
            return Err(err(
                PlantErrorKind::Design,
                format!(
                    "pole placement needs a single input (m = 1), this plant has m = {m}: use LQR"
                ),
            ));
        }
        check_trackable(a, b, c)?;
        if poles.len() != n + p {
            return Err(err(
                PlantErrorKind::Design,
                format!(
                    "pole placement needs n + p = {} poles (states and integrators), got {}",
                    n + p,
                    poles.len()
                ),
            ));
        }
        let (a_aug, b_aug) = augmented_model(a, b, c);
        let gain = ackermann(&a_aug, b_aug.as_slice(), poles)?;
        let (k, k_i) = gains_from_augmented(&Matrix::from_row_major(1, n + p, gain), c);
        Self::new(a, b, c, &k, &k_i, velocities)
    }

    /// (n, m, p): states, inputs, tracked outputs.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.a.rows(), self.b.cols(), self.c.rows())
    }

    pub fn a(&self) -> &Matrix {
        &self.a
    }

    pub fn b(&self) -> &Matrix {
        &self.b
    }

    pub fn c(&self) -> &Matrix {
        &self.c
    }

    pub fn k(&self) -> &Matrix {
        &self.k
    }

    pub fn k_i(&self) -> &Matrix {
        &self.k_i
    }

    /// The closed-loop matrix M of (x, v) as simulated.
    pub fn closed_loop(&self) -> Matrix {
        closed_loop_matrix(&self.a, &self.b, &self.c, &self.k, &self.k_i)
    }

    /// The spectral radius of [`Self::closed_loop`] (< 1).
    pub fn spectral_radius(&self) -> f64 {
        self.radius
    }

    /// Whether C selects components of x (then [`Plant::tracked`] lists them).
    pub fn output_is_selection(&self) -> bool {
        !self.tracked.is_empty()
    }

    /// The named parameters: `"A[i][j]"` (row-major), then `"B[i][j]"`.
    pub(crate) fn parameter_names(&self) -> Vec<String> {
        let (n, m, _) = self.dims();
        let mut names = Vec::with_capacity(n * (n + m));
        for i in 0..n {
            for j in 0..n {
                names.push(format!("A[{i}][{j}]"));
            }
        }
        for i in 0..n {
            for j in 0..m {
                names.push(format!("B[{i}][{j}]"));
            }
        }
        names
    }

    /// The entry of A or B called `name` (`"A[0][1]"`), if there is one.
    pub fn parameter(&self, name: &str) -> Option<f64> {
        let (which, i, j) = parse_entry(name)?;
        let m = if which == 'A' { &self.a } else { &self.b };
        (i < m.rows() && j < m.cols()).then(|| m[(i, j)])
    }

    /// The same base controller with some entries of A and B replaced, without re-checking
    /// the loop ([`Self::check_stable`] does); names that are not entries are ignored.
    pub(crate) fn with_entries(&self, values: &[(&str, f64)]) -> Self {
        let (mut a, mut b) = (self.a.clone(), self.b.clone());
        for &(name, value) in values {
            if let Some((which, i, j)) = parse_entry(name) {
                let m = if which == 'A' { &mut a } else { &mut b };
                if i < m.rows() && j < m.cols() {
                    m[(i, j)] = value;
                }
            }
        }
        Self::build(&a, &b, &self.c, &self.k, &self.k_i, &self.velocities).with_time_step(self.h)
    }

    /// The same plant with the duration of one step set to `h` seconds (for time axes and
    /// settling times; the dynamics are the matrices' alone).
    pub(crate) fn with_time_step(mut self, h: f64) -> Self {
        self.h = h;
        self
    }

    /// Duration of one step, in seconds.
    pub fn time_step(&self) -> f64 {
        self.h
    }
}

/// Sizes and finiteness of (A, B, C); returns (n, m, p).
fn check_plant_shapes(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
) -> Result<(usize, usize, usize), PlantError> {
    let n = a.rows();
    if n == 0 || a.cols() != n {
        return Err(err(
            PlantErrorKind::Shape,
            format!(
                "A is {} × {} but must be square and non-empty (n × n)",
                a.rows(),
                a.cols()
            ),
        ));
    }
    if b.rows() != n || b.cols() == 0 {
        return Err(err(
            PlantErrorKind::Shape,
            format!(
                "B is {} × {} but must be n × m = {n} × m with m ≥ 1 (A is {n} × {n})",
                b.rows(),
                b.cols()
            ),
        ));
    }
    if c.cols() != n || c.rows() == 0 {
        return Err(err(
            PlantErrorKind::Shape,
            format!(
                "C is {} × {} but must be p × n = p × {n} with p ≥ 1 (A is {n} × {n})",
                c.rows(),
                c.cols()
            ),
        ));
    }
    check_finite("A", a)?;
    check_finite("B", b)?;
    check_finite("C", c)?;
    Ok((n, b.cols(), c.rows()))
}

fn check_finite(name: &str, m: &Matrix) -> Result<(), PlantError> {
    for i in 0..m.rows() {
        for j in 0..m.cols() {
            if !m[(i, j)].is_finite() {
                return Err(err(
                    PlantErrorKind::NonFinite,
                    format!("{name}[{i}][{j}] is not finite ({})", m[(i, j)]),
                ));
            }
        }
    }
    Ok(())
}

/// The components of x that C selects (each row a row of the identity), if it does.
fn selected_components(c: &Matrix) -> Option<Vec<usize>> {
    (0..c.rows())
        .map(|i| {
            let row = c.row(i);
            let ones: Vec<usize> = (0..row.len()).filter(|&j| row[j] == 1.0).collect();
            (ones.len() == 1 && row.iter().filter(|&&x| x != 0.0).count() == 1).then(|| ones[0])
        })
        .collect()
}

/// Relative threshold on singular values below which a matrix is taken as rank-deficient.
/// Scratch of length `len` without allocation up to 32.
const STACK: usize = 32;

impl Plant for LinearPlant {
    fn state_dim(&self) -> usize {
        self.a.rows()
    }

    fn controller_dim(&self) -> usize {
        self.c.rows()
    }

    fn reference_dim(&self) -> usize {
        self.c.rows()
    }

    /// The components C selects; empty when C is not a selection (use [`Plant::output`]).
    fn tracked(&self) -> &[usize] {
        &self.tracked
    }

    fn velocities(&self) -> &[usize] {
        &self.velocities
    }

    fn output(&self, x: &[f64], y: &mut [f64]) {
        gemv_cm_set(y, &self.c_cm, x);
    }

    fn output_vjp(&self, _x: &[f64], gy: &[f64], gx: &mut [f64]) {
        gemv_rm_t(gx, &self.c_rm, gy);
    }

    /// u = −K x − K_i v⁺, v⁺ = v + (r + δ − C x): what the step's x⁺ = A x + B u applies.
    fn input_dim(&self) -> usize {
        self.k.rows()
    }

    fn input(&self, x: &[f64], v: &[f64], delta: &[f64], r: &[f64], u: &mut [f64]) {
        let p = self.c.rows();
        let mut y = vec![0.0; p];
        gemv_cm_set(&mut y, &self.c_cm, x);
        let v_next: Vec<f64> = (0..p).map(|i| v[i] + (r[i] + delta[i] - y[i])).collect();
        for (j, uj) in u.iter_mut().enumerate().take(self.k.rows()) {
            let kx: f64 = (0..x.len()).map(|l| self.k[(j, l)] * x[l]).sum();
            let kv: f64 = (0..p).map(|l| self.k_i[(j, l)] * v_next[l]).sum();
            *uj = -kx - kv;
        }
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
        // v⁺ = v + (r + δ − C x)
        gemv_cm_set(v_next, &self.c_cm, x);
        for i in 0..v_next.len() {
            v_next[i] = v[i] + (r[i] + delta[i] - v_next[i]);
        }
        // x⁺ = (A − B K) x − B K_i v⁺
        gemv_cm_set(x_next, &self.acl_cm, x);
        gemv_cm(x_next, &self.nbki_cm, v_next);
    }

    #[inline]
    fn step_vjp(
        &self,
        _x: &[f64],
        _v: &[f64],
        _delta: &[f64],
        _r: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        let p = gv_next.len();
        let mut stack = [0.0; STACK];
        let mut heap = Vec::new();
        let gv_total: &mut [f64] = if p <= STACK {
            &mut stack[..p]
        } else {
            heap.resize(p, 0.0);
            &mut heap
        };
        // Cotangent of v⁺: its own plus that through x⁺ (−B K_i)ᵀ gx⁺.
        gv_total.copy_from_slice(gv_next);
        gemv_rm_t(gv_total, &self.nbki_rm, gx_next);
        // x enters x⁺ through A − B K and v⁺ through −C.
        gemv_rm_t(gx, &self.acl_rm, gx_next);
        for i in 0..p {
            gv[i] += gv_total[i];
            gdelta[i] += gv_total[i];
            gv_total[i] = -gv_total[i];
        }
        gemv_rm_t(gx, &self.c_rm, gv_total);
    }
}

fn parse_entry(name: &str) -> Option<(char, usize, usize)> {
    let which = name.chars().next()?;
    if which != 'A' && which != 'B' {
        return None;
    }
    let rest = name[1..].strip_prefix('[')?.strip_suffix(']')?;
    let (i, j) = rest.split_once("][")?;
    Some((which, i.parse().ok()?, j.parse().ok()?))
}
