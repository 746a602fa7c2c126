//! Synthetic scans with a known ground truth, for tests and the benchmark
//! (docs/registration.md, "Test scans").
//!
//! The truth is a template-topology neutral (a sampled identity plus smooth bumps the
//! identity modes cannot express, or any neutral given). The scan is a *different mesh of
//! the same surface*: every Face + HeadNeck triangle is split into `n²` triangles whose
//! new vertices are jittered along the surface (inside their triangle, or along their
//! edge), so no triangle or vertex numbering survives; then patches are dropped (holes, a
//! neck cut), noise is added along the normal, and a rigid motion and a unit change are
//! applied. The scan gets its own UV layout ([`ScanLayout`]: a cylindrical projection with
//! a seam at the back of the head, which folds over itself, or a warped two-chart atlas)
//! and an albedo rendered from a known function of the *template's* UV, so the
//! transferred albedo can be compared texel by texel with the truth.

use crate::rigid::Similarity;
use crate::scan::Units;
use facerig_core::mesh::Polygons;
use facerig_core::{Mesh, Template};
use facerig_textures::Texture;
use glam::{DVec3, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::HashMap;

/// How to damage and move the truth.
#[derive(Clone, Debug)]
pub struct ScanOptions {
    /// Each template triangle becomes `subdivision²` triangles.
    pub subdivision: usize,
    /// Jitter of new vertices, as a fraction of the sub-triangle size (< 0.5 keeps every
    /// triangle non-degenerate).
    pub jitter: f32,
    pub holes: usize,
    pub hole_radius_cm: f32,
    /// Drop everything below this height (template frame, cm): a neck cut.
    pub neck_cut_y: Option<f32>,
    /// Gaussian noise along the normal (mm).
    pub noise_mm: f32,
    pub units: Units,
    /// Template frame → scan frame before the unit change (rotation and translation, cm).
    pub motion: Similarity,
    /// Side of the scan's albedo map; `None` renders none.
    pub albedo_size: Option<usize>,
    /// The scan's own UV layout.
    pub layout: ScanLayout,
    pub seed: u64,
}

/// The synthetic scan's UV layout (never the template's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ScanLayout {
    /// One cylindrical projection about the vertical axis, seam at the back of the head
    /// (triangles across it are unwrapped to u > 1). It folds over itself where the
    /// surface turns away from the axis (≈ 10 % of the triangles: under the nose and chin,
    /// the nostrils, lips, ears), so its albedo map cannot hold the truth there: a lookup
    /// reads whichever surface was rendered last.
    #[default]
    Cylindrical,
    /// A two-chart atlas without overlaps, as scanning software writes: the face chart
    /// and the head-and-neck chart of the template, each smoothly warped (non-affine),
    /// the second turned by 180°, packed one above the other into the square map with a
    /// gutter. Chart edges (seams) where the template has them.
    Atlas,
}

impl ScanLayout {
    /// The atlas UV of a point with absolute template UV `uv` on template tile `tile`
    /// (0 face, 1 head and neck).
    fn atlas_uv(uv: Vec2, tile: f32) -> Vec2 {
        use std::f32::consts::PI;
        let (s, t) = ((uv.x - tile).clamp(0.0, 1.0), uv.y.clamp(0.0, 1.0));
        // Injective warps of the unit square (|∂/∂s| ≥ 1 − 0.04 π > 0).
        let ws = s + 0.04 * (PI * s).sin() * (2.0 * PI * t).sin();
        let wt = t + 0.04 * (PI * t).sin() * (2.0 * PI * s).cos();
        if tile == 0.0 {
            Vec2::new(0.01 + 0.98 * ws, 0.51 + 0.48 * wt)
        } else {
            Vec2::new(0.01 + 0.98 * (1.0 - ws), 0.01 + 0.48 * (1.0 - wt))
        }
    }
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            subdivision: 2,
            jitter: 0.3,
            holes: 0,
            hole_radius_cm: 1.0,
            neck_cut_y: None,
            noise_mm: 0.0,
            units: Units::Cm,
            motion: Similarity::IDENTITY,
            albedo_size: None,
            layout: ScanLayout::Cylindrical,
            seed: 1,
        }
    }
}

