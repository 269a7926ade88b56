//! The frequency response of a linear system and its H∞ norm by a frequency sweep: the
//! output scale of the SDP's conditioning ([`super::conditioning`]), and the sinusoids at a
//! linearisation's peak frequency that start the empirical searches of a plant's gain.

use super::LurieSystem;
use crate::core::linalg::Matrix;

/// The input a linearisation amplifies most in steady state: with slopes `sigma`
/// ([`LurieSystem::linearised`]), ω the frequency of its largest gain ([`hinf_norm_sweep`])
/// and v = v_r + i v_i the top right-singular vector of G(e^{iω}) (unit norm),
/// u_t = a (v_r cos ωt − v_i sin ωt) for t < `steps`. Returns (ω, the gain there, u); `None`
/// for a system without inputs or outputs, or a singular pencil.
pub fn peak_sinusoid(
    sys: &LurieSystem,
    sigma: &[f64],
    steps: usize,
    amplitude: f64,
) -> Option<(f64, f64, Vec<Vec<f64>>)> {
    let (a, b, c, d) = sys.linearised(sigma);
    let m = b.cols();
    if m == 0 || c.rows() == 0 {
        return None;
    }
    let (gain, omega) = hinf_norm_sweep(&a, &b, &c, &d, 2000);
    let (_, emb) = frequency_response(&a, &b, &c, &d, omega)?;
    let svd = emb.to_faer().thin_svd().ok()?;
    let v = svd.V();
    let u = (0..steps)
        .map(|t| {
            let (co, si) = ((omega * t as f64).cos(), (omega * t as f64).sin());
            (0..m)
                .map(|j| amplitude * (v[(j, 0)] * co - v[(m + j, 0)] * si))
                .collect()
        })
        .collect();
    Some((omega, gain, u))
}

/// σ_max(C (e^{iω} I − A)⁻¹ B + D), through the real embedding of the complex solve:
/// [[cI − A, −sI], [sI, cI − A]] [X_r; X_i] = [B; 0] (c = cos ω, s = sin ω), and
/// σ_max(G) = σ_max([[G_r, −G_i], [G_i, G_r]]). ∞ if the pencil is singular.
pub fn frequency_gain(a: &Matrix, b: &Matrix, c: &Matrix, d: &Matrix, omega: f64) -> f64 {
    frequency_response(a, b, c, d, omega).map_or(f64::INFINITY, |(g, _)| g)
}

/// σ_max at ω and the real embedding [[G_r, −G_i], [G_i, G_r]] (it maps [x_r; x_i] to the
/// real and imaginary parts of G (x_r + i x_i)); `None` if the pencil is singular.
pub fn frequency_response(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
    d: &Matrix,
    omega: f64,
) -> Option<(f64, Matrix)> {
    use faer::linalg::solvers::Solve;
    let (n, m, p) = (a.rows(), b.cols(), c.rows());
    if m == 0 || p == 0 {
        return Some((0.0, Matrix::zeros(2 * p, 2 * m)));
    }
    let (co, si) = (omega.cos(), omega.sin());
    let (gr, gi) = if n == 0 {
        (d.clone(), Matrix::zeros(p, m))
    } else {
        let mut big = faer::Mat::<f64>::zeros(2 * n, 2 * n);
        for i in 0..n {
            for j in 0..n {
                big[(i, j)] = -a[(i, j)];
                big[(n + i, n + j)] = -a[(i, j)];
            }
            big[(i, i)] += co;
            big[(n + i, n + i)] += co;
            big[(i, n + i)] = -si;
            big[(n + i, i)] = si;
        }
        let rhs = faer::Mat::from_fn(2 * n, m, |i, j| if i < n { b[(i, j)] } else { 0.0 });
        let x = big.partial_piv_lu().solve(rhs);
        if x.col_iter().any(|col| col.iter().any(|v| !v.is_finite())) {
            return None;
        }
        let xr = Matrix::from_fn(n, m, |i, j| x[(i, j)]);
        let xi = Matrix::from_fn(n, m, |i, j| x[(n + i, j)]);
        let mut gr = c.matmul(&xr);
        gr.add_block(0, 0, d);
        (gr, c.matmul(&xi))
    };
    let emb = Matrix::from_fn(2 * p, 2 * m, |i, j| {
        let (bi, bj) = (i / p, j / m);
        let (ii, jj) = (i % p, j % m);
        match (bi, bj) {
            (0, 0) | (1, 1) => gr[(ii, jj)],
            (0, 1) => -gi[(ii, jj)],
            _ => gi[(ii, jj)],
        }
    });
    let s = emb.to_faer().singular_values().ok()?;
    let g = s.first().copied().unwrap_or(0.0);
    g.is_finite().then_some((g, emb))
}

