//! Cleaning of the template's expression deltas (docs/design.md#template-facts).
//!
//! The expression OBJs carry float noise: a shape "moves" thousands of vertices by
//! less than a micrometre. A delta is kept only where its length exceeds
//! [`DELTA_THRESHOLD_CM`], and the pupil dilations are restricted to their own eyeball.

use super::parts::Part;
use glam::Vec3;

/// Deltas shorter than 1e-4 cm (1 µm) are float noise, not motion.
pub const DELTA_THRESHOLD_CM: f32 = 1e-4;

/// A sparse blendshape: the vertices it moves and by how much (cm).
#[derive(Clone, Debug, PartialEq)]
pub struct Blendshape {
    pub name: String,
    pub indices: Vec<u32>,
    pub deltas: Vec<Vec3>,
}

impl Blendshape {
    /// The delta of every vertex, zeros where the shape does not move.
    pub fn dense(&self, vertex_count: usize) -> Vec<Vec3> {
        let mut out = vec![Vec3::ZERO; vertex_count];
        for (&i, &d) in self.indices.iter().zip(&self.deltas) {
            out[i as usize] = d;
        }
        out
    }

    /// `points += weight * delta`.
    pub fn add_to(&self, points: &mut [Vec3], weight: f32) {
        for (&i, &d) in self.indices.iter().zip(&self.deltas) {
            points[i as usize] += weight * d;
        }
    }

    pub fn max_delta(&self) -> f32 {
        self.deltas.iter().map(|d| d.length()).fold(0.0, f32::max)
    }
}

/// What cleaning removed from one shape.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ShapeCleaning {
    pub name: String,
    /// Vertices with any non-zero delta in the source file.
    pub nonzero: usize,
    /// Vertices kept.
    pub kept: usize,
    /// Vertices dropped as below the threshold, and the longest of those deltas (cm).
    pub below_threshold: usize,
    pub below_threshold_max_cm: f32,
    /// Vertices dropped because they lie outside the part the shape is restricted to.
    pub outside_part: usize,
    pub outside_part_max_cm: f32,
}

/// The part a shape is restricted to, if any: pupil dilations move only their eyeball.
pub fn restriction(name: &str) -> Option<&'static str> {
    match name {
        "PupilDilate_L" => Some("EyeballLeft"),
        "PupilDilate_R" => Some("EyeballRight"),
        _ => None,
    }
}

/// Turns a dense delta (shape − neutral) into a cleaned sparse blendshape.
pub fn clean(name: &str, dense: &[Vec3], parts: &[Part]) -> (Blendshape, ShapeCleaning) {
    let allowed = restriction(name).and_then(|p| parts.iter().find(|q| q.name == p)).map(|p| p.vertices.clone());
    let mut shape = Blendshape { name: name.to_owned(), indices: Vec::new(), deltas: Vec::new() };
    let mut report = ShapeCleaning { name: name.to_owned(), ..Default::default() };
    for (i, &d) in dense.iter().enumerate() {
        if d == Vec3::ZERO {
            continue;
        }
        report.nonzero += 1;
        let len = d.length();
        if allowed.as_ref().is_some_and(|r| !r.contains(&(i as u32))) {
            report.outside_part += 1;
            report.outside_part_max_cm = report.outside_part_max_cm.max(len);
        } else if len <= DELTA_THRESHOLD_CM {
            report.below_threshold += 1;
            report.below_threshold_max_cm = report.below_threshold_max_cm.max(len);
        } else {
            shape.indices.push(i as u32);
            shape.deltas.push(d);
        }
    }
    report.kept = shape.indices.len();
    (shape, report)
}
