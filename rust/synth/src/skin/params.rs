//! Per-subject skin parameters: a fixed population function of identity plus
//! idiosyncratic noise, like the blendshape personalization (population.rs), with its own
//! versioned constants drawn from [`SKIN_POPULATION_SEED`] (never from `--seed`).
//!
//! `z = √ρ_k f(c) + √(1 − ρ_k) ε`, `ε ~ N(0, I)`; `f` a fixed two-layer perceptron of the
//! identity coefficients with standardized outputs; each `z_k` is mapped to its physical
//! range through the normal CDF (so each parameter is uniform over its range, or over its
//! log-range), and a few parameters then depend on others (age on wrinkles, melanin on
//! freckles and hair). Per-parameter identity shares `ρ_k` are in [`PARAMETERS`].

use crate::population::Mlp;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bump when anything in the skin model changes the generated textures.
pub const SKIN_MODEL_VERSION: u32 = 1;
const SKIN_POPULATION_SEED: u64 = 0x5C1_2020_0007;

/// (name, identity share ρ, what it is). Order = the latent vector's order.
pub const PARAMETERS: [(&str, f32, &str); 16] = [
    ("melanin", 0.75, "epidermal melanin volume fraction C_m, log-uniform 0.25–15 %"),
    ("eumelanin", 0.60, "eumelanin share β of the melanin, 0.55–0.95"),
    ("blood", 0.40, "dermal blood volume fraction C_h, 0.6–3 %"),
    ("oxygenation", 0.20, "blood oxygen saturation γ, 0.6–0.85"),
    ("age", 0.60, "age-like parameter a, 0–1"),
    ("wrinkle_propensity", 0.40, "how deep a given compression folds (× age term)"),
    ("wrinkle_wavelength", 0.50, "scale of the wrinkle wavelengths, 0.8–1.25"),
    ("pore_size", 0.50, "scale of pore radius and spacing, 0.7–1.4"),
    ("freckles", 0.40, "freckle density (mostly on fair skin)"),
    ("beard", 0.70, "beard shadow: none below 0.55, then density"),
    ("hair_darkness", 0.50, "hair (brows, stubble) darkness, follows melanin"),
    ("specular", 0.40, "base specular intensity, 0.22–0.44"),
    ("blood_response", 0.20, "exponent β_h of the flush/blanch J^−β_h, 0.8–2.0"),
    ("blotchiness", 0.30, "low-frequency chromophore variation, 0.5–1.5"),
    ("lip_redness", 0.50, "lip blood multiplier, 2.2–4"),
    ("fold_depth", 0.50, "static fold depth scale, 0.6–1.4"),
];
pub const LATENT: usize = PARAMETERS.len();

/// The physical parameters of one subject's skin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkinParams {
    pub melanin: f32,
    pub eumelanin: f32,
    pub blood: f32,
    pub oxygenation: f32,
    pub age: f32,
    /// Wrinkle depth factor `p_w` (includes the age term).
    pub wrinkle_propensity: f32,
    /// Compression at which wrinkles start, `ε_c = 0.10 − 0.04 a`.
    pub wrinkle_threshold: f32,
    pub wrinkle_wavelength: f32,
    pub pore_size: f32,
    pub freckles: f32,
    /// Beard stubble coverage (0 = none).
    pub beard: f32,
    pub hair_darkness: f32,
    pub specular: f32,
    pub blood_response: f32,
    pub blotchiness: f32,
    pub lip_redness: f32,
    pub fold_depth: f32,
}

/// Standard normal CDF (Abramowitz–Stegun 7.1.26 erf, |error| < 1.5e-7).
pub fn phi(z: f32) -> f32 {
    let x = (z as f64) / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0 - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t + 0.254_829_592) * t * (-x * x).exp();
    let erf = if x >= 0.0 { y } else { -y };
    (0.5 * (1.0 + erf)) as f32
}

fn lerp(lo: f32, hi: f32, t: f32) -> f32 {
    lo + (hi - lo) * t
}

fn log_lerp(lo: f32, hi: f32, t: f32) -> f32 {
    (lo.ln() + (hi.ln() - lo.ln()) * t).exp()
}

impl SkinParams {
    /// Physical parameters from the latent `z` (standard normal per entry).
    pub fn from_latent(z: &[f32]) -> SkinParams {
        let u: Vec<f32> = z.iter().map(|&v| phi(v)).collect();
        let age = u[4];
        let melanin = log_lerp(0.0025, 0.15, u[0]);
        // 0 for dark skin, 1 for the fairest.
        let fair = 1.0 - u[0];
        SkinParams {
            melanin,
            eumelanin: lerp(0.55, 0.95, u[1]),
            blood: lerp(0.006, 0.03, u[2]),
            oxygenation: lerp(0.6, 0.85, u[3]),
            age,
            wrinkle_propensity: lerp(0.6, 1.4, u[5]) * (0.5 + age),
            wrinkle_threshold: 0.10 - 0.04 * age,
            wrinkle_wavelength: lerp(0.8, 1.25, u[6]),
            pore_size: lerp(0.7, 1.4, u[7]) * (0.9 + 0.2 * age),
            freckles: u[8].powi(3) * fair * fair,
            beard: ((u[9] - 0.55) / 0.45).max(0.0),
            hair_darkness: phi(0.8 * z[0] + 0.6 * z[10] + 0.5),
            specular: lerp(0.22, 0.44, u[11]),
            blood_response: lerp(0.8, 2.0, u[12]),
            blotchiness: lerp(0.5, 1.5, u[13]),
            lip_redness: lerp(2.2, 4.0, u[14]),
            fold_depth: lerp(0.6, 1.4, u[15]),
        }
    }
}

/// The skin population: the fixed identity → latent function.
pub struct SkinPopulation {
    mlp: Mlp,
}

impl SkinPopulation {
    pub fn new(identity_count: usize) -> SkinPopulation {
        let mut rng = ChaCha8Rng::seed_from_u64(SKIN_POPULATION_SEED);
        SkinPopulation { mlp: Mlp::new(&mut rng, identity_count, LATENT) }
    }

    /// The identity-predictable part `f(c)` (unit variance per entry).
    pub fn predicted(&self, identity: &[f32]) -> Vec<f32> {
        self.mlp.eval(identity)
    }

    /// `z = √ρ f(c) + √(1 − ρ) ε`.
    pub fn latent(&self, identity: &[f32], idiosyncratic: &[f32]) -> Vec<f32> {
        self.predicted(identity)
            .iter()
            .zip(idiosyncratic)
            .zip(PARAMETERS.iter())
            .map(|((f, e), (_, rho, _))| rho.sqrt() * f + (1.0 - rho).sqrt() * e)
            .collect()
    }
}

/// What `truth/<id>/skin.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkinTruth {
    pub id: String,
    pub skin_model_version: u32,
    pub idiosyncratic: Vec<f32>,
    pub latent: Vec<f32>,
    pub params: SkinParams,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phi_is_the_normal_cdf() {
        assert!((phi(0.0) - 0.5).abs() < 1e-6);
        assert!((phi(1.0) - 0.841_344_7).abs() < 1e-5);
        assert!((phi(-1.96) - 0.024_997_9).abs() < 1e-5);
    }
}
