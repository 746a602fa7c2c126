//! The files of a dynamic texture set, described by a `dynamic.json` manifest beside
//! them (paths relative to it):
//!
//! - a **baked set** (`facerig-usd textures bake`): for albedo, specular and
//!   displacement the neutral, compress and stretch maps, the reference influence, and
//!   each expression's influence map (RGB: R compress, G stretch, B 0);
//! - a **rig's set** (`generate --dynamic-textures`, under the rig's `textures/`): the
//!   same maps plus the blendshapes' normalized influence packed two per RGBA texture;
//!   what `textures blend` and the USD material read.
//!
//! Formats: albedo PNG (compress and stretch 16-bit sRGB; the neutral is the input file),
//! specular and displacement half EXR `Y` (linear, mm), the reference influence half EXR
//! RGB, per-expression influence half EXR RGB, packed blendshape influence 16-bit linear
//! RGBA PNG.

use super::blend::{BlendMap, Blender};
use super::extract::SoftmaxStats;
use super::influence::Units;
use super::pack::unpack_shapes;
use crate::io::{read_texture, write_exr, write_png, ExrOptions, PngCompression, PngOptions, Texture, TextureError};
use facerig_core::rig::SkinMap;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const MANIFEST: &str = "dynamic.json";
pub const FORMAT: &str = "facerig-dynamic-textures";
pub const VERSION: u32 = 1;
/// The UV tile every map covers (the `Face` part).
pub const TILE: u32 = 1001;

/// One map kind's three files.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapFiles {
    pub neutral: String,
    pub compress: String,
    pub stretch: String,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExpressionInfluence {
    pub name: String,
    pub influence: String,
}

/// One packed RGBA influence texture and the two shapes in it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PackedInfluence {
    pub file: String,
    pub shapes: [Option<String>; 2],
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub tile: u32,
    pub resolution: usize,
    /// Units of every influence value (and of `temperature` and `reference_floor`).
    pub units: Units,
    pub temperature: f32,
    pub reference_floor: f32,
    /// Exponent of the normalized blendshape influence.
    #[serde(default = "one")]
    pub influence_exponent: f32,
    pub maps: BTreeMap<SkinMap, MapFiles>,
    /// Reference influence (RG) of the extraction.
    pub reference: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub expressions: Vec<ExpressionInfluence>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub blendshapes: Vec<PackedInfluence>,
    /// Every blendshape of the rig, in its order (a rig's set; shapes that strain no
    /// texel have no influence map).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub blendshape_names: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub softmax: Option<SoftmaxStats>,
    /// Where the set came from (subject, dataset, digests), free-form strings.
    #[serde(default)]
    pub source: BTreeMap<String, String>,
}

