//! Resampling of channel-first maps (`[C, R, R]`, row-major): the box filter that makes
//! the texture networks' training resolution from the database's maps, and separable
//! Lanczos-3, the up-scaler the super-resolution network is compared with
//! (docs/texture-nets.md).

/// Averages `factor × factor` blocks: `[C, R, R]` → `[C, R/factor, R/factor]`.
pub fn box_downsample(chw: &[f32], channels: usize, r: usize, factor: usize) -> Vec<f32> {
    assert!(factor >= 1 && r % factor == 0, "box_downsample: {r} is not a multiple of {factor}");
    assert_eq!(chw.len(), channels * r * r);
    let s = r / factor;
    let mut out = vec![0.0f32; channels * s * s];
    let inv = 1.0 / (factor * factor) as f32;
    for c in 0..channels {
        let src = &chw[c * r * r..(c + 1) * r * r];
        let dst = &mut out[c * s * s..(c + 1) * s * s];
        for y in 0..s {
            for x in 0..s {
                let mut sum = 0.0f32;
                for dy in 0..factor {
                    let row = &src[(y * factor + dy) * r + x * factor..][..factor];
                    sum += row.iter().sum::<f32>();
                }
                dst[y * s + x] = sum * inv;
            }
        }
    }
    out
}

fn lanczos3(x: f64) -> f64 {
    let x = x.abs();
    if x < 1e-9 {
        1.0
    } else if x >= 3.0 {
        0.0
    } else {
        let px = std::f64::consts::PI * x;
        3.0 * px.sin() * (px / 3.0).sin() / (px * px)
    }
}

/// Per output sample: first input index and normalized weights (texel centres aligned,
/// edges clamped; the kernel widens by the ratio when shrinking).
fn lanczos_taps(src: usize, dst: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = src as f64 / dst as f64;
    let support = 3.0 * scale.max(1.0);
    let stretch = scale.max(1.0);
    (0..dst)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale - 0.5;
            let lo = (centre - support).floor() as isize;
            let hi = (centre + support).ceil() as isize;
            let mut w: Vec<f64> = (lo..=hi).map(|j| lanczos3((j as f64 - centre) / stretch)).collect();
            let sum: f64 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= sum);
            // Clamp at the edges by folding out-of-range taps onto the border texels.
            let first = lo.max(0) as usize;
            let last = (hi.min(src as isize - 1)) as usize;
            let mut folded = vec![0.0f32; last - first + 1];
            for (k, wk) in w.iter().enumerate() {
                let j = (lo + k as isize).clamp(0, src as isize - 1) as usize;
                folded[j - first] += *wk as f32;
            }
            (first, folded)
        })
        .collect()
}

/// Separable Lanczos-3 resize of `[C, R, R]` to `[C, D, D]`.
///
/// Rows in parallel; the vertical pass adds whole input rows (`out += w_k × row_k`, in tap
/// order from −0.0, as the per-texel `Iterator::sum` it replaced did), so the compiler
/// vectorizes it along the row and every output is the same bits as the per-texel sum.
pub fn lanczos_resize(chw: &[f32], channels: usize, r: usize, d: usize) -> Vec<f32> {
    use rayon::prelude::*;
    assert_eq!(chw.len(), channels * r * r);
    let taps = lanczos_taps(r, d);
    let mut out = vec![0.0f32; channels * d * d];
    let mut rows = vec![0.0f32; r * d]; // horizontal pass: r rows × d columns
    for c in 0..channels {
        let src = &chw[c * r * r..(c + 1) * r * r];
        rows.par_chunks_mut(d).zip(src.par_chunks(r)).for_each(|(dst, row)| {
            for (o, (first, w)) in dst.iter_mut().zip(&taps) {
                *o = w.iter().zip(&row[*first..]).map(|(a, b)| a * b).sum();
            }
        });
        let rows = &rows;
        out[c * d * d..(c + 1) * d * d].par_chunks_mut(d).zip(taps.par_iter()).for_each(|(dst, (first, w))| {
            dst.fill(-0.0);
            for (k, wk) in w.iter().enumerate() {
                for (o, v) in dst.iter_mut().zip(&rows[(first + k) * d..(first + k + 1) * d]) {
                    *o += wk * v;
                }
            }
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-texel form the row-wise resize replaced: same taps, same order.
    fn lanczos_per_texel(chw: &[f32], channels: usize, r: usize, d: usize) -> Vec<f32> {
        let taps = lanczos_taps(r, d);
        let mut out = vec![0.0f32; channels * d * d];
        let mut rows = vec![0.0f32; r * d];
        for c in 0..channels {
            let src = &chw[c * r * r..(c + 1) * r * r];
            for y in 0..r {
                for (x, (first, w)) in taps.iter().enumerate() {
                    rows[y * d + x] = w.iter().zip(&src[y * r + *first..]).map(|(a, b)| a * b).sum();
                }
            }
            for (y, (first, w)) in taps.iter().enumerate() {
                for x in 0..d {
                    out[c * d * d + y * d + x] = w.iter().enumerate().map(|(k, wk)| wk * rows[(first + k) * d + x]).sum();
                }
            }
        }
        out
    }

    #[test]
    fn the_row_wise_lanczos_is_the_per_texel_one_bit_for_bit() {
        let mut seed = 7u64;
        let chw: Vec<f32> = (0..2 * 24 * 24)
            .map(|i| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                // Zeros and negatives too: the sign of a zero sum must match.
                if i % 7 == 0 { 0.0 } else { ((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5 }
            })
            .collect();
        for d in [12, 24, 72, 96] {
            let a = lanczos_resize(&chw, 2, 24, d);
            let b = lanczos_per_texel(&chw, 2, 24, d);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{d}");
        }
    }

    #[test]
    fn box_and_lanczos_keep_constants_and_sizes() {
        let chw = vec![0.25f32; 2 * 16 * 16];
        let b = box_downsample(&chw, 2, 16, 2);
        assert_eq!(b.len(), 2 * 8 * 8);
        assert!(b.iter().all(|&v| (v - 0.25).abs() < 1e-6));
        for d in [8, 32, 40] {
            let l = lanczos_resize(&chw, 2, 16, d);
            assert_eq!(l.len(), 2 * d * d);
            assert!(l.iter().all(|&v| (v - 0.25).abs() < 1e-5), "{d}");
        }
        // A linear ramp stays close to a ramp inside (Lanczos-3 at a quarter-texel phase
        // is within 0.02 texel of it: 4.7698 here).
        let r = 16;
        let ramp: Vec<f32> = (0..r * r).map(|i| (i % r) as f32).collect();
        let up = lanczos_resize(&ramp, 1, r, 2 * r);
        let x = 10; // output column 10 ↔ input coordinate (10 + 0.5) / 2 − 0.5 = 4.75
        assert!((up[5 * 2 * r + x] - 4.75).abs() < 0.03, "{}", up[5 * 2 * r + x]);
    }
}
