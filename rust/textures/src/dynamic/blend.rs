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

/// How a [`Blender`] holds one map's values (what a blend reads of it per texel and channel).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum MapStorage {
    /// `T_N`, `T_C − T_N`, `T_S − T_N` as `f32`: 12 B.
    F32,
    /// `T_N`, `T_C`, `T_S` as IEEE half floats, `T_C − T_N` and `T_S − T_N` computed from
    /// them in `f32` as they are read: 6 B. Chosen only where that gives back every given
    /// value bit for bit (the specular and displacement files are half EXR).
    F16,
}

impl MapStorage {
    /// Bytes a blend reads per texel and channel.
    pub fn bytes(self) -> usize {
        match self {
            MapStorage::F32 => 12,
            MapStorage::F16 => 6,
        }
    }
}

#[derive(Clone, Debug)]
enum MapValues {
    F32 { neutral: Vec<f32>, compress: Vec<f32>, stretch: Vec<f32> },
    F16 { neutral: Vec<u16>, compress: Vec<u16>, stretch: Vec<u16> },
}

/// One map as the blend reads it.
#[derive(Clone, Debug)]
struct StoredMap {
    channels: usize,
    values: MapValues,
}

impl StoredMap {
    /// Half floats where they hold `m` exactly (see [`MapStorage::F16`]), else `f32`; in
    /// fresh memory either way (huge pages, [`zeroed_huge`]).
    fn new(m: BlendMap) -> StoredMap {
        let n = &m.neutral.data;
        let halves = |value: &(dyn Fn(usize) -> Option<u16> + Sync)| -> Option<Vec<u16>> {
            let mut out = zeroed_huge::<u16>(n.len());
            out.par_iter_mut().enumerate().try_for_each(|(i, h)| value(i).map(|v| *h = v))?;
            Some(out)
        };
        // A difference d is held as the half of n + d when n and that half give d back.
        let diff_halves = |d: &[f32]| halves(&|i| f16_exact(n[i] + d[i]).filter(|&h| (f16_to_f32(h) - n[i]).to_bits() == d[i].to_bits()));
        let f16 = halves(&|i| f16_exact(n[i])).and_then(|nh| Some((nh, diff_halves(&m.compress.data)?, diff_halves(&m.stretch.data)?)));
        let values = match f16 {
            Some((neutral, compress, stretch)) => MapValues::F16 { neutral, compress, stretch },
            None => {
                let copy = |v: &[f32]| {
                    let mut out = zeroed_huge::<f32>(v.len());
                    out.par_iter_mut().zip(v).for_each(|(o, &x)| *o = x);
                    out
                };
                MapValues::F32 { neutral: copy(n), compress: copy(&m.compress.data), stretch: copy(&m.stretch.data) }
            }
        };
        StoredMap { channels: m.neutral.channels, values }
    }

    fn storage(&self) -> MapStorage {
        match self.values {
            MapValues::F32 { .. } => MapStorage::F32,
            MapValues::F16 { .. } => MapStorage::F16,
        }
    }

    /// `o = T_N + (a_c ΔT_C + a_s ΔT_S)` over `span` (values, texel-major) of the map.
    #[inline(always)]
    fn apply(&self, o: &mut [f32], span: std::ops::Range<usize>, ac: &[f32], asx: &[f32]) {
        // Constant channel counts, so each call is unrolled for its maps.
        match (&self.values, self.channels) {
            (MapValues::F32 { neutral, compress, stretch }, ch) => {
                let (n, dc, ds) = (&neutral[span.clone()], &compress[span.clone()], &stretch[span]);
                match ch {
                    1 => apply(o, n, dc, ds, ac, asx, 1, |n, dc, ds| [n, dc, ds]),
                    3 => apply(o, n, dc, ds, ac, asx, 3, |n, dc, ds| [n, dc, ds]),
                    _ => apply(o, n, dc, ds, ac, asx, ch, |n, dc, ds| [n, dc, ds]),
                }
            }
            (MapValues::F16 { neutral, compress, stretch }, ch) => {
                let (n, c, s) = (&neutral[span.clone()], &compress[span.clone()], &stretch[span]);
                match ch {
                    1 => apply(o, n, c, s, ac, asx, 1, half_values),
                    3 => apply(o, n, c, s, ac, asx, 3, half_values),
                    _ => apply(o, n, c, s, ac, asx, ch, half_values),
                }
            }
        }
    }

