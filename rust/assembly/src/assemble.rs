//! Fit to the neutral and drive by the face (docs/design.md#assembly; docs/assembly.md).
//!
//! Neutral: the identity PCA is fitted to the scan's skin (Face + HeadNeck) by ridge
//! least squares, `c = (MᵀM + σ² I)⁻¹ Mᵀ (scan − S₀)`; the secondary parts are taken
//! from the fitted identity `F = S₀ + M c`, plus the skin's fitting residual `scan − F`
//! carried over from the nearest skin vertices with a distance falloff (so lashes and
//! lid-side parts stay on a scan's own lids, which the PCA does not reproduce exactly).
//! Eyeballs and the upper and lower teeth are rigid: the template's part placed by the
//! best similarity onto those target points (Umeyama); the eyeballs by scale and
//! translation only, so they still look straight ahead at rest.
//!
//! Expressions: for blendshape `B_i` and each drive region `r` (left eye, right eye,
//! mouth), weights over the template shapes that move the region (RMS ≥ 0.3 mm there),
//! `w = argmin ‖G_r w − B_i‖² + Σ_j λ_j (G_rᵀG_r)_jj (w_j − δ_ij)²` over the region's face
//! vertices, `G_r` the template's deltas there, λ_i = 0.01 on the shape's own template
//! shape and λ_j = 1 on the others. The prior pulls towards "shape i is template shape
//! i"; the per-column scale makes λ unit-free; the stronger prior on the others keeps a
//! generated shape's small motion elsewhere (personalization, network noise) from
//! swinging, say, the jaw. A shape whose template shape does not move a region keeps the
//! template's secondary motion there (`w = e_i`: the pupil dilations). The region's
//! secondary parts then move by `Σ_j w_j T_j` (template deltas) plus, on the non-rigid
//! parts, the skin's fitting residual `B_i − G w` carried as at the neutral (lashes stay
//! on a lid that moves in a way no combination of template shapes does); rigid parts
//! map the motion by their similarity, and the teeth project it to the best rigid one.

use crate::linalg::{fit_scale_translation, fit_similarity, Similarity};
use facerig_core::linalg::DenseCholesky;
use crate::parts::{bodies, region_of_part, skin_range, Body, Region};
use crate::surface::PointGrid;
use crate::{AssemblyError, Checker};
use facerig_core::template::{Blendshape, DELTA_THRESHOLD_CM};
use facerig_core::Template;
use glam::Vec3;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Arc;

/// Prior standard deviation of the scan's deviation from the PCA model (cm): the ridge
/// weight is its square against unit-variance identity coefficients. 0.5 mm keeps the fit
/// stable on scans with detail the 100 modes cannot express, and is far below the
/// modes' own scale (mean |mode 0| = 3.3 mm), so a PCA identity is recovered to µm.
pub const PCA_RESIDUAL_SD_CM: f64 = 0.05;
/// Skin vertices that carry the residual to a secondary vertex, and the distance over
/// which it fades (a part 1 cm from the nearest skin keeps 1/e of it).
pub const RESIDUAL_NEIGHBOURS: usize = 8;
pub const RESIDUAL_FALLOFF_CM: f32 = 1.0;
/// Relative weight of the drive prior on the shape's own template shape (see the module
/// docs): a personalized shape is pulled towards it by λ/(1 + λ) of their difference, 1 %.
pub const DRIVE_LAMBDA: f64 = 0.01;
/// The prior on the other template shapes is stronger: a generated shape's small motion
/// elsewhere in the region (personalization, or network noise) is explained by other
/// shapes at half strength, so noise on the lips does not swing the jaw and the teeth.
pub const DRIVE_LAMBDA_OTHER: f64 = 1.0;
/// A template shape takes part in a region's fit when its RMS motion over the region's
/// face vertices is at least this (mm); a generated shape whose template shape moves a
/// region less keeps the template's secondary motion there (its motion in the region is
/// personalization noise, not a pose of the region).
pub const ACTIVE_RMS_MM: f64 = 0.3;

