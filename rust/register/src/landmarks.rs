//! Landmark files: 68 points in Multi-PIE order, as 3D positions in the scan's own
//! coordinates and units, or as 0-based scan vertex ids (docs/registration.md).
//!
//! ```json
//! { "points": [[x, y, z], …68] }          or   { "vertices": [i0, …, i67] }
//! ```
//! A bare array of 68 triples or 68 integers is accepted as well; `null` marks a landmark
//! the scan does not show (e.g. under hair); at least 6 must be given (a similarity
//! needs 3 points; 6 keep it well conditioned).

use crate::RegisterError;
use glam::Vec3;
use serde_json::Value;
use std::path::Path;

pub const COUNT: usize = 68;
pub const MIN_GIVEN: usize = 6;

/// One entry of a landmark file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Landmark {
    Point(Vec3),
    Vertex(u32),
    Missing,
}

/// Landmarks of the 51-point iBUG variant: the 68 without the jaw line (0..17).
pub const WITHOUT_JAW: usize = 51;

/// The iBUG 68 groups the landmark error is stated for (set-matched within each), and
/// the jaw line, which 3D annotations place least consistently.
pub const GROUPS: [(&str, std::ops::Range<usize>); 5] = [("jaw", 0..17), ("brows", 17..27), ("nose", 27..36), ("eyes", 36..48), ("mouth", 48..68)];

/// Where a menpo label's points go in the iBUG 68 order (annotation tools write the
/// blocks in their own order: menpo3d's james.ljson has the eyes before the brows).
fn ibug_block(label: &str) -> Option<usize> {
    Some(match label.to_ascii_lowercase().replace([' ', '-'], "_").as_str() {
        "jaw" | "chin" => 0,
        "leyebrow" | "left_eyebrow" => 17,
        "reyebrow" | "right_eyebrow" => 22,
        "nose" => 27,
        "leye" | "left_eye" => 36,
        "reye" | "right_eye" => 42,
        "mouth" => 48,
        "inner_mouth" => 60,
        _ => return None,
    })
}

/// The points of a menpo `.ljson` in iBUG order (version 1: `{"landmarks": {"points":
/// …}, "labels": …}`; version 2+: `{"groups": {NAME: {…}}}`, the first group of 68 or
/// 51 points). With labels that name the iBUG blocks, the points are put in iBUG order.
fn ljson_points(o: &serde_json::Map<String, Value>) -> Option<Vec<Value>> {
    let group_of = |g: &Value| -> Option<(Vec<Value>, Option<Vec<Value>>)> {
        let points = g.get("landmarks").and_then(|l| l.get("points")).and_then(Value::as_array)?.clone();
        Some((points, g.get("labels").and_then(Value::as_array).cloned()))
    };
    let (points, labels) = match o.get("groups") {
        Some(Value::Object(groups)) => {
            let all: Vec<_> = groups.values().filter_map(group_of).collect();
            let pick = all.iter().position(|(p, _)| p.len() == COUNT || p.len() == WITHOUT_JAW).unwrap_or(0);
            all.into_iter().nth(pick)?
        }
        _ => group_of(&Value::Object(o.clone()))?,
    };
    let Some(labels) = labels else { return Some(points) };
    // Reorder by label when every label names an iBUG block and the sizes fit.
    let mut out = vec![Value::Null; COUNT];
    let mut placed = 0;
    for l in &labels {
        let (Some(name), Some(mask)) = (l.get("label").and_then(Value::as_str), l.get("mask").and_then(Value::as_array)) else { return Some(points) };
        let Some(start) = ibug_block(name) else { return Some(points) };
        // "mouth" with 20 points is the outer and inner lips together.
        for (k, m) in mask.iter().enumerate() {
            let (Some(i), true) = (m.as_u64().map(|i| i as usize), start + k < COUNT) else { return Some(points) };
            let Some(p) = points.get(i) else { return Some(points) };
            out[start + k] = p.clone();
            placed += 1;
        }
    }
    if points.len() == COUNT && placed == COUNT {
        Some(out)
    } else {
        Some(points)
    }
}

/// Parses a landmark file (`path` names it in errors): iBUG 68 (or its 51-point variant
/// without the jaw line) as points or vertex ids, in any of the formats of [`Format`].
pub fn parse(bytes: &[u8], path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    parse_with(bytes, path, MIN_GIVEN)
}

/// Reads reference landmarks (`--check-landmarks`): the same formats, any number given
/// (an annotation may mark only the eye corners, the nose tip and the mouth corners).
pub fn read_reference(path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    parse_with(&read_bytes(path)?, path, 1)
}

/// Reads a landmark file.
pub fn read(path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    parse(&read_bytes(path)?, path)
}

/// 68 points in any of the formats take a few kB; a file far larger is not landmarks
/// (refused before it is read, so a wrong path to a scan costs nothing).
const MAX_FILE_BYTES: u64 = 16 << 20;

