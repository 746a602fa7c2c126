//! Triangles of a polygon mesh and their local frames.

use facerig_core::mesh::Polygons;
use glam::{DMat3, DVec3, Vec3};
use std::ops::Range;

/// Fan triangulation of the faces in `faces` (quads are split along their first
/// diagonal), as vertex indices.
pub fn triangulate(polygons: &Polygons, faces: Range<usize>) -> Vec<[u32; 3]> {
    let mut out = Vec::new();
    for f in faces {
        let v = polygons.face(f);
        for k in 1..v.len().saturating_sub(1) {
            out.push([v[0], v[k], v[k + 1]]);
        }
    }
    out
}

pub(crate) fn d(v: Vec3) -> DVec3 {
    v.as_dvec3()
}

/// Sumner & Popović's frame of a triangle: its two edges and, as the fourth vertex's
/// offset, the normal scaled to `1/√|e1 × e2|` of the cross product (so it has the
/// length of an edge and scales like one).
pub(crate) fn frame(p0: DVec3, p1: DVec3, p2: DVec3) -> DMat3 {
    let e1 = p1 - p0;
    let e2 = p2 - p0;
    let n = e1.cross(e2);
    let len = n.length();
    let n = if len > 0.0 { n / len.sqrt() } else { n };
    DMat3::from_cols(e1, e2, n)
}

pub(crate) fn frame_of(positions: &[Vec3], t: [u32; 3]) -> DMat3 {
    frame(d(positions[t[0] as usize]), d(positions[t[1] as usize]), d(positions[t[2] as usize]))
}

/// Area of a triangle.
pub(crate) fn area(p0: DVec3, p1: DVec3, p2: DVec3) -> f64 {
    0.5 * (p1 - p0).cross(p2 - p0).length()
}