/// What assembly precomputes from the template (≈ 0.5 s): the PCA normal matrix on the
/// skin, the residual carriers of every secondary vertex and each drive region's system.
pub struct Assembler {
    vertex_count: usize,
    skin: Range<u32>,
    modes: usize,
    pca_chol: DenseCholesky,
    /// Per secondary vertex (`skin.end..V`): skin vertices and weights (falloff included).
    carriers: Vec<Vec<(u32, f32)>>,
    bodies: Vec<Body>,
    regions: Vec<DriveRegion>,
    /// Drive region of every vertex (`None` on the skin).
    region_of: Vec<Option<usize>>,
    /// The skin vertices that carry residuals (sorted), and each vertex's slot among
    /// them (`u32::MAX` if none).
    carrier_slots: Vec<u32>,
    carrier_slot: Vec<u32>,
    /// Per secondary vertex: whether it belongs to a rigid body (no carried residual).
    in_body: Vec<bool>,
    seating: crate::seat::Seating,
}

struct DriveRegion {
    region: Region,
    face_vertices: Vec<u32>,
    /// `55 × n` template deltas on `face_vertices`, shape-major.
    columns: Vec<Vec3>,
    /// `GᵀG` over the active shapes (row-major, `active.len()²`), the active shapes'
    /// indices, and the diagonal of the full `GᵀG`.
    gram: Vec<f64>,
    active: Vec<usize>,
    diag: Vec<f64>,
}

