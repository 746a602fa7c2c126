//! Real scans: the eyeballs seated under the scanned lids, the lids resting on them, the
//! parts around the eyes and the lashes on them, and the teeth behind the scanned lips
//! (docs/assembly.md, "Real scans").
//!
//! A scanner does not reconstruct the eyes (it makes a surface across the opening, a pit
//! or a flat sheet, where the cornea and sclera are) nor the inside of closed lips, and a
//! registration pulls the template's lid margins and inner lips onto whatever surface is
//! there. The identity PCA then places eyeballs that poke through the lids, lashes off
//! the lid and teeth that stand in the lips. Per eye:
//!
//! 1. the eyeball keeps the PCA's size (clamped to the model's own spread of it) and its
//!    centre is moved so that the lids rest on it as in the template: where the template's
//!    lid rests on its eyeball (the margin on the eye socket's seam and the rim down to the
//!    lash line, clearance ≤ [`CONTACT_CM`]) at the template's clearance from the
//!    eyeball's surface (least squares), the rest of the lid within [`LID_BAND_CM`] of the
//!    margin not under that surface (one-sided), and a prior towards the PCA's centre
//!    whose spread is the PCA's own skin residual there (where the model explains the
//!    lids, its eyeball stays);
//! 2. what the eyeball's position cannot satisfy is taken by the lids: the resting rim is
//!    moved to the template's clearance, lid skin still under the surface out of it, along
//!    the eyeball's radius, with a Gaussian falloff over the lid; the lid skin in front is
//!    left as scanned;
//! 3. the parts that lie on the eyeball (eye socket, lacrimal fluid, eye blend, eye
//!    occlusion) are put at their template clearance from it, and the lashes on the
//!    (moved) lid: each lash vertex keeps its template offset from its closest lid point,
//!    turned with the lid around it.
//!
//! Mouth: wherever a tooth vertex is inside the lips' flesh at the neutral (the template
//! has none), the teeth, gums and tongue are moved straight back (−Z) by the least
//! distance that clears them; the lips (their corners and contact line) stay as scanned.
//!
//! Each step acts in proportion to a gate on the PCA's skin residual there (the eye's lid
//! band, the lips; 0 below [`GATE_LO_CM`], 1 above [`GATE_HI_CM`]): on a sampled identity
//! (residual ≤ 0.003 mm) and on the synthetic database's neutrals (≤ 0.13 mm) they do
//! nothing at all, and the skin stays the scan's bit for bit.

use crate::checks::{Checker, Eye, EyeSurface, Eyeball, PENETRATION_TOL_MM};
use crate::linalg::{fit_similarity, Similarity};
use crate::parts::SCLERA;
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::{Mat3, Vec3};
use std::ops::Range;
use std::sync::Arc;