fn read_bytes(path: &Path) -> Result<Vec<u8>, RegisterError> {
    let err = |message: String| RegisterError::Landmarks { path: path.to_owned(), message };
    let size = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?.len();
    if size > MAX_FILE_BYTES {
        return Err(err(format!("{size} bytes: far larger than a landmark file (68 points), not landmarks")));
    }
    std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))
}

/// The landmark file formats, told apart by content (not by extension, which tools
/// spell differently):
/// - JSON: `{"points": [[x, y, z]…]}`, `{"vertices": [id…]}`, a bare array of either, or
///   a menpo `.ljson`;
/// - NumPy `.npy`: an `(N, 3)` float array of points (a row of NaN: not shown) or an
///   `(N,)` integer array of vertex ids (flame-fitting's `scan_lmks.npy`, 51 × 3);
/// - iBUG `.pts`: `version: 1`, `n_points: N`, then `{`, one `x y z` row per point, `}`;
/// - a text table (`.txt`, `.csv`, `.xyz`): one point per row, `x y z` separated by
///   spaces, tabs, commas or semicolons, optionally after a label column; an optional
///   header row; `#` comments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Json,
    Npy,
    Pts,
    Table,
}

const NPY_MAGIC: &[u8] = b"\x93NUMPY";

/// Which format `bytes` are in.
pub fn format_of(bytes: &[u8]) -> Format {
    if bytes.starts_with(NPY_MAGIC) {
        return Format::Npy;
    }
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    let body = text.trim_start_matches('\u{feff}').trim_start();
    if body.starts_with('{') || body.starts_with('[') {
        return Format::Json;
    }
    let first = body.lines().next().unwrap_or("").trim().to_ascii_lowercase();
    if first.starts_with("version") || first.starts_with("n_points") {
        Format::Pts
    } else {
        Format::Table
    }
}

/// One entry as a file gives it, before its place in the 68 is known.
#[derive(Clone, Copy, Debug)]
enum Entry {
    Point([f64; 3]),
    Vertex(u64),
    Missing,
}

