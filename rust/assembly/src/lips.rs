//! Keeping the lips off the teeth. The face's shapes come from the blendshape method
//! (template deltas on another face, deformation transfer, the networks); the teeth come
//! from the jaw motion assembly fits to them. Where a shape's lips end up deeper around
//! the teeth than the template's own lips at the same shape, the lips are pushed off:
//! nothing else in the rig separates them (UsdSkel has no collision).
//!
//! For each shape at weight 1, every tooth vertex inside the lips' flesh deeper than the
//! template allows there (the same tooth vertex's depth in the template's own rig at the
//! same shape, at least [`crate::checks::PENETRATION_TOL_MM`]) is a contact: the closest
//! point on the lip patch, two ways out for the lip (the tooth's outward normal; back
//! along the lip's motion relative to the tooth) and the excess depth plus
//! [`CLEARANCE_CM`]. Every lip-patch vertex (Face and MouthSocket, so the lip moves as a
//! slab, outer skin and inner lining together) moves along the contacts' ways out by the
//! largest `excess · exp(−(r / σ)²)` over the contacts at distance `r`, σ = [`SIGMA_CM`].
//! A contact near the outer skin (a tooth almost through) leaves a smaller depth to the
//! inner lining after one pass, so a few passes are run, each re-measured, each keeping
//! the way out that lowered the excess more. Where contacts are left and the teeth's own
//! motion put them there (a jaw shape whose fitted teeth motion goes farther than the
//! lips: the networks' `jawLeft` and `mouthRight`), the teeth, gums and tongue keep only
//! a share of the shape's motion, searched together with the push
//! ([`Checker::clear_teeth`] reports it as `teeth_motion`); where what is left is teeth in
//! the mouth's lining (assembly's own part, carried with the lips: a network's
//! `mouthRight` can sweep it over the canines), the lining keeps a share of its motion
//! around those contacts (`lining_motion`). On the template's own rig there is no excess,
//! so its shapes are left exactly as they are.

use crate::blink::{add_offsets, posed};
use crate::checks::{depth_inside, Checker, GRID_CELL_CM, PENETRATION_TOL_MM, QUERY_RADIUS_CM};
use crate::surface::Answers;
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::Vec3;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// How far past the allowed depth the lips are moved (cm).
const CLEARANCE_CM: f32 = 0.005;
/// Falloff radius of one contact's push over the lip (cm): about a lip's half-height,
/// so the lip moves as a smooth piece, not a dent per tooth vertex.
const SIGMA_CM: f32 = 0.3;
const PASSES: usize = 6;
/// Depths within this of the allowed one are not an excess (cm): the subject's teeth are
/// placed by a fit, so the template's own rig assembled comes back within µm, not bit for bit.
const SLACK_CM: f32 = 0.002;
/// No lip vertex is moved farther than this (cm): a larger excess is a lip the method
/// rolled over the teeth, or a jaw opened past the chin, which a push cannot undo
/// (moving the mouth's lining farther measured worse: docs/assembly.md).
const MAX_PUSH_CM: f32 = 0.3;
/// A jaw share that leaves contacts is taken only if it leaves less than this share of
/// the summed excess.
const SHARE_GAIN: f32 = 0.75;
/// A shape that takes a combination's push may alone sink the lips this much deeper than
/// allowed (cm), if it did not already: a fifth of a millimetre, against the checks'
/// 2.5 mm margin.
const SHAPE_ALONE_TOL_CM: f32 = 0.02;
/// A combination's push goes only into a shape at least this weight in it.
const MIN_COMBINATION_WEIGHT: f32 = 0.3;
/// The jaw's share of a shape's motion is searched on this many steps of [0, 1].
const JAW_SHARE_STEPS: usize = 10;
/// The mouth's lining takes a lining share fully this far from the lips (cm; a Gaussian
/// falloff from the lip seam, so the lining stays on the lips it hangs from).
pub(crate) const LINING_SIGMA_CM: f32 = 0.3;
/// … and around the contacts it is taken at: a Gaussian of this radius (cm).
const LINING_REACH_CM: f32 = 0.5;

/// What each tooth vertex may be in the lips at one pose: the deeper of the template's
/// depth there and the subject's neutral's (the scan's lips are the scan's), and whether
/// it is in them at the neutral at all.
pub(crate) struct Allowed {
    depth: Vec<f32>,
    inside_at_rest: Vec<bool>,
}

