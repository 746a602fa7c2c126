//! Albedo transfer into the template's UV layout, and the residual heat map.
//!
//! For every texel of the Face (1001) and HeadNeck (1002) tiles, the registered surface
//! point under the texel is found (the template triangle and barycentrics from the UV
//! rasterization), its closest point on the scan gives a scan triangle and barycentrics,
//! and the scan's albedo is read bilinearly at the interpolated scan UV. A texel is
//! *reliable* when that closest point is near (≤ 3 × the median distance, at least 1 mm,
//! at most 3 mm), its normal agrees (≤ 60°) and it is not on the scan's boundary. The
//! other chart texels are filled by a membrane (Laplace) interpolation of the reliable
//! texels around them on the texel grid ([`fill_holes`]); texels outside the charts are
//! dilated ring by ring ([`fill_from_neighbours`]); a mask says which is which.

use crate::register::Registration;
use crate::solve::SparseSpd;
use crate::RegisterError;
use faer::sparse::Triplet;
use facerig_core::geometry_image::{TexelMap, UvLayout};
use facerig_core::{Progress, Template};
use facerig_textures::Texture;
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use serde::Serialize;

/// Mask values.
pub const MASK_RELIABLE: f32 = 1.0;
pub const MASK_FILLED: f32 = 0.5;
pub const MASK_OUTSIDE: f32 = 0.0;

