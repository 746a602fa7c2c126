//! Measured statistics of a generated population (docs/synth.md): how large the
//! personalization is, and how much of it the identity predicts.

use crate::population::{Population, PARAMS_PER_SHAPE};
use crate::subject::{normals, personalized_blendshapes};
use facerig_core::template::{Blendshape, Template};
use glam::Vec3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

#[derive(Clone, Debug, serde::Serialize)]
pub struct ShapeStats {
    pub name: String,
    /// Mean over subjects of RMS(P_ij) / RMS(S_i) over the shape's moving vertices.
    pub relative_rms: f32,
    /// 1 − Σ‖P − E[P|c]‖² / Σ‖P − P̄‖² over subjects.
    pub predictable: f32,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct PersonalizationStats {
    pub subjects: usize,
    pub shapes: Vec<ShapeStats>,
    /// Over all shapes and subjects together.
    pub predictable: f32,
    pub relative_rms_min: f32,
    pub relative_rms_median: f32,
    pub relative_rms_max: f32,
}

fn sq(a: &[Vec3], b: &[Vec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x - *y).length_squared() as f64).sum()
}

/// `subjects`: (identity coefficients, personalized blendshapes) as read from `truth/`.
/// `E[P | c]` is estimated by averaging the personalization over `draws` fresh
/// idiosyncratic samples with the subject's identity. Both sums are bias-corrected:
/// the Monte-Carlo mean adds `1/draws` of the idiosyncratic variance to the residual,
/// and the spread about the sample mean lacks a factor `N/(N − 1)`.
pub fn measure(pop: &Population, template: &Template, subjects: &[(Vec<f32>, Vec<Blendshape>)], draws: usize) -> PersonalizationStats {
    let n_shapes = template.blendshapes.len();
    let n_params = n_shapes * PARAMS_PER_SHAPE;
    // Conditional means, one per subject.
    let conditional: Vec<Vec<Vec<Vec3>>> = subjects
        .par_iter()
        .enumerate()
        .map(|(j, (identity, _))| {
            let f = pop.predicted(identity);
            let mut rng = ChaCha8Rng::seed_from_u64(0xC0DE ^ j as u64);
            let mut acc: Vec<Vec<Vec3>> = template.blendshapes.iter().map(|b| vec![Vec3::ZERO; b.indices.len()]).collect();
            for _ in 0..draws {
                let z = pop.parameters(&f, &normals(&mut rng, n_params));
                for (a, b) in acc.iter_mut().zip(personalized_blendshapes(pop, template, &z)) {
                    for (x, d) in a.iter_mut().zip(&b.deltas) {
                        *x += *d / draws as f32;
                    }
                }
            }
            acc
        })
        .collect();
    let mut shapes = Vec::with_capacity(n_shapes);
    let (mut resid_all, mut total_all) = (0.0f64, 0.0f64);
    for (i, s) in template.blendshapes.iter().enumerate() {
        let k = s.indices.len();
        let p: Vec<Vec<Vec3>> = subjects.iter().map(|(_, b)| b[i].deltas.iter().zip(&s.deltas).map(|(x, y)| *x - *y).collect()).collect();
        let mut mean = vec![Vec3::ZERO; k];
        for pj in &p {
            for (m, x) in mean.iter_mut().zip(pj) {
                *m += *x / subjects.len() as f32;
            }
        }
        let s_rms = (s.deltas.iter().map(|d| d.length_squared()).sum::<f32>() / k as f32).sqrt();
        let mut rel = 0.0;
        let (mut resid, mut total) = (0.0, 0.0);
        for (j, pj) in p.iter().enumerate() {
            rel += (pj.iter().map(|d| d.length_squared()).sum::<f32>() / k as f32).sqrt() / s_rms;
            let cond: Vec<Vec3> = conditional[j][i].iter().zip(&s.deltas).map(|(x, y)| *x - *y).collect();
            resid += sq(pj, &cond);
            total += sq(pj, &mean);
        }
        let n = subjects.len() as f64;
        let resid = resid / (1.0 + 1.0 / draws as f64);
        let total = total * n / (n - 1.0).max(1.0);
        resid_all += resid;
        total_all += total;
        shapes.push(ShapeStats {
            name: s.name.clone(),
            relative_rms: rel / subjects.len() as f32,
            predictable: (1.0 - resid / total.max(1e-30)) as f32,
        });
    }
    let mut rels: Vec<f32> = shapes.iter().map(|s| s.relative_rms).collect();
    rels.sort_by(f32::total_cmp);
    PersonalizationStats {
        subjects: subjects.len(),
        predictable: (1.0 - resid_all / total_all.max(1e-30)) as f32,
        relative_rms_min: rels[0],
        relative_rms_median: rels[rels.len() / 2],
        relative_rms_max: *rels.last().unwrap(),
        shapes,
    }
}
