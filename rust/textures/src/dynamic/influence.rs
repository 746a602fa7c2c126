//! Influence maps (docs/design.md#influence): how much an expression (or a
//! blendshape at weight 1) compresses or stretches the skin at each texel.
//!
//! Per vertex, with `E` the mean one-ring edge length ([`super::EdgeRings::mean_lengths`]):
//! compress `I_c = E_N − E_P` where `E_P < E_N`, else 0; stretch `I_s = E_P − E_N` where
//! `E_P > E_N`, else 0. [`Units::Centimetres`] keeps those differences as they are (the
//! design's definition); [`Units::Relative`] divides them by `E_N`, giving the strain
//! (0.1 = edges 10 % shorter), which is what the extraction's softmax and the run-time
//! normalization use: centimetre differences of a few hundredths make a softmax nearly
//! uniform (measured in docs/dynamic-textures.md), and relative values compare a thin
//! eyelid and a cheek on one scale. Texels interpolate the vertex values through the
//! layout's [`TexelMap`]; the map is stored as R = compress, G = stretch, B = 0.

use crate::io::Texture;
use facerig_core::geometry_image::{TexelMap, UvLayout};
use rayon::prelude::*;

/// What an influence value measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Edge-length difference in centimetres (the design's raw definition).
    Centimetres,
    /// Edge-length difference over the neutral's edge length (strain, unitless).
    Relative,
}

/// Per-vertex influence, `[compress, stretch]` per template vertex (zero off the region).
pub fn vertex_influence(neutral_lengths: &[f32], lengths: &[f32], units: Units) -> Vec<[f32; 2]> {
    assert_eq!(neutral_lengths.len(), lengths.len());
    neutral_lengths
        .iter()
        .zip(lengths)
        .map(|(&n, &p)| {
            if n <= 0.0 {
                return [0.0, 0.0];
            }
            let d = match units {
                Units::Centimetres => p - n,
                Units::Relative => (p - n) / n,
            };
            if d < 0.0 {
                [-d, 0.0]
            } else {
                [0.0, d]
            }
        })
        .collect()
}

/// A layout's rasterization with what rasterizing per-vertex influence needs.
pub struct Rasterizer<'a> {
    pub layout: &'a UvLayout,
    pub map: &'a TexelMap,
}

impl Rasterizer<'_> {
    pub fn resolution(&self) -> usize {
        self.map.resolution
    }

    /// Interpolates `[compress, stretch]` vertex values at every texel: a 2-channel
    /// texture (empty texels 0), in parallel over rows. Negative values, which the
    /// margins' linear extrapolation can make, are clamped to 0.
    pub fn rasterize(&self, values: &[[f32; 2]]) -> Texture {
        let r = self.map.resolution;
        let mut data = vec![0.0f32; r * r * 2];
        data.par_chunks_mut(r * 2).enumerate().for_each(|(y, row)| {
            for x in 0..r {
                let i = y * r + x;
                let t = self.map.triangle[i];
                if t == TexelMap::EMPTY {
                    continue;
                }
                let vs = self.layout.triangle_vertices(t as usize);
                let b = self.map.weights[i];
                for c in 0..2 {
                    let v = values[vs[0] as usize][c] * b[0] + values[vs[1] as usize][c] * b[1] + values[vs[2] as usize][c] * b[2];
                    row[2 * x + c] = v.max(0.0);
                }
            }
        });
        Texture::from_data(r, r, 2, data)
    }

    /// Texels a chart covers (not the extrapolated margin), as a mask.
    pub fn covered(&self) -> Vec<bool> {
        self.map.coverage.iter().map(|&c| c == 1).collect()
    }
}

/// An influence texture as stored: RGB with R = compress, G = stretch, B = 0.
pub fn to_rgb(influence: &Texture) -> Texture {
    assert_eq!(influence.channels, 2);
    let data = influence.data.chunks_exact(2).flat_map(|p| [p[0], p[1], 0.0]).collect();
    Texture::from_data(influence.width, influence.height, 3, data)
}
