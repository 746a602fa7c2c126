//! `generate --dynamic-textures DIR`: a baked set into the rig — its maps, the influence
//! maps of the rig's own blendshapes, and the dynamic skin material (docs/dynamic-textures.md).

use super::generate::{Albedo, Subject};
use anyhow::{bail, Context, Result};
use facerig_core::rig::{DynamicMap, DynamicSkin, InfluenceTexture, Rig, SkinMap};
use facerig_core::template::{Blendshape, Template};
use facerig_textures::dynamic::set::DynamicSet;
use facerig_textures::dynamic::{rig_set, FaceRegion};
use facerig_usd_writer::textures::summarize_png;
use glam::Vec3;
use std::path::Path;

/// Where a rig keeps its textures, relative to the rig file.
const TEXTURES: &str = "textures";

/// Opens the set (cheap checks before any work) and makes its neutral albedo the face
/// tile's albedo; a different --albedo face tile is an error, since the set's compress
/// and stretch maps are differences from its own neutral.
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

/// The rig's neutral (template vertex order) and blendshapes (sparse over template ids),
/// from each mesh's own points: what the rig evaluates, assembly included.
pub fn rig_geometry(rig: &Rig, vertex_count: usize) -> (Vec<Vec3>, Vec<Blendshape>) {
    let mut neutral = vec![Vec3::ZERO; vertex_count];
    let mut shapes: Vec<Blendshape> =
        rig.blendshape_names.iter().map(|n| Blendshape { name: n.clone(), indices: Vec::new(), deltas: Vec::new() }).collect();
    for m in &rig.meshes {
        for k in 0..m.own_points {
            neutral[m.template_vertices[k] as usize] = m.points[k];
        }
        for s in &m.shapes {
            let b = &mut shapes[s.blendshape];
            for (&p, &d) in s.point_indices.iter().zip(&s.offsets) {
                if (p as usize) < m.own_points {
                    b.indices.push(m.template_vertices[p as usize]);
                    b.deltas.push(d);
                }
            }
        }
    }
    (neutral, shapes)
}

/// Writes the rig's set into `out/textures/` and gives the skin material its dynamic maps.
pub fn add_to_rig(template: &Template, set: &DynamicSet, subject: &mut Subject, out: &Path) -> Result<()> {
    let region = FaceRegion::new(template, set.manifest.resolution);
    let (neutral, shapes) = rig_geometry(&subject.rig, template.neutral.positions.len());
    let dir = out.join(TEXTURES);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let manifest = rig_set(&region, set, &neutral, &shapes, &dir)?;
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
    let digest = super::generate::hex(&<sha2::Sha256 as sha2::Digest>::digest(
        std::fs::read(set.path(facerig_textures::dynamic::set::MANIFEST)).unwrap_or_default(),
    ));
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
