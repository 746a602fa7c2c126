//! Stage 5, the skin textures: a baked dynamic texture set into the rig (its maps, the
//! influence maps of the rig's own blendshapes, the dynamic skin material;
//! docs/dynamic-textures.md), or such a set made by the texture networks from the
//! neutral albedo alone (docs/texture-nets.md).

use crate::output::Albedo;
use crate::subject::Subject;
use crate::util::hex;
use anyhow::{bail, Context, Result};
use facerig_core::rig::{DynamicMap, DynamicSkin, InfluenceTexture, SkinMap};
use facerig_core::template::Template;
use facerig_nets::resample::{box_downsample, lanczos_resize};
use facerig_nets::texture::{generate_maps, upscale, TextureNetworks, TextureSpace};
use facerig_textures::dynamic::set::{map_file, write_map_with, DynamicSet, MANIFEST};
use facerig_textures::dynamic::{bake_with, rig_set, BakeOptions, ExpressionScan, FaceRegion, InfluenceFiles};
use facerig_textures::io::{PngCompression, Texture, TextureError};
use facerig_usd_writer::textures::summarize_png;
use glam::Vec3;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where a rig keeps its textures, relative to the rig file.
const TEXTURES: &str = "textures";

/// Opens the set (cheap checks before any work) and makes its neutral albedo the face
/// tile's albedo; a different face-tile albedo is an error, since the set's compress and
/// stretch maps are differences from its own neutral.
pub fn open_set(dir: &Path, albedo: &mut Albedo) -> Result<DynamicSet> {
    let set = DynamicSet::open(dir).with_context(|| format!("--dynamic-textures {}", dir.display()))?;
    let neutral = set.path(&set.manifest.maps[&SkinMap::Albedo].neutral);
    match &albedo[0] {
        None => albedo[0] = Some((neutral.clone(), summarize_png(&neutral)?)),
        Some((given, _)) => {
            let read = |p: &Path| std::fs::read(p).with_context(|| format!("{}: cannot read", p.display()));
            if read(given)? != read(&neutral)? {
                bail!(
                    "--albedo {} is not the neutral albedo of --dynamic-textures ({}): the compress and stretch \
                     maps are made against that one; leave out --albedo's face tile or bake the set from it",
                    given.display(),
                    neutral.display()
                );
            }
        }
    }
    Ok(set)
}

/// Writes the rig's set into `out/textures/` and gives the skin material its dynamic maps.
pub fn add_to_rig(template: &Template, set: &DynamicSet, subject: &mut Subject, out: &Path) -> Result<()> {
    let region = FaceRegion::new(template, set.manifest.resolution);
    let (neutral, shapes) = subject.geometry();
    let dir = out.join(TEXTURES);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let manifest = rig_set(&region, set, neutral, shapes, &dir)?;
    let rel = |f: &str| format!("{TEXTURES}/{f}");
    let dynamic = DynamicSkin {
        maps: SkinMap::ALL
            .iter()
            .map(|&kind| {
                let f = &manifest.maps[&kind];
                DynamicMap { kind, neutral: rel(&f.neutral), compress: rel(&f.compress), stretch: rel(&f.stretch) }
            })
            .collect(),
        influence: manifest.blendshapes.iter().map(|p| InfluenceTexture { file: rel(&p.file), shapes: p.shapes.clone() }).collect(),
    };
    let skin = subject.rig.materials.iter_mut().find(|m| m.name == "Skin").context("the rig has no Skin material")?;
    skin.dynamic = Some(dynamic);
    let digest = hex(&Sha256::digest(std::fs::read(set.path(MANIFEST)).unwrap_or_default()));
    subject.inputs.insert("dynamicTexturesSha256".into(), digest.clone());
    subject.inputs_json["dynamic_textures"] = serde_json::json!({
        "set": set.dir,
        "manifest_sha256": digest,
        "resolution": manifest.resolution,
        "influence_textures": manifest.blendshapes.len(),
        "shapes_with_influence": manifest.blendshapes.iter().map(|p| p.shapes.iter().flatten().count()).sum::<usize>(),
    });
    Ok(())
}

/// Cheap checks of the texture networks before any work: a face-tile albedo and the
/// networks are there. Returns the networks' folder.
pub fn check_networks(albedo: &Albedo, models: Option<&Path>) -> Result<PathBuf> {
    if albedo[0].is_none() {
        bail!("--texture-networks needs the face tile's albedo (--albedo, tile 1001): the networks start from it");
    }
    let dir = facerig_nets::models_dir(models)?;
    if !TextureNetworks::has(&dir) {
        bail!("--texture-networks: no texture networks in {} ({} and {})", dir.display(), facerig_nets::texture::ALBEDO_FILE, facerig_nets::texture::DETAIL_FILE);
    }
    Ok(dir)
}

