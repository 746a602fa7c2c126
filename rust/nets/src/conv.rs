//! The networks' convolutions on the CPU, one implementation for the blendshape generators
//! and the texture networks (docs/blendshape-nets.md and docs/texture-nets.md, "Inference
//! benchmark").
//!
//! candle's CPU `conv2d` gathers an im2col tile element by element and calls its matrix
//! multiply per 512-pixel tile, which ran the networks at 6–7 GMAC/s. Here every layer is a
//! stride-1 "valid" convolution over a pixel-major (NHWC) buffer, computed as an implicit
//! GEMM with no im2col copy: with rows flattened on the source's row pitch, output pixel
//! `q` of kernel row `dy` reads the `kw·c` consecutive floats starting at source pixel
//! `q + dy·pitch`, so the patch matrix is the source itself with a row stride of `c`
//! (overlapping rows), and a layer is `kh` GEMMs of depth `kw·c` accumulated into one
//! band of the output (the `gemm` crate candle itself uses; the few columns past the
//! output's width are computed and dropped). The other layer kinds reduce to it:
//!
//! - `k×k`, stride 1, padding `p`: the input zero-padded by `p`;
//! - `4×4`, stride 2, padding 1: the padded input rearranged space-to-depth (2×2 pixels →
//!   one pixel of `4c` channels), after which it is a `2×2` stride-1 convolution;
//! - the transposed `4×4` stride-2 convolution: four `2×2` convolutions over the input
//!   padded by 1, one per output phase, each writing every other pixel of every other row.
//!
//! Bias, ReLU and the per-channel sums an instance norm needs are applied in the band's
//! epilogue while it is in cache. Bands of output rows run in parallel on rayon's pool
//! (`RAYON_NUM_THREADS`, what `python -m facerig_train bench --threads` sets), each GEMM on
//! one thread; a thread's GEMM band is reused across layers and calls.

use crate::NetsError;
use candle_core::{Device, Tensor};
use rayon::prelude::*;
use std::cell::RefCell;

/// The activation fused into a layer's output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    Identity,
    Relu,
}

impl Act {
    #[inline(always)]
    fn apply(self, v: f32) -> f32 {
        match self {
            Act::Identity => v,
            Act::Relu => v.max(0.0),
        }
    }
}

/// Buffers of dropped maps, handed to the next maps: a texture network at 1K makes ~20
/// maps of up to 64 MB per call and 54 calls per rig, and a fresh allocation of that size
/// is a fresh mapping the kernel zeroes page by page.
static POOL: std::sync::Mutex<Vec<Vec<f32>>> = std::sync::Mutex::new(Vec::new());
/// What the pool keeps at most (floats: 1 GiB).
const POOL_FLOATS: usize = 1 << 28;

/// A buffer of `len` floats whose contents are unspecified (a pooled buffer's old values).
fn take(len: usize) -> Vec<f32> {
    let found = {
        let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
        let best = pool.iter().enumerate().filter(|(_, v)| v.capacity() >= len).min_by_key(|(_, v)| v.capacity()).map(|(i, _)| i);
        best.map(|i| pool.swap_remove(i))
    };
    match found {
        Some(mut v) => {
            if v.len() >= len {
                v.truncate(len);
            } else {
                v.resize(len, 0.0);
            }
            v
        }
        None => vec![0.0; len],
    }
}

fn give(v: Vec<f32>) {
    if v.capacity() < 1 << 12 {
        return;
    }
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    pool.push(v);
    // Keep the largest buffers within the bound.
    pool.sort_by_key(|v| std::cmp::Reverse(v.capacity()));
    let mut total = 0;
    pool.retain(|v| {
        total += v.capacity();
        total <= POOL_FLOATS
    });
}

/// One image's feature map, pixel-major: pixel `(y, x)`'s `c` channels start at
/// `(y·w + x)·c`. Its buffer goes back to a pool when dropped.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

