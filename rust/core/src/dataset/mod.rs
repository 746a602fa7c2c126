//! The capture database (docs/design.md#capture-database): `dataset.json`, and per
//! subject a neutral scan, FACS scans and performance scans, all in template topology.
//!
//! This reader is what training and evaluation use. It reaches `subjects/` only: it
//! keeps the dataset root private and has no way to name a file under `truth/`, which
//! only the generator and the `truth` evaluation method read (`facerig-synth::truth`).

mod check;
mod meta;

pub use check::{check, check_with, CheckReport, TextureValidator};
pub use meta::{
    texture_relative_path, DatasetMeta, ExpressionDef, Split, SubjectMeta, TextureKey, TextureMapMeta, TextureMeta,
    DATASET_FORMAT_VERSION,
};

use crate::mesh::{read_mesh, MeshError};
use glam::Vec3;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: subject {subject} has no {what} '{name}'", path.display())]
    Unknown { path: PathBuf, subject: String, what: &'static str, name: String },
}

/// An opened database (subjects only, see the module docs).
#[derive(Clone, Debug)]
pub struct Dataset {
    root: PathBuf,
    pub meta: DatasetMeta,
}

/// A scan as read: positions in template vertex order (cm).
pub type Points = Vec<Vec3>;

impl Dataset {
    pub fn open(root: &Path) -> Result<Dataset, DatasetError> {
        let path = root.join("dataset.json");
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        let meta: DatasetMeta = serde_json::from_str(&text)
            .map_err(|e| DatasetError::Invalid { path: path.clone(), message: format!("bad JSON: {e}") })?;
        meta.validate().map_err(|message| DatasetError::Invalid { path, message })?;
        Ok(Dataset { root: root.to_owned(), meta })
    }

    /// Where the dataset was opened from, for messages only.
    pub fn display_root(&self) -> String {
        self.root.display().to_string()
    }

    pub fn subjects(&self) -> &[SubjectMeta] {
        &self.meta.subjects
    }

    pub fn subjects_in(&self, split: Split) -> impl Iterator<Item = &SubjectMeta> {
        self.meta.subjects.iter().filter(move |s| s.split == split)
    }

    pub fn subject(&self, id: &str) -> Option<&SubjectMeta> {
        self.meta.subjects.iter().find(|s| s.id == id)
    }

    /// The FACS expressions a subject was scanned in (its expression set), in order.
    pub fn facs_expressions(&self, subject: &SubjectMeta) -> Vec<&ExpressionDef> {
        self.meta.expression_set(&subject.set).iter().filter_map(|n| self.meta.expression(n)).collect()
    }

    fn subject_dir(&self, subject: &SubjectMeta) -> PathBuf {
        self.root.join("subjects").join(&subject.id)
    }

    pub fn neutral_path(&self, subject: &SubjectMeta) -> PathBuf {
        self.subject_dir(subject).join("neutral.ply")
    }

    pub fn facs_path(&self, subject: &SubjectMeta, expression: &str) -> PathBuf {
        self.subject_dir(subject).join("facs").join(format!("{expression}.ply"))
    }

    pub fn performance_path(&self, subject: &SubjectMeta, name: &str) -> PathBuf {
        self.subject_dir(subject).join("performance").join(format!("{name}.ply"))
    }

    /// Performance scan names of a subject (`P01` …).
    pub fn performance_names(&self, _subject: &SubjectMeta) -> Vec<String> {
        (1..=self.meta.performances_per_subject).map(|k| format!("P{k:02}")).collect()
    }

    /// The texture layout, if the database has textures.
    pub fn textures(&self) -> Option<&TextureMeta> {
        self.meta.textures.as_ref()
    }

    /// Path of one texture map: `key` the neutral or a FACS expression of the subject's
    /// set, `map` a declared map (`albedo`, `specular`, `displacement`), `tile` a UDIM tile
    /// the dataset declares for that key.
    pub fn texture_path(&self, subject: &SubjectMeta, key: TextureKey, map: &str, tile: u32) -> Result<PathBuf, DatasetError> {
        let unknown = |what: &'static str, name: String| DatasetError::Unknown {
            path: self.root.join("dataset.json"),
            subject: subject.id.clone(),
            what,
            name,
        };
        let t = self.textures().ok_or_else(|| unknown("texture map", format!("{map} (the dataset declares no textures)")))?;
        let m = t.map(map).ok_or_else(|| unknown("texture map", map.to_owned()))?;
        let tiles = match key {
            TextureKey::Neutral => &t.neutral_tiles,
            TextureKey::Facs(e) => {
                if !self.meta.expression_set(&subject.set).iter().any(|n| n == e) {
                    return Err(unknown("FACS expression", e.to_owned()));
                }
                &t.expression_tiles
            }
        };
        if !tiles.contains(&tile) {
            return Err(unknown("texture tile", format!("{map}.{tile}")));
        }
        Ok(self.root.join(texture_relative_path(&subject.id, key, map, tile, &m.format)))
    }

    /// Every texture file the dataset declares for a subject, with its map.
    pub fn texture_files(&self, subject: &SubjectMeta) -> Vec<(PathBuf, &TextureMapMeta)> {
        let Some(t) = self.textures() else { return Vec::new() };
        let mut out = Vec::new();
        let facs: Vec<&str> = self.meta.expression_set(&subject.set).iter().map(String::as_str).collect();
        let keys = std::iter::once((TextureKey::Neutral, &t.neutral_tiles)).chain(facs.iter().map(|e| (TextureKey::Facs(e), &t.expression_tiles)));
        for (key, tiles) in keys {
            for &tile in tiles {
                for m in &t.maps {
                    out.push((self.root.join(texture_relative_path(&subject.id, key, &m.name, tile, &m.format)), m));
                }
            }
        }
        out
    }

    /// The subject's contact sheet (for people), when the dataset has them.
    pub fn contact_sheet_path(&self, subject: &SubjectMeta) -> Option<PathBuf> {
        self.textures().filter(|t| t.contact_sheet).map(|_| self.subject_dir(subject).join("textures").join("contact_sheet.png"))
    }

    fn read_points(&self, path: &Path) -> Result<Points, DatasetError> {
        let mesh = read_mesh(path)?;
        if mesh.vertex_count() != self.meta.vertex_count {
            return Err(DatasetError::Invalid {
                path: path.to_owned(),
                message: format!("{} vertices, the dataset's template has {}", mesh.vertex_count(), self.meta.vertex_count),
            });
        }
        Ok(mesh.positions)
    }

    pub fn neutral(&self, subject: &SubjectMeta) -> Result<Points, DatasetError> {
        self.read_points(&self.neutral_path(subject))
    }

    pub fn facs_scan(&self, subject: &SubjectMeta, expression: &str) -> Result<Points, DatasetError> {
        if !self.meta.expression_set(&subject.set).iter().any(|n| n == expression) {
            return Err(DatasetError::Unknown {
                path: self.root.join("dataset.json"),
                subject: subject.id.clone(),
                what: "FACS expression",
                name: expression.to_owned(),
            });
        }
        self.read_points(&self.facs_path(subject, expression))
    }

    pub fn performance_scan(&self, subject: &SubjectMeta, name: &str) -> Result<Points, DatasetError> {
        if !self.performance_names(subject).iter().any(|n| n == name) {
            return Err(DatasetError::Unknown {
                path: self.root.join("dataset.json"),
                subject: subject.id.clone(),
                what: "performance",
                name: name.to_owned(),
            });
        }
        self.read_points(&self.performance_path(subject, name))
    }
}
