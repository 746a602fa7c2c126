//! Making sets: [`bake`] turns a subject's expression scans and textures into a baked
//! set (compress, stretch and reference maps); [`rig_set`] turns a baked set and a
//! subject's blendshapes into a rig's set (adds the packed blendshape influence).

use super::blend::normalized_influence;
use super::edges::EdgeRings;
use super::extract::extract;
use super::influence::{to_rgb, vertex_influence, Rasterizer, Units};
use super::pack::pack_pairs;
use super::set::{map_file, read_map, write_map, DynamicSet, ExpressionInfluence, Manifest, MapFiles, PackedInfluence, FORMAT, TILE, VERSION};
use crate::io::{write_exr, write_png, ExrOptions, PngOptions, Texture, TextureError};
use facerig_core::geometry_image::{TexelMap, UvLayout};
use facerig_core::rig::SkinMap;
use facerig_core::template::{Blendshape, Template};
use facerig_core::Progress;
use glam::Vec3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The face tile's layout, its rasterization at one resolution, and the edge rings.
pub struct FaceRegion {
    pub layout: UvLayout,
    pub map: TexelMap,
    pub rings: EdgeRings,
}

impl FaceRegion {
    pub fn new(template: &Template, resolution: usize) -> FaceRegion {
        let layout = UvLayout::face_region(template);
        let map = layout.texel_map(resolution);
        let part = template.part("Face").expect("template has a Face part");
        let rings = EdgeRings::from_faces(&template.neutral, part.faces.clone());
        FaceRegion { layout, map, rings }
    }

    pub fn resolution(&self) -> usize {
        self.map.resolution
    }

    pub fn rasterizer(&self) -> Rasterizer<'_> {
        Rasterizer { layout: &self.layout, map: &self.map }
    }

    /// Influence map of `positions` against the neutral's edge lengths.
    pub fn influence(&self, neutral_lengths: &[f32], positions: &[Vec3], units: Units) -> Texture {
        self.rasterizer().rasterize(&vertex_influence(neutral_lengths, &self.rings.mean_lengths(positions), units))
    }
}

/// How a set is baked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BakeOptions {
    pub units: Units,
    /// Softmax temperature, in `units`.
    pub temperature: f32,
    /// Smallest reference influence the run time divides by, in `units`.
    pub reference_floor: f32,
    /// Influence from which a texel counts as strained in the softmax statistics.
    pub strained_threshold: f32,
    /// Exponent of the normalized blendshape influence (see `normalized_influence`).
    pub exponent: f32,
}

impl Default for BakeOptions {
    /// Relative influence, τ = 0.02 (2 % strain), floor 0.02, exponent 1.5: the choice
    /// measured in
    /// docs/dynamic-textures.md (on population version 1 the only one there with every gain ≥ 3 dB).
    fn default() -> Self {
        BakeOptions { units: Units::Relative, temperature: 0.02, reference_floor: 0.02, strained_threshold: 0.02, exponent: 1.5 }
    }
}

/// One expression: its scan (template topology) and its maps' files.
pub struct ExpressionInput {
    pub name: String,
    pub positions: Vec<Vec3>,
    pub maps: BTreeMap<SkinMap, PathBuf>,
}

impl ExpressionInput {
    pub fn scan(&self) -> ExpressionScan<'_> {
        ExpressionScan { name: &self.name, positions: &self.positions }
    }

    /// Its maps in [`SkinMap::ALL`] order, read and checked against the set's resolution.
    pub fn read_maps(&self, resolution: usize) -> Result<Vec<Texture>, TextureError> {
        SkinMap::ALL.iter().map(|&kind| read_map(&self.maps[&kind], kind, resolution)).collect()
    }
}

/// What the extraction needs of an expression besides its maps: its name and its scan.
/// The maps come from a separate source ([`bake_maps_with`], [`bake_with`]), so that maps
/// made in memory (the texture networks') need not go through files.
#[derive(Clone, Copy)]
pub struct ExpressionScan<'a> {
    pub name: &'a str,
    pub positions: &'a [Vec3],
}

fn check_options(o: &BakeOptions) -> Result<(), String> {
    for (name, v) in [("temperature", o.temperature), ("reference floor", o.reference_floor), ("strained threshold", o.strained_threshold), ("influence exponent", o.exponent)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("the {name} must be a positive number, not {v}"));
        }
    }
    Ok(())
}

/// A bake in memory: the extraction and each expression's per-vertex influence.
pub struct Baked {
    pub extracted: super::extract::Extracted,
    pub vertex_influence: Vec<Vec<[f32; 2]>>,
}

