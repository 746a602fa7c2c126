//! The lashes out of the pupil's line of sight (docs/assembly.md, "Lashes off the pupil").
//!
//! The template's lash cards leave the lid margin forward and down (~40° below the
//! horizontal over their first millimetre, 1.5–2 mm below the root at their lowest) and
//! curl up to the tip; on the template's lid, 3.7 mm above the pupil's centre, they stay
//! 2.6 mm above it. The identity PCA turns a subject's whole eye region with its eyeball
//! (up to ~6° of pitch on sampled identities), and assembly sets the eyeball back to
//! look straight ahead (docs/assembly.md, "Fit to the neutral"), which brings the pupil
//! up towards the lid; the lids are the scan's and the lashes stay on them, so on a lid
//! that rests low (the default rig's right eye: 1.45 mm above the pupil's centre) the
//! drooping lashes hang across the pupil and a front view sees lashes, not the iris.
//!
//! Real upper lashes curve up and out, away from the eye's opening, the lower ones down.
//! So, at the neutral, each lash strand (one column of a lash card, root to tip) is
//! turned about its root, around the lash line's tangent there, up for the upper lid and
//! down for the lower, by the least angle that leaves none of its vertices in front of
//! the pupil's opening (the hole in the iris mesh, as the front view sees it). The turns
//! spread along the lash line with a Gaussian falloff (the largest of the neighbours'
//! turns, weighted), so the lash line lifts as one curl rather than strand by strand.
//! Lashes that are clear of the pupil (the template's own, every eye whose lid rests as
//! high as the template's) are not touched, bit for bit. The roots stay where they are,
//! so the lashes stay on the lid; the blendshapes' lash offsets are the drive's, applied
//! to the turned lashes.

use crate::checks::{Eye, GRID_CELL_CM, QUERY_RADIUS_CM};
use crate::parts::SCLERA;
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::{Quat, Vec2, Vec3};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::ops::Range;

/// UV radius (about the iris disc's centre, (0.5, 0.5)) inside which the iris vertices
/// are the pupil's rim (`facerig_core::eyes`: the rim at 0.05–0.10).
const PUPIL_RIM_RHO: f32 = 0.12;
/// Columns of a lash card are runs of u separated by more than this.
const COLUMN_GAP_UV: f32 = 0.005;
/// Turns are searched in steps of this (degrees) up to [`MAX_TURN_DEG`]; a strand that is
/// still in front of the pupil there keeps the largest turn.
const TURN_STEP_DEG: f32 = 0.25;
pub const MAX_TURN_DEG: f32 = 45.0;
/// A strand's turn reaches its neighbours along the lash line with this falloff (cm,
/// between roots): the middle of a lid is ~2.5 cm long, a pupil 0.3 cm across.
const TURN_SPREAD_CM: f32 = 0.3;

/// One column of a lash card, root (on the lid) first.
struct Strand {
    vertices: Vec<u32>,
    upper: bool,
}

/// One eye's lash strands and the vertices of its pupil's rim.
pub(crate) struct EyeLashes {
    strands: Vec<Strand>,
    pupil_rim: Vec<u32>,
}

/// What lifting one eye's lashes did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LashLift {
    /// The pupil's opening as the front view sees it: its radius (mm) and how far the
    /// closest lash vertex was from its centre (mm), before and after.
    pub pupil_radius_mm: f32,
    pub closest_before_mm: f32,
    pub closest_after_mm: f32,
    /// Strands turned (of all), and the largest turn (degrees).
    pub strands_turned: usize,
    pub strands: usize,
    pub largest_turn_deg: f32,
}

/// A lash root follows its lid point only where the drive left it this far off (cm): the
/// drive carries the lashes with the skin near them and is exact within µm on the
/// template's own rig.
const FOLLOW_TOL_CM: f32 = 0.005;

/// What keeping one eye's lash roots on the lid at every shape did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LashFollow {
    /// Strands held (their root has a lid point at the neutral), of all.
    pub strands_on_lid: usize,
    pub strands: usize,
    /// Shapes where a strand was moved, and the largest move (mm) with its shape.
    pub shapes_changed: usize,
    pub largest_move_mm: f32,
    pub largest_move_shape: String,
}