pub struct AlbedoTile {
    /// UDIM number (1001 face, 1002 head and neck).
    pub udim: u32,
    pub albedo: Texture,
    /// One channel: [`MASK_RELIABLE`], [`MASK_FILLED`] (chart texel with no reliable match),
    /// [`MASK_OUTSIDE`] (no chart).
    pub mask: Texture,
    /// Chart texels (coverage 1, texel centre inside a triangle), and how many of them
    /// are reliable.
    pub chart_texels: usize,
    pub reliable_texels: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct AlbedoReport {
    pub size: usize,
    pub tiles: Vec<TileReport>,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct TileReport {
    pub udim: u32,
    pub chart_texels: usize,
    pub reliable_fraction: f64,
}

/// The two skin tiles' layouts: (UDIM, layout).
pub fn skin_layouts(template: &Template) -> Vec<(u32, UvLayout)> {
    let mut out = Vec::new();
    for (udim, name, tile_u) in [(1001u32, "Face", 0.0f32), (1002, "HeadNeck", 1.0)] {
        if let Some(p) = template.part(name) {
            out.push((udim, UvLayout::from_part(&template.neutral, p.faces.clone(), tile_u)));
        }
    }
    out
}

/// What a texel's lookup on the scan found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lookup {
    /// No template triangle under the texel or within the rasterization margin.
    Empty,
    /// No scan point within 3 mm.
    NoPoint,
    /// The closest scan point is on the scan's boundary (a hole, the neck cut).
    Boundary,
    /// The scan normal there is more than 60° from the registered surface's.
    Normal,
    /// Farther than the tile's limit (3 × the median distance, 1–3 mm).
    Far,
    Reliable,
}

/// One texel's lookup: the scan albedo at the closest scan point (also where it is not
/// used, for diagnostics), the distance (scan frame, cm) and the scan UV read.
#[derive(Clone, Copy, Debug)]
pub struct TexelSample {
    pub lookup: Lookup,
    pub colour: [f32; 3],
    pub distance: f32,
    pub scan_uv: Vec2,
    /// The scan triangle of the closest point (`u32::MAX` if none).
    pub scan_triangle: u32,
}

/// A tile's lookups before any filling.
pub struct SampledTile {
    pub udim: u32,
    pub map: TexelMap,
    pub samples: Vec<TexelSample>,
    /// The reliability distance limit (cm, scan frame).
    pub limit: f32,
}

impl SampledTile {
    /// Chart texels: coverage 1 (texel centre inside a triangle).
    pub fn in_chart(&self, i: usize) -> bool {
        self.map.coverage[i] == 1
    }
}

/// Looks every texel of the two skin tiles up on the scan (no filling).
pub fn sample_skin_tiles(
    template: &Template,
    registration: &Registration,
    scan_albedo: &Texture,
    size: usize,
    progress: &dyn Progress,
) -> Result<Vec<SampledTile>, RegisterError> {
    let frame = &registration.frame;
    let uvs = frame.scan.triangle_uvs.as_ref().ok_or_else(|| RegisterError::Scan {
        path: frame.scan.path.clone(),
        message: "the scan has no texture coordinates (vt): its albedo cannot be transferred".into(),
    })?;
    if scan_albedo.width == 0 || scan_albedo.height == 0 || scan_albedo.channels < 3 {
        return Err(RegisterError::Failed(format!(
            "the scan albedo is {}×{} with {} channels; an RGB(A) image is needed",
            scan_albedo.width, scan_albedo.height, scan_albedo.channels
        )));
    }
    let y = &registration.scan_frame_positions;
    let normals = crate::synthetic::vertex_normals(&template.neutral, y);
    let cos_max = 60f32.to_radians().cos();
    let layouts = skin_layouts(template);
    let mut tiles = Vec::new();
    progress.start("register: albedo", (layouts.len() * size) as u64);
    for (udim, layout) in layouts {
        let map: TexelMap = layout.texel_map(size);
        let empty = TexelSample { lookup: Lookup::Empty, colour: [0.0; 3], distance: f32::INFINITY, scan_uv: Vec2::ZERO, scan_triangle: u32::MAX };
        let mut samples: Vec<TexelSample> = (0..size)
            .into_par_iter()
            .flat_map_iter(|row| {
                let out: Vec<TexelSample> = (0..size)
                    .map(|x| {
                        let i = row * size + x;
                        let t = map.triangle[i];
                        if t == TexelMap::EMPTY {
                            return empty;
                        }
                        let b = map.weights[i];
                        let vs = layout.triangle_vertices(t as usize);
                        let p: Vec3 = (0..3).map(|k| y[vs[k] as usize] * b[k]).sum();
                        let n: Vec3 = (0..3).map(|k| normals[vs[k] as usize] * b[k]).sum::<Vec3>().normalize_or_zero();
                        let Some((m, boundary)) = frame.closest_with_boundary(p, 0.3) else {
                            return TexelSample { lookup: Lookup::NoPoint, ..empty };
                        };
                        let c = uvs[m.triangle as usize];
                        let uv = c[0] * m.bary[0] + c[1] * m.bary[1] + c[2] * m.bary[2];
                        let lookup = if boundary {
                            Lookup::Boundary
                        } else if m.normal.dot(n) < cos_max {
                            Lookup::Normal
                        } else {
                            Lookup::Reliable
                        };
                        TexelSample { lookup, colour: bilinear_wrap(scan_albedo, uv), distance: m.distance, scan_uv: uv, scan_triangle: m.triangle }
                    })
                    .collect();
                progress.advance(1);
                out
            })
            .collect();
        let mut d: Vec<f32> = samples.iter().filter(|s| s.lookup == Lookup::Reliable).map(|s| s.distance).collect();
        let limit = if d.is_empty() {
            0.0
        } else {
            let mid = d.len() / 2;
            (3.0 * *d.select_nth_unstable_by(mid, f32::total_cmp).1).clamp(0.1, 0.3)
        };
        for s in &mut samples {
            if s.lookup == Lookup::Reliable && s.distance > limit {
                s.lookup = Lookup::Far;
            }
        }
        tiles.push(SampledTile { udim, map, samples, limit });
    }
    progress.finish();
    Ok(tiles)
}

/// Transfers `scan_albedo` (linear RGB or RGBA; the scan's own UV layout) onto the
/// template's skin tiles at `size × size`: the reliable lookups of
/// [`sample_skin_tiles`], the other chart texels filled by [`fill_holes`] (a membrane
/// interpolation of their rim), the texels outside the charts by
/// [`fill_from_neighbours`] (so filtering at chart edges stays on skin).
pub fn transfer_albedo(
    template: &Template,
    registration: &Registration,
    scan_albedo: &Texture,
    size: usize,
    progress: &dyn Progress,
) -> Result<(Vec<AlbedoTile>, AlbedoReport), RegisterError> {
    let t0 = std::time::Instant::now();
    // The tiles are filled side by side (each one's largest hole is most of its time).
    let tiles: Vec<AlbedoTile> = sample_skin_tiles(template, registration, scan_albedo, size, progress)?
        .into_par_iter()
        .map(|tile| {
            let udim = tile.udim;
            let mut albedo = Texture::filled(size, size, 3, 0.0);
            let mut mask = Texture::filled(size, size, 1, MASK_OUTSIDE);
            let mut known = vec![false; size * size];
            let in_chart: Vec<bool> = (0..size * size).map(|i| tile.in_chart(i)).collect();
            let (mut chart, mut reliable) = (0usize, 0usize);
            for (i, s) in tile.samples.iter().enumerate() {
                if in_chart[i] {
                    chart += 1;
                    mask.data[i] = MASK_FILLED;
                }
                if s.lookup == Lookup::Reliable {
                    albedo.data[i * 3..i * 3 + 3].copy_from_slice(&s.colour);
                    known[i] = true;
                    if in_chart[i] {
                        reliable += 1;
                        mask.data[i] = MASK_RELIABLE;
                    }
                }
            }
            // A tile the scan does not reach at all (the head tile of a face-only patch) is
            // filled below with the skin the other tiles found.
            if known.iter().any(|&f| f) {
                fill_holes(&mut albedo, &mut known, &in_chart)?;
                fill_from_neighbours(&mut albedo, &mut known, usize::MAX);
            }
            Ok(AlbedoTile { udim, albedo, mask, chart_texels: chart, reliable_texels: reliable })
        })
        .collect::<Result<_, RegisterError>>()?;
    let mut tiles = tiles;
    let (sum, count) = tiles.iter().fold(([0.0f64; 3], 0usize), |(mut sum, count), t| {
        let mut n = 0;
        for (i, &m) in t.mask.data.iter().enumerate() {
            if m == MASK_RELIABLE {
                (0..3).for_each(|c| sum[c] += t.albedo.data[i * 3 + c] as f64);
                n += 1;
            }
        }
        (sum, count + n)
    });
    if count == 0 {
        return Err(RegisterError::Failed("albedo: no texel of the face or head found a reliable point on the scan (does the albedo belong to this scan, with its UVs?)".into()));
    }
    let mean = sum.map(|v| (v / count as f64) as f32);
    for t in tiles.iter_mut().filter(|t| t.reliable_texels == 0) {
        t.albedo.data.chunks_mut(3).for_each(|c| c.copy_from_slice(&mean));
    }
    let reports = tiles
        .iter()
        .map(|t| TileReport { udim: t.udim, chart_texels: t.chart_texels, reliable_fraction: t.reliable_texels as f64 / t.chart_texels.max(1) as f64 })
        .collect();
    Ok((tiles, AlbedoReport { size, tiles: reports, seconds: t0.elapsed().as_secs_f64() }))
}

/// Membrane (harmonic) fill: every texel of `region` that is not `known` gets the
/// solution of the discrete Laplace equation (5-point stencil) on the texel grid, with
/// the known texels around it as fixed values and no coupling to texels outside `region`
/// that are not known (a natural boundary at chart edges). Each 4-connected hole is one
/// sparse Cholesky solve (all channels at once), in parallel. Linear functions, and any
/// discrete-harmonic function, are reproduced exactly inside a hole. A hole that touches
/// no known texel is left unknown, and so are the texels of a very large hole farther
/// than [`RIM_BAND`] from its rim (see [`DIRECT_MAX`]). Filled texels become known.
pub fn fill_holes(t: &mut Texture, known: &mut [bool], region: &[bool]) -> Result<(), RegisterError> {
    fill_holes_with(t, known, region, DIRECT_MAX, RIM_BAND)
}

/// A hole larger than this many texels (only at texture sizes above 1024²: a neck cut on
/// the head tile is 174k texels at 1024²) is solved only within [`RIM_BAND`] texels of its
/// rim; the texels beyond are left unknown, for the ring fill. Why: the factorization's
/// time and memory grow faster than the hole (a band hole across a 4096² tile, 2.9M
/// texels: 44 s and 2.5 GB), and that far from the rim the membrane is close to the
/// rim's mean anyway.
const DIRECT_MAX: usize = 250_000;
const RIM_BAND: u32 = 128;

fn fill_holes_with(t: &mut Texture, known: &mut [bool], region: &[bool], direct_max: usize, band: u32) -> Result<(), RegisterError> {
    let (w, h, ch) = (t.width, t.height, t.channels);
    assert!(known.len() == w * h && region.len() == w * h);
    let neighbours = move |i: usize| {
        let (x, y) = (i % w, i / w);
        [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)].into_iter().flatten()
    };
    // 4-connected components of the unknown region texels; `local` is a texel's index
    // within its component.
    let components = |region: &[bool]| {
        let unknown = |i: usize| region[i] && !known[i];
        let mut local = vec![u32::MAX; w * h];
        let mut holes: Vec<Vec<usize>> = Vec::new();
        for s in 0..w * h {
            if !unknown(s) || local[s] != u32::MAX {
                continue;
            }
            local[s] = 0;
            let mut texels = vec![s];
            let mut k = 0;
            while k < texels.len() {
                let i = texels[k];
                k += 1;
                for j in neighbours(i) {
                    if unknown(j) && local[j] == u32::MAX {
                        local[j] = texels.len() as u32;
                        texels.push(j);
                    }
                }
            }
            holes.push(texels);
        }
        (holes, local)
    };
    let (mut holes, mut local) = components(region);
    // Large holes: keep the band along the rim (breadth-first from the texels next to a
    // known one), drop the rest from the region.
    let trimmed: Option<Vec<bool>> = holes.iter().any(|x| x.len() > direct_max).then(|| {
        let mut keep = region.to_vec();
        let mut depth = vec![u32::MAX; w * h];
        for texels in holes.iter().filter(|x| x.len() > direct_max) {
            let mut front: Vec<usize> = texels.iter().copied().filter(|&i| neighbours(i).any(|j| known[j])).collect();
            for &i in &front {
                depth[i] = 0;
            }
            for d in 1..band {
                let mut next = Vec::new();
                for &i in &front {
                    for j in neighbours(i) {
                        if local[j] != u32::MAX && depth[j] == u32::MAX && region[j] && !known[j] {
                            depth[j] = d;
                            next.push(j);
                        }
                    }
                }
                front = next;
            }
            for &i in texels {
                keep[i] = depth[i] != u32::MAX;
            }
        }
        keep
    });
    if let Some(keep) = &trimmed {
        (holes, local) = components(keep);
    }
    let region: &[bool] = trimmed.as_deref().unwrap_or(region);
    let (data, known_now): (&[f32], &[bool]) = (&t.data, known);
    let solved: Vec<Option<Vec<f64>>> = holes
        .par_iter()
        .map(|texels| {
            let n = texels.len();
            let mut lower = Vec::with_capacity(3 * n);
            let mut rhs = vec![0.0f64; n * ch];
            let mut anchored = false;
            for (r, &i) in texels.iter().enumerate() {
                let mut degree = 0.0;
                for j in neighbours(i) {
                    if known_now[j] {
                        degree += 1.0;
                        anchored = true;
                        for c in 0..ch {
                            rhs[c * n + r] += data[j * ch + c] as f64;
                        }
                    } else if region[j] {
                        degree += 1.0;
                        let col = local[j] as usize;
                        if col < r {
                            lower.push(Triplet::new(r, col, -1.0));
                        }
                    }
                }
                lower.push(Triplet::new(r, r, degree));
            }
            if !anchored {
                return Ok(None);
            }
            SparseSpd::new(n, &lower, "albedo hole fill")?.solve(&mut rhs, ch);
            Ok(Some(rhs))
        })
        .collect::<Result<_, RegisterError>>()?;
    for (texels, x) in holes.iter().zip(solved) {
        let Some(x) = x else { continue };
        let n = texels.len();
        for (r, &i) in texels.iter().enumerate() {
            for c in 0..ch {
                t.data[i * ch + c] = x[c * n + r] as f32;
            }
            known[i] = true;
        }
    }
    Ok(())
}

