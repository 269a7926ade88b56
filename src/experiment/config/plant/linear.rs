//! `[plant] kind = "linear"`: x⁺ = A x + B u, y = C x with an integral base controller
//! v⁺ = v + (r + δ − C x), u = −K x − K_i v⁺ ([`crate::core::plant::linear`]).
//!
//! | `[plant]` key | default | |
//! |---|---|---|
//! | `A`, `B`, `C` | required | n × n, n × m, p × n, as lists of rows |
//! | `h` | 1 | duration of a step (s; labels time axes only) |
//! | `velocities` | `[]` | state components penalised by `loss.q_speed` |
//!
//! `[base_controller]`: `gains = "lqr"` (the default: discrete LQR on the augmented model of
//! (x, v), weights `Q` ((n + p) × (n + p), default I) and `R` (m × m, default I), each a
//! matrix or its diagonal), `"poles"` (`poles`: the n + p poles of the loop, for one input,
//! each a real number or `[re, im]`, complex ones in conjugate pairs) or `"explicit"` (`k_p` =
//! K, m × n, and `k_i` = K_i, m × p). Refused: mis-sized or non-finite matrices, an untrackable
//! C (rank [[A − I, B], [C, 0]] < n + p), a pair (A, B) that is not stabilisable (a mode of
//! A with |λ| ≥ 1 that no input reaches: no gains can help, so the error is A's and B's,
//! whatever the gains), a base loop that is not Schur stable.

use super::{Pole, RawBaseController, RawPlant, Weights, matrix, matrix_of};
use crate::core::linalg::Matrix;
use crate::core::plant::linear::design::check_trackable;
use crate::core::plant::{BuiltinPlant, LinearPlant, PlantError, PlantErrorKind};
use crate::experiment::config::diagnostics::{Checker, S, dflt};
use faer::c64;

/// (n, p) from the raw A and C, if they are usable.
pub(super) fn dims(plant: &RawPlant) -> Option<(usize, usize)> {
    let n = plant.a_matrix.as_ref().map(|a| a.get_ref().len())?;
    let p = plant.c_matrix.as_ref().map(|c| c.get_ref().len())?;
    (n > 0 && p > 0).then_some((n, p))
}

pub(super) fn resolve(plant: &mut RawPlant, base: &mut RawBaseController) {
    dflt(&mut plant.h, 1.0);
    dflt(&mut plant.velocities, Vec::new());
    let implied = if base.k_p.is_some() || base.k_i.is_some() {
        "explicit"
    } else if base.poles.is_some() {
        "poles"
    } else {
        "lqr"
    };
    dflt(&mut base.gains, implied.to_string());
    let inputs = plant
        .b_matrix
        .as_ref()
        .and_then(|b| b.get_ref().first().map(Vec::len));
    if base.gains.as_ref().is_some_and(|g| g.get_ref() == "lqr")
        && let (Some((n, p)), Some(m)) = (dims(plant), inputs)
    {
        dflt(&mut base.q, Weights::Diagonal(vec![1.0; n + p]));
        dflt(&mut base.r, Weights::Diagonal(vec![1.0; m]));
    }
}

/// A weight matrix from its diagonal or in full, `size` × `size`.
pub(super) fn weights(
    checker: &mut Checker,
    v: &S<Weights>,
    key: &str,
    size: usize,
) -> Option<Matrix> {
    let s = checker.get(v, key)?;
    match s.get_ref() {
        Weights::Diagonal(d) => {
            if d.len() != size || d.iter().any(|x| !x.is_finite()) {
                checker.push(
                    Some(s.span()),
                    key,
                    format!(
                        "has {} diagonal entries, expected {size} finite numbers (or a {size} × {size} matrix)",
                        d.len()
                    ),
                    None,
                );
                return None;
            }
            Some(Matrix::from_fn(
                size,
                size,
                |i, j| {
                    if i == j { d[i] } else { 0.0 }
                },
            ))
        }
        Weights::Full(rows) => matrix_of(
            checker,
            rows,
            Some(s.span()),
            key,
            (Some(size), Some(size)),
            "a symmetric weight matrix",
        ),
    }
}