/// Face vertices within this distance of the lid margin (template neutral) are the lid
/// that rests on the eyeball (cm): in the template they lie −1.3 … +2 mm from the
/// eyeball's surface up to ~3 mm from the margin; farther out they leave it.
pub const LID_BAND_CM: f32 = 0.5;
/// Lid vertices at most this far from the eyeball's surface in the template rest on it
/// (cm): the margin (−1.3 … −0.7 mm, tucked under it) and the rim down to the lid's lower
/// edge, where the lashes are (+0.5 … +0.8 mm); the lid skin in front lies farther out.
pub const CONTACT_CM: f32 = 0.1;
/// The gate on the PCA's skin residual over an eye's lid band (RMS, cm): nothing is
/// changed below `LO`, everything above `HI`. Sampled identities: ≤ 0.003 mm; the
/// synthetic database's neutrals carry 0.1 mm RMS of smooth registration noise; the
/// real scans 1.1–7 mm.
pub const GATE_LO_CM: f32 = 0.02;
pub const GATE_HI_CM: f32 = 0.05;
/// The prior on the eyeball's centre: spread `sqrt(floor² + residual²)` around the
/// PCA's (cm).
const PRIOR_FLOOR_CM: f32 = 0.005;
/// Spread of the resting rim's clearance about the template's (cm; sampled identities'
/// own margins: mean −0.5 … +0.8 mm per eye).
const CONTACT_SD_CM: f32 = 0.05;
/// Spread of the one-sided lid term (cm): lid skin under the eyeball's surface is pushed
/// out more firmly than the rim is brought to its clearance.
const LID_SD_CM: f32 = 0.02;
/// The eyeball's centre moves at most this far from the PCA's (cm).
const MAX_SHIFT_CM: f32 = 0.5;
/// The eyeball's size stays within this many standard deviations of the model's own
/// spread of it (the identity modes' sclera radius).
const SCALE_SPREAD_SD: f32 = 3.0;
/// Falloff of a lid correction over the lid (cm), and the passes it takes.
const EDIT_SIGMA_CM: f32 = 0.1;
const EDIT_PASSES: usize = 8;
/// A correction smaller than this is not made (cm).
const EDIT_MIN_CM: f32 = 0.002;
/// Lash vertices turn with the lid vertices within this distance of their attachment (cm).
const LASH_RING_CM: f32 = 0.3;
/// The teeth are moved back at most this far (cm), in steps of `TEETH_STEP_CM`.
const TEETH_MAX_BACK_CM: f32 = 1.0;
const TEETH_STEP_CM: f32 = 0.01;

/// One eye's template geometry for seating.
pub(crate) struct EyeSeat {
    pub(crate) k: usize,
    pub(crate) eyeball: Range<u32>,
    /// The eyeball's surface (the template's, about its sphere's centre).
    pub(crate) surface: EyeSurface,
    /// Face vertices of the lid band, whether each is on the margin, whether it rests on
    /// the eyeball in the template (the margin, and the lid's rim up to its lower edge:
    /// clearance at most [`CONTACT_CM`]), and its clearance from the eyeball's surface in
    /// the template (cm; negative: tucked under it).
    pub(crate) lid: Vec<u32>,
    pub(crate) on_margin: Vec<bool>,
    pub(crate) contact: Vec<bool>,
    pub(crate) lid_clear: Vec<f32>,
    /// Face vertices a lid correction moves, each with the lid vertices (indices into
    /// `lid`) whose correction reaches it and the falloff weight.
    spread: Vec<(u32, Vec<(u32, f32)>)>,
    /// The lashes' attachment to the lid skin.
    lashes: Vec<LashAttachment>,
    /// The parts that lie on the eyeball (eye socket, lacrimal fluid, eye blend, eye
    /// occlusion): each vertex and its clearance from the eyeball's surface in the template.
    on_eyeball: Vec<(u32, f32)>,
}

/// A lash vertex's place on the lid: its closest point on a Face lid triangle (template
/// neutral), the offset from there, and the lid vertices around it that turn it.
struct LashAttachment {
    vertex: u32,
    triangle: [u32; 3],
    bary: [f32; 3],
    offset: Vec3,
    ring: Vec<u32>,
}