fn parse_with(bytes: &[u8], path: &Path, min_given: usize) -> Result<Vec<Landmark>, RegisterError> {
    let err = |message: String| RegisterError::Landmarks { path: path.to_owned(), message };
    let (entries, what) = match format_of(bytes) {
        Format::Json => json_entries(bytes).map_err(err)?,
        Format::Npy => (npy_entries(bytes).map_err(|m| err(format!("a .npy array: {m}")))?, "the .npy array"),
        Format::Pts => (pts_entries(text_of(bytes).map_err(err)?).map_err(err)?, "the .pts file"),
        Format::Table => (table_entries(text_of(bytes).map_err(err)?).map_err(err)?, "the table"),
    };
    // The 51-point variant is the 68 from the brows on.
    let offset = match entries.len() {
        COUNT => 0,
        WITHOUT_JAW => COUNT - WITHOUT_JAW,
        n => return Err(err(format!("{what} has {n} landmarks; the Multi-PIE (iBUG) layout has {COUNT}, or {WITHOUT_JAW} without the jaw line"))),
    };
    let mut out = vec![Landmark::Missing; offset];
    for (j, e) in entries.into_iter().enumerate() {
        let i = j + offset;
        out.push(match e {
            Entry::Missing => Landmark::Missing,
            Entry::Vertex(id) => {
                let id = u32::try_from(id).map_err(|_| err(format!("landmark {i}: vertex id {id} is larger than any mesh's")))?;
                Landmark::Vertex(id)
            }
            Entry::Point(p) => {
                for (k, &x) in p.iter().enumerate() {
                    if !x.is_finite() || !(x as f32).is_finite() {
                        return Err(err(format!("landmark {i}: coordinate {k} is not finite")));
                    }
                    if x.abs() > f64::from(facerig_core::mesh::COORDINATE_LIMIT) {
                        return Err(err(format!("landmark {i}: coordinate {k} ({x:e}) is outside ±{:e}", facerig_core::mesh::COORDINATE_LIMIT)));
                    }
                }
                Landmark::Point(Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            }
        });
    }
    let given = out.iter().filter(|l| **l != Landmark::Missing).count();
    if given < min_given {
        return Err(err(format!("only {given} of {COUNT} landmarks are given; at least {min_given} are needed")));
    }
    Ok(out)
}

fn text_of(bytes: &[u8]) -> Result<&str, String> {
    let text = std::str::from_utf8(bytes).map_err(|e| format!("neither JSON, a .npy array, a .pts file nor a text table (not UTF-8 text at byte {})", e.valid_up_to()))?;
    Ok(text.trim_start_matches('\u{feff}'))
}

/// JSON's entries and what the error messages call their list.
fn json_entries(bytes: &[u8]) -> Result<(Vec<Entry>, &'static str), String> {
    let v: Value = serde_json::from_slice(bytes).map_err(|e| format!("not valid JSON: {e}"))?;
    let ljson = match &v {
        Value::Object(o) if o.contains_key("groups") || o.contains_key("landmarks") => {
            Some(ljson_points(o).ok_or_else(|| "a menpo .ljson without landmarks.points".to_string())?)
        }
        _ => None,
    };
    let (list, key) = match (&v, ljson.as_ref()) {
        (_, Some(points)) => (points, "the .ljson landmarks"),
        (Value::Array(a), None) => (a, "the top-level array"),
        (Value::Object(o), None) => match (o.get("points"), o.get("vertices")) {
            (Some(Value::Array(a)), None) => (a, "\"points\""),
            (None, Some(Value::Array(a))) => (a, "\"vertices\""),
            (Some(_), Some(_)) => return Err("give either \"points\" or \"vertices\", not both".into()),
            _ => return Err("expected an object with a \"points\" or \"vertices\" array".into()),
        },
        _ => return Err("expected an array or an object with \"points\" or \"vertices\"".into()),
    };
    // Errors name the iBUG index, as the rest of the reader does.
    let offset = if list.len() == WITHOUT_JAW { COUNT - WITHOUT_JAW } else { 0 };
    let entries = list
        .iter()
        .enumerate()
        .map(|(j, e)| match e {
            Value::Null => Ok(Entry::Missing),
            Value::Number(n) => n.as_u64().map(Entry::Vertex).ok_or_else(|| format!("landmark {}: vertex id {n} is not a non-negative integer", j + offset)),
            Value::Array(a) if a.len() == 3 => {
                let mut p = [0.0; 3];
                for (k, c) in a.iter().enumerate() {
                    p[k] = c.as_f64().ok_or_else(|| format!("landmark {}: coordinate {k} is not a number", j + offset))?;
                }
                Ok(Entry::Point(p))
            }
            _ => Err(format!("landmark {}: expected [x, y, z], a vertex id or null, found {e}", j + offset)),
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((entries, key))
}

/// A `.npy` array (format versions 1–3): `(N, 3)` floats or `(N,)` integers, any byte
/// order, C or Fortran order; leading axes of length 1 are dropped.
fn npy_entries(bytes: &[u8]) -> Result<Vec<Entry>, String> {
    let (header, data) = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => {
            let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            (bytes.get(10..10 + len), bytes.get(10 + len..))
        }
        Some(2 | 3) if bytes.len() >= 12 => {
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
            (bytes.get(12..12usize.saturating_add(len)), bytes.get(12usize.saturating_add(len)..))
        }
        Some(v) if bytes.len() >= 10 => return Err(format!("format version {v} is not one NumPy writes (1, 2 or 3)")),
        _ => return Err("cut off inside its header".into()),
    };
    let (Some(header), Some(data)) = (header, data) else { return Err("cut off inside its header".into()) };
    let header = std::str::from_utf8(header).map_err(|_| "its header is not text".to_string())?;
    let field = |key: &str| -> Result<&str, String> {
        let at = header.find(&format!("'{key}'")).ok_or_else(|| format!("its header has no '{key}'"))?;
        let rest = header[at + key.len() + 2..].trim_start();
        Ok(rest.strip_prefix(':').ok_or_else(|| format!("its header's '{key}' has no value"))?.trim_start())
    };
    let descr = field("descr")?;
    let descr = descr.strip_prefix('\'').and_then(|d| d.split('\'').next()).ok_or_else(|| "its header's 'descr' is not a type string".to_string())?;
    let fortran = field("fortran_order")?.starts_with("True");
    let shape_text = field("shape")?;
    let shape_text = shape_text.strip_prefix('(').and_then(|s| s.split(')').next()).ok_or_else(|| "its header's 'shape' is not a tuple".to_string())?;
    let mut shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| format!("shape ({shape_text}) is not a list of lengths")))
        .collect::<Result<Vec<_>, _>>()?;
    while shape.len() > 1 && shape[0] == 1 {
        shape.remove(0);
    }
    let (order, rest) = match descr.as_bytes().first() {
        Some(b'<' | b'|' | b'=') => (Order::Little, &descr[1..]),
        Some(b'>') => (Order::Big, &descr[1..]),
        _ => (Order::Little, descr),
    };
    let (kind, size) = rest.split_at(rest.len().min(1));
    let size: usize = size.parse().map_err(|_| format!("type '{descr}' is not a number type"))?;
    let kind = match (kind, size) {
        ("f", 4 | 8) => Kind::Float,
        ("i" | "u", 1 | 2 | 4 | 8) => Kind::Int { signed: kind == "i" },
        _ => return Err(format!("type '{descr}': expected floats (points) or integers (vertex ids)")),
    };
    let count: usize = shape.iter().product();
    if data.len() / size < count {
        return Err(format!("shape ({shape_text}) needs {count} values, the file holds {}", data.len() / size));
    }
    let value = |i: usize| -> f64 { decode(&data[i * size..(i + 1) * size], kind, order) };
    match (shape.as_slice(), kind) {
        (&[n, 3], Kind::Float) => Ok((0..n)
            .map(|r| {
                let p: [f64; 3] = std::array::from_fn(|c| value(if fortran { c * n + r } else { r * 3 + c }));
                if p.iter().all(|x| x.is_nan()) {
                    Entry::Missing
                } else {
                    Entry::Point(p)
                }
            })
            .collect()),
        (&[n], Kind::Int { signed }) => (0..n)
            .map(|r| {
                let v = value(r);
                if signed && v < 0.0 {
                    Err(format!("landmark {r} (of the file's {n}): vertex id {v} is negative"))
                } else {
                    Ok(Entry::Vertex(v as u64))
                }
            })
            .collect(),
        (&[_, 2], _) => Err(format!("shape ({shape_text}): 2D points (image coordinates); a 3D scan's landmarks are (N, 3)")),
        _ => Err(format!("shape ({shape_text}) of '{descr}': expected (N, 3) floats (points) or (N,) integers (vertex ids)")),
    }
}

