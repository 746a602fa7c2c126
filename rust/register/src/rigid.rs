//! Similarity transforms and their least-squares estimation from point pairs
//! (Umeyama 1991; the rotation by Horn's quaternion method, which needs only a 4×4
//! symmetric eigenproblem and never returns a reflection).

use glam::{DMat3, DQuat, DVec3, Vec3};
use serde::Serialize;

/// `y = s R x + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Default for Similarity {
    fn default() -> Self {
        Similarity::IDENTITY
    }
}

impl Similarity {
    pub const IDENTITY: Similarity = Similarity { scale: 1.0, rotation: DMat3::IDENTITY, translation: DVec3::ZERO };

    pub fn apply(&self, x: Vec3) -> Vec3 {
        (self.scale * (self.rotation * x.as_dvec3()) + self.translation).as_vec3()
    }

    pub fn apply_d(&self, x: DVec3) -> DVec3 {
        self.scale * (self.rotation * x) + self.translation
    }

    /// Rotates a direction (no scale, no translation).
    pub fn rotate(&self, n: Vec3) -> Vec3 {
        (self.rotation * n.as_dvec3()).as_vec3()
    }

    pub fn inverse(&self) -> Similarity {
        let rt = self.rotation.transpose();
        Similarity { scale: 1.0 / self.scale, rotation: rt, translation: -(rt * self.translation) / self.scale }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn then_after(&self, other: &Similarity) -> Similarity {
        Similarity {
            scale: self.scale * other.scale,
            rotation: self.rotation * other.rotation,
            translation: self.apply_d(other.translation),
        }
    }

    /// Row-major 4×4 matrix (for reports).
    pub fn matrix(&self) -> [[f64; 4]; 4] {
        let m = self.rotation * self.scale;
        let t = self.translation;
        [
            [m.x_axis.x, m.y_axis.x, m.z_axis.x, t.x],
            [m.x_axis.y, m.y_axis.y, m.z_axis.y, t.y],
            [m.x_axis.z, m.y_axis.z, m.z_axis.z, t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// The rotation angle in degrees (for reports and tests).
    pub fn angle_degrees(&self) -> f64 {
        DQuat::from_mat3(&self.rotation).to_axis_angle().1.to_degrees()
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct SimilarityJson {
    pub scale: f64,
    pub matrix: [[f64; 4]; 4],
}

impl From<&Similarity> for SimilarityJson {
    fn from(s: &Similarity) -> Self {
        SimilarityJson { scale: s.scale, matrix: s.matrix() }
    }
}

/// The weighted least-squares similarity (or rigid motion when `with_scale` is false)
/// with `y_i ≈ s R x_i + t`. `None` when the points are degenerate (fewer than 3, or all
/// on one spot).
pub fn umeyama(x: &[DVec3], y: &[DVec3], w: &[f64], with_scale: bool) -> Option<Similarity> {
    let wsum: f64 = w.iter().sum();
    if x.len() < 3 || wsum <= 0.0 {
        return None;
    }
    let mx = x.iter().zip(w).map(|(p, &wi)| *p * wi).sum::<DVec3>() / wsum;
    let my = y.iter().zip(w).map(|(p, &wi)| *p * wi).sum::<DVec3>() / wsum;
    // Cross-covariance S = Σ w (x − mx)(y − my)ᵀ, as s[a][b].
    let mut s = [[0.0f64; 3]; 3];
    let mut var_x = 0.0;
    for ((p, q), &wi) in x.iter().zip(y).zip(w) {
        let a = *p - mx;
        let b = *q - my;
        var_x += wi * a.length_squared();
        let (a, b) = (a.to_array(), b.to_array());
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += wi * a[i] * b[j];
            }
        }
    }
    if var_x <= 1e-18 * wsum {
        return None;
    }
    let (sxx, sxy, sxz) = (s[0][0], s[0][1], s[0][2]);
    let (syx, syy, syz) = (s[1][0], s[1][1], s[1][2]);
    let (szx, szy, szz) = (s[2][0], s[2][1], s[2][2]);
    // Horn 1987: the unit quaternion maximizing Σ w yᵀ R x is the top eigenvector of N.
    let n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = jacobi_eigen::<4>(n);
    let k = (0..4).max_by(|&a, &b| values[a].total_cmp(&values[b])).unwrap();
    let q = DQuat::from_xyzw(vectors[1][k], vectors[2][k], vectors[3][k], vectors[0][k]).normalize();
    let rotation = DMat3::from_quat(q);
    let scale = if with_scale {
        let mut num = 0.0;
        for ((p, q), &wi) in x.iter().zip(y).zip(w) {
            num += wi * (*q - my).dot(rotation * (*p - mx));
        }
        num / var_x
    } else {
        1.0
    };
    if !scale.is_finite() || scale <= 0.0 {
        return None;
    }
    Some(Similarity { scale, rotation, translation: my - scale * (rotation * mx) })
}

/// Eigen-decomposition of a small symmetric matrix by cyclic Jacobi rotations:
/// eigenvalues and eigenvectors as columns (`vectors[row][k]`).
pub fn jacobi_eigen<const N: usize>(mut a: [[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let off: f64 = (0..N).flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| a[i][j] * a[i][j]).sum();
        let total: f64 = (0..N).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * total.max(1e-300) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let mut values = [0.0; N];
    for i in 0..N {
        values[i] = a[i][i];
    }
    (values, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn umeyama_recovers_a_similarity() {
        let truth = Similarity {
            scale: 10.0,
            rotation: DMat3::from_quat(DQuat::from_axis_angle(DVec3::new(0.3, -1.0, 0.5).normalize(), 2.4)),
            translation: DVec3::new(5.0, -3.0, 12.0),
        };
        let x: Vec<DVec3> = (0..20).map(|i| DVec3::new((i as f64 * 0.7).sin(), (i as f64 * 1.3).cos(), i as f64 * 0.1)).collect();
        let y: Vec<DVec3> = x.iter().map(|&p| truth.apply_d(p)).collect();
        let w = vec![1.0; x.len()];
        let s = umeyama(&x, &y, &w, true).unwrap();
        assert!((s.scale - 10.0).abs() < 1e-9);
        assert!((s.rotation - truth.rotation).to_cols_array().iter().all(|v| v.abs() < 1e-9));
        assert!((s.translation - truth.translation).length() < 1e-8);
        let back = s.inverse().then_after(&s);
        assert!((back.apply_d(DVec3::new(1.0, 2.0, 3.0)) - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
    }
}
