//! Geometry images: per-vertex attributes rasterized into the UV layout of a mesh
//! region, and back (bilinear sampling at each vertex's UV).
//!
//! Image convention: `R × R` texels, row 0 at the top (v = 1), texel `(x, y)` centred at
//! `u = (x + ½)/R, v = 1 − (y + ½)/R`, values interleaved per texel.
//!
//! Texels just outside the UV charts are filled by *linear extrapolation* of the
//! nearest triangle (a conservative rasterization with a margin), not by a constant
//! dilation: a vertex on a chart boundary then samples the same plane it lies on,
//! and its bilinear footprint never reads empty texels.

use crate::mesh::Mesh;
use crate::template::Template;
use glam::{Vec2, Vec3};

/// Texels beyond a chart edge that still get an (extrapolated) value.
pub const MARGIN_TEXELS: f32 = 2.0;

/// One triangle of the layout: template vertex ids and their UVs in the unit square.
#[derive(Clone, Copy, Debug)]
struct UvTriangle {
    vertices: [u32; 3],
    uvs: [Vec2; 3],
    /// The mesh face it came from (fan triangulation).
    face: u32,
}

/// The UV layout of a region of the template (e.g. the face, UDIM tile 1001).
#[derive(Clone, Debug)]
pub struct UvLayout {
    triangles: Vec<UvTriangle>,
    /// Region vertices (template ids, ascending) and every distinct UV each has in the
    /// region (more than one on a seam).
    vertices: Vec<u32>,
    vertex_uvs: Vec<Vec<Vec2>>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct GeometryImage {
    pub resolution: usize,
    pub channels: usize,
    /// `resolution² × channels`, row-major from the top row.
    pub data: Vec<f32>,
    /// 1 where a chart covers the texel centre, 2 where extrapolated, 0 where empty.
    pub coverage: Vec<u8>,
}

impl GeometryImage {
    pub fn texel(&self, x: usize, y: usize) -> &[f32] {
        let i = (y * self.resolution + x) * self.channels;
        &self.data[i..i + self.channels]
    }
}

impl UvLayout {
    /// The faces of one template part whose UVs lie in the UDIM tile starting at
    /// `tile_u` (u in `tile_u..tile_u + 1`), shifted into the unit square.
    pub fn from_part(mesh: &Mesh, faces: std::ops::Range<u32>, tile_u: f32) -> UvLayout {
        let f = &mesh.faces;
        let mut triangles = Vec::new();
        for face in faces {
            let c = f.corners(face as usize);
            for k in c.start + 1..c.end - 1 {
                let corners = [c.start, k, k + 1];
                let uvs = corners.map(|i| mesh.uvs[f.uvs[i] as usize] - Vec2::new(tile_u, 0.0));
                triangles.push(UvTriangle { vertices: corners.map(|i| f.vertices[i]), uvs, face });
            }
        }
        let mut uv_lists: std::collections::BTreeMap<u32, Vec<Vec2>> = Default::default();
        for t in &triangles {
            for (v, uv) in t.vertices.iter().zip(t.uvs) {
                let list = uv_lists.entry(*v).or_default();
                if !list.contains(&uv) {
                    list.push(uv);
                }
            }
        }
        let (vertices, vertex_uvs) = uv_lists.into_iter().unzip();
        UvLayout { triangles, vertices, vertex_uvs }
    }

    /// The face region: the `Face` part in UDIM tile 1001.
    pub fn face_region(template: &Template) -> UvLayout {
        let part = template.part("Face").expect("template has a Face part");
        UvLayout::from_part(&template.neutral, part.faces.clone(), 0.0)
    }

    /// Template ids of the region's vertices, ascending.
    pub fn vertices(&self) -> &[u32] {
        &self.vertices
    }

