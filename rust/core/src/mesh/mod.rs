//! Polygon meshes and their file formats (OBJ, PLY, STL).
//!
//! A [`Mesh`] keeps polygons of any size in a compressed layout (one offset per face
//! into flat corner arrays), with optional per-corner texture-coordinate and normal
//! indices so UV seams survive a round trip.

mod error;
pub mod obj;
pub mod ply;
pub mod stl;

pub use error::{Location, MeshError};

use glam::{Vec2, Vec3};
use std::path::Path;

/// The largest coordinate (absolute value) a mesh file may hold: a face is ~0.25 m, so
/// even in micrometres it stays under 10^6; anything beyond is damage (or a stray point
/// no unit explains), refused at the reader before any work.
pub const COORDINATE_LIMIT: f32 = 1.0e6;

/// What makes two corners one vertex when a mesh is welded: the same position bit for
/// bit, with `-0.0` taken as `0.0` (an exporter writes either for a zero).
pub fn weld_key(p: Vec3) -> [u32; 3] {
    (p + Vec3::ZERO).to_array().map(f32::to_bits)
}

/// Faces of a mesh: face `f` has corners `offsets[f]..offsets[f + 1]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Polygons {
    /// `face_count + 1` offsets into the corner arrays; `offsets[0] == 0`.
    pub offsets: Vec<u32>,
    /// Position index of each corner.
    pub vertices: Vec<u32>,
    /// Texture-coordinate index of each corner, or empty when the faces have none.
    pub uvs: Vec<u32>,
    /// Normal index of each corner, or empty when the faces have none.
    pub normals: Vec<u32>,
}

impl Default for Polygons {
    fn default() -> Self {
        Polygons { offsets: vec![0], vertices: Vec::new(), uvs: Vec::new(), normals: Vec::new() }
    }
}

impl Polygons {
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn corners(&self, face: usize) -> std::ops::Range<usize> {
        self.offsets[face] as usize..self.offsets[face + 1] as usize
    }

    /// Position indices of one face.
    pub fn face(&self, face: usize) -> &[u32] {
        &self.vertices[self.corners(face)]
    }

    /// Texture-coordinate indices of one face (empty when the mesh has none).
    pub fn face_uvs(&self, face: usize) -> &[u32] {
        if self.uvs.is_empty() {
            &[]
        } else {
            &self.uvs[self.corners(face)]
        }
    }

    /// Fan triangulation of every face, as corner indices (into `vertices`/`uvs`).
    pub fn triangle_corners(&self) -> impl Iterator<Item = [usize; 3]> + '_ {
        (0..self.len()).flat_map(move |f| {
            let c = self.corners(f);
            (c.start + 1..c.end - 1).map(move |k| [c.start, k, k + 1])
        })
    }

    pub fn max_corners(&self) -> usize {
        self.offsets.windows(2).map(|w| (w[1] - w[0]) as usize).max().unwrap_or(0)
    }
}

/// A named run of consecutive faces (`usemtl` materials, `g` groups).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FaceRun {
    pub name: String,
    pub first_face: u32,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub normals: Vec<Vec3>,
    /// One colour per vertex (R, G, B in [0, 1], display-encoded sRGB as scanners write
    /// them: PLY `red green blue`, OBJ `v x y z r g b`), or empty when the file has none.
    /// What an untextured-but-coloured scan has instead of an albedo map.
    pub colors: Vec<Vec3>,
    pub faces: Polygons,
    /// `mtllib` of an OBJ, kept so a written OBJ still finds its materials.
    pub material_library: Option<String>,
    pub materials: Vec<FaceRun>,
    pub groups: Vec<FaceRun>,
}

/// Axis-aligned bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bounds {
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
}