    /// `o = T_N` over `span`.
    fn neutral_into(&self, o: &mut [f32], span: std::ops::Range<usize>) {
        match &self.values {
            MapValues::F32 { neutral, .. } => o.copy_from_slice(&neutral[span]),
            MapValues::F16 { neutral, .. } => o.iter_mut().zip(&neutral[span]).for_each(|(o, &h)| *o = f16_to_f32(h)),
        }
    }
}

/// `[T_N, T_C − T_N, T_S − T_N]` from the halves of `T_N`, `T_C`, `T_S`.
#[inline(always)]
fn half_values(n: u16, c: u16, s: u16) -> [f32; 3] {
    let n = f16_to_f32(n);
    [n, f16_to_f32(c) - n, f16_to_f32(s) - n]
}

/// The `f32` of IEEE half-float bits, exact, branch-free so that loops over it vectorize:
/// the magnitude's bits moved to `f32`'s exponent and mantissa places and scaled by
/// 2^112 (exact for normal and subnormal halves), infinities and NaNs given `f32`'s
/// all-ones exponent.
#[inline(always)]
pub fn f16_to_f32(h: u16) -> f32 {
    let h = h as u32;
    let magnitude = f32::from_bits((h & 0x7fff) << 13) * f32::from_bits(0x7780_0000);
    let special = if h & 0x7c00 == 0x7c00 { 0x7f80_0000 } else { 0 };
    f32::from_bits(magnitude.to_bits() | special | ((h & 0x8000) << 16))
}

/// The half-float bits of `v` if `v` is one exactly (finite), else `None`.
pub fn f16_exact(v: f32) -> Option<u16> {
    let b = v.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let (e, m) = (((b >> 23) & 0xff) as i32 - 127, b & 0x7f_ffff);
    let h = if v == 0.0 {
        sign
    } else if !v.is_finite() || e > 15 {
        return None;
    } else if e >= -14 {
        if m & 0x1fff != 0 {
            return None;
        }
        sign | (((e + 15) as u16) << 10) | (m >> 13) as u16
    } else {
        // A subnormal half: k × 2^-24 with k < 1024.
        let k = v.abs() * 16_777_216.0;
        if k.fract() != 0.0 || k >= 1024.0 {
            return None;
        }
        sign | k as u16
    };
    (f16_to_f32(h).to_bits() == b).then_some(h)
}

/// A zero-filled vector whose pages the kernel may back with 2 MiB pages (Linux
/// transparent huge pages in `madvise` mode, which NumPy asks for on its arrays too):
/// the memory is `calloc`'s fresh mapping, advised before any page of it is touched. On
/// this VM faulting 256 MB in took 400–520 ms with 4 KiB pages and 60–66 ms with huge
/// pages (a fresh 4K output is 335 MB), and the blend's streams miss the TLB less.
fn zeroed_huge<T: Copy + Default>(n: usize) -> Vec<T> {
    let mut v = vec![T::default(); n];
    #[cfg(target_os = "linux")]
    {
        extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: std::ffi::c_int) -> std::ffi::c_int;
        }
        const MADV_HUGEPAGE: std::ffi::c_int = 14;
        const HUGE: usize = 2 << 20;
        let start = (v.as_mut_ptr() as usize).next_multiple_of(HUGE);
        let end = (v.as_mut_ptr() as usize + n * std::mem::size_of::<T>()) & !(HUGE - 1);
        if end > start {
            // SAFETY: the range lies inside `v`'s allocation; the advice changes how its
            // pages are backed, never their contents. A refusal (no THP) leaves 4 KiB pages.
            unsafe { madvise(start as *mut std::ffi::c_void, end - start, MADV_HUGEPAGE) };
        }
    }
    v
}