/// The subject's neutral with its secondary parts assembled.
#[derive(Clone, Debug)]
pub struct NeutralFit {
    pub positions: Vec<Vec3>,
    pub coefficients: Vec<f32>,
    /// Similarity of each rigid body from the template to the subject.
    pub bodies: Vec<(String, Similarity)>,
    pub report: NeutralReport,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct NeutralReport {
    pub identity_modes: usize,
    /// Skin residual of the PCA fit, `scan − F` (mm).
    pub skin_residual_rms_mm: f32,
    pub skin_residual_max_mm: f32,
    /// How far the assembled secondary parts are from the input's (mm): large for a
    /// scan whose secondary parts were not placed for the subject.
    pub secondary_moved_mean_mm: f32,
    pub secondary_moved_max_mm: f32,
    pub bodies: Vec<BodyReport>,
    /// Real scans: the eyeballs under the lids, the lids and lashes on them, the teeth
    /// behind the lips (docs/assembly.md, "Real scans").
    pub seat: crate::seat::SeatReport,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct BodyReport {
    pub name: String,
    pub scale: f32,
    pub rotation_deg: f32,
    pub translation_mm: [f32; 3],
    /// RMS distance between the placed rigid part and the fitted identity's part (mm).
    pub rigid_fit_rms_mm: f32,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct DriveReport {
    pub lambda: f64,
    pub lambda_other: f64,
    pub regions: Vec<RegionInfo>,
    pub shapes: Vec<ShapeDrive>,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct RegionInfo {
    pub name: &'static str,
    pub face_vertices: usize,
    /// Template shapes that move the region (RMS ≥ ACTIVE_RMS_MM) and take part in its fit.
    pub active_shapes: usize,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct ShapeDrive {
    pub name: String,
    /// Per region (order of `DriveReport::regions`): the weight of the shape's own
    /// template shape, and `‖G w − B‖ / ‖B‖` (0 where the shape does not move the region).
    pub own_weight: Vec<f32>,
    pub relative_residual: Vec<f32>,
    /// Points of the secondary parts the shape moves (above the delta threshold).
    pub secondary_points: usize,
}

/// The assembled neutral and blendshapes, what `Rig::build` takes.
#[derive(Clone, Debug)]
pub struct Assembly {
    pub neutral: NeutralFit,
    pub shapes: Vec<Blendshape>,
    pub drive: DriveReport,
}

/// Cell of the skin's point grid for the residual carriers (cm): a few skin vertices a cell.
const NEIGHBOUR_CELL_CM: f32 = 1.0;

impl Assembler {
    pub fn new(template: &Template) -> Result<Assembler, AssemblyError> {
        Self::with_checker(template, Arc::new(Checker::new(template).map_err(AssemblyError::Template)?))
    }

    /// [`Assembler::new`] seating with the checks' own [`Checker`] of the template
    /// (`generate` builds it once for both).
    pub fn with_checker(template: &Template, checker: Arc<Checker>) -> Result<Assembler, AssemblyError> {
        let skin = skin_range(template).map_err(AssemblyError::Template)?;
        let v = template.vertex_count();
        let rest = &template.neutral.positions;
        let s = skin.start as usize..skin.end as usize;

        // PCA normal matrix on the skin.
        let k = template.identity_count;
        if k == 0 {
            return Err(AssemblyError::Template("the template has no identity modes".into()));
        }
        let modes: Vec<&[Vec3]> = (0..k).map(|i| &template.identity_mode(i)[s.clone()]).collect();
        let mut gram = vec![0.0f64; k * k];
        let rows: Vec<Vec<f64>> = (0..k)
            .into_par_iter()
            .map(|a| (0..=a).map(|b| modes[a].iter().zip(modes[b]).map(|(p, q)| p.dot(*q) as f64).sum()).collect())
            .collect();
        for a in 0..k {
            for b in 0..=a {
                gram[a * k + b] = rows[a][b];
                gram[b * k + a] = rows[a][b];
            }
            gram[a * k + a] += PCA_RESIDUAL_SD_CM * PCA_RESIDUAL_SD_CM;
        }
        let pca_chol = DenseCholesky::of(&gram, k).map_err(|e| AssemblyError::Template(format!("identity modes are degenerate on the skin: {e}")))?;

        // Residual carriers: nearest skin vertices of every secondary vertex.
        let skin_pts = &rest[s.clone()];
        let grid = PointGrid::new(skin_pts, NEIGHBOUR_CELL_CM);
        let carriers: Vec<Vec<(u32, f32)>> = (skin.end as usize..v)
            .into_par_iter()
            .map(|y| {
                let p = rest[y];
                let best: Vec<(f32, u32)> =
                    grid.nearest(skin_pts, p, RESIDUAL_NEIGHBOURS).into_iter().map(|(d2, i)| (d2, i + skin.start)).collect();
                let d0 = best[0].0.sqrt();
                let falloff = (-(d0 / RESIDUAL_FALLOFF_CM).powi(2)).exp();
                let w: Vec<f32> = best.iter().map(|b| 1.0 / (b.0.sqrt() + 0.05)).collect();
                let sum: f32 = w.iter().sum();
                best.iter().zip(&w).map(|(b, wi)| (b.1, falloff * wi / sum)).collect()
            })
            .collect();

        // Drive regions.
        let face = template.part("Face").ok_or_else(|| AssemblyError::Template("no Face part".into()))?.vertices.clone();
        let mut region_of = vec![None; v];
        let mut regions = Vec::new();
        let n_shapes = template.blendshapes.len();
        for (ri, region) in Region::ALL.iter().enumerate() {
            let parts: Vec<Range<u32>> = template
                .parts
                .iter()
                .filter(|p| region_of_part(p.name) == Some(*region))
                .map(|p| p.vertices.clone())
                .collect();
            if parts.is_empty() {
                return Err(AssemblyError::Template(format!("no parts for drive region {}", region.name())));
            }
            for p in &parts {
                for y in p.clone() {
                    region_of[y as usize] = Some(ri);
                }
            }
            let part_pts: Vec<Vec3> = parts.iter().flat_map(|p| p.clone()).map(|y| rest[y as usize]).collect();
            // The face vertices within the region's radius of a part point, found through a
            // grid of the part points (the same `≤` on the same squared distances as a pass
            // over all of them, which cost most of the preparation).
            let near = PointGrid::new(&part_pts, 0.5 * region.radius_cm());
            let face_vertices: Vec<u32> = face.clone().into_par_iter().filter(|&x| near.any_within(&part_pts, rest[x as usize], region.radius_cm())).collect();
            let n = face_vertices.len();
            let mut columns = vec![Vec3::ZERO; n_shapes * n];
            let mut slot = vec![u32::MAX; v];
            for (k, &x) in face_vertices.iter().enumerate() {
                slot[x as usize] = k as u32;
            }
            for (j, b) in template.blendshapes.iter().enumerate() {
                for (&i, &d) in b.indices.iter().zip(&b.deltas) {
                    let k = slot[i as usize];
                    if k != u32::MAX {
                        columns[j * n + k as usize] = d;
                    }
                }
            }
            let mut gram = vec![0.0f64; n_shapes * n_shapes];
            for a in 0..n_shapes {
                for b in 0..=a {
                    let s: f64 = (0..n).map(|k| columns[a * n + k].dot(columns[b * n + k]) as f64).sum();
                    gram[a * n_shapes + b] = s;
                    gram[b * n_shapes + a] = s;
                }
            }
            let diag: Vec<f64> = (0..n_shapes).map(|a| gram[a * n_shapes + a]).collect();
            let active: Vec<usize> = (0..n_shapes).filter(|&a| 10.0 * (diag[a] / n.max(1) as f64).sqrt() >= ACTIVE_RMS_MM).collect();
            let na = active.len();
            let sub: Vec<f64> = active.iter().flat_map(|&a| active.iter().map(move |&b| (a, b))).map(|(a, b)| gram[a * n_shapes + b]).collect();
            debug_assert_eq!(sub.len(), na * na);
            regions.push(DriveRegion { region: *region, face_vertices, columns, gram: sub, active, diag });
        }
        let mut carrier_slots: Vec<u32> = carriers.iter().flatten().map(|&(x, _)| x).collect();
        carrier_slots.sort_unstable();
        carrier_slots.dedup();
        let mut carrier_slot = vec![u32::MAX; v];
        for (k, &x) in carrier_slots.iter().enumerate() {
            carrier_slot[x as usize] = k as u32;
        }
        let bodies = bodies();
        let in_body = (skin.end..v as u32).map(|y| bodies.iter().any(|b| b.vertices.contains(&y))).collect();
        let seating = crate::seat::Seating::new(template, checker).map_err(AssemblyError::Template)?;
        Ok(Assembler { vertex_count: v, skin, modes: k, pca_chol, carriers, bodies, regions, region_of, carrier_slots, carrier_slot, in_body, seating })
    }

    /// The skin vertex range a scan must measure (everything else is recomputed).
    pub fn skin(&self) -> Range<u32> {
        self.skin.clone()
    }

    fn check_points(&self, points: &[Vec3], what: &str) -> Result<(), AssemblyError> {
        if points.len() != self.vertex_count {
            return Err(AssemblyError::Input(format!("{what} has {} vertices, the template has {}", points.len(), self.vertex_count)));
        }
        // Only the skin is used, so only its vertices must be finite.
        if let Some(i) = points[..self.skin.end as usize].iter().position(|p| !p.is_finite()) {
            return Err(AssemblyError::Input(format!("{what}: vertex {i} is not finite ({})", points[i])));
        }
        Ok(())
    }

    /// Places the secondary parts for a neutral in template topology; only its skin
    /// (Face and HeadNeck) is read.
    pub fn fit_neutral(&self, template: &Template, scan: &[Vec3]) -> Result<NeutralFit, AssemblyError> {
        self.check_points(scan, "the neutral")?;
        let rest = &template.neutral.positions;
        let s = self.skin.start as usize..self.skin.end as usize;
        let k = self.modes;
        let d: Vec<Vec3> = scan[s.clone()].iter().zip(&rest[s.clone()]).map(|(p, q)| *p - *q).collect();
        let rhs: Vec<f64> = (0..k)
            .into_par_iter()
            .map(|i| template.identity_mode(i)[s.clone()].iter().zip(&d).map(|(m, x)| m.dot(*x) as f64).sum())
            .collect();
        let mut rhs = rhs;
        self.pca_chol.solve(&mut rhs);
        let c: Vec<f32> = rhs.into_iter().map(|x| x as f32).collect();
        let fitted = facerig_core::identity::neutral_from_coefficients(template, &c);

        let residual: Vec<Vec3> = scan[s.clone()].iter().zip(&fitted[s.clone()]).map(|(p, q)| *p - *q).collect();
        let rms = (residual.iter().map(|r| r.length_squared() as f64).sum::<f64>() / residual.len() as f64).sqrt() as f32;
        let max = residual.iter().map(|r| r.length()).fold(0.0, f32::max);

        let mut positions = scan.to_vec();
        let start = self.skin.end as usize;
        let carry = |positions: &mut [Vec3], residual: &[Vec3]| {
            for (y, carriers) in (start..self.vertex_count).zip(&self.carriers) {
                let r: Vec3 = carriers.iter().map(|&(x, w)| w * residual[x as usize - s.start]).sum();
                positions[y] = fitted[y] + r;
            }
        };
        carry(&mut positions, &residual);
        // Real scans: the eyeballs seated under the scanned lids, the lids resting on them
        // (a no-op where the PCA explains the lids, as on sampled identities); the other
        // parts then carry the corrected lids' residual.
        let mut eyes = Vec::new();
        for (k, e) in self.seating.eyes.iter().enumerate() {
            let b = self.bodies.iter().find(|b| b.vertices == e.eyeball).expect("an eyeball body per eye");
            let placed = place_sphere(rest, &positions, b.sphere.clone().expect("an eyeball's sphere"))
                .ok_or_else(|| AssemblyError::Input(format!("cannot place {}: degenerate target", b.name)))?;
            eyes.push(self.seating.seat_eye(k, &mut positions, &fitted, placed));
        }
        if eyes.iter().any(|(_, r)| r.gate > 0.0) {
            let residual: Vec<Vec3> = positions[s.clone()].iter().zip(&fitted[s.clone()]).map(|(p, q)| *p - *q).collect();
            carry(&mut positions, &residual);
        }
        let mut body_fits = Vec::new();
        let mut body_reports = Vec::new();
        for b in &self.bodies {
            let r = b.vertices.start as usize..b.vertices.end as usize;
            let seated = self.seating.eyes.iter().zip(&eyes).find(|(e, _)| e.eyeball == b.vertices).map(|(_, (sim, _))| *sim);
            let fitted_part = match (&b.sphere, b.rotates, seated) {
                (_, true, _) => fit_similarity(&rest[r.clone()], &positions[r.clone()], true),
                (Some(_), false, Some(sim)) => Some(sim),
                (Some(sphere), false, None) => place_sphere(rest, &positions, sphere.clone()),
                (None, false, _) => fit_scale_translation(&rest[r.clone()], &positions[r.clone()]),
            };
            let sim = fitted_part
                .ok_or_else(|| AssemblyError::Input(format!("cannot place {}: degenerate target", b.name)))?;
            let mut sq = 0.0f64;
            for y in r.clone() {
                let p = sim.apply(rest[y]);
                sq += p.distance_squared(positions[y]) as f64;
                positions[y] = p;
            }
            body_reports.push(BodyReport {
                name: b.name.into(),
                scale: sim.scale,
                rotation_deg: sim.angle_deg(),
                translation_mm: (sim.translation * 10.0).to_array(),
                rigid_fit_rms_mm: 10.0 * (sq / r.len() as f64).sqrt() as f32,
            });
            body_fits.push((b.name.to_string(), sim));
        }
        // The lashes on the (corrected) lids and off the pupils, and the teeth behind the lips.
        let mut eye_reports = Vec::new();
        for (k, (sim, mut r)) in eyes.into_iter().enumerate() {
            let centre = sim.apply(self.seating.eyes[k].surface.centre);
            let (parts, lashes) = self.seating.attach_parts(k, rest, &mut positions, centre, sim.scale, r.gate);
            (r.parts_moved_mm, r.lashes_moved_mm) = (10.0 * parts, 10.0 * lashes);
            // On every rig: the lashes of a lid that rests low would hang over the pupil.
            r.lash_lift = self.seating.lift_lashes(k, &mut positions);
            eye_reports.push(r);
        }
        let teeth = self.seating.seat_teeth(&mut positions, &fitted, start);
        let seat = crate::seat::SeatReport { eyes: eye_reports, teeth };
        let moved: Vec<f32> = (start..self.vertex_count)
            .map(|y| if scan[y].is_finite() { positions[y].distance(scan[y]) } else { f32::INFINITY })
            .collect();
        let report = NeutralReport {
            identity_modes: k,
            skin_residual_rms_mm: 10.0 * rms,
            skin_residual_max_mm: 10.0 * max,
            secondary_moved_mean_mm: 10.0 * moved.iter().sum::<f32>() / moved.len().max(1) as f32,
            secondary_moved_max_mm: 10.0 * moved.iter().copied().fold(0.0, f32::max),
            bodies: body_reports,
            seat,
        };
        Ok(NeutralFit { positions, coefficients: c, bodies: body_fits, report })
    }

    /// Keeps the lash roots on the lids at every shape, after the drive (and anything
    /// else that moves the lids) gave the shapes their offsets.
    pub fn keep_lashes_on_lids(&self, neutral: &[Vec3], shapes: &mut [Blendshape]) -> [crate::lashes::LashFollow; 2] {
        self.seating.keep_lashes_on_lids(neutral, shapes)
    }

    /// The blendshapes with their secondary-part offsets rebuilt from the face (the skin
    /// offsets are kept as given; whatever the input had on secondary parts is replaced).
    pub fn drive(&self, template: &Template, fit: &NeutralFit, shapes: &[Blendshape]) -> Result<(Vec<Blendshape>, DriveReport), AssemblyError> {
        check_shapes(template, shapes)?;
        let n_shapes = template.blendshapes.len();
        let rest = &template.neutral.positions;
        let results: Vec<(Blendshape, ShapeDrive)> = shapes
            .par_iter()
            .enumerate()
            .map(|(i, shape)| {
                let mut dense_face = vec![Vec3::ZERO; self.skin.end as usize];
                for (&x, &d) in shape.indices.iter().zip(&shape.deltas) {
                    if x < self.skin.end {
                        dense_face[x as usize] = d;
                    }
                }
                // Per region: weights.
                let mut weights = Vec::with_capacity(self.regions.len());
                let mut own = Vec::new();
                let mut rel = Vec::new();
                for r in &self.regions {
                    let n = r.face_vertices.len();
                    let b: Vec<Vec3> = r.face_vertices.iter().map(|&x| dense_face[x as usize]).collect();
                    let w = r.solve(i, &b, n_shapes);
                    let bnorm: f64 = b.iter().map(|x| x.length_squared() as f64).sum::<f64>().sqrt();
                    let res: f64 = (0..n)
                        .map(|k| {
                            let fit: Vec3 = (0..n_shapes).map(|j| w[j] as f32 * r.columns[j * n + k]).sum();
                            (fit - b[k]).length_squared() as f64
                        })
                        .sum::<f64>()
                        .sqrt();
                    own.push(w[i] as f32);
                    rel.push(if bnorm > 1e-9 { (res / bnorm) as f32 } else { 0.0 });
                    weights.push(w);
                }
                // Secondary offsets Σ_j w_j T_j, template frame, per region.
                let start = self.skin.end as usize;
                let mut offsets = vec![Vec3::ZERO; self.vertex_count - start];
                // The fitted motion at the residual carriers, per region.
                let mut fitted = vec![vec![Vec3::ZERO; self.carrier_slots.len()]; self.regions.len()];
                for (j, t) in template.blendshapes.iter().enumerate() {
                    for (&y, &d) in t.indices.iter().zip(&t.deltas) {
                        let y = y as usize;
                        if y < start {
                            let slot = self.carrier_slot[y];
                            if slot != u32::MAX {
                                for (ri, f) in fitted.iter_mut().enumerate() {
                                    f[slot as usize] += weights[ri][j] as f32 * d;
                                }
                            }
                            continue;
                        }
                        if let Some(ri) = self.region_of[y] {
                            offsets[y - start] += weights[ri][j] as f32 * d;
                        }
                    }
                }
                // What the fit misses of the skin's motion is carried to the non-rigid
                // parts as at the neutral, so the lashes, occlusion and sockets stay on a
                // lid or lip that moves in a way no template shape combination does.
                for (k, carriers) in self.carriers.iter().enumerate() {
                    let y = start + k;
                    let Some(ri) = self.region_of[y] else { continue };
                    if self.in_body[k] {
                        continue;
                    }
                    let mut r = Vec3::ZERO;
                    for &(x, wt) in carriers {
                        let slot = self.carrier_slot[x as usize] as usize;
                        r += wt * (dense_face[x as usize] - fitted[ri][slot]);
                    }
                    offsets[k] += r;
                }
                for (b, (_, sim)) in self.bodies.iter().zip(&fit.bodies) {
                    let r = b.vertices.start as usize..b.vertices.end as usize;
                    if b.rigid_offsets {
                        let moved: Vec<Vec3> = r.clone().map(|y| rest[y] + offsets[y - start]).collect();
                        let any = r.clone().any(|y| offsets[y - start].length() > DELTA_THRESHOLD_CM);
                        if any {
                            if let Some(a) = fit_similarity(&rest[r.clone()], &moved, false) {
                                for y in r.clone() {
                                    offsets[y - start] = a.apply(rest[y]) - rest[y];
                                }
                            }
                        }
                    }
                    for y in r {
                        offsets[y - start] = sim.linear(offsets[y - start]);
                    }
                }
                let mut indices = Vec::new();
                let mut deltas = Vec::new();
                for (&x, &d) in shape.indices.iter().zip(&shape.deltas) {
                    if x < self.skin.end {
                        indices.push(x);
                        deltas.push(d);
                    }
                }
                let before = indices.len();
                for (k, &d) in offsets.iter().enumerate() {
                    if d.length() > DELTA_THRESHOLD_CM {
                        indices.push((start + k) as u32);
                        deltas.push(d);
                    }
                }
                let drive = ShapeDrive {
                    name: shape.name.clone(),
                    own_weight: own,
                    relative_residual: rel,
                    secondary_points: indices.len() - before,
                };
                (Blendshape { name: shape.name.clone(), indices, deltas }, drive)
            })
            .collect();
        let (out, reports) = results.into_iter().unzip();
        let report = DriveReport {
            lambda: DRIVE_LAMBDA,
            lambda_other: DRIVE_LAMBDA_OTHER,
            regions: self.regions.iter().map(|r| RegionInfo { name: r.region.name(), face_vertices: r.face_vertices.len(), active_shapes: r.active.len() }).collect(),
            shapes: reports,
        };
        Ok((out, report))
    }

    /// Fit and drive in one go.
    pub fn assemble(&self, template: &Template, scan: &[Vec3], shapes: &[Blendshape]) -> Result<Assembly, AssemblyError> {
        let neutral = self.fit_neutral(template, scan)?;
        let (shapes, drive) = self.drive(template, &neutral, shapes)?;
        Ok(Assembly { neutral, shapes, drive })
    }
}

/// Scale and translation that map the template's sphere (centre, mean radius of the
/// `sphere` vertices) onto the target's.
fn place_sphere(rest: &[Vec3], target: &[Vec3], sphere: Range<u32>) -> Option<Similarity> {
    let pick = |p: &[Vec3]| -> Vec<Vec3> { sphere.clone().map(|i| p[i as usize]).collect() };
    let (a, b) = (pick(rest), pick(target));
    let (ca, cb) = (facerig_core::rig::fit_sphere(&a)?, facerig_core::rig::fit_sphere(&b)?);
    let radius = |p: &[Vec3], c: Vec3| p.iter().map(|x| x.distance(c)).sum::<f32>() / p.len() as f32;
    let s = radius(&b, cb) / radius(&a, ca);
    (s.is_finite() && s > 0.0).then(|| Similarity { scale: s, rotation: glam::Mat3::IDENTITY, translation: cb - s * ca })
}

impl DriveRegion {
    /// Weights of the template shapes for generated shape `i` whose motion on the
    /// region's face vertices is `b`: `e_i` when template shape `i` does not move the
    /// region; else the regularized fit over the active shapes (the rest stay 0).
    fn solve(&self, i: usize, b: &[Vec3], n_shapes: usize) -> Vec<f64> {
        let mut w = vec![0.0; n_shapes];
        let Some(own) = self.active.iter().position(|&a| a == i) else {
            w[i] = 1.0;
            return w;
        };
        let n = self.face_vertices.len();
        let na = self.active.len();
        let mut a = self.gram.clone();
        let mut rhs: Vec<f64> = self
            .active
            .iter()
            .map(|&j| (0..n).map(|k| self.columns[j * n + k].dot(b[k]) as f64).sum())
            .collect();
        for (k, &j) in self.active.iter().enumerate() {
            let lambda = if k == own { DRIVE_LAMBDA } else { DRIVE_LAMBDA_OTHER };
            a[k * na + k] += lambda * self.diag[j];
        }
        rhs[own] += DRIVE_LAMBDA * self.diag[i];
        match DenseCholesky::of(&a, na) {
            Ok(l) => {
                l.solve(&mut rhs);
                for (k, x) in rhs.into_iter().enumerate() {
                    w[self.active[k]] = x;
                }
            }
            // Positive definite by construction (λ > 0 on a non-zero diagonal); if not,
            // fall back to the template shape rather than fail.
            Err(_) => w[i] = 1.0,
        }
        w
    }
}

/// Shapes must be the template's 55, in order, with valid sparse lists.
fn check_shapes(template: &Template, shapes: &[Blendshape]) -> Result<(), AssemblyError> {
    let v = template.vertex_count();
    if shapes.len() != template.blendshapes.len() {
        return Err(AssemblyError::Input(format!("{} blendshapes, the template has {}", shapes.len(), template.blendshapes.len())));
    }
    for (k, (s, t)) in shapes.iter().zip(&template.blendshapes).enumerate() {
        if s.name != t.name {
            return Err(AssemblyError::Input(format!("blendshape {k} is {}, expected {}", s.name, t.name)));
        }
        if s.indices.len() != s.deltas.len() {
            return Err(AssemblyError::Input(format!("blendshape {}: {} indices but {} deltas", s.name, s.indices.len(), s.deltas.len())));
        }
        if let Some(i) = s.indices.iter().find(|&&i| i as usize >= v) {
            return Err(AssemblyError::Input(format!("blendshape {}: vertex {i} is out of range", s.name)));
        }
        if let Some(d) = s.deltas.iter().find(|d| !d.is_finite()) {
            return Err(AssemblyError::Input(format!("blendshape {}: non-finite delta {d}", s.name)));
        }
    }
    Ok(())
}

/// The deliberately unassembled rig the checks must reject: the subject's skin with the
/// secondary parts left at the template's positions and the template's deltas on them
/// (what a pipeline without assembly produces).
pub fn unassembled(template: &Template, scan: &[Vec3], shapes: &[Blendshape]) -> Result<(Vec<Vec3>, Vec<Blendshape>), AssemblyError> {
    let skin = skin_range(template).map_err(AssemblyError::Template)?;
    check_shapes(template, shapes)?;
    if scan.len() != template.vertex_count() {
        return Err(AssemblyError::Input(format!("the neutral has {} vertices, the template has {}", scan.len(), template.vertex_count())));
    }
    let mut neutral = scan.to_vec();
    neutral[skin.end as usize..].copy_from_slice(&template.neutral.positions[skin.end as usize..]);
    let out = shapes
        .iter()
        .zip(&template.blendshapes)
        .map(|(s, t)| {
            let mut indices = Vec::new();
            let mut deltas = Vec::new();
            for (&i, &d) in s.indices.iter().zip(&s.deltas).filter(|(i, _)| **i < skin.end) {
                indices.push(i);
                deltas.push(d);
            }
            for (&i, &d) in t.indices.iter().zip(&t.deltas).filter(|(i, _)| **i >= skin.end) {
                indices.push(i);
                deltas.push(d);
            }
            Blendshape { name: s.name.clone(), indices, deltas }
        })
        .collect();
    Ok((neutral, out))
}