impl Allowed {
    fn new(template: &[f32], at_rest: &[f32]) -> Allowed {
        Allowed { depth: template.iter().zip(at_rest).map(|(a, b)| a.max(*b)).collect(), inside_at_rest: at_rest.iter().map(|&d| d > 0.0).collect() }
    }
}

/// A tooth vertex deeper in the lips than allowed: the closest lip point, two ways out
/// for the lip there, and by how much (cm).
struct Contact {
    at: Vec3,
    /// The tooth's outward normal: out through the tooth's nearest face, the shortest
    /// way; for a lip carried past a tooth's middle it is the far face, into the mouth.
    normal: Vec3,
    /// Back along the lip's motion relative to the tooth (the lip's motion at the contact
    /// minus the tooth's): at the neutral the lip was clear, so undoing that motion leads
    /// out whichever face the lip came through. It is the normal where the relative
    /// motion is shorter than the excess (it cannot have made the contact: the teeth's
    /// fit did).
    back: Vec3,
    excess: f32,
    /// How far the tooth moved in the shape (cm).
    tooth_moved: f32,
    /// The lip point is on the mouth's lining (MouthSocket) alone, not the lips' skin.
    lining: bool,
}

/// Which way a pass pushes the lips off a contact.
#[derive(Clone, Copy)]
enum Way {
    ToothNormal,
    BackAlongMotion,
}

impl Contact {
    fn way(&self, way: Way) -> Vec3 {
        match way {
            Way::ToothNormal => self.normal,
            Way::BackAlongMotion => self.back,
        }
    }
}

fn max_excess(c: &[Contact]) -> f32 {
    c.iter().map(|c| c.excess).fold(0.0, f32::max)
}

fn total_excess(c: &[Contact]) -> f32 {
    c.iter().map(|c| c.excess).sum()
}

/// The lips pushed off the teeth at one pose: the offsets given to lip vertices, the
/// contacts left, and the passes that lowered the excess.
struct Push {
    offsets: BTreeMap<u32, Vec3>,
    contacts: Vec<Contact>,
    passes: usize,
}

impl Push {
    fn score(&self) -> f32 {
        total_excess(&self.contacts)
    }
}

/// What keeping one shape's lips off the teeth did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LipClearance {
    pub shape: String,
    /// Tooth vertices deeper in the lips than the template allows, and the largest excess (mm).
    pub points_before: usize,
    pub excess_before_mm: f32,
    pub points_after: usize,
    pub excess_after_mm: f32,
    /// Largest movement given to a lip vertex (mm).
    pub max_push_mm: f32,
    /// Share of the shape's motion the teeth, gums and tongue keep (1: all of it; less
    /// where the pushed lips still could not clear them).
    pub teeth_motion: f32,
    /// Share of its motion the mouth's lining keeps away from the lips (1: all of it;
    /// less where the teeth were left in the lining the shape carried over them).
    pub lining_motion: f32,
    pub passes: usize,
    /// For a FACS combination: the shapes that took the push, `+`-joined (none where
    /// each way would have made a shape alone worse: then nothing changed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub into: Option<String>,
}

/// The depth (cm, 0 when outside) of every tooth vertex inside the lips of a rig, per
/// blendshape at weight 1 and per FACS combination of the checks: measured on the
/// template's own rig, it is what [`Checker::clear_teeth`] and
/// [`Checker::clear_combinations`] allow.
pub struct ToothDepths {
    pub shapes: Vec<Vec<f32>>,
    pub combinations: Vec<Vec<f32>>,
}

/// Each tooth vertex's depth inside the lips (cm, 0 outside) from its closest lip point.
fn depths(answers: &Answers) -> Vec<f32> {
    answers.closest.iter().map(|c| depth_inside(c).unwrap_or(0.0)).collect()
}

/// The rig at blendshape weights `w`.
fn weighted(neutral: &[Vec3], shapes: &[Blendshape], w: &[f32]) -> Vec<Vec3> {
    let mut p = neutral.to_vec();
    for (s, &wi) in shapes.iter().zip(w) {
        if wi != 0.0 {
            s.add_to(&mut p, wi);
        }
    }
    p
}

