//! Stanford PLY: ASCII, binary little- and big-endian; vertex-only files (the
//! capture database's scans) and files with faces. Vertex `x y z` (any numeric type),
//! optional `nx ny nz`, optional colours `red green blue` (or `diffuse_*`), and a face
//! list named `vertex_indices` or `vertex_index` are read; other properties and elements
//! are skipped.

use super::{Location, Mesh, MeshError};
use glam::Vec3;
use std::io::{self, Write};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// What [`write`] puts in the file.
#[derive(Clone, Copy, Debug)]
pub struct PlyOptions {
    pub encoding: Encoding,
    /// Write the face element (vertex-only files are a third of the size).
    pub faces: bool,
}

impl Default for PlyOptions {
    fn default() -> Self {
        PlyOptions { encoding: Encoding::BinaryLittleEndian, faces: true }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { name: String, count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first data byte.
    body: usize,
    /// Number of header lines, for ASCII line numbers.
    lines: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, MeshError> {
    let err = |line: usize, msg: String| MeshError::malformed(path, Location::Line(line), msg);
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(end) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(MeshError::malformed(path, Location::Byte(bytes.len() as u64), "header has no end_header line"));
        };
        line_no += 1;
        let raw = &bytes[pos..pos + end];
        pos += end + 1;
        let line = std::str::from_utf8(raw).map_err(|_| err(line_no, "header line is not text".into()))?.trim();
        let words: Vec<&str> = line.split_whitespace().collect();
        if line_no == 1 {
            if line != "ply" {
                return Err(err(1, "not a PLY file (first line is not 'ply')".into()));
            }
            continue;
        }
        match words.first().copied() {
            Some("format") => {
                encoding = Some(match words.get(1).copied() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLittleEndian,
                    Some("binary_big_endian") => Encoding::BinaryBigEndian,
                    other => return Err(err(line_no, format!("unknown format {:?}", other.unwrap_or("")))),
                })
            }
            Some("comment") | Some("obj_info") | None => {}
            Some("element") => {
                let (Some(name), Some(count)) = (words.get(1), words.get(2)) else {
                    return Err(err(line_no, "element needs a name and a count".into()));
                };
                let count = count.parse().map_err(|_| err(line_no, format!("bad element count '{count}'")))?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or_else(|| err(line_no, "property before any element".into()))?;
                let ty = |s: &str| Scalar::parse(s).ok_or_else(|| err(line_no, format!("unknown property type '{s}'")));
                let prop = match words.as_slice() {
                    ["property", "list", count, item, name] => {
                        Property::List { name: name.to_string(), count: ty(count)?, item: ty(item)? }
                    }
                    ["property", t, name] => Property::Scalar { name: name.to_string(), ty: ty(t)? },
                    _ => return Err(err(line_no, format!("bad property line '{line}'"))),
                };
                el.properties.push(prop);
            }
            Some("end_header") => break,
            Some(other) => return Err(err(line_no, format!("unknown header keyword '{other}'"))),
        }
    }
    let encoding = encoding.ok_or_else(|| err(line_no, "header has no format line".into()))?;
    Ok(Header { encoding, elements, body: pos, lines: line_no })
}

/// A source of scalar values: ASCII tokens or binary words.
trait Values {
    fn next(&mut self, ty: Scalar) -> Result<f64, MeshError>;
    /// Where the reader is, for errors.
    fn location(&self) -> Location;
}

struct BinaryValues<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
    path: &'a Path,
}

impl Values for BinaryValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, MeshError> {
        let n = ty.size();
        let Some(b) = self.bytes.get(self.pos..self.pos + n) else {
            return Err(MeshError::malformed(
                self.path,
                Location::Byte(self.pos as u64),
                format!("truncated binary data: file ends at byte {}", self.bytes.len()),
            ));
        };
        self.pos += n;
        macro_rules! num {
            ($t:ty) => {{
                let a = b.try_into().unwrap();
                (if self.big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
            }};
        }
        Ok(match ty {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16),
            Scalar::U16 => num!(u16),
            Scalar::I32 => num!(i32),
            Scalar::U32 => num!(u32),
            Scalar::F32 => num!(f32),
            Scalar::F64 => num!(f64),
        })
    }

    fn location(&self) -> Location {
        Location::Byte(self.pos as u64)
    }
}