pub struct SyntheticScan {
    /// The scan, in its units and axes, with its own UVs.
    pub mesh: Mesh,
    /// Truth (template frame, cm) → raw scan coordinates.
    pub raw_from_truth: Similarity,
    /// The 68 landmarks on the truth, in raw scan coordinates.
    pub landmarks: Vec<Vec3>,
    pub albedo: Option<Texture>,
    pub triangles: usize,
}

/// A sampled identity plus `bumps` smooth Gaussian bumps (±1.5 mm, radius 1.5–3 cm)
/// along the normal on Face + HeadNeck, which no combination of the identity modes
/// reproduces exactly — so the non-rigid stages have something to do.
pub fn truth_neutral(template: &Template, seed: u64, bumps: usize) -> Vec<Vec3> {
    let (_, mesh) = facerig_core::identity::sample_identity(template, seed, 1.0);
    let mut p = mesh.positions;
    let n_region = template.part("HeadNeck").map(|x| x.vertices.end as usize).unwrap_or(11248);
    let normals = vertex_normals(&template.neutral, &p);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB0B5);
    let centres: Vec<(Vec3, f32, f32)> = (0..bumps)
        .map(|_| {
            let v = rng.random_range(0..n_region);
            let amp = rng.random_range(-0.15f32..0.15);
            let radius = rng.random_range(1.5f32..3.0);
            (p[v], amp, radius)
        })
        .collect();
    let orig = p.clone();
    for i in 0..n_region {
        let mut d = 0.0;
        for &(c, a, r) in &centres {
            d += a * (-(orig[i] - c).length_squared() / (r * r)).exp();
        }
        p[i] += normals[i] * d;
    }
    p
}

/// Area-weighted vertex normals of `positions` in `mesh`'s topology.
pub fn vertex_normals(mesh: &Mesh, positions: &[Vec3]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for f in 0..mesh.faces.len() {
        let vs = mesh.faces.face(f);
        for k in 1..vs.len() - 1 {
            let t = [vs[0], vs[k], vs[k + 1]];
            let p = t.map(|i| positions[i as usize]);
            let fnrm = (p[1] - p[0]).cross(p[2] - p[0]);
            for &i in &t {
                n[i as usize] += fnrm;
            }
        }
    }
    n.iter().map(|v| v.normalize_or_zero()).collect()
}

/// The known albedo (linear RGB) at an absolute template UV (u in 0–2: tile 1001 then
/// 1002): a skin tone with blotches at 4–30 cycles per tile.
pub fn truth_albedo(uv: Vec2) -> [f32; 3] {
    let (u, v) = (uv.x as f64, uv.y as f64);
    let tau = std::f64::consts::TAU;
    let a = (tau * (5.0 * u + 0.3)).sin() * (tau * 4.0 * v).cos();
    let b = (tau * (13.0 * u + 11.0 * v)).sin();
    let c = (tau * 29.0 * (u - 0.7 * v)).sin();
    [
        (0.55 + 0.10 * a + 0.05 * b + 0.02 * c) as f32,
        (0.38 + 0.07 * a - 0.04 * b + 0.02 * c) as f32,
        (0.30 + 0.05 * a + 0.03 * b - 0.015 * c) as f32,
    ]
}

/// A deterministic value in [0, 1) for a key (jitter and noise must be the same for a
/// point shared by two triangles, whichever triangle makes it first).
fn hash01(seed: u64, key: (u64, u64, u64)) -> f32 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for k in [key.0, key.1, key.2] {
        h ^= k.wrapping_add(0x9E37_79B9_7F4A_7C15).wrapping_add(h << 6).wrapping_add(h >> 2);
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
    }
    (h >> 40) as f32 / (1u64 << 24) as f32
}