#[derive(Clone, Copy)]
enum Order {
    Little,
    Big,
}

#[derive(Clone, Copy)]
enum Kind {
    Float,
    Int { signed: bool },
}

/// One `.npy` value as `f64` (vertex ids up to 2^53 exactly, which any mesh is under).
fn decode(b: &[u8], kind: Kind, order: Order) -> f64 {
    let mut buf = [0u8; 8];
    let n = b.len();
    match order {
        Order::Little => buf[..n].copy_from_slice(b),
        Order::Big => buf[..n].iter_mut().zip(b.iter().rev()).for_each(|(o, &x)| *o = x),
    }
    let raw = u64::from_le_bytes(buf);
    match (kind, n) {
        (Kind::Float, 4) => f32::from_bits(raw as u32) as f64,
        (Kind::Float, _) => f64::from_bits(raw),
        (Kind::Int { signed: true }, _) => ((raw << (64 - 8 * n)) as i64 >> (64 - 8 * n)) as f64,
        (Kind::Int { signed: false }, _) => raw as f64,
    }
}

/// The numbers of one row of a text format: `None` when a cell is not a number.
fn numbers(cells: &[&str]) -> Option<Vec<f64>> {
    cells.iter().map(|c| c.parse::<f64>().ok()).collect()
}

fn cells(line: &str) -> Vec<&str> {
    line.split(|c: char| c.is_whitespace() || c == ',' || c == ';').filter(|c| !c.is_empty()).collect()
}

/// One row of points: `x y z` (or a label, then `x y z`); `nan nan nan` is a point not shown.
fn row_entry(row: &[&str], line: usize) -> Result<Entry, String> {
    let values = match numbers(row) {
        Some(v) => v,
        None if row.len() == 4 && row[0].parse::<f64>().is_err() => numbers(&row[1..]).ok_or_else(|| format!("line {line}: '{}' is not x y z numbers", row[1..].join(" ")))?,
        None => return Err(format!("line {line}: '{}' is not x y z numbers", row.join(" "))),
    };
    match values.as_slice() {
        &[x, y, z] if [x, y, z].iter().all(|v| v.is_nan()) => Ok(Entry::Missing),
        &[x, y, z] => Ok(Entry::Point([x, y, z])),
        &[_, _] => Err(format!("line {line}: two coordinates, a 2D point (image coordinates); a 3D scan's landmarks need x y z")),
        v => Err(format!("line {line}: {} numbers, expected x y z", v.len())),
    }
}

/// iBUG `.pts`: a `key: value` header (`n_points` counted against the rows), `{`, rows, `}`.
fn pts_entries(text: &str) -> Result<Vec<Entry>, String> {
    let mut declared = None;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    for (n, line) in lines.by_ref() {
        if line == "{" {
            break;
        }
        if let Some(v) = line.strip_prefix("n_points:") {
            declared = Some(v.trim().parse::<usize>().map_err(|_| format!("line {n}: n_points '{}' is not a count", v.trim()))?);
        } else if !line.is_empty() && !line.contains(':') {
            return Err(format!("line {n}: '{line}' in the .pts header (expected 'key: value' lines, then '{{')"));
        }
    }
    let mut entries = Vec::new();
    let mut closed = false;
    for (n, line) in lines {
        if line == "}" {
            closed = true;
            break;
        }
        if !line.is_empty() {
            entries.push(row_entry(&cells(line), n)?);
            if entries.len() > 4 * COUNT {
                return Err(format!("line {n}: more than {} points: not a landmark file ({COUNT} or {WITHOUT_JAW} points)", 4 * COUNT));
            }
        }
    }
    if !closed {
        return Err("the point list has no closing '}' (cut off?)".into());
    }
    match declared {
        Some(d) if d != entries.len() => Err(format!("n_points says {d}, the file lists {}", entries.len())),
        _ => Ok(entries),
    }
}

