//! Surface strain in texture space: per texel, the principal stretches and directions of
//! an expression against the neutral, from the first fundamental forms of both surfaces
//! in the template's UV coordinates.
//!
//! Per layout triangle with UV edges `D_uv = [u₁ − u₀, u₂ − u₀]` (2×2) and position edges
//! `D_X = [X₁ − X₀, X₂ − X₀]` (3×2), the Jacobian of UV → surface is `J = D_X D_uv⁻¹` and
//! the metric (first fundamental form) `G = Jᵀ J` (cm² per UV unit²). Each vertex takes the
//! UV-area-weighted mean of its triangles' `G` (neutral and expression alike), texels
//! interpolate the vertex tensors, and per texel the generalized eigenproblem
//! `G_E v = λ² G_N v` gives the principal stretches `λ₁ ≥ λ₂` and their material directions
//! (UV vectors, `G_N`-orthogonal). `λ < 1` is compression; `J = λ₁ λ₂` is the area ratio.

use facerig_core::geometry_image::{TexelMap, UvLayout};
use glam::{Vec2, Vec3};

/// Per-vertex metric tensors `(G₁₁, G₁₂, G₂₂)`, indexed by template vertex id (zero for
/// vertices outside the layout), `3 × V` values.
pub fn vertex_metrics(layout: &UvLayout, positions: &[Vec3]) -> Vec<f32> {
    let v = positions.len();
    let mut sum = vec![0.0f64; 3 * v];
    let mut weight = vec![0.0f64; v];
    for t in 0..layout.triangle_count() {
        let [a, b, c] = layout.triangle_vertices(t).map(|i| i as usize);
        let uv = layout.triangle_uvs(t);
        let (e1, e2) = (uv[1] - uv[0], uv[2] - uv[0]);
        let det = e1.x * e2.y - e1.y * e2.x;
        if det.abs() < 1e-14 {
            continue;
        }
        // D_uv⁻¹ = [[e2.y, −e2.x], [−e1.y, e1.x]] / det
        let (x1, x2) = (positions[b] - positions[a], positions[c] - positions[a]);
        let ju = (x1 * e2.y - x2 * e1.y) / det; // ∂X/∂u
        let jv = (x2 * e1.x - x1 * e2.x) / det; // ∂X/∂v
        let g = [ju.dot(ju) as f64, ju.dot(jv) as f64, jv.dot(jv) as f64];
        let w = 0.5 * det.abs() as f64;
        for i in [a, b, c] {
            for k in 0..3 {
                sum[3 * i + k] += w * g[k];
            }
            weight[i] += w;
        }
    }
    (0..3 * v).map(|i| if weight[i / 3] > 0.0 { (sum[i] / weight[i / 3]) as f32 } else { 0.0 }).collect()
}

/// The strain at one texel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Strain {
    /// Principal stretches, `λ₁ ≥ λ₂` (1 = unstrained).
    pub stretch: [f32; 2],
    /// Their material directions as UV vectors (unit length in UV).
    pub direction: [Vec2; 2],
}

impl Strain {
    pub const NONE: Strain = Strain { stretch: [1.0, 1.0], direction: [Vec2::X, Vec2::Y] };

    /// Area ratio `J = λ₁ λ₂`.
    pub fn area(&self) -> f32 {
        self.stretch[0] * self.stretch[1]
    }

    /// Largest compressive strain, `max(0, 1 − λ₂)`.
    pub fn compression(&self) -> f32 {
        (1.0 - self.stretch[1]).max(0.0)
    }
}

