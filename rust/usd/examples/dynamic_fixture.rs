//! Writes a rig with a dynamic skin and small, valid texture files, for the tests of the
//! dynamic material before `generate` makes real ones:
//!
//! ```text
//! cargo run --release --ignore-rust-version -p facerig-usd-writer --example dynamic_fixture -- \
//!     OUT [--format usdc|usda|usdz] [--shapes N] [--size PX] [--animate-weights] [--shape-names ict|arkit]
//! ```
//!
//! OUT gets `rig.<format>`, `skin.mtlx` and `textures/` in the rig output layout: the
//! template rig (sampled identity, template blendshapes), the first N blendshapes (default
//! all 55) in the influence textures, maps of PX² texels (default 32) with structure that
//! differs per file, in the files' real encodings (16-bit sRGB PNG albedo, half `Y` EXR
//! specular and displacement in mm, 16-bit linear RGBA PNG influence). `--shape-names arkit`
//! writes it with Apple ARKit's shape names (docs/arkit.md).

use facerig_core::identity::sample_identity;
use facerig_core::rig::{Rig, SkinMap};
use facerig_core::{LoadOptions, Silent, Template};
use facerig_textures::io::{write_exr, write_png, ExrOptions, PngOptions, Texture};
use facerig_usd_writer::{skin, textures, write_rig_with, write_skin_mtlx_with, Format, LayerInfo, WriteOptions};
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// A smooth pattern in [0, 1] that differs per `seed` (so swapped files would show).
fn pattern(size: usize, channels: usize, seed: usize, f: impl Fn(usize, f32) -> f32) -> Texture {
    Texture::from_fn(size, size, channels, |x, y, t| {
        let (u, v) = (x as f32 / size as f32, y as f32 / size as f32);
        for (c, out) in t.iter_mut().enumerate() {
            let phase = (seed * 7 + c * 3) as f32;
            let s = 0.5 + 0.5 * ((u * 6.3 + phase).sin() * (v * 4.1 + 0.7 * phase).cos());
            *out = f(c, s);
        }
    })
}

fn write_maps(dir: &Path, dynamic: &facerig_core::rig::DynamicSkin, size: usize) -> Result<()> {
    for (m, map) in dynamic.maps.iter().enumerate() {
        for (r, file) in [&map.neutral, &map.compress, &map.stretch].into_iter().enumerate() {
            let seed = 3 * m + r;
            let path = dir.join(file);
            match map.kind {
                // Linear reflectance of skin-like tones, written as 16-bit sRGB.
                SkinMap::Albedo => {
                    let t = pattern(size, 3, seed, |c, s| [0.45, 0.3, 0.25][c] + 0.25 * s);
                    write_png(&path, &t, PngOptions { depth: facerig_textures::io::BitDepth::Sixteen, ..PngOptions::SRGB8 })?
                }
                SkinMap::Specular => write_exr(&path, &pattern(size, 1, seed, |_, s| 0.2 + 0.6 * s), ExrOptions::HALF)?,
                // Millimetres: pores and wrinkles are a fraction of a millimetre deep.
                SkinMap::Displacement => write_exr(&path, &pattern(size, 1, seed, |_, s| 0.4 * s - 0.2), ExrOptions::HALF)?,
            }
        }
    }
    for (k, tex) in dynamic.influence.iter().enumerate() {
        // Empty channel pairs are zero, as the packing defines.
        let empty = tex.shapes.clone().map(|s| s.is_none());
        let t = pattern(size, 4, 100 + k, |c, s| if empty[c / 2] { 0.0 } else { s });
        write_png(&dir.join(&tex.file), &t, PngOptions::LINEAR16)?;
    }
    Ok(())
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let mut out: Option<PathBuf> = None;
    let (mut format, mut shapes, mut size, mut options) = (Format::Usdc, usize::MAX, 32usize, WriteOptions::default());
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--format" => format = value()?.parse()?,
            "--shapes" => shapes = value()?.parse()?,
            "--size" => size = value()?.parse()?,
            "--animate-weights" => options.animate_material_weights = true,
            "--shape-names" => options.shape_names = value()?.parse()?,
            _ if out.is_none() && !a.starts_with('-') => out = Some(PathBuf::from(&a)),
            _ => return Err(format!("unknown argument {a}").into()),
        }
    }
    let out = out.ok_or("usage: dynamic_fixture OUT [--format F] [--shapes N] [--size PX] [--animate-weights] [--shape-names ict|arkit]")?;

    let template = Template::load(&LoadOptions::default(), &Silent)?;
    let (_, neutral) = sample_identity(&template, 11, 1.0);
    let mut rig = Rig::build(&template, &neutral.positions, &template.blendshapes, "template")?;
    let names: Vec<String> = rig.blendshape_names.iter().take(shapes).cloned().collect();
    let dynamic = skin::standard_dynamic_skin(&names);

    std::fs::create_dir_all(&out)?;
    textures::write_skin_albedo(&[None, None], &out)?;
    write_maps(&out, &dynamic, size)?;
    rig.materials.iter_mut().find(|m| m.name == "Skin").ok_or("no Skin material")?.dynamic = Some(dynamic);

    let info = LayerInfo { generator: "facerig-usd".into(), version: env!("CARGO_PKG_VERSION").into(), ..Default::default() };
    let path = out.join(format!("rig.{}", format.extension()));
    write_rig_with(&rig, &info, &path, &options)?;
    write_skin_mtlx_with(&rig, &out, &options)?;
    println!("{}", path.display());
    Ok(())
}
