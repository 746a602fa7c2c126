//! The checks a user would otherwise do by eye, as numbers (issue 10): at every
//! blendshape at weight 1 and every FACS expression (facerig_synth's 26),
//!
//! - teeth through the lips: tooth vertices inside the lips' flesh (signed distance to
//!   the lip patch — the Face and MouthSocket triangles around the lip line — below
//!   −[`PENETRATION_TOL_MM`]), their count and the deepest (mm);
//! - eyeballs through the lids: eyeball vertices seen from the front in front of the
//!   lid skin (the Face's forward-facing triangles around the eye opening lie straight
//!   behind them), their count and how far in front (mm), with the eyeballs rotated by
//!   the rig's gaze for the `eyeLook*` weights. Not a distance to the lid surface: the
//!   template tucks the lids' inner rim ~1 mm into the eyeball, hidden, by design;
//! - lid gap at `eyeBlink_L/R`: the largest distance between the upper and the lower
//!   lid margin over the middle of the eye (the eye must close: below
//!   [`LID_GAP_MAX_MM`]);
//! - lash-to-lid distance: how far the lashes' root vertices are from the lid skin;
//! - lid-to-eyeball contact at the neutral: mean signed distance of the lid margins to
//!   the eyeball's sphere (eyes that float in front of the sockets or sink behind them).
//!
//! Each is compared with the template on its generic neutral (the reference).

use crate::parts::{SCLERA, TEETH_LOWER, TEETH_UPPER};
use crate::surface::{Closest, Front, Patch};
use facerig_core::triangle::closest_on_triangle;
use facerig_core::rig::{fit_sphere, gaze_rotations};
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::Vec3;
use rayon::prelude::*;
use std::collections::BTreeSet;

/// A point counts as penetrating when it is this far inside the flesh (mm): below it
/// is contact, which the template itself has (eyeballs resting on the conjunctiva).
pub const PENETRATION_TOL_MM: f32 = 0.1;
/// Penetration may exceed the reference's at the same pose by this much (mm), with this
/// many more points. Calibrated on sampled identities with their own (PCA-consistent)
/// parts and the template's deltas (docs/assembly.md): their lips and lids differ from
/// the template's, so the template's shapes on them already go up to 2.0 mm / 192 teeth
/// points and 3.3 mm / 107 eyeball points beyond the reference.
pub const TEETH_MARGIN_MM: f32 = 2.5;
pub const TEETH_EXTRA_POINTS: usize = 250;
pub const EYE_MARGIN_MM: f32 = 4.0;
pub const EYE_EXTRA_POINTS: usize = 150;
/// The lids must close at `eyeBlink`: the largest gap over the eye (mm).
pub const LID_GAP_MAX_MM: f32 = 0.5;
/// Or, for rigs whose reference does not close either, no more than this above it (mm).
pub const LID_GAP_MARGIN_MM: f32 = 0.25;
/// Lash roots may be this much farther from the lid than in the reference (mm).
pub const LASH_MARGIN_MM: f32 = 0.5;
/// Lid-margin-to-eyeball distance may differ from the reference's by this much (mm)
/// (sampled identities' own eyes: up to 0.78 mm).
pub const CONTACT_MARGIN_MM: f32 = 1.0;
/// Patches: template triangles whose corners are all within this distance of the lip
/// line or the eye opening (cm).
const PATCH_RADIUS_CM: f32 = 1.2;
/// Search radius of the distance queries (cm): deeper than any lid or lip is thick.
pub(crate) const QUERY_RADIUS_CM: f32 = 0.5;
pub(crate) const GRID_CELL_CM: f32 = 0.3;
/// Lash vertices this close to the lid skin at the template's neutral are its roots (cm).
const LASH_ROOT_CM: f32 = 0.1;
/// The middle of the eye, as a fraction of its width, where the lid gap is measured.
const GAP_SPAN: (f32, f32) = (0.15, 0.85);

/// An eyeball's sphere at a pose: the sclera's least-squares centre and its mean radius
/// about it (the eye joints pivot there; the lids rest on it).
pub(crate) struct Eyeball {
    pub(crate) centre: Vec3,
    pub(crate) radius: f32,
}

impl Eyeball {
    /// The sphere fitted to eye `k`'s sclera (None when the fit is degenerate).
    pub(crate) fn fit(p: &[Vec3], k: usize) -> Option<Eyeball> {
        let sclera: Vec<Vec3> = SCLERA[k].clone().map(|i| p[i as usize]).collect();
        fit_sphere(&sclera).map(|centre| Eyeball::about(p, k, centre))
    }

    /// Eye `k`'s sclera as a sphere about a given centre (its mean distance from it).
    pub(crate) fn about(p: &[Vec3], k: usize, centre: Vec3) -> Eyeball {
        let sclera = SCLERA[k].clone();
        let n = sclera.len() as f32;
        Eyeball { centre, radius: sclera.map(|i| p[i as usize].distance(centre)).sum::<f32>() / n }
    }
}

/// An eyeball's surface (the sclera mesh, cornea included) as the template has it, about
/// its sphere's centre: how far the surface is from the centre in each direction, so a
/// point's clearance from an eyeball placed at any centre and scale can be measured
/// against the real surface, not the sphere (the cornea stands ~1 mm proud of it).
#[derive(Clone)]
pub(crate) struct EyeSurface {
    /// The template's sclera sphere.
    pub(crate) centre: Vec3,
    pub(crate) radius: f32,
    /// The surface's distance from the centre on a grid of directions: polar angle from
    /// +Z in [`EXTENT_STEP_DEG`] steps (rows), azimuth about Z from −180° (columns).
    extent: Vec<f32>,
}

