//! Bounded least squares: `min ‖A w − b‖²` subject to `lo ≤ w ≤ hi`, the one weight
//! solver every method and the evaluation use (docs/baselines.md, "Blending weights").
//!
//! The problem is reduced to the box-constrained quadratic program
//! `min ½ wᵀ H w − gᵀ w` with `H = AᵀA` (n × n) and `g = Aᵀb`, so the work per solve is
//! independent of the number of rows once `H` is formed (n = 55, m ≈ 28k for the face
//! region). It is solved by a primal active-set method in the style of Lawson–Hanson's
//! NNLS and Stark–Parker's BVLS: every variable is at its lower bound, at its upper bound
//! or free; the free ones are solved exactly with the others fixed, a step that would
//! leave the box stops at the first bound it meets (that variable becomes bound), and
//! when the free subproblem is solved inside the box the bound variable whose gradient
//! most violates the KKT conditions is freed. It stops when the KKT conditions hold to a
//! relative tolerance; it is exact (finite) for a positive definite `H`.

use crate::FitError;

/// Which side of the box a variable is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Lower,
    Upper,
    Free,
}

/// The solution of a box-constrained problem.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxSolution {
    pub x: Vec<f64>,
    /// Active-set changes (variables freed plus variables bound) until convergence.
    pub iterations: usize,
    /// The largest KKT violation left, relative to the problem's scale (≤ tolerance).
    pub kkt_violation: f64,
}

/// Options of [`solve_box_qp`].
#[derive(Clone, Copy, Debug)]
pub struct BoxOptions {
    /// Relative KKT tolerance: a bound variable is freed only when its gradient exceeds
    /// `tolerance · (max |g| + max diag H · max |bound|)`.
    pub tolerance: f64,
    /// Active-set changes before giving up (the result is then the best feasible point).
    pub max_iterations: usize,
}

impl Default for BoxOptions {
    fn default() -> Self {
        BoxOptions { tolerance: 1e-12, max_iterations: 1000 }
    }
}

/// `H = AᵀA` (n × n, column-major) and `g = Aᵀb` of a column-major `m × n` matrix.
pub fn normal_equations(a: &[f64], rows: usize, cols: usize, b: &[f64]) -> (Vec<f64>, Vec<f64>) {
    assert_eq!(a.len(), rows * cols, "A is not {rows} × {cols}");
    assert_eq!(b.len(), rows, "b has {} entries, A has {rows} rows", b.len());
    let am = faer::MatRef::from_column_major_slice(a, rows, cols);
    let h = am.transpose() * am;
    let mut hv = vec![0.0; cols * cols];
    for j in 0..cols {
        for i in 0..cols {
            hv[j * cols + i] = h[(i, j)];
        }
    }
    (hv, at_b(a, rows, cols, b))
}

/// `Aᵀb` of a column-major `m × n` matrix.
pub fn at_b(a: &[f64], rows: usize, cols: usize, b: &[f64]) -> Vec<f64> {
    (0..cols).map(|j| a[j * rows..(j + 1) * rows].iter().zip(b).map(|(x, y)| x * y).sum()).collect()
}

/// `min ‖A w − b‖²` subject to `lo ≤ w ≤ hi` (every weight), `A` column-major `m × n`.
pub fn bounded_least_squares(a: &[f64], rows: usize, cols: usize, b: &[f64], lo: f64, hi: f64) -> Result<Vec<f64>, FitError> {
    let (h, g) = normal_equations(a, rows, cols, b);
    Ok(solve_box_qp(&h, &g, &vec![lo; cols], &vec![hi; cols], None, &BoxOptions::default())?.x)
}

