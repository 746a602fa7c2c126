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
