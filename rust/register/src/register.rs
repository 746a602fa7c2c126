//! The registration pipeline (docs/registration.md):
//!
//! 1. units and up axis → the *scan frame* (cm, centred on the scan's surface centroid);
//! 2. initial similarity template → scan frame: Umeyama on the landmarks, or the automatic
//!    search (the scan's mirror-symmetry plane, then 24 turns about its normal, each
//!    refined by a short two-sided trimmed ICP; the best score wins);
//! 3. identity fit: the 100 ICT modes and a similarity increment, jointly (Gauss–Newton),
//!    against closest points (point-to-plane + a little point-to-point) and landmarks,
//!    with a Gaussian prior;
//! 4. non-rigid ICP on Face + HeadNeck with decreasing stiffness (Amberg et al. 2007's
//!    schedule, on per-vertex displacements from the identity fit);
//! 5. a Laplacian detail step that pulls the surface onto the scan while keeping the
//!    non-rigid result's Laplacian coordinates;
//! 6. secondary parts from the fitted identity, moved along with the face.
//!
//! Matches are rejected by distance (a multiple of the median, clamped), by normal angle,
//! and where the closest point is on the scan's boundary (holes, the neck cut).

use crate::bvh::Bvh;
use crate::landmarks::{self, Landmark};
use crate::init::{auto_init, AxisPrior, FaceCore, InitReport};
use crate::quality::{self, Quality};
use crate::rigid::{umeyama, Similarity};
use crate::scan::{rotation_between, Axis, Scan, Units};
use crate::solve::{dense_spd_solve, SparseSpd};
use crate::RegisterError;
use facerig_core::{Progress, Template};
use faer::sparse::Triplet;
use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// Registration settings; the defaults are what docs/registration.md measures.
#[derive(Clone, Debug)]
pub struct Options {
    /// Scan units; found from the data when `None` (and no `scale`).
    pub units: Option<Units>,
    /// Centimetres per scan unit, when the user knows it (overrides `units`).
    pub scale: Option<f64>,
    /// The scan's up axis; found by the automatic search when `None` (and no landmarks).
    pub up: Option<Axis>,
    /// The scan axis the face looks along; found by the search when `None`.
    pub front: Option<Axis>,
    pub identity_iterations: usize,
    /// Weight of the N(0, 1) prior on the identity coefficients.
    pub identity_prior: f64,
    /// Over-relaxation of the identity updates (1 = none).
    pub identity_relaxation: f64,
    /// Stiffness schedule of the non-rigid ICP (graph-Laplacian weight per level).
    pub stiffness: Vec<f64>,
    pub iterations_per_stiffness: usize,
    /// Matches whose normals differ by more than this are rejected (degrees).
    pub max_normal_angle_deg: f64,
    /// Weight of the data term against the Laplacian term of the detail step; 0 skips it.
    pub detail_weight: f64,
    pub detail_iterations: usize,
    /// Seed of the sample choices of the automatic initialization.
    pub seed: u64,
    /// The 2D face-landmark detector run on renders of the scan when no landmarks are
    /// given (`detect::Detector::find()`); `None` registers from geometry only.
    pub detector: Option<crate::detect::Detector>,
    /// The scan's albedo in its own UVs, for the detector's renders.
    pub albedo: Option<std::sync::Arc<facerig_textures::Texture>>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            units: None,
            scale: None,
            up: None,
            front: None,
            identity_iterations: 25,
            identity_prior: 1.0,
            identity_relaxation: 1.5,
            stiffness: vec![50.0, 20.0, 8.0, 3.0, 1.0],
            iterations_per_stiffness: 3,
            max_normal_angle_deg: 60.0,
            detail_weight: 1.0,
            detail_iterations: 2,
            seed: 1,
            detector: None,
            albedo: None,
        }
    }
}

/// The automatic landmarks (docs/registration.md, "Automatic landmarks").
#[derive(Clone, Debug, Default, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct DetectionReport {
    /// "not needed (landmarks given)", "unavailable: …", "no face found", "failed: …",
    /// "used" or "not used: …".
    pub status: String,
    pub correspondences: usize,
    pub views_tried: usize,
    pub score: f64,
    /// Median residual of the detected points' similarity (mm, scan frame).
    pub residual_mm: f64,
    /// Angle (°) and scale ratio between the detected pose and the geometric one.
    pub pose_difference_deg: Option<f64>,
    pub scale_ratio: Option<f64>,
    pub seconds: f64,
    /// Where the brow landmarks came from: dlib's iBUG shape predictor (fitted) or
    /// MediaPipe's contours (reported only); empty when nothing was detected.
    pub brows: String,
    /// The nose line (iBUG 27–30) from the scan's shape (`features::nose_line`): "profile
    /// (…)" when it was fitted, else why not; empty with the user's landmarks.
    pub nose: String,
    /// The eyes (iBUG 36–47): "registered" with each eye's openness against the template
    /// population's, or which eye was less open than any face the model knows and took the
    /// population's eye placed by the skin around it (`features::eye_openness`); empty
    /// with the user's landmarks.
    pub eyes: String,
    /// The detected iBUG 68 landmarks in the scan's own coordinates (null where not
    /// found: the jaw line always).
    pub landmarks: Vec<Option<[f32; 3]>>,
}

/// How the scan's scale (centimetres per scan unit) was found.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct ScaleReport {
    /// Centimetres per scan unit, as used.
    pub cm_per_unit: f64,
    /// The standard unit it is, if any (mm, cm, m, in).
    pub unit: Option<Units>,
    /// "given scale", "given units", "found: mm" (the fit's scale snapped to a standard
    /// unit) or "found: arbitrary units".
    pub source: String,
    /// The fit's own scale before snapping: cm per unit if the subject were the
    /// template's size.
    pub fitted_cm_per_unit: f64,
    /// The subject's size relative to the template's (1 = the template's size): the
    /// similarity scale in real units. With arbitrary units it is 1 by construction.
    pub size_vs_template: f64,
    /// How sure: the snapped unit's ratio to the fitted scale (1 = exact), and the
    /// runner-up pose's scale ratio and score margin (from the initialization).
    pub unit_ratio: Option<f64>,
    pub confidence: String,
}

/// Residual of one stage: unsigned distance from the template vertices (Face +
/// HeadNeck) to the scan, over the vertices with an accepted match.
#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub stage: String,
    pub seconds: f64,
    pub mean_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
    /// Fraction of Face + HeadNeck vertices with an accepted match.
    pub matched: f64,
}

/// The result: the scan in the template's topology.
pub struct Registration {
    /// Every template vertex, in the *output frame*: centimetres, the template's
    /// orientation (+Y up, face towards +Z), the subject's own size.
    pub positions: Vec<Vec3>,
    /// Raw scan coordinates → output frame.
    pub output_from_scan: Similarity,
    pub scale: ScaleReport,
    /// The scan axis found to be up (the raw axis closest to the template's +Y) and to
    /// face front (closest to +Z).
    pub up_axis: String,
    pub front_axis: String,
    pub up_given: bool,
    pub front_given: bool,
    pub coefficients: Vec<f32>,
    pub init: InitReport,
    pub stages: Vec<StageReport>,
    /// Plausibility figures and the verdict (docs/registration.md, "Quality gate").
    pub quality: Quality,
    /// Unsigned distance (mm) from each template vertex to the scan after registration;
    /// NaN outside Face + HeadNeck or where no match is accepted.
    pub vertex_residual_mm: Vec<f32>,
    pub degenerate_triangles: usize,
    pub landmarks_used: usize,
    /// What the automatic landmark detection found and whether it was used.
    pub detection: DetectionReport,
    /// The identity fit alone (PCA modes and similarity), every vertex, output frame:
    /// what the non-rigid stages start from.
    pub identity_fit: Vec<Vec3>,
    pub(crate) frame: ScanFrame,
    /// The registered template in the scan frame (what texture transfer queries).
    pub(crate) scan_frame_positions: Vec<Vec3>,
}

/// The scan in the scan frame with its search structure.
pub(crate) struct ScanFrame {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub bvh: Bvh,
    pub scan: Scan,
    /// Raw → scan frame.
    pub from_raw: Similarity,
}

/// A match of one template vertex on the scan (scan frame).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Match {
    pub target: Vec3,
    pub normal: Vec3,
    pub distance: f32,
    pub triangle: u32,
    pub bary: [f32; 3],
}

impl ScanFrame {
    /// The scan moved by `from_raw` (raw → scan frame), its vertex normals there and its
    /// search structure.
    pub fn new(scan: Scan, from_raw: Similarity) -> ScanFrame {
        let positions: Vec<Vec3> = scan.raw_positions.iter().map(|&p| from_raw.apply(p)).collect();
        let normals = scan.vertex_normals(&positions);
        let bvh = Bvh::new(&positions, &scan.triangles);
        ScanFrame { positions, normals, bvh, scan, from_raw }
    }

    /// Closest point with the scan's interpolated normal; `None` beyond `max_distance` or on
    /// the boundary.
    pub fn closest(&self, q: Vec3, max_distance: f32) -> Option<Match> {
        self.closest_with_boundary(q, max_distance).and_then(|(m, boundary)| (!boundary).then_some(m))
    }