impl Drop for Map {
    fn drop(&mut self) {
        give(std::mem::take(&mut self.data));
    }
}

impl Map {
    pub fn zeros(h: usize, w: usize, c: usize) -> Map {
        let mut m = Map::alloc(h, w, c);
        m.data.fill(0.0);
        m
    }

    /// A map whose every value the caller writes.
    fn alloc(h: usize, w: usize, c: usize) -> Map {
        Map { h, w, c, data: take(h * w * c) }
    }

    /// A `[B, C, H, W]` tensor → one map per image.
    pub fn from_tensor(x: &Tensor) -> Result<Vec<Map>, NetsError> {
        let (b, c, h, w) = x.dims4()?;
        let v: Vec<f32> = x.flatten_all()?.to_vec1()?;
        Ok(v.chunks_exact(c * h * w).take(b).map(|chw| Map::from_chw(chw, c, h, w)).collect())
    }

    /// One image, channel-first (`[C, H, W]`).
    pub fn from_chw(chw: &[f32], c: usize, h: usize, w: usize) -> Map {
        assert_eq!(chw.len(), c * h * w, "channel-first image of another size");
        let n = h * w;
        let mut m = Map::alloc(h, w, c);
        // Row by row: one row of every plane in, one row of pixels out, both in cache.
        m.data.par_chunks_mut(w * c).enumerate().for_each(|(y, row)| {
            for ch in 0..c {
                let src = &chw[ch * n + y * w..ch * n + (y + 1) * w];
                for (x, v) in src.iter().enumerate() {
                    row[x * c + ch] = *v;
                }
            }
        });
        m
    }