/// Bilinear lookup with wrapping (texture repeat), texel centres at half-integers, row 0
/// at v = 1.
pub fn bilinear_wrap(t: &Texture, uv: Vec2) -> [f32; 3] {
    let (w, h) = (t.width as f32, t.height as f32);
    let x = uv.x * w - 0.5;
    let y = (1.0 - uv.y) * h - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let wrap = |v: f32, n: usize| (v as i64).rem_euclid(n as i64) as usize;
    let mut out = [0.0f32; 3];
    for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
        for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
            let texel = t.texel(wrap(x0 + dx, t.width), wrap(y0 + dy, t.height));
            for c in 0..3 {
                out[c] += wx * wy * texel[c];
            }
        }
    }
    out
}

/// Fills texels where `filled` is false from their filled 8-neighbours, ring by ring
/// (each ring takes the mean of the previous one's), for at most `rings` rings.
pub fn fill_from_neighbours(t: &mut Texture, filled: &mut [bool], rings: usize) {
    let (w, h, ch) = (t.width, t.height, t.channels);
    let neighbours = |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        (-1i64..=1).flat_map(move |dy| (-1i64..=1).map(move |dx| (x + dx, y + dy))).filter(move |&(a, b)| (a, b) != (x, y) && a >= 0 && b >= 0 && a < w as i64 && b < h as i64).map(move |(a, b)| b as usize * w + a as usize)
    };
    let mut front: Vec<usize> = (0..w * h).filter(|&i| !filled[i] && neighbours(i).any(|j| filled[j])).collect();
    let mut queued = vec![false; w * h];
    for &i in &front {
        queued[i] = true;
    }
    let mut ring = 0;
    while !front.is_empty() && ring < rings {
        let values: Vec<Vec<f32>> = front
            .iter()
            .map(|&i| {
                let mut sum = vec![0.0f32; ch];
                let mut count = 0.0;
                for j in neighbours(i).filter(|&j| filled[j]) {
                    for c in 0..ch {
                        sum[c] += t.data[j * ch + c];
                    }
                    count += 1.0;
                }
                sum.iter().map(|s| s / count).collect()
            })
            .collect();
        for (&i, v) in front.iter().zip(&values) {
            t.data[i * ch..(i + 1) * ch].copy_from_slice(v);
            filled[i] = true;
        }
        let mut next = Vec::new();
        for &i in &front {
            for j in neighbours(i) {
                if !filled[j] && !queued[j] {
                    queued[j] = true;
                    next.push(j);
                }
            }
        }
        front = next;
        ring += 1;
    }
}