/// Direction grid of [`EyeSurface`] (degrees): the sclera's triangles span ~9°.
const EXTENT_STEP_DEG: f32 = 2.0;
const EXTENT_ROWS: usize = 91;
const EXTENT_COLS: usize = 180;

impl EyeSurface {
    fn new(template: &Template, k: usize, part: std::ops::Range<u32>, faces: std::ops::Range<u32>) -> Result<EyeSurface, String> {
        let rest = &template.neutral.positions;
        let ball = Eyeball::fit(rest, k).ok_or("the template's sclera has no sphere")?;
        let sclera = SCLERA[k].clone();
        let mut shell = Vec::new();
        for f in faces {
            let c = template.neutral.faces.face(f as usize);
            if c.iter().all(|v| sclera.contains(v) && part.contains(v)) {
                for j in 1..c.len() - 1 {
                    shell.push([c[0], c[j], c[j + 1]].map(|i| rest[i as usize] - ball.centre));
                }
            }
        }
        if shell.len() < 100 {
            return Err(format!("the template's sclera {k} has only {} triangles", shell.len()));
        }
        let cones: Vec<(Vec3, f32)> = shell.iter().map(cone).collect();
        let extent = (0..EXTENT_ROWS * EXTENT_COLS)
            .into_par_iter()
            .map(|i| {
                let (theta, phi) = ((i / EXTENT_COLS) as f32 * EXTENT_STEP_DEG, -180.0 + (i % EXTENT_COLS) as f32 * EXTENT_STEP_DEG);
                let (st, ct) = theta.to_radians().sin_cos();
                let (sp, cp) = phi.to_radians().sin_cos();
                farthest_crossing(&shell, &cones, Vec3::new(st * cp, st * sp, ct)).unwrap_or(ball.radius)
            })
            .collect();
        Ok(EyeSurface { centre: ball.centre, radius: ball.radius, extent })
    }

    /// Distance from the centre to the template's eyeball surface along `u` (unit), cm
    /// (the cornea in front), interpolated on the direction grid.
    pub(crate) fn extent(&self, u: Vec3) -> f32 {
        let theta = u.z.clamp(-1.0, 1.0).acos().to_degrees() / EXTENT_STEP_DEG;
        let phi = (u.y.atan2(u.x).to_degrees() + 180.0) / EXTENT_STEP_DEG;
        let (r0, fr) = ((theta.floor() as usize).min(EXTENT_ROWS - 2), theta - theta.floor().min((EXTENT_ROWS - 2) as f32));
        let (c0, fc) = (phi.floor() as usize % EXTENT_COLS, phi - phi.floor());
        let c1 = (c0 + 1) % EXTENT_COLS;
        let at = |r: usize, c: usize| self.extent[r * EXTENT_COLS + c];
        let top = at(r0, c0) * (1.0 - fc) + at(r0, c1) * fc;
        let bottom = at(r0 + 1, c0) * (1.0 - fc) + at(r0 + 1, c1) * fc;
        top * (1.0 - fr) + bottom * fr
    }

    /// Clearance of `p` from this eyeball placed at `centre` and scaled by `scale` (cm):
    /// its distance from the centre minus the surface's in that direction (negative
    /// under the surface).
    pub(crate) fn clearance(&self, p: Vec3, centre: Vec3, scale: f32) -> f32 {
        let d = p - centre;
        let r = d.length();
        if r < 1e-6 {
            return -self.radius * scale;
        }
        r - scale * self.extent(d / r)
    }

    /// The point at clearance `c` from the surface (placed at `centre`, `scale`) on the
    /// ray from the centre through `p`.
    pub(crate) fn at_clearance(&self, p: Vec3, centre: Vec3, scale: f32, c: f32) -> Vec3 {
        let u = (p - centre).normalize_or_zero();
        centre + u * (scale * self.extent(u) + c)
    }
}

/// Slack on a triangle's cone (radians): far wider than the crossing test's tolerance
/// (1e-5 of an edge, µrad here), so a ray outside the cone cannot cross the triangle.
const CONE_SLACK_RAD: f32 = 0.01;

/// The cone from the origin holding a triangle: its axis (towards the centroid) and the
/// cosine of its half-angle, widened by [`CONE_SLACK_RAD`]; no cone (cosine −1) for a
/// triangle that spans a quarter turn or more.
fn cone(t: &[Vec3; 3]) -> (Vec3, f32) {
    let axis = ((t[0] + t[1] + t[2]) / 3.0).normalize_or_zero();
    let half = t.iter().map(|p| p.normalize_or_zero().dot(axis).clamp(-1.0, 1.0).acos()).fold(0.0, f32::max) + CONE_SLACK_RAD;
    (axis, if axis == Vec3::ZERO || half >= std::f32::consts::FRAC_PI_2 { -1.0 } else { half.cos() })
}