impl EyeSeat {
    fn new(template: &Template, eye: &Eye, lashes: Range<u32>, on_eyeball: &[Range<u32>], k: usize) -> Result<EyeSeat, String> {
        let rest = &template.neutral.positions;
        let name = ["EyeballLeft", "EyeballRight"][k];
        let part = template.part(name).ok_or_else(|| format!("the template has no {name} part"))?;
        let face = template.part("Face").ok_or("the template has no Face part")?.vertices.clone();
        let margin_pts: Vec<Vec3> = eye.margin.iter().map(|&i| rest[i as usize]).collect();
        let mut seat = EyeSeat {
            k,
            eyeball: part.vertices.clone(),
            surface: eye.surface.clone(),
            lid: Vec::new(),
            on_margin: Vec::new(),
            contact: Vec::new(),
            lid_clear: Vec::new(),
            spread: Vec::new(),
            lashes: Vec::new(),
            on_eyeball: on_eyeball
                .iter()
                .flat_map(|r| r.clone())
                .map(|v| (v, eye.surface.clearance(rest[v as usize], eye.surface.centre, 1.0)))
                .collect(),
        };
        let reach = LID_BAND_CM + 3.0 * EDIT_SIGMA_CM;
        let mut near = Vec::new();
        for v in face {
            let p = rest[v as usize];
            let d = margin_pts.iter().map(|q| p.distance(*q)).fold(f32::INFINITY, f32::min);
            if d <= LID_BAND_CM {
                seat.lid.push(v);
                let margin = eye.margin.binary_search(&v).is_ok();
                let clear = eye.surface.clearance(p, eye.surface.centre, 1.0);
                seat.on_margin.push(margin);
                seat.contact.push(margin || clear <= CONTACT_CM);
                seat.lid_clear.push(clear);
            }
            if d <= reach {
                near.push(v);
            }
        }
        for v in near {
            let p = rest[v as usize];
            let w: Vec<(u32, f32)> = seat
                .lid
                .iter()
                .enumerate()
                .filter_map(|(i, &x)| {
                    let w = (-(p.distance(rest[x as usize]) / EDIT_SIGMA_CM).powi(2)).exp();
                    (w > 0.01).then_some((i as u32, w))
                })
                .collect();
            if !w.is_empty() {
                seat.spread.push((v, w));
            }
        }
        // Lashes: the closest point on the Face's lid skin (the triangles of the check's
        // front view, which are all Face).
        let tris = &eye.upper.iter().chain(&eye.lower).copied().collect::<Vec<_>>();
        let lid_vertices: Vec<u32> = {
            let mut v: Vec<u32> = tris.iter().flatten().copied().collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        for y in lashes {
            let p = rest[y as usize];
            let mut best: Option<(f32, [u32; 3], [f32; 3], Vec3)> = None;
            for t in tris {
                let (q, bary, _) = facerig_core::triangle::closest_on_triangle(p, &t.map(|i| rest[i as usize]));
                let d = p.distance_squared(q);
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, *t, bary, q));
                }
            }
            let (_, triangle, bary, q) = best.ok_or("no lid skin for the lashes")?;
            let ring: Vec<u32> = lid_vertices.iter().copied().filter(|&x| rest[x as usize].distance(q) <= LASH_RING_CM).collect();
            seat.lashes.push(LashAttachment { vertex: y, triangle, bary, offset: p - q, ring });
        }
        Ok(seat)
    }

    fn clearance(&self, p: Vec3, centre: Vec3, scale: f32) -> f32 {
        self.surface.clearance(p, centre, scale)
    }

    /// What the lids ask of the eyeball at `centre`, per lid vertex (cm, radial, + out):
    /// where the lid rests on the eyeball in the template, back to the template's
    /// clearance either way; the lid skin in front out of the eyeball where it is under
    /// its surface (never in).
    fn needs(&self, skin: &[Vec3], centre: Vec3, scale: f32) -> Vec<f32> {
        self.lid
            .iter()
            .zip(&self.contact)
            .zip(&self.lid_clear)
            .map(|((&v, &contact), &t)| {
                let c = self.clearance(skin[v as usize], centre, scale);
                if contact {
                    scale * t - c
                } else {
                    (-c).max(0.0)
                }
            })
            .collect()
    }

    /// The eyeball's centre that the lids rest on (Gauss–Newton on the resting rim's least
    /// squares, the other lid skin's one-sided term and the prior around `c0`).
    fn fit_centre(&self, skin: &[Vec3], c0: Vec3, scale: f32, prior_sd: f32) -> Vec3 {
        let n_contact = self.contact.iter().filter(|m| **m).count().max(1) as f32;
        let mut d = Vec3::ZERO;
        for _ in 0..40 {
            let c = c0 + d;
            let mut h = Mat3::from_diagonal(Vec3::splat(1.0 / (prior_sd * prior_sd)));
            let mut g = d / (prior_sd * prior_sd);
            for ((&v, &contact), &t) in self.lid.iter().zip(&self.contact).zip(&self.lid_clear) {
                let x = skin[v as usize];
                let u = (x - c).normalize_or_zero();
                let rho = self.clearance(x, c, scale);
                // ∂ρ/∂c ≈ −u (the surface's change of extent with direction neglected).
                let (r, w) = if contact {
                    (rho - scale * t, 1.0 / (n_contact * CONTACT_SD_CM * CONTACT_SD_CM))
                } else if rho < 0.0 {
                    (rho, 1.0 / (n_contact * LID_SD_CM * LID_SD_CM))
                } else {
                    continue;
                };
                let j = -u;
                h += w * Mat3::from_cols(j * j.x, j * j.y, j * j.z);
                g += w * r * j;
            }
            let mut step = -(h.inverse() * g);
            if !step.is_finite() {
                break;
            }
            if step.length() > 0.05 {
                step *= 0.05 / step.length();
            }
            d += step;
            if d.length() > MAX_SHIFT_CM {
                d *= MAX_SHIFT_CM / d.length();
            }
            if step.length() < 1e-5 {
                break;
            }
        }
        c0 + d
    }

    /// Moves the resting rim to its clearance on the eyeball and the other lid skin out of
    /// it, `gate` of the way; returns the largest movement (cm).
    fn correct_lids(&self, skin: &mut [Vec3], centre: Vec3, scale: f32, gate: f32) -> f32 {
        let start: Vec<Vec3> = self.spread.iter().map(|(v, _)| skin[*v as usize]).collect();
        for _ in 0..EDIT_PASSES {
            let need = self.needs(skin, centre, scale);
            if need.iter().all(|n| n.abs() < EDIT_MIN_CM) {
                break;
            }
            let moves: Vec<(u32, Vec3)> = self
                .spread
                .iter()
                .map(|(v, ws)| {
                    let (mut out, mut back) = (0.0f32, 0.0f32);
                    for &(i, w) in ws {
                        let n = need[i as usize];
                        if n.abs() < EDIT_MIN_CM {
                            continue;
                        }
                        out = out.max(n * w);
                        back = back.min(n * w);
                    }
                    let x = skin[*v as usize];
                    (*v, gate * (out + back) * (x - centre).normalize_or_zero())
                })
                .collect();
            for (v, m) in moves {
                skin[v as usize] += m;
            }
        }
        self.spread.iter().zip(&start).map(|((v, _), s)| skin[*v as usize].distance(*s)).fold(0.0, f32::max)
    }

    /// The parts on the eyeball at their template clearance from it (along its radius),
    /// `gate` of the way; returns the largest movement (cm).
    fn onto_eyeball(&self, points: &mut [Vec3], centre: Vec3, scale: f32, gate: f32) -> f32 {
        let mut moved: f32 = 0.0;
        for &(v, t) in &self.on_eyeball {
            let p = &mut points[v as usize];
            let m = gate * (self.surface.at_clearance(*p, centre, scale, scale * t) - *p);
            moved = moved.max(m.length());
            *p += m;
        }
        moved
    }

    /// The lashes on the lid of `points` (their template offsets turned with the lid).
    fn attach_lashes(&self, rest: &[Vec3], points: &mut [Vec3], gate: f32) -> f32 {
        let mut moved: f32 = 0.0;
        for a in &self.lashes {
            let at = |p: &[Vec3]| -> Vec3 { a.triangle.iter().zip(a.bary).map(|(&i, w)| w * p[i as usize]).sum() };
            let from: Vec<Vec3> = a.ring.iter().map(|&i| rest[i as usize]).collect();
            let to: Vec<Vec3> = a.ring.iter().map(|&i| points[i as usize]).collect();
            let turn = fit_similarity(&from, &to, false).map_or(Mat3::IDENTITY, |s| s.rotation);
            let target = at(points) + turn * a.offset;
            let p = &mut points[a.vertex as usize];
            let m = gate * (target - *p);
            moved = moved.max(m.length());
            *p += m;
        }
        moved
    }
}