/// The extraction over a subject's expressions (reads their maps one at a time).
pub fn bake_maps(
    region: &FaceRegion,
    neutral: &[Vec3],
    expressions: &[ExpressionInput],
    options: BakeOptions,
    progress: &dyn Progress,
) -> Result<Baked, TextureError> {
    let scans: Vec<ExpressionScan> = expressions.iter().map(ExpressionInput::scan).collect();
    let r = region.resolution();
    bake_maps_with(region, neutral, &scans, |i| expressions[i].read_maps(r), options, progress)
}

/// [`bake_maps`] with expression `i`'s maps (in [`SkinMap::ALL`] order, at the region's
/// resolution) made by `maps(i)`. The extraction asks for each expression's maps once, in
/// order, and drops them before the next, so a source that makes them on demand holds
/// one expression's maps at a time.
pub fn bake_maps_with(
    region: &FaceRegion,
    neutral: &[Vec3],
    expressions: &[ExpressionScan],
    mut maps: impl FnMut(usize) -> Result<Vec<Texture>, TextureError>,
    options: BakeOptions,
    progress: &dyn Progress,
) -> Result<Baked, TextureError> {
    let r = region.resolution();
    let neutral_lengths = region.rings.mean_lengths(neutral);
    let vertex: Vec<Vec<[f32; 2]>> =
        expressions.iter().map(|e| vertex_influence(&neutral_lengths, &region.rings.mean_lengths(e.positions), options.units)).collect();
    let raster = region.rasterizer();
    let covered = raster.covered();
    let k = expressions.len();
    progress.start("compress/stretch maps", 2 * k as u64);
    let extracted = extract(
        k,
        options.temperature,
        options.strained_threshold,
        &covered,
        |i| {
            progress.advance(1);
            Ok::<_, TextureError>(raster.rasterize(&vertex[i]))
        },
        |i| {
            let m = maps(i)?;
            if let Some(bad) = m.iter().zip(SkinMap::ALL).find(|(t, kind)| (t.width, t.height, t.channels) != (r, r, kind.channels())) {
                let (t, kind) = bad;
                return Err(TextureError::Invalid {
                    path: PathBuf::from(expressions[i].name),
                    message: format!("its {} map is {}×{} with {} channel(s), the set is {r}×{r} with {}", kind.name(), t.width, t.height, t.channels, kind.channels()),
                });
            }
            Ok(m)
        },
    );
    progress.finish();
    Ok(Baked { extracted: extracted?, vertex_influence: vertex })
}

/// Bakes a set into `out` (an existing, empty folder): copies the neutral maps, writes
/// compress, stretch, reference and per-expression influence maps and the manifest.
pub fn bake(
    region: &FaceRegion,
    neutral: &[Vec3],
    neutral_maps: &BTreeMap<SkinMap, PathBuf>,
    expressions: &[ExpressionInput],
    options: BakeOptions,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Manifest, TextureError> {
    let scans: Vec<ExpressionScan> = expressions.iter().map(ExpressionInput::scan).collect();
    let r = region.resolution();
    bake_with(region, neutral, neutral_maps, &scans, |i| expressions[i].read_maps(r), InfluenceFiles::PerExpression, options, out, progress)
}

/// Whether a bake writes each expression's influence map (`influence/<name>.1001.exr`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InfluenceFiles {
    /// A set kept on disk records them: they show what each scan strained.
    PerExpression,
    /// Only the reference: for a set made to be turned into one rig's set at once (the
    /// texture networks'), since a rig's set keeps its blendshapes' influence instead.
    ReferenceOnly,
}