/// The farthest crossing of the ray from the origin along `u` with the triangles
/// (`cones`: theirs, [`cone`]; a ray outside one misses its triangle, so it is skipped
/// and the crossings found, hence their maximum, are the exhaustive test's).
fn farthest_crossing(shell: &[[Vec3; 3]], cones: &[(Vec3, f32)], u: Vec3) -> Option<f32> {
    let mut best: Option<f32> = None;
    for ([a, b, c], &(axis, cos)) in shell.iter().zip(cones) {
        if u.dot(axis) < cos {
            continue;
        }
        let (e1, e2) = (*b - *a, *c - *a);
        let h = u.cross(e2);
        let det = e1.dot(h);
        if det.abs() < 1e-12 {
            continue;
        }
        let inv = 1.0 / det;
        let s = -*a;
        let bu = s.dot(h) * inv;
        if !(-1e-5..=1.0 + 1e-5).contains(&bu) {
            continue;
        }
        let q = s.cross(e1);
        let bv = u.dot(q) * inv;
        if bv < -1e-5 || bu + bv > 1.0 + 1e-5 {
            continue;
        }
        let t = e2.dot(q) * inv;
        if t > 0.0 && best.is_none_or(|b| t > b) {
            best = Some(t);
        }
    }
    best
}

/// One pose of the check set.
#[derive(Clone, Debug)]
pub struct Pose {
    pub name: String,
    pub weights: Vec<f32>,
}

pub(crate) struct Eye {
    /// Face and EyeSocket triangles around the opening (lash attachment).
    pub(crate) lid: Patch,
    /// The Face's lid skin alone (poke-through seen from the front).
    pub(crate) skin: Patch,
    pub(crate) eyeball: std::ops::Range<u32>,
    /// Face triangles of the upper and the lower lid (template vertex ids).
    pub(crate) upper: Vec<[u32; 3]>,
    pub(crate) lower: Vec<[u32; 3]>,
    /// The eye's corner vertices (least and greatest x of the opening).
    pub(crate) corners: [u32; 2],
    /// Face vertices on the seam with the eye socket (the lids' inner rim).
    pub(crate) margin: Vec<u32>,
    pub(crate) lash_roots: Vec<u32>,
    pub(crate) blink: usize,
    /// The eyeball's surface.
    pub(crate) surface: EyeSurface,
    /// The vertices of `upper` and `lower` (sorted).
    pub(crate) lid_vertices: Vec<u32>,
}

/// Everything the checks precompute from the template.
pub struct Checker {
    pub(crate) names: Vec<String>,
    pub(crate) lips: Patch,
    pub(crate) teeth: Vec<u32>,
    /// The teeth's triangles (template vertex ids), oriented out of the teeth.
    pub(crate) teeth_triangles: Vec<[u32; 3]>,
    /// What the jaw carries rigidly: the teeth, gums and tongue (template vertex ranges).
    pub(crate) jaw_parts: Vec<std::ops::Range<u32>>,
    /// Per vertex: how far into the mouth's lining it is, 0 on the lips and off the
    /// lining, → 1 deep inside it (`1 − exp(−(d / σ)²)`, `d` its distance from the lip
    /// seam at the template's neutral): the share of a lining share that applies there
    /// ([`Checker::clear_teeth`]).
    pub(crate) lining_depth: Vec<f32>,
    pub(crate) eyes: [Eye; 2],
    pub poses: Vec<Pose>,
}

/// Per-pose measurements.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PoseMeasure {
    pub name: String,
    pub teeth_lips_max_mm: f32,
    pub teeth_lips_points: usize,
    pub eyeballs_lids_max_mm: f32,
    pub eyeballs_lids_points: usize,
    pub lash_lid_max_mm: f32,
    pub lash_lid_mean_mm: f32,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Measures {
    pub poses: Vec<PoseMeasure>,
    /// Lid gap at eyeBlink_L, eyeBlink_R (mm).
    pub lid_gap_mm: [f32; 2],
    /// Mean signed lid-margin-to-eyeball-sphere distance at the neutral, left and right (mm).
    pub lid_eyeball_mm: [f32; 2],
}

/// One check's summary against the reference.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckSummary {
    pub value_mm: f32,
    pub reference_mm: f32,
    /// Points (penetration checks: the largest count at one pose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub points: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_points: Option<usize>,
    pub worst_pose: String,
    /// At the worst pose (a failing one where any fails): the value and the reference's
    /// there (mm), and for the penetration checks the points, which a pose is judged by
    /// too.
    pub worst_pose_mm: f32,
    pub worst_pose_reference_mm: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worst_pose_points: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worst_pose_reference_points: Option<usize>,
    /// Poses that fail the threshold.
    pub failing_poses: Vec<String>,
    pub threshold: String,
    pub pass: bool,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct CheckReport {
    pub poses: usize,
    pub teeth_through_lips: CheckSummary,
    pub eyeballs_through_lids: CheckSummary,
    pub lid_gap_at_blink: CheckSummary,
    pub lash_to_lid: CheckSummary,
    pub lid_eyeball_contact: CheckSummary,
    /// Whether the lids close below the absolute bar (< LID_GAP_MAX_MM) at both blinks.
    pub lids_close: bool,
    /// The checks that depend on assembly (all but the lid gap, which the face's own
    /// blendshapes decide) pass.
    pub assembly_pass: bool,
    pub pass: bool,
    pub failed: Vec<&'static str>,
    pub per_pose: Vec<PoseMeasure>,
}