impl Mesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Each vertex's one-ring: its edge neighbours, in the order the faces first meet them
    /// (the uniform Laplacian's stencil, for the population's gradients and the learned
    /// shapes' smoothing alike).
    pub fn one_rings(&self) -> Vec<Vec<u32>> {
        let mut ring: Vec<Vec<u32>> = vec![Vec::new(); self.vertex_count()];
        for f in 0..self.face_count() {
            let face = self.faces.face(f);
            for k in 0..face.len() {
                let (a, b) = (face[k], face[(k + 1) % face.len()]);
                if !ring[a as usize].contains(&b) {
                    ring[a as usize].push(b);
                }
                if !ring[b as usize].contains(&a) {
                    ring[b as usize].push(a);
                }
            }
        }
        ring
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    pub fn bounds(&self) -> Option<Bounds> {
        let first = *self.positions.first()?;
        let (min, max) = self.positions.iter().fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        Some(Bounds { min, max })
    }

    /// Exact equality, float bits included (so `-0.0 != 0.0` and NaN equals itself).
    pub fn bit_eq(&self, other: &Mesh) -> bool {
        fn bits<T: bytemuck::Pod>(a: &[T]) -> &[u8] {
            bytemuck::cast_slice(a)
        }
        bits(&self.positions) == bits(&other.positions)
            && bits(&self.uvs) == bits(&other.uvs)
            && bits(&self.normals) == bits(&other.normals)
            && self.faces == other.faces
            && self.material_library == other.material_library
            && self.materials == other.materials
            && self.groups == other.groups
    }

    /// Why `self` is not in the topology of `reference`, or `None` if it is: same vertex
    /// count and, when `self` has faces, the same faces corner for corner.
    pub fn topology_mismatch(&self, reference: &Mesh) -> Option<String> {
        if self.vertex_count() != reference.vertex_count() {
            return Some(format!(
                "{} vertices where the template has {}",
                self.vertex_count(),
                reference.vertex_count()
            ));
        }
        if self.faces.is_empty() {
            return None; // vertex-only scans (PLY) take the template's faces
        }
        if self.face_count() != reference.face_count() {
            return Some(format!("{} faces where the template has {}", self.face_count(), reference.face_count()));
        }
        if self.faces.offsets != reference.faces.offsets || self.faces.vertices != reference.faces.vertices {
            let f = (0..self.face_count())
                .find(|&f| self.faces.face(f) != reference.faces.face(f))
                .unwrap_or(0);
            return Some(format!(
                "face {} has vertices {:?} where the template has {:?}",
                f + 1,
                one_based(self.faces.face(f)),
                one_based(reference.faces.face(f))
            ));
        }
        None
    }
}

fn one_based(idx: &[u32]) -> Vec<u64> {
    idx.iter().map(|&i| i as u64 + 1).collect()
}

/// The mesh formats the project reads and writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Obj,
    Ply,
    Stl,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format, MeshError> {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("obj") => Ok(Format::Obj),
            Some("ply") => Ok(Format::Ply),
            Some("stl") => Ok(Format::Stl),
            _ => Err(MeshError::UnknownFormat { path: path.to_owned() }),
        }
    }
}

/// Reads an OBJ, PLY or STL file, chosen by extension.
pub fn read_mesh(path: &Path) -> Result<Mesh, MeshError> {
    Format::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, "read", e))?;
    parse_mesh(&bytes, path)
}

/// Parses a file's bytes already read (OBJ, PLY or STL by `path`'s extension; `path` names it
/// in errors), for callers that also hash them, so a scan is read once.
pub fn parse_mesh(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    match Format::from_path(path)? {
        Format::Obj => obj::parse(bytes, path),
        Format::Ply => ply::parse(bytes, path),
        Format::Stl => stl::parse(bytes, path),
    }
}

/// Writes an OBJ, a binary little-endian PLY with faces, or a binary STL (triangles, no
/// UVs), chosen by extension. The
/// file is written beside its destination and renamed, so a failure leaves nothing.
pub fn write_mesh(mesh: &Mesh, path: &Path) -> Result<(), MeshError> {
    let format = Format::from_path(path)?;
    crate::fsutil::write_atomically(path, |w| match format {
        Format::Obj => obj::write(mesh, w),
        Format::Ply => ply::write(mesh, w, ply::PlyOptions::default()),
        Format::Stl => stl::write(mesh, w),
    })
    .map_err(|e| MeshError::io(path, "write", e))
}