/// The triangles of a template part, fan-triangulated and oriented so their normals
/// point away from the part's centroid (out of a closed-ish body like the teeth).
pub(crate) fn outward_triangles(template: &Template, part: &str) -> Result<Vec<[u32; 3]>, String> {
    let p = template.part(part).ok_or_else(|| format!("the template has no {part} part"))?;
    let rest = &template.neutral.positions;
    let mut tris = Vec::new();
    for f in p.faces.clone() {
        let c = template.neutral.faces.face(f as usize);
        for k in 1..c.len().saturating_sub(1) {
            tris.push([c[0], c[k], c[k + 1]]);
        }
    }
    if tris.is_empty() {
        return Err(format!("the template's {part} part has no faces"));
    }
    let centroid = p.vertices.clone().map(|v| rest[v as usize]).sum::<Vec3>() / p.vertices.len() as f32;
    let outward: f32 = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| rest[i as usize]);
            (b - a).cross(c - a).dot((a + b + c) / 3.0 - centroid)
        })
        .sum();
    if outward < 0.0 {
        for t in &mut tris {
            t.swap(1, 2);
        }
    }
    Ok(tris)
}

impl Checker {
    /// The depth of every tooth vertex inside the lips at each shape at weight 1 and at
    /// each FACS combination.
    pub fn tooth_depths(&self, neutral: &[Vec3], shapes: &[Blendshape]) -> ToothDepths {
        let rest = self.teeth_in_lips(neutral, None);
        ToothDepths {
            shapes: shapes.par_iter().map(|s| self.depths_from(neutral, &rest, &posed(neutral, s))).collect(),
            combinations: self.combinations(shapes.len()).par_iter().map(|c| self.depths_from(neutral, &rest, &weighted(neutral, shapes, &c.weights))).collect(),
        }
    }

    /// The checks' FACS combinations (the poses after the single shapes).
    fn combinations(&self, shapes: usize) -> &[crate::checks::Pose] {
        &self.poses[shapes.min(self.poses.len())..]
    }

    /// The depth (cm, 0 outside) of every tooth vertex inside the lips at a pose, as its
    /// own neutral.
    pub(crate) fn depths_at(&self, p: &[Vec3]) -> Vec<f32> {
        depths(&self.teeth_in_lips(p, None))
    }

    /// The depth (cm, 0 outside) of every tooth vertex inside the lips at pose `p` of the
    /// rig whose neutral is `neutral` (its teeth's lip points `rest`), as the checks
    /// count it ([`Checker::teeth_depths`]).
    fn depths_from(&self, neutral: &[Vec3], rest: &Answers, p: &[Vec3]) -> Vec<f32> {
        self.teeth_depths(neutral, &rest.closest, p, &self.teeth_in_lips(p, None).closest)
    }

    /// Every tooth vertex's closest point on the lips at pose `p`; given the answers at
    /// another pose (`before`), searched again only where the lips moved near the tooth
    /// or the tooth moved ([`crate::surface::PatchAt::closest_all`]: the same answers).
    pub(crate) fn teeth_in_lips(&self, p: &[Vec3], before: Option<&Answers>) -> Answers {
        let teeth: Vec<Vec3> = self.teeth.iter().map(|&v| p[v as usize]).collect();
        self.lips.at(p, GRID_CELL_CM, QUERY_RADIUS_CM).closest_all(&teeth, QUERY_RADIUS_CM, before)
    }

    /// Pushes each shape's lips off the teeth where they sink deeper than `allowed` (the
    /// template's own depths, [`Checker::tooth_depths`]) and deeper than at the subject's
    /// neutral (the scan's lips are the scan's: a shape is not asked to fix them).
    /// `shapes` must carry their secondary offsets already (the teeth's motion).
    /// Returns what changed, per shape that had any excess.
    pub fn clear_teeth(&self, neutral: &[Vec3], shapes: &mut [Blendshape], allowed: &ToothDepths) -> Vec<LipClearance> {
        let rest = self.teeth_in_lips(neutral, None);
        let at_rest = depths(&rest);
        // A shape that moves neither a lip nor a tooth leaves both at the neutral, whose
        // depths are allowed: it cannot have an excess, so it is not measured.
        let mut mouth = vec![false; neutral.len()];
        for &v in self.lips.vertices.iter().chain(&self.teeth) {
            mouth[v as usize] = true;
        }
        shapes
            .par_iter_mut()
            .zip(allowed.shapes.par_iter())
            .filter(|(shape, _)| shape.indices.iter().any(|&v| mouth[v as usize]))
            .filter_map(|(shape, allowed)| {
                let allowed = Allowed::new(allowed, &at_rest);
                self.clear_shape(neutral, shape, &allowed, &rest)
            })
            .collect()
    }

