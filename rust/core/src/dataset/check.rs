//! `facerig-usd dataset check`: every file present, in template topology, finite, and
//! labels that make sense. Collects every problem rather than stopping at the first.

use super::{Dataset, DatasetError};
use crate::progress::Progress;
use rayon::prelude::*;

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct CheckReport {
    pub subjects: usize,
    pub scans: usize,
    pub problems: Vec<String>,
}

impl CheckReport {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

pub fn check(dataset: &Dataset, progress: &dyn Progress) -> CheckReport {
    let meta = &dataset.meta;
    let mut problems = Vec::new();
    for set in meta.expression_sets.keys() {
        let missing = meta.uncovered(set);
        if !missing.is_empty() {
            problems.push(format!("expression set {set} never labels {}", missing.join(", ")));
        }
    }
    progress.start("checking scans", meta.subjects.len() as u64);
    let per_subject: Vec<(usize, Vec<String>)> = meta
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
            progress.advance(1);
            (files.len(), found)
        })
        .collect();
    progress.finish();
    let scans = per_subject.iter().map(|(n, _)| n).sum();
    problems.extend(per_subject.into_iter().flat_map(|(_, p)| p));
    CheckReport { subjects: meta.subjects.len(), scans, problems }
}