    /// Closest point within `max_distance`, and whether it lies on the scan's boundary.
    pub fn closest_with_boundary(&self, q: Vec3, max_distance: f32) -> Option<(Match, bool)> {
        let hit = self.bvh.closest(q, max_distance)?;
        let boundary = self.scan.on_boundary(hit.triangle, hit.feature);
        let t = self.scan.triangles[hit.triangle as usize];
        let n = (0..3).map(|k| self.normals[t[k] as usize] * hit.bary[k]).sum::<Vec3>().normalize_or_zero();
        Some((Match { target: hit.point, normal: n, distance: hit.distance_squared.sqrt(), triangle: hit.triangle, bary: hit.bary }, boundary))
    }
}

/// The template region that is fitted to the scan (Face + HeadNeck) and its topology.
pub(crate) struct Region {
    /// Vertices `0..count` (Face and HeadNeck are the first two parts).
    pub count: usize,
    pub triangles: Vec<[u32; 3]>,
    /// CSR adjacency over the region's edges.
    pub adj_offsets: Vec<usize>,
    pub adj: Vec<u32>,
}

impl Region {
    pub fn new(template: &Template) -> Region {
        let count = template.part("HeadNeck").map(|p| p.vertices.end as usize).unwrap_or(11248);
        let f = &template.neutral.faces;
        let mut triangles = Vec::new();
        for face in 0..f.len() {
            let vs = f.face(face);
            if vs.iter().any(|&v| v as usize >= count) {
                continue;
            }
            for k in 1..vs.len() - 1 {
                triangles.push([vs[0], vs[k], vs[k + 1]]);
            }
        }
        let mut edges: Vec<(u32, u32)> = Vec::new();
        for face in 0..f.len() {
            let vs = f.face(face);
            if vs.iter().any(|&v| v as usize >= count) {
                continue;
            }
            for k in 0..vs.len() {
                let (a, b) = (vs[k], vs[(k + 1) % vs.len()]);
                edges.push((a, b));
                edges.push((b, a));
            }
        }
        edges.sort_unstable();
        edges.dedup();
        let mut adj_offsets = vec![0usize; count + 1];
        for &(a, _) in &edges {
            adj_offsets[a as usize + 1] += 1;
        }
        for i in 0..count {
            adj_offsets[i + 1] += adj_offsets[i];
        }
        let adj = edges.iter().map(|e| e.1).collect();
        Region { count, triangles, adj_offsets, adj }
    }

    pub fn neighbours(&self, i: usize) -> &[u32] {
        &self.adj[self.adj_offsets[i]..self.adj_offsets[i + 1]]
    }

    pub fn normals(&self, positions: &[Vec3]) -> Vec<Vec3> {
        crate::scan::area_weighted_normals(&self.triangles, positions, self.count)
    }
}

/// Matches every point against the scan with the rejection rules; the distance threshold
/// is `clamp(factor × median, lo, hi)` over the raw matches within `hi`.
fn match_all(frame: &ScanFrame, points: &[Vec3], normals: &[Vec3], cos_max: f32, factor: f32, lo: f32, hi: f32) -> Vec<Option<Match>> {
    let raw: Vec<Option<Match>> = points
        .par_iter()
        .zip(normals.par_iter())
        .map(|(&p, &n)| frame.closest(p, hi).filter(|m| m.normal.dot(n) >= cos_max))
        .collect();
    let mut d: Vec<f32> = raw.iter().flatten().map(|m| m.distance).collect();
    if d.is_empty() {
        return raw;
    }
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable_by(mid, f32::total_cmp).1;
    let limit = (factor * median).clamp(lo, hi);
    raw.into_iter().map(|m| m.filter(|m| m.distance <= limit)).collect()
}

fn stats_mm(d: &mut [f32]) -> (f64, f64, f64) {
    if d.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    d.sort_unstable_by(f32::total_cmp);
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64 * 10.0;
    let p95 = d[((d.len() - 1) as f64 * 0.95).round() as usize] as f64 * 10.0;
    (mean, p95, *d.last().unwrap() as f64 * 10.0)
}