impl Checker {
    pub fn new(template: &Template) -> Result<Checker, String> {
        let rest = &template.neutral.positions;
        let part = |n: &str| template.part(n).ok_or_else(|| format!("the template has no {n} part"));
        let face = part("Face")?;
        let names: Vec<String> = template.blendshapes.iter().map(|b| b.name.clone()).collect();
        let faces = &template.neutral.faces;

        // Seam vertices: Face vertices used by the faces of another part.
        let seam = |other: &str| -> Result<Vec<u32>, String> {
            let p = part(other)?;
            let mut s: BTreeSet<u32> = BTreeSet::new();
            for f in p.faces.clone() {
                s.extend(faces.face(f as usize).iter().copied().filter(|v| face.vertices.contains(v)));
            }
            if s.len() < 8 {
                return Err(format!("the Face has only {} vertices on its seam with {other}", s.len()));
            }
            Ok(s.into_iter().collect())
        };
        // Triangles of the given parts with all corners near the seam, oriented so the
        // Face's normals point forward (+Z, where the face looks).
        let patch = |parts: &[&str], seam: &[u32]| -> Result<Vec<[u32; 3]>, String> {
            let seam_pts: Vec<Vec3> = seam.iter().map(|&i| rest[i as usize]).collect();
            let near = |v: u32| seam_pts.iter().any(|q| rest[v as usize].distance_squared(*q) <= PATCH_RADIUS_CM * PATCH_RADIUS_CM);
            let mut tris = Vec::new();
            for name in parts {
                let p = part(name)?;
                for f in p.faces.clone() {
                    let c = faces.face(f as usize);
                    if c.iter().all(|&v| near(v)) {
                        for k in 1..c.len() - 1 {
                            tris.push([c[0], c[k], c[k + 1]]);
                        }
                    }
                }
            }
            let mut facing = 0.0;
            for t in &tris {
                if t.iter().all(|v| face.vertices.contains(v)) {
                    let [a, b, c] = t.map(|i| rest[i as usize]);
                    facing += (b - a).cross(c - a).z;
                }
            }
            if facing < 0.0 {
                for t in &mut tris {
                    t.swap(1, 2);
                }
            }
            Ok(tris)
        };
        let lip_seam = seam("MouthSocket")?;
        let lips = Patch::new(&patch(&["Face", "MouthSocket"], &lip_seam)?);
        let mut lining_depth = vec![0.0f32; rest.len()];
        for v in part("MouthSocket")?.vertices.clone() {
            let p = rest[v as usize];
            let d = lip_seam.iter().map(|&q| p.distance(rest[q as usize])).fold(f32::INFINITY, f32::min);
            lining_depth[v as usize] = 1.0 - (-(d / crate::lips::LINING_SIGMA_CM).powi(2)).exp();
        }
        let teeth: Vec<u32> = (TEETH_UPPER.start..TEETH_LOWER.end).collect();
        let teeth_triangles = crate::lips::outward_triangles(template, "Teeth")?;
        let jaw_parts = ["Teeth", "GumsTongue"]
            .iter()
            .map(|name| template.part(name).map(|p| p.vertices.clone()).ok_or_else(|| format!("the template has no {name} part")))
            .collect::<Result<Vec<_>, String>>()?;

        let blink = |n: &str| names.iter().position(|x| x == n).ok_or_else(|| format!("the template has no blendshape {n}"));
        let mut eyes = Vec::new();
        for (side, socket, eyeball, lashes) in [
            ("L", "EyeSocketLeft", "EyeballLeft", "EyelashesLeft"),
            ("R", "EyeSocketRight", "EyeballRight", "EyelashesRight"),
        ] {
            let margin = seam(socket)?;
            let lid_tris = patch(&["Face", socket], &margin)?;
            // The eye's corners: the opening's extreme vertices along x; the line between
            // them splits the lid skin into the upper and the lower lid.
            let corner = |pick_max: bool| {
                margin.iter().copied().reduce(|a, b| {
                    let (xa, xb) = (rest[a as usize].x, rest[b as usize].x);
                    if (xb > xa) == pick_max { b } else { a }
                })
            };
            let (c0, c1) = (corner(false).unwrap(), corner(true).unwrap());
            let (l, r) = (rest[c0 as usize], rest[c1 as usize]);
            let upper_vertex = |v: u32| {
                let p = rest[v as usize];
                p.y > l.y + (r.y - l.y) * (p.x - l.x) / (r.x - l.x)
            };
            let face_tris: Vec<[u32; 3]> = lid_tris.iter().copied().filter(|t| t.iter().all(|v| face.vertices.contains(v))).collect();
            let upper: Vec<[u32; 3]> = face_tris.iter().copied().filter(|t| t.iter().all(|&v| upper_vertex(v))).collect();
            let lower: Vec<[u32; 3]> = face_tris.iter().copied().filter(|t| t.iter().all(|&v| !upper_vertex(v))).collect();
            if upper.len() < 3 || lower.len() < 3 {
                return Err(format!("cannot split the lid skin around {socket} into upper and lower lids"));
            }
            let lid = Patch::new(&lid_tris);
            let skin = Patch::new(&face_tris);
            let eb = part(eyeball)?.vertices.clone();
            // Lash roots: lash vertices on the lid skin at the template's neutral.
            let lid_at = lid.at(rest, GRID_CELL_CM, QUERY_RADIUS_CM);
            let lash_roots: Vec<u32> = part(lashes)?
                .vertices
                .clone()
                .filter(|&v| lid_at.closest(rest[v as usize], QUERY_RADIUS_CM).is_some_and(|c| c.distance <= LASH_ROOT_CM))
                .collect();
            drop(lid_at);
            if lash_roots.is_empty() {
                return Err(format!("no {lashes} vertex lies on the lid"));
            }
            let surface = EyeSurface::new(template, eyes.len(), eb.clone(), part(eyeball)?.faces.clone())?;
            let mut lid_vertices: Vec<u32> = upper.iter().chain(&lower).flatten().copied().collect();
            lid_vertices.sort_unstable();
            lid_vertices.dedup();
            eyes.push(Eye { lid, skin, eyeball: eb, upper, lower, corners: [c0, c1], margin, lash_roots, blink: blink(&format!("eyeBlink_{side}"))?, surface, lid_vertices });
        }
        let eyes: [Eye; 2] = eyes.try_into().map_err(|_| "two eyes".to_string())?;

        let mut poses: Vec<Pose> = names
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let mut w = vec![0.0; names.len()];
                w[k] = 1.0;
                Pose { name: n.clone(), weights: w }
            })
            .collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        for e in facerig_synth::facs::expressions(&refs) {
            poses.push(Pose { name: e.name, weights: e.labels.iter().map(|&l| l as f32).collect() });
        }
        Ok(Checker { names, lips, teeth, teeth_triangles, jaw_parts, lining_depth, eyes, poses })
    }

    /// Measures a rig given as a neutral in template vertex order and its blendshapes.
    pub fn measure(&self, neutral: &[Vec3], shapes: &[Blendshape]) -> Measures {
        let balls = [0, 1].map(|k| Eyeball::fit(neutral, k).unwrap_or_else(|| Eyeball::about(neutral, k, Vec3::ZERO)));
        let centres = balls.each_ref().map(|b| b.centre);
        let pose_points = |w: &[f32]| -> Vec<Vec3> {
            let mut p = neutral.to_vec();
            for (s, &wi) in shapes.iter().zip(w) {
                if wi != 0.0 {
                    s.add_to(&mut p, wi);
                }
            }
            // Gaze: the eye joints rotate the eyeballs about their centres (Rig).
            let q = gaze_rotations(&self.names, w, centres);
            for (k, eye) in self.eyes.iter().enumerate() {
                if q[k] != glam::Quat::IDENTITY {
                    for i in eye.eyeball.clone() {
                        let x = &mut p[i as usize];
                        *x = centres[k] + q[k] * (*x - centres[k]);
                    }
                }
            }
            p
        };
        // A pose reads the teeth check off the lips and teeth alone, an eye's checks off
        // its lid, lid skin, eyeball and lash roots: where none of the pose's shapes moves
        // those vertices (and, for an eye, its gaze does not turn the eyeball) they are
        // the neutral's, bit for bit, and so is the measurement, taken once.
        let mut touches = vec![0u8; neutral.len()];
        let (mouth_bit, eye_bit) = (1u8, [2u8, 4u8]);
        for &v in self.lips.vertices.iter().chain(&self.teeth) {
            touches[v as usize] |= mouth_bit;
        }
        for (k, eye) in self.eyes.iter().enumerate() {
            for v in eye.lid.vertices.iter().chain(&eye.skin.vertices).chain(&eye.lash_roots).copied().chain(eye.eyeball.clone()) {
                touches[v as usize] |= eye_bit[k];
            }
        }
        let moves: Vec<u8> = shapes.iter().map(|s| s.indices.iter().fold(0u8, |m, &v| m | touches.get(v as usize).copied().unwrap_or(0))).collect();
        let rest = neutral;
        let rest_answers = self.teeth_in_lips(rest, None);
        let teeth_at = |p: &[Vec3]| -> (f32, usize) { deepest(&self.teeth_depths(rest, &rest_answers.closest, p, &self.teeth_in_lips(p, None).closest)) };
        let rest_teeth = teeth_at(rest);
        let rest_eyes = self.eyes.each_ref().map(|eye| eye_at(eye, rest));
        let poses: Vec<PoseMeasure> = self
            .poses
            .par_iter()
            .map(|pose| {
                let moved = pose.weights.iter().zip(&moves).filter(|(w, _)| **w != 0.0).fold(0u8, |m, (_, &b)| m | b);
                let turned = gaze_rotations(&self.names, &pose.weights, centres).map(|q| q != glam::Quat::IDENTITY);
                let p = (moved != 0 || turned.iter().any(|&t| t)).then(|| pose_points(&pose.weights));
                let p = p.as_deref().unwrap_or(rest);
                let (teeth_max, teeth_n) = if moved & mouth_bit != 0 { teeth_at(p) } else { rest_teeth };
                let mut eye_max: f32 = 0.0;
                let mut eye_n = 0;
                let mut lash_max: f32 = 0.0;
                let mut lash_sum = 0.0;
                let mut lash_n = 0;
                for (k, eye) in self.eyes.iter().enumerate() {
                    let fresh;
                    let m = if moved & eye_bit[k] != 0 || turned[k] {
                        fresh = eye_at(eye, p);
                        &fresh
                    } else {
                        &rest_eyes[k]
                    };
                    eye_max = eye_max.max(m.front_max);
                    eye_n += m.front_points;
                    for &d in &m.lash {
                        lash_max = lash_max.max(d);
                        lash_sum += d;
                        lash_n += 1;
                    }
                }
                PoseMeasure {
                    name: pose.name.clone(),
                    teeth_lips_max_mm: 10.0 * teeth_max,
                    teeth_lips_points: teeth_n,
                    eyeballs_lids_max_mm: 10.0 * eye_max,
                    eyeballs_lids_points: eye_n,
                    lash_lid_max_mm: 10.0 * lash_max,
                    lash_lid_mean_mm: 10.0 * lash_sum / lash_n.max(1) as f32,
                }
            })
            .collect();
        let mut lid_gap_mm = [0.0; 2];
        let mut lid_eyeball_mm = [0.0; 2];
        for (k, eye) in self.eyes.iter().enumerate() {
            let mut w = vec![0.0; self.names.len()];
            w[eye.blink] = 1.0;
            let p = pose_points(&w);
            lid_gap_mm[k] = 10.0 * lid_gap(eye, &p);
            let margin: Vec<f32> = eye.margin.iter().map(|&i| neutral[i as usize].distance(centres[k]) - balls[k].radius).collect();
            lid_eyeball_mm[k] = 10.0 * margin.iter().sum::<f32>() / margin.len() as f32;
        }
        Measures { poses, lid_gap_mm, lid_eyeball_mm }
    }
}