/// The largest singular value of C (e^{iω} I − A)⁻¹ B + D over ω ∈ [0, π], and the ω where
/// it is attained: a grid of `points` frequencies (half uniform, half logarithmic from
/// 1e-5) refined by golden-section search around the five best local maxima. A lower bound
/// on the H∞ norm (up to rounding) that converges to it for a stable A; ∞ if A has an
/// eigenvalue on the unit circle at a grid point.
pub fn hinf_norm_sweep(
    a: &Matrix,
    b: &Matrix,
    c: &Matrix,
    d: &Matrix,
    points: usize,
) -> (f64, f64) {
    let grid = frequency_grid(points);
    let f = |w: f64| frequency_gain(a, b, c, d, w);
    let vals: Vec<f64> = grid.iter().map(|&w| f(w)).collect();
    let mut best = (f64::NEG_INFINITY, 0.0);
    for (&w, &v) in grid.iter().zip(&vals) {
        if v > best.0 {
            best = (v, w);
        }
    }
    if !best.0.is_finite() {
        return best;
    }
    // Local maxima of the grid, best first.
    let mut peaks: Vec<usize> = (0..grid.len())
        .filter(|&k| {
            (k == 0 || vals[k] >= vals[k - 1]) && (k + 1 == grid.len() || vals[k] >= vals[k + 1])
        })
        .collect();
    peaks.sort_by(|&x, &y| vals[y].total_cmp(&vals[x]));
    for &k in peaks.iter().take(5) {
        let bracket = (grid[k.saturating_sub(1)], grid[(k + 1).min(grid.len() - 1)]);
        for (v, w) in golden_section_max(&f, bracket) {
            if v > best.0 {
                best = (v, w);
            }
        }
    }
    best
}

/// `points` frequencies in [0, π] (at least 8), sorted: half uniform, half logarithmic
/// from 1e-5.
fn frequency_grid(points: usize) -> Vec<f64> {
    let points = points.max(8);
    let pi = std::f64::consts::PI;
    let half = points / 2;
    let mut grid: Vec<f64> = (0..half)
        .map(|k| pi * k as f64 / (half - 1) as f64)
        .chain((0..points - half).map(|k| {
            let t = k as f64 / (points - half - 1) as f64;
            1e-5 * (pi / 1e-5).powf(t)
        }))
        .collect();
    grid.sort_by(|x, y| x.total_cmp(y));
    grid.dedup();
    grid
}

/// Golden-section search for a maximum of `f` in the bracket (lo, hi), at most 80 steps
/// or down to a relative width of 1e-15: its two last interior points, (f(x), x).
fn golden_section_max(f: &impl Fn(f64) -> f64, (mut lo, mut hi): (f64, f64)) -> [(f64, f64); 2] {
    let gr = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - gr * (hi - lo);
    let mut x2 = lo + gr * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..80 {
        if hi - lo <= 1e-15 * hi.max(1e-300) {
            break;
        }
        if f1 >= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - gr * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + gr * (hi - lo);
            f2 = f(x2);
        }
    }
    [(f1, x1), (f2, x2)]
}
