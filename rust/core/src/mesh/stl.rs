//! STL, binary and ASCII: what structured-light and laser scanners commonly export.
//! STL stores each triangle with its own three corners, so corners at the same position
//! are welded into one vertex on reading (bit-equal positions, `-0.0` as `0.0`): the
//! registration needs the surface's connectivity, not a triangle soup. Triangles that
//! welding leaves with a repeated corner hold no surface and are dropped. The facet
//! normals are not kept (they are recomputed from the surface; scanners often write
//! zeros). Written as binary little-endian, polygons fanned into triangles.

use super::{Location, Mesh, MeshError};
use glam::Vec3;
use std::collections::HashMap;
use std::io::{self, Write};
use std::path::Path;

const HEADER: usize = 80;
const TRIANGLE: usize = 50;

/// Parses STL bytes; `path` only names the file in errors. Binary when the triangle count
/// in its header accounts for the file's size exactly, ASCII when it starts with `solid`.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let claimed = bytes.get(HEADER..HEADER + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64);
    let binary_size = claimed.map(|n| (HEADER + 4) as u64 + n * TRIANGLE as u64);
    let starts_solid = bytes.iter().skip_while(|b| b.is_ascii_whitespace()).take(5).eq(b"solid".iter());
    let ascii = starts_solid && !bytes[..bytes.len().min(HEADER)].contains(&0);
    if binary_size == Some(bytes.len() as u64) {
        // An ASCII file whose length happens to fit a binary count is read as ASCII if
        // it does not read as binary.
        return parse_binary(bytes, claimed.unwrap_or(0) as usize, path).or_else(|e| if ascii { parse_ascii(bytes, path) } else { Err(e) });
    }
    if ascii {
        return parse_ascii(bytes, path);
    }
    Err(match (claimed, binary_size) {
        (Some(n), Some(size)) => MeshError::malformed(
            path,
            Location::Byte(HEADER as u64),
            format!("not ASCII STL (no 'solid'), and as binary STL its header claims {n} triangles ({size} bytes) where the file has {} bytes", bytes.len()),
        ),
        _ => MeshError::malformed(path, Location::File, format!("{} bytes: shorter than a binary STL header (84 bytes) and not ASCII STL", bytes.len())),
    })
}

/// Reads an STL file.
pub fn read(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, "read", e))?;
    parse(&bytes, path)
}

/// Welds corners into vertices and collects the triangles that keep three distinct ones.
struct Welder {
    mesh: Mesh,
    index: HashMap<[u32; 3], u32>,
}

impl Welder {
    fn new(triangles: usize) -> Welder {
        let mut mesh = Mesh::default();
        // A closed triangle mesh has about half as many vertices as triangles.
        mesh.positions.reserve(triangles / 2 + 3);
        mesh.faces.vertices.reserve(3 * triangles);
        mesh.faces.offsets.reserve(triangles + 1);
        Welder { mesh, index: HashMap::with_capacity(triangles / 2 + 3) }
    }

    fn vertex(&mut self, p: Vec3) -> u32 {
        let next = self.mesh.positions.len() as u32;
        *self.index.entry(super::weld_key(p)).or_insert_with(|| {
            self.mesh.positions.push(p + Vec3::ZERO); // the one zero the key stands for
            next
        })
    }

    fn triangle(&mut self, corners: [Vec3; 3]) {
        let [a, b, c] = corners.map(|p| self.vertex(p));
        if a != b && b != c && a != c {
            self.mesh.faces.vertices.extend([a, b, c]);
            self.mesh.faces.offsets.push(self.mesh.faces.vertices.len() as u32);
        }
    }

    fn finish(self, path: &Path) -> Result<Mesh, MeshError> {
        if self.mesh.faces.is_empty() {
            return Err(MeshError::malformed(path, Location::File, "no triangle with three distinct corners: not a surface"));
        }
        Ok(self.mesh)
    }
}