/// Registers `scan` onto the template. `landmarks` (with the file they came from) are
/// Multi-PIE points on the scan.
pub fn register(
    template: &Template,
    scan: Scan,
    landmarks: Option<(&[Landmark], &Path)>,
    options: &Options,
    progress: &dyn Progress,
) -> Result<Registration, RegisterError> {
    let mut stages = Vec::new();
    let region = Region::new(template);
    let n = region.count;
    let cos_max = options.max_normal_angle_deg.to_radians().cos() as f32;

    // 1. The scan frame: centred, turned by --up / --front, in the prior's centimetres
    //    (the given scale or units, else the standard unit that makes it head-sized; the
    //    fit's own scale decides after the initialization).
    let t0 = Instant::now();
    let extent = scan.robust_extent();
    let prior_cm = match (options.scale, options.units) {
        (Some(s), _) => s,
        (None, Some(u)) => u.to_cm(),
        (None, None) => Units::detect(extent).to_cm(),
    };
    if options.scale.is_none() && options.units.is_none() {
        crate::quality::check_extent(&scan.path, extent)?;
    }
    let axes = axes_rotation(options.up, options.front)?;
    let centroid = scan.centroid();
    let from_raw = Similarity { scale: prior_cm, rotation: axes, translation: -(prior_cm * (axes * centroid)) };
    let degenerate_triangles = scan.degenerate_triangles;
    progress.start("register: scan BVH", 1);
    let mut frame = ScanFrame::new(scan, from_raw);
    progress.advance(1);
    progress.finish();
    let lm_raw = match landmarks {
        Some((l, path)) => Some(landmarks::resolve(l, &frame.scan.raw_positions, path)?),
        None => None,
    };
    let lm_vertices: Vec<u32> = template.landmarks().to_vec();
    if lm_raw.is_some() && lm_vertices.len() != landmarks::COUNT {
        return Err(RegisterError::Failed(format!("the template has {} landmarks, not {}", lm_vertices.len(), landmarks::COUNT)));
    }
    // Landmarks as (template vertex, scan-frame point) pairs: the user's, or below the
    // detector's correspondences.
    let mut lm_scan: Vec<(u32, Vec3)> = lm_raw.iter().flatten().map(|&(i, p)| (lm_vertices[i], from_raw.apply(p))).collect();
    // The iBUG index of each of the user's landmarks (in `lm_scan`'s order).
    let user_ibug: Vec<usize> = lm_raw.iter().flatten().map(|&(i, _)| i).collect();
    // Detected brow landmarks held at full weight through the non-rigid stage.
    let mut brow_scan: Vec<(u32, Vec3)> = Vec::new();
    let user_landmarks = lm_scan.len() >= landmarks::MIN_GIVEN;
    let neutral = &template.neutral.positions;
    let template_normals = region.normals(neutral);
    let basis = Basis::new(template, n);
    stages.push(StageReport { stage: "scan".into(), seconds: t0.elapsed().as_secs_f64(), mean_mm: f64::NAN, p95_mm: f64::NAN, max_mm: f64::NAN, matched: 0.0 });

    // Automatic landmarks, when none are given and a detector is there.
    let (detected, mut detection) = if user_landmarks {
        (None, DetectionReport { status: "not needed (landmarks given)".into(), ..Default::default() })
    } else {
        run_detector(&frame, options)
    };

    // 2. Initialization: template cm → scan frame, at a continuous scale.
    let t1 = Instant::now();
    // The face core: what the pose search scores, the scale is measured on and the
    // quality gate judges.
    let core = FaceCore::new(template, &region);
    let (mut sim, init) = if user_landmarks {
        let x: Vec<DVec3> = lm_scan.iter().map(|&(v, _)| neutral[v as usize].as_dvec3()).collect();
        let y: Vec<DVec3> = lm_scan.iter().map(|&(_, p)| p.as_dvec3()).collect();
        let w = vec![1.0; x.len()];
        let s = umeyama(&x, &y, &w, true).ok_or_else(|| {
            RegisterError::Landmarks { path: landmarks.map(|l| l.1.to_owned()).unwrap_or_default(), message: "the landmarks are degenerate (collinear or coincident)".into() }
        })?;
        let rms = (x.iter().zip(&y).map(|(a, b)| (s.apply_d(*a) - *b).length_squared()).sum::<f64>() / x.len() as f64).sqrt() * 10.0 / s.scale;
        let report = InitReport {
            method: "landmarks".into(),
            starts: 1,
            best_score_mm: f64::NAN,
            runner_up_score_mm: None,
            runner_up_margin: None,
            runner_up_angle_deg: None,
            runner_up_scale_ratio: None,
            landmark_rms_mm: Some(rms),
            symmetry_mm: None,
            seconds: t1.elapsed().as_secs_f64(),
        };
        (s, report)
    } else {
        let prior = AxisPrior { up: options.up.is_some(), front: options.front.is_some() };
        let seed_pose = detected.as_ref().map(|d| d.template_to_input);
        auto_init(template, &region, &core, &basis, &frame, prior, prior_cm, seed_pose, options.seed, progress)?
    };
    // The detected points guide the fit where they agree with the pose found.
    if let Some(d) = &detected {
        let angle = crate::init::rotation_distance_deg(&d.template_to_input.rotation, &sim.rotation);
        let ratio = d.template_to_input.scale / sim.scale;
        detection.pose_difference_deg = Some(angle);
        detection.scale_ratio = Some(ratio);
        let to_raw = frame.from_raw.inverse();
        let mut detected68: Vec<Option<Vec3>> = d.landmarks68.clone();
        let dlib_brows = detected68[17..27].iter().any(Option::is_some);
        if !dlib_brows {
            for (i, p) in mediapipe_brows(&d.mediapipe) {
                detected68[i] = Some(p);
            }
        }
        detection.brows = if dlib_brows { "dlib (iBUG 300-W shape predictor)" } else { "MediaPipe contours (reported, not fitted)" }.into();
        detection.landmarks = detected68.iter().map(|p| p.map(|p| to_raw.apply(p).to_array())).collect();
        // On an untextured scan the detector sees only the shading: its pose still takes
        // part in the arbitration, but its points are not landmarks. Side by side (#23,
        // docs/real-scans.md "Untextured scans"), its correspondences made every annotated
        // untextured scan's landmarks worse than the geometry alone: james 2.96 → 3.26 mm,
        // demoFace 2.98 → 3.22, flame-fitting's scan 3.05 → 3.15.
        if !d.textured {
            detection.status = "not used: an untextured scan (the detector sees only its shading; its pose took part in the search)".into();
        } else if angle < 15.0 && (ratio.ln()).abs() < 0.1 {
            lm_scan = d.correspondences.clone();
            // dlib's brows (the iBUG convention) are fitted, and held through every
            // non-rigid level: the template's brow vertices sit on the brow ridge, the
            // iBUG points on the eyebrow's upper edge. MediaPipe's contours are only
            // reported: fitted, they moved james's brow error 6.63 → 6.12 mm.
            if dlib_brows {
                brow_scan = (17..27).filter_map(|i| detected68[i].map(|p| (lm_vertices[i], p))).collect();
                lm_scan.extend(brow_scan.iter().copied());
            }
            detection.status = "used".into();
        } else {
            detection.status = format!("not used: the detected face is {angle:.0}° and {ratio:.2}× off the pose the geometry found");
        }
    }

    // Refine the start with a few rigid-plus-scale ICP steps (landmarks kept as pairs).
    // Until the scale is resolved below, distances are in template units (× its scale).
    let sample: Vec<u32> = (0..n as u32).step_by(2).collect();
    {
        let tn: Vec<Vec3> = sample.iter().map(|&i| template_normals[i as usize]).collect();
        for _ in 0..10 {
            let u = sim.scale as f32;
            let pts: Vec<Vec3> = sample.iter().map(|&i| sim.apply(neutral[i as usize])).collect();
            let nrm: Vec<Vec3> = tn.iter().map(|&v| sim.rotate(v)).collect();
            let m = match_all(&frame, &pts, &nrm, -1.0, 3.0, 0.3 * u, 3.0 * u);
            let (mut x, mut y, mut w) = (Vec::new(), Vec::new(), Vec::new());
            for (k, mm) in m.iter().enumerate() {
                if let Some(mm) = mm {
                    x.push(neutral[sample[k] as usize].as_dvec3());
                    y.push(mm.target.as_dvec3());
                    w.push(1.0);
                }
            }
            let lw = if lm_scan.is_empty() { 0.0 } else { 0.5 * x.len() as f64 / lm_scan.len() as f64 };
            for &(v, p) in &lm_scan {
                x.push(neutral[v as usize].as_dvec3());
                y.push(p.as_dvec3());
                w.push(lw);
            }
            if let Some(s) = umeyama(&x, &y, &w, true) {
                sim = s;
            }
        }
    }
    // Orient the scan's normals like the template's (majority vote over the matches).
    {
        let u = sim.scale as f32;
        let pts: Vec<Vec3> = sample.iter().map(|&i| sim.apply(neutral[i as usize])).collect();
        let nrm: Vec<Vec3> = sample.iter().map(|&i| sim.rotate(template_normals[i as usize])).collect();
        let m = match_all(&frame, &pts, &nrm, -1.0, 3.0, 0.2 * u, 1.0 * u);
        let agree: f32 = m.iter().zip(&nrm).filter_map(|(m, n)| m.map(|m| m.normal.dot(*n).signum())).sum();
        if agree < 0.0 {
            for v in &mut frame.normals {
                *v = -*v;
            }
        }
    }
    let init_sim = sim;
    let init_seconds = t1.elapsed().as_secs_f64();

    // 3. Identity fit.
    let t2 = Instant::now();
    let lm_t: Vec<(u32, Vec3)> = lm_scan.clone();
    let all: Vec<u32> = (0..n as u32).collect();
    progress.start("register: identity fit", options.identity_iterations as u64);
    let fit = fit_identity(template, &basis, &region, &frame, sim, &lm_t, &all, options.identity_iterations, 2, options.identity_prior, options.identity_relaxation);
    progress.advance(options.identity_iterations as u64);
    progress.finish();
    let fit = fit?;
    sim = fit.sim;
    let coefficients: Vec<f32> = fit.coefficients.iter().map(|&v| v as f32).collect();
    let identity_full = facerig_core::identity::neutral_from_coefficients(template, &coefficients);

    // The scale: the fitted face's size in the prior frame, snapped to a standard unit
    // where it is one (the subject then keeps their own size), else the scan's units are
    // arbitrary. The frame is put in true centimetres for the stages after this, whose
    // thresholds are in cm.
    let fitted_size = core.rms_size(|v| sim.apply(identity_full[v])) / core.rms_size(|v| neutral[v]);
    let mut scale = resolve_scale(options, prior_cm, fitted_size);
    let f = scale.cm_per_unit / prior_cm;
    let scaled = |s: &Similarity| Similarity { scale: s.scale * f, rotation: s.rotation, translation: s.translation * f };
    if (f - 1.0).abs() > 1e-12 {
        frame.positions.iter_mut().for_each(|p| *p *= f as f32);
        frame.bvh = Bvh::new(&frame.positions, &frame.scan.triangles);
        frame.from_raw = scaled(&frame.from_raw);
        sim = scaled(&sim);
        lm_scan.iter_mut().for_each(|(_, p)| *p *= f as f32);
        brow_scan.iter_mut().for_each(|(_, p)| *p *= f as f32);
    }
    scale.size_vs_template = if scale.unit.is_some() || options.scale.is_some() { fitted_size * f } else { 1.0 };
    let init_sim = scaled(&init_sim);
    let mut init_stage = stage_report("initialization", t1, &frame, &(0..n).map(|i| init_sim.apply(neutral[i])).collect::<Vec<_>>(), &region, cos_max);
    init_stage.seconds = init_seconds;
    stages.push(init_stage);
    let y0: Vec<Vec3> = identity_full.iter().map(|&p| sim.apply(p)).collect();
    stages.push(stage_report("identity fit", t2, &frame, &y0[..n], &region, cos_max));

    // 4. Non-rigid ICP on the region: displacements d from the identity fit.
    let t3 = Instant::now();
    let lm_pairs: Vec<(usize, Vec3)> = lm_scan.iter().map(|&(v, p)| (v as usize, p)).collect();
    let brow_pairs: Vec<(usize, Vec3)> = brow_scan.iter().map(|&(v, p)| (v as usize, p)).collect();
    // Many detected pairs share the pull a few given landmarks have.
    let lm_share = (landmarks::COUNT as f64 / lm_pairs.len().max(1) as f64).min(1.0);
    let mut y: Vec<Vec3> = y0[..n].to_vec();
    let levels = options.stiffness.len() * options.iterations_per_stiffness;
    progress.start("register: non-rigid ICP", levels as u64);
    for (li, &alpha) in options.stiffness.iter().enumerate() {
        for _ in 0..options.iterations_per_stiffness {
            let nrm = region.normals(&y);
            let hi = if li == 0 { 1.0 } else { 0.6 };
            let m = match_all(&frame, &y, &nrm, cos_max, 3.0, 0.15, hi);
            // Landmarks fade with the stiffness: they guide the coarse levels, the surface
            // decides the fine ones (jaw-line landmarks are not precise on real scans).
            let beta = if lm_pairs.is_empty() { 0.0 } else { 2.0 * alpha / options.stiffness[0] * lm_share };
            let held: Vec<(usize, Vec3, f64)> = brow_pairs.iter().map(|&(v, p)| (v, p, BROW_WEIGHT)).collect();
            y = nicp_step(&region, &y0[..n], &m, &lm_pairs, alpha, beta, &held)?;
            progress.advance(1);
        }
    }
    progress.finish();
    // The landmarks the levels leave where the template's smooth shape puts them, pulled
    // onto where the scan defines them: dlib's brows and, without the user's landmarks,
    // the nose line from the scan's profile.
    let mut pulled = brow_pairs.clone();
    let mut held_eyes: Vec<usize> = (36..48).collect();
    if !user_landmarks {
        let closed = closed_eyes(template, &lm_vertices, &y, &mut detection);
        if !closed.is_empty() {
            let placed = population_eye(template, &lm_vertices, &y)?;
            for k in closed {
                let eye = crate::features::EYES[k];
                held_eyes.retain(|i| !eye.contains(i));
                pulled.extend(eye.iter().map(|&i| (lm_vertices[i] as usize, placed[i - 36])));
            }
        }
        match crate::features::nose_line(&frame, &sim.rotation, &y, &lm_vertices) {
            Ok(nose) => {
                detection.nose = "profile (pronasale, nasion, bridge in thirds)".into();
                pulled.extend(nose.iter().map(|&(i, p)| (lm_vertices[i] as usize, p)));
            }
            Err(why) => detection.nose = format!("not fitted: {why}"),
        }
    } else {
        // The user's landmarks say where the features are: pulled onto their points as the
        // detector's brows are, but for the jaw line (3D annotations place it least
        // consistently) and the inner lips (ICT's inner-lip vertices lie inside the lips'
        // seam, iBUG's points on the visible contact line; the reported landmarks follow
        // iBUG there, `landmarks::inner_lips_by_convention`). The levels alone left james's
        // own 68 at 2.66 mm from the registered landmarks (docs/real-scans.md).
        for (&i, &(v, p)) in user_ibug.iter().zip(&lm_scan) {
            if (17..60).contains(&i) {
                pulled.push((v as usize, p));
            }
        }
        held_eyes.retain(|i| !user_ibug.contains(i));
    }
    // (No non-rigid levels, no pass: an identity fit alone stays one.)
    if let (false, Some(&coarsest)) = (pulled.is_empty(), options.stiffness.first()) {
        y = landmark_pass(&region, &frame, &y, &pulled, &lid_vertices(template, &region, &held_eyes), coarsest, cos_max)?;
    }
    stages.push(stage_report("non-rigid ICP", t3, &frame, &y, &region, cos_max));

    // 5. Laplacian detail step.
    if options.detail_weight > 0.0 && options.detail_iterations > 0 {
        let t4 = Instant::now();
        progress.start("register: detail", options.detail_iterations as u64);
        for _ in 0..options.detail_iterations {
            let nrm = region.normals(&y);
            let m = match_all(&frame, &y, &nrm, cos_max, 3.0, 0.05, 0.3);
            y = detail_step(&region, &y, &m, options.detail_weight)?;
            progress.advance(1);
        }
        progress.finish();
        stages.push(stage_report("Laplacian detail", t4, &frame, &y, &region, cos_max));
    }

    // 6. Secondary parts: the identity fit, moved along with the face.
    let t5 = Instant::now();
    let mut full = y0.clone();
    full[..n].copy_from_slice(&y);
    place_secondary(template, &y0, &mut full, n);
    stages.push(StageReport { stage: "secondary parts".into(), seconds: t5.elapsed().as_secs_f64(), mean_mm: f64::NAN, p95_mm: f64::NAN, max_mm: f64::NAN, matched: 0.0 });

    // Per-vertex residuals for the heat map.
    let nrm = region.normals(&y);
    let m = match_all(&frame, &y, &nrm, cos_max, 1e9, 1.0, 1.0);
    let mut vertex_residual_mm = vec![f32::NAN; full.len()];
    for (i, mm) in m.iter().enumerate() {
        if let Some(mm) = mm {
            vertex_residual_mm[i] = mm.distance * 10.0;
        }
    }

    // The plausibility figures, from what the stages computed.
    let quality = quality::assess(&quality::Evidence {
        template,
        region: &region,
        frame: &frame,
        core: &core,
        scale: &scale,
        init: &init,
        coefficients: &fit.coefficients,
        identity_fit: &y0[..n],
        registered: &y,
        matches: &m,
        landmarks: &lm_pairs,
        similarity_scale: sim.scale,
        mouth_opening_mm: crate::features::mouth_opening(&frame, &sim.rotation, &y, &lm_vertices).map(|cm| cm as f64 * 10.0),
    });

    // Output frame: undo the rotation and translation of the template → scan similarity,
    // keep its scale (the subject's size).
    let rt = sim.rotation.transpose();
    let out = Similarity { scale: 1.0, rotation: rt, translation: -(rt * sim.translation) };
    let output_from_scan = out.then_after(&frame.from_raw);
    let positions = full.iter().map(|&p| out.apply(p)).collect();
    let identity_fit = y0.iter().map(|&p| out.apply(p)).collect();
    // The raw axes that end up closest to +Y and +Z.
    let raw_axis = |v: DVec3| {
        let r = output_from_scan.rotation.transpose() * v;
        let k = (0..3).max_by(|&a, &b| r[a].abs().total_cmp(&r[b].abs())).unwrap();
        Axis { index: k, negative: r[k] < 0.0 }.name()
    };
    Ok(Registration {
        positions,
        output_from_scan,
        scale,
        up_axis: raw_axis(DVec3::Y),
        front_axis: raw_axis(DVec3::Z),
        up_given: options.up.is_some(),
        front_given: options.front.is_some(),
        coefficients,
        init,
        stages,
        quality,
        vertex_residual_mm,
        degenerate_triangles,
        landmarks_used: lm_scan.len(),
        detection,
        identity_fit,
        frame,
        scan_frame_positions: full,
    })
}

