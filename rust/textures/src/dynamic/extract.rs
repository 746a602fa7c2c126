//! Compress and stretch maps from a subject's expression textures
//! (docs/design.md#extraction): per texel a softmax over the K expressions of their
//! influence, `Î_k = exp(I_k/τ) / Σ_j exp(I_j/τ)`, and `T_C = Σ_k Î_c,k T_k` (compress),
//! `T_S = Σ_k Î_s,k T_k` (stretch), for every map kind (albedo, specular, displacement).
//!
//! `τ` is the temperature, in the influence's units: with centimetre differences and
//! τ = 1 (the plain softmax) every weight is within a few percent of 1/K, so `T_C` is
//! the mean expression; the measured choice is relative influence with a small τ, which
//! makes `T_C` the texture of the expressions that compress that texel most.
//!
//! Besides the maps the extraction returns the *reference influence*
//! `R = Σ_k Î_k I_k`: how strongly the expressions that make up `T_C` (`T_S`) compress
//! (stretch) each texel. The run time divides a blendshape's influence by it (see
//! [`super::blend`]), so weight 1 on a shape that strains a texel as much as the
//! extraction's expressions gives back `T_C` there.
//!
//! Memory stays at a few texture sizes for any K: a first pass finds each texel's
//! softmax maximum and denominator (online), the second accumulates the maps while the
//! caller loads one expression's textures at a time.

use crate::io::Texture;
use rayon::prelude::*;

/// Diagnostics of the softmax weights over the texels a chart covers whose largest
/// influence is at least `strained_threshold` (elsewhere weights do not matter: every
/// blendshape's influence there is ≈ 0).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SoftmaxStats {
    pub expressions: usize,
    pub strained_threshold: f32,
    /// Texels counted, compress and stretch.
    pub texels: [usize; 2],
    /// Mean of each texel's largest weight (1/K: uniform; 1: one expression).
    pub mean_max_weight: [f32; 2],
    /// Mean entropy of the weights over ln K (1: uniform; 0: one expression).
    pub mean_normalized_entropy: [f32; 2],
}

/// What [`extract`] makes.
pub struct Extracted {
    /// Per map kind, in the caller's order: (compress, stretch).
    pub maps: Vec<(Texture, Texture)>,
    /// Reference influence, 2 channels: R = compress, G = stretch.
    pub reference: Texture,
    pub stats: SoftmaxStats,
}

/// Runs the extraction over `k` expressions. `influence(i)` gives expression `i`'s
/// 2-channel influence map (it is called twice per expression); `textures(i)` its maps
/// (same kinds, sizes and channel counts for every expression); `covered` marks the texels
/// that count for the statistics.
pub fn extract<E>(
    k: usize,
    temperature: f32,
    strained_threshold: f32,
    covered: &[bool],
    mut influence: impl FnMut(usize) -> Result<Texture, E>,
    mut textures: impl FnMut(usize) -> Result<Vec<Texture>, E>,
) -> Result<Extracted, E> {
    assert!(k > 0, "the extraction needs at least one expression");
    assert!(temperature > 0.0 && temperature.is_finite());
    let inv_t = 1.0 / temperature;

    // Pass 1: per texel and channel, the largest I/τ and Σ exp(I/τ − max), online; and the
    // largest raw influence (for the statistics' mask).
    let first = influence(0)?;
    let n = first.width * first.height;
    let (width, height) = (first.width, first.height);
    assert_eq!(covered.len(), n, "coverage mask size");
    let mut max = vec![f32::NEG_INFINITY; 2 * n];
    let mut sum = vec![0.0f32; 2 * n];
    let mut peak = vec![0.0f32; 2 * n];
    let mut update = |inf: &Texture| {
        assert_eq!((inf.width, inf.height, inf.channels), (width, height, 2), "influence map size");
        max.par_iter_mut().zip(sum.par_iter_mut()).zip(peak.par_iter_mut()).zip(&inf.data).for_each(|(((m, s), p), &v)| {
            let z = v * inv_t;
            if z > *m {
                *s = *s * (*m - z).exp() + 1.0;
                *m = z;
            } else {
                *s += (z - *m).exp();
            }
            *p = p.max(v);
        });
    };
    update(&first);
    drop(first);
    for i in 1..k {
        update(&influence(i)?);
    }

    // Pass 2: accumulate Σ Î T per map kind, the reference and the statistics.
    let mut maps: Vec<(Texture, Texture)> = Vec::new();
    let mut reference = vec![0.0f32; 2 * n];
    let mut max_w = vec![0.0f32; 2 * n];
    let mut entropy = vec![0.0f32; 2 * n];
    for i in 0..k {
        let inf = influence(i)?;
        let texs = textures(i)?;
        if maps.is_empty() {
            maps = texs.iter().map(|t| (Texture::filled(t.width, t.height, t.channels, 0.0), Texture::filled(t.width, t.height, t.channels, 0.0))).collect();
        }
        assert_eq!(texs.len(), maps.len(), "every expression has the same map kinds");
        // The weights of this expression, both channels.
        let w: Vec<f32> = (0..2 * n).into_par_iter().map(|j| (inf.data[j] * inv_t - max[j]).exp() / sum[j]).collect();
        reference.par_iter_mut().zip(max_w.par_iter_mut()).zip(entropy.par_iter_mut()).enumerate().for_each(|(j, ((r, mw), h))| {
            let wj = w[j];
            *r += wj * inf.data[j];
            *mw = mw.max(wj);
            if wj > 0.0 {
                *h -= wj * wj.ln();
            }
        });
        for (t, (tc, ts)) in texs.iter().zip(maps.iter_mut()) {
            assert_eq!((t.width, t.height), (width, height), "expression textures match the influence size");
            let ch = t.channels;
            tc.data.par_chunks_mut(ch).zip(ts.data.par_chunks_mut(ch)).zip(t.data.par_chunks(ch)).enumerate().for_each(|(j, ((c, s), v))| {
                let (wc, ws) = (w[2 * j], w[2 * j + 1]);
                for q in 0..ch {
                    c[q] += wc * v[q];
                    s[q] += ws * v[q];
                }
            });
        }
    }

    let mut stats = SoftmaxStats { expressions: k, strained_threshold, ..Default::default() };
    let ln_k = (k as f32).ln().max(f32::MIN_POSITIVE);
    for c in 0..2 {
        let (mut count, mut mw, mut h) = (0usize, 0.0f64, 0.0f64);
        for j in 0..n {
            if covered[j] && peak[2 * j + c] >= strained_threshold {
                count += 1;
                mw += max_w[2 * j + c] as f64;
                h += (entropy[2 * j + c] / ln_k) as f64;
            }
        }
        stats.texels[c] = count;
        if count > 0 {
            stats.mean_max_weight[c] = (mw / count as f64) as f32;
            stats.mean_normalized_entropy[c] = (h / count as f64) as f32;
        }
    }
    Ok(Extracted { maps, reference: Texture::from_data(width, height, 2, reference), stats })
}
