//! The 17 parts of ICT-FaceKit (docs/design.md#template-parts): contiguous vertex ranges, and faces
//! given to the part of their highest vertex index, which reproduces the upstream face
//! ranges exactly; the loader checks that it does.

use crate::mesh::Mesh;
use std::ops::Range;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Part {
    /// A USD-safe identifier, e.g. `EyeballLeft`.
    pub name: &'static str,
    pub vertices: Range<u32>,
    pub faces: Range<u32>,
}

/// (name, first vertex, last vertex, first face, last face), inclusive, from upstream.
const PARTS: [(&str, u32, u32, u32, u32); 17] = [
    ("Face", 0, 9408, 0, 9229),
    ("HeadNeck", 9409, 11247, 9230, 11143),
    ("MouthSocket", 11248, 13293, 11144, 13225),
    ("EyeSocketLeft", 13294, 13677, 13226, 13629),
    ("EyeSocketRight", 13678, 14061, 13630, 14033),
    ("GumsTongue", 14062, 17038, 14034, 17005),
    ("Teeth", 17039, 21450, 17006, 21495),
    ("EyeballLeft", 21451, 23020, 21496, 23093),
    ("EyeballRight", 23021, 24590, 23094, 24691),
    ("LacrimalFluidLeft", 24591, 24794, 24692, 24854),
    ("LacrimalFluidRight", 24795, 24998, 24855, 25017),
    ("EyeBlendLeft", 24999, 25022, 25018, 25032),
    ("EyeBlendRight", 25023, 25046, 25033, 25047),
    ("EyeOcclusionLeft", 25047, 25198, 25048, 25175),
    ("EyeOcclusionRight", 25199, 25350, 25176, 25303),
    ("EyelashesLeft", 25351, 26034, 25304, 25843),
    ("EyelashesRight", 26035, 26718, 25844, 26383),
];

pub fn template_parts() -> Vec<Part> {
    PARTS
        .iter()
        .map(|&(name, v0, v1, f0, f1)| Part { name, vertices: v0..v1 + 1, faces: f0..f1 + 1 })
        .collect()
}

/// The part each vertex belongs to.
pub fn part_of_vertex(parts: &[Part], vertex: u32) -> usize {
    parts.partition_point(|p| p.vertices.end <= vertex)
}

/// Checks that the parts tile the neutral's vertices and that "highest vertex index"
/// assignment reproduces every part's face range.
pub fn check_parts(parts: &[Part], neutral: &Mesh) -> Result<(), String> {
    let mut next = 0;
    for p in parts {
        if p.vertices.start != next {
            return Err(format!("part {} starts at vertex {} instead of {next}", p.name, p.vertices.start));
        }
        next = p.vertices.end;
    }
    if next as usize != neutral.vertex_count() {
        return Err(format!("parts cover {next} vertices, the neutral has {}", neutral.vertex_count()));
    }
    let mut next_face = 0;
    for (k, p) in parts.iter().enumerate() {
        if p.faces.start != next_face {
            return Err(format!("part {} starts at face {} instead of {next_face}", p.name, p.faces.start));
        }
        for f in p.faces.clone() {
            let top = *neutral.faces.face(f as usize).iter().max().unwrap();
            if part_of_vertex(parts, top) != k {
                return Err(format!("face {f} (highest vertex {top}) does not belong to part {}", p.name));
            }
        }
        next_face = p.faces.end;
    }
    if next_face as usize != neutral.face_count() {
        return Err(format!("parts cover {next_face} faces, the neutral has {}", neutral.face_count()));
    }
    Ok(())
}