/// What seating did to one eye.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct EyeSeatReport {
    /// RMS of the PCA's skin residual over the lid band (mm) and the gate it gives.
    pub lid_residual_mm: f32,
    pub gate: f32,
    /// The eyeball's size relative to the template's: the PCA's, the one kept, and the
    /// range it is kept in (the identity modes' spread of it).
    pub scale_pca: f32,
    pub scale: f32,
    pub scale_range: [f32; 2],
    /// The eyeball's centre relative to the PCA's (the fitted identity's sclera, mm).
    pub shift_mm: [f32; 3],
    /// Mean margin clearance minus the template's (mm), at the eyeball as the PCA and the
    /// carried residual place it with the scanned lids, and after seating.
    pub margin_before_mm: f32,
    pub margin_after_mm: f32,
    /// Deepest lid skin under the eyeball's surface beyond the template's (mm), the same two.
    pub lid_inside_before_mm: f32,
    pub lid_inside_after_mm: f32,
    /// Largest movement of a lid vertex, of a vertex of the parts on the eyeball and of a
    /// lash vertex (mm).
    pub lid_moved_mm: f32,
    pub parts_moved_mm: f32,
    pub lashes_moved_mm: f32,
    /// The lashes turned out of the pupil's line of sight ([`crate::lashes`]; every
    /// rig, not only real scans).
    pub lash_lift: crate::lashes::LashLift,
}

