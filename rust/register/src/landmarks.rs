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

/// Parses a landmark file (`path` names it in errors).
pub fn parse(bytes: &[u8], path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    let err = |message: String| RegisterError::Landmarks { path: path.to_owned(), message };
    let v: Value = serde_json::from_slice(bytes).map_err(|e| err(format!("not valid JSON: {e}")))?;
    let (list, key) = match &v {
        Value::Array(a) => (a, "the top-level array"),
        Value::Object(o) => match (o.get("points"), o.get("vertices")) {
            (Some(Value::Array(a)), None) => (a, "\"points\""),
            (None, Some(Value::Array(a))) => (a, "\"vertices\""),
            (Some(_), Some(_)) => return Err(err("give either \"points\" or \"vertices\", not both".into())),
            _ => return Err(err("expected an object with a \"points\" or \"vertices\" array".into())),
        },
        _ => return Err(err("expected an array or an object with \"points\" or \"vertices\"".into())),
    };
    if list.len() != COUNT {
        return Err(err(format!("{key} has {} landmarks; the Multi-PIE layout has {COUNT}", list.len())));
    }
    let mut out = Vec::with_capacity(COUNT);
    for (i, e) in list.iter().enumerate() {
        let lm = match e {
            Value::Null => Landmark::Missing,
            Value::Number(n) => {
                let id = n.as_u64().filter(|&x| x <= u32::MAX as u64).ok_or_else(|| err(format!("landmark {i}: vertex id {n} is not a non-negative integer")))?;
                Landmark::Vertex(id as u32)
            }
            Value::Array(a) if a.len() == 3 => {
                let mut p = [0.0f32; 3];
                for (k, c) in a.iter().enumerate() {
                    let x = c.as_f64().ok_or_else(|| err(format!("landmark {i}: coordinate {k} is not a number")))?;
                    if !x.is_finite() {
                        return Err(err(format!("landmark {i}: coordinate {k} is not finite")));
                    }
                    p[k] = x as f32;
                }
                Landmark::Point(Vec3::from(p))
            }
            _ => return Err(err(format!("landmark {i}: expected [x, y, z], a vertex id or null, found {e}"))),
        };
        out.push(lm);
    }
    let given = out.iter().filter(|l| **l != Landmark::Missing).count();
    if given < MIN_GIVEN {
        return Err(err(format!("only {given} of {COUNT} landmarks are given; at least {MIN_GIVEN} are needed")));
    }
    Ok(out)
}

/// Reads a landmark file.
pub fn read(path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    let bytes = std::fs::read(path).map_err(|e| RegisterError::Landmarks { path: path.to_owned(), message: format!("cannot read: {e}") })?;
    parse(&bytes, path)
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