    /// Region vertices with more than one UV in the region (on a seam between charts).
    pub fn seam_vertices(&self) -> Vec<u32> {
        self.vertices.iter().zip(&self.vertex_uvs).filter(|(_, uvs)| uvs.len() > 1).map(|(v, _)| *v).collect()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Template vertex ids of layout triangle `t`.
    pub fn triangle_vertices(&self, t: usize) -> [u32; 3] {
        self.triangles[t].vertices
    }

    /// UVs (in the unit square) of layout triangle `t`'s corners.
    pub fn triangle_uvs(&self, t: usize) -> [Vec2; 3] {
        self.triangles[t].uvs
    }

    /// The mesh face layout triangle `t` belongs to.
    pub fn triangle_face(&self, t: usize) -> u32 {
        self.triangles[t].face
    }

    /// Which triangle's plane each texel takes its value from, and where in it: the
    /// rasterization that [`UvLayout::rasterize`] uses, kept so that any number of
    /// per-vertex or per-triangle attributes can be resampled without rasterizing again.
    pub fn texel_map(&self, resolution: usize) -> TexelMap {
        let r = resolution as f32;
        let n = resolution * resolution;
        let mut triangle = vec![TexelMap::EMPTY; n];
        let mut weights = vec![[0.0f32; 3]; n];
        let mut coverage = vec![0u8; n];
        // Distance (texels) of the triangle that wrote each texel: nearer writers win.
        let mut distance = vec![f32::INFINITY; n];
        for (ti, t) in self.triangles.iter().enumerate() {
            let p = t.uvs.map(|uv| Vec2::new(uv.x * r, (1.0 - uv.y) * r));
            let area = cross(p[1] - p[0], p[2] - p[0]);
            if area.abs() < 1e-12 {
                continue; // degenerate in UV: covers no texel
            }
            let lo = p[0].min(p[1]).min(p[2]) - Vec2::splat(MARGIN_TEXELS);
            let hi = p[0].max(p[1]).max(p[2]) + Vec2::splat(MARGIN_TEXELS);
            let x0 = (lo.x - 0.5).floor().max(0.0) as usize;
            let y0 = (lo.y - 0.5).floor().max(0.0) as usize;
            let x1 = ((hi.x - 0.5).ceil() as isize).clamp(0, resolution as isize - 1) as usize;
            let y1 = ((hi.y - 0.5).ceil() as isize).clamp(0, resolution as isize - 1) as usize;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    let b = barycentric(p, area, q);
                    let inside = b.min_element() >= -1e-6;
                    let d = if inside { 0.0 } else { distance_to_triangle(p, q) };
                    let i = y * resolution + x;
                    if d > MARGIN_TEXELS || d >= distance[i] {
                        continue;
                    }
                    distance[i] = d;
                    coverage[i] = if inside { 1 } else { 2 };
                    triangle[i] = ti as u32;
                    weights[i] = b.to_array();
                }
            }
        }
        TexelMap { resolution, triangle, weights, coverage }
    }

    /// Rasterizes per-vertex `values` (indexed by template vertex id) at `resolution`.
    pub fn rasterize(&self, values: &[Vec3], resolution: usize) -> GeometryImage {
        let map = self.texel_map(resolution);
        let channels = 3;
        let mut data = vec![0.0f32; resolution * resolution * channels];
        for (i, (&t, b)) in map.triangle.iter().zip(&map.weights).enumerate() {
            if t == TexelMap::EMPTY {
                continue;
            }
            let vals = self.triangles[t as usize].vertices.map(|v| values[v as usize]);
            let v = vals[0] * b[0] + vals[1] * b[1] + vals[2] * b[2];
            data[i * channels..i * channels + 3].copy_from_slice(&v.to_array());
        }
        GeometryImage { resolution, channels, data, coverage: map.coverage }
    }

    /// Bilinear samples of `image` at every region vertex (averaged over a seam vertex's
    /// UVs), as `(template vertex id, value)`.
    pub fn sample(&self, image: &GeometryImage) -> Vec<(u32, Vec3)> {
        self.vertices
            .iter()
            .zip(&self.vertex_uvs)
            .map(|(&v, uvs)| {
                let sum: Vec3 = uvs.iter().map(|&uv| bilinear(image, uv)).sum();
                (v, sum / uvs.len() as f32)
            })
            .collect()
    }
}

/// The rasterization of a [`UvLayout`] at one resolution: per texel (row 0 at v = 1) the
/// layout triangle whose plane gives its value and its barycentric coordinates there
/// (outside the triangle, up to [`MARGIN_TEXELS`] away, they extrapolate linearly).
#[derive(Clone, Debug, PartialEq)]
pub struct TexelMap {
    pub resolution: usize,
    /// Layout triangle per texel, [`TexelMap::EMPTY`] where none reaches.
    pub triangle: Vec<u32>,
    pub weights: Vec<[f32; 3]>,
    /// 1 where a chart covers the texel centre, 2 where extrapolated, 0 where empty.
    pub coverage: Vec<u8>,
}