/// What seating did to the teeth.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct TeethSeatReport {
    /// RMS of the PCA's skin residual over the lips (mm) and the gate it gives.
    pub lip_residual_mm: f32,
    pub gate: f32,
    /// Tooth vertices inside the lips at the neutral (deeper than the checks'
    /// tolerance) and the deepest (mm), before and after.
    pub points_before: usize,
    pub depth_before_mm: f32,
    pub points_after: usize,
    pub depth_after_mm: f32,
    /// How far the teeth, gums and tongue were moved back (mm).
    pub moved_back_mm: f32,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeatReport {
    pub eyes: Vec<EyeSeatReport>,
    pub teeth: TeethSeatReport,
}

/// The template geometry of both eyes and of the mouth.
pub(crate) struct Seating {
    pub(crate) eyes: [EyeSeat; 2],
    /// Each eye's lash strands and pupil ([`crate::lashes`]).
    lashes: [crate::lashes::EyeLashes; 2],
    /// The checks' template geometry (lips, lids), shared with the checks ([`crate::report`]).
    checker: Arc<Checker>,
    /// What moves back with the teeth: teeth, gums and tongue.
    jaw: Vec<Range<u32>>,
    /// The standard deviation of the eyeball's scale over the identity modes.
    scale_sd: f32,
}

impl Seating {
    pub(crate) fn new(template: &Template, checker: Arc<Checker>) -> Result<Seating, String> {
        let part = |n: &str| template.part(n).map(|p| p.vertices.clone()).ok_or_else(|| format!("the template has no {n} part"));
        let on_eyeball = |side: &str| -> Result<Vec<Range<u32>>, String> {
            ["EyeSocket", "LacrimalFluid", "EyeBlend", "EyeOcclusion"].iter().map(|p| part(&format!("{p}{side}"))).collect()
        };
        let e0 = EyeSeat::new(template, &checker.eyes[0], part("EyelashesLeft")?, &on_eyeball("Left")?, 0)?;
        let e1 = EyeSeat::new(template, &checker.eyes[1], part("EyelashesRight")?, &on_eyeball("Right")?, 1)?;
        // Scale spread: the sclera's mean radius per unit of each identity mode.
        let rest = &template.neutral.positions;
        let mut var = 0.0f32;
        for m in 0..template.identity_count {
            let mode = template.identity_mode(m);
            let r: f32 = [&e0, &e1]
                .iter()
                .map(|e| {
                    let mut p: Vec<Vec3> = SCLERA[e.k].clone().map(|i| rest[i as usize]).collect();
                    for (x, i) in p.iter_mut().zip(SCLERA[e.k].clone()) {
                        *x += mode[i as usize];
                    }
                    let c = facerig_core::rig::fit_sphere(&p).unwrap_or(e.surface.centre);
                    p.iter().map(|x| x.distance(c)).sum::<f32>() / p.len() as f32 / e.surface.radius - 1.0
                })
                .sum::<f32>()
                / 2.0;
            var += r * r;
        }
        let jaw = checker.jaw_parts.clone();
        let lashes = [crate::lashes::EyeLashes::new(template, &checker.eyes[0], 0)?, crate::lashes::EyeLashes::new(template, &checker.eyes[1], 1)?];
        Ok(Seating { eyes: [e0, e1], lashes, checker, jaw, scale_sd: var.sqrt() })
    }