/// One eye's share of a pose's measurement: how far its eyeball pokes in front of the
/// lid skin (cm) and at how many points, and each lash root's distance to the lid (cm;
/// the query radius where detached).
struct EyeMeasure {
    front_max: f32,
    front_points: usize,
    lash: Vec<f32>,
}

fn eye_at(eye: &Eye, p: &[Vec3]) -> EyeMeasure {
    let lid = eye.lid.at(p, GRID_CELL_CM, QUERY_RADIUS_CM);
    let front = Front::new(&eye.skin, p, GRID_CELL_CM / 2.0);
    let mut m = EyeMeasure { front_max: 0.0, front_points: 0, lash: Vec::with_capacity(eye.lash_roots.len()) };
    for i in eye.eyeball.clone() {
        if let Some(d) = front.behind(p[i as usize], QUERY_RADIUS_CM) {
            m.front_max = m.front_max.max(d);
            if d > PENETRATION_TOL_MM / 10.0 {
                m.front_points += 1;
            }
        }
    }
    for &r in &eye.lash_roots {
        // Farther than the query radius counts as the radius: detached.
        m.lash.push(lid.closest(p[r as usize], QUERY_RADIUS_CM).map_or(QUERY_RADIUS_CM, |c| c.distance));
    }
    m
}

