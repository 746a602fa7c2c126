//! What the networks see of the face: the face region's vertices, its geometry images
//! (the identity offset `S_0^j − S_0` of a neutral), the bilinear taps that sample an
//! image back at each vertex, the split of the 55 shapes into the two generator branches,
//! and the regularizer's weights `g_i`, `m_i` (docs/design.md#blendshape-losses).
//!
//! Training (through the exported pack) and inference use these same functions, so the
//! network's inputs and the sampling of its outputs match exactly.

use facerig_core::geometry_image::UvLayout;
use facerig_core::identity::{
    neutral_from_coefficients, sampled_mahalanobis_quantile, IdentityEstimate, IdentityFit, MAP_RESIDUAL_SD_CM,
    TRAINING_RANGE_QUANTILE_Z,
};
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::{Vec2, Vec3};
use std::ops::Range;

/// Shapes in the first generator branch: the ones with the largest template motion.
pub const BRANCH_A_SIZE: usize = 14;
/// `m_i(x)` where the template shape does not move `x`.
pub const STATIC_WEIGHT: f32 = 4.0;

/// One vertex's bilinear footprint: texel indices (`y · R + x`) and weights.
pub type Taps = [(u32, f32); 4];

/// The face region (part `Face`, vertices 0–9408) at one geometry-image resolution.
#[derive(Clone, Debug)]
pub struct FaceSpace {
    pub resolution: usize,
    /// Template vertex ids of the face region (contiguous).
    pub vertices: Range<u32>,
    layout: UvLayout,
    /// Per face vertex: the taps of each of its UVs in the face tile (one, except on a
    /// seam, where the samples are averaged as `UvLayout::sample` does). Empty for a
    /// vertex no face-tile triangle uses.
    taps: Vec<Vec<Taps>>,
    uvs: Vec<Vec<Vec2>>,
}

impl FaceSpace {
    pub fn new(template: &Template, resolution: usize) -> FaceSpace {
        assert!(resolution >= 2, "geometry images need at least 2×2 texels");
        let part = template.part("Face").expect("template has a Face part");
        let vertices = part.vertices.clone();
        let layout = UvLayout::face_region(template);
        // The UVs of each face vertex in the tile, as UvLayout::from_part collects them.
        let mesh = &template.neutral;
        let f = &mesh.faces;
        let mut uvs: Vec<Vec<Vec2>> = vec![Vec::new(); vertices.len()];
        for face in part.faces.clone() {
            for c in f.corners(face as usize) {
                let v = f.vertices[c];
                if !vertices.contains(&v) {
                    continue;
                }
                let uv = mesh.uvs[f.uvs[c] as usize];
                let list = &mut uvs[(v - vertices.start) as usize];
                if !list.contains(&uv) {
                    list.push(uv);
                }
            }
        }
        let taps = uvs
            .iter()
            .map(|l| l.iter().map(|&uv| bilinear_taps(resolution, uv)).collect())
            .collect();
        FaceSpace {
            resolution,
            vertices,
            layout,
            taps,
            uvs,
        }
    }

    /// The same region at another resolution.
    pub fn new_like(other: &FaceSpace, resolution: usize) -> FaceSpace {
        let taps = other
            .uvs
            .iter()
            .map(|l| l.iter().map(|&uv| bilinear_taps(resolution, uv)).collect())
            .collect();
        FaceSpace {
            resolution,
            vertices: other.vertices.clone(),
            layout: other.layout.clone(),
            taps,
            uvs: other.uvs.clone(),
        }
    }

    pub fn vertex_count(&self) -> usize {
        self.vertices.len()
    }

    pub fn texels(&self) -> usize {
        self.resolution * self.resolution
    }

    /// Face vertices that have a UV in the face tile (the others get no offset).
    pub fn sampled_vertices(&self) -> usize {
        self.taps.iter().filter(|t| !t.is_empty()).count()
    }

    /// The largest number of UVs a face vertex has (1 without seams).
    pub fn max_uvs(&self) -> usize {
        self.taps.iter().map(Vec::len).max().unwrap_or(0)
    }

