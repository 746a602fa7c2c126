//! The strain features of network 2 (docs/texture-nets.md, "Strain features"): per texel,
//! `ln J` (area ratio), `ln λ_u`, `ln λ_v` (stretch along the image's x and y) of the
//! expression `G + O` against the neutral `G`, from the UV metric
//! `M = [du·du, du·dv; du·dv, dv·dv]` with forward differences (the last column / row
//! repeats the one before), clamped to ±1. A fixed layer, not learned; the same as
//! `strain_features` in scripts/facerig_train/texture.py (the golden fixture checks it).

/// Channels of [`strain_features`].
pub const STRAIN_CHANNELS: usize = 3;
const CLAMP: f32 = 1.0;
const EPS: f32 = 1e-6;
const EPS_DET: f32 = 1e-10;

/// `geometry` and `offset` `[3, H, W]` channel-first (cm) → `[3, H, W]`: ln J, ln λ_u, ln λ_v.
pub fn strain_features(geometry: &[f32], offset: &[f32], h: usize, w: usize) -> Vec<f32> {
    let n = h * w;
    assert!(geometry.len() == 3 * n && offset.len() == 3 * n, "strain_features: images of 3 × {h} × {w}");
    let neutral = |c: usize, y: usize, x: usize| geometry[c * n + y * w + x];
    let expression = |c: usize, y: usize, x: usize| geometry[c * n + y * w + x] + offset[c * n + y * w + x];
    let mut out = vec![0.0f32; STRAIN_CHANNELS * n];
    for y in 0..h {
        for x in 0..w {
            let (mn, me) = (metric(&neutral, y, x, h, w), metric(&expression, y, x, h, w));
            let t = y * w + x;
            out[t] = (0.5 * ((me.det + EPS_DET) / (mn.det + EPS_DET)).ln()).clamp(-CLAMP, CLAMP);
            out[n + t] = (0.5 * ((me.uu + EPS) / (mn.uu + EPS)).ln()).clamp(-CLAMP, CLAMP);
            out[2 * n + t] = (0.5 * ((me.vv + EPS) / (mn.vv + EPS)).ln()).clamp(-CLAMP, CLAMP);
        }
    }
    out
}

struct Metric {
    uu: f32,
    vv: f32,
    det: f32,
}

/// The first fundamental form of the image `p(c, y, x)` at one texel, in texel units.
fn metric(p: &impl Fn(usize, usize, usize) -> f32, y: usize, x: usize, h: usize, w: usize) -> Metric {
    // Forward differences; the last column / row uses the one before (a 1-texel side has none).
    let du: [f32; 3] = std::array::from_fn(|c| if w > 1 { let x0 = x.min(w - 2); p(c, y, x0 + 1) - p(c, y, x0) } else { 0.0 });
    let dv: [f32; 3] = std::array::from_fn(|c| if h > 1 { let y0 = y.min(h - 2); p(c, y0 + 1, x) - p(c, y0, x) } else { 0.0 });
    let dot = |a: &[f32; 3], b: &[f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (uu, uv, vv) = (dot(&du, &du), dot(&du, &dv), dot(&dv, &dv));
    Metric { uu, vv, det: (uu * vv - uv * uv).max(0.0) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat sheet scaled by (1.2, 0.9): ln λ_u = ln 1.2, ln λ_v = ln 0.9, ln J their sum;
    /// a zero offset gives zero strain.
    #[test]
    fn uniform_scaling_gives_its_log_stretches() {
        let (h, w) = (5, 6);
        let n = h * w;
        let mut g = vec![0.0f32; 3 * n];
        let mut o = vec![0.0f32; 3 * n];
        for y in 0..h {
            for x in 0..w {
                g[y * w + x] = x as f32;
                g[n + y * w + x] = y as f32;
                o[y * w + x] = 0.2 * x as f32;
                o[n + y * w + x] = -0.1 * y as f32;
            }
        }
        let s = strain_features(&g, &o, h, w);
        for t in 0..n {
            assert!((s[n + t] - 1.2f32.ln()).abs() < 1e-5 && (s[2 * n + t] - 0.9f32.ln()).abs() < 1e-5, "texel {t}");
            assert!((s[t] - (1.2f32 * 0.9).ln()).abs() < 1e-5, "texel {t}: {}", s[t]);
        }
        assert!(strain_features(&g, &vec![0.0; 3 * n], h, w).iter().all(|v| v.abs() < 1e-6));
    }
}