/// The heat map of per-vertex residuals (mm) over both skin tiles side by side
/// (`2·size × size`, tile 1001 left): blue 0 mm → green 0.5 → yellow 1 → red ≥ 2 mm,
/// grey where a triangle has a vertex without a match, black outside the charts.
pub fn residual_heatmap(template: &Template, residual_mm: &[f32], size: usize) -> Texture {
    let mut out = Texture::filled(2 * size, size, 3, 0.0);
    for (k, (_, layout)) in skin_layouts(template).into_iter().enumerate() {
        let map = layout.texel_map(size);
        for y in 0..size {
            for x in 0..size {
                let i = y * size + x;
                let t = map.triangle[i];
                if t == TexelMap::EMPTY || map.coverage[i] != 1 {
                    continue;
                }
                let vs = layout.triangle_vertices(t as usize);
                let b = map.weights[i];
                let r: f32 = (0..3).map(|c| residual_mm[vs[c] as usize] * b[c]).sum();
                let colour = if r.is_finite() { ramp(r) } else { [0.5, 0.5, 0.5] };
                out.texel_mut(k * size + x, y).copy_from_slice(&colour);
            }
        }
    }
    out
}

fn ramp(mm: f32) -> [f32; 3] {
    let stops: [(f32, [f32; 3]); 4] = [(0.0, [0.0, 0.1, 0.9]), (0.5, [0.0, 0.8, 0.2]), (1.0, [1.0, 0.9, 0.0]), (2.0, [0.9, 0.0, 0.0])];
    if mm >= 2.0 {
        return stops[3].1;
    }
    for w in stops.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if mm <= b {
            let f = ((mm - a) / (b - a)).clamp(0.0, 1.0);
            return std::array::from_fn(|c| ca[c] + f * (cb[c] - ca[c]));
        }
    }
    stops[3].1
}