    /// Per-vertex values (indexed by template vertex id) as a channel-first `[3, R, R]`
    /// geometry image of the face region.
    pub fn rasterize_chw(&self, values: &[Vec3]) -> Vec<f32> {
        let image = self.layout.rasterize(values, self.resolution);
        let n = self.texels();
        let mut out = vec![0.0f32; 3 * n];
        for t in 0..n {
            for c in 0..3 {
                out[c * n + t] = image.data[t * image.channels + c];
            }
        }
        out
    }

    /// The network input of a subject: its identity offset `neutral − S_0` as a
    /// `[3, R, R]` image (cm).
    pub fn identity_image(&self, template: &Template, neutral: &[Vec3]) -> Vec<f32> {
        let offset: Vec<Vec3> = neutral
            .iter()
            .zip(&template.neutral.positions)
            .map(|(p, q)| *p - *q)
            .collect();
        self.rasterize_chw(&offset)
    }

    /// Samples channels `3k..3k+3` of a channel-first image stack (`[C, R, R]`, row-major)
    /// at every face vertex: `[V]` (zero for an unsampled vertex).
    pub fn sample_chw(&self, image: &[f32], k: usize) -> Vec<Vec3> {
        let n = self.texels();
        let base = 3 * k * n;
        self.taps
            .iter()
            .map(|uvs| {
                if uvs.is_empty() {
                    return Vec3::ZERO;
                }
                let mut sum = Vec3::ZERO;
                for taps in uvs {
                    let mut s = Vec3::ZERO;
                    for &(t, w) in taps {
                        let t = t as usize;
                        s += w * Vec3::new(
                            image[base + t],
                            image[base + n + t],
                            image[base + 2 * n + t],
                        );
                    }
                    sum += s;
                }
                sum / uvs.len() as f32
            })
            .collect()
    }

    /// The taps as dense tensors for the training package: `[V, 4·U]` texel indices and
    /// weights (U = [`FaceSpace::max_uvs`]; a seam vertex's weights are divided by its UV
    /// count, an unsampled vertex has all-zero weights).
    pub fn tap_tensors(&self) -> (Vec<i64>, Vec<f32>, usize) {
        let width = 4 * self.max_uvs().max(1);
        let mut index = vec![0i64; self.vertex_count() * width];
        let mut weight = vec![0.0f32; self.vertex_count() * width];
        for (v, uvs) in self.taps.iter().enumerate() {
            for (u, taps) in uvs.iter().enumerate() {
                for (k, &(t, w)) in taps.iter().enumerate() {
                    index[v * width + 4 * u + k] = t as i64;
                    weight[v * width + 4 * u + k] = w / uvs.len() as f32;
                }
            }
        }
        (index, weight, width)
    }
}

/// The footprint of `facerig_core::geometry_image::bilinear` at `uv`: the same cells and
/// (extrapolating) fractions, as four texel weights.
pub fn bilinear_taps(r: usize, uv: Vec2) -> Taps {
    let (fx, fy) = (uv.x * r as f32 - 0.5, (1.0 - uv.y) * r as f32 - 0.5);
    let cell = |f: f32| (f.floor().clamp(0.0, r.saturating_sub(2) as f32)) as usize;
    let (x0, y0) = (cell(fx), cell(fy));
    let (x1, y1) = ((x0 + 1).min(r - 1), (y0 + 1).min(r - 1));
    let (tx, ty) = (
        (fx - x0 as f32).clamp(-0.5, 1.5),
        (fy - y0 as f32).clamp(-0.5, 1.5),
    );
    let at = |x: usize, y: usize| (y * r + x) as u32;
    [
        (at(x0, y0), (1.0 - tx) * (1.0 - ty)),
        (at(x1, y0), tx * (1.0 - ty)),
        (at(x0, y1), (1.0 - tx) * ty),
        (at(x1, y1), tx * ty),
    ]
}

