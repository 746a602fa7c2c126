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
/// goes through memory. Wide and short rather than square: the blend streams nine map
/// arrays and three outputs, and long runs of each row keep the prefetchers ahead (at 4K,
/// side by side: 2 × 1024 1.12× faster than 4 × 512 with all weights on, which was 1.19×
/// faster than 16 × 128 with few; docs/performance.md).
const BAND: usize = 2;
const TILE: usize = 1024;

/// Full-map rows `y0..y1`, columns `x0..x1` (empty when either range is).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Rect {
    y0: usize,
    y1: usize,
    x0: usize,
    x1: usize,
}

impl Rect {
    const EMPTY: Rect = Rect { y0: usize::MAX, y1: 0, x0: usize::MAX, x1: 0 };

    fn is_empty(self) -> bool {
        self.y0 >= self.y1 || self.x0 >= self.x1
    }

    fn union(self, o: Rect) -> Rect {
        Rect { y0: self.y0.min(o.y0), y1: self.y1.max(o.y1), x0: self.x0.min(o.x0), x1: self.x1.max(o.x1) }
    }

    fn texels(self) -> usize {
        if self.is_empty() {
            0
        } else {
            (self.y1 - self.y0) * (self.x1 - self.x0)
        }
    }
}

/// The part of one shape's influence inside one tile that is not all zero (tight around
/// the tile's non-zero codes).
#[derive(Clone, Copy, Debug)]
struct Patch {
    shape: usize,
    rect: Rect,
}

/// Tells each [`Blended`] which blender's neutral maps its untouched texels hold.
static NEXT_BLENDER_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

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
    id: u64,
}

/// Blended maps kept between blends, so that a sequence of blends (an animation) writes
/// into the same pages instead of fresh ones (a fresh 4K output is 335 MB of page faults
/// and kernel zeroing), and so that a blend writes only what changed from the neutral:
/// per tile it records the rectangle that may differ from the neutral maps; everything
/// outside it holds the neutral bit for bit. A blend computes the rectangle its active
/// shapes reach and copies the neutral back over the rest of the last one, so tiles that
/// no active shape touches, then or now, are not read or written at all.
#[derive(Clone, Debug)]
pub struct Blended {
    maps: Vec<Texture>,
    /// Per band, per tile, as in [`Blender`]'s patches.
    written: Vec<Vec<Rect>>,
    /// The [`Blender`] whose neutral the texels outside `written` hold (0: none).
    blender: u64,
}

impl Blended {
    /// The blended maps, in the blender's map order.
    pub fn maps(&self) -> &[Texture] {
        &self.maps
    }

    pub fn into_maps(self) -> Vec<Texture> {
        self.maps
    }
}

