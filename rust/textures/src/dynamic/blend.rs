//! The run-time blend (docs/design.md#runtime-blend):
//!
//! ```text
//! T = T_N + Σ_i α_i [Î_c,i (T_C − T_N) + Î_s,i (T_S − T_N)]
//! ```
//!
//! with `Î_c,i`, `Î_s,i` blendshape i's normalized influence ([`normalized_influence`]).
//! Evaluated factored, as the MaterialX network does: `a = Σ_i α_i Î_i` (two channels),
//! then `T = T_N + a_c (T_C − T_N) + a_s (T_S − T_N)` — 2 multiply-adds per shape and
//! texel instead of 2 per shape, texel and map channel. Each shape keeps only the bounding
//! box its influence reaches; the blend runs tile by tile (bands of rows in parallel), reading
//! only the patches of each shape that are not zero there, and skips shapes at weight 0.

use crate::io::Texture;
use rayon::prelude::*;

/// Normalized influence below this is dropped (0.1 % of the compress/stretch difference).
pub const INFLUENCE_CUTOFF: f32 = 1.0 / 1024.0;

/// A blendshape's influence at weight 1 over the reference influence of the
/// extraction: `Î = min(1, I / max(R, floor))^p` per channel, so a shape that strains a
/// texel as much as the expressions `T_C` (`T_S`) was made from gets 1 there. `floor`
/// keeps texels that no expression strained (R ≈ 0, where `T_C ≈ T_N` anyway) from
/// turning noise into full weight; an exponent `p > 1` keeps mild strain, which forms
/// no wrinkles, from fading in part of the strongest expressions' wrinkles. Values
/// under [`INFLUENCE_CUTOFF`] become 0: ICT's shapes move most of the face by a few
/// microns, and without the cut every shape would reach ~95 % of the tile's rows at 1K
/// (measured), which the row cropping then cannot skip.
pub fn normalized_influence(influence: &Texture, reference: &Texture, floor: f32, exponent: f32) -> Texture {
    assert_eq!((influence.width, influence.height, influence.channels), (reference.width, reference.height, 2));
    let data = influence.data.par_iter().zip(&reference.data).map(|(&i, &r)| {
            let v = (i / r.max(floor)).clamp(0.0, 1.0).powf(exponent);
            if v < INFLUENCE_CUTOFF {
                0.0
            } else {
                v
            }
        })
        .collect();
    Texture::from_data(influence.width, influence.height, 2, data)
}

/// One blendshape's normalized influence, kept over the bounding box of its non-zero
/// texels (most shapes strain a small part of the face).
#[derive(Clone, Debug)]
pub struct ShapeInfluence {
    pub name: String,
    /// First row and column held.
    pub row0: usize,
    pub col0: usize,
    /// Rows and columns held (0 × 0 for a shape that strains nothing).
    pub rows: usize,
    pub cols: usize,
    /// `rows × cols × 2` values (compress, stretch), row-major, as 16-bit codes of
    /// [0, 1] (`v / 65535`): what the rig's influence PNGs hold, and half the memory
    /// traffic of `f32` for a blend that is bound by it (a 4K rig holds ≈ 1.7 GB of codes).
    pub data: Vec<u16>,
}

/// The 16-bit code of a normalized influence value in [0, 1].
pub fn influence_code(v: f32) -> u16 {
    (v.clamp(0.0, 1.0) * 65535.0).round() as u16
}

const CODE_SCALE: f32 = 1.0 / 65535.0;