/// Solves `G_E v = μ G_N v` for 2×2 symmetric tensors `(g11, g12, g22)`.
pub fn principal(gn: [f32; 3], ge: [f32; 3]) -> Strain {
    let [a, b, c] = gn.map(|x| x as f64);
    let [d, e, f] = ge.map(|x| x as f64);
    let det_n = a * c - b * b;
    let det_e = d * f - e * e;
    // Degenerate or non-finite metrics (NaN fails both tests) count as unstrained.
    if det_n.is_nan() || det_e.is_nan() || det_n <= 1e-18 || det_e <= 0.0 {
        return Strain::NONE;
    }
    let bb = a * f + c * d - 2.0 * b * e;
    let cc = det_e;
    let disc = (bb * bb - 4.0 * det_n * cc).max(0.0).sqrt();
    let mu = [(bb + disc) / (2.0 * det_n), (bb - disc) / (2.0 * det_n)];
    let dir = |m: f64| -> Vec2 {
        let r1 = (d - m * a, e - m * b);
        let r2 = (e - m * b, f - m * c);
        let v = if r1.0 * r1.0 + r1.1 * r1.1 >= r2.0 * r2.0 + r2.1 * r2.1 { (-r1.1, r1.0) } else { (-r2.1, r2.0) };
        Vec2::new(v.0 as f32, v.1 as f32)
    };
    let d1 = dir(mu[0]).try_normalize();
    let d1 = match d1 {
        Some(v) => v,
        None => return Strain { stretch: mu.map(|m| m.max(0.0).sqrt() as f32), direction: [Vec2::X, Vec2::Y] },
    };
    // The second direction is G_N-orthogonal to the first: G_N d2 ⟂ d1 ⇒ d2 ∝ G_N⁻¹ rot(d1)
    let (x, y) = (-d1.y as f64, d1.x as f64);
    let d2 = Vec2::new((c * x - b * y) as f32, (-b * x + a * y) as f32).try_normalize().unwrap_or(d1.perp());
    Strain { stretch: mu.map(|m| m.max(0.0).sqrt() as f32), direction: [d1, d2] }
}

/// Per-texel strain of `expression` against `neutral` (both per-vertex metrics from
/// [`vertex_metrics`]), through a texel map; empty texels are unstrained.
pub fn texel_strain(map: &TexelMap, layout: &UvLayout, neutral: &[f32], expression: &[f32]) -> Vec<Strain> {
    let gn = map.interpolate(layout, neutral, 3, 0.0);
    let ge = map.interpolate(layout, expression, 3, 0.0);
    (0..map.triangle.len())
        .map(|i| {
            if map.triangle[i] == TexelMap::EMPTY {
                Strain::NONE
            } else {
                principal([gn[3 * i], gn[3 * i + 1], gn[3 * i + 2]], [ge[3 * i], ge[3 * i + 1], ge[3 * i + 2]])
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn principal_stretches_of_known_deformations() {
        // Neutral: UV scaled anisotropically (3 along u, 1 along v).
        let gn = [9.0, 0.0, 1.0];
        // Expression: compress u by 0.8, stretch v by 1.1.
        let ge = [9.0 * 0.64, 0.0, 1.21];
        let s = principal(gn, ge);
        assert!((s.stretch[0] - 1.1).abs() < 1e-5 && (s.stretch[1] - 0.8).abs() < 1e-5, "{s:?}");
        assert!(s.direction[0].x.abs() < 1e-5, "max stretch along v: {s:?}");
        assert!(s.direction[1].y.abs() < 1e-5, "compression along u: {s:?}");
        assert!((s.area() - 0.88).abs() < 1e-5);
        assert!((s.compression() - 0.2).abs() < 1e-5);
        // A rotation of the surface does not strain it; a uniform scale strains isotropically.
        let same = principal([2.0, 0.5, 1.0], [2.0, 0.5, 1.0]);
        assert!((same.stretch[0] - 1.0).abs() < 1e-5 && (same.stretch[1] - 1.0).abs() < 1e-5);
        let scaled = principal([2.0, 0.5, 1.0], [2.0 * 0.81, 0.5 * 0.81, 0.81]);
        assert!((scaled.stretch[0] - 0.9).abs() < 1e-4 && (scaled.stretch[1] - 0.9).abs() < 1e-4);
        // Sheared neutral metric: the directions are G_N-orthogonal.
        let gn = [2.0, 0.7, 1.5];
        let s = principal(gn, [1.2, 0.1, 2.0]);
        let [d1, d2] = s.direction;
        let g = |p: Vec2, q: Vec2| p.x * (gn[0] * q.x + gn[1] * q.y) + p.y * (gn[1] * q.x + gn[2] * q.y);
        assert!(g(d1, d2).abs() < 1e-5, "{s:?}");
        // And they satisfy the eigen-equation: stretch² = (dᵀ G_E d) / (dᵀ G_N d).
        let ge = [1.2, 0.1, 2.0];
        let ge_f = |p: Vec2| p.x * (ge[0] * p.x + ge[1] * p.y) + p.y * (ge[1] * p.x + ge[2] * p.y);
        for k in 0..2 {
            let d = s.direction[k];
            assert!((ge_f(d) / g(d, d) - s.stretch[k].powi(2)).abs() < 1e-4);
        }
    }
}