/// A text table: one point (or one vertex id) per row, an optional header row.
fn table_entries(text: &str) -> Result<Vec<Entry>, String> {
    let mut entries = Vec::new();
    let mut first = true;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        let row = cells(line);
        if row.is_empty() {
            continue;
        }
        let header = first && numbers(&row).is_none() && row.iter().filter(|c| c.parse::<f64>().is_ok()).count() == 0;
        first = false;
        if header {
            continue;
        }
        entries.push(match row.as_slice() {
            [id] if id.parse::<i64>().is_ok() => match id.parse::<u64>() {
                Ok(v) => Entry::Vertex(v),
                Err(_) => return Err(format!("line {}: vertex id {id} is negative", i + 1)),
            },
            _ => row_entry(&row, i + 1)?,
        });
        if entries.len() > 4 * COUNT {
            return Err(format!("line {}: more than {} rows: not a landmark file ({COUNT} or {WITHOUT_JAW} points)", i + 1, 4 * COUNT));
        }
    }
    if entries.is_empty() {
        return Err("neither JSON, a .npy array, a .pts file nor a table of x y z rows (no rows of numbers)".into());
    }
    Ok(entries)
}

/// Resolves landmarks to raw scan positions: `(landmark index, position)` for each given
/// one; vertex ids are checked against the scan's vertex count.
pub fn resolve(landmarks: &[Landmark], scan_positions: &[Vec3], path: &Path) -> Result<Vec<(usize, Vec3)>, RegisterError> {
    let mut out = Vec::new();
    for (i, l) in landmarks.iter().enumerate() {
        match *l {
            Landmark::Point(p) => out.push((i, p)),
            Landmark::Vertex(v) => {
                let p = scan_positions.get(v as usize).ok_or_else(|| RegisterError::Landmarks {
                    path: path.to_owned(),
                    message: format!("landmark {i}: vertex id {v} is out of range (the scan has {} vertices, ids are 0-based)", scan_positions.len()),
                })?;
                out.push((i, *p));
            }
            Landmark::Missing => {}
        }
    }
    Ok(out)
}

/// Where iBUG's inner-lip landmarks 61–63 and 65–67 lie across the mouth: their lateral
/// position as a fraction of the way from the mouth corner 48 to 54, in the 300-W mean
/// shape (the 68-point mean face dlib's predictor was trained to, as published in
/// OpenFace's `align_dlib.py`): 61, 62, 63 straight below 50, 51, 52 of the outer lip,
/// 65, 66, 67 above 56, 57, 58. ICT's inner-lip landmark vertices sit wider (on james and
/// flame-fitting's scan 63 and 65 lay 3–4 mm lateral of the annotation) and inside the
/// lips' seam. The inner corners 60 and 64 keep their place across the mouth (the mean
/// shape puts them 7.8 % of the mouth's width inside the outer corners, medial of ICT's:
/// better on james and flame-fitting's scan, worse on demoFace, whose annotated corner
/// lies beyond the lips and is matched to them; docs/real-scans.md) and only go onto the
/// surface.
const INNER_LIP_ACROSS: [(usize, f32); 6] = [(61, 0.3603), (62, 0.4915), (63, 0.6291), (65, 0.6334), (66, 0.4933), (67, 0.3592)];
const INNER_LIP_CORNERS: [usize; 2] = [60, 64];
const UPPER_INNER_LIP: [usize; 5] = [60, 61, 62, 63, 64];
const LOWER_INNER_LIP: [usize; 5] = [60, 67, 66, 65, 64];
/// How far in front of (and behind) the inner lips' line the scan's surface is looked
/// for, output frame (cm): a closed mouth's visible contact line lay 1–4 mm in front of
/// ICT's seam vertices on the annotated scans; parted lips leave nothing in the window
/// (the teeth are further back), and the points stay where they are.
const SURFACE_IN_FRONT: f32 = 0.8;
const SURFACE_BEHIND: f32 = 0.3;

/// The inner-lip landmarks of a registered face moved to where iBUG's convention puts
/// them: across the mouth at [`INNER_LIP_ACROSS`] along the registered inner-lip line
/// (the landmark vertices' own polyline), and with the corners onto the scan's surface in
/// front of that line, which is where an annotator clicks on a 3D scan of a closed mouth. `points`: the
/// 68 (output frame, cm); `front`: the face's front direction; `surface(a, b)`: the first
/// point of the scan's surface on the segment from `a` to `b`.
pub fn inner_lips_by_convention(points: &mut [Vec3], front: Vec3, surface: impl Fn(Vec3, Vec3) -> Option<Vec3>) {
    let (left, right) = (points[48], points[54]);
    let across = (right - left) - front * (right - left).dot(front);
    let width = across.length();
    if !(width > 0.0) {
        return;
    }
    let axis = across / width;
    let at = |p: Vec3| (p - left).dot(axis) / width;
    let original: Vec<Vec3> = points.to_vec();
    let along = |chain: &[usize], t: f32| -> Vec3 {
        let mut knots: Vec<(f32, Vec3)> = chain.iter().map(|&i| (at(original[i]), original[i])).collect();
        knots.sort_by(|a, b| a.0.total_cmp(&b.0));
        match knots.iter().position(|k| k.0 >= t) {
            Some(0) => knots[0].1,
            Some(j) => {
                let ((t0, p0), (t1, p1)) = (knots[j - 1], knots[j]);
                p0.lerp(p1, if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 })
            }
            None => knots[knots.len() - 1].1,
        }
    };
    let placed = INNER_LIP_ACROSS.iter().map(|&(i, t)| (i, along(if i <= 63 { &UPPER_INNER_LIP } else { &LOWER_INNER_LIP }, t)));
    let corners = INNER_LIP_CORNERS.iter().map(|&i| (i, original[i]));
    for (i, on_line) in placed.chain(corners).collect::<Vec<_>>() {
        points[i] = surface(on_line + front * SURFACE_IN_FRONT, on_line - front * SURFACE_BEHIND).unwrap_or(on_line);
    }
}