    /// Keeps the lips off the teeth at the checks' FACS combinations too, after
    /// [`Checker::clear_teeth`] has cleared each shape alone: a combination sums the
    /// cleared shapes, and two shapes that each keep the lips clear can still sink them
    /// together (`jawOpen` with `mouthClose`). The lips are pushed off at the combination,
    /// as for one shape, and the push goes into the combination's shapes (each share
    /// divided by the shape's weight, so the combination gets the push exactly): shared in
    /// proportion to how much each moves the pushed lip vertices, else all of it into one,
    /// the one that moves them most first; never so that a shape alone sinks the lips
    /// deeper than before by more than [`SHAPE_ALONE_TOL_CM`] (if every way would, nothing
    /// changes). Combinations are taken in order, each measured on the shapes as
    /// the ones before left them.
    pub fn clear_combinations(&self, neutral: &[Vec3], shapes: &mut [Blendshape], allowed: &ToothDepths) -> Vec<LipClearance> {
        let rest = self.teeth_in_lips(neutral, None);
        let at_rest = depths(&rest);
        let with_rest = |a: &[f32]| Allowed::new(a, &at_rest);
        let mut out = Vec::new();
        for (pose, allow) in self.combinations(shapes.len()).iter().zip(&allowed.combinations) {
            let allow = with_rest(allow);
            let base = weighted(neutral, shapes, &pose.weights);
            let (contacts, answers) = self.contacts(neutral, &base, &allow, Some(&rest));
            if contacts.is_empty() {
                continue;
            }
            let mut report = LipClearance {
                shape: pose.name.clone(),
                points_before: contacts.len(),
                excess_before_mm: 10.0 * max_excess(&contacts),
                points_after: contacts.len(),
                excess_after_mm: 10.0 * max_excess(&contacts),
                teeth_motion: 1.0,
                lining_motion: 1.0,
                ..Default::default()
            };
            let push = self.push_off(neutral, &base, &allow, (contacts, answers));
            report.passes = push.passes;
            // The combination's shapes, the one that moves the pushed lip vertices most first:
            // the push undoes its motion there.
            let moves_pushed = |k: usize, w: f32| -> f32 {
                let s = &shapes[k];
                w * s.indices.iter().zip(&s.deltas).filter(|(v, _)| push.offsets.contains_key(*v)).map(|(_, d)| d.length()).sum::<f32>()
            };
            let mut candidates: Vec<(usize, f32, f32)> =
                pose.weights.iter().copied().enumerate().filter(|&(_, w)| w >= MIN_COMBINATION_WEIGHT).map(|(k, w)| (k, w, moves_pushed(k, w))).collect();
            candidates.sort_by(|a, b| b.2.total_cmp(&a.2));
            if push.passes > 0 {
                // Shares of the push: first over every shape that moves the pushed vertices,
                // in proportion to how much it moves them; then all of it to one shape, in
                // that order. The first where no receiving shape alone sinks the lips deeper.
                let total: f32 = candidates.iter().map(|c| c.2).sum();
                let mut splits: Vec<Vec<(usize, f32, f32)>> = Vec::new();
                if total > 0.0 {
                    splits.push(candidates.iter().filter(|c| c.2 > 0.0).map(|&(k, w, m)| (k, w, m / total)).collect());
                }
                splits.extend(candidates.iter().map(|&(k, w, _)| vec![(k, w, 1.0)]));
                // Each receiving shape alone as it is now: its largest excess and its teeth's
                // lip points, which a trial (the same shape with the push on some lip
                // vertices) is measured from. Taken once per shape, not once per split.
                let alone: Vec<(usize, std::sync::OnceLock<(f32, Answers)>)> = candidates.iter().map(|c| (c.0, std::sync::OnceLock::new())).collect();
                let alone_now = |k: usize| {
                    alone.iter().find(|a| a.0 == k).expect("a candidate").1.get_or_init(|| {
                        let (contacts, answers) = self.contacts(neutral, &posed(neutral, &shapes[k]), &with_rest(&allowed.shapes[k]), Some(&rest));
                        (max_excess(&contacts), answers)
                    })
                };
                for split in splits {
                    let trials: Vec<(usize, Blendshape)> = split
                        .iter()
                        .map(|&(k, w, share)| {
                            let mut trial = shapes[k].clone();
                            add_offsets(&mut trial, push.offsets.iter().map(|(&v, &d)| (v, d * (share / w))));
                            (k, trial)
                        })
                        .collect();
                    let keeps_clear = trials.par_iter().all(|(k, trial)| {
                        let (before, answers) = alone_now(*k);
                        let after = self.contacts(neutral, &posed(neutral, trial), &with_rest(&allowed.shapes[*k]), Some(answers)).0;
                        max_excess(&after) <= before.max(SHAPE_ALONE_TOL_CM)
                    });
                    if keeps_clear {
                        report.into = Some(trials.iter().map(|(k, _)| shapes[*k].name.clone()).collect::<Vec<_>>().join("+"));
                        report.max_push_mm = 10.0 * push.offsets.values().map(|d| d.length()).fold(0.0, f32::max);
                        (report.points_after, report.excess_after_mm) = (push.contacts.len(), 10.0 * max_excess(&push.contacts));
                        for (k, trial) in trials {
                            shapes[k] = trial;
                        }
                        break;
                    }
                }
            }
            out.push(report);
        }
        out
    }

