//! Influence maps packed for a shader: two blendshapes per RGBA texture (R, G =
//! compress, stretch of the first; B, A = those of the second), so 55 shapes take 28
//! samplers instead of 55. 16-bit linear PNG keeps the [0, 1] normalized influence to
//! 1/65535, which every DCC and MaterialX's image node read as raw data.

use super::blend::ShapeInfluence;
use crate::io::Texture;

/// Packs full-size 2-channel maps, pairwise in order; an odd last texture has zero B, A.
pub fn pack_pairs(maps: &[&Texture]) -> Vec<Texture> {
    maps.chunks(2)
        .map(|pair| {
            let (w, h) = (pair[0].width, pair[0].height);
            let mut t = Texture::filled(w, h, 4, 0.0);
            for (slot, m) in pair.iter().enumerate() {
                assert_eq!((m.width, m.height, m.channels), (w, h, 2), "influence maps share one size");
                for (px, v) in t.data.chunks_exact_mut(4).zip(m.data.chunks_exact(2)) {
                    px[2 * slot] = v[0];
                    px[2 * slot + 1] = v[1];
                }
            }
            t
        })
        .collect()
}

/// The two shapes' 2-channel maps of one packed RGBA texture.
pub fn unpack_pair(packed: &Texture) -> [Texture; 2] {
    assert_eq!(packed.channels, 4, "a packed influence texture is RGBA");
    [0, 1].map(|slot| {
        let data = packed.data.chunks_exact(4).flat_map(|px| [px[2 * slot], px[2 * slot + 1]]).collect();
        Texture::from_data(packed.width, packed.height, 2, data)
    })
}

/// Unpacks into cropped [`ShapeInfluence`]s, for the named slots.
pub fn unpack_shapes(packed: &Texture, names: &[Option<String>; 2]) -> Vec<ShapeInfluence> {
    unpack_pair(packed).iter().zip(names).filter_map(|(m, n)| n.as_ref().map(|n| ShapeInfluence::new(n, m))).collect()
}