/// The landmark error of a registration against reference landmarks, set-matched within
/// each iBUG group (the order inside a group is the annotator's convention): per group
/// the mean distance under the best one-to-one assignment, in the units of the points.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GroupError {
    pub group: &'static str,
    pub count: usize,
    pub mean: f64,
}

/// The count-weighted mean over the groups but the jaw line (the figure the targets are
/// stated for: 3D jaw-line annotations are the least consistent).
pub fn mean_without_jaw(groups: &[GroupError]) -> f64 {
    let inner: Vec<&GroupError> = groups.iter().filter(|g| g.group != "jaw").collect();
    let count: usize = inner.iter().map(|g| g.count).sum();
    inner.iter().map(|g| g.mean * g.count as f64).sum::<f64>() / count.max(1) as f64
}

/// `predicted`: the 68 registered landmarks; `reference`: (iBUG index, point) pairs.
pub fn set_matched_errors(predicted: &[Vec3], reference: &[(usize, Vec3)]) -> Vec<GroupError> {
    GROUPS
        .iter()
        .filter_map(|(name, range)| {
            let refs: Vec<Vec3> = reference.iter().filter(|(i, _)| range.contains(i)).map(|&(_, p)| p).collect();
            if refs.is_empty() {
                return None;
            }
            let preds: Vec<Vec3> = range.clone().map(|i| predicted[i]).collect();
            let cost: Vec<Vec<f64>> = refs.iter().map(|r| preds.iter().map(|p| p.distance(*r) as f64).collect()).collect();
            let assignment = min_cost_assignment(&cost);
            let total: f64 = assignment.iter().enumerate().map(|(r, &c)| cost[r][c]).sum();
            Some(GroupError { group: name, count: refs.len(), mean: total / refs.len() as f64 })
        })
        .collect()
}

