//! Identity sampling: `neutral + Σ_k c_k (identity_k − neutral)`, `c ~ N(0, σ²)`.

use crate::template::Template;
use glam::Vec3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// `count` coefficients drawn from N(0, σ²); the same seed gives the same numbers on
/// every platform (ChaCha8 stream, rand_distr's ziggurat normal).
pub fn sample_coefficients(seed: u64, sigma: f32, count: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count).map(|_| sigma * <StandardNormal as Distribution<f32>>::sample(&StandardNormal, &mut rng)).collect()
}

/// The neutral of an identity with the given coefficients (fewer than the template's
/// modes use the leading modes only).
pub fn neutral_from_coefficients(template: &Template, coefficients: &[f32]) -> Vec<Vec3> {
    let mut points = template.neutral.positions.clone();
    for (k, &c) in coefficients.iter().enumerate().take(template.identity_count) {
        if c == 0.0 {
            continue;
        }
        for (p, d) in points.iter_mut().zip(template.identity_mode(k)) {
            *p += c * *d;
        }
    }
    points
}

/// A sampled identity's neutral as a full mesh (the template's faces and UVs).
pub fn sample_identity(template: &Template, seed: u64, sigma: f32) -> (Vec<f32>, crate::Mesh) {
    let c = sample_coefficients(seed, sigma, template.identity_count);
    let mut mesh = template.neutral.clone();
    mesh.positions = neutral_from_coefficients(template, &c);
    (c, mesh)
}

/// Prior standard deviation (cm) of a neutral's deviation from the PCA model, per
/// coordinate, in the MAP identity fit: the ridge weight is its square against the modes'
/// unit-variance prior, `c ~ N(0, I)` (what [`sample_coefficients`] draws at σ = 1). The
/// assembly's skin fit uses the same 0.5 mm (`facerig_assembly::assemble::PCA_RESIDUAL_SD_CM`).
pub const MAP_RESIDUAL_SD_CM: f64 = 0.05;
/// Quantile of the sampled identities' Mahalanobis distance taken as the edge of the
/// training range: the networks were trained on identities drawn `c ~ N(0, I)`, whose
/// distance `‖c‖` concentrates at √K (10 for the 100 modes); 99.9 % fall within
/// [`sampled_mahalanobis_quantile`] of it (12.2 for K = 100).
pub const TRAINING_RANGE_QUANTILE_Z: f64 = 3.090_232; // the standard normal's 99.9 % point

/// The `z` quantile of the Mahalanobis distance `‖c‖` of `c ~ N(0, I_k)` (√ of the
/// χ²_k quantile, by Wilson–Hilferty: within 0.1 % of the exact value for k ≥ 10).
pub fn sampled_mahalanobis_quantile(k: usize, z: f64) -> f64 {
    let k = k.max(1) as f64;
    let a = 2.0 / (9.0 * k);
    (k * (1.0 - a + z * a.sqrt()).powi(3)).sqrt()
}

/// An identity fit of a neutral on a vertex range (the face region for the networks):
/// `c = argmin ‖S_0 + Σ_k c_k M_k − neutral‖² / σ² + ‖c‖²`, the MAP estimate under the
/// modes' prior `c ~ N(0, I)` and a Gaussian residual of sd `σ` per coordinate
/// (`σ = 0` is plain least squares). One factorization, many neutrals.
#[derive(Clone, Debug)]
pub struct IdentityFit {
    vertices: std::ops::Range<u32>,
    modes: usize,
    residual_sd_cm: f64,
    /// Cholesky factorization of `MᵀM + σ² I`.
    chol: crate::linalg::DenseCholesky,
}

/// What [`IdentityFit::fit`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct IdentityEstimate {
    pub coefficients: Vec<f32>,
    /// `‖c‖`: the distance from the population mean in units of the prior's σ.
    pub mahalanobis: f64,
    /// RMS over the range of the neutral's distance from the fitted identity (cm).
    pub residual_rms_cm: f64,
}

impl IdentityEstimate {
    /// RMS of the coefficients per mode (σ).
    pub fn rms_per_mode(&self) -> f64 {
        self.mahalanobis / (self.coefficients.len().max(1) as f64).sqrt()
    }
}

/// A neutral that cannot be fitted: wrong vertex count or a non-finite vertex.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IdentityFitError {
    #[error("identity fit: the neutral has {got} vertices, the template {expected}")]
    VertexCount { got: usize, expected: usize },
    #[error("identity fit: the neutral's vertex {0} is not finite")]
    NotFinite(usize),
}

impl IdentityFit {
    /// The fit on `vertices` with residual sd `residual_sd_cm` (0: least squares).
    pub fn new(template: &Template, vertices: std::ops::Range<u32>, residual_sd_cm: f64) -> IdentityFit {
        let k = template.identity_count;
        let r = vertices.start as usize..vertices.end as usize;
        let rows: Vec<&[Vec3]> = (0..k).map(|i| &template.identity_mode(i)[r.clone()]).collect();
        let mut gram = vec![0.0f64; k * k];
        for a in 0..k {
            for b in 0..=a {
                let s: f64 = rows[a].iter().zip(rows[b]).map(|(p, q)| p.dot(*q) as f64).sum();
                gram[a * k + b] = s;
                gram[b * k + a] = s;
            }
            gram[a * k + a] += residual_sd_cm * residual_sd_cm;
        }
        // The modes are linearly independent on the face region (and the ridge only adds
        // to the diagonal), so the matrix is positive definite; a failure is a broken template.
        let chol = crate::linalg::DenseCholesky::of(&gram, k).expect("identity modes are independent on the fitted vertices");
        IdentityFit { vertices, modes: k, residual_sd_cm, chol }
    }

    pub fn modes(&self) -> usize {
        self.modes
    }

    pub fn residual_sd_cm(&self) -> f64 {
        self.residual_sd_cm
    }

    /// The identity coefficients of `neutral` (a full template-topology vertex list).
    pub fn fit(&self, template: &Template, neutral: &[Vec3]) -> Result<IdentityEstimate, IdentityFitError> {
        if neutral.len() != template.vertex_count() {
            return Err(IdentityFitError::VertexCount { got: neutral.len(), expected: template.vertex_count() });
        }
        let r = self.vertices.start as usize..self.vertices.end as usize;
        if let Some(p) = neutral[r.clone()].iter().position(|p| !p.is_finite()) {
            return Err(IdentityFitError::NotFinite(r.start + p));
        }
        let offset: Vec<Vec3> = neutral[r.clone()].iter().zip(&template.neutral.positions[r.clone()]).map(|(p, q)| *p - *q).collect();
        let mut c: Vec<f64> = (0..self.modes)
            .map(|i| template.identity_mode(i)[r.clone()].iter().zip(&offset).map(|(m, d)| m.dot(*d) as f64).sum())
            .collect();
        self.chol.solve(&mut c);
        let coefficients: Vec<f32> = c.iter().map(|&x| x as f32).collect();
        let mut fitted: Vec<Vec3> = vec![Vec3::ZERO; offset.len()];
        for (k, &ck) in coefficients.iter().enumerate() {
            for (f, m) in fitted.iter_mut().zip(&template.identity_mode(k)[r.clone()]) {
                *f += ck * *m;
            }
        }
        let sq: f64 = fitted.iter().zip(&offset).map(|(f, d)| (*f - *d).length_squared() as f64).sum();
        Ok(IdentityEstimate {
            mahalanobis: c.iter().map(|x| x * x).sum::<f64>().sqrt(),
            residual_rms_cm: (sq / offset.len().max(1) as f64).sqrt(),
            coefficients,
        })
    }
}