/// PSNR (dB) of `a` against `b` over the texels where `mask` is set (values in [0, 1]).
pub fn psnr(a: &Texture, b: &Texture, mask: &[bool]) -> f64 {
    let ch = a.channels.min(b.channels).min(3);
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, &m) in mask.iter().enumerate() {
        if m {
            for c in 0..ch {
                let d = a.data[i * a.channels + c] as f64 - b.data[i * b.channels + c] as f64;
                se += d * d;
                n += 1;
            }
        }
    }
    if n == 0 {
        return f64::NAN;
    }
    10.0 * (1.0 / (se / n as f64).max(1e-20)).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An 80 × 60 grid with a chart (the region) inset by 3 texels, values `f` on it and
    /// a sentinel outside; `hole` texels unknown.
    fn grid(f: impl Fn(f32, f32) -> [f32; 3], hole: impl Fn(f32, f32) -> bool) -> (Texture, Vec<bool>, Vec<bool>) {
        let (w, h) = (80, 60);
        let region: Vec<bool> = (0..w * h).map(|i| (3..w - 3).contains(&(i % w)) && (3..h - 3).contains(&(i / w))).collect();
        let mut known = region.clone();
        let t = Texture::from_fn(w, h, 3, |x, y, out| {
            let (fx, fy) = (x as f32, y as f32);
            let i = y * w + x;
            if !region[i] {
                out.fill(9.0);
            } else if hole(fx, fy) {
                out.fill(-9.0);
                known[i] = false;
            } else {
                out.copy_from_slice(&f(fx, fy));
            }
        });
        (t, known, region)
    }

    #[test]
    fn membrane_fill_reproduces_linear_and_harmonic_functions_in_a_hole() {
        // Linear in red and green, x² − y² (discrete-harmonic) in blue.
        let f = |x: f32, y: f32| [0.2 + 0.004 * x + 0.002 * y, 0.7 - 0.005 * x + 0.001 * y, 0.3 + 1e-4 * ((x - 40.0).powi(2) - (y - 30.0).powi(2))];
        let disk = |x: f32, y: f32| (x - 40.0).powi(2) + (y - 30.0).powi(2) < 15.0f32.powi(2);
        let small = |x: f32, y: f32| (x - 12.0).abs() < 3.0 && (y - 10.0).abs() < 2.0;
        let (mut t, mut known, region) = grid(f, |x, y| disk(x, y) || small(x, y));
        let before = t.clone();
        let was_known = known.clone();
        fill_holes(&mut t, &mut known, &region).unwrap();
        let mut worst = 0.0f32;
        for y in 0..t.height {
            for x in 0..t.width {
                let i = y * t.width + x;
                if was_known[i] || !region[i] {
                    // Reliable texels, and texels outside the chart, are left as they were.
                    assert_eq!(t.texel(x, y), before.texel(x, y), "texel {x},{y} changed");
                    assert_eq!(known[i], was_known[i]);
                    continue;
                }
                assert!(known[i]);
                let truth = f(x as f32, y as f32);
                for c in 0..3 {
                    worst = worst.max((t.texel(x, y)[c] - truth[c]).abs());
                }
            }
        }
        assert!(worst < 1e-4, "largest error in the holes {worst}");
    }

    #[test]
    fn a_very_large_hole_is_solved_along_its_rim_only() {
        let f = |x: f32, y: f32| [0.2 + 0.004 * x + 0.002 * y, 0.7 - 0.005 * x + 0.001 * y, 0.3];
        let disk = |x: f32, y: f32| (x - 40.0).powi(2) + (y - 30.0).powi(2) < 15.0f32.powi(2);
        let (mut direct, mut known_d, region) = grid(f, disk);
        let (mut wide, mut known_w) = (direct.clone(), known_d.clone());
        let (mut narrow, mut known_n) = (direct.clone(), known_d.clone());
        fill_holes_with(&mut direct, &mut known_d, &region, usize::MAX, RIM_BAND).unwrap();
        // Over the size limit, a band that covers the hole: the same fill.
        fill_holes_with(&mut wide, &mut known_w, &region, 10, RIM_BAND).unwrap();
        assert_eq!(known_d, known_w);
        let worst = direct.data.iter().zip(&wide.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{worst}");
        // A band of 5 texels: the rim's texels are filled (between the rim's values), the
        // centre is left for the ring fill.
        fill_holes_with(&mut narrow, &mut known_n, &region, 10, 5).unwrap();
        let i = |x: usize, y: usize| y * 80 + x;
        assert!(known_n[i(40, 16)] && known_n[i(26, 30)] && !known_n[i(40, 30)]);
        for y in 0..60 {
            for x in 0..80 {
                if known_n[i(x, y)] && disk(x as f32, y as f32) {
                    let v = narrow.texel(x, y)[0];
                    assert!((0.3..0.55).contains(&v), "texel {x},{y}: {v}");
                }
            }
        }
    }

    #[test]
    fn membrane_fill_beats_the_ring_fill_on_a_smooth_function_and_keeps_to_the_chart() {
        // A smooth function that is not harmonic (wavelengths 150–190 texels); one hole
        // inside the chart, one on its edge (natural boundary: the sentinel outside must
        // not leak in), one chart island with no known texel (left unknown).
        let f = |x: f32, y: f32| {
            let g = 0.2 * (x / 25.0).sin() * (y / 30.0).cos();
            [0.4 + g, 0.5 - g, 0.2 + 0.5 * g]
        };
        let inner = |x: f32, y: f32| (x - 40.0).powi(2) + (y - 30.0).powi(2) < 12.0f32.powi(2);
        let edge = |x: f32, y: f32| x < 12.0 && (y - 30.0).abs() < 8.0;
        let (t0, known0, mut region) = grid(f, |x, y| inner(x, y) || edge(x, y));
        // The island: a 3 × 3 patch of the region cut off from the rest by non-chart texels.
        let (mut t, mut known) = (t0.clone(), known0.clone());
        for y in 50..55 {
            for x in 70..75 {
                let i = y * 80 + x;
                let island = (51..54).contains(&y) && (71..74).contains(&x);
                region[i] = island;
                known[i] = false;
            }
        }
        let (mut ring, mut ring_known) = (t.clone(), known.clone());
        fill_holes(&mut t, &mut known, &region).unwrap();
        fill_from_neighbours(&mut ring, &mut ring_known, usize::MAX);
        let (mut se_membrane, mut se_ring, mut n) = (0.0f64, 0.0f64, 0);
        for y in 0..60 {
            for x in 0..80 {
                let i = y * 80 + x;
                if !region[i] || known0[i] || (50..55).contains(&y) && (70..75).contains(&x) {
                    continue;
                }
                let truth = f(x as f32, y as f32);
                for c in 0..3 {
                    let v = t.texel(x, y)[c];
                    assert!(v.abs() < 1.0, "texel {x},{y}: {v} (sentinel leaked)");
                    se_membrane += ((v - truth[c]) as f64).powi(2);
                    se_ring += ((ring.texel(x, y)[c] - truth[c]) as f64).powi(2);
                    n += 1;
                }
            }
        }
        let (rms_membrane, rms_ring) = ((se_membrane / n as f64).sqrt(), (se_ring / n as f64).sqrt());
        eprintln!("membrane {rms_membrane:.4}, ring {rms_ring:.4}");
        assert!(rms_membrane < 0.5 * rms_ring && rms_membrane < 0.01, "membrane {rms_membrane:.4}, ring {rms_ring:.4}");
        assert!(!known[52 * 80 + 72], "an island with no known texel stays unknown");
    }
}