impl TexelMap {
    pub const EMPTY: u32 = u32::MAX;

    /// Interpolates per-vertex values with `channels` interleaved values per template
    /// vertex (`values[v * channels + c]`) at every texel; empty texels get `fill`.
    pub fn interpolate(&self, layout: &UvLayout, values: &[f32], channels: usize, fill: f32) -> Vec<f32> {
        let mut out = vec![fill; self.triangle.len() * channels];
        for (i, (&t, b)) in self.triangle.iter().zip(&self.weights).enumerate() {
            if t == Self::EMPTY {
                continue;
            }
            let [v0, v1, v2] = layout.triangles[t as usize].vertices.map(|v| v as usize * channels);
            for c in 0..channels {
                out[i * channels + c] = values[v0 + c] * b[0] + values[v1 + c] * b[1] + values[v2 + c] * b[2];
            }
        }
        out
    }

    /// Per-triangle values (`values[t * channels + c]`, layout triangle order), constant
    /// over each triangle and its margin; empty texels get `fill`.
    pub fn per_triangle(&self, values: &[f32], channels: usize, fill: f32) -> Vec<f32> {
        let mut out = vec![fill; self.triangle.len() * channels];
        for (i, &t) in self.triangle.iter().enumerate() {
            if t != Self::EMPTY {
                let t = t as usize * channels;
                out[i * channels..(i + 1) * channels].copy_from_slice(&values[t..t + channels]);
            }
        }
        out
    }
}

fn cross(a: Vec2, b: Vec2) -> f32 {
    a.x * b.y - a.y * b.x
}

fn barycentric(p: [Vec2; 3], area: f32, q: Vec2) -> Vec3 {
    let b0 = cross(p[1] - q, p[2] - q) / area;
    let b1 = cross(p[2] - q, p[0] - q) / area;
    Vec3::new(b0, b1, 1.0 - b0 - b1)
}

fn distance_to_segment(a: Vec2, b: Vec2, q: Vec2) -> f32 {
    let ab = b - a;
    let t = ((q - a).dot(ab) / ab.length_squared().max(1e-20)).clamp(0.0, 1.0);
    (a + t * ab - q).length()
}

fn distance_to_triangle(p: [Vec2; 3], q: Vec2) -> f32 {
    distance_to_segment(p[0], p[1], q).min(distance_to_segment(p[1], p[2], q)).min(distance_to_segment(p[2], p[0], q))
}

/// Bilinear interpolation at `uv` (unit square) with texel centres at half-integers.
/// Within half a texel of the image border, where no texel centre lies beyond the
/// point, the outermost two texels are extrapolated linearly instead of clamped, so
/// affine data stays exact up to the tile edge.
pub fn bilinear(image: &GeometryImage, uv: Vec2) -> Vec3 {
    let r = image.resolution;
    let (fx, fy) = (uv.x * r as f32 - 0.5, (1.0 - uv.y) * r as f32 - 0.5);
    let cell = |f: f32| (f.floor().clamp(0.0, r.saturating_sub(2) as f32)) as usize;
    let (x0, y0) = (cell(fx), cell(fy));
    let (x1, y1) = ((x0 + 1).min(r - 1), (y0 + 1).min(r - 1));
    let (tx, ty) = ((fx - x0 as f32).clamp(-0.5, 1.5), (fy - y0 as f32).clamp(-0.5, 1.5));
    let at = |x, y| Vec3::from_slice(image.texel(x, y));
    let top = at(x0, y0).lerp(at(x1, y0), tx);
    let bottom = at(x0, y1).lerp(at(x1, y1), tx);
    top.lerp(bottom, ty)
}

/// Round-trip error of `values` through a geometry image at `resolution`: the
/// Euclidean distance at each region vertex, in the values' units.
pub fn round_trip_errors(layout: &UvLayout, values: &[Vec3], resolution: usize) -> Vec<f32> {
    let image = layout.rasterize(values, resolution);
    layout.sample(&image).iter().map(|(v, s)| (*s - values[*v as usize]).length()).collect()
}

/// Mean and max of [`round_trip_errors`].
pub fn round_trip_error(layout: &UvLayout, values: &[Vec3], resolution: usize) -> (f32, f32) {
    let errors = round_trip_errors(layout, values, resolution);
    let mean = errors.iter().sum::<f32>() / errors.len().max(1) as f32;
    (mean, errors.iter().copied().fold(0.0, f32::max))
}
