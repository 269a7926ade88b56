//! The SDP of step 2 of [`super`], in clarabel's standard form min cᵀx s.t. s = b − A x ∈ K:
//! the variables are the upper triangle of P, λ and g (or the margin t); the cones are the
//! LMI block −L(x) ⪰ 0 (d × d), P ⪰ 0 (n × n) and λ ≥ 0, g ≥ 0 (or t ≥ −(γ² + 1)). PSD
//! constraints are in clarabel's scaled upper-triangular "svec" form, column by column,
//! off-diagonal entries times √2. The only file that calls the solver.

use super::{LurieDims, LurieError, LurieSystem};
use crate::core::linalg::Matrix;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

pub(super) enum Objective {
    /// min g s.t. L(P, λ, g) ⪯ 0, P ⪰ 0, λ ≥ 0.
    MinGammaSq,
    /// min t s.t. L(P, λ, γ²) ⪯ t I, P ⪰ 0, λ ≥ 0 (γ² fixed), t ≥ −(γ² + 1).
    MaxMargin { gamma_sq: f64 },
}

pub(super) struct SdpSolution {
    /// clarabel's status, as it names it.
    pub status: String,
    pub p: Matrix,
    pub lambda: Vec<f64>,
    /// g (first objective) or the fixed γ² (second).
    pub g: f64,
    pub iterations: u32,
    pub seconds: f64,
}

/// Solves the SDP for `sys` (already conditioned) and returns its point, whatever the
/// status, if it is finite: the f64 check, not the status, decides.
pub(super) fn solve_sdp(
    sys: &LurieSystem,
    objective: Objective,
) -> Result<SdpSolution, LurieError> {
    let layout = Layout::of(sys.dims());
    let mut problem = ConicProblem::default();
    push_lmi_block(sys, &layout, &objective, &mut problem);
    push_p_block(&layout, &mut problem);
    push_sign_block(&layout, &objective, &mut problem);
    let solution = run_clarabel(problem, &layout)?;
    Ok(read_solution(&solution, &layout, &objective))
}

/// Where each variable and constraint sits.
struct Layout {
    dims: LurieDims,
    /// d = n + m + q.
    d: usize,
    /// n(n + 1)/2 entries of P's upper triangle: variables 0..np.
    np: usize,
    /// The last variable, g or t (λ is np..np + q).
    last: usize,
    /// d(d + 1)/2 rows of the LMI block.
    lmi_rows: usize,
}

impl Layout {
    fn of(dims: LurieDims) -> Layout {
        let (n, q) = (dims.states, dims.channels);
        let d = dims.lmi_size();
        let np = n * (n + 1) / 2;
        Layout {
            dims,
            d,
            np,
            last: np + q,
            lmi_rows: d * (d + 1) / 2,
        }
    }

    /// The number of variables.
    fn variables(&self) -> usize {
        self.last + 1
    }
}

/// A, b and K as they are built, block of rows by block of rows.
#[derive(Default)]
struct ConicProblem {
    /// A as triplets (row, column, value).
    rows: Vec<usize>,
    cols: Vec<usize>,
    values: Vec<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    /// Rows so far.
    height: usize,
}

impl ConicProblem {
    fn push(&mut self, row: usize, col: usize, value: f64) {
        self.rows.push(row);
        self.cols.push(col);
        self.values.push(value);
    }

    /// Appends svec(M) (clarabel's scaled upper triangle: off-diagonal × √2) as column `col`
    /// of A, at rows `row0 + tri(i, j)`.
    fn push_svec(&mut self, m: &Matrix, row0: usize, col: usize) {
        let s2 = std::f64::consts::SQRT_2;
        for j in 0..m.cols() {
            for i in 0..=j {
                let v = m[(i, j)];
                if v != 0.0 {
                    self.push(row0 + tri(i, j), col, if i == j { v } else { s2 * v });
                }
            }
        }
    }
}