    /// Each eye's lash roots kept on its lid at every shape ([`crate::lashes::EyeLashes::keep_on_lid`]).
    pub(crate) fn keep_lashes_on_lids(&self, neutral: &[Vec3], shapes: &mut [Blendshape]) -> [crate::lashes::LashFollow; 2] {
        [0, 1].map(|k| self.lashes[k].keep_on_lid(&self.checker.eyes[k], neutral, shapes))
    }

    /// The plausible eyeball scales (relative to the template's).
    pub(crate) fn scale_range(&self) -> (f32, f32) {
        (1.0 - SCALE_SPREAD_SD * self.scale_sd, 1.0 + SCALE_SPREAD_SD * self.scale_sd)
    }

    /// Seats eye `k`: its eyeball's placement (from `placed`, where the PCA with the
    /// carried residual put it, towards the seated one by the gate), and the lids
    /// corrected in `skin`. `fitted`: the fitted identity.
    pub(crate) fn seat_eye(&self, k: usize, skin: &mut [Vec3], fitted: &[Vec3], placed: Similarity) -> (Similarity, EyeSeatReport) {
        let e = &self.eyes[k];
        let ball = Eyeball::fit(fitted, k).unwrap_or(Eyeball { centre: e.surface.centre, radius: e.surface.radius });
        let scale_pca = ball.radius / e.surface.radius;
        let (lo, hi) = self.scale_range();
        let scale = scale_pca.clamp(lo, hi);
        let c0 = ball.centre;
        let n = e.lid.len().max(1) as f32;
        let residual = (e.lid.iter().map(|&v| skin[v as usize].distance_squared(fitted[v as usize])).sum::<f32>() / n).sqrt();
        let gate = ((residual - GATE_LO_CM) / (GATE_HI_CM - GATE_LO_CM)).clamp(0.0, 1.0);
        let summary = |skin: &[Vec3], c: Vec3, scale: f32| -> (f32, f32) {
            let need = e.needs(skin, c, scale);
            let margin: Vec<f32> = need.iter().zip(&e.on_margin).filter(|(_, m)| **m).map(|(x, _)| -*x).collect();
            let inside = need.iter().zip(&e.contact).filter(|(_, c)| !**c).map(|(x, _)| *x).fold(0.0, f32::max);
            (10.0 * margin.iter().sum::<f32>() / margin.len().max(1) as f32, 10.0 * inside)
        };
        let placed_centre = placed.apply(e.surface.centre);
        let (margin_before_mm, lid_inside_before_mm) = summary(skin, placed_centre, placed.scale);
        let mut report = EyeSeatReport { lid_residual_mm: 10.0 * residual, gate, scale_pca, scale_range: [lo, hi], margin_before_mm, lid_inside_before_mm, ..Default::default() };
        let placement = if gate > 0.0 {
            let prior = (PRIOR_FLOOR_CM * PRIOR_FLOOR_CM + residual * residual).sqrt();
            let seated = e.fit_centre(skin, c0, scale, prior);
            let centre = placed_centre + gate * (seated - placed_centre);
            let scale = (placed.scale + gate * (scale - placed.scale)).clamp(lo, hi);
            report.lid_moved_mm = 10.0 * e.correct_lids(skin, centre, scale, gate);
            Similarity { scale, rotation: Mat3::IDENTITY, translation: centre - scale * e.surface.centre }
        } else {
            placed
        };
        let centre = placement.apply(e.surface.centre);
        report.scale = placement.scale;
        report.shift_mm = ((centre - c0) * 10.0).to_array();
        (report.margin_after_mm, report.lid_inside_after_mm) = summary(skin, centre, placement.scale);
        (placement, report)
    }