    /// The map channel-first (`[C, H, W]`), appended to `out`.
    pub fn to_chw(&self, out: &mut Vec<f32>) {
        let (n, c, w) = (self.h * self.w, self.c, self.w);
        let at = out.len();
        out.resize(at + c * n, 0.0);
        let dst = &mut out[at..];
        // Per row as in `from_chw`; the planes' rows are written from one thread per row
        // band, so the bands are split by row, not by plane.
        let rows_per = self.h.div_ceil(2 * rayon::current_num_threads().max(1)).max(1);
        let chunks: Vec<(usize, Vec<f32>)> = (0..self.h)
            .step_by(rows_per)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|y0| {
                let rows = rows_per.min(self.h - y0);
                let mut t = vec![0.0f32; c * rows * w];
                for r in 0..rows {
                    let src = &self.data[(y0 + r) * w * c..(y0 + r + 1) * w * c];
                    for ch in 0..c {
                        let d = &mut t[(ch * rows + r) * w..(ch * rows + r + 1) * w];
                        for (x, v) in d.iter_mut().enumerate() {
                            *v = src[x * c + ch];
                        }
                    }
                }
                (y0, t)
            })
            .collect();
        for (y0, t) in chunks {
            let rows = t.len() / (c * w);
            for ch in 0..c {
                dst[ch * n + y0 * w..ch * n + (y0 + rows) * w].copy_from_slice(&t[ch * rows * w..(ch + 1) * rows * w]);
            }
        }
    }

    /// Maps of one shape → a `[B, C, H, W]` tensor.
    pub fn to_tensor(maps: &[Map], device: &Device) -> Result<Tensor, NetsError> {
        let first = maps.first().ok_or_else(|| NetsError::Invalid("no feature maps".into()))?;
        let (h, w, c) = (first.h, first.w, first.c);
        if maps.iter().any(|m| (m.h, m.w, m.c) != (h, w, c)) {
            return Err(NetsError::Invalid("feature maps of different shapes".into()));
        }
        let mut out = Vec::with_capacity(maps.len() * c * h * w);
        for m in maps {
            m.to_chw(&mut out);
        }
        Ok(Tensor::from_vec(out, (maps.len(), c, h, w), device)?)
    }

    /// `self += other`, elementwise.
    pub fn add_assign(&mut self, other: &Map) {
        assert_eq!((self.h, self.w, self.c), (other.h, other.w, other.c), "added maps differ in shape");
        self.data.par_chunks_mut(1 << 14).zip(other.data.par_chunks(1 << 14)).for_each(|(a, b)| {
            for (x, y) in a.iter_mut().zip(b) {
                *x += *y;
            }
        });
    }

    /// The map zero-padded by `p` on every side.
    fn padded(&self, p: usize) -> Map {
        let (hp, wp, c) = (self.h + 2 * p, self.w + 2 * p, self.c);
        let mut out = Map::alloc(hp, wp, c);
        out.data.par_chunks_mut(wp * c).enumerate().for_each(|(y, row)| {
            if y >= p && y < p + self.h {
                let src = &self.data[(y - p) * self.w * c..(y - p + 1) * self.w * c];
                row[..p * c].fill(0.0);
                row[p * c..(p + self.w) * c].copy_from_slice(src);
                row[(p + self.w) * c..].fill(0.0);
            } else {
                row.fill(0.0);
            }
        });
        out
    }

    /// The map zero-padded by `p` and rearranged space-to-depth: output pixel `(i, j)`
    /// holds the padded pixels `(2i + a, 2j + b)`, channel `(2a + b)·c + ci`. An odd padded
    /// size gets one more zero row or column (outputs never read it).
    fn space_to_depth(&self, p: usize) -> Map {
        let c = self.c;
        let (hs, ws) = ((self.h + 2 * p).div_ceil(2), (self.w + 2 * p).div_ceil(2));
        let mut out = Map::alloc(hs, ws, 4 * c);
        out.data.par_chunks_mut(ws * 4 * c).enumerate().for_each(|(i, row)| {
            row.fill(0.0);
            for a in 0..2 {
                let y = (2 * i + a) as isize - p as isize;
                if y < 0 || y >= self.h as isize {
                    continue;
                }
                let src = &self.data[y as usize * self.w * c..(y as usize + 1) * self.w * c];
                for j in 0..ws {
                    for b in 0..2 {
                        let x = (2 * j + b) as isize - p as isize;
                        if x < 0 || x >= self.w as isize {
                            continue;
                        }
                        let d = j * 4 * c + (2 * a + b) * c;
                        row[d..d + c].copy_from_slice(&src[x as usize * c..(x as usize + 1) * c]);
                    }
                }
            }
        });
        out
    }
}

/// A stride-1 valid convolution's weights as the GEMM reads them: for kernel row `dy`, a
/// `[kw·c, co]` row-major matrix, row `dx·c + ci`.
struct Taps {
    kh: usize,
    kw: usize,
    c: usize,
    co: usize,
    w: Vec<f32>,
}

impl Taps {
    fn new(kh: usize, kw: usize, c: usize, co: usize, weight: impl Fn(usize, usize, usize, usize) -> f32) -> Taps {
        let mut w = Vec::with_capacity(kh * kw * c * co);
        for dy in 0..kh {
            for dx in 0..kw {
                for ci in 0..c {
                    for o in 0..co {
                        w.push(weight(dy, dx, ci, o));
                    }
                }
            }
        }
        Taps { kh, kw, c, co, w }
    }
}

/// Where a band's output pixels go: output row `y` is the `row_elems` floats from
/// `y·row_elems`, and its pixel `x` starts `(base + x·xs)·co` into that row.
#[derive(Clone, Copy)]
struct Place {
    row_elems: usize,
    base: usize,
    xs: usize,
}

thread_local! {
    /// The GEMM's output band, one per thread, grown to the largest band and kept.
    static BAND: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Per-channel sums of a layer's outputs (f64, for the instance norm's mean and variance).
#[derive(Clone, Debug)]
pub struct Stats {
    n: usize,
    sum: Vec<f64>,
    sq: Vec<f64>,
}