impl Registration {
    /// The scan's vertices as read (its own units and axes).
    pub fn raw_positions(&self) -> &[Vec3] {
        &self.frame.scan.raw_positions
    }

    /// The registered face's 68 iBUG landmarks, output frame: the template's landmark
    /// vertices, the inner lips placed by iBUG's convention on the scan's surface
    /// ([`landmarks::inner_lips_by_convention`]).
    pub fn landmarks(&self, template: &Template) -> Vec<Vec3> {
        let mut points: Vec<Vec3> = template.landmarks().iter().map(|&v| self.positions[v as usize]).collect();
        let scan_frame_from_output = self.frame.from_raw.then_after(&self.output_from_scan.inverse());
        landmarks::inner_lips_by_convention(&mut points, Vec3::Z, |a, b| {
            // The hit's parameter on the segment is the same in both frames (a similarity is affine).
            let (sa, sb) = (scan_frame_from_output.apply(a), scan_frame_from_output.apply(b));
            self.frame.bvh.ray_cast(sa, sb - sa, 1.0).map(|hit| a.lerp(b, hit.t))
        });
        points
    }

    /// The landmark error against reference landmarks on the raw scan ((iBUG index, raw
    /// point) pairs), set-matched within each iBUG group, in mm.
    pub fn landmark_errors(&self, template: &Template, reference_raw: &[(usize, Vec3)]) -> Vec<landmarks::GroupError> {
        let reference: Vec<(usize, Vec3)> = reference_raw.iter().map(|&(i, p)| (i, self.output_from_scan.apply(p))).collect();
        landmarks::set_matched_errors(&self.landmarks(template), &reference).into_iter().map(|g| landmarks::GroupError { mean: g.mean * 10.0, ..g }).collect()
    }
}

/// MediaPipe's brows where dlib gave none: each iBUG brow landmark the mean of the upper
/// and lower contour points at its place, the brow's middle line (on james: 5.5 mm from
/// the annotation; the upper chain alone 4.9 mm).
fn mediapipe_brows(mediapipe: &[Option<Vec3>]) -> Vec<(usize, Vec3)> {
    crate::detect::MEDIAPIPE_BROWS
        .iter()
        .filter_map(|&(ibug, upper, lower)| {
            let (u, l) = (mediapipe.get(upper).copied().flatten()?, mediapipe.get(lower).copied().flatten()?);
            Some((ibug, (u + l) * 0.5))
        })
        .collect()
}

/// Runs the landmark detector on the scan frame (its renders need no orientation).
/// A missing detector or one that finds no face leaves the geometry alone to decide.
fn run_detector(frame: &ScanFrame, options: &Options) -> (Option<crate::detect::Detected>, DetectionReport) {
    let Some(detector) = &options.detector else {
        return (None, DetectionReport { status: format!("unavailable: {}", crate::detect::MISSING_DETECTOR), ..Default::default() });
    };
    let t = Instant::now();
    let map = crate::detect::TemplateMap::embedded();
    let result = crate::detect::detect_landmarks(detector, &frame.positions, &frame.scan.triangles, frame.scan.triangle_uvs.as_deref(), options.albedo.as_deref(), &map);
    let seconds = t.elapsed().as_secs_f64();
    match result {
        Ok(Some(d)) => {
            let report = DetectionReport {
                status: "found".into(),
                correspondences: d.correspondences.len(),
                views_tried: d.views_tried,
                score: d.score,
                residual_mm: d.residual_mm,
                pose_difference_deg: None,
                scale_ratio: None,
                seconds,
                brows: String::new(),
                nose: String::new(),
                eyes: String::new(),
                landmarks: Vec::new(),
            };
            (Some(d), report)
        }
        Ok(None) => (None, DetectionReport { status: "no face found".into(), seconds, ..Default::default() }),
        Err(e) => (None, DetectionReport { status: format!("failed: {e}"), seconds, ..Default::default() }),
    }
}

/// The rotation of the scan frame from `--up` (raw axis → +Y) and `--front` (raw axis →
/// +Z); with both, the frame is fully set.
fn axes_rotation(up: Option<Axis>, front: Option<Axis>) -> Result<DMat3, RegisterError> {
    match (up, front) {
        (None, None) => Ok(DMat3::IDENTITY),
        (Some(u), None) => Ok(rotation_between(u.vector(), DVec3::Y)),
        (None, Some(f)) => Ok(rotation_between(f.vector(), DVec3::Z)),
        (Some(u), Some(f)) => {
            if u.index == f.index {
                return Err(RegisterError::Failed(format!("--up {} and --front {} are the same axis", u.name(), f.name())));
            }
            // Rows: the raw vectors that become +X, +Y, +Z.
            let (y, z) = (u.vector(), f.vector());
            let x = y.cross(z);
            Ok(DMat3::from_cols(x, y, z).transpose())
        }
    }
}

/// Standard units a fitted scale snaps to, and how close it must be: a subject's head is
/// within ±20 % of the template's size (adults; docs/registration.md).
pub(crate) const SNAP_UNITS: [Units; 4] = [Units::Mm, Units::Cm, Units::M, Units::In];
pub(crate) const SNAP_RATIO: f64 = 1.25;