/// [`bake`] with the expressions' maps made by `maps(i)` (see [`bake_maps_with`]).
#[allow(clippy::too_many_arguments)]
pub fn bake_with(
    region: &FaceRegion,
    neutral: &[Vec3],
    neutral_maps: &BTreeMap<SkinMap, PathBuf>,
    expressions: &[ExpressionScan],
    maps: impl FnMut(usize) -> Result<Vec<Texture>, TextureError>,
    influence_files: InfluenceFiles,
    options: BakeOptions,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Manifest, TextureError> {
    check_options(&options).map_err(|m| TextureError::Invalid { path: out.to_owned(), message: m })?;
    if expressions.is_empty() {
        return Err(TextureError::Invalid { path: out.to_owned(), message: "no expressions to bake".into() });
    }
    let r = region.resolution();
    for kind in SkinMap::ALL {
        read_map(&neutral_maps[&kind], kind, r)?; // a neutral of the wrong size or kind is an error before the work
    }
    let Baked { extracted, vertex_influence: vertex } = bake_maps_with(region, neutral, expressions, maps, options, progress)?;
    let raster = region.rasterizer();
    let mut maps = BTreeMap::new();
    for (kind, (tc, ts)) in SkinMap::ALL.into_iter().zip(&extracted.maps) {
        let src = &neutral_maps[&kind];
        let files = MapFiles { neutral: map_file(kind, None), compress: map_file(kind, Some("compress")), stretch: map_file(kind, Some("stretch")) };
        copy(src, &out.join(&files.neutral))?;
        write_map(&out.join(&files.compress), kind, tc)?;
        write_map(&out.join(&files.stretch), kind, ts)?;
        maps.insert(kind, files);
    }
    let reference = format!("reference.{TILE}.exr");
    write_exr(&out.join(&reference), &to_rgb(&extracted.reference), ExrOptions::HALF)?;
    let mut entries = Vec::new();
    if influence_files == InfluenceFiles::PerExpression {
        let dir = out.join("influence");
        std::fs::create_dir_all(&dir).map_err(|e| TextureError::io(&dir, e))?;
        for (e, v) in expressions.iter().zip(&vertex) {
            let file = format!("influence/{}.{TILE}.exr", e.name);
            write_exr(&out.join(&file), &to_rgb(&raster.rasterize(v)), ExrOptions::HALF)?;
            entries.push(ExpressionInfluence { name: e.name.to_owned(), influence: file });
        }
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        version: VERSION,
        tile: TILE,
        resolution: r,
        units: options.units,
        temperature: options.temperature,
        reference_floor: options.reference_floor,
        influence_exponent: options.exponent,
        maps,
        reference,
        expressions: entries,
        blendshapes: Vec::new(),
        softmax: Some(extracted.stats),
        blendshape_names: Vec::new(),
        source: BTreeMap::new(),
    };
    DynamicSet { dir: out.to_owned(), manifest: manifest.clone() }.write_manifest()?;
    Ok(manifest)
}

/// The blendshapes' normalized influence maps (full size, 2 channels), in `shapes` order.
pub fn blendshape_influence(region: &FaceRegion, units: Units, floor: f32, exponent: f32, reference: &Texture, neutral: &[Vec3], shapes: &[Blendshape]) -> Vec<Texture> {
    let neutral_lengths = region.rings.mean_lengths(neutral);
    shapes
        .iter()
        .map(|s| {
            let mut p = neutral.to_vec();
            for (&i, d) in s.indices.iter().zip(&s.deltas) {
                p[i as usize] += *d;
            }
            normalized_influence(&region.influence(&neutral_lengths, &p, units), reference, floor, exponent)
        })
        .collect()
}

/// Writes a rig's set into `out` (an existing folder, the rig's `textures/`): the baked
/// maps and reference, and the packed normalized influence of every shape that strains
/// the face (`influence_NN.1001.png`). Returns the manifest written.
pub fn rig_set(region: &FaceRegion, baked: &DynamicSet, neutral: &[Vec3], shapes: &[Blendshape], out: &Path) -> Result<Manifest, TextureError> {
    let m = &baked.manifest;
    if region.resolution() != m.resolution {
        return Err(TextureError::Invalid { path: baked.path(super::set::MANIFEST), message: format!("resolution {} ≠ the region's {}", m.resolution, region.resolution()) });
    }
    let mut manifest = m.clone();
    manifest.blendshape_names = shapes.iter().map(|s| s.name.clone()).collect();
    for files in manifest.maps.values() {
        for f in [&files.neutral, &files.compress, &files.stretch] {
            copy(&baked.path(f), &out.join(f))?;
        }
    }
    copy(&baked.path(&m.reference), &out.join(&m.reference))?;
    manifest.expressions.clear();
    let reference = baked.read_reference()?;
    let maps = blendshape_influence(region, m.units, m.reference_floor, m.influence_exponent, &reference, neutral, shapes);
    let kept: Vec<(&Blendshape, &Texture)> = shapes.iter().zip(&maps).filter(|(_, t)| t.data.iter().any(|&v| v > 0.0)).collect();
    let packed = pack_pairs(&kept.iter().map(|(_, t)| *t).collect::<Vec<_>>());
    for (n, (tex, pair)) in packed.iter().zip(kept.chunks(2)).enumerate() {
        let file = format!("influence_{n:02}.{TILE}.png");
        write_png(&out.join(&file), tex, PngOptions::LINEAR16)?;
        let name = |j: usize| pair.get(j).map(|(s, _)| s.name.clone());
        manifest.blendshapes.push(PackedInfluence { file, shapes: [name(0), name(1)] });
    }
    DynamicSet { dir: out.to_owned(), manifest: manifest.clone() }.write_manifest()?;
    Ok(manifest)
}

fn copy(from: &Path, to: &Path) -> Result<(), TextureError> {
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent).map_err(|e| TextureError::io(parent, e))?;
    }
    std::fs::copy(from, to).map(|_| ()).map_err(|e| TextureError::io(from, e))
}