impl Checker {
    /// How deep (cm, 0 outside) each tooth vertex is in the lips at pose `p`, from the
    /// closest lip points at `p` and at the neutral `rest`. A tooth that is not inside at
    /// the neutral is inside at the pose only where the lips can have reached it on the
    /// way ([`Checker::lips_reach`]).
    pub(crate) fn teeth_depths(&self, rest: &[Vec3], at_rest: &[Option<Closest>], p: &[Vec3], at_pose: &[Option<Closest>]) -> Vec<f32> {
        at_pose
            .iter()
            .enumerate()
            .map(|(k, c)| match depth_inside(c) {
                Some(d) if depth_inside(&at_rest[k]).is_some() || self.lips_reach(rest, p, k, c.as_ref().map(|c| c.local)) => d,
                _ => 0.0,
            })
            .collect()
    }

    /// Whether the lips can have passed through tooth vertex `tooth` (an index into
    /// `self.teeth`) on the way from the neutral `rest` to the pose `p`. A pose is the
    /// neutral plus offsets, reached along the straight line between them, and a point
    /// of a lip triangle moves (relative to the tooth) no farther than the farthest of
    /// its corners: a triangle whose corners all move less than its distance from the
    /// tooth at the neutral never touches it. Where no triangle can, the tooth is on the
    /// side of the lips it was on at the neutral, whatever the sign at its closest point
    /// says: the lip surface folded over itself at a pose (its interpolated normal turned
    /// over) can make a tooth millimetres inside the mouth read as millimetres inside the
    /// flesh (fran's `mouthPress_L`: 4.5 mm "deep" behind an inner lip that moved 1.6 mm
    /// and was 5 mm clear of it). `first`: a triangle (the patch's local index) to try
    /// first, the pose's closest one, which for a tooth truly in the flesh crossed it.
    pub(crate) fn lips_reach(&self, rest: &[Vec3], p: &[Vec3], tooth: usize, first: Option<u32>) -> bool {
        let t = self.teeth[tooth] as usize;
        let (x, tooth_motion) = (rest[t], p[t] - rest[t]);
        let patch = &self.lips;
        let reaches = |triangle: &[u32; 3]| -> bool {
            let v = triangle.map(|i| patch.vertices[i as usize] as usize);
            let motion = v.iter().map(|&i| (p[i] - rest[i] - tooth_motion).length()).fold(0.0, f32::max);
            let corners = v.map(|i| rest[i]);
            // Every point of the triangle lies within its longest edge of each corner.
            let nearest = corners.iter().map(|c| c.distance(x)).fold(f32::INFINITY, f32::min);
            let span = corners[0].distance(corners[1]).max(corners[1].distance(corners[2])).max(corners[2].distance(corners[0]));
            if motion < nearest - span {
                return false;
            }
            motion >= closest_on_triangle(x, &corners).0.distance(x)
        };
        first.is_some_and(|f| reaches(&patch.triangles[f as usize])) || patch.triangles.iter().any(reaches)
    }
}

/// The deepest of the depths (cm) and how many are deeper than the tolerance.
fn deepest(depths: &[f32]) -> (f32, usize) {
    let tol = PENETRATION_TOL_MM / 10.0;
    (depths.iter().copied().fold(0.0, f32::max), depths.iter().filter(|&&d| d > tol).count())
}

/// How deep (cm) a closest point says its query is inside the flesh; none outside, on
/// the patch's boundary (no meaningful sign) or beyond the query radius.
pub(crate) fn depth_inside(c: &Option<Closest>) -> Option<f32> {
    c.as_ref().filter(|c| c.signed < 0.0 && !c.on_boundary).map(|c| -c.signed)
}