impl ShapeInfluence {
    /// Crops a full 2-channel map to its non-zero bounding box.
    pub fn new(name: &str, map: &Texture) -> ShapeInfluence {
        assert_eq!(map.channels, 2);
        let w = map.width;
        let (mut y0, mut y1, mut x0, mut x1) = (usize::MAX, 0, usize::MAX, 0);
        for y in 0..map.height {
            for x in 0..w {
                let i = 2 * (y * w + x);
                if map.data[i] != 0.0 || map.data[i + 1] != 0.0 {
                    (y0, y1, x0, x1) = (y0.min(y), y1.max(y + 1), x0.min(x), x1.max(x + 1));
                }
            }
        }
        if y0 == usize::MAX {
            return ShapeInfluence { name: name.into(), row0: 0, col0: 0, rows: 0, cols: 0, data: Vec::new() };
        }
        let mut data = Vec::with_capacity((y1 - y0) * (x1 - x0) * 2);
        for y in y0..y1 {
            data.extend(map.data[2 * (y * w + x0)..2 * (y * w + x1)].iter().map(|&v| influence_code(v)));
        }
        ShapeInfluence { name: name.into(), row0: y0, col0: x0, rows: y1 - y0, cols: x1 - x0, data }
    }

    /// The value pair at texel `(x, y)` of the full map.
    pub fn at(&self, x: usize, y: usize) -> [f32; 2] {
        if y < self.row0 || y >= self.row0 + self.rows || x < self.col0 || x >= self.col0 + self.cols {
            return [0.0, 0.0];
        }
        let i = 2 * ((y - self.row0) * self.cols + x - self.col0);
        [self.data[i] as f32 * CODE_SCALE, self.data[i + 1] as f32 * CODE_SCALE]
    }
}

/// One map kind's neutral and its compress and stretch differences.
#[derive(Clone, Debug)]
pub struct BlendMap {
    pub neutral: Texture,
    /// `T_C − T_N`
    pub compress: Texture,
    /// `T_S − T_N`
    pub stretch: Texture,
}

impl BlendMap {
    pub fn new(neutral: Texture, compress: &Texture, stretch: &Texture) -> BlendMap {
        for t in [compress, stretch] {
            assert_eq!((t.width, t.height, t.channels), (neutral.width, neutral.height, neutral.channels), "compress/stretch map size");
        }
        let diff = |t: &Texture| Texture::from_data(t.width, t.height, t.channels, t.data.iter().zip(&neutral.data).map(|(a, b)| a - b).collect());
        BlendMap { compress: diff(compress), stretch: diff(stretch), neutral }
    }
}

/// Rows per band (one parallel task) and columns per tile of the blend. A tile's
/// accumulator (`BAND × TILE × 2` f32, 16 KiB) stays in L1 while every shape reaching it
/// is added, and is applied to the maps right away, so the accumulated influence never
/// goes through memory.
const BAND: usize = 16;
const TILE: usize = 128;

/// The part of one shape's influence inside one tile that is not all zero: full-map
/// rows `y0..y1`, columns `x0..x1` (tight around the tile's non-zero codes).
#[derive(Clone, Copy, Debug)]
struct Patch {
    shape: usize,
    y0: usize,
    y1: usize,
    x0: usize,
    x1: usize,
}

/// Everything the run-time blend reads.
#[derive(Clone, Debug)]
pub struct Blender {
    pub width: usize,
    pub height: usize,
    pub maps: Vec<BlendMap>,
    pub shapes: Vec<ShapeInfluence>,
    /// Per band, per tile: the shapes' non-zero patches there, in `shapes` order (the
    /// order of the sum, so the result does not depend on the tiling). Most of a shape's
    /// bounding box is zero (its strain is a few patches of the face): the blend reads
    /// only these.
    patches: Vec<Vec<Vec<Patch>>>,
}