/// Centimetres per scan unit from the options and the fitted face's size
/// (`fitted_scale`: its size over the template's, in the prior frame of `prior_cm` per
/// unit).
fn resolve_scale(options: &Options, prior_cm: f64, fitted_scale: f64) -> ScaleReport {
    // If the subject were the template's size, one unit would be this many cm.
    let fitted_cm_per_unit = prior_cm / fitted_scale;
    let base = ScaleReport {
        cm_per_unit: prior_cm,
        unit: options.units,
        source: String::new(),
        fitted_cm_per_unit,
        size_vs_template: fitted_scale,
        unit_ratio: None,
        confidence: String::new(),
    };
    if options.scale.is_some() {
        return ScaleReport { source: "given scale".into(), unit: None, confidence: "given".into(), ..base };
    }
    if options.units.is_some() {
        return ScaleReport { source: "given units".into(), confidence: "given".into(), ..base }.with_ratio(1.0 / fitted_scale);
    }
    let nearest = SNAP_UNITS
        .iter()
        .map(|&u| (u, fitted_cm_per_unit / u.to_cm()))
        .min_by(|a, b| a.1.ln().abs().total_cmp(&b.1.ln().abs()))
        .unwrap();
    if nearest.1.ln().abs() <= SNAP_RATIO.ln() {
        let r = nearest.1;
        let confidence = if r.ln().abs() < 1.1f64.ln() { "high: within 10 % of a standard unit" } else { "medium: within 25 % of a standard unit" };
        ScaleReport { cm_per_unit: nearest.0.to_cm(), unit: Some(nearest.0), source: format!("found: {}", nearest.0.name()), confidence: confidence.into(), ..base }.with_ratio(r)
    } else {
        ScaleReport {
            cm_per_unit: fitted_cm_per_unit,
            unit: None,
            source: "found: arbitrary units".into(),
            confidence: format!("arbitrary: the nearest standard unit ({}) is {:.2}× off, so the subject is taken at the template's size", nearest.0.name(), nearest.1),
            ..base
        }
    }
}

impl ScaleReport {
    fn with_ratio(mut self, r: f64) -> ScaleReport {
        self.unit_ratio = Some(r);
        self
    }
}

/// The identity fit and what it left: the modes' coefficients, the similarity (template
/// → scan frame) and the RMS distance (mm, template units, capped at 1 cm) of the matched
/// `vertices` to the scan.
pub(crate) struct IdentityFit {
    pub coefficients: Vec<f64>,
    pub sim: Similarity,
    pub core_rms_mm: f64,
    /// The fitted identity over the region, template frame.
    pub shape: Vec<Vec3>,
}

/// Fits the identity modes and a similarity increment jointly (Gauss–Newton) from
/// `start`, against closest points of `vertices` (every `stride`-th is matched) and
/// `landmarks` (template vertex, scan-frame point). The one identity fit of registration:
/// the main stage and the initialization's scoring both use it. Distance thresholds are
/// in template units (× the similarity's scale), so it runs in any scan frame; the scan's
/// normals may point either way (the winding is voted at the first iteration).
#[allow(clippy::too_many_arguments)]
pub(crate) fn fit_identity(
    template: &Template,
    basis: &Basis,
    region: &Region,
    frame: &ScanFrame,
    start: Similarity,
    landmarks: &[(u32, Vec3)],
    vertices: &[u32],
    iterations: usize,
    stride: usize,
    prior: f64,
    relaxation: f64,
) -> Result<IdentityFit, RegisterError> {
    let n = region.count;
    let k_modes = basis.k;
    let cos_max = 60f32.to_radians().cos();
    let mut c = vec![0.0f64; k_modes];
    let mut sim = start;
    let mut x_t: Vec<Vec3> = template.neutral.positions[..n].to_vec();
    let chosen: Vec<u32> = vertices.iter().step_by(stride.max(1)).copied().collect();
    let mut winding: Option<f32> = None;
    for it in 0..iterations {
        let nrm_t = region.normals(&x_t);
        let pts: Vec<Vec3> = chosen.iter().map(|&i| sim.apply(x_t[i as usize])).collect();
        let nrm: Vec<Vec3> = chosen.iter().map(|&i| sim.rotate(nrm_t[i as usize])).collect();
        let (lo, hi) = if it == 0 { (0.5, 3.0) } else { (0.2, 1.5) };
        let u = sim.scale as f32;
        let sign = match winding {
            Some(s) => s,
            None => {
                let m = match_all(frame, &pts, &nrm, -1.0, 3.0, lo * u, hi * u);
                let agree: f32 = m.iter().zip(&nrm).filter_map(|(m, n)| m.map(|m| m.normal.dot(*n).signum())).sum();
                *winding.insert(if agree < 0.0 { -1.0 } else { 1.0 })
            }
        };
        let flipped: Vec<Vec3> = nrm.iter().map(|&v| v * sign).collect();
        let m = match_all(frame, &pts, &flipped, cos_max, 3.0, lo * u, hi * u);
        let inv = sim.inverse();
        let valid: Vec<(usize, Vec3, Vec3)> = m
            .iter()
            .zip(&chosen)
            .filter_map(|(mm, &i)| mm.map(|mm| (i as usize, inv.apply(mm.target), inv.rotate(mm.normal))))
            .collect();
        if valid.len() < 100 {
            return Err(RegisterError::Failed(format!(
                "the identity fit found only {} matches between the template and {}: is it a face scan?",
                valid.len(),
                frame.scan.path.display()
            )));
        }
        let lm_t: Vec<(u32, Vec3)> = landmarks.iter().map(|&(v, p)| (v, inv.apply(p))).collect();
        let solved = solve_identity(template, basis, &x_t, &valid, &lm_t, prior)?;
        // Over-relaxation of the coefficients: closest-point updates move the fit along
        // the surface only part of the way per iteration (the last iterations take the
        // plain solution).
        let omega = if it + 3 < iterations { relaxation } else { 1.0 };
        c = c.iter().zip(&solved[..k_modes]).map(|(&old, &new)| old + omega * (new - old)).collect();
        let g = &solved[k_modes..];
        let w = DVec3::new(g[0], g[1], g[2]);
        let increment = Similarity {
            scale: 1.0 + g[6],
            rotation: if w.length() > 0.0 { DMat3::from_axis_angle(w.normalize(), w.length()) } else { DMat3::IDENTITY },
            translation: DVec3::new(g[3], g[4], g[5]),
        };
        sim = sim.then_after(&increment);
        let cf: Vec<f32> = c.iter().map(|&v| v as f32).collect();
        x_t = identity_region(template, &cf, n);
    }
    // What the fit leaves: capped distance of the chosen vertices to the scan.
    let cap = sim.scale as f32;
    let sum: f64 = chosen
        .par_iter()
        .map(|&i| {
            let d = frame.bvh.closest(sim.apply(x_t[i as usize]), cap).map(|h| h.distance_squared.sqrt()).unwrap_or(cap);
            ((d.min(cap) / cap) as f64).powi(2)
        })
        .sum();
    let core_rms_mm = (sum / chosen.len().max(1) as f64).sqrt() * 10.0;
    Ok(IdentityFit { coefficients: c, sim, core_rms_mm, shape: x_t })
}

fn stage_report(stage: &str, t: Instant, frame: &ScanFrame, y: &[Vec3], region: &Region, cos_max: f32) -> StageReport {
    let seconds = t.elapsed().as_secs_f64();
    let nrm = region.normals(y);
    // A fixed rule for every stage so the numbers compare: within 1 cm, normals agree.
    let m = match_all(frame, y, &nrm, cos_max, 1e9, 1.0, 1.0);
    let mut d: Vec<f32> = m.iter().flatten().map(|m| m.distance).collect();
    let matched = d.len() as f64 / y.len() as f64;
    let (mean_mm, p95_mm, max_mm) = stats_mm(&mut d);
    StageReport { stage: stage.into(), seconds, mean_mm, p95_mm, max_mm, matched }
}

/// The identity's region vertices for coefficients `c`.
fn identity_region(template: &Template, c: &[f32], n: usize) -> Vec<Vec3> {
    let mut x = template.neutral.positions[..n].to_vec();
    for (k, &ck) in c.iter().enumerate() {
        if ck != 0.0 {
            for (p, d) in x.iter_mut().zip(&template.identity_mode(k)[..n]) {
                *p += ck * *d;
            }
        }
    }
    x
}

/// Scale of the data terms: residuals are taken as σ = 1 mm, and the sum is normalized to
/// `REFERENCE_POINTS` effective observations — neighbouring residuals are correlated, so
/// counting every vertex as independent would make the prior irrelevant.
const SIGMA_CM: f64 = 0.1;
const REFERENCE_POINTS: f64 = 2000.0;
/// Point-to-point weight relative to point-to-plane: a little keeps the fit from
/// sliding freely along flat regions; more slows the tangential convergence (measured:
/// 0.02 at 20 iterations ≈ 0.1 at 30; 1.0 is 5× worse).
const POINT_TO_POINT: f64 = 0.02;

/// The identity modes over the region, laid out per vertex and axis (`[v][axis][k]`), so
/// a match reads one contiguous block instead of 100 scattered mode arrays.
pub(crate) struct Basis {
    k: usize,
    data: Vec<f64>,
}

impl Basis {
    pub(crate) fn new(template: &Template, n: usize) -> Basis {
        Basis::with_modes(template, n, template.identity_count)
    }