/// The linear plant of `[plant]` with the base controller of `[base_controller]`, every
/// problem pushed to `checker`.
pub(super) fn validate(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
) -> Option<BuiltinPlant> {
    let h = checker.float(&plant.h, "plant.h", |x| x > 0.0, "a positive time step");
    let (a, b, c) = state_space(checker, plant);
    let n = a.as_ref().map(Matrix::rows);
    let velocities = velocities(checker, plant, n);
    let sys = System {
        a: a?,
        b: b?,
        c: c?,
        velocities,
    };
    if let Err(e) = check_trackable(&sys.a, &sys.b, &sys.c) {
        checker.push(
            plant.c_matrix.as_ref().map(|s| s.span()),
            "plant.C",
            e.message,
            Some("track fewer outputs, or outputs the inputs can hold at any constant value"),
        );
        return None;
    }
    if let Some(mode) = unstabilisable_mode(&sys.a, &sys.b) {
        let b_at = plant
            .b_matrix
            .as_ref()
            .map(|s| {
                let (line, col) =
                    super::super::diagnostics::line_col(&checker.text, s.span().start);
                format!(" (plant.B is at line {line}, column {col})")
            })
            .unwrap_or_default();
        let lambda = if mode.im.abs() <= 1e-12 * mode.norm() {
            format!("{:.6}", mode.re)
        } else {
            format!("{:.6} {:+.6}i", mode.re, mode.im)
        };
        checker.push(
            plant.a_matrix.as_ref().map(|s| s.span()),
            "plant.A",
            format!(
                "the pair (A, B) is not stabilisable: A has the eigenvalue λ = {lambda} (|λ| = {:.6} ≥ 1), a mode that no input of B reaches (rank [A − λI, B] < n), so no gains of any base controller can stabilise the loop{b_at}",
                mode.norm()
            ),
            Some("change plant.A or plant.B so that the inputs reach every mode of A with |λ| ≥ 1"),
        );
        return None;
    }
    let gains = checker.get(&base.gains, "base_controller.gains")?.clone();
    let built = match gains.get_ref().as_str() {
        "lqr" => lqr_design(checker, base, &sys),
        "poles" => pole_design(checker, base, &sys),
        "explicit" => explicit_gains(checker, base, &sys),
        other => {
            checker.push(
                Some(gains.span()),
                "base_controller.gains",
                format!(
                    "is {other:?}, expected \"lqr\", \"poles\" or \"explicit\" for a linear plant"
                ),
                None,
            );
            None
        }
    };
    built.map(|p| BuiltinPlant::Linear(p.with_time_step(if h.is_finite() { h } else { 1.0 })))
}

/// The checked matrices of a linear plant, and its penalised velocity components.
struct System {
    a: Matrix,
    b: Matrix,
    c: Matrix,
    velocities: Vec<usize>,
}

impl System {
    /// (n, m, p).
    fn dims(&self) -> (usize, usize, usize) {
        (self.a.rows(), self.b.cols(), self.c.rows())
    }
}

/// A (square), B (n rows) and C (n columns), each checked.
fn state_space(
    checker: &mut Checker,
    plant: &RawPlant,
) -> (Option<Matrix>, Option<Matrix>, Option<Matrix>) {
    let a = matrix(
        checker,
        &plant.a_matrix,
        "plant.A",
        (None, None),
        "the state matrix A (n × n)",
    );
    let a = a.filter(|a| {
        let square = a.rows() == a.cols();
        if !square {
            checker.push(
                plant.a_matrix.as_ref().map(|s| s.span()),
                "plant.A",
                format!(
                    "is {} × {}, expected a square n × n matrix",
                    a.rows(),
                    a.cols()
                ),
                None,
            );
        }
        square
    });
    let n = a.as_ref().map(Matrix::rows);
    let b = matrix(
        checker,
        &plant.b_matrix,
        "plant.B",
        (n, None),
        "the input matrix B (n × m, one row per state)",
    );
    let c = matrix(
        checker,
        &plant.c_matrix,
        "plant.C",
        (None, n),
        "the output matrix C (p × n, one column per state)",
    );
    (a, b, c)
}

/// `plant.velocities`: distinct state indices below n (when n is known).
fn velocities(checker: &mut Checker, plant: &RawPlant, n: Option<usize>) -> Vec<usize> {
    let velocities = checker
        .get(&plant.velocities, "plant.velocities")
        .map_or_else(Vec::new, |s| s.get_ref().clone());
    if let (Some(n), Some(s)) = (n, &plant.velocities) {
        let bad = velocities
            .iter()
            .enumerate()
            .find(|&(i, &j)| j >= n || velocities[..i].contains(&j));
        if let Some((_, &j)) = bad {
            checker.push(
                Some(s.span()),
                "plant.velocities",
                format!("lists state {j}: expected distinct state indices below n = {n}"),
                Some("the states (0-based) whose square the loss weighs with q_speed"),
            );
        }
    }
    velocities
}

/// A refused design, pointed at the key that caused it.
fn refuse(
    checker: &mut Checker,
    e: PlantError,
    key: &str,
    span: Option<std::ops::Range<usize>>,
    help: &str,
) -> Option<LinearPlant> {
    checker.push(span, key, e.message, Some(help));
    None
}

