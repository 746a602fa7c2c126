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