    /// Eye `k`'s parts on its eyeball (at `centre`, `scale`) and its lashes on the lids of
    /// `points`, `gate` of the way: the largest movements (cm).
    pub(crate) fn attach_parts(&self, k: usize, rest: &[Vec3], points: &mut [Vec3], centre: Vec3, scale: f32, gate: f32) -> (f32, f32) {
        if gate <= 0.0 {
            return (0.0, 0.0);
        }
        let e = &self.eyes[k];
        (e.onto_eyeball(points, centre, scale, gate), e.attach_lashes(rest, points, gate))
    }

    /// Eye `k`'s lashes of `points` turned out of its pupil's line of sight.
    pub(crate) fn lift_lashes(&self, k: usize, points: &mut [Vec3]) -> crate::lashes::LashLift {
        self.lashes[k].lift(points)
    }

    /// Moves the teeth, gums and tongue of `points` back until no tooth vertex is inside
    /// the lips at the neutral (`gate` of the way, on the PCA's residual over the lips'
    /// skin in `skin` against `fitted`).
    pub(crate) fn seat_teeth(&self, points: &mut [Vec3], fitted: &[Vec3], skin_end: usize) -> TeethSeatReport {
        let tol = PENETRATION_TOL_MM / 10.0;
        let lips: Vec<u32> = self.checker.lips.vertices.iter().copied().filter(|&v| (v as usize) < skin_end).collect();
        let residual = (lips.iter().map(|&v| points[v as usize].distance_squared(fitted[v as usize])).sum::<f32>() / lips.len().max(1) as f32).sqrt();
        let gate = ((residual - GATE_LO_CM) / (GATE_HI_CM - GATE_LO_CM)).clamp(0.0, 1.0);
        let measure = |p: &[Vec3]| -> (usize, f32) {
            let d = self.checker.depths_at(p);
            (d.iter().filter(|x| **x > tol).count(), d.iter().copied().fold(0.0, f32::max))
        };
        let (n0, d0) = measure(points);
        let mut report = TeethSeatReport { lip_residual_mm: 10.0 * residual, gate, points_before: n0, depth_before_mm: 10.0 * d0, points_after: n0, depth_after_mm: 10.0 * d0, moved_back_mm: 0.0 };
        if n0 == 0 || gate <= 0.0 {
            return report;
        }
        let original: Vec<(usize, Vec3)> = self.jaw.iter().flat_map(|r| r.clone()).map(|i| (i as usize, points[i as usize])).collect();
        let mut best = (n0, d0, 0.0f32);
        let steps = (TEETH_MAX_BACK_CM / TEETH_STEP_CM).round() as usize;
        for s in 1..=steps {
            let back = s as f32 * TEETH_STEP_CM;
            for &(i, p) in &original {
                points[i] = p - Vec3::Z * back;
            }
            let (n, d) = measure(points);
            if (n, d) < (best.0, best.1) {
                best = (n, d, back);
            }
            if n == 0 {
                break;
            }
        }
        let back = gate * best.2;
        for &(i, p) in &original {
            points[i] = p - Vec3::Z * back;
        }
        (report.points_after, report.depth_after_mm) = {
            let (n, d) = measure(points);
            (n, 10.0 * d)
        };
        report.moved_back_mm = 10.0 * back;
        report
    }
}