    fn clear_shape(&self, neutral: &[Vec3], shape: &mut Blendshape, allowed: &Allowed, rest: &Answers) -> Option<LipClearance> {
        let base = posed(neutral, shape);
        let (contacts, answers) = self.contacts(neutral, &base, allowed, Some(rest));
        if contacts.is_empty() {
            return None;
        }
        let mut out = LipClearance {
            shape: shape.name.clone(),
            points_before: contacts.len(),
            excess_before_mm: 10.0 * max_excess(&contacts),
            ..Default::default()
        };
        let mut best = (1.0, self.push_off(neutral, &base, allowed, (contacts, answers.clone())));
        // Where the lips, pushed as far as they go, still meet the teeth, the teeth went
        // farther than the face: the shape's jaw motion fitted from the skin (a network's
        // `jawLeft` or `mouthRight` slides the chin less than the template's) carries the
        // teeth past the lips. The jaw's parts (teeth, gums, tongue) then keep only a
        // share of the shape's offsets on them: the largest share on a grid of tenths
        // whose pushed lips clear them, else the one that leaves the least excess (if
        // clearly less). The lips are pushed again for each share, as a shorter jaw
        // motion meets them elsewhere (pushing first and shortening after left more).
        let on_jaw: Vec<bool> = shape.indices.iter().map(|v| self.jaw_parts.iter().any(|r| r.contains(v))).collect();
        // Only a tooth that moved at least as far as it is too deep can the jaw's motion
        // have carried into the lips (lips rolled over still teeth are not): the search
        // runs where such teeth hold most of the excess left.
        let carried: f32 = best.1.contacts.iter().filter(|c| c.tooth_moved >= c.excess).map(|c| c.excess).sum();
        let carried = carried >= 0.5 * best.1.score();
        if carried && on_jaw.iter().any(|&j| j) {
            for step in (0..JAW_SHARE_STEPS).rev() {
                let share = step as f32 / JAW_SHARE_STEPS as f32;
                let mut p = base.clone();
                for ((&v, d), _) in shape.indices.iter().zip(&shape.deltas).zip(&on_jaw).filter(|(_, &j)| j) {
                    p[v as usize] -= (1.0 - share) * *d;
                }
                let start = self.contacts(neutral, &p, allowed, Some(&answers));
                let trial = self.push_off(neutral, &p, allowed, start);
                let clear = trial.contacts.is_empty();
                // A share that clears is taken; one that does not must lower the excess
                // left clearly, not trade the teeth's motion for a few µm.
                if clear || trial.score() < SHARE_GAIN * best.1.score() {
                    best = (share, trial);
                }
                if clear {
                    break;
                }
            }
        }
        let (share, mut push) = best;
        if share < 1.0 {
            for (d, _) in shape.deltas.iter_mut().zip(&on_jaw).filter(|(_, &j)| j) {
                *d *= share;
            }
        }
        out.teeth_motion = share;
        // Where what is left is mostly the teeth in the mouth's lining (assembly's own
        // part, which follows the lips' motion, and a network's `mouthLeft`/`Right` can
        // sweep it 15 mm over the teeth), the lining keeps only a share of its motion
        // away from the lips: the largest on a grid of tenths that clears the teeth, else
        // the one that leaves clearly less.
        out.lining_motion = 1.0;
        let lining: f32 = push.contacts.iter().filter(|c| c.lining).map(|c| c.excess).sum();
        if !push.contacts.is_empty() && lining >= 0.5 * push.score() {
            let base = posed(neutral, shape);
            // The share applies around the lining's contacts (and not at the lips): the rest
            // of the lining keeps the shape's motion (it must follow the jaw, the cheeks).
            let near: Vec<Vec3> = push.contacts.iter().filter(|c| c.lining).map(|c| c.at).collect();
            let depth: Vec<f32> = shape
                .indices
                .iter()
                .map(|&v| {
                    let w = self.lining_depth[v as usize];
                    if w <= 0.0 {
                        return 0.0;
                    }
                    let x = base[v as usize];
                    let d2 = near.iter().map(|c| x.distance_squared(*c)).fold(f32::INFINITY, f32::min);
                    w * (-d2 / (LINING_REACH_CM * LINING_REACH_CM)).exp()
                })
                .collect();
            let mut chosen: Option<(f32, Push)> = None;
            for step in (0..JAW_SHARE_STEPS).rev() {
                let keep = step as f32 / JAW_SHARE_STEPS as f32;
                let mut p = base.clone();
                for ((&v, d), &w) in shape.indices.iter().zip(&shape.deltas).zip(&depth).filter(|(_, &w)| w > 0.0) {
                    p[v as usize] -= (1.0 - keep) * w * *d;
                }
                let start = self.contacts(neutral, &p, allowed, Some(&answers));
                let trial = self.push_off(neutral, &p, allowed, start);
                let clear = trial.contacts.is_empty();
                let reference = chosen.as_ref().map_or(push.score(), |c| c.1.score());
                if clear || trial.score() < SHARE_GAIN * reference {
                    chosen = Some((keep, trial));
                }
                if clear {
                    break;
                }
            }
            if let Some((keep, trial)) = chosen {
                for (d, &w) in shape.deltas.iter_mut().zip(&depth).filter(|(_, &w)| w > 0.0) {
                    *d *= 1.0 - (1.0 - keep) * w;
                }
                out.lining_motion = keep;
                push = trial;
            }
        }
        out.passes = push.passes;
        (out.points_after, out.excess_after_mm) = (push.contacts.len(), 10.0 * max_excess(&push.contacts));
        if !push.offsets.is_empty() {
            out.max_push_mm = 10.0 * push.offsets.values().map(|d| d.length()).fold(0.0, f32::max);
            add_offsets(shape, push.offsets);
        }
        Some(out)
    }