/// The template shapes as dense deltas on the face region, `[N][V]` (cm).
pub fn face_deltas(template: &Template, face: &Range<u32>) -> Vec<Vec<Vec3>> {
    template
        .blendshapes
        .iter()
        .map(|b| {
            let mut d = vec![Vec3::ZERO; face.len()];
            for (&i, &v) in b.indices.iter().zip(&b.deltas) {
                if face.contains(&i) {
                    d[(i - face.start) as usize] = v;
                }
            }
            d
        })
        .collect()
}

/// Which shapes move the face region at all (the pupil dilations do not: they move their
/// eyeballs only, so their face-region offset is zero by construction).
pub fn active_shapes(deltas: &[Vec<Vec3>]) -> Vec<bool> {
    deltas
        .iter()
        .map(|d| d.iter().any(|v| *v != Vec3::ZERO))
        .collect()
}

/// Total template motion of each shape on the face region, `Σ_x ‖S_i(x)‖` (cm).
pub fn total_motion(deltas: &[Vec<Vec3>]) -> Vec<f64> {
    deltas
        .iter()
        .map(|d| d.iter().map(|v| v.length() as f64).sum())
        .collect()
}

/// The two generator branches, as shape indices in project order: the
/// [`BRANCH_A_SIZE`] shapes with the largest total template motion on the face region,
/// and the others (ties broken by index).
pub fn branches(deltas: &[Vec<Vec3>]) -> (Vec<usize>, Vec<usize>) {
    let motion = total_motion(deltas);
    let mut order: Vec<usize> = (0..deltas.len()).collect();
    order.sort_by(|&a, &b| motion[b].total_cmp(&motion[a]).then(a.cmp(&b)));
    let mut a: Vec<usize> = order[..BRANCH_A_SIZE.min(order.len())].to_vec();
    let mut b: Vec<usize> = order[BRANCH_A_SIZE.min(order.len())..].to_vec();
    a.sort_unstable();
    b.sort_unstable();
    (a, b)
}

/// The regularizer's weights (docs/design.md#blendshape-losses): `g_i = λ_g / Σ_x ‖S_i(x)‖` with `max_i g_i = 1`,
/// and `m_i(x) = λ_i / ‖S_i(x)‖` on the vertices the shape moves (`max_x m_i = 1`), 4 where
/// it does not. A shape that does not move the face region gets `g_i = 0`, `m_i = 0` (its
/// offset is fixed at zero, nothing to regularize).
pub fn regularizer_weights(deltas: &[Vec<Vec3>]) -> (Vec<f32>, Vec<Vec<f32>>) {
    let motion = total_motion(deltas);
    let lambda_g = motion
        .iter()
        .copied()
        .filter(|&m| m > 0.0)
        .fold(f64::INFINITY, f64::min);
    let g = motion
        .iter()
        .map(|&m| if m > 0.0 { (lambda_g / m) as f32 } else { 0.0 })
        .collect();
    let m = deltas
        .iter()
        .map(|d| {
            let lambda = d
                .iter()
                .map(|v| v.length())
                .filter(|&l| l > 0.0)
                .fold(f32::INFINITY, f32::min);
            if !lambda.is_finite() {
                return vec![0.0; d.len()];
            }
            d.iter()
                .map(|v| {
                    let l = v.length();
                    if l > 0.0 {
                        lambda / l
                    } else {
                        STATIC_WEIGHT
                    }
                })
                .collect()
        })
        .collect();
    (g, m)
}

/// A personalized shape from the template shape and a predicted face-region offset:
/// the template delta everywhere, plus the offset on the face region; a face vertex the
/// template shape does not move is kept only where the offset is at least
/// `off_support_min_cm` long.
pub fn personalize(
    template_shape: &Blendshape,
    face: &Range<u32>,
    offset: &[Vec3],
    off_support_min_cm: f32,
) -> Blendshape {
    let mut dense: std::collections::BTreeMap<u32, Vec3> = template_shape
        .indices
        .iter()
        .copied()
        .zip(template_shape.deltas.iter().copied())
        .collect();
    for (k, &o) in offset.iter().enumerate() {
        let v = face.start + k as u32;
        match dense.get_mut(&v) {
            Some(d) => *d += o,
            None if o.length() >= off_support_min_cm => {
                dense.insert(v, o);
            }
            None => {}
        }
    }
    let (indices, deltas) = dense.into_iter().unzip();
    Blendshape {
        name: template_shape.name.clone(),
        indices,
        deltas,
    }
}

