//! Linear algebra the registration needs: a small dense Cholesky (the 100-mode identity
//! fit) and faer's sparse Cholesky for the per-vertex systems, as rust/fit uses it.

use crate::RegisterError;
use facerig_core::linalg::DenseCholesky;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use faer::Side;

/// Solves `H x = g` for a symmetric positive definite `n × n` `h`.
pub fn dense_spd_solve(h: &[f64], g: &[f64], n: usize) -> Result<Vec<f64>, RegisterError> {
    let chol = DenseCholesky::of(h, n).map_err(|e| RegisterError::Failed(format!("identity fit: normal equations: {e}")))?;
    let mut x = g.to_vec();
    chol.solve(&mut x);
    Ok(x)
}

/// A factored sparse symmetric positive definite matrix.
pub struct SparseSpd {
    n: usize,
    llt: Llt<usize, f64>,
}

impl SparseSpd {
    /// From lower-triangle triplets `(row ≥ col)`; duplicates are summed.
    pub fn new(n: usize, lower: &[Triplet<usize, usize, f64>], what: &str) -> Result<SparseSpd, RegisterError> {
        let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, lower)
            .map_err(|e| RegisterError::Failed(format!("{what}: matrix: {e:?}")))?;
        let llt = m
            .sp_cholesky(Side::Lower)
            .map_err(|e| RegisterError::Failed(format!("{what}: not positive definite ({n} unknowns): {e:?}")))?;
        Ok(SparseSpd { n, llt })
    }

    /// Solves in place for `cols` right-hand sides stored column after column.
    pub fn solve(&self, rhs: &mut [f64], cols: usize) {
        use faer::prelude::Solve;
        assert_eq!(rhs.len(), self.n * cols);
        let mat = faer::MatMut::from_column_major_slice_mut(rhs, self.n, cols);
        self.llt.solve_in_place(mat);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_and_sparse_agree() {
        let n = 5;
        let mut h = vec![0.0; n * n];
        let mut trip = Vec::new();
        for i in 0..n {
            h[i * n + i] = 4.0 + i as f64;
            trip.push(Triplet::new(i, i, 4.0 + i as f64));
            if i > 0 {
                h[i * n + i - 1] = -1.0;
                h[(i - 1) * n + i] = -1.0;
                trip.push(Triplet::new(i, i - 1, -1.0));
            }
        }
        let g: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
        let x = dense_spd_solve(&h, &g, n).unwrap();
        let mut y = g.clone();
        SparseSpd::new(n, &trip, "test").unwrap().solve(&mut y, 1);
        for i in 0..n {
            assert!((x[i] - y[i]).abs() < 1e-12);
            let hx: f64 = (0..n).map(|j| h[i * n + j] * x[j]).sum();
            assert!((hx - g[i]).abs() < 1e-12);
        }
    }
}