    /// Pushes the lips of the pose `base` off the teeth, pass by pass, re-measured each time.
    /// `start`: the contacts at `base` and the teeth's lip points they come from; each
    /// pass is measured from the one before (it moved only lip vertices near contacts).
    fn push_off(&self, neutral: &[Vec3], base: &[Vec3], allowed: &Allowed, start: (Vec<Contact>, Answers)) -> Push {
        let (mut contacts, mut answers) = start;
        let at = |pushed: &BTreeMap<u32, Vec3>| {
            let mut p = base.to_vec();
            for (&v, d) in pushed {
                p[v as usize] += *d;
            }
            p
        };
        let mut pushed: BTreeMap<u32, Vec3> = BTreeMap::new();
        let mut passes = 0;
        for pass in 0..PASSES {
            if contacts.is_empty() {
                break;
            }
            // Each pass tries both ways out (the tooth's normal, the lip's motion undone:
            // [`Contact`]) and keeps the one that lowers the excess more; neither is
            // better on every shape (docs/assembly.md).
            let p = at(&pushed);
            let try_way = |way| {
                let trial = self.push_lips(&p, &contacts, &pushed, way);
                let (after, answers) = self.contacts(neutral, &at(&trial), allowed, Some(&answers));
                (total_excess(&after), trial, after, answers)
            };
            // The two ways are independent: side by side (the combinations run one by one).
            let ways = rayon::join(|| try_way(Way::ToothNormal), || try_way(Way::BackAlongMotion));
            let (score, trial, after, measured) = [ways.0, ways.1].into_iter().min_by(|a, b| a.0.total_cmp(&b.0)).expect("two ways");
            // A push that does not lower the total excess (a tooth met from the wrong
            // side, a lip rolled over the teeth) is not taken: the shape keeps the best.
            if score >= total_excess(&contacts) {
                break;
            }
            (pushed, contacts, answers, passes) = (trial, after, measured, pass + 1);
        }
        Push { offsets: pushed, contacts, passes }
    }