/// A coordinate as the mesh model accepts it (finite, within [`super::COORDINATE_LIMIT`]).
fn checked(v: f32, what: &str) -> Result<f32, String> {
    if !v.is_finite() {
        Err(format!("non-finite {what} coordinate"))
    } else if v.abs() > super::COORDINATE_LIMIT {
        Err(format!("{what} coordinate {v:e} outside ±{:e}: not a mesh in any unit", super::COORDINATE_LIMIT))
    } else {
        Ok(v)
    }
}

fn parse_binary(bytes: &[u8], count: usize, path: &Path) -> Result<Mesh, MeshError> {
    let mut welder = Welder::new(count);
    for (t, record) in bytes[HEADER + 4..].chunks_exact(TRIANGLE).enumerate() {
        let mut corners = [Vec3::ZERO; 3];
        for (k, corner) in corners.iter_mut().enumerate() {
            // Each record: the facet normal (3 f32), three corners (3 × 3 f32), 2 attribute bytes.
            let at = 12 + 12 * k;
            let mut xyz = [0.0f32; 3];
            for (c, v) in xyz.iter_mut().enumerate() {
                let b = &record[at + 4 * c..at + 4 * c + 4];
                *v = checked(f32::from_le_bytes([b[0], b[1], b[2], b[3]]), "vertex").map_err(|m| {
                    MeshError::malformed(path, Location::Byte((HEADER + 4 + t * TRIANGLE + at + 4 * c) as u64), format!("triangle {t}: {m}"))
                })?;
            }
            *corner = Vec3::from(xyz);
        }
        welder.triangle(corners);
    }
    welder.finish(path)
}

fn parse_ascii(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|e| MeshError::malformed(path, Location::Byte(e.valid_up_to() as u64), "ASCII STL that is not text"))?;
    let mut welder = Welder::new(bytes.len() / 250);
    let mut corners: Vec<Vec3> = Vec::with_capacity(3);
    let mut in_loop = false;
    for (n, line) in text.lines().enumerate() {
        let error = |m: String| MeshError::malformed(path, Location::Line(n + 1), m);
        let mut tokens = line.split_ascii_whitespace();
        match tokens.next() {
            None | Some("solid" | "endsolid" | "facet" | "endfacet") => {}
            Some("outer") => {
                in_loop = true;
                corners.clear();
            }
            Some("vertex") => {
                if !in_loop {
                    return Err(error("'vertex' outside an 'outer loop'".into()));
                }
                let mut xyz = [0.0f32; 3];
                for (c, v) in xyz.iter_mut().enumerate() {
                    let tok = tokens.next().ok_or_else(|| error(format!("vertex has {c} coordinates, expected 3")))?;
                    let value: f32 = tok.parse().map_err(|_| error(format!("bad number '{tok}' in vertex")))?;
                    *v = checked(value, "vertex").map_err(error)?;
                }
                corners.push(Vec3::from(xyz));
            }
            Some("endloop") => {
                if corners.len() < 3 {
                    return Err(error(format!("facet with {} corners (a facet needs 3)", corners.len())));
                }
                // A loop of more than three corners (some writers): a fan.
                for k in 1..corners.len() - 1 {
                    welder.triangle([corners[0], corners[k], corners[k + 1]]);
                }
                in_loop = false;
            }
            Some(k) => {
                let shown: String = k.chars().take(16).map(|c| if c.is_control() { '?' } else { c }).collect();
                return Err(error(format!("'{shown}' is not an STL statement")));
            }
        }
    }
    if in_loop {
        return Err(MeshError::malformed(path, Location::File, "the last facet has no 'endloop' (cut off?)"));
    }
    welder.finish(path)
}