/// Texels a [`vertex_color_atlas`] may use (4096²): cells shrink with the triangle count.
const ATLAS_TEXELS: usize = 4096 * 4096;

/// A scan's vertex colours as an albedo texture with a UV layout of its own, so that the
/// detector's renders and the albedo transfer read a coloured scan as they read a scanned
/// texture. Each triangle (polygons fanned) gets a square cell of texels, 3 to 8 on a side
/// (within [`ATLAS_TEXELS`]), its corners at the centres of three of the cell's corner
/// texels: a bilinear read anywhere on the triangle stays inside its cell. Every texel of
/// the cell holds the triangle's colour interpolated at its centre (barycentrics clamped
/// to the triangle), decoded from the colours' sRGB to the linear values textures hold.
/// Returns the triangulated mesh with those UVs and the texture; `None` without colours,
/// or with colours that are all the same (some exporters write white or black for every
/// vertex: no face to see, and no albedo to transfer).
pub fn vertex_color_atlas(mesh: &facerig_core::Mesh) -> Option<(facerig_core::Mesh, Texture)> {
    if mesh.colors.is_empty() || mesh.colors.len() != mesh.positions.len() {
        return None;
    }
    let (lo, hi) = mesh.colors.iter().fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), c| (lo.min(*c), hi.max(*c)));
    if (hi - lo).max_element() < 1.0 / 64.0 {
        return None;
    }
    let triangles: Vec<[u32; 3]> = (0..mesh.faces.len())
        .flat_map(|f| {
            let c = mesh.faces.face(f);
            (1..c.len().saturating_sub(1)).map(move |k| [c[0], c[k], c[k + 1]])
        })
        .collect();
    if triangles.is_empty() {
        return None;
    }
    let cell = ((ATLAS_TEXELS / triangles.len()) as f64).sqrt().floor().clamp(3.0, 8.0) as usize;
    let columns = (triangles.len() as f64).sqrt().ceil() as usize;
    let rows = triangles.len().div_ceil(columns);
    let (width, height) = (columns * cell, rows * cell);
    let linear: Vec<[f32; 3]> = mesh.colors.iter().map(|c| c.to_array().map(|v| facerig_textures::io::png::srgb_to_linear(v as f64) as f32)).collect();
    let span = (cell - 1) as f32;
    let mut data = vec![0.0f32; width * height * 3];
    data.par_chunks_mut(width * 3 * cell).enumerate().for_each(|(row, band)| {
        for col in 0..columns {
            let Some(t) = triangles.get(row * columns + col) else { break };
            let [a, b, c] = t.map(|v| linear[v as usize]);
            for y in 0..cell {
                for x in 0..cell {
                    // Barycentrics of the texel centre: corner b along x, c along y.
                    let (wb, wc) = (x as f32 / span, y as f32 / span);
                    let (wb, wc) = if wb + wc > 1.0 { (wb / (wb + wc), wc / (wb + wc)) } else { (wb, wc) };
                    let wa = 1.0 - wb - wc;
                    let texel = &mut band[(y * width + col * cell + x) * 3..][..3];
                    for k in 0..3 {
                        texel[k] = wa * a[k] + wb * b[k] + wc * c[k];
                    }
                }
            }
        }
    });
    let mut out = facerig_core::Mesh { positions: mesh.positions.clone(), colors: mesh.colors.clone(), ..Default::default() };
    for (i, t) in triangles.iter().enumerate() {
        let (x0, y0) = ((i % columns * cell) as f32, (i / columns * cell) as f32);
        for (dx, dy) in [(0.5, 0.5), (cell as f32 - 0.5, 0.5), (0.5, cell as f32 - 0.5)] {
            out.uvs.push(Vec2::new((x0 + dx) / width as f32, 1.0 - (y0 + dy) / height as f32));
        }
        out.faces.vertices.extend_from_slice(t);
        out.faces.uvs.extend([3 * i as u32, 3 * i as u32 + 1, 3 * i as u32 + 2]);
        out.faces.offsets.push(out.faces.vertices.len() as u32);
    }
    Some((out, Texture::from_data(width, height, 3, data)))
}

