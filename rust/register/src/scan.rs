//! A raw scan prepared for registration: triangles, normals, boundary, per-corner UVs,
//! and the unit and up-axis normalization into the template's frame (cm, +Y up).

use crate::RegisterError;
use facerig_core::Mesh;
use glam::{DMat3, DVec3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Length units a scan may come in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    Mm,
    Cm,
    M,
    /// Inches (DCC exports).
    In,
}

impl Units {
    /// Centimetres per scan unit.
    pub fn to_cm(self) -> f64 {
        match self {
            Units::Mm => 0.1,
            Units::Cm => 1.0,
            Units::M => 100.0,
            Units::In => 2.54,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Units::Mm => "mm",
            Units::Cm => "cm",
            Units::M => "m",
            Units::In => "in",
        }
    }

    pub fn parse(s: &str) -> Option<Units> {
        match s {
            "mm" => Some(Units::Mm),
            "cm" => Some(Units::Cm),
            "m" => Some(Units::M),
            "in" | "inch" => Some(Units::In),
            _ => None,
        }
    }

    /// The unit that makes the scan's largest extent closest (in log scale) to a head's
    /// 30 cm. Heads and face-only scans span 15–45 cm, so mm (150–450), cm (15–45) and m
    /// (0.15–0.45) are a factor 10 or 100 apart and never confused; the thresholds fall
    /// at ≈ 95 and ≈ 0.95 scan units.
    pub fn detect(largest_extent: f64) -> Units {
        let score = |u: Units| (largest_extent * u.to_cm() / 30.0).ln().abs();
        [Units::Mm, Units::Cm, Units::M].into_iter().min_by(|a, b| score(*a).total_cmp(&score(*b))).unwrap()
    }
}

/// An axis, as `--up` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Axis {
    pub index: usize,
    pub negative: bool,
}

impl Axis {
    pub fn parse(s: &str) -> Option<Axis> {
        let (negative, rest) = match s.strip_prefix('-') {
            Some(r) => (true, r),
            None => (false, s.strip_prefix('+').unwrap_or(s)),
        };
        let index = match rest {
            "x" | "X" => 0,
            "y" | "Y" => 1,
            "z" | "Z" => 2,
            _ => return None,
        };
        Some(Axis { index, negative })
    }

    pub fn vector(self) -> DVec3 {
        let mut v = DVec3::ZERO;
        v[self.index] = if self.negative { -1.0 } else { 1.0 };
        v
    }

    pub fn name(self) -> String {
        format!("{}{}", if self.negative { "-" } else { "+" }, ["x", "y", "z"][self.index])
    }
}

/// A rotation taking `from` onto `to` (both unit vectors); 180° turns go about an axis
/// perpendicular to `from`.
pub fn rotation_between(from: DVec3, to: DVec3) -> DMat3 {
    let c = from.dot(to);
    if c > 1.0 - 1e-12 {
        return DMat3::IDENTITY;
    }
    if c < -1.0 + 1e-12 {
        let axis = if from.x.abs() < 0.9 { from.cross(DVec3::X) } else { from.cross(DVec3::Y) }.normalize();
        return DMat3::from_axis_angle(axis, std::f64::consts::PI);
    }
    let axis = from.cross(to).normalize();
    DMat3::from_axis_angle(axis, c.clamp(-1.0, 1.0).acos())
}

/// A scan ready for registration.
pub struct Scan {
    /// Where it came from (named in errors).
    pub path: PathBuf,
    /// Vertex positions in the scan's own units and axes.
    pub raw_positions: Vec<Vec3>,
    /// Non-degenerate triangles (polygons fan-triangulated).
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle corner UVs, when the mesh has UVs.
    pub triangle_uvs: Option<Vec<[Vec2; 3]>>,
    /// Triangles dropped because their area is zero.
    pub degenerate_triangles: usize,
    pub boundary_vertex: Vec<bool>,
    /// Per triangle and edge `k` (corner k → k+1): whether the edge is on the boundary.
    pub boundary_edge: Vec<[bool; 3]>,
}

/// For each vertex, the first vertex at the same position ([`facerig_core::mesh::weld_key`]).
fn welded_ids(positions: &[Vec3]) -> Vec<u32> {
    let mut first: HashMap<[u32; 3], u32> = HashMap::with_capacity(positions.len());
    positions.iter().enumerate().map(|(i, &p)| *first.entry(facerig_core::mesh::weld_key(p)).or_insert(i as u32)).collect()
}

