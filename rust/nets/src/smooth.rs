//! Smoothness of blendshapes on the face region: the uniform (umbrella) Laplacian over the
//! template mesh's edges, and the roughness of a shape — mean `|L d|` of its deltas over
//! the face vertices — relative to the template shape's own (docs/blendshape-nets.md,
//! "Smoothness on real faces").

use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::Vec3;
use std::ops::Range;

/// The umbrella operator `L d(x) = d(x) − mean_{n ∈ N(x)} d(n)` of the face-region
/// vertices, over every edge of the template mesh (a face vertex's neighbours outside the
/// region count too, so the region's border is not an edge of the field).
#[derive(Clone, Debug)]
pub struct UniformLaplacian {
    pub face: Range<u32>,
    /// Per face vertex, its edge neighbours (template vertex ids).
    neighbours: Vec<Vec<u32>>,
}

impl UniformLaplacian {
    pub fn new(template: &Template, face: Range<u32>) -> UniformLaplacian {
        let mesh = &template.neutral;
        let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); face.len()];
        let mut add = |a: u32, b: u32| {
            if face.contains(&a) {
                let n = &mut neighbours[(a - face.start) as usize];
                if !n.contains(&b) {
                    n.push(b);
                }
            }
        };
        for f in 0..mesh.face_count() {
            let p = mesh.faces.face(f);
            for k in 0..p.len() {
                let (a, b) = (p[k], p[(k + 1) % p.len()]);
                add(a, b);
                add(b, a);
            }
        }
        UniformLaplacian { face, neighbours }
    }

    /// `|L d|` averaged over the face vertices, for dense deltas `d` (every template vertex).
    pub fn mean_norm(&self, dense: &[Vec3]) -> f64 {
        let sum: f64 = self
            .neighbours
            .iter()
            .enumerate()
            .filter(|(_, n)| !n.is_empty())
            .map(|(k, n)| {
                let mean = n.iter().map(|&j| dense[j as usize]).sum::<Vec3>() / n.len() as f32;
                (dense[self.face.start as usize + k] - mean).length() as f64
            })
            .sum();
        sum / self.neighbours.len().max(1) as f64
    }

    /// Per shape, `mean |L B_i| / mean |L S_i|` of a set of shapes against the template's,
    /// for the shapes whose template delta moves the face region (the others, the pupils,
    /// give `None`).
    pub fn relative_roughness(&self, template: &Template, shapes: &[Blendshape]) -> Vec<Option<f64>> {
        let v = template.vertex_count();
        template
            .blendshapes
            .iter()
            .zip(shapes)
            .map(|(t, s)| {
                let base = self.mean_norm(&t.dense(v));
                (base > 0.0).then(|| self.mean_norm(&s.dense(v)) / base)
            })
            .collect()
    }
}

/// The mean over the shapes that have one of [`UniformLaplacian::relative_roughness`]:
/// one number per set of shapes (1 = as smooth as the template's).
pub fn mean_relative_roughness(per_shape: &[Option<f64>]) -> f64 {
    let v: Vec<f64> = per_shape.iter().flatten().copied().collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}
