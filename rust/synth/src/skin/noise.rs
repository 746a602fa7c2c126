//! Deterministic noise on texel grids: integer hashes, white and band-pass (difference of
//! Gaussians) noise images, smooth value noise, line-integral convolution along a
//! direction, and jittered-grid cells (pores, freckles, hair follicles).
//!
//! Everything is a pure function of a `u64` key and integer coordinates, so a subject's
//! maps depend on its keys only (not on threads or evaluation order).

use glam::Vec2;

/// A 64-bit mix of a key and two integers (SplitMix64 finalizer over a combined word).
#[inline]
pub fn hash(key: u64, x: i64, y: i64) -> u64 {
    let mut z = key ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from a hash.
#[inline]
pub fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// A second independent uniform from the same hash.
#[inline]
pub fn unit2(h: u64) -> f32 {
    ((h >> 16) & 0xFF_FFFF) as f32 / (1u64 << 24) as f32
}

/// An `n × n` single-channel image (row-major, row 0 at the top).
#[derive(Clone, Debug, PartialEq)]
pub struct Field {
    pub n: usize,
    pub data: Vec<f32>,
}

impl Field {
    pub fn zeros(n: usize) -> Field {
        Field { n, data: vec![0.0; n * n] }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.n + x]
    }

    /// Bilinear sample at pixel coordinates (texel centres at half-integers), clamped.
    #[inline]
    pub fn sample(&self, p: Vec2) -> f32 {
        let n = self.n as f32;
        let fx = (p.x - 0.5).clamp(0.0, n - 1.0);
        let fy = (p.y - 0.5).clamp(0.0, n - 1.0);
        let (x0, y0) = (fx as usize, fy as usize);
        let (x1, y1) = ((x0 + 1).min(self.n - 1), (y0 + 1).min(self.n - 1));
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let a = self.at(x0, y0) + (self.at(x1, y0) - self.at(x0, y0)) * tx;
        let b = self.at(x0, y1) + (self.at(x1, y1) - self.at(x0, y1)) * tx;
        a + (b - a) * ty
    }

    pub fn rms(&self) -> f32 {
        (self.data.iter().map(|v| v * v).sum::<f32>() / self.data.len().max(1) as f32).sqrt()
    }

    pub fn scale(&mut self, s: f32) {
        self.data.iter_mut().for_each(|v| *v *= s);
    }
}

/// Standard-normal-ish white noise (sum of four uniforms, rescaled to unit variance).
pub fn white(key: u64, n: usize) -> Field {
    let mut f = Field::zeros(n);
    for y in 0..n {
        for x in 0..n {
            let h = hash(key, x as i64, y as i64);
            let s = unit(h) + unit2(h) + unit(hash(h, 1, 0)) + unit2(hash(h, 1, 0)) - 2.0;
            f.data[y * n + x] = s * 1.732_050_8; // var of a sum of 4 U(0,1) is 1/3
        }
    }
    f
}

fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as usize;
    let k: Vec<f32> = (0..=2 * r).map(|i| (-((i as f32 - r as f32).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
    let s: f32 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

/// Separable Gaussian blur with clamped borders.
pub fn blur(field: &Field, sigma: f32) -> Field {
    if sigma < 0.3 {
        return field.clone();
    }
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as isize;
    let n = field.n;
    let mut tmp = Field::zeros(n);
    for y in 0..n {
        let row = &field.data[y * n..(y + 1) * n];
        for x in 0..n {
            let mut s = 0.0;
            for (j, w) in k.iter().enumerate() {
                let xx = (x as isize + j as isize - r).clamp(0, n as isize - 1) as usize;
                s += w * row[xx];
            }
            tmp.data[y * n + x] = s;
        }
    }
    let mut out = Field::zeros(n);
    for y in 0..n {
        for (j, w) in k.iter().enumerate() {
            let yy = (y as isize + j as isize - r).clamp(0, n as isize - 1) as usize;
            let src = &tmp.data[yy * n..(yy + 1) * n];
            let dst = &mut out.data[y * n..(y + 1) * n];
            for x in 0..n {
                dst[x] += w * src[x];
            }
        }
    }
    out
}

/// Band-pass noise peaked at `wavelength` pixels: a difference of Gaussians of white
/// noise, `σ₁ = ℓ/5.7`, `σ₂ = 1.6 σ₁` (the DoG's spectrum peaks at `1/ℓ`), unit RMS.
pub fn band_pass(key: u64, n: usize, wavelength: f32) -> Field {
    let w = white(key, n);
    let s1 = (wavelength / 5.7).max(0.35);
    let a = blur(&w, s1);
    let b = blur(&w, 1.6 * s1);
    let mut f = Field { n, data: a.data.iter().zip(&b.data).map(|(x, y)| x - y).collect() };
    let r = f.rms().max(1e-12);
    f.scale(1.0 / r);
    f
}

/// Smooth value noise in [−1, 1] with feature size `cell` pixels (bicubic-smoothstep
/// interpolation of hashed lattice values).
#[inline]
pub fn value_noise(key: u64, p: Vec2, cell: f32) -> f32 {
    let q = p / cell;
    let (x0, y0) = (q.x.floor(), q.y.floor());
    let (tx, ty) = (q.x - x0, q.y - y0);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(tx), s(ty));
    let v = |dx: i64, dy: i64| 2.0 * unit(hash(key, x0 as i64 + dx, y0 as i64 + dy)) - 1.0;
    let a = v(0, 0) + (v(1, 0) - v(0, 0)) * sx;
    let b = v(0, 1) + (v(1, 1) - v(0, 1)) * sx;
    a + (b - a) * sy
}

/// Two octaves of value noise (fBm), roughly in [−1, 1].
#[inline]
pub fn fbm(key: u64, p: Vec2, cell: f32) -> f32 {
    0.67 * value_noise(key, p, cell) + 0.33 * value_noise(key ^ 0x5151, p, 0.5 * cell)
}

/// Line-integral convolution of `field` at `p` along the unit direction `t` (pixels):
/// a Gaussian-weighted mean over `±2σ`, so the result varies slowly along `t` and keeps
/// the field's spectrum across it.
#[inline]
pub fn lic(field: &Field, p: Vec2, t: Vec2, sigma: f32, step: f32) -> f32 {
    let k = (2.0 * sigma / step).ceil() as i32;
    let inv = -0.5 / (sigma * sigma);
    let (mut s, mut w) = (0.0, 0.0);
    for i in -k..=k {
        let d = i as f32 * step;
        let wi = (d * d * inv).exp();
        s += wi * field.sample(p + t * d);
        w += wi;
    }
    s / w
}

/// The RMS of [`lic`] over `field` (a few hundred points and directions), to normalize it.
pub fn lic_rms(field: &Field, sigma: f32, step: f32, key: u64) -> f32 {
    let n = field.n as f32;
    let mut sum = 0.0f64;
    let count = 512;
    for i in 0..count {
        let h = hash(key, i, 7);
        let p = Vec2::new(n * (0.1 + 0.8 * unit(h)), n * (0.1 + 0.8 * unit2(h)));
        let a = std::f32::consts::PI * unit(hash(h, 3, 3));
        let v = lic(field, p, Vec2::new(a.cos(), a.sin()), sigma, step);
        sum += (v * v) as f64;
    }
    ((sum / count as f64).sqrt() as f32).max(1e-6)
}

/// A point of a jittered grid: the cell `(cx, cy)`'s random point and two more uniforms.
#[inline]
pub fn cell_point(key: u64, cx: i64, cy: i64, cell: f32) -> (Vec2, f32, f32) {
    let h = hash(key, cx, cy);
    let h2 = hash(h, 11, 13);
    let p = Vec2::new((cx as f32 + unit(h)) * cell, (cy as f32 + unit2(h)) * cell);
    (p, unit(h2), unit2(h2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_pass_noise_is_normalized_and_deterministic() {
        let a = band_pass(7, 64, 8.0);
        let b = band_pass(7, 64, 8.0);
        assert_eq!(a, b);
        assert!((a.rms() - 1.0).abs() < 1e-4);
        assert_ne!(a, band_pass(8, 64, 8.0));
        let mean = a.data.iter().sum::<f32>() / a.data.len() as f32;
        assert!(mean.abs() < 0.1, "{mean}");
    }

    #[test]
    fn lic_smooths_along_its_direction_only() {
        let f = band_pass(3, 128, 8.0);
        // Along x, neighbouring LIC values (smoothed along x) differ less than across.
        let (mut along, mut across) = (0.0, 0.0);
        for y in 20..100 {
            for x in 20..100 {
                let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let c = lic(&f, p, Vec2::X, 8.0, 1.0);
                along += (lic(&f, p + Vec2::X * 2.0, Vec2::X, 8.0, 1.0) - c).abs();
                across += (lic(&f, p + Vec2::Y * 2.0, Vec2::X, 8.0, 1.0) - c).abs();
            }
        }
        assert!(across > 3.0 * along, "along {along}, across {across}");
    }
}