impl Stats {
    fn zero(c: usize) -> Stats {
        Stats { n: 0, sum: vec![0.0; c], sq: vec![0.0; c] }
    }
    fn merge(mut self, o: Stats) -> Stats {
        self.n += o.n;
        for (a, b) in self.sum.iter_mut().zip(&o.sum) {
            *a += b;
        }
        for (a, b) in self.sq.iter_mut().zip(&o.sq) {
            *a += b;
        }
        self
    }
}

/// Rows per parallel band: about 2K output pixels per GEMM, at least two bands per thread
/// where the image has the rows, but no band under ~1M multiply-adds (`row_macs` per row),
/// where handing it to another thread costs more than it saves (the generators' small
/// layers).
fn band_rows(oh: usize, pitch: usize, row_macs: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    let least = (1usize << 20).div_ceil(row_macs.max(1));
    2048usize.div_ceil(pitch).min(oh.div_ceil(2 * threads)).max(least).clamp(1, oh.max(1))
}

/// A band of a GEMM's output: output pixel `(r, x)` of the band is flat pixel `r·pitch + x`
/// of `m`, stored `[co][m]` (`by_pixel`) or `[m][co]`.
struct BandView<'a> {
    buf: &'a [f32],
    m: usize,
    pitch: usize,
    co: usize,
    by_pixel: bool,
}