/// Rows per band (one parallel task) and columns per tile of the blend. A tile's
/// accumulators (`2 × BAND × TILE` f32, 32 KiB) stay in L1–L2 while every shape reaching
/// it is added, and are applied to the maps right away, so the accumulated influence never
/// goes through memory. Wide and short rather than square: the blend streams the maps
/// and outputs, and long runs of each row keep the prefetchers ahead (at 4K, side by
/// side: 2 × 2048 1.08× faster than 2 × 1024 with all weights on and with few, which was
/// 1.12× faster than 4 × 512 with all on, which was 1.19× faster than 16 × 128 with few;
/// docs/performance.md).
const BAND: usize = 2;
pub const TILE: usize = 2048;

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

/// One run of one channel of one shape's influence along one row of one tile: from its
/// first non-zero code to its last, split where [`GAP`] or more zero codes lie between.
#[derive(Clone, Copy, Debug)]
struct Patch {
    /// `shape << 1 | channel` (channel 0: compress, 1: stretch).
    key: u32,
    y: u32,
    x0: u32,
    x1: u32,
    /// Its `x1 − x0` codes start here, counted from its band's first in [`Blender`]'s `codes`.
    offset: u32,
}

impl Patch {
    fn shape(self) -> usize {
        (self.key >> 1) as usize
    }

    fn channel(self) -> usize {
        (self.key & 1) as usize
    }

    fn rect(self) -> Rect {
        Rect { y0: self.y as usize, y1: self.y as usize + 1, x0: self.x0 as usize, x1: self.x1 as usize }
    }
}

/// One shape's patches in one tile: `patches[start..end]`, within `rect`.
#[derive(Clone, Copy, Debug)]
struct ShapeSpan {
    shape: u32,
    start: u32,
    end: u32,
    rect: Rect,
}

/// The [`ShapeSpan`]s of one tile's patches (in shape order, as the patches are).
fn shape_spans(patches: &[Patch]) -> Vec<ShapeSpan> {
    let mut spans: Vec<ShapeSpan> = Vec::new();
    for (i, p) in patches.iter().enumerate() {
        match spans.last_mut() {
            Some(g) if g.shape as usize == p.shape() => {
                g.end = i as u32 + 1;
                g.rect = g.rect.union(p.rect());
            }
            _ => spans.push(ShapeSpan { shape: p.shape() as u32, start: i as u32, end: i as u32 + 1, rect: p.rect() }),
        }
    }
    spans
}

/// Zero codes inside a row's influence that end a run (a new run costs about what reading
/// this many codes does: a loop set-up against 2 B each from memory).
const GAP: usize = 32;

/// The runs of `channel`'s non-zero codes in one row (`codes` interleaved compress,
/// stretch), as column ranges from `x0` (the row's first column).
fn runs(codes: &[u16], channel: usize, x0: usize, mut push: impl FnMut(usize, usize)) {
    let mut run: Option<(usize, usize)> = None;
    for (x, v) in codes.chunks_exact(2).enumerate() {
        if v[channel] == 0 {
            continue;
        }
        run = match run {
            Some((a, last)) if x - last <= GAP => Some((a, x)),
            Some((a, last)) => {
                push(x0 + a, x0 + last + 1);
                Some((x, x))
            }
            None => Some((x, x)),
        };
    }
    if let Some((a, last)) = run {
        push(x0 + a, x0 + last + 1);
    }
}

/// Tells each [`Blended`] which blender's neutral maps its untouched texels hold.
static NEXT_BLENDER_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