#[cfg(test)]
mod atlas_tests {
    use super::*;
    use facerig_textures::io::png::srgb_to_linear;

    #[test]
    fn the_atlas_gives_back_the_interpolated_vertex_colours() {
        // A quad (fanned into two triangles) and a triangle, four different colours.
        let mut mesh = facerig_core::Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y, Vec3::new(2.0, 0.0, 0.0)],
            colors: vec![Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.8, 0.6, 0.2), Vec3::splat(0.5)],
            ..Default::default()
        };
        mesh.faces.vertices = vec![0, 1, 2, 3, 1, 4, 2];
        mesh.faces.offsets = vec![0, 4, 7];
        let (atlas, texture) = vertex_color_atlas(&mesh).unwrap();
        assert_eq!(atlas.faces.len(), 3);
        let lin = |c: Vec3| c.to_array().map(|v| srgb_to_linear(v as f64) as f32);
        for f in 0..atlas.faces.len() {
            let (v, t) = (atlas.faces.face(f), atlas.faces.face_uvs(f));
            for bary in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0 / 3.0; 3], [0.6, 0.3, 0.1]] {
                let uv: Vec2 = (0..3).map(|k| atlas.uvs[t[k] as usize] * bary[k]).sum();
                let want: Vec<f32> = (0..3).map(|ch| (0..3).map(|k| bary[k] * lin(mesh.colors[v[k] as usize])[ch]).sum()).collect();
                let got = bilinear_wrap(&texture, uv);
                assert!(got.iter().zip(&want).all(|(a, b)| (a - b).abs() < 0.02), "face {f} at {bary:?}: {got:?} vs {want:?}");
            }
        }
        assert!(vertex_color_atlas(&facerig_core::Mesh { colors: vec![Vec3::ONE; 5], ..mesh.clone() }).is_none(), "all white");
        assert!(vertex_color_atlas(&facerig_core::Mesh { colors: Vec::new(), ..mesh }).is_none());
    }
}