/// The valid convolution of `src` (pixel-major, `c` channels, rows `pitch` pixels apart,
/// output pixel `(y, x)` reading source pixels `start + (y + dy)·pitch + x + dx`) for output
/// rows `y0..y0 + rows` and columns `0..ow`, handed to `epilogue`.
#[allow(clippy::too_many_arguments)]
fn band(src: &[f32], start: usize, pitch: usize, taps: &Taps, y0: usize, rows: usize, ow: usize, epilogue: impl FnOnce(&BandView)) {
    let (c, co, k) = (taps.c, taps.co, taps.kw * taps.c);
    let m = (rows - 1) * pitch + ow;
    // Few output channels: pixels along the GEMM's vector dimension ([co][m] band);
    // otherwise channels ([m][co] band, which the epilogue then reads contiguously).
    let by_pixel = co < 8;
    let (dst_cs, dst_rs) = if by_pixel { (m as isize, 1) } else { (1, co as isize) };
    BAND.with_borrow_mut(|buf| {
        if buf.len() < m * co {
            buf.resize(m * co, 0.0);
        }
        for dy in 0..taps.kh {
            let lhs = &src[(start + (y0 + dy) * pitch) * c..];
            let rhs = &taps.w[dy * k * co..(dy + 1) * k * co];
            // SAFETY: the caller checked that every pixel a band reads is inside `src`
            // (`check_reads`); the band buffer holds m·co floats; rhs is [k, co].
            unsafe {
                gemm::gemm(
                    m,
                    co,
                    k,
                    buf.as_mut_ptr(),
                    dst_cs,
                    dst_rs,
                    dy > 0,
                    lhs.as_ptr(),
                    1,
                    c as isize,
                    rhs.as_ptr(),
                    1,
                    co as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
        }
        epilogue(&BandView { buf: &buf[..m * co], m, pitch, co, by_pixel });
    });
}

/// Every source float an `oh × ow` valid convolution reads is inside `src`, and no output
/// pixel reads past its row.
fn check_reads(src: &[f32], start: usize, pitch: usize, taps: &Taps, oh: usize, ow: usize) {
    assert!(ow + taps.kw - 1 <= pitch, "convolution window wider than its source row");
    let last = start + (oh + taps.kh - 2) * pitch + ow + taps.kw - 2;
    assert!((last + 1) * taps.c <= src.len(), "convolution window outside its source");
}

/// Writes a band into `out` (bias, activation) and adds its per-channel sums to `stats`.
#[allow(clippy::too_many_arguments)]
fn write_band(v: &BandView, out: &mut [f32], place: Place, rows: usize, ow: usize, bias: &[f32], act: Act, stats: Option<&mut Stats>) {
    let co = v.co;
    for r in 0..rows {
        let row = &mut out[r * place.row_elems..(r + 1) * place.row_elems];
        for x in 0..ow {
            let p = r * v.pitch + x;
            let px = &mut row[(place.base + x * place.xs) * co..][..co];
            if v.by_pixel {
                for (o, d) in px.iter_mut().enumerate() {
                    *d = act.apply(v.buf[o * v.m + p] + bias[o]);
                }
            } else {
                let src = &v.buf[p * co..(p + 1) * co];
                for ((d, s), b) in px.iter_mut().zip(src).zip(bias) {
                    *d = act.apply(*s + *b);
                }
            }
        }
    }
    if let Some(s) = stats {
        s.n += rows * ow;
        for r in 0..rows {
            let row = &out[r * place.row_elems..(r + 1) * place.row_elems];
            for x in 0..ow {
                let px = &row[(place.base + x * place.xs) * co..][..co];
                for ((d, sum), sq) in px.iter().zip(&mut s.sum).zip(&mut s.sq) {
                    let d = *d as f64;
                    *sum += d;
                    *sq += d * d;
                }
            }
        }
    }
}

/// `Conv2d(c_in, c_out, k, stride, padding)` with stride 1, or stride 2 and an even `k`.
pub struct Conv2d {
    pub c_in: usize,
    pub c_out: usize,
    k: usize,
    stride: usize,
    pad: usize,
    taps: Taps,
    bias: Vec<f32>,
}

impl Conv2d {
    /// `weight` in PyTorch's layout `[c_out, c_in, k, k]`.
    pub fn new(weight: &[f32], bias: &[f32], c_in: usize, c_out: usize, k: usize, stride: usize, pad: usize) -> Result<Conv2d, NetsError> {
        if weight.len() != c_out * c_in * k * k || bias.len() != c_out || k == 0 {
            return Err(NetsError::Invalid(format!("conv {c_in}→{c_out} {k}×{k}: {} weights, {} biases", weight.len(), bias.len())));
        }
        let w = |o: usize, ci: usize, ky: usize, kx: usize| weight[((o * c_in + ci) * k + ky) * k + kx];
        let taps = match stride {
            1 => Taps::new(k, k, c_in, c_out, |dy, dx, ci, o| w(o, ci, dy, dx)),
            2 if k % 2 == 0 => Taps::new(k / 2, k / 2, 4 * c_in, c_out, |dy, dx, ch, o| {
                let (ab, ci) = (ch / c_in, ch % c_in);
                w(o, ci, 2 * dy + ab / 2, 2 * dx + ab % 2)
            }),
            _ => return Err(NetsError::Invalid(format!("conv {k}×{k} stride {stride}: only stride 1, or stride 2 with an even kernel"))),
        };
        Ok(Conv2d { c_in, c_out, k, stride, pad, taps, bias: bias.to_vec() })
    }

    fn out_size(&self, n: usize) -> Result<usize, NetsError> {
        let n = n + 2 * self.pad;
        if n < self.k {
            return Err(NetsError::Invalid(format!("conv {}×{}: input of {} pixels with padding", self.k, self.k, n)));
        }
        Ok((n - self.k) / self.stride + 1)
    }

    pub fn forward(&self, x: &Map, act: Act) -> Result<Map, NetsError> {
        Ok(self.run(x, act, false)?.0)
    }

    /// The output and its per-channel sums (for an instance norm after it).
    pub fn forward_stats(&self, x: &Map, act: Act) -> Result<(Map, Stats), NetsError> {
        self.run(x, act, true)
    }

    fn run(&self, x: &Map, act: Act, stats: bool) -> Result<(Map, Stats), NetsError> {
        if x.c != self.c_in {
            return Err(NetsError::Invalid(format!("conv {}→{}: input has {} channels", self.c_in, self.c_out, x.c)));
        }
        let (oh, ow) = (self.out_size(x.h)?, self.out_size(x.w)?);
        let src = if self.stride == 1 { x.padded(self.pad) } else { x.space_to_depth(self.pad) };
        check_reads(&src.data, 0, src.w, &self.taps, oh, ow);
        let co = self.c_out;
        let mut out = Map::alloc(oh, ow, co);
        let rows = band_rows(oh, src.w, ow * co * self.taps.w.len() / co);
        let place = Place { row_elems: ow * co, base: 0, xs: 1 };
        let sums = out
            .data
            .par_chunks_mut(rows * ow * co)
            .enumerate()
            .map(|(i, chunk)| {
                let y0 = i * rows;
                let n = chunk.len() / (ow * co);
                let mut s = Stats::zero(if stats { co } else { 0 });
                band(&src.data, 0, src.w, &self.taps, y0, n, ow, |v| write_band(v, chunk, place, n, ow, &self.bias, act, stats.then_some(&mut s)));
                s
            })
            .reduce(|| Stats::zero(if stats { co } else { 0 }), Stats::merge);
        Ok((out, sums))
    }
}

/// `ConvTranspose2d(c_in, c_out, 4, stride 2, padding 1)`: output pixel `(2m + py, 2n + px)`
/// is phase `(py, px)`'s `2×2` convolution of the input padded by 1, read from `(m + py,
/// n + px)`.
pub struct ConvT2d {
    pub c_in: usize,
    pub c_out: usize,
    phases: [Taps; 4],
    bias: Vec<f32>,
}

impl ConvT2d {
    /// `weight` in PyTorch's layout `[c_in, c_out, 4, 4]`.
    pub fn new(weight: &[f32], bias: &[f32], c_in: usize, c_out: usize) -> Result<ConvT2d, NetsError> {
        if weight.len() != c_in * c_out * 16 || bias.len() != c_out {
            return Err(NetsError::Invalid(format!("transposed conv {c_in}→{c_out}: {} weights, {} biases", weight.len(), bias.len())));
        }
        // Output row 2m + py reads input rows (m − 1, m) with kernel rows (3, 1) for py = 0,
        // and (m, m + 1) with kernel rows (2, 0) for py = 1; likewise for columns.
        let taps = |p: usize| if p == 0 { [3usize, 1] } else { [2, 0] };
        let phase = |py: usize, px: usize| {
            Taps::new(2, 2, c_in, c_out, |dy, dx, ci, o| weight[((ci * c_out + o) * 4 + taps(py)[dy]) * 4 + taps(px)[dx]])
        };
        Ok(ConvT2d { c_in, c_out, phases: [phase(0, 0), phase(0, 1), phase(1, 0), phase(1, 1)], bias: bias.to_vec() })
    }

    pub fn forward(&self, x: &Map, act: Act) -> Result<Map, NetsError> {
        if x.c != self.c_in {
            return Err(NetsError::Invalid(format!("transposed conv {}→{}: input has {} channels", self.c_in, self.c_out, x.c)));
        }
        let (h, w, co) = (x.h, x.w, self.c_out);
        let src = x.padded(1);
        let pitch = w + 2;
        for (i, t) in self.phases.iter().enumerate() {
            check_reads(&src.data, (i / 2) * pitch + i % 2, pitch, t, h, w);
        }
        // Every output pixel is one phase's.
        let mut out = Map::alloc(2 * h, 2 * w, co);
        let rows = band_rows(h, pitch, 4 * w * co * 4 * self.c_in);
        // One band: input rows m..m + n, i.e. output rows 2m..2m + 2n, all four phases.
        let pair = 2 * (2 * w) * co;
        out.data.par_chunks_mut(rows * pair).enumerate().for_each(|(i, chunk)| {
            let (y0, n) = (i * rows, chunk.len() / pair);
            for (ph, t) in self.phases.iter().enumerate() {
                let (py, px) = (ph / 2, ph % 2);
                let place = Place { row_elems: pair, base: py * 2 * w + px, xs: 2 };
                band(&src.data, py * pitch + px, pitch, t, y0, n, w, |v| write_band(v, chunk, place, n, w, &self.bias, act, None));
            }
        });
        Ok(out)
    }
}

/// Instance norm (`GroupNorm(c, c)`) with its affine, from the sums of the layer before it.
pub struct InstanceNorm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f64,
}

impl InstanceNorm {
    pub fn new(gamma: &[f32], beta: &[f32], eps: f64) -> Result<InstanceNorm, NetsError> {
        if gamma.len() != beta.len() {
            return Err(NetsError::Invalid(format!("instance norm: {} scales, {} shifts", gamma.len(), beta.len())));
        }
        Ok(InstanceNorm { gamma: gamma.to_vec(), beta: beta.to_vec(), eps })
    }

    /// `x ← act(norm(x) + residual)`, in place; `stats` are `x`'s sums.
    pub fn apply(&self, x: &mut Map, stats: &Stats, act: Act, residual: Option<&Map>) -> Result<(), NetsError> {
        let c = x.c;
        if self.gamma.len() != c || stats.sum.len() != c || stats.n != x.h * x.w {
            return Err(NetsError::Invalid(format!("instance norm of {} channels on a map of {c}", self.gamma.len())));
        }
        if let Some(r) = residual {
            if (r.h, r.w, r.c) != (x.h, x.w, c) {
                return Err(NetsError::Invalid("residual of another shape".into()));
            }
        }
        let n = stats.n.max(1) as f64;
        let (scale, shift): (Vec<f32>, Vec<f32>) = (0..c)
            .map(|o| {
                let mean = stats.sum[o] / n;
                let var = (stats.sq[o] / n - mean * mean).max(0.0);
                let a = self.gamma[o] as f64 / (var + self.eps).sqrt();
                (a as f32, (self.beta[o] as f64 - mean * a) as f32)
            })
            .unzip();
        let chunk = c * 4096;
        x.data.par_chunks_mut(chunk).enumerate().for_each(|(i, xs)| {
            let res = residual.map(|r| &r.data[i * chunk..i * chunk + xs.len()]);
            for (p, px) in xs.chunks_exact_mut(c).enumerate() {
                for o in 0..c {
                    let mut v = px[o] * scale[o] + shift[o];
                    if let Some(r) = res {
                        v += r[p * c + o];
                    }
                    px[o] = act.apply(v);
                }
            }
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Tensor};

    fn rand(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 33) as f32 / (1u64 << 31) as f32) - 0.5
            })
            .collect()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// Against candle's own `conv2d` on odd sizes, both kinds, few and many channels.
    #[test]
    fn convolutions_match_candle() {
        let dev = Device::Cpu;
        for (ci, co, k, s, p, h, w) in
            [(3, 5, 3, 1, 1, 7, 9), (12, 16, 3, 1, 1, 20, 13), (16, 32, 4, 2, 1, 10, 14), (5, 3, 4, 2, 1, 9, 7), (64, 64, 3, 1, 1, 8, 8), (7, 9, 1, 1, 0, 5, 6)]
        {
            let x = rand(2 * ci * h * w, 1);
            let wt = rand(co * ci * k * k, 2);
            let b = rand(co, 3);
            let conv = Conv2d::new(&wt, &b, ci, co, k, s, p).unwrap();
            let xt = Tensor::from_vec(x, (2, ci, h, w), &dev).unwrap();
            let maps = Map::from_tensor(&xt).unwrap();
            let ours: Vec<Map> = maps.iter().map(|m| conv.forward(m, Act::Relu).unwrap()).collect();
            let ours = Map::to_tensor(&ours, &dev).unwrap();
            let wt = Tensor::from_vec(wt, (co, ci, k, k), &dev).unwrap();
            let bt = Tensor::from_vec(b, (1, co, 1, 1), &dev).unwrap();
            let theirs = xt.conv2d(&wt, p, s, 1, 1).unwrap().broadcast_add(&bt).unwrap().relu().unwrap();
            let d = max_diff(&ours, &theirs);
            assert!(d < 1e-5, "conv {ci}→{co} {k}×{k} s{s} at {h}×{w}: {d}");
        }
    }

    #[test]
    fn transposed_convolutions_match_candle() {
        let dev = Device::Cpu;
        for (ci, co, h, w) in [(4, 6, 3, 5), (32, 3, 8, 8), (16, 16, 1, 1)] {
            let x = rand(ci * h * w, 4);
            let wt = rand(ci * co * 16, 5);
            let b = rand(co, 6);
            let conv = ConvT2d::new(&wt, &b, ci, co).unwrap();
            let xt = Tensor::from_vec(x, (1, ci, h, w), &dev).unwrap();
            let ours = conv.forward(&Map::from_tensor(&xt).unwrap()[0], Act::Identity).unwrap();
            let ours = Map::to_tensor(&[ours], &dev).unwrap();
            let wt = Tensor::from_vec(wt, (ci, co, 4, 4), &dev).unwrap();
            let bt = Tensor::from_vec(b, (1, co, 1, 1), &dev).unwrap();
            let theirs = xt.conv_transpose2d(&wt, 1, 0, 2, 1).unwrap().broadcast_add(&bt).unwrap();
            let d = max_diff(&ours, &theirs);
            assert!(d < 1e-5, "transposed conv {ci}→{co} at {h}×{w}: {d}");
        }
    }

    #[test]
    fn instance_norm_matches_candle() {
        let dev = Device::Cpu;
        let (c, h, w) = (6, 9, 11);
        let x = Tensor::from_vec(rand(c * h * w, 7).iter().map(|v| 3.0 * v + 1.0).collect::<Vec<f32>>(), (1, c, h, w), &dev).unwrap();
        let (g, b) = (rand(c, 8), rand(c, 9));
        let wt = rand(c * c, 10);
        let zero = vec![0.0; c];
        // A 1×1 identity-free conv gives the sums; compare norm(conv(x)) + x with candle.
        let conv = Conv2d::new(&wt, &zero, c, c, 1, 1, 0).unwrap();
        let m = &Map::from_tensor(&x).unwrap()[0];
        let (mut y, s) = conv.forward_stats(m, Act::Identity).unwrap();
        InstanceNorm::new(&g, &b, 1e-5).unwrap().apply(&mut y, &s, Act::Relu, Some(m)).unwrap();
        let ours = Map::to_tensor(&[y], &dev).unwrap();
        let gn = candle_nn::GroupNorm::new(Tensor::new(g.as_slice(), &dev).unwrap(), Tensor::new(b.as_slice(), &dev).unwrap(), c, c, 1e-5).unwrap();
        let cy = x.conv2d(&Tensor::from_vec(wt, (c, c, 1, 1), &dev).unwrap(), 0, 1, 1, 1).unwrap();
        let theirs = (candle_core::Module::forward(&gn, &cy).unwrap() + &x).unwrap().relu().unwrap();
        let d = max_diff(&ours, &theirs);
        assert!(d < 1e-5, "instance norm: {d}");
        assert_eq!(ours.dtype(), DType::F32);
    }

    #[test]
    fn bad_shapes_are_named_errors() {
        assert!(Conv2d::new(&[0.0; 10], &[0.0; 2], 3, 2, 3, 1, 1).is_err());
        assert!(Conv2d::new(&vec![0.0; 2 * 3 * 9], &[0.0; 2], 3, 2, 3, 2, 1).is_err());
        let conv = Conv2d::new(&vec![0.0; 2 * 3 * 9], &[0.0; 2], 3, 2, 3, 1, 1).unwrap();
        assert!(conv.forward(&Map::zeros(4, 4, 5), Act::Relu).is_err());
        assert!(ConvT2d::new(&[0.0; 3], &[0.0; 1], 1, 1).is_err());
    }
}