impl Blender {
    pub fn new(maps: Vec<BlendMap>, shapes: Vec<ShapeInfluence>) -> Blender {
        let (width, height) = maps.first().map(|m| (m.neutral.width, m.neutral.height)).expect("at least one map");
        for m in &maps {
            assert_eq!((m.neutral.width, m.neutral.height), (width, height), "every map has one size");
        }
        for s in &shapes {
            let fits = s.row0 + s.rows <= height && s.col0 + s.cols <= width && s.data.len() == 2 * s.rows * s.cols;
            assert!(fits, "influence of {} does not fit", s.name);
        }
        let tiles = width.div_ceil(TILE);
        let patches = (0..height.div_ceil(BAND))
            .into_par_iter()
            .map(|b| {
                let (by0, by1) = (b * BAND, ((b + 1) * BAND).min(height));
                let mut band: Vec<Vec<Patch>> = vec![Vec::new(); tiles];
                for (k, s) in shapes.iter().enumerate() {
                    let (y0, y1) = (by0.max(s.row0), by1.min(s.row0 + s.rows));
                    if y0 >= y1 {
                        continue;
                    }
                    for (c, tile) in band.iter_mut().enumerate() {
                        let (x0, x1) = ((c * TILE).max(s.col0), ((c + 1) * TILE).min(width).min(s.col0 + s.cols));
                        if x0 >= x1 {
                            continue;
                        }
                        let mut p = Patch { shape: k, y0: usize::MAX, y1: 0, x0: usize::MAX, x1: 0 };
                        for y in y0..y1 {
                            let row = &s.data[2 * ((y - s.row0) * s.cols + x0 - s.col0)..2 * ((y - s.row0) * s.cols + x1 - s.col0)];
                            let first = row.chunks_exact(2).position(|v| v != [0, 0]);
                            if let Some(first) = first {
                                let last = row.chunks_exact(2).rposition(|v| v != [0, 0]).unwrap();
                                (p.y0, p.y1) = (p.y0.min(y), y + 1);
                                (p.x0, p.x1) = (p.x0.min(x0 + first), p.x1.max(x0 + last + 1));
                            }
                        }
                        if p.y0 != usize::MAX {
                            tile.push(p);
                        }
                    }
                }
                band
            })
            .collect();
        Blender { width, height, maps, shapes, patches }
    }

    /// [`Blender::blend`] on weights as a user gave them: one per shape, each finite and
    /// within ±`facerig_core::weights::WEIGHT_LIMIT` (else refused naming the shape, or
    /// clamped under `OutOfRange::Clamp`), so 1e30 never becomes ±inf texels. `what`
    /// names the weights' source in errors.
    pub fn blend_checked(&self, weights: &[f32], policy: facerig_core::weights::OutOfRange, what: &str) -> Result<Vec<Texture>, String> {
        if weights.len() != self.shapes.len() {
            return Err(format!("{what}: {} weights, the rig's textures have {} blendshapes", weights.len(), self.shapes.len()));
        }
        let names: Vec<String> = self.shapes.iter().map(|s| s.name.clone()).collect();
        let mut w = weights.to_vec();
        facerig_core::weights::check_weights(&mut w, &names, policy, what)?;
        Ok(self.blend(&w))
    }

    /// The blended maps for one weight per shape (in `shapes` order).
    ///
    /// Per texel, in `f32`: `a = Σ_i (α_i / 65535) code_i` over the shapes in order
    /// (shapes at weight 0 and patches of zero codes skipped: adding `±0` changes no
    /// sum), then `T = T_N + (a_c ΔT_C + a_s ΔT_S)`, or `T_N` itself where `a = 0`. No
    /// reassociation and no fused multiply-add, so the result is the same bit for bit
    /// whatever the tiling or thread count (tested against the per-texel equation).
    pub fn blend(&self, weights: &[f32]) -> Vec<Texture> {
        assert_eq!(weights.len(), self.shapes.len(), "one weight per blendshape");
        let w = self.width;
        // Weights scaled to the 16-bit codes, so the inner loop is one multiply-add.
        let scaled: Vec<f32> = weights.iter().map(|&a| a * CODE_SCALE).collect();
        // Zero-filled allocations are fresh pages, first touched by the band that writes them.
        let mut out: Vec<Vec<f32>> = self.maps.iter().map(|m| vec![0.0; m.neutral.data.len()]).collect();
        let mut bands: Vec<Vec<&mut [f32]>> = (0..self.patches.len()).map(|_| Vec::with_capacity(out.len())).collect();
        for (m, o) in self.maps.iter().zip(out.iter_mut()) {
            for (band, chunk) in bands.iter_mut().zip(o.chunks_mut(BAND * w * m.neutral.channels)) {
                band.push(chunk);
            }
        }
        bands.into_par_iter().enumerate().for_each(|(b, mut dst)| {
            // The same code compiled for AVX2 where the CPU has it (8 lanes instead of
            // SSE2's 4; no FMA, which would change the rounding).
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU was just checked to have AVX2.
                return unsafe { self.blend_band_avx2(b, &mut dst, &scaled) };
            }
            self.blend_band(b, &mut dst, &scaled);
        });
        self.maps.iter().zip(out).map(|(m, data)| Texture::from_data(w, self.height, m.neutral.channels, data)).collect()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn blend_band_avx2(&self, b: usize, dst: &mut [&mut [f32]], scaled: &[f32]) {
        self.blend_band(b, dst, scaled)
    }

