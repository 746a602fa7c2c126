//! Small dense linear algebra shared by the fitting code (weight solves, identity fits,
//! assembly, registration): a reusable Cholesky factorization of symmetric positive
//! definite matrices of up to a few hundred unknowns, in `f64`.

/// A pivot that is not positive: the matrix is not (numerically) positive definite.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("dense Cholesky: pivot {pivot} is {value:e} (the matrix is not positive definite)")]
pub struct NotPositiveDefinite {
    pub pivot: usize,
    pub value: f64,
}

/// `M = L Lᵀ` for a symmetric positive definite `n × n` matrix, reused across calls to
/// avoid allocation. Only one triangle of `M` is read, so for a symmetric matrix the
/// storage order (row- or column-major) does not matter.
#[derive(Clone, Debug, Default)]
pub struct DenseCholesky {
    /// `L` column-major: `l[j * n + i] = L[i][j]`, `i ≥ j`.
    l: Vec<f64>,
    n: usize,
}

impl DenseCholesky {
    pub fn with_capacity(n: usize) -> Self {
        DenseCholesky { l: Vec::with_capacity(n * n), n: 0 }
    }

    /// Factors `m` (`n × n`, symmetric; the triangle `m[j * n + i]`, `i ≥ j`, is read).
    pub fn factor(&mut self, m: &[f64], n: usize) -> Result<(), NotPositiveDefinite> {
        self.n = n;
        self.l.clear();
        self.l.extend_from_slice(&m[..n * n]);
        let l = &mut self.l;
        for j in 0..n {
            let mut d = l[j * n + j];
            for k in 0..j {
                d -= l[k * n + j] * l[k * n + j];
            }
            if d.is_nan() || d <= 0.0 {
                return Err(NotPositiveDefinite { pivot: j, value: d });
            }
            let d = d.sqrt();
            l[j * n + j] = d;
            for i in j + 1..n {
                let mut s = l[j * n + i];
                for k in 0..j {
                    s -= l[k * n + i] * l[k * n + j];
                }
                l[j * n + i] = s / d;
            }
        }
        Ok(())
    }

    /// A new factorization of `m` (see [`DenseCholesky::factor`]).
    pub fn of(m: &[f64], n: usize) -> Result<DenseCholesky, NotPositiveDefinite> {
        let mut c = DenseCholesky::with_capacity(n);
        c.factor(m, n)?;
        Ok(c)
    }

    pub fn dim(&self) -> usize {
        self.n
    }

    /// Solves `M x = b` in place.
    pub fn solve(&self, b: &mut [f64]) {
        let (l, n) = (&self.l, self.n);
        for i in 0..n {
            let mut s = b[i];
            for k in 0..i {
                s -= l[k * n + i] * b[k];
            }
            b[i] = s / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = b[i];
            for k in i + 1..n {
                s -= l[i * n + k] * b[k];
            }
            b[i] = s / l[i * n + i];
        }
    }

    /// Solves `M X = B` in place for `cols` right-hand sides stored one after another.
    pub fn solve_many(&self, b: &mut [f64], cols: usize) {
        for c in 0..cols {
            self.solve(&mut b[c * self.n..(c + 1) * self.n]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_symmetric_positive_definite_system_and_refuses_an_indefinite_one() {
        // M = A Aᵀ + I for a fixed A.
        let n = 6;
        let a: Vec<f64> = (0..n * n).map(|i| ((i * 7919) % 13) as f64 / 13.0 - 0.4).collect();
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                m[i * n + j] = (0..n).map(|k| a[i * n + k] * a[j * n + k]).sum::<f64>() + if i == j { 1.0 } else { 0.0 };
            }
        }
        let x: Vec<f64> = (0..n).map(|i| i as f64 - 2.5).collect();
        let mut b: Vec<f64> = (0..n).map(|i| (0..n).map(|j| m[i * n + j] * x[j]).sum()).collect();
        DenseCholesky::of(&m, n).unwrap().solve(&mut b);
        for (p, q) in b.iter().zip(&x) {
            assert!((p - q).abs() < 1e-10, "{p} vs {q}");
        }
        let indefinite = [1.0, 2.0, 2.0, 1.0];
        assert_eq!(DenseCholesky::of(&indefinite, 2).unwrap_err().pivot, 1);
    }
}
