//! Writing a subject's textures into the database layout (`facerig_core::dataset::TextureMeta`).

use super::maps::{Maps, SubjectSkin};
use super::params::SkinTruth;
use super::sheet;
use super::{TextureOptions, SKIN_MODEL_VERSION};
use crate::SynthError;
use facerig_core::dataset::{texture_relative_path, TextureKey, TextureMapMeta, TextureMeta};
use facerig_textures::io::{write_exr, write_png, ExrOptions, PngCompression, PngOptions};
use glam::Vec3;
use std::path::Path;

/// The neutral maps cover both skin tiles; expressions only the face tile, which holds
/// all of the strain (docs/textures-synth.md measures the head tile's).
pub const NEUTRAL_TILES: [u32; 2] = [1001, 1002];
pub const EXPRESSION_TILES: [u32; 1] = [1001];

/// Albedo PNGs use the fast deflate: noisy maps barely compress further.
const ALBEDO_PNG: PngOptions = PngOptions { compression: PngCompression::Fast, ..PngOptions::SRGB8 };

/// The `textures` entry of `dataset.json`.
pub fn texture_meta(options: &TextureOptions) -> TextureMeta {
    let map = |name: &str, format: &str, encoding: &str, channels, units: &str, range| TextureMapMeta {
        name: name.into(),
        format: format.into(),
        encoding: encoding.into(),
        channels,
        units: units.into(),
        range,
    };
    TextureMeta {
        resolution: options.resolution,
        neutral_tiles: NEUTRAL_TILES.to_vec(),
        expression_tiles: EXPRESSION_TILES.to_vec(),
        maps: vec![
            map("albedo", "png", "srgb8", 3, "reflectance", [0.0, 1.0]),
            map("specular", "exr", "half", 1, "intensity", [0.0, 1.0]),
            map("displacement", "exr", "half", 1, "mm", [-10.0, 10.0]),
        ],
        contact_sheet: options.contact_sheet,
        skin_model_version: Some(SKIN_MODEL_VERSION),
    }
}

fn write_maps(root: &Path, subject: &str, key: TextureKey, tile: u32, maps: &Maps) -> Result<(), SynthError> {
    let path = |map: &str, ext: &str| root.join(texture_relative_path(subject, key, map, tile, ext));
    let albedo = path("albedo", "png");
    let dir = albedo.parent().expect("texture folder");
    std::fs::create_dir_all(dir).map_err(|e| SynthError::io(dir, e))?;
    let err = |e: facerig_textures::TextureError| SynthError::Invalid { path: albedo.clone(), message: e.to_string() };
    write_png(&albedo, &maps.albedo, ALBEDO_PNG).map_err(err)?;
    write_exr(&path("specular", "exr"), &maps.specular, ExrOptions::HALF).map_err(err)?;
    write_exr(&path("displacement", "exr"), &maps.displacement, ExrOptions::HALF).map_err(err)?;
    Ok(())
}

/// Writes the subject's neutral maps, one set per FACS expression (`(name, noiseless
/// positions)`), the contact sheet and `truth/<id>/skin.json`. `root` is the database
/// folder.
pub fn write_subject_textures(
    root: &Path,
    skin: &SubjectSkin,
    truth: &SkinTruth,
    expressions: &[(String, Vec<Vec3>)],
    options: &TextureOptions,
) -> Result<(), SynthError> {
    let id = truth.id.as_str();
    let neutral = skin.neutral_maps();
    for (maps, tile) in neutral.iter().zip(NEUTRAL_TILES) {
        write_maps(root, id, TextureKey::Neutral, tile, maps)?;
    }
    let mut sheet_maps: Vec<Maps> = Vec::new();
    for (name, positions) in expressions {
        let e = skin.expression_maps(positions);
        write_maps(root, id, TextureKey::Facs(name), EXPRESSION_TILES[0], &e.maps)?;
        if options.contact_sheet {
            // Keep thumbnails only: full maps of 26 expressions would cost memory.
            sheet_maps.push(sheet::thumbnail_maps(&e.maps, skin.atlas.mm_per_texel));
        }
    }
    if options.contact_sheet {
        let neutral_thumb = sheet::thumbnail_maps(&neutral[0], skin.atlas.mm_per_texel);
        let mut entries: Vec<(String, &Maps)> = vec![("N".into(), &neutral_thumb)];
        for ((name, _), m) in expressions.iter().zip(&sheet_maps) {
            entries.push((sheet::short_label(name), m));
        }
        let sheet = sheet::contact_sheet_prepared(&entries);
        let path = root.join("subjects").join(id).join("textures").join("contact_sheet.png");
        write_png(&path, &sheet, ALBEDO_PNG).map_err(|e| SynthError::Invalid { path: path.clone(), message: e.to_string() })?;
    }
    let dir = root.join("truth").join(id);
    std::fs::create_dir_all(&dir).map_err(|e| SynthError::io(&dir, e))?;
    let path = dir.join("skin.json");
    std::fs::write(&path, serde_json::to_string_pretty(truth).expect("serializable")).map_err(|e| SynthError::io(&path, e))
}