struct AsciiValues<'a> {
    text: &'a [u8],
    pos: usize,
    line: usize,
    path: &'a Path,
}

impl Values for AsciiValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, MeshError> {
        while self.pos < self.text.len() && self.text[self.pos].is_ascii_whitespace() {
            if self.text[self.pos] == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < self.text.len() && !self.text[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let tok = &self.text[start..self.pos];
        if tok.is_empty() {
            return Err(MeshError::malformed(self.path, Location::Line(self.line), "unexpected end of file"));
        }
        let s = std::str::from_utf8(tok).unwrap_or("");
        let v: f64 = match ty {
            Scalar::F32 => s.parse::<f32>().map(f64::from).map_err(|_| ()),
            Scalar::F64 => s.parse::<f64>().map_err(|_| ()),
            _ => s.parse::<i64>().map(|i| i as f64).map_err(|_| ()),
        }
        .map_err(|_| MeshError::malformed(self.path, Location::Line(self.line), format!("bad number '{s}'")))?;
        Ok(v)
    }

    fn location(&self) -> Location {
        Location::Line(self.line)
    }
}

/// Parses a PLY file; `path` only names the file in errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let header = parse_header(bytes, path)?;
    let body = &bytes[header.body..];
    check_counts(&header, bytes.len(), body.len(), path)?;
    match header.encoding {
        Encoding::Ascii => {
            let mut v = AsciiValues { text: body, pos: 0, line: header.lines + 1, path };
            read_elements(&header, &mut v, path)
        }
        enc => {
            let mut v = BinaryValues { bytes, pos: header.body, big_endian: enc == Encoding::BinaryBigEndian, path };
            read_elements(&header, &mut v, path)
        }
    }
}

/// The header's element counts against what the body can hold: every record takes at
/// least its scalars' bytes (binary) or two characters a value (ASCII), so a header that
/// claims more records than that is refused before anything is allocated for them.
fn check_counts(header: &Header, file_bytes: usize, body_bytes: usize, path: &Path) -> Result<(), MeshError> {
    let mut needed: u128 = 0;
    for el in &header.elements {
        let record: u128 = el
            .properties
            .iter()
            .map(|p| match (p, header.encoding) {
                (_, Encoding::Ascii) => 2,
                (Property::Scalar { ty, .. }, _) => ty.size() as u128,
                (Property::List { count, .. }, _) => count.size() as u128,
            })
            .sum();
        needed += record * el.count as u128;
        // ASCII: the last value needs no separator after it.
        let slack = u128::from(header.encoding == Encoding::Ascii);
        if needed > body_bytes as u128 + slack {
            let what = if header.encoding == Encoding::Ascii { "truncated data" } else { "truncated binary data" };
            return Err(MeshError::malformed(
                path,
                Location::Byte(file_bytes as u64),
                format!(
                    "{what}: the header claims {} {} records, but the {body_bytes}-byte body can hold at most {} (a truncated or corrupt file)",
                    el.count,
                    el.name,
                    body_bytes as u128 / record.max(1)
                ),
            ));
        }
    }
    Ok(())
}

fn read_elements(header: &Header, values: &mut dyn Values, path: &Path) -> Result<Mesh, MeshError> {
    let mut mesh = Mesh::default();
    let mut seen_vertex = false;
    for el in &header.elements {
        match el.name.as_str() {
            "vertex" => {
                seen_vertex = true;
                read_vertices(el, values, path, &mut mesh)?;
            }
            "face" => read_faces(el, values, path, &mut mesh)?,
            _ => {
                for _ in 0..el.count {
                    skip_record(el, values)?;
                }
            }
        }
    }
    if !seen_vertex {
        return Err(MeshError::malformed(path, Location::File, "no vertex element"));
    }
    Ok(mesh)
}