/// `min ½ xᵀ H x − gᵀ x` subject to `lo ≤ x ≤ hi`, `H` symmetric positive semi-definite
/// (n × n, column-major). `start`, if given, is projected onto the box and used as the
/// first point (a warm start).
pub fn solve_box_qp(
    h: &[f64],
    g: &[f64],
    lo: &[f64],
    hi: &[f64],
    start: Option<&[f64]>,
    options: &BoxOptions,
) -> Result<BoxSolution, FitError> {
    let n = g.len();
    if h.len() != n * n || lo.len() != n || hi.len() != n || start.is_some_and(|s| s.len() != n) {
        return Err(FitError::Dimension(format!(
            "box QP: H has {} entries, g {n}, lo {}, hi {} (need n² = {}, n, n, n)",
            h.len(),
            lo.len(),
            hi.len(),
            n * n
        )));
    }
    if let Some(j) = (0..n).find(|&j| lo[j].is_nan() || hi[j].is_nan() || lo[j] > hi[j]) {
        return Err(FitError::Dimension(format!("box QP: bound {j} is empty ({} > {})", lo[j], hi[j])));
    }
    if h.iter().chain(g).any(|v| !v.is_finite()) {
        return Err(FitError::NotFinite("box QP: H or g"));
    }
    if n == 0 {
        return Ok(BoxSolution { x: Vec::new(), iterations: 0, kkt_violation: 0.0 });
    }
    let max_diag = (0..n).map(|j| h[j * n + j]).fold(0.0f64, f64::max);
    let max_bound = lo.iter().chain(hi).map(|v| v.abs()).fold(0.0f64, f64::max);
    let scale = g.iter().map(|v| v.abs()).fold(0.0f64, f64::max) + max_diag * max_bound.max(1.0);
    let tol = options.tolerance * scale.max(f64::MIN_POSITIVE);
    // A tiny ridge keeps the free subproblem solvable when H is singular (zero columns,
    // e.g. the pupil dilations on the face region); it moves the answer by ~1e-13.
    let ridge = 1e-13 * max_diag.max(f64::MIN_POSITIVE);

    let mut x = vec![0.0; n];
    let mut state = vec![State::Lower; n];
    for j in 0..n {
        let v = start.map_or(lo[j], |s| s[j].clamp(lo[j], hi[j]));
        x[j] = v;
        state[j] = if v <= lo[j] {
            State::Lower
        } else if v >= hi[j] {
            State::Upper
        } else {
            State::Free
        };
        if lo[j] == hi[j] {
            state[j] = State::Lower;
        }
    }

    let mut iterations = 0;
    let mut chol = DenseCholesky::with_capacity(n);
    // A variable freed and at once bound again without any progress (possible only by
    // rounding, when H is near singular) is held back from pricing until a step makes
    // progress; this rules out cycling.
    let mut tabu = vec![false; n];
    let mut just_freed: Option<usize> = None;
    loop {
        // Inner loop: minimize over the free variables, staying in the box.
        loop {
            let free: Vec<usize> = (0..n).filter(|&j| state[j] == State::Free).collect();
            if free.is_empty() {
                break;
            }
            let z = solve_free(h, g, &x, &free, n, ridge, &mut chol)?;
            // The step towards z, clipped at the first bound it crosses.
            let mut alpha = 1.0f64;
            let mut blocking = None;
            for (k, &j) in free.iter().enumerate() {
                let d = z[k] - x[j];
                let a = if z[k] < lo[j] && d < 0.0 {
                    (lo[j] - x[j]) / d
                } else if z[k] > hi[j] && d > 0.0 {
                    (hi[j] - x[j]) / d
                } else {
                    continue;
                };
                if blocking.is_none() || a < alpha {
                    alpha = a;
                    blocking = Some(k);
                }
            }
            let Some(blocking) = blocking else {
                for (k, &j) in free.iter().enumerate() {
                    x[j] = z[k];
                }
                tabu.iter_mut().for_each(|t| *t = false);
                break;
            };
            let alpha = alpha.clamp(0.0, 1.0);
            for (k, &j) in free.iter().enumerate() {
                x[j] += alpha * (z[k] - x[j]);
            }
            if alpha > 0.0 {
                tabu.iter_mut().for_each(|t| *t = false);
            } else if let Some(j) = just_freed {
                tabu[j] = true;
            }
            just_freed = None;
            // Bind the blocking variable, and any other that reached a bound by rounding.
            for (k, &j) in free.iter().enumerate() {
                if k == blocking {
                    if z[k] < lo[j] {
                        x[j] = lo[j];
                        state[j] = State::Lower;
                    } else {
                        x[j] = hi[j];
                        state[j] = State::Upper;
                    }
                    iterations += 1;
                } else if x[j] <= lo[j] {
                    x[j] = lo[j];
                    state[j] = State::Lower;
                    iterations += 1;
                } else if x[j] >= hi[j] {
                    x[j] = hi[j];
                    state[j] = State::Upper;
                    iterations += 1;
                }
            }
            if iterations > options.max_iterations {
                break;
            }
        }

        // Pricing: the negative gradient w = g − Hx; a bound variable violates the KKT
        // conditions when w points into the box.
        let w = neg_gradient(h, g, &x, n);
        let mut best = None;
        let mut best_v = tol;
        let mut violation = 0.0f64;
        for j in 0..n {
            let v = match state[j] {
                State::Lower if lo[j] < hi[j] => w[j],
                State::Upper if lo[j] < hi[j] => -w[j],
                _ => 0.0,
            };
            violation = violation.max(v);
            if v > best_v && !tabu[j] {
                best_v = v;
                best = Some(j);
            }
        }
        match best {
            Some(j) if iterations <= options.max_iterations => {
                state[j] = State::Free;
                just_freed = Some(j);
                iterations += 1;
            }
            _ => {
                let kkt_violation = violation.max(0.0) / scale.max(f64::MIN_POSITIVE);
                return Ok(BoxSolution { x, iterations, kkt_violation });
            }
        }
    }
}

fn neg_gradient(h: &[f64], g: &[f64], x: &[f64], n: usize) -> Vec<f64> {
    let mut w = g.to_vec();
    for (j, &xj) in x.iter().enumerate() {
        if xj != 0.0 {
            for (wi, hij) in w.iter_mut().zip(&h[j * n..(j + 1) * n]) {
                *wi -= hij * xj;
            }
        }
    }
    w
}

/// Solves `H_FF z = g_F − H_FB x_B` for the free variables `F`.
fn solve_free(h: &[f64], g: &[f64], x: &[f64], free: &[usize], n: usize, ridge: f64, chol: &mut DenseCholesky) -> Result<Vec<f64>, FitError> {
    let k = free.len();
    let mut is_free = vec![false; n];
    free.iter().for_each(|&j| is_free[j] = true);
    let mut rhs: Vec<f64> = free.iter().map(|&i| g[i]).collect();
    for j in 0..n {
        if !is_free[j] && x[j] != 0.0 {
            for (r, &i) in rhs.iter_mut().zip(free) {
                *r -= h[j * n + i] * x[j];
            }
        }
    }
    let mut m = vec![0.0; k * k];
    for (b, &j) in free.iter().enumerate() {
        for (a, &i) in free.iter().enumerate() {
            m[b * k + a] = h[j * n + i];
        }
        m[b * k + b] += ridge;
    }
    chol.factor(&m, k)?;
    chol.solve(&mut rhs);
    Ok(rhs)
}

pub use facerig_core::linalg::DenseCholesky;