/// The texture coordinate of each vertex of `faces` (its first corner's).
fn vertex_uvs(template: &Template, faces: Range<u32>) -> HashMap<u32, Vec2> {
    let mesh = &template.neutral;
    let mut uv = HashMap::new();
    for f in faces.start as usize..faces.end as usize {
        let uvs = mesh.faces.face_uvs(f);
        for (&v, &t) in mesh.faces.face(f).iter().zip(uvs) {
            uv.entry(v).or_insert(mesh.uvs[t as usize]);
        }
    }
    uv
}

impl EyeLashes {
    /// Eye `k`'s strands from the template: the lash part's cards (upper-lid cards at
    /// v > 0.5, `facerig_core::eyes`), each column of equal u a strand, its vertex of
    /// greatest v the root, which must lie on the lid (one of the checks' lash roots).
    pub(crate) fn new(template: &Template, eye: &Eye, k: usize) -> Result<EyeLashes, String> {
        let side = ["Left", "Right"][k];
        let part = |n: String| template.part(&n).ok_or_else(|| format!("the template has no {n} part"));
        let lashes = part(format!("Eyelashes{side}"))?;
        let uv = vertex_uvs(template, lashes.faces.clone());
        if uv.len() != lashes.vertices.len() || template.neutral.faces.uvs.is_empty() {
            return Err(format!("Eyelashes{side}: not every vertex has a texture coordinate"));
        }
        // Cards by v (upper or lower lid, and which of the three), then columns: runs of
        // u within a card (a column's vertices differ by < 1e-4 in u, columns by > 0.02).
        let mut cards: BTreeMap<(bool, u32), Vec<(f32, u32)>> = BTreeMap::new();
        for v in lashes.vertices.clone() {
            let t = uv[&v];
            let card = ((t.y.fract() * 6.0).floor() as u32).min(5);
            cards.entry((t.y > 0.5, card)).or_default().push((t.x, v));
        }
        let mut strands = Vec::new();
        for ((upper, _), mut members) in cards {
            members.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut columns: Vec<Vec<u32>> = Vec::new();
            let mut last = f32::NEG_INFINITY;
            for (u, v) in members {
                if u - last > COLUMN_GAP_UV || columns.is_empty() {
                    columns.push(Vec::new());
                }
                columns.last_mut().expect("a column").push(v);
                last = u;
            }
            for mut vertices in columns {
                vertices.sort_by(|a, b| uv[b].y.total_cmp(&uv[a].y));
                if vertices.len() < 2 {
                    return Err(format!("Eyelashes{side}: a card column of one vertex ({})", vertices[0]));
                }
                if eye.lash_roots.binary_search(&vertices[0]).is_err() {
                    return Err(format!("Eyelashes{side}: a card column's root (vertex {}) is not on the lid", vertices[0]));
                }
                strands.push(Strand { vertices, upper });
            }
        }
        let eyeball = part(format!("Eyeball{side}"))?;
        let euv = vertex_uvs(template, eyeball.faces.clone());
        let sclera = &SCLERA[k];
        let rest = &template.neutral.positions;
        let centre_z = {
            let s: Vec<Vec3> = sclera.clone().map(|i| rest[i as usize]).collect();
            facerig_core::rig::fit_sphere(&s).ok_or_else(|| format!("Eyeball{side}: no sclera sphere"))?.z
        };
        let pupil_rim: Vec<u32> = eyeball
            .vertices
            .clone()
            .filter(|v| !sclera.contains(v))
            .filter(|v| euv.get(v).is_some_and(|t| t.distance(Vec2::splat(0.5)) < PUPIL_RIM_RHO) && rest[*v as usize].z > centre_z)
            .collect();
        if pupil_rim.len() < 8 || strands.is_empty() {
            return Err(format!("Eyeball{side}/Eyelashes{side}: no pupil rim or no lash strands"));
        }
        Ok(EyeLashes { strands, pupil_rim })
    }

    /// The pupil's opening seen from the front: its centre (x, y) and radius (the rim's
    /// nearest vertex to the centre), on `points`.
    fn pupil(&self, points: &[Vec3]) -> (Vec2, f32) {
        let c = self.pupil_rim.iter().map(|&v| points[v as usize].truncate()).sum::<Vec2>() / self.pupil_rim.len() as f32;
        let r = self.pupil_rim.iter().map(|&v| points[v as usize].truncate().distance(c)).fold(f32::INFINITY, f32::min);
        (c, r)
    }