/// The identity fit the networks' input comes from, for training (the pack) and inference
/// alike: the MAP fit of `facerig_core::identity` on the face region with the modes'
/// prior (docs/blendshape-nets.md, "Input"). On a noiseless sampled identity the prior
/// moves the weakest modes' coefficients by ~0.01 σ from the plain least-squares fit; on
/// a real face it keeps those modes from absorbing misalignment and detail.
pub fn identity_fit(template: &Template, face: Range<u32>) -> IdentityFit {
    IdentityFit::new(template, face, MAP_RESIDUAL_SD_CM)
}

/// What the networks see of a neutral's identity (`learned` and `learned-compact` alike):
/// the MAP fit, pulled back along its own direction to the edge of the training range
/// when it lies beyond it. Beyond that edge the networks extrapolate (a linear map for
/// the compact variant grows without bound), so the shapes are predicted for the nearest
/// identity of the trained range and the report says so.
#[derive(Clone, Debug, PartialEq)]
pub struct IdentityInput {
    /// The MAP fit of the neutral.
    pub estimate: IdentityEstimate,
    /// The coefficients the networks see.
    pub coefficients: Vec<f32>,
    /// The edge of the training range (Mahalanobis distance).
    pub training_max: f64,
    /// The factor the coefficients were scaled by (1: within the range).
    pub shrink: f64,
}

impl IdentityInput {
    /// The input of `neutral` under `fit`.
    pub fn of(template: &Template, fit: &IdentityFit, neutral: &[Vec3]) -> Result<IdentityInput, crate::NetsError> {
        let estimate = fit.fit(template, neutral).map_err(|e| crate::NetsError::Invalid(e.to_string()))?;
        let training_max = sampled_mahalanobis_quantile(fit.modes(), TRAINING_RANGE_QUANTILE_Z);
        let shrink = if estimate.mahalanobis > training_max { training_max / estimate.mahalanobis } else { 1.0 };
        let coefficients = estimate.coefficients.iter().map(|&c| (c as f64 * shrink) as f32).collect();
        Ok(IdentityInput { estimate, coefficients, training_max, shrink })
    }

    pub fn beyond_training_range(&self) -> bool {
        self.shrink < 1.0
    }

    /// The neutral the image networks see: the template neutral plus the input identity
    /// (the registration's residual detail is not part of what they were trained on).
    pub fn neutral(&self, template: &Template) -> Vec<Vec3> {
        neutral_from_coefficients(template, &self.coefficients)
    }

    /// The warning for an identity beyond the training range.
    pub fn warning(&self) -> Option<String> {
        self.beyond_training_range().then(|| {
            format!(
                "the neutral's identity is at Mahalanobis distance {:.1} ({:.2} σ per mode), beyond the networks' training range ({:.1}, the 99.9 % point of sampled identities): the blendshapes are predicted for the identity scaled back to {:.1} (× {:.2})",
                self.estimate.mahalanobis,
                self.estimate.rms_per_mode(),
                self.training_max,
                self.training_max,
                self.shrink
            )
        })
    }

    /// report.json's `identity` entry.
    pub fn report(&self, fit: &IdentityFit) -> serde_json::Value {
        serde_json::json!({
            "fit": "MAP on the face region, prior c ~ N(0, I)",
            "residual_sd_cm": fit.residual_sd_cm(),
            "mahalanobis": self.estimate.mahalanobis,
            "rms_per_mode": self.estimate.rms_per_mode(),
            "residual_rms_mm": 10.0 * self.estimate.residual_rms_cm,
            "training_max_mahalanobis": self.training_max,
            "beyond_training_range": self.beyond_training_range(),
            "shrink": self.shrink,
        })
    }
}