impl Scan {
    /// Checks and prepares a mesh read from `path`.
    pub fn from_mesh(mesh: &Mesh, path: &Path) -> Result<Scan, RegisterError> {
        let err = |message: String| RegisterError::Scan { path: path.to_owned(), message };
        if mesh.positions.is_empty() {
            return Err(err("empty mesh: no vertices".into()));
        }
        if mesh.faces.is_empty() {
            return Err(err(format!(
                "{} vertices but no faces: registration needs a surface (a vertex-only PLY must already be in the template's topology)",
                mesh.positions.len()
            )));
        }
        if let Some(i) = mesh.positions.iter().position(|p| !p.is_finite()) {
            return Err(err(format!("vertex {} has a non-finite position {:?}", i + 1, mesh.positions[i])));
        }
        let has_uvs = !mesh.faces.uvs.is_empty() && !mesh.uvs.is_empty();
        let mut triangles = Vec::with_capacity(mesh.faces.len() * 2);
        let mut triangle_uvs = Vec::new();
        let mut degenerate = 0usize;
        for f in 0..mesh.faces.len() {
            let vs = mesh.faces.face(f);
            for (a, &i) in vs.iter().enumerate() {
                if i as usize >= mesh.positions.len() {
                    return Err(err(format!("face {} names vertex {} of {}", f + 1, i + 1, mesh.positions.len())));
                }
                if vs[..a].contains(&i) {
                    return Err(err(format!("face {} is degenerate: it uses vertex {} twice", f + 1, i + 1)));
                }
            }
            let uvs = if has_uvs { Some(mesh.faces.face_uvs(f)) } else { None };
            for k in 1..vs.len() - 1 {
                let t = [vs[0], vs[k], vs[k + 1]];
                let p = t.map(|i| mesh.positions[i as usize].as_dvec3());
                if (p[1] - p[0]).cross(p[2] - p[0]).length() <= 1e-14 * (p[1] - p[0]).length_squared().max(1e-30) {
                    degenerate += 1;
                    continue;
                }
                triangles.push(t);
                if let Some(uv) = uvs {
                    let c = [uv[0], uv[k], uv[k + 1]];
                    if let Some(&bad) = c.iter().find(|&&u| u as usize >= mesh.uvs.len()) {
                        return Err(err(format!("face {} names texture coordinate {} of {}", f + 1, bad + 1, mesh.uvs.len())));
                    }
                    triangle_uvs.push(c.map(|u| mesh.uvs[u as usize]));
                }
            }
        }
        if triangles.is_empty() {
            return Err(err(format!("all {degenerate} triangles have zero area (degenerate faces)")));
        }
        // Corners at one position are one vertex of the surface: exports split vertices
        // at UV seams and normal creases, and some write every triangle with its own
        // three (a soup). Unwelded, every seam is a boundary and the surface falls apart
        // into islands (james as a soup was refused: its pose ambiguous). The triangles
        // name the first vertex at each position; `raw_positions` stays the file's, so
        // landmark vertex ids keep their meaning.
        let first_at = welded_ids(&mesh.positions);
        for t in &mut triangles {
            *t = t.map(|i| first_at[i as usize]);
        }
        // The scan should be mostly sound; a mesh of mostly slivers is not a scan.
        if degenerate * 2 > triangles.len() + degenerate {
            return Err(err(format!(
                "{degenerate} of {} triangles have zero area (degenerate faces): not a usable surface",
                triangles.len() + degenerate
            )));
        }
        let used: Vec<Vec3> = triangles.iter().flatten().map(|&i| mesh.positions[i as usize]).collect();
        check_outliers(&mesh.positions, &triangles).map_err(err)?;
        let (lo, hi) = used.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(a, b), &p| (a.min(p), b.max(p)));
        let size = hi - lo;
        if size.min_element() <= 1e-6 * size.max_element() || size.max_element() <= 0.0 {
            return Err(err(format!("degenerate scan: its bounds are flat ({:?})", size.to_array())));
        }