/// How the influence of a [`Blender`] is laid out (what one blend at all weights ≠ 0 reads).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BlendLayout {
    pub texels: usize,
    /// Texels of the shapes' bounding boxes, summed over shapes.
    pub box_texels: usize,
    /// Texels of the per-tile patches the blend reads, summed over shapes.
    pub patch_texels: usize,
    /// Texels where a shape's codes are not both zero, summed over shapes.
    pub nonzero_texels: usize,
    /// Texels with non-zero influence of at least one shape.
    pub touched_texels: usize,
    /// `histogram[k]`: texels where exactly `k` shapes have non-zero influence.
    pub histogram: Vec<usize>,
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
                        let mut rect = Rect::EMPTY;
                        for y in y0..y1 {
                            let row = &s.data[2 * ((y - s.row0) * s.cols + x0 - s.col0)..2 * ((y - s.row0) * s.cols + x1 - s.col0)];
                            let first = row.chunks_exact(2).position(|v| v != [0, 0]);
                            if let Some(first) = first {
                                let last = row.chunks_exact(2).rposition(|v| v != [0, 0]).unwrap();
                                rect = rect.union(Rect { y0: y, y1: y + 1, x0: x0 + first, x1: x0 + last + 1 });
                            }
                        }
                        if !rect.is_empty() {
                            tile.push(Patch { shape: k, rect });
                        }
                    }
                }
                band
            })
            .collect();
        let id = NEXT_BLENDER_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Blender { width, height, maps, shapes, patches, id }
    }

    /// What the influence holds and what a blend reads of it (for the benchmark and docs).
    pub fn layout(&self) -> BlendLayout {
        let w = self.width;
        let mut count = vec![0u8; w * self.height];
        let mut nonzero_texels = 0;
        for s in &self.shapes {
            for y in 0..s.rows {
                for (x, v) in s.data[2 * y * s.cols..2 * (y + 1) * s.cols].chunks_exact(2).enumerate() {
                    if v != [0, 0] {
                        nonzero_texels += 1;
                        count[(s.row0 + y) * w + s.col0 + x] += 1;
                    }
                }
            }
        }
        let mut histogram = vec![0; self.shapes.len() + 1];
        for &k in &count {
            histogram[k as usize] += 1;
        }
        BlendLayout {
            texels: w * self.height,
            box_texels: self.shapes.iter().map(|s| s.rows * s.cols).sum(),
            patch_texels: self.patches.iter().flatten().flatten().map(|p| p.rect.texels()).sum(),
            nonzero_texels,
            touched_texels: count.len() - histogram[0],
            histogram,
        }
    }

    /// An output to [`Blender::blend_into`]: zero-filled maps (untouched pages, whose
    /// contents the first blend writes in full).
    pub fn output(&self) -> Blended {
        let maps = self.maps.iter().map(|m| Texture::filled(self.width, self.height, m.neutral.channels, 0.0)).collect();
        Blended { maps, written: self.full_tiles(), blender: 0 }
    }

    /// Every tile's whole rectangle (its contents unknown).
    fn full_tiles(&self) -> Vec<Vec<Rect>> {
        let (w, h) = (self.width, self.height);
        (0..self.patches.len())
            .map(|b| (0..w.div_ceil(TILE)).map(|c| Rect { y0: b * BAND, y1: ((b + 1) * BAND).min(h), x0: c * TILE, x1: ((c + 1) * TILE).min(w) }).collect())
            .collect()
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

    /// The blended maps for one weight per shape (in `shapes` order), in fresh memory;
    /// [`Blender::blend_into`] for a sequence of blends.
    pub fn blend(&self, weights: &[f32]) -> Vec<Texture> {
        let mut out = self.output();
        self.blend_into(weights, &mut out);
        out.into_maps()
    }

    /// The blended maps for one weight per shape (in `shapes` order), written into `out`
    /// (from [`Blender::output`]; one made by another blender is rewritten in full).
    ///
    /// Per texel, in `f32`: `a = Σ_i (α_i / 65535) code_i` over the shapes in order
    /// (shapes at weight 0 and patches of zero codes skipped: adding `±0` changes no
    /// sum), then `T = T_N + (a_c ΔT_C + a_s ΔT_S)`, or `T_N` itself where `a = 0`
    /// (which is every texel outside the active shapes' patches). No reassociation and
    /// no fused multiply-add, so the result is the same bit for bit whatever the tiling,
    /// thread count or earlier contents of `out` (tested against the per-texel equation).
    pub fn blend_into(&self, weights: &[f32], out: &mut Blended) {
        assert_eq!(weights.len(), self.shapes.len(), "one weight per blendshape");
        let w = self.width;
        let fits = out.maps.len() == self.maps.len()
            && out.maps.iter().zip(&self.maps).all(|(o, m)| (o.width, o.height, o.channels) == (w, self.height, m.neutral.channels));
        assert!(fits, "the output was made for maps of another size (Blender::output)");
        if out.blender != self.id {
            out.written = self.full_tiles();
            out.blender = self.id;
        }
        // Weights scaled to the 16-bit codes, so the inner loop is one multiply-add.
        let scaled: Vec<f32> = weights.iter().map(|&a| a * CODE_SCALE).collect();
        let mut bands: Vec<Vec<&mut [f32]>> = (0..self.patches.len()).map(|_| Vec::with_capacity(out.maps.len())).collect();
        for (m, o) in self.maps.iter().zip(out.maps.iter_mut()) {
            for (band, chunk) in bands.iter_mut().zip(o.data.chunks_mut(BAND * w * m.neutral.channels)) {
                band.push(chunk);
            }
        }
        bands.into_par_iter().zip(out.written.par_iter_mut()).enumerate().for_each(|(b, (mut dst, written))| {
            // The same code compiled for AVX2 where the CPU has it (8 lanes instead of
            // SSE2's 4; no FMA, which would change the rounding).
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU was just checked to have AVX2.
                return unsafe { self.blend_band_avx2(b, &mut dst, written, &scaled) };
            }
            self.blend_band(b, &mut dst, written, &scaled);
        });
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn blend_band_avx2(&self, b: usize, dst: &mut [&mut [f32]], written: &mut [Rect], scaled: &[f32]) {
        self.blend_band(b, dst, written, scaled)
    }

    /// Band `b` of every map into `dst` (that band's rows of each output); `written`:
    /// the band's tiles' rectangles that may differ from the neutral, updated.
    #[inline(always)]
    fn blend_band(&self, b: usize, dst: &mut [&mut [f32]], written: &mut [Rect], scaled: &[f32]) {
        let w = self.width;
        let y0 = b * BAND;
        let mut acc = [0.0f32; BAND * TILE * 2];
        for (patches, old) in self.patches[b].iter().zip(written.iter_mut()) {
            // The active shapes' rectangle: the only texels that can differ from the neutral.
            let u = patches.iter().filter(|p| scaled[p.shape] != 0.0).fold(Rect::EMPTY, |u, p| u.union(p.rect));
            if !u.is_empty() {
                let uw = u.x1 - u.x0;
                acc[..2 * (u.y1 - u.y0) * uw].fill(0.0);
                for p in patches {
                    let a = scaled[p.shape];
                    if a == 0.0 {
                        continue;
                    }
                    let (s, r) = (&self.shapes[p.shape], p.rect);
                    let n = 2 * (r.x1 - r.x0);
                    for y in r.y0..r.y1 {
                        let from = 2 * ((y - s.row0) * s.cols + r.x0 - s.col0);
                        let to = 2 * ((y - u.y0) * uw + r.x0 - u.x0);
                        accumulate(&mut acc[to..to + n], &s.data[from..from + n], a);
                    }
                }
                for (m, d) in self.maps.iter().zip(dst.iter_mut()) {
                    let ch = m.neutral.channels;
                    for y in u.y0..u.y1 {
                        let i = (y * w + u.x0) * ch;
                        let o = &mut d[((y - y0) * w + u.x0) * ch..((y - y0) * w + u.x1) * ch];
                        let span = i..i + uw * ch;
                        let (n, dc, ds) = (&m.neutral.data[span.clone()], &m.compress.data[span.clone()], &m.stretch.data[span]);
                        let a = &acc[2 * (y - u.y0) * uw..2 * (y - u.y0 + 1) * uw];
                        // Constant channel counts, so each call is unrolled for its maps.
                        match ch {
                            1 => apply(o, n, dc, ds, a, 1),
                            3 => apply(o, n, dc, ds, a, 3),
                            _ => apply(o, n, dc, ds, a, ch),
                        }
                    }
                }
            }
            // The neutral back over what the last blend wrote and this one did not.
            if !old.is_empty() {
                for (m, d) in self.maps.iter().zip(dst.iter_mut()) {
                    let ch = m.neutral.channels;
                    let mut restore = |y: usize, x0: usize, x1: usize| {
                        if x0 < x1 {
                            let o = ((y - y0) * w + x0) * ch..((y - y0) * w + x1) * ch;
                            d[o].copy_from_slice(&m.neutral.data[(y * w + x0) * ch..(y * w + x1) * ch]);
                        }
                    };
                    for y in old.y0..old.y1 {
                        if (u.y0..u.y1).contains(&y) {
                            restore(y, old.x0, old.x1.min(u.x0));
                            restore(y, old.x0.max(u.x1), old.x1);
                        } else {
                            restore(y, old.x0, old.x1);
                        }
                    }
                }
            }
            *old = u;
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
