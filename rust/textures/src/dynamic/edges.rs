//! Mean one-ring edge lengths: the per-vertex scale whose change between the neutral
//! and an expression says whether the skin there is compressed or stretched.
//!
//! The rings are the mesh's polygon edges (ICT-FaceKit is mostly quads), not the
//! triangulation's diagonals: a diagonal mixes shear into the length, and the edges
//! of the scan's own quads are what the paper's definition uses.

use facerig_core::mesh::Mesh;
use glam::Vec3;

/// Each region vertex's neighbours over the polygon edges of a face range, compressed
/// row storage over template vertex ids (vertices outside the region have none).
#[derive(Clone, Debug)]
pub struct EdgeRings {
    offsets: Vec<u32>,
    neighbours: Vec<u32>,
}

impl EdgeRings {
    /// The rings of the polygons `faces` of `mesh`.
    pub fn from_faces(mesh: &Mesh, faces: std::ops::Range<u32>) -> EdgeRings {
        let v = mesh.positions.len();
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); v];
        for face in faces {
            let poly = mesh.faces.face(face as usize);
            for k in 0..poly.len() {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                for (p, q) in [(a, b), (b, a)] {
                    let list = &mut lists[p as usize];
                    if !list.contains(&q) {
                        list.push(q);
                    }
                }
            }
        }
        let mut offsets = Vec::with_capacity(v + 1);
        let mut neighbours = Vec::new();
        offsets.push(0);
        for mut list in lists {
            list.sort_unstable();
            neighbours.extend(list);
            offsets.push(neighbours.len() as u32);
        }
        EdgeRings { offsets, neighbours }
    }

    pub fn vertex_count(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn ring(&self, vertex: usize) -> &[u32] {
        &self.neighbours[self.offsets[vertex] as usize..self.offsets[vertex + 1] as usize]
    }

    /// `E(x)`: the mean length of each vertex's ring edges (cm), 0 off the region.
    pub fn mean_lengths(&self, positions: &[Vec3]) -> Vec<f32> {
        assert_eq!(positions.len(), self.vertex_count(), "positions are not in the rings' topology");
        (0..self.vertex_count())
            .map(|i| {
                let ring = self.ring(i);
                if ring.is_empty() {
                    return 0.0;
                }
                let p = positions[i];
                ring.iter().map(|&j| (positions[j as usize] - p).length()).sum::<f32>() / ring.len() as f32
            })
            .collect()
    }
}