    /// The turn of strand `s` by `deg` about its root around `axis`, lifting (upper) or
    /// lowering (lower) what lies in front of the root.
    fn turn(&self, s: &Strand, axis: Vec3, deg: f32) -> Quat {
        let q = Quat::from_axis_angle(axis, deg.to_radians());
        let lifts = (q * Vec3::Z).y > 0.0;
        if lifts == s.upper { q } else { q.inverse() }
    }

    /// Keeps each strand's root on the lid at every shape, as at the neutral. The drive
    /// carries a lash with the skin near it, so where a shape moves the lid margin far
    /// (a blink that assembly lengthened to close the lids: `crate::blink`) the roots lag
    /// behind it, up to 1.5 mm off the lid at seed 2's right blink. Each of a strand's
    /// vertices on the lid (the checks' lash roots: the root and most often the next one)
    /// is held at its closest lid point of the neutral (a triangle and its barycentric
    /// weights): where a shape moves one otherwise than that point, by more than
    /// [`FOLLOW_TOL_CM`], each moves by its own difference and the rest of the strand by
    /// the last one's, so those vertices move exactly as their lid points and the strand
    /// keeps the drive's shape beyond them. The move is linear in the shape's offsets, so
    /// any mix of shapes keeps them on the lid too: no farther from their lid points than
    /// at the neutral (within the tolerance).
    pub(crate) fn keep_on_lid(&self, eye: &Eye, neutral: &[Vec3], shapes: &mut [Blendshape]) -> LashFollow {
        let lid = eye.lid.at(neutral, GRID_CELL_CM, QUERY_RADIUS_CM);
        // Per strand, its vertices on the lid (the checks' lash roots: the root and, on
        // most cards, the next vertex, within 1 mm of the lid) each with its lid point; a
        // strand whose root has none is left to the drive.
        let held: Vec<(&Strand, Vec<(usize, [u32; 3], [f32; 3])>)> = self
            .strands
            .iter()
            .filter_map(|s| {
                let on: Vec<(usize, [u32; 3], [f32; 3])> = s
                    .vertices
                    .iter()
                    .enumerate()
                    .take_while(|(i, v)| *i == 0 || eye.lash_roots.binary_search(v).is_ok())
                    .map_while(|(i, &v)| lid.closest(neutral[v as usize], QUERY_RADIUS_CM).map(|c| (i, c.triangle, c.bary)))
                    .collect();
                (!on.is_empty()).then_some((s, on))
            })
            .collect();
        let moved: Vec<(f32, bool)> = shapes
            .par_iter_mut()
            .map(|shape| {
                let delta: HashMap<u32, Vec3> = shape.indices.iter().copied().zip(shape.deltas.iter().copied()).collect();
                let at = |v: u32| delta.get(&v).copied().unwrap_or(Vec3::ZERO);
                let mut add = Vec::new();
                let mut largest: f32 = 0.0;
                for (strand, on) in &held {
                    // Each vertex on the lid follows its own lid point; the rest of the
                    // strand moves with the last of them.
                    let lags: Vec<Vec3> = on
                        .iter()
                        .map(|(i, triangle, bary)| triangle.iter().zip(bary).map(|(&v, w)| *w * at(v)).sum::<Vec3>() - at(strand.vertices[*i]))
                        .collect();
                    if lags.iter().all(|l| l.length() <= FOLLOW_TOL_CM) {
                        continue;
                    }
                    largest = lags.iter().map(|l| l.length()).fold(largest, f32::max);
                    let last = *lags.last().expect("a vertex on the lid");
                    add.extend(strand.vertices.iter().enumerate().map(|(i, &v)| (v, lags.get(i).copied().unwrap_or(last))));
                }
                let changed = !add.is_empty();
                if changed {
                    crate::blink::add_offsets(shape, add);
                }
                (largest, changed)
            })
            .collect();
        let (k, largest) = moved.iter().enumerate().map(|(k, m)| (k, m.0)).max_by(|a, b| a.1.total_cmp(&b.1)).unwrap_or((0, 0.0));
        LashFollow {
            strands_on_lid: held.len(),
            strands: self.strands.len(),
            shapes_changed: moved.iter().filter(|m| m.1).count(),
            largest_move_mm: 10.0 * largest,
            largest_move_shape: if largest > 0.0 { shapes[k].name.clone() } else { String::new() },
        }
    }

