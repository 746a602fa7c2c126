//! Wavefront OBJ: polygons of any size, `v/vt/vn` corners with positive or negative
//! (relative) indices, `mtllib`/`usemtl`/`g` runs and comments. Statements the mesh
//! model has no place for (`s`, `o`, `l`, curves) are skipped.

use super::{FaceRun, Location, Mesh, MeshError};
use glam::{Vec2, Vec3};
use std::io::{self, Write};
use std::path::Path;

/// Parses OBJ text; `path` only names the file in errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let mut p = Parser { path, line: 0, mesh: Mesh::default(), corner_kind: None, colors: Vec::new() };
    // Rough pre-sizing from the byte count keeps the hot loop free of re-allocations.
    p.mesh.positions.reserve(bytes.len() / 100);
    p.mesh.faces.vertices.reserve(bytes.len() / 40);
    for (n, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        p.line = n + 1;
        if raw.contains(&0) {
            return Err(p.error("binary data (a NUL byte): not an OBJ text file"));
        }
        let line = match raw.iter().position(|&b| b == b'#') {
            Some(i) => &raw[..i],
            None => raw,
        };
        p.statement(line)?;
    }
    if p.mesh.positions.is_empty() {
        return Err(MeshError::malformed(path, Location::File, "no vertices (no 'v' line): not an OBJ mesh"));
    }
    if p.colors.len() == p.mesh.positions.len() {
        p.mesh.colors = unit_colors(std::mem::take(&mut p.colors));
    }
    Ok(p.mesh)
}

/// Reads an OBJ file.
pub fn read(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, "read", e))?;
    parse(&bytes, path)
}

/// OBJ vertex colours put in [0, 1]: writers use 0–1 floats (MeshLab) or 0–255, told
/// apart by the largest value; anything not finite or negative becomes 0.
fn unit_colors(mut colors: Vec<Vec3>) -> Vec<Vec3> {
    let max = colors.iter().map(|c| c.max_element()).fold(0.0f32, |m, v| if v.is_finite() { m.max(v) } else { m });
    let scale = if max > 1.0 { 1.0 / 255.0 } else { 1.0 };
    colors.iter_mut().for_each(|c| *c = (*c * scale).map(|v| if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 }));
    colors
}

/// Which index slots the corners of this file carry: `v`, `v/vt`, `v//vn` or `v/vt/vn`.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct CornerKind {
    uv: bool,
    normal: bool,
}

struct Parser<'a> {
    path: &'a Path,
    line: usize,
    mesh: Mesh,
    corner_kind: Option<CornerKind>,
    /// `r g b` of the `v` lines that have them (kept only if every one does).
    colors: Vec<Vec3>,
}

fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty())
}

