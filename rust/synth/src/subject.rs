//! One simulated subject: identity, personalization parameters, true neutral and
//! personalized blendshapes.

use crate::population::{Population, PARAMS_PER_SHAPE};
use facerig_core::identity::neutral_from_coefficients;
use facerig_core::template::{Blendshape, Template};
use glam::Vec3;
use rand::Rng;
use rand_distr::StandardNormal;

#[derive(Clone, Debug)]
pub struct Subject {
    pub id: String,
    /// Identity coefficients `c ~ N(0, 1)` over the template's modes.
    pub identity: Vec<f32>,
    /// The idiosyncratic draws `ε ~ N(0, 1)`, one per parameter.
    pub idiosyncratic: Vec<f32>,
    /// `z = √ρ f(c) + √(1 − ρ) ε`, `PARAMS_PER_SHAPE` per blendshape.
    pub parameters: Vec<f32>,
    /// The noiseless neutral, `S_0 + Σ c_k M_k`.
    pub neutral: Vec<Vec3>,
    /// `S_i + P_i` for the 55 shapes, sparse on the template shapes' supports.
    pub blendshapes: Vec<Blendshape>,
}

pub fn normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.sample::<f32, _>(StandardNormal)).collect()
}

/// The personalized blendshapes for a parameter vector.
pub fn personalized_blendshapes(pop: &Population, template: &Template, parameters: &[f32]) -> Vec<Blendshape> {
    template
        .blendshapes
        .iter()
        .enumerate()
        .map(|(i, b)| Blendshape {
            name: b.name.clone(),
            indices: b.indices.clone(),
            deltas: pop.personalize_shape(template, i, &parameters[i * PARAMS_PER_SHAPE..(i + 1) * PARAMS_PER_SHAPE]),
        })
        .collect()
}

pub fn make_subject(pop: &Population, template: &Template, id: String, rng: &mut impl Rng) -> Subject {
    let identity = normals(rng, template.identity_count);
    let n_params = template.blendshapes.len() * PARAMS_PER_SHAPE;
    let idiosyncratic = normals(rng, n_params);
    let parameters = pop.parameters(&pop.predicted(&identity), &idiosyncratic);
    let neutral = neutral_from_coefficients(template, &identity);
    let blendshapes = personalized_blendshapes(pop, template, &parameters);
    Subject { id, identity, idiosyncratic, parameters, neutral, blendshapes }
}

/// Monte Carlo draws (antithetic pairs) of [`conditional_mean_blendshapes`] used by the
/// `bound` evaluation method: two independent estimates with 64 pairs agree to within 5 %
/// of the personalization's size (tests/synth.rs; docs/blendshape-nets.md, "The ceiling").
pub const CONDITIONAL_MEAN_PAIRS: usize = 64;

/// `E[B | c]`: the population's mean personalized blendshapes of a subject with identity
/// `c`, over the idiosyncratic part `ε ~ N(0, I)` that no neutral reveals — the best any
/// method that sees only the neutral can predict (in the mean-square sense). The
/// personalization is not linear in `z` (rotation, shift limiter, asymmetry × amplitude),
/// so the mean is taken by Monte Carlo with `pairs` antithetic pairs `±ε` (which cancel
/// the linear terms exactly), drawn from `seed`.
pub fn conditional_mean_blendshapes(pop: &Population, template: &Template, identity: &[f32], pairs: usize, seed: u64) -> Vec<Blendshape> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let predicted = pop.predicted(identity);
    let n_params = template.blendshapes.len() * PARAMS_PER_SHAPE;
    let mut sum: Vec<Vec<Vec3>> = template.blendshapes.iter().map(|b| vec![Vec3::ZERO; b.indices.len()]).collect();
    let draws = 2 * pairs.max(1);
    for _ in 0..pairs.max(1) {
        let eps = normals(&mut rng, n_params);
        let neg: Vec<f32> = eps.iter().map(|e| -e).collect();
        for e in [&eps, &neg] {
            let z = pop.parameters(&predicted, e);
            for (i, acc) in sum.iter_mut().enumerate() {
                let d = pop.personalize_shape(template, i, &z[i * PARAMS_PER_SHAPE..(i + 1) * PARAMS_PER_SHAPE]);
                acc.iter_mut().zip(d).for_each(|(a, x)| *a += x);
            }
        }
    }
    template
        .blendshapes
        .iter()
        .zip(sum)
        .map(|(b, s)| Blendshape { name: b.name.clone(), indices: b.indices.clone(), deltas: s.into_iter().map(|x| x / draws as f32).collect() })
        .collect()
}
