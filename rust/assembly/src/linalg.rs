//! The small dense algebra assembly needs beside `facerig_core::linalg` (its symmetric
//! positive-definite solves): the similarity/rigid fit of two point sets (Umeyama 1991).

use glam::{DMat3, DVec3, Mat3, Vec3};

/// `x ↦ s R x + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f32,
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Similarity {
    pub const IDENTITY: Similarity = Similarity { scale: 1.0, rotation: Mat3::IDENTITY, translation: Vec3::ZERO };

    pub fn apply(&self, x: Vec3) -> Vec3 {
        self.scale * (self.rotation * x) + self.translation
    }

    /// The linear part `s R`, which maps a displacement attached to a point.
    pub fn linear(&self, d: Vec3) -> Vec3 {
        self.scale * (self.rotation * d)
    }

    /// Rotation angle in degrees.
    pub fn angle_deg(&self) -> f32 {
        let q = glam::Quat::from_mat3(&self.rotation);
        q.to_axis_angle().1.to_degrees()
    }
}

/// Least-squares `argmin Σ ‖s R a_i + t − b_i‖²` (Umeyama 1991), `R` a proper rotation;
/// with `with_scale = false`, `s = 1` (a rigid fit). `None` for fewer than three points
/// or a degenerate (collinear) set.
pub fn fit_similarity(a: &[Vec3], b: &[Vec3], with_scale: bool) -> Option<Similarity> {
    let n = a.len();
    if n < 3 || b.len() != n {
        return None;
    }
    let ma = a.iter().fold(DVec3::ZERO, |s, p| s + p.as_dvec3()) / n as f64;
    let mb = b.iter().fold(DVec3::ZERO, |s, p| s + p.as_dvec3()) / n as f64;
    let mut cov = DMat3::ZERO;
    let mut var_a = 0.0;
    for (p, q) in a.iter().zip(b) {
        let pa = p.as_dvec3() - ma;
        let qb = q.as_dvec3() - mb;
        // cov = Σ qb paᵀ
        cov += DMat3::from_cols(qb * pa.x, qb * pa.y, qb * pa.z);
        var_a += pa.length_squared();
    }
    if var_a <= 1e-18 {
        return None;
    }
    let (u, sigma, v) = svd3(cov)?;
    let mut d = DVec3::ONE;
    if (u.determinant() * v.determinant()) < 0.0 {
        d.z = -1.0;
    }
    let r = u * DMat3::from_diagonal(d) * v.transpose();
    let s = if with_scale { (sigma * d).element_sum() / var_a } else { 1.0 };
    let t = mb - s * (r * ma);
    let sim = Similarity { scale: s as f32, rotation: r.as_mat3(), translation: t.as_vec3() };
    (sim.scale.is_finite() && sim.scale > 0.0 && sim.translation.is_finite()).then_some(sim)
}

/// Least-squares `argmin Σ ‖s a_i + t − b_i‖²`: a uniform scale and a translation, no
/// rotation. `None` for an empty or single-point set.
pub fn fit_scale_translation(a: &[Vec3], b: &[Vec3]) -> Option<Similarity> {
    let n = a.len();
    if n < 2 || b.len() != n {
        return None;
    }
    let ma = a.iter().fold(DVec3::ZERO, |s, p| s + p.as_dvec3()) / n as f64;
    let mb = b.iter().fold(DVec3::ZERO, |s, p| s + p.as_dvec3()) / n as f64;
    let (mut num, mut den) = (0.0, 0.0);
    for (p, q) in a.iter().zip(b) {
        let pa = p.as_dvec3() - ma;
        num += pa.dot(q.as_dvec3() - mb);
        den += pa.length_squared();
    }
    if den <= 1e-18 || num <= 0.0 {
        return None;
    }
    let s = num / den;
    let t = mb - s * ma;
    Some(Similarity { scale: s as f32, rotation: Mat3::IDENTITY, translation: t.as_vec3() })
}