    /// The lip offsets after one more pass along `way`: every lip vertex near a contact
    /// moves by the largest of the contacts' Gaussian-weighted excesses, in their
    /// weighted mean direction, never farther than [`MAX_PUSH_CM`] in all.
    fn push_lips(&self, p: &[Vec3], contacts: &[Contact], pushed: &BTreeMap<u32, Vec3>, way: Way) -> BTreeMap<u32, Vec3> {
        let mut trial = pushed.clone();
        for &v in &self.lips.vertices {
            let x = p[v as usize];
            let (mut largest, mut direction) = (0.0f32, Vec3::ZERO);
            for c in contacts {
                let r2 = x.distance_squared(c.at);
                if r2 < 9.0 * SIGMA_CM * SIGMA_CM {
                    let a = (c.excess + CLEARANCE_CM) * (-r2 / (SIGMA_CM * SIGMA_CM)).exp();
                    largest = largest.max(a);
                    direction += a * c.way(way);
                }
            }
            if largest > 1e-6 {
                let d = trial.entry(v).or_insert(Vec3::ZERO);
                *d = (*d + direction.normalize_or_zero() * largest).clamp_length_max(MAX_PUSH_CM);
            }
        }
        trial
    }

    /// Tooth vertices deeper in the lips than allowed, each with the way out for the lip,
    /// and the teeth's closest lip points they come from ([`Checker::teeth_in_lips`],
    /// searched again from `before` where given: a pose that moved the lips only near a
    /// few contacts).
    fn contacts(&self, neutral: &[Vec3], p: &[Vec3], allowed: &Allowed, before: Option<&Answers>) -> (Vec<Contact>, Answers) {
        let answers = self.teeth_in_lips(p, before);
        (self.contacts_of(neutral, p, allowed, &answers), answers)
    }

    fn contacts_of(&self, neutral: &[Vec3], p: &[Vec3], allowed: &Allowed, answers: &Answers) -> Vec<Contact> {
        let tol = PENETRATION_TOL_MM / 10.0;
        let normals = self.teeth_normals(p);
        let first = self.teeth[0];
        let motion = |v: u32| p[v as usize] - neutral[v as usize];
        self.teeth
            .iter()
            .zip(&allowed.depth)
            .zip(&answers.closest)
            .enumerate()
            .filter_map(|(k, ((&v, &allow), c))| {
                let c = (*c)?;
                let excess = -c.signed - allow.max(tol);
                if c.signed >= 0.0 || c.on_boundary || excess <= SLACK_CM {
                    return None;
                }
                // As the checks count it: a tooth clear of the lips at the neutral is in
                // them only where they can have reached it (not a fold's turned sign).
                if !allowed.inside_at_rest[k] && !self.lips_reach(neutral, p, k, Some(c.local)) {
                    return None;
                }
                let lip_motion: Vec3 = c.triangle.iter().zip(c.bary).map(|(&i, w)| w * motion(i)).sum();
                let relative = lip_motion - motion(v);
                let normal = normals[(v - first) as usize];
                let back = if relative.length() >= excess { -relative.normalize() } else { normal };
                let lining = c.triangle.iter().all(|&i| self.lining_depth[i as usize] > 0.0);
                Some(Contact { at: c.point, normal, back, excess, tooth_moved: motion(v).length(), lining })
            })
            .collect()
    }

    /// Area-weighted vertex normals of the teeth at a pose, indexed from the first tooth vertex.
    fn teeth_normals(&self, p: &[Vec3]) -> Vec<Vec3> {
        let first = self.teeth[0];
        let mut n = vec![Vec3::ZERO; self.teeth.len()];
        for t in &self.teeth_triangles {
            let [a, b, c] = t.map(|i| p[i as usize]);
            let f = (b - a).cross(c - a);
            for &i in t {
                if let Some(x) = n.get_mut(i.wrapping_sub(first) as usize) {
                    *x += f;
                }
            }
        }
        n.into_iter().map(|x| x.normalize_or_zero()).collect()
    }
}