/// A manifest and the folder it lives in.
#[derive(Clone, Debug)]
pub struct DynamicSet {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

fn one() -> f32 {
    1.0
}

fn invalid(path: &Path, message: impl Into<String>) -> TextureError {
    TextureError::Invalid { path: path.to_owned(), message: message.into() }
}

/// File name of a map kind's neutral / compress / stretch file.
pub fn map_file(kind: SkinMap, variant: Option<&str>) -> String {
    let ext = if kind == SkinMap::Albedo { "png" } else { "exr" };
    match variant {
        None => format!("{}.{TILE}.{ext}", kind.name()),
        Some(v) => format!("{}_{v}.{TILE}.{ext}", kind.name()),
    }
}

/// Writes one map in its kind's format (see the module docs).
pub fn write_map(path: &Path, kind: SkinMap, texture: &Texture) -> Result<(), TextureError> {
    write_map_with(path, kind, texture, PngCompression::Default)
}

/// [`write_map`] with the albedo's deflate effort given: `Fast` for maps written only to be
/// read back once (the texture networks' maps on their way to the bake, where the default
/// deflate of the 16-bit PNGs was ~20 % of `generate --texture-networks` at 1K; deflate is
/// lossless, so the values read back are the same).
pub fn write_map_with(path: &Path, kind: SkinMap, texture: &Texture, compression: PngCompression) -> Result<(), TextureError> {
    match kind {
        SkinMap::Albedo => write_png(path, texture, PngOptions { depth: crate::io::BitDepth::Sixteen, ..PngOptions::SRGB8 }.with_compression(compression)),
        _ => write_exr(path, texture, ExrOptions::HALF),
    }
}

/// Reads a map and checks its size and channel count.
pub fn read_map(path: &Path, kind: SkinMap, resolution: usize) -> Result<Texture, TextureError> {
    let t = read_texture(path)?;
    let t = if kind == SkinMap::Albedo && t.channels == 4 { drop_alpha(&t) } else { t };
    if t.channels != kind.channels() {
        return Err(invalid(path, format!("a {} map has {} channel(s), this file has {}", kind.name(), kind.channels(), t.channels)));
    }
    if (t.width, t.height) != (resolution, resolution) {
        return Err(invalid(path, format!("{}×{} texels, the set is {resolution}×{resolution}", t.width, t.height)));
    }
    Ok(t)
}

fn drop_alpha(t: &Texture) -> Texture {
    Texture::from_data(t.width, t.height, 3, t.data.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect())
}

/// Reads a 2-channel influence texture (stored RGB or RG…): R, G.
pub fn read_influence(path: &Path, resolution: usize) -> Result<Texture, TextureError> {
    let t = read_texture(path)?;
    if t.channels < 2 {
        return Err(invalid(path, "an influence map needs R (compress) and G (stretch)"));
    }
    if (t.width, t.height) != (resolution, resolution) {
        return Err(invalid(path, format!("{}×{} texels, the set is {resolution}×{resolution}", t.width, t.height)));
    }
    let c = t.channels;
    Ok(Texture::from_data(t.width, t.height, 2, t.data.chunks_exact(c).flat_map(|p| [p[0], p[1]]).collect()))
}

impl DynamicSet {
    /// Opens `dir/dynamic.json` and checks it names every map kind.
    pub fn open(dir: &Path) -> Result<DynamicSet, TextureError> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(|e| TextureError::io(&path, e))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| invalid(&path, format!("not a dynamic texture manifest: {e}")))?;
        if manifest.format != FORMAT {
            return Err(invalid(&path, format!("format is {:?}, expected {FORMAT:?}", manifest.format)));
        }
        if manifest.version != VERSION {
            return Err(invalid(&path, format!("version {} is not supported (this build reads {VERSION})", manifest.version)));
        }
        for kind in SkinMap::ALL {
            if !manifest.maps.contains_key(&kind) {
                return Err(invalid(&path, format!("no {} maps", kind.name())));
            }
        }
        if !(manifest.reference_floor > 0.0 && manifest.temperature > 0.0) {
            return Err(invalid(&path, "temperature and reference_floor must be > 0"));
        }
        Ok(DynamicSet { dir: dir.to_owned(), manifest })
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.dir.join(file)
    }

    /// `(neutral, compress, stretch)` of one map kind.
    pub fn read_maps(&self, kind: SkinMap) -> Result<[Texture; 3], TextureError> {
        let f = &self.manifest.maps[&kind];
        let r = self.manifest.resolution;
        Ok([read_map(&self.path(&f.neutral), kind, r)?, read_map(&self.path(&f.compress), kind, r)?, read_map(&self.path(&f.stretch), kind, r)?])
    }

    pub fn read_reference(&self) -> Result<Texture, TextureError> {
        read_influence(&self.path(&self.manifest.reference), self.manifest.resolution)
    }

    /// The run-time blender of a rig's set (maps in [`SkinMap::ALL`] order, shapes in
    /// the packed order).
    pub fn blender(&self) -> Result<Blender, TextureError> {
        if self.manifest.blendshapes.is_empty() {
            return Err(invalid(&self.path(MANIFEST), "no blendshape influence maps (a baked set, not a rig's: run generate --dynamic-textures)"));
        }
        let mut maps = Vec::new();
        for kind in SkinMap::ALL {
            let [n, c, s] = self.read_maps(kind)?;
            maps.push(BlendMap::new(n, &c, &s));
        }
        let mut shapes = Vec::new();
        for p in &self.manifest.blendshapes {
            let path = self.path(&p.file);
            let t = read_texture(&path)?;
            if t.channels != 4 || (t.width, t.height) != (self.manifest.resolution, self.manifest.resolution) {
                return Err(invalid(&path, format!("a packed influence map is RGBA {r}×{r}", r = self.manifest.resolution)));
            }
            shapes.extend(unpack_shapes(&t, &p.shapes));
        }
        Ok(Blender::new(maps, shapes))
    }

    pub fn write_manifest(&self) -> Result<(), TextureError> {
        let path = self.path(MANIFEST);
        let text = serde_json::to_string_pretty(&self.manifest).expect("serializable") + "\n";
        std::fs::write(&path, text).map_err(|e| TextureError::io(&path, e))
    }
}