/// Index of (i, j), i ≤ j, in the column-wise upper triangle.
#[inline]
fn tri(i: usize, j: usize) -> usize {
    debug_assert!(i <= j);
    j * (j + 1) / 2 + i
}

fn svec(m: &Matrix) -> Vec<f64> {
    let s2 = std::f64::consts::SQRT_2;
    let mut out = vec![0.0; m.rows() * (m.rows() + 1) / 2];
    for j in 0..m.cols() {
        for i in 0..=j {
            out[tri(i, j)] = if i == j { m[(i, j)] } else { s2 * m[(i, j)] };
        }
    }
    out
}

/// Rows 0..d(d+1)/2: s = svec(−L(x)) = −svec(L0) − Σ x_k svec(L_k) ⇒ A_k = svec(L_k), with
/// L0 = Cᵀ C (− γ² on the input block when γ² is fixed) and one L_k per variable.
fn push_lmi_block(
    sys: &LurieSystem,
    layout: &Layout,
    objective: &Objective,
    problem: &mut ConicProblem,
) {
    let (w, c, z) = sys.stacked();
    push_p_columns(&w, layout, problem);
    push_multiplier_columns(sys, &z, layout, problem);
    let (n, m) = (layout.dims.states, layout.dims.inputs);
    let mut l0 = c.transpose().matmul(&c);
    let mut b = vec![0.0; layout.lmi_rows];
    match objective {
        // − g I_m on the input block.
        Objective::MinGammaSq => {
            for i in n..n + m {
                problem.push(tri(i, i), layout.last, -1.0);
            }
        }
        // − γ² I_m in L0, and − t I_d.
        Objective::MaxMargin { gamma_sq } => {
            for i in n..n + m {
                l0[(i, i)] -= gamma_sq;
            }
            for i in 0..layout.d {
                problem.push(tri(i, i), layout.last, -1.0);
            }
        }
    }
    for (bi, v) in b.iter_mut().zip(svec(&l0)) {
        *bi = -v;
    }
    problem.b = b;
    problem
        .cones
        .push(SupportedConeT::PSDTriangleConeT(layout.d));
    problem.height = layout.lmi_rows;
}

/// The columns of P's entries: L_ij = ∂L/∂P_ij = Wᵀ (e_i e_jᵀ + e_j e_iᵀ) W minus the same
/// on the ξ-block (once for i = j).
fn push_p_columns(w: &Matrix, layout: &Layout, problem: &mut ConicProblem) {
    let (n, d) = (layout.dims.states, layout.d);
    for j in 0..n {
        for i in 0..=j {
            let mut lk = Matrix::zeros(d, d);
            for a in 0..d {
                for b in 0..d {
                    lk[(a, b)] =
                        w[(i, a)] * w[(j, b)] + if i != j { w[(j, a)] * w[(i, b)] } else { 0.0 };
                }
            }
            lk[(i, j)] -= 1.0;
            if i != j {
                lk[(j, i)] -= 1.0;
            }
            problem.push_svec(&lk, 0, tri(i, j));
        }
    }
}

/// The columns of the multipliers: ∂L/∂λ_k = s_k (E_φkᵀ Z_k + Z_kᵀ E_φk) − 2 E_φkᵀ E_φk.
fn push_multiplier_columns(
    sys: &LurieSystem,
    z: &Matrix,
    layout: &Layout,
    problem: &mut ConicProblem,
) {
    let LurieDims {
        states: n,
        inputs: m,
        channels: q,
        ..
    } = layout.dims;
    let d = layout.d;
    for k in 0..q {
        let f = n + m + k;
        let mut lk = Matrix::zeros(d, d);
        for j in 0..d {
            let v = sys.slopes[k] * z[(k, j)];
            lk[(f, j)] += v;
            lk[(j, f)] += v;
        }
        lk[(f, f)] -= 2.0;
        problem.push_svec(&lk, 0, layout.np + k);
    }
}