/// SVD of a 3×3 matrix, `M = U diag(σ) Vᵀ`, from the symmetric eigenproblem of `MᵀM`
/// (Jacobi sweeps): accurate enough for point-set registration.
fn svd3(m: DMat3) -> Option<(DMat3, DVec3, DMat3)> {
    let (evals, v) = jacobi_eigen(m.transpose() * m);
    // Sort by decreasing eigenvalue.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| evals[j].total_cmp(&evals[i]));
    let cols = [v.col(order[0]), v.col(order[1]), v.col(order[2])];
    let sigma = DVec3::new(evals[order[0]].max(0.0).sqrt(), evals[order[1]].max(0.0).sqrt(), evals[order[2]].max(0.0).sqrt());
    if !(sigma.x > 0.0) {
        return None;
    }
    let mut u_cols = [DVec3::ZERO; 3];
    u_cols[0] = (m * cols[0]) / sigma.x;
    u_cols[1] = if sigma.y > 1e-12 * sigma.x { (m * cols[1]) / sigma.y } else { u_cols[0].any_orthonormal_vector() };
    // Orthonormalize (the third from the cross product keeps U orthogonal when σ₃ ≈ 0).
    u_cols[1] = (u_cols[1] - u_cols[0] * u_cols[0].dot(u_cols[1])).normalize_or_zero();
    if u_cols[1] == DVec3::ZERO {
        u_cols[1] = u_cols[0].any_orthonormal_vector();
    }
    u_cols[2] = u_cols[0].cross(u_cols[1]);
    if sigma.z > 1e-12 * sigma.x && (m * cols[2]).dot(u_cols[2]) < 0.0 {
        u_cols[2] = -u_cols[2];
    }
    let u = DMat3::from_cols(u_cols[0], u_cols[1], u_cols[2]);
    let v = DMat3::from_cols(cols[0], cols[1], cols[2]);
    Some((u, sigma, v))
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 3×3 matrix (cyclic Jacobi).
fn jacobi_eigen(a: DMat3) -> (DVec3, DMat3) {
    let mut m = a.to_cols_array_2d(); // m[col][row]; symmetric, so also [row][col]
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if m[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let mkp = m[k][p];
                let mkq = m[k][q];
                m[k][p] = c * mkp - s * mkq;
                m[k][q] = s * mkp + c * mkq;
            }
            for k in 0..3 {
                let mpk = m[p][k];
                let mqk = m[q][k];
                m[p][k] = c * mpk - s * mqk;
                m[q][k] = s * mpk + c * mqk;
            }
            for row in &mut v {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let evals = DVec3::new(m[0][0], m[1][1], m[2][2]);
    // v[row][col]: column k is eigenvector k.
    let vecs = DMat3::from_cols(
        DVec3::new(v[0][0], v[1][0], v[2][0]),
        DVec3::new(v[0][1], v[1][1], v[2][1]),
        DVec3::new(v[0][2], v[1][2], v[2][2]),
    );
    (evals, vecs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn similarity_is_recovered() {
        let r = Mat3::from_quat(glam::Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.5, 1.1));
        let truth = Similarity { scale: 1.07, rotation: r, translation: Vec3::new(0.4, -2.0, 3.0) };
        let a: Vec<Vec3> = (0..50).map(|k| Vec3::new((k as f32 * 0.7).sin(), (k as f32 * 1.3).cos(), k as f32 * 0.05)).collect();
        let b: Vec<Vec3> = a.iter().map(|&p| truth.apply(p)).collect();
        let s = fit_similarity(&a, &b, true).unwrap();
        assert!((s.scale - 1.07).abs() < 1e-4, "{}", s.scale);
        for (p, q) in a.iter().zip(&b) {
            assert!((s.apply(*p) - *q).length() < 1e-4);
        }
        let rigid = fit_similarity(&a, &b, false).unwrap();
        assert_eq!(rigid.scale, 1.0);
        assert!(rigid.rotation.abs_diff_eq(r, 1e-3));
        // A reflection is never returned.
        let mirrored: Vec<Vec3> = a.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        assert!(fit_similarity(&a, &mirrored, true).unwrap().rotation.determinant() > 0.0);
        assert!(fit_similarity(&a[..2], &b[..2], true).is_none());
        let st: Vec<Vec3> = a.iter().map(|&p| 0.9 * p + Vec3::new(1.0, 2.0, 3.0)).collect();
        let f = fit_scale_translation(&a, &st).unwrap();
        assert!((f.scale - 0.9).abs() < 1e-5 && f.rotation == Mat3::IDENTITY);
        assert!((f.translation - Vec3::new(1.0, 2.0, 3.0)).length() < 1e-4);
    }
}
