//! `dataset.json`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub const DATASET_FORMAT_VERSION: u32 = 1;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Split, String> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            _ => Err(format!("unknown split '{s}' (train or test)")),
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Split::Train => "train",
            Split::Test => "test",
        })
    }
}

/// A FACS expression: its name (`E01_AU1+AU2`), action units, and a 0/1 label per
/// blendshape (in the dataset's blendshape order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpressionDef {
    pub name: String,
    pub aus: Vec<String>,
    pub labels: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectMeta {
    pub id: String,
    pub split: Split,
    /// Name of the subject's expression set (a key of `expression_sets`).
    pub set: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub version: u32,
    pub generator: String,
    pub seed: Option<u64>,
    pub population_version: Option<u32>,
    pub template_digest: String,
    pub vertex_count: usize,
    pub blendshape_names: Vec<String>,
    pub expressions: Vec<ExpressionDef>,
    pub expression_sets: BTreeMap<String, Vec<String>>,
    pub performances_per_subject: usize,
    pub subjects: Vec<SubjectMeta>,
    /// Skin texture maps per subject, when the database has them (older databases and
    /// `synth` without textures have none: the field is then absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub textures: Option<TextureMeta>,
}

/// One kind of texture map in a database.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureMapMeta {
    /// `albedo`, `specular`, `displacement`: the file name's stem.
    pub name: String,
    /// File extension: `png` or `exr`.
    pub format: String,
    /// How values are stored: `srgb8` (8-bit sRGB PNG of linear reflectance), `half`
    /// (EXR half), `float` (EXR float).
    pub encoding: String,
    pub channels: usize,
    /// `reflectance`, `intensity`, `mm`.
    pub units: String,
    /// Values a valid map stays within.
    pub range: [f32; 2],
}

/// The texture layout of a database (docs/textures-synth.md):
/// `subjects/<id>/textures/neutral/<map>.<tile>.<ext>` for every neutral tile and
/// `subjects/<id>/textures/facs/<expression>/<map>.<tile>.<ext>` for every expression
/// tile, plus `subjects/<id>/textures/contact_sheet.png` when `contact_sheet`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureMeta {
    /// Texels per side of every map.
    pub resolution: usize,
    /// UDIM tiles of the neutral maps (1001 face, 1002 head and neck).
    pub neutral_tiles: Vec<u32>,
    /// UDIM tiles of the expression maps.
    pub expression_tiles: Vec<u32>,
    pub maps: Vec<TextureMapMeta>,
    pub contact_sheet: bool,
    /// Version of the model that generated the maps (synthetic databases).
    #[serde(default)]
    pub skin_model_version: Option<u32>,
}

impl TextureMeta {
    pub fn map(&self, name: &str) -> Option<&TextureMapMeta> {
        self.maps.iter().find(|m| m.name == name)
    }
}

/// Which state of the face a texture shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextureKey<'a> {
    Neutral,
    /// A FACS expression, by name (`E04_AU6+AU12`).
    Facs(&'a str),
}

/// Path of a texture below the dataset root:
/// `subjects/<id>/textures/{neutral | facs/<expression>}/<map>.<tile>.<ext>`.
pub fn texture_relative_path(subject: &str, key: TextureKey, map: &str, tile: u32, ext: &str) -> std::path::PathBuf {
    let mut p = std::path::PathBuf::from("subjects").join(subject).join("textures");
    match key {
        TextureKey::Neutral => p.push("neutral"),
        TextureKey::Facs(e) => {
            p.push("facs");
            p.push(e);
        }
    }
    p.push(format!("{map}.{tile}.{ext}"));
    p
}

impl DatasetMeta {
    pub fn expression(&self, name: &str) -> Option<&ExpressionDef> {
        self.expressions.iter().find(|e| e.name == name)
    }

    pub fn expression_set(&self, set: &str) -> &[String] {
        self.expression_sets.get(set).map(Vec::as_slice).unwrap_or(&[])
    }

    /// Internal consistency: labels, sets, subjects.
    pub fn validate(&self) -> Result<(), String> {
        if self.version != DATASET_FORMAT_VERSION {
            return Err(format!("dataset format version {} (this build reads {DATASET_FORMAT_VERSION})", self.version));
        }
        let n = self.blendshape_names.len();
        for e in &self.expressions {
            if e.labels.len() != n {
                return Err(format!("expression {}: {} labels for {n} blendshapes", e.name, e.labels.len()));
            }
            if let Some(bad) = e.labels.iter().find(|&&l| l > 1) {
                return Err(format!("expression {}: label {bad} is not 0 or 1", e.name));
            }
            if e.labels.iter().all(|&l| l == 0) {
                return Err(format!("expression {}: no blendshape labelled on", e.name));
            }
        }
        for (set, names) in &self.expression_sets {
            for name in names {
                if self.expression(name).is_none() {
                    return Err(format!("expression set {set} names unknown expression {name}"));
                }
            }
        }
        if let Some(t) = &self.textures {
            if t.resolution == 0 || t.maps.is_empty() || t.neutral_tiles.is_empty() {
                return Err("textures: resolution, maps and neutral tiles must not be empty".into());
            }
            for m in &t.maps {
                if m.format != "png" && m.format != "exr" {
                    return Err(format!("textures: map {} has format {} (png or exr)", m.name, m.format));
                }
                if m.name.is_empty() || m.name.contains(['/', '\\', '.']) {
                    return Err(format!("textures: map name '{}' is not a plain file stem", m.name));
                }
            }
        }
        let mut seen = std::collections::HashSet::new();
        for s in &self.subjects {
            if !self.expression_sets.contains_key(&s.set) {
                return Err(format!("subject {} uses unknown expression set {}", s.id, s.set));
            }
            if !seen.insert(&s.id) {
                return Err(format!("subject {} listed twice", s.id));
            }
            if s.id.is_empty() || s.id.contains(['/', '\\', '.']) {
                return Err(format!("subject id '{}' is not a plain folder name", s.id));
            }
        }
        Ok(())
    }

    /// Blendshapes that no expression of `set` labels on.
    pub fn uncovered(&self, set: &str) -> Vec<&str> {
        let names = self.expression_set(set);
        (0..self.blendshape_names.len())
            .filter(|&i| !names.iter().filter_map(|n| self.expression(n)).any(|e| e.labels[i] == 1))
            .map(|i| self.blendshape_names[i].as_str())
            .collect()
    }
}