    /// Turns the strands of `points` out of the pupil's opening (see the module docs).
    pub(crate) fn lift(&self, points: &mut [Vec3]) -> LashLift {
        let (moved, mut report) = self.turns(points);
        for (v, p) in moved {
            points[v as usize] = p;
        }
        report.closest_after_mm = 10.0 * self.closest(points);
        report
    }

    /// The nearest lash vertex (roots aside) to the pupil's centre, front view (cm).
    fn closest(&self, points: &[Vec3]) -> f32 {
        let (pupil, _) = self.pupil(points);
        self.strands.iter().flat_map(|s| &s.vertices[1..]).map(|&v| points[v as usize].truncate().distance(pupil)).fold(f32::INFINITY, f32::min)
    }

    /// The turned strands' new positions, and the report but for `closest_after_mm`.
    fn turns(&self, points: &[Vec3]) -> (Vec<(u32, Vec3)>, LashLift) {
        let (pupil, radius) = self.pupil(points);
        let mut report = LashLift { pupil_radius_mm: 10.0 * radius, closest_before_mm: 10.0 * self.closest(points), strands: self.strands.len(), ..Default::default() };
        // The lash line's tangent at each root: between the neighbouring roots of the
        // same lid (strands of a card are in order of u, which runs along the lid).
        let root = |s: &Strand| points[s.vertices[0] as usize];
        let axes: Vec<Vec3> = (0..self.strands.len())
            .map(|i| {
                let same = |j: usize| self.strands.get(j).filter(|t| t.upper == self.strands[i].upper);
                let a = i.checked_sub(1).and_then(same).map_or(root(&self.strands[i]), root);
                let b = same(i + 1).map_or(root(&self.strands[i]), root);
                (b - a).normalize_or_zero()
            })
            .collect();
        let clear = |s: &Strand, q: Quat| {
            let r = root(s);
            s.vertices[1..].iter().all(|&v| (r + q * (points[v as usize] - r)).truncate().distance(pupil) >= radius)
        };
        let need: Vec<f32> = self
            .strands
            .iter()
            .zip(&axes)
            .map(|(s, &axis)| {
                if axis == Vec3::ZERO {
                    return 0.0;
                }
                let steps = (MAX_TURN_DEG / TURN_STEP_DEG).round() as usize;
                (0..=steps).map(|n| n as f32 * TURN_STEP_DEG).find(|&deg| clear(s, self.turn(s, axis, deg))).unwrap_or(MAX_TURN_DEG)
            })
            .collect();
        let turns: Vec<f32> = self
            .strands
            .iter()
            .map(|s| {
                self.strands
                    .iter()
                    .zip(&need)
                    .filter(|(t, n)| t.upper == s.upper && **n > 0.0)
                    .map(|(t, n)| n * (-(root(s).distance(root(t)) / TURN_SPREAD_CM).powi(2)).exp())
                    .fold(0.0, f32::max)
            })
            .collect();
        let moved: Vec<(u32, Vec3)> = self
            .strands
            .iter()
            .zip(&axes)
            .zip(&turns)
            .filter(|((_, axis), deg)| **deg >= TURN_STEP_DEG && **axis != Vec3::ZERO)
            .flat_map(|((s, &axis), &deg)| {
                let (r, q) = (root(s), self.turn(s, axis, deg));
                s.vertices[1..].iter().map(move |&v| (v, r + q * (points[v as usize] - r))).collect::<Vec<_>>()
            })
            .collect();
        report.strands_turned = self.strands.iter().zip(&axes).zip(&turns).filter(|((_, a), d)| **d >= TURN_STEP_DEG && **a != Vec3::ZERO).count();
        report.largest_turn_deg = turns.iter().copied().filter(|d| *d >= TURN_STEP_DEG).fold(0.0, f32::max);
        (moved, report)
    }
}
