//! Albedo transfer into the template's UV layout, and the residual heat map.
//!
//! For every texel of the Face (1001) and HeadNeck (1002) tiles, the registered surface
//! point under the texel is found (the template triangle and barycentrics from the UV
//! rasterization), its closest point on the scan gives a scan triangle and barycentrics,
//! and the scan's albedo is read bilinearly at the interpolated scan UV. A texel is
//! *reliable* when that closest point is near (≤ 3 × the median distance, at least 1 mm,
//! at most 3 mm), its normal agrees (≤ 60°) and it is not on the scan's boundary; the
//! others are filled from their neighbours (breadth-first, each ring the mean of the
//! previous), and a mask says which is which.

use crate::register::Registration;
use crate::RegisterError;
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

/// Transfers `scan_albedo` (linear RGB or RGBA; the scan's own UV layout) onto the
/// template's skin tiles at `size × size`.
pub fn transfer_albedo(
    template: &Template,
    registration: &Registration,
    scan_albedo: &Texture,
    size: usize,
    progress: &dyn Progress,
) -> Result<(Vec<AlbedoTile>, AlbedoReport), RegisterError> {
    let t0 = std::time::Instant::now();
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
    let mut reports = Vec::new();
    progress.start("register: albedo", (layouts.len() * size) as u64);
    for (udim, layout) in layouts {
        let map: TexelMap = layout.texel_map(size);
        // Per texel: Some((colour, distance, normal ok)) where the closest point is usable.
        let rows: Vec<Vec<Option<([f32; 3], f32)>>> = (0..size)
            .into_par_iter()
            .map(|row| {
                let out = (0..size)
                    .map(|x| {
                        let i = row * size + x;
                        let t = map.triangle[i];
                        if t == TexelMap::EMPTY {
                            return None;
                        }
                        let b = map.weights[i];
                        let vs = layout.triangle_vertices(t as usize);
                        let p: Vec3 = (0..3).map(|k| y[vs[k] as usize] * b[k]).sum();
                        let n: Vec3 = (0..3).map(|k| normals[vs[k] as usize] * b[k]).sum::<Vec3>().normalize_or_zero();
                        let m = frame.closest(p, 0.3)?;
                        if m.normal.dot(n) < cos_max {
                            return None;
                        }
                        let c = uvs[m.triangle as usize];
                        let uv = c[0] * m.bary[0] + c[1] * m.bary[1] + c[2] * m.bary[2];
                        Some((bilinear_wrap(scan_albedo, uv), m.distance))
                    })
                    .collect();
                progress.advance(1);
                out
            })
            .collect();
        let mut d: Vec<f32> = rows.iter().flatten().flatten().map(|v| v.1).collect();
        let limit = if d.is_empty() {
            0.0
        } else {
            let mid = d.len() / 2;
            (3.0 * *d.select_nth_unstable_by(mid, f32::total_cmp).1).clamp(0.1, 0.3)
        };
        let mut albedo = Texture::filled(size, size, 3, 0.0);
        let mut mask = Texture::filled(size, size, 1, MASK_OUTSIDE);
        let mut filled = vec![false; size * size];
        let (mut chart, mut reliable) = (0usize, 0usize);
        for (row, r) in rows.iter().enumerate() {
            for (x, v) in r.iter().enumerate() {
                let i = row * size + x;
                let in_chart = map.coverage[i] == 1;
                if in_chart {
                    chart += 1;
                    mask.data[i] = MASK_FILLED;
                }
                if let Some((c, dist)) = v {
                    if *dist <= limit {
                        albedo.texel_mut(x, row).copy_from_slice(c);
                        filled[i] = true;
                        if in_chart {
                            reliable += 1;
                            mask.data[i] = MASK_RELIABLE;
                        }
                    }
                }
            }
        }
        if !filled.iter().any(|&f| f) {
            return Err(RegisterError::Failed(format!("albedo tile {udim}: no texel found a reliable point on the scan")));
        }
        fill_from_neighbours(&mut albedo, &mut filled, usize::MAX);
        reports.push(TileReport { udim, chart_texels: chart, reliable_fraction: reliable as f64 / chart.max(1) as f64 });
        tiles.push(AlbedoTile { udim, albedo, mask, chart_texels: chart, reliable_texels: reliable });
    }
    progress.finish();
    Ok((tiles, AlbedoReport { size, tiles: reports, seconds: t0.elapsed().as_secs_f64() }))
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