/// Writes binary little-endian STL: each polygon fanned into triangles, facet normals
/// from the corners (unit length, zero for a degenerate triangle).
pub fn write(mesh: &Mesh, w: &mut dyn Write) -> io::Result<()> {
    let mut header = [b' '; HEADER];
    let name = format!("facerig-usd {}", env!("CARGO_PKG_VERSION"));
    header[..name.len()].copy_from_slice(name.as_bytes());
    w.write_all(&header)?;
    let fans: usize = (0..mesh.faces.len()).map(|f| mesh.faces.face(f).len().saturating_sub(2)).sum();
    let count = u32::try_from(fans).map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "more triangles than binary STL can count"))?;
    w.write_all(&count.to_le_bytes())?;
    for f in 0..mesh.faces.len() {
        let face = mesh.faces.face(f);
        for k in 1..face.len().saturating_sub(1) {
            let p = [face[0], face[k], face[k + 1]].map(|i| mesh.positions[i as usize]);
            let normal = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
            for v in std::iter::once(normal).chain(p) {
                for c in v.to_array() {
                    w.write_all(&c.to_le_bytes())?;
                }
            }
            w.write_all(&[0, 0])?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two triangles of a unit square sharing an edge, as STL's soup stores them.
    const SQUARE: [[Vec3; 3]; 2] = [[Vec3::ZERO, Vec3::X, Vec3::Y], [Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y]];

    fn binary(triangles: &[[Vec3; 3]]) -> Vec<u8> {
        let mut out = vec![0u8; HEADER];
        out.extend((triangles.len() as u32).to_le_bytes());
        for t in triangles {
            out.extend([0.0f32; 3].iter().flat_map(|v| v.to_le_bytes()));
            out.extend(t.iter().flat_map(|p| p.to_array()).flat_map(f32::to_le_bytes));
            out.extend([0, 0]);
        }
        out
    }

    #[test]
    fn binary_and_ascii_weld_to_the_same_mesh() {
        let ascii = "solid square\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n   vertex 0 1 0\n  endloop\n endfacet\n \
                     facet normal 0 0 1\n  outer loop\n   vertex 1 0 0\n   vertex 1 1 -0\n   vertex 0 1 0\n  endloop\n endfacet\nendsolid square\n";
        let a = parse(ascii.as_bytes(), Path::new("a.stl")).unwrap();
        let b = parse(&binary(&SQUARE), Path::new("b.stl")).unwrap();
        assert_eq!(a.positions.len(), 4, "shared corners are welded");
        assert_eq!((a.positions.clone(), a.faces.clone()), (b.positions.clone(), b.faces.clone()));
        assert_eq!(a.faces.face(1), &[1, 3, 2]);
    }

    #[test]
    fn a_binary_header_that_begins_with_solid_is_still_binary() {
        let mut bytes = binary(&SQUARE);
        bytes[..12].copy_from_slice(b"solid scan  ");
        assert_eq!(parse(&bytes, Path::new("s.stl")).unwrap().faces.len(), 2);
    }

    #[test]
    fn writing_and_reading_back_keeps_the_surface() {
        let mesh = parse(&binary(&SQUARE), Path::new("s.stl")).unwrap();
        let mut out = Vec::new();
        write(&mesh, &mut out).unwrap();
        let back = parse(&out, Path::new("back.stl")).unwrap();
        assert_eq!((back.positions, back.faces), (mesh.positions, mesh.faces));
    }

    #[test]
    fn damage_is_named() {
        let err = |b: &[u8]| parse(b, Path::new("d.stl")).unwrap_err().to_string();
        let mut claim = binary(&SQUARE);
        claim[HEADER..HEADER + 4].copy_from_slice(&4_000_000_000u32.to_le_bytes());
        assert!(err(&claim).contains("d.stl: byte 80: not ASCII STL (no 'solid'), and as binary STL its header claims 4000000000 triangles"), "{}", err(&claim));
        let mut nan = binary(&SQUARE);
        nan[HEADER + 4 + 50 + 16..HEADER + 4 + 50 + 20].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(err(&nan).contains("byte 150: triangle 1: non-finite vertex coordinate"), "{}", err(&nan));
        assert!(err(b"tiny").contains("4 bytes: shorter than a binary STL header"));
        assert!(err(b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n").contains("the last facet has no 'endloop'"));
        assert!(err(b"solid x\nouter loop\nvertex 0 0 zz\n").contains("line 3: bad number 'zz' in vertex"));
        assert!(err(b"solid x\nouter loop\nvertex 0 0 0\nvertex 0 0 0\nvertex 0 0 0\nendloop\nendsolid\n").contains("no triangle with three distinct corners"));
        assert!(err(b"solid x\nhello 1 2 3\n").contains("line 2: 'hello' is not an STL statement"));
    }
}