    /// The first `k` modes only (the largest: a coarse identity).
    pub(crate) fn with_modes(template: &Template, n: usize, k: usize) -> Basis {
        let k = k.min(template.identity_count);
        let mut data = vec![0.0; n * 3 * k];
        for m in 0..k {
            for (v, d) in template.identity_mode(m)[..n].iter().enumerate() {
                for a in 0..3 {
                    data[(v * 3 + a) * k + m] = d[a] as f64;
                }
            }
        }
        Basis { k, data }
    }

    fn row(&self, v: usize, axis: usize) -> &[f64] {
        &self.data[(v * 3 + axis) * self.k..(v * 3 + axis + 1) * self.k]
    }
}

/// The MAP identity coefficients for matches `(vertex, target, target normal)` and
/// landmarks `(vertex, target)`, all in the template frame.
fn solve_identity(template: &Template, basis: &Basis, current: &[Vec3], matches: &[(usize, Vec3, Vec3)], landmarks: &[(u32, Vec3)], prior: f64) -> Result<Vec<f64>, RegisterError> {
    use faer::{Accum, Mat, Par};
    let km = basis.k;
    // Unknowns: the km coefficients, then a small rotation ω, a translation τ and a scale
    // change σ of the similarity, linearized at the current shape (x + ω×x + τ + σx):
    // solving them jointly converges far faster than alternating with Umeyama.
    let k = km + 7;
    let rigid = |v: usize, axis: usize| -> [f64; 7] {
        let x = current[v].as_dvec3();
        let mut r = [0.0; 7];
        // (ω × x)_axis
        match axis {
            0 => { r[1] = x.z; r[2] = -x.y; }
            1 => { r[0] = -x.z; r[2] = x.x; }
            _ => { r[0] = x.y; r[1] = -x.x; }
        }
        r[3 + axis] = 1.0;
        r[6] = x[axis];
        r
    };
    let neutral = &template.neutral.positions;
    let w_data = REFERENCE_POINTS / matches.len() as f64 / (SIGMA_CM * SIGMA_CM);
    // σ_landmark = 2 mm, weighted as a tenth of the reference observations.
    let w_lm = if landmarks.is_empty() { 0.0 } else { 0.1 * REFERENCE_POINTS / landmarks.len() as f64 / (0.2 * 0.2) };
    // Rows of the weighted least-squares system (√w · a, √w · b), then H = AᵀA, g = Aᵀb
    // by faer's matrix product.
    let rows = 4 * matches.len() + 3 * landmarks.len();
    // Aᵀ, column-major: each row of A is one contiguous column here.
    let mut at = Mat::<f64>::zeros(k, rows);
    let mut b = Mat::<f64>::zeros(rows, 1);
    let mut r = 0;
    let (sd, sp, sl) = (w_data.sqrt(), (w_data * POINT_TO_POINT).sqrt(), w_lm.sqrt());
    for &(v, q, nq) in matches {
        let res = (q - neutral[v]).as_dvec3();
        let n = nq.as_dvec3();
        let (rx, ry, rz) = (basis.row(v, 0), basis.row(v, 1), basis.row(v, 2));
        let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
        for m in 0..km {
            col[m] = sd * (n.x * rx[m] + n.y * ry[m] + n.z * rz[m]);
        }
        let (g0, g1, g2) = (rigid(v, 0), rigid(v, 1), rigid(v, 2));
        for j in 0..7 {
            col[km + j] = sd * (n.x * g0[j] + n.y * g1[j] + n.z * g2[j]);
        }
        b[(r, 0)] = sd * n.dot(res);
        r += 1;
        for axis in 0..3 {
            let row = basis.row(v, axis);
            let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
            for m in 0..km {
                col[m] = sp * row[m];
            }
            let g = rigid(v, axis);
            for j in 0..7 {
                col[km + j] = sp * g[j];
            }
            b[(r, 0)] = sp * res[axis];
            r += 1;
        }
    }
    for &(v, q) in landmarks {
        let res = (q - neutral[v as usize]).as_dvec3();
        for axis in 0..3 {
            let row = basis.row(v as usize, axis);
            let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
            for m in 0..km {
                col[m] = sl * row[m];
            }
            let g = rigid(v as usize, axis);
            for j in 0..7 {
                col[km + j] = sl * g[j];
            }
            b[(r, 0)] = sl * res[axis];
            r += 1;
        }
    }
    let mut h = Mat::<f64>::zeros(k, k);
    let mut g = Mat::<f64>::zeros(k, 1);
    faer::linalg::matmul::matmul(&mut h, Accum::Replace, &at, at.transpose(), 1.0, Par::rayon(0));
    faer::linalg::matmul::matmul(&mut g, Accum::Replace, &at, &b, 1.0, Par::rayon(0));
    let mut hv = vec![0.0; k * k];
    for i in 0..k {
        for j in 0..k {
            hv[i * k + j] = h[(i, j)];
        }
        // The prior on the coefficients; the similarity increments only get a tiny ridge.
        hv[i * k + i] += if i < km { prior } else { 1e-9 * (1.0 + hv[i * k + i]) };
    }
    let gv: Vec<f64> = (0..k).map(|i| g[(i, 0)]).collect();
    dense_spd_solve(&hv, &gv, k)
}

/// The weight of a held landmark (the detected brows) in every non-rigid step: twice a
/// matched vertex's (the first level's landmark weight, kept). Not in the detail step.
/// (As a constraint, 1e3 in the non-rigid and detail steps, the registered brows reached
/// the detected ones on james but dragged the eyes: james 2.67 mm mean, eyes 1.64 → 2.10;
/// demoFace 2.83 → 3.10, its inner eye corners 3.1 → 3.6 mm.)
const BROW_WEIGHT: f64 = 2.0;

/// The weight of a constraint in [`landmark_pass`] (the detected brows, the held lids): far
/// above a matched vertex's 1.
const CONSTRAINT_WEIGHT: f64 = 1e3;
/// Vertices this near (cm, template rest shape) to an eye landmark vertex (36–47) are the
/// lids [`landmark_pass`] holds: the lid margin and the skin just above and below it.
const LID_RADIUS_CM: f32 = 0.5;
/// Closest-point rounds of [`landmark_pass`].
const BROW_PASS_ITERATIONS: usize = 2;

/// The lid vertices [`landmark_pass`] holds in place ([`LID_RADIUS_CM`]) around the eye
/// landmarks `eye_landmarks` (iBUG indices).
fn lid_vertices(template: &Template, region: &Region, eye_landmarks: &[usize]) -> Vec<usize> {
    let neutral = &template.neutral.positions;
    let eye: Vec<Vec3> = eye_landmarks.iter().map(|&i| neutral[template.landmarks()[i] as usize]).collect();
    (0..region.count).filter(|&i| eye.iter().any(|e| e.distance(neutral[i]) <= LID_RADIUS_CM)).collect()
}

/// An eye less open than this many standard deviations below the template population's
/// mean carries no evidence of its lids (3 sd: under a normal law, one identity in 740).
const CLOSED_EYE_SD: f32 = 3.0;

/// The eyes (0 right, 1 left) whose registered lids are less open than any face the model
/// knows ([`CLOSED_EYE_SD`]). A scan whose eyes are one smooth membrane (flame-fitting's:
/// no lid edge in the geometry) has nothing to hold the template's open fissure, and the
/// levels narrow and close it (flame: 0.27 / 0.29 against the population's 0.48 ± 0.04,
/// 4.6–5.1 sd below; every other real scan here within 2.6 sd, docs/real-scans.md). A scan
/// whose eyes are closed keeps the template's open fissure (its closed lids are a surface
/// the open lids match without moving), so this is not an eye-closure test.
fn closed_eyes(template: &Template, lm_vertices: &[u32], y: &[Vec3], report: &mut DetectionReport) -> Vec<usize> {
    let (mean, sd) = crate::features::population_openness(template, lm_vertices);
    let open: Vec<f32> = crate::features::EYES.iter().map(|eye| crate::features::eye_openness(&eye.map(|i| y[lm_vertices[i] as usize]))).collect();
    let closed: Vec<usize> = (0..2).filter(|&k| open[k] < mean - CLOSED_EYE_SD * sd).collect();
    let figures = format!("openness right {:.2}, left {:.2}; the template's identities {mean:.2} ± {sd:.2}", open[0], open[1]);
    report.eyes = match closed.as_slice() {
        [] => format!("registered ({figures})"),
        k => format!(
            "{} less open than {CLOSED_EYE_SD} sd below the population ({figures}): no lid evidence, the population's eye placed by the skin around it",
            k.iter().map(|&k| ["right", "left"][k]).collect::<Vec<_>>().join(" and ")
        ),
    };
    closed
}

/// How far from an eye's landmarks (their centroid, template rest shape) the skin that
/// places the population's eye reaches: about the orbit's rim (the orbital opening is
/// about 4 cm wide and 3.5 cm tall), so the brow's underside, the nose's side and the
/// upper cheek, with the lids themselves ([`LID_RADIUS_CM`]) left out.
const ORBIT_RADIUS_CM: f32 = 2.0;