/// P ⪰ 0: s = svec(P) = −A x (no rows without states).
fn push_p_block(layout: &Layout, problem: &mut ConicProblem) {
    let n = layout.dims.states;
    if n == 0 {
        return;
    }
    let row = problem.height;
    let s2 = std::f64::consts::SQRT_2;
    for j in 0..n {
        for i in 0..=j {
            problem.push(row + tri(i, j), tri(i, j), if i == j { -1.0 } else { -s2 });
        }
    }
    problem.b.extend(std::iter::repeat_n(0.0, layout.np));
    problem.height += layout.np;
    problem.cones.push(SupportedConeT::PSDTriangleConeT(n));
}

/// λ ≥ 0 and g ≥ 0 (or t ≥ −(γ² + 1)).
fn push_sign_block(layout: &Layout, objective: &Objective, problem: &mut ConicProblem) {
    let q = layout.dims.channels;
    let row = problem.height;
    for k in 0..q {
        problem.push(row + k, layout.np + k, -1.0);
    }
    problem.push(row + q, layout.last, -1.0);
    problem.b.extend(std::iter::repeat_n(0.0, q));
    problem.b.push(match objective {
        Objective::MinGammaSq => 0.0,
        Objective::MaxMargin { gamma_sq } => gamma_sq + 1.0,
    });
    problem.height += q + 1;
    problem.cones.push(SupportedConeT::NonnegativeConeT(q + 1));
}

/// What clarabel returned, when it is worth verifying.
struct RawSolution {
    status: String,
    x: Vec<f64>,
    iterations: u32,
    seconds: f64,
}

/// min x_last s.t. b − A x ∈ K. Any finite point is worth verifying (the check, not the
/// status, decides); only an infeasibility certificate or a callback stop ends the search.
fn run_clarabel(problem: ConicProblem, layout: &Layout) -> Result<RawSolution, LurieError> {
    let nx = layout.variables();
    let a = CscMatrix::new_from_triplets(
        problem.height,
        nx,
        problem.rows,
        problem.cols,
        problem.values,
    );
    let p_obj = CscMatrix::zeros((nx, nx));
    let mut cost = vec![0.0; nx];
    cost[layout.last] = 1.0;
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: 400,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p_obj, &cost, &a, &problem.b, &problem.cones, settings)
        .map_err(|e| LurieError::Solver(format!("clarabel setup: {e:?}")))?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(LurieError::Solver(format!(
                "clarabel: {:?}: no P ⪰ 0, λ ≥ 0, γ² satisfy the dissipation LMI (the \
                 S-procedure with a diagonal multiplier cannot certify this system)",
                sol.status
            )));
        }
        SolverStatus::DualInfeasible
        | SolverStatus::AlmostDualInfeasible
        | SolverStatus::Unsolved
        | SolverStatus::CallbackTerminated => {
            return Err(LurieError::Solver(format!("clarabel: {:?}", sol.status)));
        }
        _ => {}
    }
    if sol.x.iter().any(|x| !x.is_finite()) {
        return Err(LurieError::Solver(format!(
            "clarabel: {:?} with a non-finite point",
            sol.status
        )));
    }
    Ok(RawSolution {
        status: format!("{:?}", sol.status),
        x: sol.x.clone(),
        iterations: sol.iterations,
        seconds: sol.solve_time,
    })
}

/// P from its upper triangle, λ, and g (or the fixed γ²).
fn read_solution(sol: &RawSolution, layout: &Layout, objective: &Objective) -> SdpSolution {
    let (n, q, np) = (layout.dims.states, layout.dims.channels, layout.np);
    let mut p = Matrix::zeros(n, n);
    for j in 0..n {
        for i in 0..=j {
            p[(i, j)] = sol.x[tri(i, j)];
            p[(j, i)] = sol.x[tri(i, j)];
        }
    }
    SdpSolution {
        status: sol.status.clone(),
        p,
        lambda: sol.x[np..np + q].to_vec(),
        g: match objective {
            Objective::MinGammaSq => sol.x[layout.last],
            Objective::MaxMargin { gamma_sq } => *gamma_sq,
        },
        iterations: sol.iterations,
        seconds: sol.seconds,
    }
}