impl Parser<'_> {
    fn error(&self, message: impl Into<String>) -> MeshError {
        MeshError::malformed(self.path, Location::Line(self.line), message)
    }

    fn statement(&mut self, line: &[u8]) -> Result<(), MeshError> {
        let mut it = tokens(line);
        let Some(keyword) = it.next() else { return Ok(()) };
        match keyword {
            b"v" => {
                let [x, y, z] = self.floats::<3>(&mut it, "vertex")?;
                self.mesh.positions.push(Vec3::new(x, y, z));
                // An optional w is ignored; `r g b` after xyz (MeshLab's and scanners'
                // vertex colours) are kept when every vertex has them.
                let rest: Vec<f32> = it.filter_map(|t| std::str::from_utf8(t).ok()?.parse().ok()).collect();
                if let [r, g, b] = rest[..] {
                    self.colors.push(Vec3::new(r, g, b));
                }
            }
            b"vt" => {
                let [u, v] = self.floats::<2>(&mut it, "texture coordinate")?;
                self.mesh.uvs.push(Vec2::new(u, v));
            }
            b"vn" => {
                let [x, y, z] = self.floats::<3>(&mut it, "normal")?;
                self.mesh.normals.push(Vec3::new(x, y, z));
            }
            b"f" => self.face(it)?,
            b"usemtl" => {
                let name = self.rest_name(line, keyword)?;
                let first_face = self.mesh.faces.len() as u32;
                self.mesh.materials.push(FaceRun { name, first_face });
            }
            b"g" => {
                let name = String::from_utf8_lossy(&line[keyword.len()..]).trim().to_owned();
                let first_face = self.mesh.faces.len() as u32;
                self.mesh.groups.push(FaceRun { name: if name.is_empty() { "default".into() } else { name }, first_face });
            }
            b"mtllib" => self.mesh.material_library = Some(self.rest_name(line, keyword)?),
            // s, o, l, p, curves, vendor extensions: nothing to keep. A keyword is a word
            // (letters, digits, '_'): anything else is not OBJ text.
            k if k.iter().all(|b| b.is_ascii_alphanumeric() || *b == b'_') => {}
            k => {
                let shown: String = String::from_utf8_lossy(&k[..k.len().min(16)]).chars().map(|c| if c.is_control() { '?' } else { c }).collect();
                return Err(self.error(format!("'{shown}' is not an OBJ statement: not an OBJ text file")));
            }
        }
        Ok(())
    }

    fn rest_name(&self, line: &[u8], keyword: &[u8]) -> Result<String, MeshError> {
        let name = std::str::from_utf8(&line[keyword.len()..])
            .map_err(|_| self.error("name is not valid UTF-8"))?
            .trim();
        if name.is_empty() {
            return Err(self.error(format!("`{}` without a name", String::from_utf8_lossy(keyword))));
        }
        Ok(name.to_owned())
    }

    fn floats<'t, const N: usize>(
        &self,
        it: &mut impl Iterator<Item = &'t [u8]>,
        what: &str,
    ) -> Result<[f32; N], MeshError> {
        let mut out = [0.0f32; N];
        for (k, slot) in out.iter_mut().enumerate() {
            let tok = it
                .next()
                .ok_or_else(|| self.error(format!("{what} has {k} coordinates, expected at least {N}")))?;
            let value: f32 = std::str::from_utf8(tok)
                .ok()
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| self.error(format!("bad number '{}' in {what}", String::from_utf8_lossy(tok))))?;
            if !value.is_finite() {
                return Err(self.error(format!("non-finite value '{}' in {what}", String::from_utf8_lossy(tok))));
            }
            if value.abs() > super::COORDINATE_LIMIT {
                return Err(self.error(format!(
                    "value '{}' in {what} outside ±{:e}: not a mesh in any unit",
                    String::from_utf8_lossy(tok),
                    super::COORDINATE_LIMIT
                )));
            }
            *slot = value;
        }
        Ok(out)
    }

    fn face<'t>(&mut self, it: impl Iterator<Item = &'t [u8]>) -> Result<(), MeshError> {
        let start = self.mesh.faces.vertices.len();
        let (nv, nt, nn) = (self.mesh.positions.len(), self.mesh.uvs.len(), self.mesh.normals.len());
        for corner in it {
            let mut slots = corner.split(|&b| b == b'/');
            let v = slots.next().unwrap_or_default();
            let t = slots.next();
            let n = slots.next();
            if slots.next().is_some() {
                return Err(self.error(format!("bad face corner '{}'", String::from_utf8_lossy(corner))));
            }
            let kind = CornerKind { uv: t.is_some_and(|t| !t.is_empty()), normal: n.is_some() };
            match self.corner_kind {
                None => self.corner_kind = Some(kind),
                Some(k) if k != kind => {
                    return Err(self.error(format!(
                        "face corner '{}' does not match the v/vt/vn layout of earlier corners",
                        String::from_utf8_lossy(corner)
                    )))
                }
                _ => {}
            }
            let vi = self.index(v, nv, "vertex")?;
            self.mesh.faces.vertices.push(vi);
            if kind.uv {
                let ti = self.index(t.unwrap_or_default(), nt, "texture coordinate")?;
                self.mesh.faces.uvs.push(ti);
            }
            if kind.normal {
                let ni = self.index(n.unwrap_or_default(), nn, "normal")?;
                self.mesh.faces.normals.push(ni);
            }
        }
        let count = self.mesh.faces.vertices.len() - start;
        if count < 3 {
            return Err(self.error(format!("face with {count} corners (a face needs at least 3)")));
        }
        self.mesh.faces.offsets.push(self.mesh.faces.vertices.len() as u32);
        Ok(())
    }

    /// Resolves a 1-based (or negative, relative) OBJ index against `count` elements
    /// defined so far.
    fn index(&self, tok: &[u8], count: usize, what: &str) -> Result<u32, MeshError> {
        let text = std::str::from_utf8(tok).unwrap_or("");
        let raw: i64 = text
            .parse()
            .map_err(|_| self.error(format!("bad {what} index '{}'", String::from_utf8_lossy(tok))))?;
        let resolved = if raw > 0 { raw - 1 } else { count as i64 + raw };
        if raw == 0 || resolved < 0 || resolved >= count as i64 {
            return Err(self.error(format!("{what} index {raw} out of range ({count} defined so far)")));
        }
        Ok(resolved as u32)
    }
}

/// Writes OBJ text. Floats are written in their shortest exact form, so reading the
/// file back gives the same bits.
pub fn write(mesh: &Mesh, w: &mut dyn Write) -> io::Result<()> {
    writeln!(w, "# written by facerig-usd {}", env!("CARGO_PKG_VERSION"))?;
    if let Some(lib) = &mesh.material_library {
        writeln!(w, "mtllib {lib}")?;
    }
    let colors = mesh.colors.len() == mesh.positions.len();
    for (i, p) in mesh.positions.iter().enumerate() {
        match colors {
            true => {
                let c = mesh.colors[i];
                writeln!(w, "v {} {} {} {} {} {}", p.x, p.y, p.z, c.x, c.y, c.z)?
            }
            false => writeln!(w, "v {} {} {}", p.x, p.y, p.z)?,
        }
    }
    for t in &mesh.uvs {
        writeln!(w, "vt {} {}", t.x, t.y)?;
    }
    for n in &mesh.normals {
        writeln!(w, "vn {} {} {}", n.x, n.y, n.z)?;
    }
    let (mut mi, mut gi) = (0, 0);
    let faces = &mesh.faces;
    for f in 0..faces.len() {
        while gi < mesh.groups.len() && mesh.groups[gi].first_face as usize == f {
            writeln!(w, "g {}", mesh.groups[gi].name)?;
            gi += 1;
        }
        while mi < mesh.materials.len() && mesh.materials[mi].first_face as usize == f {
            writeln!(w, "usemtl {}", mesh.materials[mi].name)?;
            mi += 1;
        }
        w.write_all(b"f")?;
        for c in faces.corners(f) {
            write!(w, " {}", faces.vertices[c] + 1)?;
            match (faces.uvs.get(c), faces.normals.get(c)) {
                (Some(t), Some(n)) => write!(w, "/{}/{}", t + 1, n + 1)?,
                (Some(t), None) => write!(w, "/{}", t + 1)?,
                (None, Some(n)) => write!(w, "//{}", n + 1)?,
                (None, None) => {}
            }
        }
        w.write_all(b"\n")?;
    }
    // Runs that start after the last face (e.g. a trailing `usemtl`) still round-trip.
    for g in &mesh.groups[gi..] {
        writeln!(w, "g {}", g.name)?;
    }
    for m in &mesh.materials[mi..] {
        writeln!(w, "usemtl {}", m.name)?;
    }
    Ok(())
}
