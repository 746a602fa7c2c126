//! The capture database (DESIGN.md, "Capture database layout"): `dataset.json`, and per
//! subject a neutral scan, FACS scans and performance scans, all in template topology.
//!
//! This reader is what training and evaluation use. It reaches `subjects/` only: it
//! keeps the dataset root private and has no way to name a file under `truth/`, which
//! only the generator and the `truth` evaluation method read (`facerig-synth::truth`).

mod check;
mod meta;

pub use check::{check, CheckReport};
pub use meta::{DatasetMeta, ExpressionDef, Split, SubjectMeta, DATASET_FORMAT_VERSION};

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
