//! Synthetic skin textures (docs/textures-synth.md): per subject, neutral albedo,
//! specular intensity and displacement on the face (1001) and head (1002) UV tiles, and
//! per FACS expression the face tile's maps with strain-driven wrinkles, fold darkening,
//! flush and blanch, specular change and stretched pores.
//!
//! - [`params`]: the skin population (identity → parameters) and a subject's parameters;
//! - [`chromophores`]: the two-chromophore (melanin, haemoglobin) albedo model;
//! - [`atlas`]: the template's tiles at a resolution, with region masks and folds;
//! - [`strain`]: principal stretches of the UV-space metric;
//! - [`maps`]: the maps themselves; [`sheet`]: the contact sheet; [`write`]: files.

pub mod atlas;
pub mod chromophores;
pub mod maps;
pub mod noise;
pub mod params;
pub mod sheet;
pub mod strain;
pub mod write;

pub use atlas::SkinAtlas;
pub use maps::{ExpressionMaps, Keys, Maps, SubjectSkin};
pub use params::{SkinParams, SkinPopulation, SkinTruth, SKIN_MODEL_VERSION};

use crate::perform::expression;
use crate::population::Population;
use crate::subject::{normals, Subject};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Texture resolutions `synth` accepts.
pub const MIN_RESOLUTION: usize = 64;
pub const MAX_RESOLUTION: usize = 4096;

/// Texture generation settings of `facerig-usd synth`.
#[derive(Clone, Debug, PartialEq)]
pub struct TextureOptions {
    /// Texels per side of each tile (1024 by default, 512 for quick sets).
    pub resolution: usize,
    /// Write `textures/contact_sheet.png` per subject.
    pub contact_sheet: bool,
}

impl Default for TextureOptions {
    fn default() -> Self {
        TextureOptions { resolution: 1024, contact_sheet: true }
    }
}

/// Expressions whose wrinkles, age-scaled and kept in one region each, are every
/// subject's static lines: forehead lines (brow raise), glabellar lines (brow lowering),
/// crow's feet (smile), by their action units.
pub const STATIC_SOURCES: [&[&str]; 3] = [&["AU1", "AU2"], &["AU4"], &["AU6", "AU12"]];

/// The subject's texture stream: independent of its geometry stream (so textures never
/// change the geometry's bytes) and of every other subject's.
pub fn texture_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7E47_0000_5EED_0000);
    rng.set_stream(1 + index as u64);
    rng
}

/// A stream for redrawing a subject's hidden patterns (`Keys::with_hidden_patterns_redrawn`),
/// one per `draw`, apart from every stream `synth` uses.
pub fn redraw_rng(seed: u64, index: usize, draw: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x41DD_E400_0000_0000 ^ draw.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(1 + index as u64);
    rng
}

/// The subject's noiseless positions in the expressions whose wrinkles become its static
/// lines ([`STATIC_SOURCES`]).
pub fn static_sources(population: &Population, names: &[&str], subject: &Subject) -> Vec<Vec<glam::Vec3>> {
    STATIC_SOURCES.iter().map(|aus| expression(population, subject, &au_weights(names, aus))).collect()
}

/// Label weights (1 on the shapes of the given action units).
pub fn au_weights(names: &[&str], aus: &[&str]) -> Vec<f32> {
    let mut w = vec![0.0f32; names.len()];
    for au in aus {
        for shape in crate::facs::shapes_of(au) {
            if let Some(k) = names.iter().position(|n| n == shape) {
                w[k] = 1.0;
            }
        }
    }
    w
}

/// A subject's skin: parameters drawn from its identity and its texture stream, noise
/// keys, and the static lines from its own expressions.
pub fn subject_skin<'a>(
    atlas: &'a SkinAtlas,
    skin_population: &SkinPopulation,
    population: &Population,
    names: &[&str],
    subject: &Subject,
    rng: &mut ChaCha8Rng,
) -> (SubjectSkin<'a>, SkinTruth) {
    let idiosyncratic = normals(rng, params::LATENT);
    let latent = skin_population.latent(&subject.identity, &idiosyncratic);
    let params = SkinParams::from_latent(&latent);
    let keys = Keys::draw(rng);
    let skin = SubjectSkin::new(atlas, params.clone(), keys, &subject.neutral, &static_sources(population, names, subject));
    let truth = SkinTruth { id: subject.id.clone(), skin_model_version: SKIN_MODEL_VERSION, idiosyncratic, latent, params };
    (skin, truth)
}