/// The texture networks' set for the rig: for each of the template's FACS expressions
/// (`facerig_synth::facs`) applied to the rig's own blendshapes, the networks give albedo,
/// specular and displacement; the set is then baked by the same extraction as
/// `textures bake` into `work` (a temporary folder that must live until the rig is
/// written). The set's neutral albedo becomes the face tile's albedo (resampled when
/// `res` differs from the file's).
pub fn network_set(template: &Template, subject: &Subject, albedo: &mut Albedo, models: &Path, res: Option<usize>, work: &Path) -> Result<(DynamicSet, serde_json::Value)> {
    let nets = TextureNetworks::load(models)?;
    let r = nets.resolution();
    let (path, _) = albedo[0].clone().expect("checked");
    let tex = facerig_textures::io::read_texture(&path).with_context(|| format!("--albedo {}", path.display()))?;
    if tex.width != tex.height || tex.channels < 3 {
        bail!("{}: a {}×{} {}-channel albedo; the networks need a square RGB face tile", path.display(), tex.width, tex.height, tex.channels);
    }
    let src = tex.width;
    let d = res.unwrap_or(src);
    let rgb: Vec<f32> = tex.data.chunks_exact(tex.channels).flat_map(|p| [p[0], p[1], p[2]]).collect();
    let chw = Texture::from_data(src, src, 3, rgb).to_chw();
    let clamp = |v: Vec<f32>| -> Vec<f32> { v.into_iter().map(|x| x.clamp(0.0, 1.0)).collect() };
    let albedo_hi = if d == src { chw.clone() } else { clamp(lanczos_resize(&chw, 3, src, d)) };
    let albedo_lo = if src % r == 0 { box_downsample(&chw, 3, src, src / r) } else { clamp(lanczos_resize(&chw, 3, src, r)) };

    let (neutral, shapes) = subject.geometry();
    let space = TextureSpace::new(template, r);
    let geometry = space.neutral_image(neutral);
    let base = nets.predict(&albedo_lo, &geometry, &vec![0.0; 3 * r * r], r)?;
    let specular_hi: Vec<f32> = upscale(&nets, &base.specular, 1, r, d)?.into_iter().map(|x| x.clamp(0.0, 1.0)).collect();
    let displacement_hi = upscale(&nets, &base.displacement, 1, r, d)?;

    // The neutral maps are copied into the set, so they are files. The expressions' maps
    // are made when the bake's extraction asks for them, one expression at a time, and go
    // to it at full precision: nothing is written, read back or held (they used to go
    // through 16-bit PNG and half EXR files, a third of this stage's time at 1K).
    let src_dir = work.join("maps");
    std::fs::create_dir_all(&src_dir)?;
    let write = |kind: SkinMap, chw: &[f32]| -> Result<PathBuf> {
        let p = src_dir.join(map_file(kind, None));
        write_map_with(&p, kind, &Texture::from_chw(chw, kind.channels(), d), PngCompression::Fast)?;
        Ok(p)
    };
    let mut neutral_maps = BTreeMap::new();
    neutral_maps.insert(SkinMap::Albedo, if d == src { path.clone() } else { write(SkinMap::Albedo, &albedo_hi)? });
    neutral_maps.insert(SkinMap::Specular, write(SkinMap::Specular, &specular_hi)?);
    neutral_maps.insert(SkinMap::Displacement, write(SkinMap::Displacement, &displacement_hi)?);

    let names: Vec<&str> = subject.rig.blendshape_names.iter().map(String::as_str).collect();
    let by_name: BTreeMap<&str, &facerig_core::template::Blendshape> = shapes.iter().map(|s| (s.name.as_str(), s)).collect();
    let facs = facerig_synth::facs::expressions(&names);
    let positions: Vec<Vec<Vec3>> = facs
        .iter()
        .map(|e| {
            let mut p = neutral.clone();
            for (name, _) in names.iter().zip(&e.labels).filter(|(_, &l)| l != 0) {
                let s = by_name[name];
                for (&i, dv) in s.indices.iter().zip(&s.deltas) {
                    p[i as usize] += *dv;
                }
            }
            p
        })
        .collect();
    let scans: Vec<ExpressionScan> = facs.iter().zip(&positions).map(|(e, p)| ExpressionScan { name: &e.name, positions: p }).collect();
    let network_maps = |i: usize| -> std::result::Result<Vec<Texture>, TextureError> {
        let offset = space.offset_image(neutral, &positions[i]);
        let g = generate_maps(&nets, &albedo_lo, &geometry, &offset, &base, [&albedo_hi, &specular_hi, &displacement_hi], d)
            .map_err(|e| TextureError::Invalid { path: nets.dir.clone(), message: format!("texture networks, expression {}: {e}", facs[i].name) })?;
        Ok([(SkinMap::Albedo, &g.albedo), (SkinMap::Specular, &g.specular), (SkinMap::Displacement, &g.displacement)]
            .into_iter()
            .map(|(kind, m)| Texture::from_chw(m, kind.channels(), d))
            .collect())
    };
    let region = FaceRegion::new(template, d);
    let out = work.join("set");
    std::fs::create_dir_all(&out)?;
    let mut manifest = bake_with(&region, neutral, &neutral_maps, &scans, network_maps, InfluenceFiles::ReferenceOnly, BakeOptions::default(), &out, &facerig_core::Silent)?;
    manifest.source = BTreeMap::from([("texture_networks".to_owned(), nets.dir.display().to_string()), ("template".to_owned(), template.digest.clone())]);
    let set = DynamicSet { dir: out, manifest };
    set.write_manifest()?;
    let neutral_albedo = set.path(&set.manifest.maps[&SkinMap::Albedo].neutral);
    albedo[0] = Some((neutral_albedo.clone(), summarize_png(&neutral_albedo)?));
    let report = serde_json::json!({
        "models": nets.dir,
        "network_resolution": r,
        "texture_resolution": d,
        "albedo_resolution": src,
        "expressions": facs.len(),
        "upscaler": if nets.use_super_res { "super_res" } else { "lanczos3" },
    });
    Ok((set, report))
}