/// The opening between the lids seen from the front (cm): along vertical lines x = x₀
/// over the middle of the eye, the lowest point of the upper lid's skin above the
/// highest point of the lower lid's, the largest such gap (0 where the lids overlap).
fn lid_gap(eye: &Eye, p: &[Vec3]) -> f32 {
    lid_gap_middle(eye, p)
}

/// What the lid-gap check measures (cm): the largest gap over the middle of the eye.
pub(crate) fn lid_gap_middle(eye: &Eye, p: &[Vec3]) -> f32 {
    lid_gap_profile(eye, p, GAP_SPAN, 41).into_iter().fold(0.0, f32::max)
}

/// The gap at `samples` evenly spaced x over `span` (fractions of the corners' span).
fn lid_gap_profile(eye: &Eye, p: &[Vec3], span: (f32, f32), samples: usize) -> Vec<f32> {
    lid_lines(eye, p, span, samples).into_iter().map(|l| l.map_or(0.0, |(u, l)| (u - l).max(0.0))).collect()
}

/// Along `samples` vertical lines x = x₀ evenly spaced over `span` (fractions of the
/// corners' span): the lowest y of the upper lid's skin and the highest of the lower
/// lid's, where both cross the line.
pub(crate) fn lid_lines(eye: &Eye, p: &[Vec3], span: (f32, f32), samples: usize) -> Vec<Option<(f32, f32)>> {
    let (xa, xb) = (p[eye.corners[0] as usize].x, p[eye.corners[1] as usize].x);
    // Extreme y where the triangles cross the plane x = x0.
    let extreme = |tris: &[[u32; 3]], x0: f32, lowest: bool| -> Option<f32> {
        let mut best: Option<f32> = None;
        for t in tris {
            let q = t.map(|i| p[i as usize]);
            for k in 0..3 {
                let (a, b) = (q[k], q[(k + 1) % 3]);
                if (a.x - x0) * (b.x - x0) > 0.0 || a.x == b.x {
                    continue;
                }
                let y = a.y + (b.y - a.y) * (x0 - a.x) / (b.x - a.x);
                best = Some(match best {
                    None => y,
                    Some(v) if lowest => v.min(y),
                    Some(v) => v.max(y),
                });
            }
        }
        best
    };
    (0..samples)
        .map(|s| {
            let t = span.0 + (span.1 - span.0) * s as f32 / (samples - 1).max(1) as f32;
            let x0 = xa + t * (xb - xa);
            match (extreme(&eye.upper, x0, true), extreme(&eye.lower, x0, false)) {
                (Some(u), Some(l)) => Some((u, l)),
                _ => None,
            }
        })
        .collect()
}

impl Checker {
    /// Lid gap (mm) across the whole eye at `eyeBlink` of eye `k` (0 left, 1 right), at
    /// `samples` points from corner to corner: for inspection and docs.
    pub fn blink_profile(&self, neutral: &[Vec3], shapes: &[Blendshape], k: usize, samples: usize) -> Vec<f32> {
        let eye = &self.eyes[k];
        let mut p = neutral.to_vec();
        shapes[eye.blink].add_to(&mut p, 1.0);
        lid_gap_profile(eye, &p, (0.0, 1.0), samples).into_iter().map(|g| 10.0 * g).collect()
    }
}