    /// Band `b` of every map into `dst` (that band's rows of each output).
    #[inline(always)]
    fn blend_band(&self, b: usize, dst: &mut [&mut [f32]], scaled: &[f32]) {
        let w = self.width;
        let y0 = b * BAND;
        let rows = dst[0].len() / (w * self.maps[0].neutral.channels);
        let mut acc = [0.0f32; BAND * TILE * 2];
        for (c, patches) in self.patches[b].iter().enumerate() {
            let (x0, x1) = (c * TILE, ((c + 1) * TILE).min(w));
            let tw = x1 - x0;
            let mut any = false;
            for p in patches {
                let a = scaled[p.shape];
                if a == 0.0 {
                    continue;
                }
                if !any {
                    acc[..2 * rows * tw].fill(0.0);
                    any = true;
                }
                let s = &self.shapes[p.shape];
                let n = 2 * (p.x1 - p.x0);
                for y in p.y0..p.y1 {
                    let from = 2 * ((y - s.row0) * s.cols + p.x0 - s.col0);
                    let to = 2 * ((y - y0) * tw + p.x0 - x0);
                    accumulate(&mut acc[to..to + n], &s.data[from..from + n], a);
                }
            }
            for (m, d) in self.maps.iter().zip(dst.iter_mut()) {
                let ch = m.neutral.channels;
                for r in 0..rows {
                    let i = ((y0 + r) * w + x0) * ch;
                    let (o, n) = (&mut d[(r * w + x0) * ch..(r * w + x1) * ch], &m.neutral.data[i..i + tw * ch]);
                    if any {
                        let (dc, ds) = (&m.compress.data[i..i + tw * ch], &m.stretch.data[i..i + tw * ch]);
                        let a = &acc[2 * r * tw..2 * (r + 1) * tw];
                        // Constant channel counts, so each call is unrolled for its maps.
                        match ch {
                            1 => apply(o, n, dc, ds, a, 1),
                            3 => apply(o, n, dc, ds, a, 3),
                            _ => apply(o, n, dc, ds, a, ch),
                        }
                    } else {
                        o.copy_from_slice(n);
                    }
                }
            }
        }
    }
}

/// `acc += a · code` over one patch row: equal-length slices, so the loop has no bounds
/// checks and vectorizes (u16 → f32 conversion, multiply, add).
#[inline(always)]
fn accumulate(acc: &mut [f32], codes: &[u16], a: f32) {
    for (d, &v) in acc.iter_mut().zip(codes) {
        *d += a * v as f32;
    }
}

/// One tile row of one map: `o = n + (a_c dc + a_s ds)` per texel and channel, `o = n`
/// where both accumulated influences are 0 (so a neutral `-0.0` stays `-0.0`), as a
/// select rather than a branch so the loop vectorizes. Inlined where `ch` is a constant.
#[inline(always)]
fn apply(o: &mut [f32], n: &[f32], dc: &[f32], ds: &[f32], acc: &[f32], ch: usize) {
    let texels = o.chunks_exact_mut(ch).zip(n.chunks_exact(ch)).zip(dc.chunks_exact(ch).zip(ds.chunks_exact(ch))).zip(acc.chunks_exact(2));
    for (((o, n), (dc, ds)), a) in texels {
        let (ac, asx) = (a[0], a[1]);
        let keep = ac == 0.0 && asx == 0.0;
        for q in 0..ch {
            let v = n[q] + (ac * dc[q] + asx * ds[q]);
            o[q] = if keep { n[q] } else { v };
        }
    }
}