/// An eigenvalue λ of `a` with |λ| ≥ 1 that the inputs `b` do not reach (the Hautus test:
/// rank [A − λI, B] < n), if any: then (A, B) is not stabilisable and no gains are. `None`
/// also when the eigenvalues or singular values cannot be computed (the design reports it).
fn unstabilisable_mode(a: &Matrix, b: &Matrix) -> Option<c64> {
    use crate::core::plant::linear::design::RANK_TOL;
    let (n, m) = (a.rows(), b.cols());
    let eigenvalues = a.to_faer().eigenvalues().ok()?;
    eigenvalues.into_iter().find(|&lambda| {
        if lambda.norm() < 1.0 {
            return false;
        }
        let pbh = faer::Mat::<c64>::from_fn(n, n + m, |i, j| {
            if j < n {
                c64::new(a[(i, j)], 0.0) - if i == j { lambda } else { c64::new(0.0, 0.0) }
            } else {
                c64::new(b[(i, j - n)], 0.0)
            }
        });
        pbh.singular_values().is_ok_and(|s| {
            let top = s.first().copied().unwrap_or(0.0);
            s.iter().filter(|&&x| x > RANK_TOL * top).count() < n
        })
    })
}

/// `gains = "lqr"`: the discrete LQR of the augmented model with the weights Q and R.
fn lqr_design(
    checker: &mut Checker,
    base: &RawBaseController,
    sys: &System,
) -> Option<LinearPlant> {
    let (n, m, p) = sys.dims();
    let q = weights(checker, &base.q, "base_controller.Q", n + p);
    let r = weights(checker, &base.r, "base_controller.R", m);
    let (q, r) = (q?, r?);
    match LinearPlant::lqr(&sys.a, &sys.b, &sys.c, &q, &r, &sys.velocities) {
        Ok((plant, _)) => Some(plant),
        Err(e) => {
            let (key, span) = if e.message.starts_with('R') {
                ("base_controller.R", base.r.as_ref().map(|s| s.span()))
            } else {
                ("base_controller.Q", base.q.as_ref().map(|s| s.span()))
            };
            refuse(
                checker,
                e,
                key,
                span,
                "Q weighs (x, v) and must be symmetric positive semi-definite with a weight on every integrator; R symmetric positive definite",
            )
        }
    }
}

/// `gains = "poles"`: the n + p poles of the loop, placed for a single input.
fn pole_design(
    checker: &mut Checker,
    base: &RawBaseController,
    sys: &System,
) -> Option<LinearPlant> {
    let (n, m, p) = sys.dims();
    let s = checker.get(&base.poles, "base_controller.poles")?;
    let poles: Vec<c64> = s
        .get_ref()
        .iter()
        .map(|p| match *p {
            Pole::Real(re) => c64::new(re, 0.0),
            Pole::Complex([re, im]) => c64::new(re, im),
        })
        .collect();
    let sp = Some(s.span());
    if m != 1 || poles.len() != n + p {
        checker.push(
            sp,
            "base_controller.poles",
            if m != 1 {
                format!("pole placement needs a single input (m = 1), this plant has m = {m}")
            } else {
                format!(
                    "has {} poles, expected n + p = {} (the states and the integrators)",
                    poles.len(),
                    n + p
                )
            },
            Some(if m != 1 {
                "use gains = \"lqr\" for several inputs"
            } else {
                "one pole per state and per integrator"
            }),
        );
        return None;
    }
    if let Some(z) = poles
        .iter()
        .find(|z| !(z.re.is_finite() && z.im.is_finite() && z.norm() < 1.0))
    {
        checker.push(
            sp,
            "base_controller.poles",
            format!("pole {z} is not inside the unit circle: the base loop would not be stable"),
            Some("discrete-time poles: |z| < 1, e.g. exp(−h/τ) for a time constant τ"),
        );
        return None;
    }
    match LinearPlant::place(&sys.a, &sys.b, &sys.c, &poles, &sys.velocities) {
        Ok(plant) => Some(plant),
        Err(e) => refuse(
            checker,
            e,
            "base_controller.poles",
            sp,
            "real poles, or complex ones in conjugate pairs [re, im], [re, −im]",
        ),
    }
}

/// `gains = "explicit"`: K (`k_p`, m × n) and K_i (`k_i`, m × p) as given.
fn explicit_gains(
    checker: &mut Checker,
    base: &RawBaseController,
    sys: &System,
) -> Option<LinearPlant> {
    let (n, m, p) = sys.dims();
    let k = matrix(
        checker,
        &base.k_p,
        "base_controller.k_p",
        (Some(m), Some(n)),
        "the state feedback K (m × n)",
    );
    let k_i = matrix(
        checker,
        &base.k_i,
        "base_controller.k_i",
        (Some(m), Some(p)),
        "the integral gain K_i (m × p)",
    );
    let (k, k_i) = (k?, k_i?);
    match LinearPlant::new(&sys.a, &sys.b, &sys.c, &k, &k_i, &sys.velocities) {
        Ok(plant) => Some(plant),
        Err(e) => {
            let sp = base.k_p.as_ref().map(|s| s.span());
            let help = if e.kind == PlantErrorKind::Unstable {
                "choose K and K_i that make the loop Schur stable, or let rpb design them: gains = \"lqr\""
            } else {
                "u = −K x − K_i v⁺ with v⁺ = v + (r + δ − C x)"
            };
            refuse(checker, e, "base_controller.k_p", sp, help)
        }
    }
}