/// Everything the run-time blend reads, laid out in the order it reads it.
#[derive(Clone, Debug)]
pub struct Blender {
    pub width: usize,
    pub height: usize,
    names: Vec<String>,
    /// Each shape's bounding box (for [`Blender::layout`]).
    boxes: Vec<Rect>,
    maps: Vec<StoredMap>,
    /// Per band, per tile: each shape's runs of non-zero codes there, per channel, in
    /// `shapes` order, compress before stretch (the order of each channel's sum, so the
    /// result does not depend on the tiling). Most of a shape's bounding box is zero (its
    /// strain is a few patches of the face), and where one channel is strained the other
    /// mostly is not: the blend reads only these.
    patches: Vec<Vec<Vec<Patch>>>,
    /// Per band, per tile: the shapes that reach it, each with its patches' range there and
    /// their rectangle, so a blend finds the active shapes' patches without reading the
    /// others' (a frame of an animation has a few shapes on).
    shape_spans: Vec<Vec<Vec<ShapeSpan>>>,
    /// Where each band's codes start in `codes`.
    band_start: Vec<usize>,
    /// Every patch's codes, in the order the blend reads them (band by band, tile by tile,
    /// patch by patch): one sequential stream instead of one per shape.
    codes: Vec<u16>,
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
    /// Codes (one channel of one texel, 2 B) of the per-tile, per-channel patches the
    /// blend reads, summed over shapes.
    pub patch_codes: usize,
    /// Codes that are not zero, summed over shapes.
    pub nonzero_codes: usize,
    /// Texels where a shape's codes are not both zero, summed over shapes.
    pub nonzero_texels: usize,
    /// Texels with non-zero influence of at least one shape.
    pub touched_texels: usize,
    /// `histogram[k]`: texels where exactly `k` shapes have non-zero influence.
    pub histogram: Vec<usize>,
    /// How each map is held, and the bytes per texel a blend reads of all maps.
    pub map_storage: Vec<MapStorage>,
    pub map_bytes_per_texel: usize,
}

impl Blender {
    pub fn new(maps: Vec<BlendMap>, shapes: Vec<ShapeInfluence>) -> Blender {
        let (width, height) = maps.first().map(|m| (m.neutral.width, m.neutral.height)).expect("at least one map");
        for m in &maps {
            assert_eq!((m.neutral.width, m.neutral.height), (width, height), "every map has one size");
            assert!((1..=SPREAD).contains(&m.neutral.channels), "a map of 1 to {SPREAD} channels");
        }
        for s in &shapes {
            let fits = s.row0 + s.rows <= height && s.col0 + s.cols <= width && s.data.len() == 2 * s.rows * s.cols;
            assert!(fits, "influence of {} does not fit", s.name);
        }
        let tiles = width.div_ceil(TILE);
        assert!(shapes.len() < 1 << 31 && width < u32::MAX as usize && height < u32::MAX as usize, "a blend this large");
        let mut patches: Vec<Vec<Vec<Patch>>> = (0..height.div_ceil(BAND))
            .into_par_iter()
            .map(|b| {
                let (by0, by1) = (b * BAND, ((b + 1) * BAND).min(height));
                let mut band: Vec<Vec<Patch>> = vec![Vec::new(); tiles];
                for (k, s) in shapes.iter().enumerate() {
                    let (y0, y1) = (by0.max(s.row0), by1.min(s.row0 + s.rows));
                    for (c, tile) in band.iter_mut().enumerate() {
                        let (x0, x1) = ((c * TILE).max(s.col0), ((c + 1) * TILE).min(width).min(s.col0 + s.cols));
                        if x0 >= x1 {
                            continue;
                        }
                        for channel in 0..2 {
                            for y in y0..y1 {
                                let row = &s.data[2 * ((y - s.row0) * s.cols + x0 - s.col0)..2 * ((y - s.row0) * s.cols + x1 - s.col0)];
                                let key = (k << 1 | channel) as u32;
                                runs(row, channel, x0, |a, e| tile.push(Patch { key, y: y as u32, x0: a as u32, x1: e as u32, offset: 0 }));
                            }
                        }
                    }
                }
                band
            })
            .collect();
        // The codes in the order the blend reads them, each band's in one piece.
        let mut band_start = Vec::with_capacity(patches.len());
        let mut total = 0;
        for band in &mut patches {
            band_start.push(total);
            let mut at = 0usize;
            for p in band.iter_mut().flatten() {
                p.offset = u32::try_from(at).expect("a band's codes fit u32 offsets");
                at += (p.x1 - p.x0) as usize;
            }
            total += at;
        }
        let mut codes = zeroed_huge::<u16>(total);
        let mut pieces = Vec::with_capacity(patches.len());
        let mut rest = &mut codes[..];
        for (b, &start) in band_start.iter().enumerate() {
            let end = band_start.get(b + 1).copied().unwrap_or(total);
            let (piece, r) = rest.split_at_mut(end - start);
            pieces.push(piece);
            rest = r;
        }
        pieces.into_par_iter().zip(&patches).for_each(|(piece, band)| {
            for p in band.iter().flatten() {
                let (s, r, c) = (&shapes[p.shape()], p.rect(), p.channel());
                let from = 2 * ((r.y0 - s.row0) * s.cols + r.x0 - s.col0);
                let to = &mut piece[p.offset as usize..p.offset as usize + r.x1 - r.x0];
                for (d, v) in to.iter_mut().zip(s.data[from..from + 2 * (r.x1 - r.x0)].chunks_exact(2)) {
                    *d = v[c];
                }
            }
        });
        let boxes = shapes.iter().map(|s| Rect { y0: s.row0, y1: s.row0 + s.rows, x0: s.col0, x1: s.col0 + s.cols }).collect();
        let names = shapes.into_iter().map(|s| s.name).collect();
        let maps = maps.into_iter().map(StoredMap::new).collect();
        let id = NEXT_BLENDER_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let shape_spans = patches.par_iter().map(|band| band.iter().map(|tile| shape_spans(tile)).collect()).collect();
        Blender { width, height, names, boxes, maps, patches, shape_spans, band_start, codes, id }
    }

