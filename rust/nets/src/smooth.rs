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
        let mut rings = template.neutral.one_rings();
        let neighbours = rings.drain(face.start as usize..face.end as usize).collect();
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

impl UniformLaplacian {
    /// `L o` for face-region values `o` (zero outside the region).
    fn apply(&self, o: &[Vec3], out: &mut [Vec3]) {
        let f0 = self.face.start;
        for (k, n) in self.neighbours.iter().enumerate() {
            let s: Vec3 = n.iter().filter(|&&j| self.face.contains(&j)).map(|&j| o[(j - f0) as usize]).sum();
            out[k] = if n.is_empty() { Vec3::ZERO } else { o[k] - s / n.len() as f32 };
        }
    }

    /// `Lᵀ y` (face-region rows and columns).
    fn apply_t(&self, y: &[Vec3], out: &mut [Vec3]) {
        let f0 = self.face.start;
        out.copy_from_slice(y);
        for (k, n) in self.neighbours.iter().enumerate() {
            if n.is_empty() {
                out[k] -= y[k];
                continue;
            }
            let w = y[k] / n.len() as f32;
            for &j in n.iter().filter(|&&j| self.face.contains(&j)) {
                out[(j - f0) as usize] -= w;
            }
        }
    }

    /// The smoothness-regularized projection of face-region offsets:
    /// `argmin_x ‖x − o‖² + μ ‖L x‖²` (conjugate gradients on `(I + μ LᵀL) x = o`, the
    /// offsets held at zero outside the region), a low-pass filter whose strength grows
    /// with `μ`.
    pub fn smooth(&self, o: &[Vec3], mu: f32) -> Vec<Vec3> {
        let n = o.len();
        let (mut x, mut lx, mut tmp) = (o.to_vec(), vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
        if mu <= 0.0 || n != self.neighbours.len() {
            return x;
        }
        let op = |v: &[Vec3], lv: &mut [Vec3], t: &mut [Vec3], out: &mut [Vec3]| {
            self.apply(v, lv);
            self.apply_t(lv, t);
            for k in 0..v.len() {
                out[k] = v[k] + mu * t[k];
            }
        };
        let dot = |a: &[Vec3], b: &[Vec3]| a.iter().zip(b).map(|(p, q)| p.dot(*q) as f64).sum::<f64>();
        let mut ax = vec![Vec3::ZERO; n];
        op(&x, &mut lx, &mut tmp, &mut ax);
        let mut r: Vec<Vec3> = o.iter().zip(&ax).map(|(b, a)| *b - *a).collect();
        let mut p = r.clone();
        let mut rr = dot(&r, &r);
        let stop = 1e-10 * dot(o, o).max(1e-30);
        let mut ap = vec![Vec3::ZERO; n];
        for _ in 0..200 {
            if rr <= stop {
                break;
            }
            op(&p, &mut lx, &mut tmp, &mut ap);
            let alpha = (rr / dot(&p, &ap).max(1e-300)) as f32;
            for k in 0..n {
                x[k] += alpha * p[k];
                r[k] -= alpha * ap[k];
            }
            let next = dot(&r, &r);
            let beta = (next / rr) as f32;
            rr = next;
            for k in 0..n {
                p[k] = r[k] + beta * p[k];
            }
        }
        x
    }
}