impl Measures {
    /// The checks against the reference (the template on its generic neutral).
    pub fn compare(&self, reference: &Measures) -> CheckReport {
        let pen = |value: &dyn Fn(&PoseMeasure) -> (f32, usize), what: &str, margin: f32, extra: usize| -> CheckSummary {
            // The worst pose: the largest depth over the reference's, among the failing
            // poses where any fails.
            let mut worst: Option<(bool, f32, &str, f32, usize, f32, usize)> = None;
            let mut failing = Vec::new();
            let mut max_points = 0;
            let mut ref_points = 0;
            for (m, r) in self.poses.iter().zip(&reference.poses) {
                let (v, n) = value(m);
                let (rv, rn) = value(r);
                max_points = max_points.max(n);
                ref_points = ref_points.max(rn);
                let fails = v > rv + margin || n > rn + extra;
                if fails {
                    failing.push(m.name.clone());
                }
                if worst.is_none_or(|w| (fails, v - rv) > (w.0, w.1)) {
                    worst = Some((fails, v - rv, &m.name, v, n, rv, rn));
                }
            }
            let (_, _, worst_pose, wv, wn, wrv, wrn) = worst.unwrap_or((false, 0.0, "", 0.0, 0, 0.0, 0));
            let value_mm = self.poses.iter().map(|m| value(m).0).fold(0.0, f32::max);
            let reference_mm = reference.poses.iter().map(|m| value(m).0).fold(0.0, f32::max);
            CheckSummary {
                value_mm,
                reference_mm,
                points: Some(max_points),
                reference_points: Some(ref_points),
                worst_pose: worst_pose.to_string(),
                worst_pose_mm: wv,
                worst_pose_reference_mm: wrv,
                worst_pose_points: Some(wn),
                worst_pose_reference_points: Some(wrn),
                pass: failing.is_empty(),
                failing_poses: failing,
                threshold: format!(
                    "{what} at every pose: depth ≤ reference + {margin} mm and points (> {PENETRATION_TOL_MM} mm) ≤ reference + {extra}"
                ),
            }
        };
        let teeth = pen(&|m| (m.teeth_lips_max_mm, m.teeth_lips_points), "teeth inside the lips", TEETH_MARGIN_MM, TEETH_EXTRA_POINTS);
        let eyes = pen(&|m| (m.eyeballs_lids_max_mm, m.eyeballs_lids_points), "eyeballs in front of the lid skin", EYE_MARGIN_MM, EYE_EXTRA_POINTS);

        let gap_fail: Vec<String> = ["eyeBlink_L", "eyeBlink_R"]
            .iter()
            .zip(self.lid_gap_mm)
            .zip(reference.lid_gap_mm)
            .filter(|((_, g), r)| !(*g < LID_GAP_MAX_MM || *g <= r + LID_GAP_MARGIN_MM))
            .map(|(x, _)| x)
            .map(|(n, _)| n.to_string())
            .collect();
        let gap_value = self.lid_gap_mm[0].max(self.lid_gap_mm[1]);
        let gap_eye = if self.lid_gap_mm[0] >= self.lid_gap_mm[1] { 0 } else { 1 };
        let gap = CheckSummary {
            value_mm: gap_value,
            reference_mm: reference.lid_gap_mm[0].max(reference.lid_gap_mm[1]),
            points: None,
            reference_points: None,
            worst_pose: ["eyeBlink_L", "eyeBlink_R"][gap_eye].into(),
            worst_pose_mm: self.lid_gap_mm[gap_eye],
            worst_pose_reference_mm: reference.lid_gap_mm[gap_eye],
            worst_pose_points: None,
            worst_pose_reference_points: None,
            pass: gap_fail.is_empty(),
            failing_poses: gap_fail,
            threshold: format!(
                "largest front-view gap between the lids over the middle {:.0} % of the eye at eyeBlink < {LID_GAP_MAX_MM} mm, or ≤ reference + {LID_GAP_MARGIN_MM} mm",
                100.0 * (GAP_SPAN.1 - GAP_SPAN.0)
            ),
        };

        let mut lash_fail = Vec::new();
        let mut lash_worst = (f32::NEG_INFINITY, String::new(), 0.0, 0.0);
        for (m, r) in self.poses.iter().zip(&reference.poses) {
            let excess = m.lash_lid_max_mm - r.lash_lid_max_mm;
            if excess > lash_worst.0 {
                lash_worst = (excess, m.name.clone(), m.lash_lid_max_mm, r.lash_lid_max_mm);
            }
            if excess > LASH_MARGIN_MM {
                lash_fail.push(m.name.clone());
            }
        }
        let lash = CheckSummary {
            value_mm: self.poses.iter().map(|m| m.lash_lid_max_mm).fold(0.0, f32::max),
            reference_mm: reference.poses.iter().map(|m| m.lash_lid_max_mm).fold(0.0, f32::max),
            points: None,
            reference_points: None,
            worst_pose: lash_worst.1,
            worst_pose_mm: lash_worst.2,
            worst_pose_reference_mm: lash_worst.3,
            worst_pose_points: None,
            worst_pose_reference_points: None,
            pass: lash_fail.is_empty(),
            failing_poses: lash_fail,
            threshold: format!("largest lash-root-to-lid distance ≤ reference + {LASH_MARGIN_MM} mm at every pose"),
        };

        let contact_dev: Vec<f32> = (0..2).map(|k| self.lid_eyeball_mm[k] - reference.lid_eyeball_mm[k]).collect();
        let worst_eye = if contact_dev[0].abs() >= contact_dev[1].abs() { 0 } else { 1 };
        let contact_fail: Vec<String> = (0..2)
            .filter(|&k| contact_dev[k].abs() > CONTACT_MARGIN_MM)
            .map(|k| ["neutral (left eye)", "neutral (right eye)"][k].to_string())
            .collect();
        let contact = CheckSummary {
            value_mm: self.lid_eyeball_mm[worst_eye],
            reference_mm: reference.lid_eyeball_mm[worst_eye],
            points: None,
            reference_points: None,
            worst_pose: ["neutral (left eye)", "neutral (right eye)"][worst_eye].into(),
            worst_pose_mm: self.lid_eyeball_mm[worst_eye],
            worst_pose_reference_mm: reference.lid_eyeball_mm[worst_eye],
            worst_pose_points: None,
            worst_pose_reference_points: None,
            pass: contact_fail.is_empty(),
            failing_poses: contact_fail,
            threshold: format!("mean lid-margin-to-eyeball distance at the neutral within ±{CONTACT_MARGIN_MM} mm of the reference"),
        };

        let mut failed = Vec::new();
        for (name, c) in [
            ("teeth_through_lips", &teeth),
            ("eyeballs_through_lids", &eyes),
            ("lid_gap_at_blink", &gap),
            ("lash_to_lid", &lash),
            ("lid_eyeball_contact", &contact),
        ] {
            if !c.pass {
                failed.push(name);
            }
        }
        let assembly_pass = teeth.pass && eyes.pass && lash.pass && contact.pass;
        let lids_close = self.lid_gap_mm.iter().all(|g| *g < LID_GAP_MAX_MM);
        CheckReport {
            lids_close,
            assembly_pass,
            poses: self.poses.len(),
            teeth_through_lips: teeth,
            eyeballs_through_lids: eyes,
            lid_gap_at_blink: gap,
            lash_to_lid: lash,
            lid_eyeball_contact: contact,
            pass: failed.is_empty(),
            failed,
            per_pose: self.poses.clone(),
        }
    }
}
