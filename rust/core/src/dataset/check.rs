//! `facerig-usd dataset check`: every file present, in template topology, finite, and
//! labels that make sense. Collects every problem rather than stopping at the first.

use super::{Dataset, DatasetError};
use crate::progress::Progress;
use rayon::prelude::*;

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct CheckReport {
    pub subjects: usize,
    pub scans: usize,
    /// Texture files checked (0 when the dataset declares none).
    pub textures: usize,
    pub problems: Vec<String>,
}

/// Decodes a texture file and checks it against its declared value range: returns a
/// message when it is damaged, non-finite or out of range. Decoders live in
/// `facerig-textures`, which the CLI passes in; without one, [`check`] only checks that
/// each texture exists and is not empty.
pub type TextureValidator = dyn Fn(&std::path::Path, [f32; 2]) -> Result<(), String> + Sync;

impl CheckReport {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

pub fn check(dataset: &Dataset, progress: &dyn Progress) -> CheckReport {
    check_with(dataset, progress, None)
}

/// [`check`], decoding every texture with `validate`.
pub fn check_with(dataset: &Dataset, progress: &dyn Progress, validate: Option<&TextureValidator>) -> CheckReport {
    let meta = &dataset.meta;
    let mut problems = Vec::new();
    for set in meta.expression_sets.keys() {
        let missing = meta.uncovered(set);
        if !missing.is_empty() {
            problems.push(format!("expression set {set} never labels {}", missing.join(", ")));
        }
    }
    progress.start("checking scans", meta.subjects.len() as u64);
    let per_subject: Vec<(usize, usize, Vec<String>)> = meta
        .subjects
        .par_iter()
        .map(|s| {
            let mut files = vec![dataset.neutral_path(s)];
            files.extend(dataset.facs_expressions(s).iter().map(|e| dataset.facs_path(s, &e.name)));
            files.extend(dataset.performance_names(s).iter().map(|p| dataset.performance_path(s, p)));
            let mut found = Vec::new();
            for f in &files {
                // read_points checks existence, parse, finiteness and the vertex count.
                match dataset.read_points(f) {
                    Ok(_) => {}
                    Err(DatasetError::Mesh(crate::MeshError::Io { path, source, .. })) => {
                        found.push(format!("{}: {}", path.display(), if source.kind() == std::io::ErrorKind::NotFound { "missing".to_owned() } else { source.to_string() }))
                    }
                    Err(e) => found.push(e.to_string()),
                }
            }
            let textures = dataset.texture_files(s);
            for (path, map) in &textures {
                match std::fs::metadata(path) {
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => found.push(format!("{}: missing", path.display())),
                    Err(e) => found.push(format!("{}: {e}", path.display())),
                    Ok(m) if m.len() == 0 => found.push(format!("{}: empty file", path.display())),
                    Ok(_) => {
                        if let Some(v) = validate {
                            if let Err(message) = v(path, map.range) {
                                found.push(message);
                            }
                        }
                    }
                }
            }
            if let Some(sheet) = dataset.contact_sheet_path(s) {
                if !sheet.is_file() {
                    found.push(format!("{}: missing", sheet.display()));
                }
            }
            progress.advance(1);
            (files.len(), textures.len(), found)
        })
        .collect();
    progress.finish();
    let scans = per_subject.iter().map(|(n, _, _)| n).sum();
    let textures = per_subject.iter().map(|(_, t, _)| t).sum();
    problems.extend(per_subject.into_iter().flat_map(|(_, _, p)| p));
    CheckReport { subjects: meta.subjects.len(), scans, textures, problems }
}