fn gauss(seed: u64, key: (u64, u64, u64)) -> f32 {
    // Box–Muller from two hashed uniforms.
    let u1 = hash01(seed, key).max(1e-7);
    let u2 = hash01(seed ^ 0x5151, key);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Makes a scan of `truth` (template topology, template frame, cm).
pub fn make_scan(template: &Template, truth: &[Vec3], options: &ScanOptions) -> SyntheticScan {
    let n_split = options.subdivision.max(1);
    let nf = n_split as f32;
    let neutral = &template.neutral;
    let region_end = template.part("HeadNeck").map(|x| x.vertices.end).unwrap_or(11248);
    let normals = vertex_normals(neutral, truth);
    let seed = options.seed;

    // Template triangles of the region with their corner UVs.
    let mut parents: Vec<([u32; 3], [Vec2; 3])> = Vec::new();
    for f in 0..neutral.faces.len() {
        let vs = neutral.faces.face(f);
        if vs.iter().any(|&v| v >= region_end) {
            continue;
        }
        let uv = neutral.faces.face_uvs(f);
        for k in 1..vs.len() - 1 {
            parents.push(([vs[0], vs[k], vs[k + 1]], [uv[0], uv[k], uv[k + 1]].map(|i| neutral.uvs[i as usize])));
        }
    }

    // Hole centres and the neck cut, on the truth surface.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4015);
    let face_end = template.part("Face").map(|p| p.vertices.end).unwrap_or(9409);
    let holes: Vec<Vec3> = (0..options.holes).map(|_| truth[rng.random_range(0..face_end) as usize]).collect();

    // Scan vertices keyed by what they are: a template vertex, an edge point (canonical
    // edge, step from its smaller end), or an interior point (parent, i, j).
    #[derive(Hash, PartialEq, Eq, Clone, Copy)]
    enum Key {
        Corner(u32),
        Edge(u32, u32, u32),
        Inner(u32, u32, u32),
    }
    let mut index: HashMap<Key, u32> = HashMap::new();
    let mut positions: Vec<Vec3> = Vec::new();
    let mut truth_cyl: Vec<Vec2> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut tri_parent_uv: Vec<[Vec2; 3]> = Vec::new();
    let jitter = options.jitter.clamp(0.0, 0.45);

    // Bounds of the truth region for the cylindrical v.
    let (ymin, ymax) = truth[..region_end as usize].iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| (a.min(p.y), b.max(p.y)));
    let cyl = |p: Vec3| Vec2::new(0.5 + p.x.atan2(p.z) / std::f32::consts::TAU, (p.y - ymin) / (ymax - ymin));

    for (pi, &(t, puv)) in parents.iter().enumerate() {
        // Barycentric of grid point (i, j) with its key.
        let point = |i: usize, j: usize| -> (Key, [f32; 3]) {
            let k = n_split - i - j; // weight index of corner 0
            if i == 0 && j == 0 {
                return (Key::Corner(t[0]), [1.0, 0.0, 0.0]);
            }
            if i == n_split {
                return (Key::Corner(t[1]), [0.0, 1.0, 0.0]);
            }
            if j == n_split {
                return (Key::Corner(t[2]), [0.0, 0.0, 1.0]);
            }
            // On an edge: (a, b, steps from a) in this triangle's corner order.
            let edge = if j == 0 {
                Some((0usize, 1usize, i))
            } else if i == 0 {
                Some((0, 2, j))
            } else if k == 0 {
                Some((1, 2, j))
            } else {
                None
            };
            if let Some((a, b, s)) = edge {
                let (va, vb) = (t[a], t[b]);
                let (lo, s_lo) = if va < vb { (va, s) } else { (vb, n_split - s) };
                let hi = va.max(vb);
                let key = Key::Edge(lo, hi, s_lo as u32);
                let shift = (hash01(seed, (lo as u64, hi as u64, s_lo as u64)) - 0.5) * 2.0 * jitter;
                let f_lo = (s_lo as f32 + shift) / nf; // fraction from `lo`
                let f_a = if va < vb { f_lo } else { 1.0 - f_lo };
                let mut w = [0.0f32; 3];
                w[a] = 1.0 - f_a;
                w[b] = f_a;
                return (key, w);
            }
            let key = Key::Inner(pi as u32, i as u32, j as u32);
            let di = (hash01(seed, (pi as u64, i as u64, j as u64 * 2)) - 0.5) * 2.0 * jitter;
            let dj = (hash01(seed, (pi as u64, i as u64, j as u64 * 2 + 1)) - 0.5) * 2.0 * jitter;
            let (fi, fj) = ((i as f32 + di) / nf, (j as f32 + dj) / nf);
            (key, [1.0 - fi - fj, fi, fj])
        };
        let mut vertex = |i: usize, j: usize| -> (u32, [f32; 3]) {
            let (key, w) = point(i, j);
            let id = *index.entry(key).or_insert_with(|| {
                let p = truth[t[0] as usize] * w[0] + truth[t[1] as usize] * w[1] + truth[t[2] as usize] * w[2];
                let nrm = (normals[t[0] as usize] * w[0] + normals[t[1] as usize] * w[1] + normals[t[2] as usize] * w[2]).normalize_or_zero();
                let kk = match key {
                    Key::Corner(a) => (0u64, a as u64, 0u64),
                    Key::Edge(a, b, s) => (1 + a as u64, b as u64, s as u64),
                    Key::Inner(a, b, c) => ((1u64 << 40) + a as u64, b as u64, c as u64),
                };
                let noise = gauss(seed ^ 0x0153, kk) * options.noise_mm * 0.1;
                positions.push(p + nrm * noise);
                truth_cyl.push(cyl(p));
                positions.len() as u32 - 1
            });
            (id, w)
        };
        for i in 0..n_split {
            for j in 0..n_split - i {
                let mut emit = |c: [(usize, usize); 3]| {
                    let v = c.map(|(a, b)| vertex(a, b));
                    let w = v.map(|x| x.1);
                    let centroid: Vec3 = (0..3).map(|k| truth[t[0] as usize] * w[k][0] + truth[t[1] as usize] * w[k][1] + truth[t[2] as usize] * w[k][2]).sum::<Vec3>() / 3.0;
                    if options.neck_cut_y.is_some_and(|y| centroid.y < y) {
                        return;
                    }
                    if holes.iter().any(|h| (centroid - *h).length() < options.hole_radius_cm) {
                        return;
                    }
                    tris.push(v.map(|x| x.0));
                    tri_parent_uv.push(w.map(|b| puv[0] * b[0] + puv[1] * b[1] + puv[2] * b[2]));
                };
                emit([(i, j), (i + 1, j), (i, j + 1)]);
                if i + j + 1 < n_split {
                    emit([(i + 1, j), (i + 1, j + 1), (i, j + 1)]);
                }
            }
        }
    }

    // Drop vertices no kept triangle uses, and renumber in a shuffled order so that nothing
    // of the template's numbering survives.
    let mut used = vec![false; positions.len()];
    for t in &tris {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let mut order: Vec<u32> = (0..positions.len() as u32).filter(|&v| used[v as usize]).collect();
    use rand::seq::SliceRandom;
    order.shuffle(&mut rng);
    let mut remap = vec![u32::MAX; positions.len()];
    for (new, &old) in order.iter().enumerate() {
        remap[old as usize] = new as u32;
    }

    // Cylindrical UVs per corner; triangles across the back seam are unwrapped (u > 1).
    let raw_from_truth = Similarity {
        scale: options.motion.scale / options.units.to_cm(),
        rotation: options.motion.rotation,
        translation: options.motion.translation / options.units.to_cm(),
    };
    let mut uvs = Vec::with_capacity(tris.len() * 3);
    let mut corner_uv = Vec::with_capacity(tris.len());
    for (t, puv) in tris.iter().zip(&tri_parent_uv) {
        if options.layout == ScanLayout::Atlas {
            let tile = ((puv[0].x + puv[1].x + puv[2].x) / 3.0).floor().clamp(0.0, 1.0);
            let c = puv.map(|uv| ScanLayout::atlas_uv(uv, tile));
            corner_uv.push(c);
            uvs.extend_from_slice(&c);
            continue;
        }
        let mut c = t.map(|v| truth_cyl[v as usize]);
        let (lo, hi) = c.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
        if hi - lo > 0.5 {
            for p in &mut c {
                if p.x < 0.5 {
                    p.x += 1.0;
                }
            }
        }
        corner_uv.push(c);
        uvs.extend_from_slice(&c);
    }
    let mesh = Mesh {
        positions: order.iter().map(|&v| raw_from_truth.apply(positions[v as usize])).collect(),
        uvs,
        normals: Vec::new(),
        colors: Vec::new(),
        faces: Polygons {
            offsets: (0..=tris.len() as u32).map(|f| 3 * f).collect(),
            vertices: tris.iter().flat_map(|t| t.map(|v| remap[v as usize])).collect(),
            uvs: (0..3 * tris.len() as u32).collect(),
            normals: Vec::new(),
        },
        material_library: None,
        materials: Vec::new(),
        groups: Vec::new(),
    };
    let landmarks = template.landmarks().iter().map(|&v| raw_from_truth.apply(truth[v as usize])).collect();
    let albedo = options.albedo_size.map(|size| render_albedo(&corner_uv, &tri_parent_uv, size));
    SyntheticScan { mesh, raw_from_truth, landmarks, albedo, triangles: tris.len() }
}

/// Rasterizes the scan's triangles in its own UV layout, each texel taking the truth
/// albedo at the template UV interpolated over the triangle; empty texels are filled
/// from their neighbours so bilinear lookups near chart edges stay on skin.
fn render_albedo(corner_uv: &[[Vec2; 3]], parent_uv: &[[Vec2; 3]], size: usize) -> Texture {
    let mut tex = Texture::filled(size, size, 3, 0.0);
    let mut filled = vec![false; size * size];
    rasterize_uv(corner_uv, size, |i, t, b| {
        let puv = parent_uv[t];
        tex.data[i * 3..i * 3 + 3].copy_from_slice(&truth_albedo(puv[0] * b[0] + puv[1] * b[1] + puv[2] * b[2]));
        filled[i] = true;
    });
    crate::albedo::fill_from_neighbours(&mut tex, &mut filled, 8);
    tex
}

/// Visits, triangle after triangle, every texel of a `size²` map (row 0 at v = 1) whose
/// centre is inside a triangle of `corner_uv` (with a small tolerance, so shared edges
/// leave no gaps): `f(texel index, triangle, barycentrics)`. Columns wrap (a layout
/// unwrapped past u = 1).
pub fn rasterize_uv(corner_uv: &[[Vec2; 3]], size: usize, mut f: impl FnMut(usize, usize, [f32; 3])) {
    let s = size as f32;
    for (t, c) in corner_uv.iter().enumerate() {
        let p = c.map(|uv| Vec2::new(uv.x * s, (1.0 - uv.y) * s));
        let area = (p[1] - p[0]).perp_dot(p[2] - p[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo = p[0].min(p[1]).min(p[2]);
        let hi = p[0].max(p[1]).max(p[2]);
        for y in (lo.y - 0.5).floor().max(0.0) as usize..=((hi.y - 0.5).ceil().max(0.0) as usize).min(size - 1) {
            for xi in (lo.x - 0.5).floor() as i64..=(hi.x - 0.5).ceil() as i64 {
                let q = Vec2::new(xi as f32 + 0.5, y as f32 + 0.5);
                let b0 = (p[1] - q).perp_dot(p[2] - q) / area;
                let b1 = (p[2] - q).perp_dot(p[0] - q) / area;
                let b2 = 1.0 - b0 - b1;
                if b0 < -1e-3 || b1 < -1e-3 || b2 < -1e-3 {
                    continue;
                }
                f(y * size + xi.rem_euclid(size as i64) as usize, t, [b0, b1, b2]);
            }
        }
    }
}

/// A random rotation (uniform on SO(3)) from a seed.
pub fn random_rotation(seed: u64) -> glam::DMat3 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q = glam::DQuat::from_xyzw(
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng),
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng),
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng),
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng),
    )
    .normalize();
    glam::DMat3::from_quat(q)
}

/// Per-vertex errors (mm) of a registration against the truth over `vertices`, in the
/// truth's frame: the registered output is mapped back to raw scan coordinates and then
/// to the truth frame, so a wrong pose counts as error too.
pub fn errors_mm(registered: &[Vec3], output_from_scan: &Similarity, raw_from_truth: &Similarity, truth: &[Vec3], vertices: std::ops::Range<usize>) -> Vec<f64> {
    let to_truth = raw_from_truth.inverse().then_after(&output_from_scan.inverse());
    vertices.map(|i| (to_truth.apply_d(registered[i].as_dvec3()) - truth[i].as_dvec3()).length() * 10.0).collect()
}

/// Mean, 95th percentile and max of `e`.
pub fn summary(e: &[f64]) -> (f64, f64, f64) {
    let mut s = e.to_vec();
    s.sort_by(f64::total_cmp);
    let mean = s.iter().sum::<f64>() / s.len() as f64;
    (mean, s[((s.len() - 1) as f64 * 0.95).round() as usize], *s.last().unwrap())
}

/// A motion for tests: rotation `r`, translation `t` (cm).
pub fn motion(r: glam::DMat3, t: DVec3) -> Similarity {
    Similarity { scale: 1.0, rotation: r, translation: t }
}