    /// The shapes' names, in the order of the weights.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// How each map is held ([`MapStorage`]), in the blender's map order.
    pub fn map_storage(&self) -> Vec<MapStorage> {
        self.maps.iter().map(StoredMap::storage).collect()
    }

    /// What the influence holds and what a blend reads of it (for the benchmark and docs).
    pub fn layout(&self) -> BlendLayout {
        let w = self.width;
        let mut count = vec![0u32; w * self.height];
        // The last shape (+ 1) counted at each texel: a shape's two channels' patches in a
        // tile are next to each other, so a texel is counted once per shape.
        let mut last = vec![0u32; w * self.height];
        let (mut nonzero_codes, mut nonzero_texels) = (0, 0);
        for (band, &start) in self.patches.iter().zip(&self.band_start) {
            for p in band.iter().flatten() {
                let (r, from) = (p.rect(), start + p.offset as usize);
                for (x, &v) in self.codes[from..from + r.x1 - r.x0].iter().enumerate() {
                    let t = r.y0 * w + r.x0 + x;
                    if v != 0 {
                        nonzero_codes += 1;
                        if last[t] != p.shape() as u32 + 1 {
                            last[t] = p.shape() as u32 + 1;
                            count[t] += 1;
                            nonzero_texels += 1;
                        }
                    }
                }
            }
        }
        let mut histogram = vec![0; self.names.len() + 1];
        for &k in &count {
            histogram[k as usize] += 1;
        }
        let map_storage = self.map_storage();
        BlendLayout {
            texels: w * self.height,
            box_texels: self.boxes.iter().map(|b| b.texels()).sum(),
            patch_codes: self.codes.len(),
            nonzero_codes,
            nonzero_texels,
            touched_texels: count.len() - histogram[0],
            histogram,
            map_bytes_per_texel: self.maps.iter().zip(&map_storage).map(|(m, s)| m.channels * s.bytes()).sum(),
            map_storage,
        }
    }

    /// An output to [`Blender::blend_into`]: zero-filled maps (untouched pages, whose
    /// contents the first blend writes in full).
    pub fn output(&self) -> Blended {
        let maps = self.maps.iter().map(|m| Texture::from_data(self.width, self.height, m.channels, zeroed_huge(self.width * self.height * m.channels))).collect();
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
        let mut out = self.output();
        self.blend_into_checked(weights, policy, what, &mut out)?;
        Ok(out.into_maps())
    }

