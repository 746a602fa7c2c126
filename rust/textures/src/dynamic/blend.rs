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
//! box its influence reaches, shapes at weight 0 are skipped, and rows run in parallel.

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

/// Everything the run-time blend reads.
#[derive(Clone, Debug)]
pub struct Blender {
    pub width: usize,
    pub height: usize,
    pub maps: Vec<BlendMap>,
    pub shapes: Vec<ShapeInfluence>,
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
        Blender { width, height, maps, shapes }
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
    pub fn blend(&self, weights: &[f32]) -> Vec<Texture> {
        assert_eq!(weights.len(), self.shapes.len(), "one weight per blendshape");
        let (w, h) = (self.width, self.height);
        // Rows per task: enough to amortize the per-task shape loop.
        const BAND: usize = 16;
        let mut out: Vec<Texture> = self.maps.iter().map(|m| m.neutral.clone()).collect();
        // Weights scaled to the 16-bit codes, so the inner loop is one multiply-add.
        let active: Vec<(&ShapeInfluence, f32)> =
            self.shapes.iter().zip(weights).filter(|(s, &a)| a != 0.0 && !s.data.is_empty()).map(|(s, &a)| (s, a * CODE_SCALE)).collect();
        if active.is_empty() {
            return out;
        }
        let acc_bands: Vec<(usize, Vec<f32>)> = (0..h.div_ceil(BAND))
            .into_par_iter()
            .filter_map(|b| {
                let (y0, y1) = (b * BAND, ((b + 1) * BAND).min(h));
                let mut acc: Option<Vec<f32>> = None;
                for (s, a) in &active {
                    let (lo, hi) = (y0.max(s.row0), y1.min(s.row0 + s.rows));
                    if lo >= hi {
                        continue;
                    }
                    let acc = acc.get_or_insert_with(|| vec![0.0; (y1 - y0) * w * 2]);
                    for y in lo..hi {
                        let src = &s.data[2 * (y - s.row0) * s.cols..2 * (y - s.row0 + 1) * s.cols];
                        let start = 2 * ((y - y0) * w + s.col0);
                        for (d, &v) in acc[start..start + 2 * s.cols].iter_mut().zip(src) {
                            *d += a * v as f32;
                        }
                    }
                }
                acc.map(|a| (y0, a))
            })
            .collect();
        for (m, t) in self.maps.iter().zip(out.iter_mut()) {
            let ch = t.channels;
            let band_len = BAND * w * ch;
            let bands: Vec<(usize, &mut [f32])> = t.data.chunks_mut(band_len).enumerate().map(|(b, d)| (b * BAND, d)).collect();
            let mut by_row: std::collections::HashMap<usize, &Vec<f32>> = acc_bands.iter().map(|(y, a)| (*y, a)).collect();
            let work: Vec<(usize, &mut [f32], &Vec<f32>)> = bands.into_iter().filter_map(|(y0, d)| by_row.remove(&y0).map(|a| (y0, d, a))).collect();
            work.into_par_iter().for_each(|(y0, d, acc)| {
                let base = y0 * w * ch;
                for (p, px) in d.chunks_exact_mut(ch).enumerate() {
                    let (ac, asx) = (acc[2 * p], acc[2 * p + 1]);
                    if ac == 0.0 && asx == 0.0 {
                        continue;
                    }
                    let i = base + p * ch;
                    for q in 0..ch {
                        px[q] += ac * m.compress.data[i + q] + asx * m.stretch.data[i + q];
                    }
                }
            });
        }
        out
    }
}