/// The population's eye landmarks (iBUG 36–47) placed by the skin around each eye: the
/// mean face's landmark vertices of each eye moved by the rigid motion that fits the mean
/// face's skin around that eye (within [`ORBIT_RADIUS_CM`] of it, outside its lids) onto
/// the registered skin there. The mean face, not the identity fit: the fit has followed
/// the membrane that closed the eye (its eyes 4.19 mm from flame's annotation). Each eye
/// by its own orbit, not both by a similarity of the brows, nose and mouth: measured where
/// the annotated eyes are open (so the estimate can be checked against them), the orbit
/// places the mean face's eyes 1.70 / 2.43 mm from james's annotation and 2.17 / 1.94
/// from demoFace's, the brows, nose and mouth 4.07 / 3.45 and 5.85 / 5.58
/// (docs/real-scans.md); rigid, because the eye's size is the population's.
fn population_eye(template: &Template, lm_vertices: &[u32], y: &[Vec3]) -> Result<Vec<Vec3>, RegisterError> {
    let neutral = &template.neutral.positions;
    let mut placed = Vec::with_capacity(12);
    for (k, eye) in crate::features::EYES.iter().enumerate() {
        let points: Vec<Vec3> = eye.iter().map(|&i| neutral[lm_vertices[i] as usize]).collect();
        let centre = points.iter().copied().sum::<Vec3>() / points.len() as f32;
        let orbit: Vec<usize> = (0..y.len())
            .filter(|&v| neutral[v].distance(centre) <= ORBIT_RADIUS_CM && points.iter().all(|p| p.distance(neutral[v]) > LID_RADIUS_CM))
            .collect();
        let x: Vec<DVec3> = orbit.iter().map(|&v| neutral[v].as_dvec3()).collect();
        let t: Vec<DVec3> = orbit.iter().map(|&v| y[v].as_dvec3()).collect();
        let motion = umeyama(&x, &t, &vec![1.0; x.len()], false)
            .ok_or_else(|| RegisterError::Failed(format!("the registered skin around the {} eye is degenerate", ["right", "left"][k])))?;
        placed.extend(points.iter().map(|&p| motion.apply(p)));
    }
    Ok(placed)
}

/// After the non-rigid levels: landmark vertices (`targets`: dlib's brows, the nose line
/// from the scan's profile) pulled onto their targets as constraints while the lids are
/// held where the levels put them, from the current shape at stiffness `alpha` with the
/// closest-point data term.
///
/// The levels hold the brows only at [`BROW_WEIGHT`] (james's registered brows 3.65 mm from
/// the annotation against the detector's 2.56); held as constraints through every level,
/// the coarse levels' wide membrane dragged the lids along (james's eyes 1.64 → 2.10 mm).
/// Here the lids stay, so only the skin between brow and lid stretches, as it does when
/// a brow moves. `alpha` is the schedule's coarsest stiffness: at the finest one (1) each
/// constrained vertex moved alone and folded the triangles around it (docs/real-scans.md).
fn landmark_pass(region: &Region, frame: &ScanFrame, y: &[Vec3], targets: &[(usize, Vec3)], lids: &[usize], alpha: f64, cos_max: f32) -> Result<Vec<Vec3>, RegisterError> {
    let mut y = y.to_vec();
    for _ in 0..BROW_PASS_ITERATIONS {
        let nrm = region.normals(&y);
        let m = match_all(frame, &y, &nrm, cos_max, 3.0, 0.15, 0.6);
        let held: Vec<(usize, Vec3, f64)> =
            targets.iter().map(|&(v, p)| (v, p, CONSTRAINT_WEIGHT)).chain(lids.iter().map(|&i| (i, y[i], CONSTRAINT_WEIGHT))).collect();
        y = nicp_step(region, &y, &m, &[], alpha, 0.0, &held)?;
    }
    Ok(y)
}

/// One non-rigid step: displacements `d` from `y0` minimizing
/// `Σ w |y0 + d − q|² + α Σ_edges |d_i − d_j|² + β Σ_landmarks |y0 + d − L|² + Σ_held w_h |y0 + d − H|² + ε|d|²`;
/// `held`: (vertex, target, weight), the weight constant (not faded with the stiffness).
fn nicp_step(
    region: &Region,
    y0: &[Vec3],
    m: &[Option<Match>],
    landmarks: &[(usize, Vec3)],
    alpha: f64,
    beta: f64,
    held: &[(usize, Vec3, f64)],
) -> Result<Vec<Vec3>, RegisterError> {
    let n = region.count;
    // ε keeps vertices of a patch with no match at all (a large hole) determined.
    let eps = 1e-6;
    let mut diag = vec![eps; n];
    let mut rhs = vec![0.0f64; 3 * n];
    for (i, mm) in m.iter().enumerate() {
        if let Some(mm) = mm {
            diag[i] += 1.0;
            let r = (mm.target - y0[i]).as_dvec3();
            for a in 0..3 {
                rhs[a * n + i] += r[a];
            }
        }
    }
    for (v, p, w) in landmarks.iter().map(|&(v, p)| (v, p, beta)).chain(held.iter().copied()) {
        diag[v] += w;
        let r = (p - y0[v]).as_dvec3();
        for a in 0..3 {
            rhs[a * n + v] += w * r[a];
        }
    }
    let mut trip = Vec::with_capacity(n + region.adj.len() / 2);
    for i in 0..n {
        let nb = region.neighbours(i);
        trip.push(Triplet::new(i, i, diag[i] + alpha * nb.len() as f64));
        for &j in nb {
            if (j as usize) < i {
                trip.push(Triplet::new(i, j as usize, -alpha));
            }
        }
    }
    let solver = SparseSpd::new(n, &trip, "non-rigid ICP")?;
    solver.solve(&mut rhs, 3);
    Ok((0..n).map(|i| y0[i] + DVec3::new(rhs[i], rhs[n + i], rhs[2 * n + i]).as_vec3()).collect())
}

/// The Laplacian detail step: `argmin ‖L x − L y‖² + w Σ_matched |x − q|²` with the
/// uniform Laplacian `L = I − D⁻¹A`: the surface is pulled onto the scan while its
/// Laplacian coordinates (local shape) stay those of the non-rigid result.
fn detail_step(region: &Region, y: &[Vec3], m: &[Option<Match>], weight: f64) -> Result<Vec<Vec3>, RegisterError> {
    let n = region.count;
    // Row i of L: +1 at i, −1/deg at each neighbour.
    let row = |i: usize| -> Vec<(usize, f64)> {
        let nb = region.neighbours(i);
        let mut r = vec![(i, 1.0)];
        if !nb.is_empty() {
            let w = 1.0 / nb.len() as f64;
            r.extend(nb.iter().map(|&j| (j as usize, -w)));
        }
        r
    };
    let mut trip = Vec::new();
    // δ = L y, rhs = Lᵀ δ + w q.
    let mut rhs = vec![0.0f64; 3 * n];
    for i in 0..n {
        let r = row(i);
        let delta: DVec3 = r.iter().map(|&(j, w)| y[j].as_dvec3() * w).sum();
        for &(a, wa) in &r {
            for a3 in 0..3 {
                rhs[a3 * n + a] += wa * delta[a3];
            }
            for &(b, wb) in &r {
                if b <= a {
                    trip.push(Triplet::new(a, b, wa * wb));
                }
            }
        }
    }
    for i in 0..n {
        let mut d = 1e-6;
        if let Some(mm) = m[i] {
            d += weight;
            for a3 in 0..3 {
                rhs[a3 * n + i] += weight * mm.target[a3] as f64;
            }
        } else {
            // Unmatched vertices keep their place softly (a hole gives no target).
            d += 1e-3 * weight;
            for a3 in 0..3 {
                rhs[a3 * n + i] += 1e-3 * weight * y[i][a3] as f64;
            }
        }
        trip.push(Triplet::new(i, i, d));
    }
    let solver = SparseSpd::new(n, &trip, "Laplacian detail step")?;
    solver.solve(&mut rhs, 3);
    Ok((0..n).map(|i| DVec3::new(rhs[i], rhs[n + i], rhs[2 * n + i]).as_vec3()).collect())
}

/// Parts that move as one piece (their shape is the identity's): the mouth interior
/// and the eyeballs. Every other secondary vertex (sockets, lacrimal fluid, eye blend
/// and occlusion, lashes) follows the face vertices near it.
const RIGID_PARTS: [&str; 4] = ["GumsTongue", "Teeth", "EyeballLeft", "EyeballRight"];