/// The minimum-cost assignment of each row to a distinct column (rows ≤ columns): the
/// Hungarian method with potentials, O(n² m).
fn min_cost_assignment(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    let m = cost.first().map_or(0, Vec::len);
    assert!(n <= m, "more reference points than predicted ones in a group");
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; m + 1]);
    let mut row_of = vec![0usize; m + 1]; // column j (1-based) → row (1-based), 0 = free
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0;
        let mut min_v = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0);
            for j in 1..=m {
                if !used[j] {
                    let c = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if c < min_v[j] {
                        min_v[j] = c;
                        way[j] = j0;
                    }
                    if min_v[j] < delta {
                        delta = min_v[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_v[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0; n];
    for j in 1..=m {
        if row_of[j] > 0 {
            out[row_of[j] - 1] = j - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assignment_finds_the_optimum() {
        // Brute force over all permutations of 5 agrees.
        let cost: Vec<Vec<f64>> = (0..5).map(|i| (0..5).map(|j| (((i * 7 + j * 3) % 11) as f64 - 2.0 * (i == j) as i32 as f64).abs()).collect()).collect();
        let a = min_cost_assignment(&cost);
        let total: f64 = a.iter().enumerate().map(|(r, &c)| cost[r][c]).sum();
        let mut best = f64::INFINITY;
        let mut perm: Vec<usize> = (0..5).collect();
        permute(&mut perm, 0, &mut |p| best = best.min(p.iter().enumerate().map(|(r, &c)| cost[r][c]).sum()));
        assert_eq!(total, best);
        let mut cols = a.clone();
        cols.sort_unstable();
        cols.dedup();
        assert_eq!(cols.len(), 5);
    }

    fn permute(p: &mut Vec<usize>, k: usize, f: &mut dyn FnMut(&[usize])) {
        if k == p.len() {
            f(p);
            return;
        }
        for i in k..p.len() {
            p.swap(k, i);
            permute(p, k + 1, f);
            p.swap(k, i);
        }
    }

    #[test]
    fn ljson_labels_put_points_in_ibug_order() {
        // james.ljson's layout: eyes before brows.
        let idx: Vec<usize> = (0..68).collect();
        let pts: Vec<String> = idx.iter().map(|i| format!("[{i}, 0, 0]")).collect();
        let label = |name: &str, r: std::ops::Range<usize>| format!("{{\"label\": \"{name}\", \"mask\": {:?}}}", r.collect::<Vec<_>>());
        let labels = [label("chin", 0..17), label("leye", 17..23), label("reye", 23..29), label("leyebrow", 29..34), label("nose", 34..43), label("reyebrow", 43..48), label("mouth", 48..68)];
        let json = format!("{{\"version\": 2, \"groups\": {{\"LJSON\": {{\"landmarks\": {{\"points\": [{}]}}, \"labels\": [{}]}}}}}}", pts.join(","), labels.join(","));
        let l = parse(json.as_bytes(), Path::new("x.ljson")).unwrap();
        // iBUG 17 (first brow point) is the file's point 29; iBUG 36 (first eye) is 17.
        assert_eq!(l[17], Landmark::Point(Vec3::new(29.0, 0.0, 0.0)));
        assert_eq!(l[36], Landmark::Point(Vec3::new(17.0, 0.0, 0.0)));
        assert_eq!(l[27], Landmark::Point(Vec3::new(34.0, 0.0, 0.0)));
        // 51 points without the jaw land at 17..68.
        let pts51: Vec<String> = (0..51).map(|i| format!("[{i}, 1, 2]")).collect();
        let l = parse(format!("{{\"points\": [{}]}}", pts51.join(",")).as_bytes(), Path::new("x.json")).unwrap();
        assert_eq!(l[0], Landmark::Missing);
        assert_eq!(l[17], Landmark::Point(Vec3::new(0.0, 1.0, 2.0)));
    }

    /// A `.npy` file: version 1 header, `descr`, C or Fortran order, `shape`, then `data`.
    fn npy(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", if fortran { "True" } else { "False" });
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(data);
        out
    }

    fn points68() -> Vec<[f64; 3]> {
        (0..68).map(|i| [i as f64 * 1.5 - 20.0, 0.25 * i as f64, 100.0 - i as f64]).collect()
    }

    fn err(bytes: &[u8], name: &str) -> String {
        parse(bytes, Path::new(name)).unwrap_err().to_string()
    }

    #[test]
    fn every_format_reads_the_same_points() {
        let pts = points68();
        let json = format!("{{\"points\": {:?}}}", pts);
        let expected = parse(json.as_bytes(), Path::new("lm.json")).unwrap();
        let rows: Vec<String> = pts.iter().map(|p| format!("{} {} {}", p[0], p[1], p[2])).collect();
        let pts_file = format!("version: 1\nn_points:  68\n{{\n{}\n}}\n", rows.join("\n"));
        let csv = format!("x,y,z\n{}\n", pts.iter().map(|p| format!("{},{},{}", p[0], p[1], p[2])).collect::<Vec<_>>().join("\n"));
        let labelled = pts.iter().enumerate().map(|(i, p)| format!("lm{i}\t{}\t{}\t{} # iBUG {i}", p[0], p[1], p[2])).collect::<Vec<_>>().join("\r\n");
        let c_f8: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let fortran_f4: Vec<u8> = (0..3).flat_map(|c| pts.iter().map(move |p| p[c] as f32)).flat_map(|v| v.to_le_bytes()).collect();
        let big_f8: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_be_bytes()).collect();
        let cases: Vec<(&str, Vec<u8>, Format)> = vec![
            ("lm.pts", pts_file.into_bytes(), Format::Pts),
            ("lm.csv", csv.into_bytes(), Format::Table),
            ("lm.txt", labelled.into_bytes(), Format::Table),
            ("lm.npy", npy("<f8", false, "(68, 3)", &c_f8), Format::Npy),
            ("lm_f.npy", npy("<f4", true, "(68, 3)", &fortran_f4), Format::Npy),
            ("lm_be.npy", npy(">f8", false, "(1, 68, 3)", &big_f8), Format::Npy),
        ];
        for (name, bytes, format) in cases {
            assert_eq!(format_of(&bytes), format, "{name}");
            assert_eq!(parse(&bytes, Path::new(name)).unwrap(), expected, "{name}");
        }
    }

    #[test]
    fn npy_of_51_points_ids_and_rows_not_shown() {
        // flame-fitting's scan_lmks.npy: 51 × 3 float64, the 68 without the jaw line.
        let mut pts: Vec<[f64; 3]> = points68()[17..].to_vec();
        pts[3] = [f64::NAN; 3];
        let data: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let l = parse(&npy("<f8", false, "(51, 3)", &data), Path::new("scan_lmks.npy")).unwrap();
        assert_eq!(l[..17], [Landmark::Missing; 17]);
        assert_eq!(l[17], Landmark::Point(Vec3::new(pts[0][0] as f32, pts[0][1] as f32, pts[0][2] as f32)));
        assert_eq!(l[20], Landmark::Missing);
        let ids: Vec<u8> = (0..68i64).flat_map(|i| (i * 10).to_le_bytes()).collect();
        let l = parse(&npy("<i8", false, "(68,)", &ids), Path::new("ids.npy")).unwrap();
        assert_eq!(l[67], Landmark::Vertex(670));
        let l = parse("# ids\n".bytes().chain((0..68).flat_map(|i| format!("{}\n", i * 3).into_bytes())).collect::<Vec<u8>>().as_slice(), Path::new("ids.txt")).unwrap();
        assert_eq!(l[5], Landmark::Vertex(15));
    }

    #[test]
    fn damaged_files_say_what_is_wrong() {
        let data: Vec<u8> = points68().iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("t.npy", npy("<f8", false, "(3, 68)", &data), "expected (N, 3) floats"),
            ("t.npy", npy("<f8", false, "(68, 2)", &data), "2D points"),
            ("t.npy", npy("<f8", false, "(68, 3)", &data[..100]), "needs 204 values, the file holds 12"),
            ("t.npy", npy("<f8", false, "(4000000000, 3)", &data), "needs 12000000000 values"),
            ("t.npy", npy("<U8", false, "(68, 3)", &data), "type '<U8'"),
            ("t.npy", b"\x93NUMPY\x01\x00\xff\xff{'descr'".to_vec(), "cut off inside its header"),
            ("t.pts", b"version: 1\nn_points: 68\n{\n1 2\n}\n".to_vec(), "2D point"),
            ("t.pts", b"version: 1\nn_points: 3\n{\n1 2 3\n4 5 6\n".to_vec(), "no closing '}'"),
            ("t.pts", format!("version: 1\nn_points: 60\n{{\n{}}}\n", "1 2 3\n".repeat(68)).into_bytes(), "n_points says 60, the file lists 68"),
            ("t.csv", format!("{}1,2\n", "1,2,3\n".repeat(10)).into_bytes(), "line 11: two coordinates"),
            ("t.csv", "1,2,3\n".repeat(5).into_bytes(), "the table has 5 landmarks"),
            ("t.txt", b"1 2 x\n".to_vec(), "line 1: '1 2 x' is not x y z numbers"),
            ("t.txt", b"7\n-3\n".to_vec(), "line 2: vertex id -3 is negative"),
            ("t.txt", "1e999 0 0\n".repeat(68).into_bytes(), "landmark 0: coordinate 0 is not finite"),
            ("t.bin", vec![0xff, 0xfe, 0x00, 0x81, 0x02], "not UTF-8"),
        ];
        for (name, bytes, expected) in cases {
            let e = err(&bytes, name);
            assert!(e.contains(name) && e.contains(expected), "{name}: {e:?} lacks {expected:?}");
        }
    }

    /// A closed mouth 5 cm wide: outer corners at x = ±2.5, the inner lips' line 0.2 cm
    /// behind a flat lip surface at z = 10, its landmark vertices spread wider than iBUG's.
    fn mouth() -> Vec<Vec3> {
        let mut p = vec![Vec3::ZERO; 68];
        p[48] = Vec3::new(-2.5, 0.0, 9.0);
        p[54] = Vec3::new(2.5, 0.0, 9.0);
        for (i, x) in [(60, -2.3), (61, -1.3), (62, 0.0), (63, 1.3), (64, 2.3), (65, 1.3), (66, 0.0), (67, -1.3)] {
            let y = match i {
                60 | 64 => 0.0,
                65..=67 => -0.05,
                _ => 0.05,
            };
            p[i] = Vec3::new(x, y, 9.8);
        }
        p
    }

    #[test]
    fn inner_lips_move_to_ibugs_places_on_the_surface() {
        let plane = |z: f32| move |a: Vec3, b: Vec3| -> Option<Vec3> {
            let t = (a.z - z) / (a.z - b.z);
            (0.0..=1.0).contains(&t).then(|| a.lerp(b, t))
        };
        let mut p = mouth();
        inner_lips_by_convention(&mut p, Vec3::Z, plane(10.0));
        for (i, t) in INNER_LIP_ACROSS {
            assert!((p[i].x - (-2.5 + 5.0 * t)).abs() < 1e-5, "{i}: x {}", p[i].x);
        }
        assert!(p[60..68].iter().all(|p| (p.z - 10.0).abs() < 1e-5), "on the surface");
        // 61 is on the upper line (y 0.05), 67 on the lower; the corners stay across.
        assert!((p[61].y - 0.05).abs() < 1e-6 && (p[67].y + 0.05).abs() < 1e-6, "{:?}", (p[61], p[67]));
        assert_eq!((p[60].x, p[64].x), (-2.3, 2.3));
        // Parted lips: the surface behind the window (teeth 5 mm back) is not taken.
        let mut q = mouth();
        inner_lips_by_convention(&mut q, Vec3::Z, plane(9.3));
        assert!(q[60..68].iter().all(|p| (p.z - 9.8).abs() < 1e-5));
        // Other landmarks never move.
        assert!(q.iter().zip(mouth()).enumerate().all(|(i, (a, b))| (60..68).contains(&i) || *a == b));
    }
}