        // Boundary: edges used by one triangle only.
        let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(triangles.len() * 3 / 2);
        for t in &triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let mut boundary_vertex = vec![false; mesh.positions.len()];
        let boundary_edge: Vec<[bool; 3]> = triangles
            .iter()
            .map(|t| {
                std::array::from_fn(|k| {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    let on = edges[&(a.min(b), a.max(b))] == 1;
                    if on {
                        boundary_vertex[a as usize] = true;
                        boundary_vertex[b as usize] = true;
                    }
                    on
                })
            })
            .collect();
        Ok(Scan {
            path: path.to_owned(),
            raw_positions: mesh.positions.clone(),
            triangles,
            triangle_uvs: has_uvs.then_some(triangle_uvs),
            degenerate_triangles: degenerate,
            boundary_vertex,
            boundary_edge,
        })
    }

    /// Bounds of the vertices the triangles use.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.triangles
            .iter()
            .flatten()
            .map(|&i| self.raw_positions[i as usize])
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(a, b), p| (a.min(p), b.max(p)))
    }

    /// The largest side of the box between the 0.5th and 99.5th percentiles of the used
    /// vertices per axis: the scan's size, deaf to a few stray points.
    pub fn robust_extent(&self) -> f64 {
        let mut used: Vec<u32> = self.triangles.iter().flatten().copied().collect();
        used.sort_unstable();
        used.dedup();
        (0..3)
            .map(|a| {
                let mut v: Vec<f32> = used.iter().map(|&i| self.raw_positions[i as usize][a]).collect();
                let (lo_at, hi_at) = (v.len() / 200, v.len() - 1 - v.len() / 200);
                let lo = *v.select_nth_unstable_by(lo_at, f32::total_cmp).1;
                let hi = *v.select_nth_unstable_by(hi_at, f32::total_cmp).1;
                (hi - lo) as f64
            })
            .fold(0.0, f64::max)
    }

    /// Area-weighted centroid of the surface in raw coordinates.
    pub fn centroid(&self) -> DVec3 {
        let (mut sum, mut area) = (DVec3::ZERO, 0.0);
        for t in &self.triangles {
            let p = t.map(|i| self.raw_positions[i as usize].as_dvec3());
            let a = (p[1] - p[0]).cross(p[2] - p[0]).length();
            sum += a * (p[0] + p[1] + p[2]) / 3.0;
            area += a;
        }
        sum / area
    }

    /// Area-weighted vertex normals of `positions` (the scan's vertices in some frame).
    pub fn vertex_normals(&self, positions: &[Vec3]) -> Vec<Vec3> {
        area_weighted_normals(&self.triangles, positions, positions.len())
    }

    /// Whether a closest point on triangle `t` at `feature` lies on the scan's boundary.
    pub fn on_boundary(&self, t: u32, feature: crate::bvh::Feature) -> bool {
        match feature {
            crate::bvh::Feature::Face => false,
            crate::bvh::Feature::Edge(k) => self.boundary_edge[t as usize][k as usize],
            crate::bvh::Feature::Vertex(k) => self.boundary_vertex[self.triangles[t as usize][k as usize] as usize],
        }
    }
}

/// Area-weighted normals of `count` vertices over `triangles` (vertices no triangle uses
/// get zero).
pub fn area_weighted_normals(triangles: &[[u32; 3]], positions: &[Vec3], count: usize) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; count];
    for t in triangles {
        let p = t.map(|i| positions[i as usize]);
        let f = (p[1] - p[0]).cross(p[2] - p[0]);
        for &i in t {
            n[i as usize] += f;
        }
    }
    n.iter().map(|v| v.normalize_or_zero()).collect()
}

/// How much farther than the median used vertex from the scan's median point a vertex
/// may lie: a head with shoulders reaches ≈ 3×, a stray point from a bad export 100×+.
pub const OUTLIER_FACTOR: f32 = 25.0;

/// Refuses a scan with a stray vertex far from the rest (named, 1-based like OBJ).
fn check_outliers(positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<(), String> {
    let mut used: Vec<u32> = triangles.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    let median = |mut v: Vec<f32>| -> f32 {
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    let c = Vec3::new(
        median(used.iter().map(|&i| positions[i as usize].x).collect()),
        median(used.iter().map(|&i| positions[i as usize].y).collect()),
        median(used.iter().map(|&i| positions[i as usize].z).collect()),
    );
    let d: Vec<f32> = used.iter().map(|&i| positions[i as usize].distance(c)).collect();
    let typical = median(d.clone());
    if typical <= 0.0 {
        return Ok(()); // the flat-bounds check names this case
    }
    let (k, far) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(k, &x)| (k, x)).unwrap();
    if far > OUTLIER_FACTOR * typical {
        let i = used[k] as usize;
        let count = d.iter().filter(|&&x| x > OUTLIER_FACTOR * typical).count();
        return Err(format!(
            "vertex {} at {:?} lies {:.0}× farther from the scan's centre than its median vertex ({count} such stray vertices): an export error or a stray point; remove it",
            i + 1,
            positions[i].to_array(),
            far / typical
        ));
    }
    Ok(())
}