/// Moves the vertices from `n` on by the non-rigid displacement of the nearest Face
/// vertices (inverse-distance weights over the 8 nearest, in the identity fit).
fn place_secondary(template: &Template, y0: &[Vec3], full: &mut [Vec3], n: usize) {
    let face_end = template.part("Face").map(|p| p.vertices.end as usize).unwrap_or(n).min(n);
    let disp: Vec<Vec3> = (0..face_end).map(|i| full[i] - y0[i]).collect();
    let moved: Vec<Vec3> = (n..full.len())
        .into_par_iter()
        .map(|v| {
            let p = y0[v];
            let mut best: Vec<(f32, usize)> = Vec::with_capacity(9);
            for (i, q) in y0[..face_end].iter().enumerate() {
                let d = (*q - p).length_squared();
                if best.len() < 8 || d < best[best.len() - 1].0 {
                    let at = best.partition_point(|b| b.0 < d);
                    best.insert(at, (d, i));
                    best.truncate(8);
                }
            }
            let (mut sum, mut wsum) = (Vec3::ZERO, 0.0);
            for &(d, i) in &best {
                let w = 1.0 / (d + 1e-4);
                sum += disp[i] * w;
                wsum += w;
            }
            sum / wsum
        })
        .collect();
    let mut offset = moved;
    for name in RIGID_PARTS {
        if let Some(part) = template.part(name) {
            let r = part.vertices.start as usize - n..part.vertices.end as usize - n;
            let mean = offset[r.clone()].iter().sum::<Vec3>() / r.len() as f32;
            offset[r].iter_mut().for_each(|o| *o = mean);
        }
    }
    for (k, o) in offset.iter().enumerate() {
        full[n + k] = y0[n + k] + *o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{make_scan, motion, ScanOptions};
    use facerig_core::{LoadOptions, Silent};

    /// The template region as a scan (cm, the template's axes), with its search structure.
    fn template_frame(template: &Template) -> ScanFrame {
        frame_of(template, &template.neutral.positions)
    }

    /// The template region at `positions` (template vertices) as a scan.
    fn frame_of(template: &Template, positions: &[Vec3]) -> ScanFrame {
        let s = make_scan(
            template,
            positions,
            &ScanOptions {
                subdivision: 1,
                jitter: 0.0,
                holes: 0,
                hole_radius_cm: 0.0,
                neck_cut_y: None,
                noise_mm: 0.0,
                units: Units::Cm,
                motion: motion(DMat3::IDENTITY, DVec3::ZERO),
                albedo_size: None,
                layout: Default::default(),
                seed: 1,
            },
        );
        ScanFrame::new(Scan::from_mesh(&s.mesh, Path::new("template.obj")).unwrap(), Similarity::IDENTITY)
    }

    /// The nose line on the template itself (its face frame is the identity): the tip at
    /// the depth of the template's most anterior nose vertex, the nasion at the depth of
    /// the deepest midline vertex between the tip and the brows, the bridge points between
    /// them in order, all on the surface.
    #[test]
    fn nose_line_follows_the_profile() {
        let template = Template::load(&LoadOptions::default(), &Silent).unwrap();
        let region = Region::new(&template);
        let frame = template_frame(&template);
        let y: Vec<Vec3> = template.neutral.positions[..region.count].to_vec();
        let lm = template.landmarks();
        let line = crate::features::nose_line(&frame, &DMat3::IDENTITY, &y, lm).unwrap();
        assert_eq!(line.map(|l| l.0), [27, 28, 29, 30]);
        let tip = y[lm[30] as usize];
        let front = (0..region.count).filter(|&i| (y[i] - tip).truncate().length() < 1.0).map(|i| y[i].z).fold(f32::MIN, f32::max);
        assert!((line[3].1.z - front).abs() < 0.03, "tip depth {} against the most anterior vertex's {front}", line[3].1.z);
        assert!((line[3].1 - tip).truncate().length() < 0.5, "tip {:?} far from the tip vertex {tip:?}", line[3].1);
        let brow_y = lm[17..27].iter().map(|&v| y[v as usize].y).sum::<f32>() / 10.0;
        let deepest = (0..region.count)
            .filter(|&i| (y[i].x - line[3].1.x).abs() < 0.1 && y[i].y > tip.y + 1.0 && y[i].y < brow_y && y[i].z > tip.z - 4.0)
            .map(|i| y[i].z)
            .fold(f32::MAX, f32::min);
        assert!((line[0].1.z - deepest).abs() < 0.05, "nasion depth {} against the deepest midline vertex's {deepest}", line[0].1.z);
        assert!(line[0].1.y > line[1].1.y && line[1].1.y > line[2].1.y && line[2].1.y > line[3].1.y, "{line:?}");
        for (i, p) in line {
            let d = frame.closest(p, 1.0).map(|m| m.distance * 10.0);
            assert!(d.is_some_and(|d| d < 0.3), "{i} is {d:?} mm off the surface");
        }
    }

    /// The mouth opening on the template: its neutral's lips are closed (within the gate's
    /// 6 mm), jawOpen's are centimetres apart (the skin scan has no mouth inside) and the
    /// gate refuses it.
    #[test]
    fn an_open_mouth_is_measured() {
        let template = Template::load(&LoadOptions::default(), &Silent).unwrap();
        let region = Region::new(&template);
        let lm = template.landmarks();
        let closed = crate::features::mouth_opening(&template_frame(&template), &DMat3::IDENTITY, &template.neutral.positions[..region.count], lm).unwrap() * 10.0;
        assert!(closed < 2.0, "the template's closed lips measured {closed:.1} mm apart");
        let mut open = template.neutral.positions.clone();
        template.blendshape("jawOpen").expect("the template has jawOpen").add_to(&mut open, 1.0);
        let gap = crate::features::mouth_opening(&frame_of(&template, &open), &DMat3::IDENTITY, &open[..region.count], lm).unwrap() * 10.0;
        let lips = (open[lm[51] as usize].y - open[lm[57] as usize].y) * 10.0;
        assert!(gap as f64 > crate::quality::limits::MOUTH_OPENING_MM && gap < lips, "jawOpen's lips measured {gap:.1} mm apart (outer lips {lips:.1} mm)");
    }

    /// The template's own eyes are as open as its population's; an eye whose lids the fit
    /// closed (its lid points pulled halfway to the corner line, as on a membrane scan) is
    /// found, the other is not; and the population's eye placed on the template is its own.
    #[test]
    fn a_closed_registered_eye_is_found_and_replaced() {
        let template = Template::load(&LoadOptions::default(), &Silent).unwrap();
        let lm = template.landmarks().to_vec();
        let mut y: Vec<Vec3> = template.neutral.positions.clone();
        let (mean, sd) = crate::features::population_openness(&template, &lm);
        assert!((0.40..0.56).contains(&mean) && (0.02..0.08).contains(&sd), "population openness {mean} ± {sd}");
        let mut report = DetectionReport::default();
        assert!(closed_eyes(&template, &lm, &y, &mut report).is_empty(), "{}", report.eyes);
        // Close the right eye: its lid points halfway to the line between its corners.
        let [c0, _, _, c1, _, _] = crate::features::EYES[0].map(|i| y[lm[i] as usize]);
        for i in [37, 38, 40, 41] {
            let p = y[lm[i] as usize];
            let chord = c1 - c0;
            let on_line = c0 + chord * ((p - c0).dot(chord) / chord.length_squared());
            y[lm[i] as usize] = on_line + (p - on_line) * 0.5;
        }
        assert_eq!(closed_eyes(&template, &lm, &y, &mut report), vec![0], "{}", report.eyes);
        assert!(report.eyes.starts_with("right less open"), "{}", report.eyes);
        let region = Region::new(&template);
        let skin = &template.neutral.positions[..region.count];
        let placed = population_eye(&template, &lm, skin).unwrap();
        for (k, p) in placed.iter().enumerate() {
            let e = p.distance(template.neutral.positions[lm[36 + k] as usize]) * 10.0;
            assert!(e < 1e-3, "landmark {}: {e} mm from the template's own", 36 + k);
        }
        // Each eye follows the skin around it, not the other eye's: the right orbit's skin
        // moved 3 mm towards the nose takes the right eye with it and leaves the left.
        let right = crate::features::EYES[0].map(|i| skin[lm[i] as usize]);
        let centre = right.iter().copied().sum::<Vec3>() / 6.0;
        let shift = Vec3::new(0.3, 0.0, 0.0);
        let moved: Vec<Vec3> = skin.iter().map(|&p| if p.distance(centre) < 2.5 { p + shift } else { p }).collect();
        let placed = population_eye(&template, &lm, &moved).unwrap();
        for (k, p) in placed.iter().enumerate() {
            let expected = skin[lm[36 + k] as usize] + if k < 6 { shift } else { Vec3::ZERO };
            let e = p.distance(expected) * 10.0;
            assert!(e < 1e-2, "landmark {}: {e} mm from where its orbit puts it", 36 + k);
        }
    }

    /// The brow pass on the template itself: brow targets 3 mm below each brow landmark
    /// vertex, on the surface. The brows reach them, the lids stay, no triangle folds.
    #[test]
    fn brow_pass_moves_the_brows_not_the_lids() {
        let template = Template::load(&LoadOptions::default(), &Silent).unwrap();
        let region = Region::new(&template);
        let frame = template_frame(&template);
        let y: Vec<Vec3> = template.neutral.positions[..region.count].to_vec();
        let brows: Vec<(usize, Vec3)> = template.landmarks()[17..27]
            .iter()
            .map(|&v| (v as usize, frame.closest(y[v as usize] - Vec3::Y * 0.3, 1.0).expect("surface below the brow").target))
            .collect();
        let lids = lid_vertices(&template, &region, &(36..48).collect::<Vec<_>>());
        assert!(lids.len() > 100, "{} lid vertices", lids.len());
        let cos_max = 60f32.to_radians().cos();
        let out = landmark_pass(&region, &frame, &y, &brows, &lids, Options::default().stiffness[0], cos_max).unwrap();
        for &(v, p) in &brows {
            let e = out[v].distance(p) * 10.0;
            assert!(e < 0.5, "brow vertex {v} is {e:.2} mm from its target (moved {:.2} mm)", out[v].distance(y[v]) * 10.0);
        }
        let lid_moved = lids.iter().map(|&i| out[i].distance(y[i]) * 10.0).fold(0.0f32, f32::max);
        assert!(lid_moved < 0.2, "a lid vertex moved {lid_moved:.2} mm");
        let (before, after) = (region.normals(&y), region.normals(&out));
        let folded = before.iter().zip(&after).filter(|(a, b)| a.dot(**b) < 0.5).count();
        assert_eq!(folded, 0, "{folded} vertex normals turned by more than 60°");
    }
}