fn skip_record(el: &Element, values: &mut dyn Values) -> Result<(), MeshError> {
    for p in &el.properties {
        match p {
            Property::Scalar { ty, .. } => {
                values.next(*ty)?;
            }
            Property::List { count, item, .. } => {
                let n = values.next(*count)? as usize;
                for _ in 0..n {
                    values.next(*item)?;
                }
            }
        }
    }
    Ok(())
}

fn read_vertices(el: &Element, values: &mut dyn Values, path: &Path, mesh: &mut Mesh) -> Result<(), MeshError> {
    let slot = |name: &str| {
        el.properties.iter().position(|p| matches!(p, Property::Scalar { name: n, .. } if n == name))
    };
    let (Some(x), Some(y), Some(z)) = (slot("x"), slot("y"), slot("z")) else {
        return Err(MeshError::malformed(path, Location::File, "vertex element lacks x, y or z"));
    };
    let normal = match (slot("nx"), slot("ny"), slot("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    // Vertex colours: integers over their type's full range (uchar 255, ushort 65535),
    // floats as they are, each put in [0, 1].
    let color = ["red", "green", "blue"]
        .iter()
        .map(|&c| slot(c).or_else(|| slot(&format!("diffuse_{c}"))))
        .collect::<Option<Vec<usize>>>()
        .map(|k| {
            let full = match &el.properties[k[0]] {
                Property::Scalar { ty: Scalar::U8 | Scalar::I8, .. } => 255.0,
                Property::Scalar { ty: Scalar::U16 | Scalar::I16, .. } => 65535.0,
                Property::Scalar { ty: Scalar::U32 | Scalar::I32, .. } => 4294967295.0,
                _ => 1.0,
            };
            ([k[0], k[1], k[2]], full)
        });
    mesh.positions.reserve(el.count);
    let mut record = vec![0.0f64; el.properties.len()];
    for i in 0..el.count {
        let at = values.location();
        for (k, p) in el.properties.iter().enumerate() {
            record[k] = match p {
                Property::Scalar { ty, .. } => values.next(*ty)?,
                Property::List { count, item, .. } => {
                    let n = values.next(*count)? as usize;
                    for _ in 0..n {
                        values.next(*item)?;
                    }
                    0.0
                }
            };
        }
        let pos = Vec3::new(record[x] as f32, record[y] as f32, record[z] as f32);
        if !pos.is_finite() {
            return Err(MeshError::malformed(path, at, format!("vertex {i} has a non-finite coordinate {pos}")));
        }
        if pos.abs().max_element() > super::COORDINATE_LIMIT {
            return Err(MeshError::malformed(
                path,
                at,
                format!("vertex {i} has a coordinate outside ±{:e} ({pos}): not a mesh in any unit", super::COORDINATE_LIMIT),
            ));
        }
        mesh.positions.push(pos);
        if let Some(([r, g, b], full)) = color {
            let unit = |v: f64| if v.is_finite() { (v / full).clamp(0.0, 1.0) as f32 } else { 0.0 };
            mesh.colors.push(Vec3::new(unit(record[r]), unit(record[g]), unit(record[b])));
        }
        if let Some([a, b, c]) = normal {
            mesh.normals.push(Vec3::new(record[a] as f32, record[b] as f32, record[c] as f32));
        }
    }
    Ok(())
}

fn read_faces(el: &Element, values: &mut dyn Values, path: &Path, mesh: &mut Mesh) -> Result<(), MeshError> {
    let index_list = el
        .properties
        .iter()
        .position(|p| matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index"))
        .ok_or_else(|| MeshError::malformed(path, Location::File, "face element has no vertex_indices list"))?;
    let nv = mesh.positions.len();
    for f in 0..el.count {
        let at = values.location();
        for (k, p) in el.properties.iter().enumerate() {
            match p {
                Property::Scalar { ty, .. } => {
                    values.next(*ty)?;
                }
                Property::List { count, item, .. } => {
                    let n = values.next(*count)?;
                    if k == index_list && n < 3.0 {
                        return Err(MeshError::malformed(path, at, format!("face {f} has {n} corners (a face needs at least 3)")));
                    }
                    for _ in 0..n as usize {
                        let v = values.next(*item)?;
                        if k == index_list {
                            if v < 0.0 || v >= nv as f64 {
                                return Err(MeshError::malformed(
                                    path,
                                    at,
                                    format!("face {f}: vertex index {v} out of range ({nv} vertices)"),
                                ));
                            }
                            mesh.faces.vertices.push(v as u32);
                        }
                    }
                }
            }
        }
        mesh.faces.offsets.push(mesh.faces.vertices.len() as u32);
    }
    Ok(())
}

/// Reads a PLY file.
pub fn read(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, "read", e))?;
    parse(&bytes, path)
}

/// Writes positions, normals and colours (when every vertex has one; colours as uchar)
/// and, optionally, faces.
/// Binary output is little-endian; ASCII floats are shortest-exact, so both read back
/// bit for bit. Texture coordinates are not written: PLY has no standard for seams.
pub fn write(mesh: &Mesh, w: &mut dyn Write, options: PlyOptions) -> io::Result<()> {
    let normals = !mesh.normals.is_empty() && mesh.normals.len() == mesh.positions.len();
    let faces = options.faces && !mesh.faces.is_empty();
    let format = match options.encoding {
        Encoding::Ascii => "ascii",
        Encoding::BinaryLittleEndian => "binary_little_endian",
        Encoding::BinaryBigEndian => "binary_big_endian",
    };
    writeln!(w, "ply\nformat {format} 1.0\ncomment written by facerig-usd {}", env!("CARGO_PKG_VERSION"))?;
    writeln!(w, "element vertex {}\nproperty float x\nproperty float y\nproperty float z", mesh.positions.len())?;
    if normals {
        writeln!(w, "property float nx\nproperty float ny\nproperty float nz")?;
    }
    let colors = !mesh.colors.is_empty() && mesh.colors.len() == mesh.positions.len();
    if colors {
        writeln!(w, "property uchar red\nproperty uchar green\nproperty uchar blue")?;
    }
    // A uchar corner count caps polygons at 255 corners; wider ones need a wider count.
    let wide = mesh.faces.max_corners() > 255;
    if faces {
        writeln!(w, "element face {}", mesh.faces.len())?;
        writeln!(w, "property list {} int vertex_indices", if wide { "int" } else { "uchar" })?;
    }
    writeln!(w, "end_header")?;
    let big = options.encoding == Encoding::BinaryBigEndian;
    let f32b = |v: f32| if big { v.to_be_bytes() } else { v.to_le_bytes() };
    let i32b = |v: i32| if big { v.to_be_bytes() } else { v.to_le_bytes() };
    for (i, p) in mesh.positions.iter().enumerate() {
        let mut vals = vec![p.x, p.y, p.z];
        if normals {
            let n = mesh.normals[i];
            vals.extend([n.x, n.y, n.z]);
        }
        let rgb: Vec<u8> = if colors { mesh.colors[i].to_array().iter().map(|&c| (c.clamp(0.0, 1.0) * 255.0).round() as u8).collect() } else { Vec::new() };
        if options.encoding == Encoding::Ascii {
            let text: Vec<String> = vals.iter().map(|v| v.to_string()).chain(rgb.iter().map(|c| c.to_string())).collect();
            writeln!(w, "{}", text.join(" "))?;
        } else {
            for v in vals {
                w.write_all(&f32b(v))?;
            }
            w.write_all(&rgb)?;
        }
    }
    if faces {
        for f in 0..mesh.faces.len() {
            let idx = mesh.faces.face(f);
            if options.encoding == Encoding::Ascii {
                let text: Vec<String> = idx.iter().map(|v| v.to_string()).collect();
                writeln!(w, "{} {}", idx.len(), text.join(" "))?;
            } else {
                if wide {
                    w.write_all(&i32b(idx.len() as i32))?;
                } else {
                    w.write_all(&[idx.len() as u8])?;
                }
                for &v in idx {
                    w.write_all(&i32b(v as i32))?;
                }
            }
        }
    }
    Ok(())
}
