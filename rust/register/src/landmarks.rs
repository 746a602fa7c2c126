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
/// without the jaw line) as points or vertex ids, or a menpo `.ljson`.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    parse_with(bytes, path, MIN_GIVEN)
}

/// Reads reference landmarks (`--check-landmarks`): the same formats, any number given
/// (an annotation may mark only the eye corners, the nose tip and the mouth corners).
pub fn read_reference(path: &Path) -> Result<Vec<Landmark>, RegisterError> {
    let bytes = std::fs::read(path).map_err(|e| RegisterError::Landmarks { path: path.to_owned(), message: format!("cannot read: {e}") })?;
    parse_with(&bytes, path, 1)
}

fn parse_with(bytes: &[u8], path: &Path, min_given: usize) -> Result<Vec<Landmark>, RegisterError> {
    let err = |message: String| RegisterError::Landmarks { path: path.to_owned(), message };
    let v: Value = serde_json::from_slice(bytes).map_err(|e| err(format!("not valid JSON: {e}")))?;
    let ljson = match &v {
        Value::Object(o) if o.contains_key("groups") || o.contains_key("landmarks") => {
            Some(ljson_points(o).ok_or_else(|| err("a menpo .ljson without landmarks.points".into()))?)
        }
        _ => None,
    };
    let (list, key) = match (&v, ljson.as_ref()) {
        (_, Some(points)) => (points, "the .ljson landmarks"),
        (v, None) => match v {
        Value::Array(a) => (a, "the top-level array"),
        Value::Object(o) => match (o.get("points"), o.get("vertices")) {
            (Some(Value::Array(a)), None) => (a, "\"points\""),
            (None, Some(Value::Array(a))) => (a, "\"vertices\""),
            (Some(_), Some(_)) => return Err(err("give either \"points\" or \"vertices\", not both".into())),
            _ => return Err(err("expected an object with a \"points\" or \"vertices\" array".into())),
        },
        _ => return Err(err("expected an array or an object with \"points\" or \"vertices\"".into())),
        },
    };
    // The 51-point variant is the 68 from the brows on.
    let offset = match list.len() {
        COUNT => 0,
        WITHOUT_JAW => COUNT - WITHOUT_JAW,
        n => return Err(err(format!("{key} has {n} landmarks; the Multi-PIE (iBUG) layout has {COUNT}, or {WITHOUT_JAW} without the jaw line"))),
    };
    let mut out = vec![Landmark::Missing; offset];
    for (j, e) in list.iter().enumerate() {
        let i = j + offset;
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
                    if !x.is_finite() || !(x as f32).is_finite() {
                        return Err(err(format!("landmark {i}: coordinate {k} is not finite")));
                    }
                    if x.abs() > f64::from(facerig_core::mesh::COORDINATE_LIMIT) {
                        return Err(err(format!("landmark {i}: coordinate {k} ({x:e}) is outside ±{:e}", facerig_core::mesh::COORDINATE_LIMIT)));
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
    if given < min_given {
        return Err(err(format!("only {given} of {COUNT} landmarks are given; at least {min_given} are needed")));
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
}