    /// [`Blender::blend_into`] on weights as a user gave them, checked as
    /// [`Blender::blend_checked`] does.
    pub fn blend_into_checked(&self, weights: &[f32], policy: facerig_core::weights::OutOfRange, what: &str, out: &mut Blended) -> Result<(), String> {
        if weights.len() != self.names.len() {
            return Err(format!("{what}: {} weights, the rig's textures have {} blendshapes", weights.len(), self.names.len()));
        }
        let mut w = weights.to_vec();
        facerig_core::weights::check_weights(&mut w, &self.names, policy, what)?;
        self.blend_into(&w, out);
        Ok(())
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
    /// Per texel, in `f32`: `a = Σ_i (α_i / 65535) code_i` per channel over the shapes in
    /// order (shapes at weight 0 and patches of zero codes skipped: adding `±0` changes no
    /// sum), then `T = T_N + (a_c ΔT_C + a_s ΔT_S)`, or `T_N` itself where `a = 0`
    /// (which is every texel outside the active shapes' patches), with `ΔT` as stored
    /// ([`MapStorage`]: the given differences, or the same bits computed from exact halves).
    /// No reassociation and no fused multiply-add, so the result is the same bit for bit
    /// whatever the tiling, thread count, storage or earlier contents of `out` (tested
    /// against the per-texel equation).
    pub fn blend_into(&self, weights: &[f32], out: &mut Blended) {
        assert_eq!(weights.len(), self.names.len(), "one weight per blendshape");
        let w = self.width;
        let fits = out.maps.len() == self.maps.len()
            && out.maps.iter().zip(&self.maps).all(|(o, m)| (o.width, o.height, o.channels) == (w, self.height, m.channels));
        assert!(fits, "the output was made for maps of another size (Blender::output)");
        if out.blender != self.id {
            out.written = self.full_tiles();
            out.blender = self.id;
        }
        // Weights scaled to the 16-bit codes, so the inner loop is one multiply-add.
        let scaled: Vec<f32> = weights.iter().map(|&a| a * CODE_SCALE).collect();
        let mut bands: Vec<Vec<&mut [f32]>> = (0..self.patches.len()).map(|_| Vec::with_capacity(out.maps.len())).collect();
        for (m, o) in self.maps.iter().zip(out.maps.iter_mut()) {
            for (band, chunk) in bands.iter_mut().zip(o.data.chunks_mut(BAND * w * m.channels)) {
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
        // Compress and stretch accumulators, one per channel as the patches are.
        let codes = &self.codes[self.band_start[b]..];
        let mut acc = [[0.0f32; BAND * TILE]; 2];
        for ((patches, spans), old) in self.patches[b].iter().zip(&self.shape_spans[b]).zip(written.iter_mut()) {
            let active = || spans.iter().filter(|g| scaled[g.shape as usize] != 0.0);
            // The active shapes' rectangle: the only texels that can differ from the neutral.
            let u = active().fold(Rect::EMPTY, |u, g| u.union(g.rect));
            if !u.is_empty() {
                let uw = u.x1 - u.x0;
                let len = (u.y1 - u.y0) * uw;
                acc[0][..len].fill(0.0);
                acc[1][..len].fill(0.0);
                for g in active() {
                    let a = scaled[g.shape as usize];
                    for p in &patches[g.start as usize..g.end as usize] {
                        let (r, n) = (p.rect(), (p.x1 - p.x0) as usize);
                        let to = (r.y0 - u.y0) * uw + r.x0 - u.x0;
                        accumulate(&mut acc[p.channel()][to..to + n], &codes[p.offset as usize..p.offset as usize + n], a);
                    }
                }
                for (m, d) in self.maps.iter().zip(dst.iter_mut()) {
                    let ch = m.channels;
                    for y in u.y0..u.y1 {
                        let o = &mut d[((y - y0) * w + u.x0) * ch..((y - y0) * w + u.x1) * ch];
                        let row = (y - u.y0) * uw..(y - u.y0 + 1) * uw;
                        m.apply(o, (y * w + u.x0) * ch..(y * w + u.x1) * ch, &acc[0][row.clone()], &acc[1][row]);
                    }
                }
            }
            // The neutral back over what the last blend wrote and this one did not.
            if !old.is_empty() {
                for (m, d) in self.maps.iter().zip(dst.iter_mut()) {
                    let ch = m.channels;
                    let mut restore = |y: usize, x0: usize, x1: usize| {
                        if x0 < x1 {
                            m.neutral_into(&mut d[((y - y0) * w + x0) * ch..((y - y0) * w + x1) * ch], (y * w + x0) * ch..(y * w + x1) * ch);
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

/// One tile row of one map: `o = n + (a_c dc + a_s ds)` per texel and channel, with
/// `[n, dc, ds]` the neutral and differences `values` makes of the stored ones, `o = n`
/// where both accumulated influences are 0 (so a neutral `-0.0` stays `-0.0`), as a
/// select rather than a branch so the loop vectorizes. Inlined where `ch` is a constant.
///
/// A map of several channels is interleaved (RGB texel by texel) while the influences are
/// one per texel, and LLVM leaves that loop scalar (measured: the albedo's scalar loop was
/// ~45 % of a 4K blend). So the influences are first spread to one per value over a chunk
/// of texels, in L1, and the chunk is blended as one flat run of values: the same
/// operations on the same operands in the same order, so the same bits.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn apply<T: Copy>(o: &mut [f32], n: &[T], c: &[T], s: &[T], ac: &[f32], asx: &[f32], ch: usize, values: impl Fn(T, T, T) -> [f32; 3]) {
    if ch == 1 {
        return apply_flat(o, n, c, s, ac, asx, &values);
    }
    let texels_per_chunk = SPREAD / ch;
    let mut spread = [[0.0f32; SPREAD]; 2];
    let [spread_c, spread_s] = &mut spread;
    let values_per_chunk = texels_per_chunk * ch;
    let chunks = o.chunks_mut(values_per_chunk).zip(n.chunks(values_per_chunk)).zip(c.chunks(values_per_chunk).zip(s.chunks(values_per_chunk)));
    for ((((o, n), (c, s)), ac), asx) in chunks.zip(ac.chunks(texels_per_chunk)).zip(asx.chunks(texels_per_chunk)) {
        let len = o.len();
        let (sc, ss) = (&mut spread_c[..len], &mut spread_s[..len]);
        for ((sc, ss), (&a, &b)) in sc.chunks_exact_mut(ch).zip(ss.chunks_exact_mut(ch)).zip(ac.iter().zip(asx)) {
            sc.fill(a);
            ss.fill(b);
        }
        apply_flat(o, n, c, s, sc, ss, &values);
    }
}

/// Values per chunk of [`apply`]: its spread influences (2 × 4 KiB) stay in L1. Also the
/// most channels a map may have.
const SPREAD: usize = 1024;

/// `o = n + (a_c dc + a_s ds)` value by value, `o = n` where both influences are 0: all
/// slices of one length, so the loop has no bounds checks and vectorizes.
#[inline(always)]
fn apply_flat<T: Copy>(o: &mut [f32], n: &[T], c: &[T], s: &[T], ac: &[f32], asx: &[f32], values: &impl Fn(T, T, T) -> [f32; 3]) {
    let len = o.len();
    let (n, c, s, ac, asx) = (&n[..len], &c[..len], &s[..len], &ac[..len], &asx[..len]);
    for i in 0..len {
        let [n, dc, ds] = values(n[i], c[i], s[i]);
        let (ac, asx) = (ac[i], asx[i]);
        let v = n + (ac * dc + asx * ds);
        o[i] = if ac == 0.0 && asx == 0.0 { n } else { v };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every half-float bit pattern decodes to its value (from the format's definition, in
    /// f64) and is found exact again; values between halves are not.
    #[test]
    fn half_floats_decode_exactly_and_only_halves_are_exact() {
        for h in 0..=u16::MAX {
            let (sign, e, m) = (if h & 0x8000 != 0 { -1.0 } else { 1.0 }, ((h >> 10) & 0x1f) as i32, (h & 0x3ff) as f64);
            let v = f16_to_f32(h);
            match e {
                31 if m == 0.0 => assert_eq!(v, sign as f32 * f32::INFINITY),
                31 => assert!(v.is_nan()),
                0 => assert_eq!(v as f64, sign * m * 2f64.powi(-24), "{h:#06x}"),
                _ => assert_eq!(v as f64, sign * (1.0 + m / 1024.0) * 2f64.powi(e - 15), "{h:#06x}"),
            }
            if v.is_finite() {
                assert_eq!(f16_exact(v), Some(h), "{h:#06x} = {v}");
                // Halfway to the next half (of larger magnitude) is no half.
                if h & 0x7fff < 0x7bff {
                    let next = f16_to_f32(h + 1);
                    assert_eq!(f16_exact(v + (next - v) / 2.0), None, "{v} .. {next}");
                }
            }
        }
        for v in [0.1f32, 1e-8, 65520.0, 1e10, f32::NAN, f32::INFINITY, f32::from_bits(1)] {
            assert_eq!(f16_exact(v), None, "{v}");
        }
    }
}
