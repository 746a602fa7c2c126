//! The automatic initialization (docs/registration.md, "Initialization"): where the
//! template sits on the scan, turned how and at what scale, with no landmarks and no
//! trust in the scan's units or axes.
//!
//! 1. **Starts**: rotations covering the whole rotation group (a super-Fibonacci sample,
//!    Alexa 2022) plus 24 turns about the scan's mirror-symmetry plane normal (for heads
//!    the sagittal plane), each at four scale hypotheses relative to the scan's size.
//! 2. **Coarse ICP**: a short two-sided ICP with scale from every start, with capped
//!    distances so that whatever the scan holds beyond the face (shoulders, hair, a
//!    plinth) or lacks of the head (a face-only patch) neither pulls nor scores. The
//!    template side uses only the *face core* (eyes, nose, mouth, brows, cheeks), which
//!    every face scan covers.
//! 3. **Identity scoring**: the best distinct poses each get a short identity fit (the
//!    same Gauss–Newton solve as the main fit, `register::fit_identity`), and the one
//!    whose fitted identity explains the face core best wins. A wrong pose or scale can
//!    match the scan's surface locally, but no plausible face explains it there.
//!
//! Every distance is measured in template units (divided by the start's scale), so the
//! scores of different scales compare, and the result's scale is continuous: the units
//! are found from it afterwards (`register::resolve_units`).

use crate::bvh::Bvh;
use crate::register::{fit_identity, Basis, Region, ScanFrame};
use crate::rigid::{umeyama, Similarity};
use crate::scan::rotation_between;
use crate::RegisterError;
use facerig_core::{Progress, Template};
use glam::{DMat3, DQuat, DVec3, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::Serialize;

/// The template's face core: the Face vertices near the non-jaw landmarks.
pub(crate) struct FaceCore {
    pub vertices: Vec<u32>,
    pub center: Vec3,
    /// Template centimetres.
    pub radius: f32,
}

impl FaceCore {
    pub fn new(template: &Template, region: &Region) -> FaceCore {
        let p = &template.neutral.positions;
        let lm = template.landmarks();
        // Multi-PIE 17..68: brows, nose, eyes, mouth (the jaw line 0..17 is left out).
        let inner: Vec<Vec3> = lm.iter().skip(17).map(|&v| p[v as usize]).collect();
        let center = inner.iter().sum::<Vec3>() / inner.len().max(1) as f32;
        let spread = inner.iter().map(|q| q.distance(center)).fold(0.0f32, f32::max);
        let radius = 1.2 * spread;
        let face_end = template.part("Face").map(|f| f.vertices.end as usize).unwrap_or(region.count).min(region.count);
        let vertices = (0..face_end as u32).filter(|&v| p[v as usize].distance(center) <= radius).collect();
        FaceCore { vertices, center, radius }
    }

    /// The core's RMS radius (about its centroid) in a shape of the template's topology.
    pub fn rms_size(&self, shape: impl Fn(usize) -> Vec3) -> f64 {
        rms_radius(&self.vertices.iter().map(|&v| shape(v as usize)).collect::<Vec<_>>()).1
    }
}

/// The centroid of `points` and their RMS distance to it.
pub(crate) fn rms_radius(points: &[Vec3]) -> (DVec3, f64) {
    let n = points.len().max(1) as f64;
    let m = points.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / n;
    (m, (points.iter().map(|p| (p.as_dvec3() - m).length_squared()).sum::<f64>() / n).sqrt())
}

/// One scored pose of the template on the scan (template cm → scan frame).
#[derive(Clone, Copy, Debug)]
struct Pose {
    score: f64,
    sim: Similarity,
}

/// What the initialization found and how sure it is.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct InitReport {
    /// "landmarks", "auto" or "auto+detected landmarks".
    pub method: String,
    pub starts: usize,
    /// Score of the kept pose: RMS of the face core's capped distance to the scan after
    /// the scoring identity fit (mm, template units); with landmarks, NaN.
    pub best_score_mm: f64,
    /// The best pose that differs from the kept one (> 25° apart, or > 15 % in scale, or
    /// more than 2 cm away), and its score.
    pub runner_up_score_mm: Option<f64>,
    /// `runner_up / best`: near 1 means the orientation (or scale) was ambiguous.
    pub runner_up_margin: Option<f64>,
    /// How far the runner-up pose lies from the kept one: degrees and scale ratio.
    pub runner_up_angle_deg: Option<f64>,
    pub runner_up_scale_ratio: Option<f64>,
    /// Landmark residual after the initial similarity (mm), with landmarks.
    pub landmark_rms_mm: Option<f64>,
    /// Mirror residual of the scan's symmetry plane (mm, scan frame), when searched.
    pub symmetry_mm: Option<f64>,
    pub seconds: f64,
}

/// Restrictions on the search from `--up` / `--front`: the template axis must land
/// within 45° of the scan-frame axis given (the frame already has them turned to +Y/+Z).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct AxisPrior {
    pub up: bool,
    pub front: bool,
}

/// Rotations spread evenly over SO(3): the super-Fibonacci spiral (Alexa, "Super-Fibonacci
/// Spirals: Fast, Low-Discrepancy Sampling of SO(3)", CVPR 2022).
fn super_fibonacci(n: usize) -> Vec<DMat3> {
    let phi = 2f64.sqrt();
    let psi = 1.533_751_168_755_204_3;
    (0..n)
        .map(|i| {
            let s = i as f64 + 0.5;
            let r = (s / n as f64).sqrt();
            let big_r = (1.0 - s / n as f64).sqrt();
            let alpha = std::f64::consts::TAU * s / phi;
            let beta = std::f64::consts::TAU * s / psi;
            DMat3::from_quat(DQuat::from_xyzw(r * alpha.sin(), r * alpha.cos(), big_r * beta.sin(), big_r * beta.cos()).normalize())
        })
        .collect()
}

/// Angle between two rotations (degrees).
pub(crate) fn rotation_distance_deg(a: &DMat3, b: &DMat3) -> f64 {
    let m = a.transpose() * *b;
    ((m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0) * 0.5).clamp(-1.0, 1.0).acos().to_degrees()
}

fn distinct(a: &Similarity, b: &Similarity) -> bool {
    rotation_distance_deg(&a.rotation, &b.rotation) > 25.0
        || (a.scale / b.scale).ln().abs() > 0.15_f64.ln_1p()
        || (a.translation - b.translation).length() > 2.0 * a.scale.min(b.scale)
}

/// Rotations sampled for the search.
const ROTATIONS: usize = 96;
/// Start positions along the scan's profile per scale (for the symmetry-plane rotations).
const PROFILE_CENTRES: usize = 6;
/// Scale hypotheses relative to the face-core-to-scan size ratio: a face-only patch is
/// about the core's size, a head 1.5×, a head with shoulders 2–4×. Neighbours are 1.38×
/// apart and each start's ICP may move its scale by 0.8–1.25×, so the range is covered.
const SCALE_HYPOTHESES: [f64; 5] = [1.0, 0.72, 0.52, 0.37, 0.27];
/// Poses refined after the coarse pass, and scored by an identity fit after that.
const REFINED: usize = 16;
const SCORED: usize = 5;

/// Gauss–Newton iterations and modes of the scoring identity fit.
const SCORING_ITERATIONS: usize = 10;
const SCORING_MODES: usize = 20;

/// Whether a detected face narrows the rotations searched (measured on demoFace: the
/// pose search 3.9 → 1.2 s, the same pose).
const DETECTOR_NARROWS: bool = true;

/// Poses judged again with the full identity.
const ARBITRATED: usize = 3;
const ARBITRATION_ITERATIONS: usize = 12;

/// Score (mm) of a pose that explains none of the scan around the face.
const UNEXPLAINED_MM: f64 = 4.0;

/// The fraction of the scan samples near the fitted face (within 1.2 core radii of its
/// centre) that lie within 5 mm (template units) of the fitted identity's surface: a pose
/// on the wrong place leaves the scan's own face beside it unexplained.
fn scan_explained(region: &Region, shape: &[Vec3], sim: &Similarity, core: &FaceCore, samples: &[Vec3]) -> f64 {
    let bvh = Bvh::new(shape, &region.triangles);
    let inv = sim.inverse();
    let centre = core.vertices.iter().map(|&v| shape[v as usize]).sum::<Vec3>() / core.vertices.len().max(1) as f32;
    let near: Vec<Vec3> = samples.iter().map(|&p| inv.apply(p)).filter(|p| p.distance(centre) <= 1.2 * core.radius).collect();
    if near.len() < 20 {
        return 0.0;
    }
    near.par_iter().filter(|&&p| bvh.closest(p, 0.5).is_some()).count() as f64 / near.len() as f64
}

/// The identity prior in the score: 0.5 mm per σ of per-mode RMS beyond 1.5.
fn identity_penalty_mm(c: &[f64]) -> f64 {
    let rms = (c.iter().map(|x| x * x).sum::<f64>() / c.len().max(1) as f64).sqrt();
    0.5 * (rms - 1.5).max(0.0)
}

/// The standard units as a prior on the scale: a pose whose scale makes the scan's unit
/// no standard one (beyond the ±25 % a head's size varies) pays `UNIT_PENALTY_MM` of
/// score per factor 2 beyond that. Scans in arbitrary units pay it at every pose alike;
/// it only breaks near-ties, the shape decides.
const UNIT_PENALTY_MM: f64 = 1.0;
fn unit_penalty_mm(prior_cm: f64, scale: f64) -> f64 {
    let cm_per_unit = prior_cm / scale;
    let off = crate::register::SNAP_UNITS.iter().map(|u| (cm_per_unit / u.to_cm()).ln().abs()).fold(f64::INFINITY, f64::min);
    UNIT_PENALTY_MM * (off - crate::register::SNAP_RATIO.ln()).max(0.0) / std::f64::consts::LN_2
}

/// The automatic initialization; returns the template → scan-frame similarity.
pub(crate) fn auto_init(
    template: &Template,
    region: &Region,
    core: &FaceCore,
    basis: &Basis,
    frame: &ScanFrame,
    prior: AxisPrior,
    prior_cm: f64,
    detected_pose: Option<Similarity>,
    seed: u64,
    progress: &dyn Progress,
) -> Result<(Similarity, InitReport), RegisterError> {
    let started = std::time::Instant::now();
    let neutral = &template.neutral.positions[..region.count];
    let tbvh = Bvh::new(neutral, &region.triangles);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut used: Vec<u32> = frame.scan.triangles.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    used.shuffle(&mut rng);
    let core_points: Vec<Vec3> = core.vertices.iter().map(|&v| neutral[v as usize]).collect();
    let coarse_t: Vec<Vec3> = core_points.iter().step_by((core_points.len() / 150).max(1)).copied().collect();
    let fine_t: Vec<Vec3> = core_points.iter().step_by((core_points.len() / 600).max(1)).copied().collect();
    let coarse_s: Vec<Vec3> = used.iter().take(300).map(|&i| frame.positions[i as usize]).collect();
    let fine_s: Vec<Vec3> = used.iter().take(1500).map(|&i| frame.positions[i as usize]).collect();

    // Size ratio: the scan's RMS radius against the face core's.
    let (tm, tr) = rms_radius(&core_points);
    let (sm, sr) = rms_radius(&fine_s);
    let s0 = sr / tr;

    let profile_on = std::env::var_os("FACERIG_REGISTER_PROFILE").is_some();
    let lap = |what: &str| {
        if profile_on {
            eprintln!("pose search: {what} at {:.2} s", started.elapsed().as_secs_f64());
        }
    };
    let (normal, offset, symmetry_mm) = symmetry_plane(frame, &coarse_s);
    lap("symmetry plane");
    // Rotations with whether they put the template's sagittal plane on the scan's.
    let mut rotations: Vec<(DMat3, bool)> = super_fibonacci(ROTATIONS).into_iter().map(|r| (r, false)).collect();
    for sign in [1.0, -1.0] {
        let base = rotation_between(DVec3::X, normal * sign);
        for k in 0..12 {
            rotations.push((DMat3::from_axis_angle(normal * sign, k as f64 * std::f64::consts::PI / 6.0) * base, true));
        }
    }
    let cos45 = std::f64::consts::FRAC_1_SQRT_2;
    rotations.retain(|(r, _)| (!prior.up || (*r * DVec3::Y).y >= cos45) && (!prior.front || (*r * DVec3::Z).z >= cos45));
    // A face the detector saw (it searched the whole sphere of views itself) narrows the
    // geometric search to the rotations within 60° of its pose, and starts at that pose.
    if let Some(d) = detected_pose.filter(|_| DETECTOR_NARROWS) {
        rotations.retain(|(r, _)| rotation_distance_deg(r, &d.rotation) <= 60.0);
        rotations.push((d.rotation, true));
    }
    if prior.up || prior.front {
        // The given axes themselves, with turns about the one given (or none with both).
        let turns = if prior.up && prior.front { 1 } else { 8 };
        for k in 0..turns {
            let axis = if prior.up { DVec3::Y } else { DVec3::Z };
            rotations.push((DMat3::from_axis_angle(axis, k as f64 * std::f64::consts::TAU / turns as f64), true));
        }
    }
    // Where the face may be: the scan's centre, and for the rotations on the symmetry
    // plane also points spread along the scan's profile (its intersection with that
    // plane), so that on a bust or a head with shoulders a start lands near the face.
    let sample_c = coarse_s.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / coarse_s.len() as f64;
    let profile: Vec<DVec3> = used
        .iter()
        .take(6000)
        .map(|&i| frame.positions[i as usize].as_dvec3())
        .filter(|p| ((*p - sample_c).dot(normal) - offset).abs() < 0.05 * sr)
        .collect();
    let starts: Vec<Similarity> = SCALE_HYPOTHESES
        .iter()
        .flat_map(|&h| {
            let s = s0 * h;
            let centres = spread_points(&profile, 0.7 * core.radius as f64 * s, PROFILE_CENTRES);
            rotations
                .iter()
                .flat_map(move |&(r, on_plane)| {
                    let at_centre = Similarity { scale: s, rotation: r, translation: sm - s * (r * tm) };
                    // The core's centre sits about 2.5 cm (template) behind the surface.
                    let behind = r * DVec3::Z * (2.5 * s);
                    let along: Vec<Similarity> = if on_plane {
                        centres.iter().map(|&c| Similarity { scale: s, rotation: r, translation: c - behind - s * (r * tm) }).collect()
                    } else {
                        Vec::new()
                    };
                    std::iter::once(at_centre).chain(along)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    progress.start("register: pose search", (starts.len() + REFINED + SCORED) as u64);
    // Coarse ICP in two rounds: two steps from every start, then four more from the
    // best quarter (a start far off after two steps does not come back in four).
    let first: Vec<(Pose, f64)> = starts
        .par_iter()
        .map(|&s| {
            let p = capped_icp(frame, &tbvh, &coarse_t, &coarse_s, core.center, core.radius, s, s.scale, 2);
            progress.advance(1);
            (p, s.scale)
        })
        .collect();
    let mut order: Vec<usize> = (0..first.len()).collect();
    order.sort_by(|&a, &b| first[a].0.score.total_cmp(&first[b].0.score));
    order.truncate((first.len() / 4).max(REFINED * 4));
    let mut coarse: Vec<Pose> = order
        .par_iter()
        .map(|&k| capped_icp(frame, &tbvh, &coarse_t, &coarse_s, core.center, core.radius, first[k].0.sim, first[k].1, 4))
        .collect();
    lap("coarse ICP");
    // The units prior ranks the poses too (it is part of the final score).
    let with_prior = |p: Pose| Pose { score: p.score + unit_penalty_mm(prior_cm, p.sim.scale), sim: p.sim };
    coarse.iter_mut().for_each(|p| *p = with_prior(*p));
    coarse.sort_by(|a, b| a.score.total_cmp(&b.score));
    let keep = pick_distinct(&coarse, REFINED);
    let mut refined: Vec<Pose> = keep
        .par_iter()
        .map(|p| {
            let r = capped_icp(frame, &tbvh, &fine_t, &fine_s, core.center, core.radius, p.sim, p.sim.scale, 12);
            progress.advance(1);
            with_prior(r)
        })
        .collect();
    refined.sort_by(|a, b| a.score.total_cmp(&b.score));
    lap("refined ICP");
    let keep = pick_distinct(&refined, SCORED);
    // Identity scoring: a short fit of the largest modes from each pose (few enough that
    // no identity bends onto a face upside down), plus the priors.
    let coarse_basis = Basis::with_modes(template, region.count, SCORING_MODES);
    // A pose's score after an identity fit from it: the face core's capped distance, the
    // scan near the face left unexplained, and the two priors.
    let judge = |p: &Pose, basis: &Basis, iterations: usize, what: &str| -> Pose {
        match fit_identity(template, basis, region, frame, p.sim, &[], &core.vertices, iterations, 2, 1.0, 1.5) {
            Ok(f) => {
                let explained = scan_explained(region, &f.shape, &f.sim, &core, &fine_s);
                let (unit, identity) = (unit_penalty_mm(prior_cm, f.sim.scale), identity_penalty_mm(&f.coefficients));
                let score = f.core_rms_mm + UNEXPLAINED_MM * (1.0 - explained) + unit + identity;
                if profile_on {
                    eprintln!("  {what}: core {:.2} mm, explained {explained:.2}, unit {unit:.2}, identity {identity:.2} → {score:.2}", f.core_rms_mm);
                }
                Pose { score, sim: f.sim }
            }
            Err(_) => Pose { score: f64::INFINITY, sim: p.sim },
        }
    };
    let mut scored: Vec<Pose> = keep
        .iter()
        .map(|p| {
            let judged = judge(p, &coarse_basis, SCORING_ITERATIONS, "candidate");
            progress.advance(1);
            judged
        })
        .collect();
    progress.finish();
    lap("identity scoring");
    scored.sort_by(|a, b| a.score.total_cmp(&b.score));
    if std::env::var_os("FACERIG_REGISTER_PROFILE").is_some() {
        for p in &scored {
            eprintln!("scored pose: {:.3} mm, scale {:.4}, {:?}", p.score, p.sim.scale, DQuat::from_mat3(&p.sim.rotation));
        }
    }
    // Arbitration: the full identity (every mode, more iterations) judges the best
    // distinct poses again; the coarse identity only ranks, it converges too little to
    // tell a right pose from a near one on a small patch.
    {
        let mut contenders: Vec<Pose> = pick_distinct(&scored, ARBITRATED);
        // The face the landmark detector saw joins them (scored like the rest).
        if let Some(p) = detected_pose {
            if contenders.iter().all(|c| distinct(&c.sim, &p)) {
                contenders.push(Pose { score: f64::NAN, sim: p });
            }
        }
        let mut judged: Vec<Pose> = contenders.iter().map(|p| judge(p, basis, ARBITRATION_ITERATIONS, "arbitration")).collect();
        judged.sort_by(|a, b| a.score.total_cmp(&b.score));
        let rest: Vec<Pose> = scored.iter().filter(|p| contenders.iter().all(|c| distinct(&c.sim, &p.sim))).copied().collect();
        scored = judged.into_iter().chain(rest).collect();
        lap("arbitration");
    }
    let best = scored[0];
    if !best.score.is_finite() {
        return Err(RegisterError::Failed(format!("{}: no pose of the template matches the scan (is it a face?)", frame.scan.path.display())));
    }
    let runner_up = scored.iter().skip(1).find(|p| distinct(&p.sim, &best.sim) && p.score.is_finite());
    let report = InitReport {
        method: "auto".into(),
        starts: starts.len(),
        best_score_mm: best.score,
        runner_up_score_mm: runner_up.map(|p| p.score),
        runner_up_margin: runner_up.map(|p| p.score / best.score),
        runner_up_angle_deg: runner_up.map(|p| rotation_distance_deg(&p.sim.rotation, &best.sim.rotation)),
        runner_up_scale_ratio: runner_up.map(|p| p.sim.scale / best.sim.scale),
        landmark_rms_mm: None,
        symmetry_mm: Some(symmetry_mm),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((best.sim, report))
}

/// Up to `count` of `points` at least `spacing` apart (farthest-point order).
fn spread_points(points: &[DVec3], spacing: f64, count: usize) -> Vec<DVec3> {
    let mut out: Vec<DVec3> = Vec::new();
    let Some(&first) = points.first() else { return out };
    let mut nearest: Vec<f64> = points.iter().map(|p| (*p - first).length()).collect();
    out.push(first);
    while out.len() < count {
        let (k, &d) = nearest.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
        if d < spacing {
            break;
        }
        out.push(points[k]);
        for (n, p) in nearest.iter_mut().zip(points) {
            *n = n.min((*p - points[k]).length());
        }
    }
    out
}

/// The first `count` poses (sorted by score) that are distinct from each other.
fn pick_distinct(sorted: &[Pose], count: usize) -> Vec<Pose> {
    let mut out: Vec<Pose> = Vec::with_capacity(count);
    for p in sorted {
        if out.len() == count {
            break;
        }
        if p.score.is_finite() && out.iter().all(|q| distinct(&q.sim, &p.sim)) {
            out.push(*p);
        }
    }
    out
}

/// Two-sided ICP with scale and capped distances, the scale kept within 0.8–1.25× the
/// hypothesis `s_h`. Template side: the face-core samples;
/// scan side: the scan samples within 1.5 core radii of the core's centre. Distances are
/// in template units (over the start's scale); pairs beyond the iteration's cap are left
/// out of the fit, and the score is the RMS of the capped distances (mm), so scan beyond
/// the face and face beyond the scan cost a fixed amount and pull nothing.
#[allow(clippy::too_many_arguments)]
fn capped_icp(frame: &ScanFrame, tbvh: &Bvh, tsample: &[Vec3], ssample: &[Vec3], core_center: Vec3, core_radius: f32, start: Similarity, s_h: f64, iterations: usize) -> Pose {
    let cap_score = 1.0; // template cm
    let mut sim = start;
    for it in 0..=iterations {
        // The cap shrinks from 3 cm to 1 cm (template units) as the pose settles.
        let cap = if it == iterations { cap_score } else { (3.0 - 2.0 * it as f64 / iterations.max(1) as f64).max(1.0) };
        let inv = sim.inverse();
        let centre = sim.apply(core_center);
        let window = 1.5 * core_radius as f64 * sim.scale;
        let mut pairs: Vec<(DVec3, DVec3)> = Vec::with_capacity(tsample.len() + ssample.len());
        let (mut sum_t, mut sum_s, mut n_s) = (0.0, 0.0, 0usize);
        for &x in tsample {
            let d = match frame.bvh.closest(sim.apply(x), (cap * s_h) as f32) {
                Some(h) => {
                    let d = h.distance_squared.sqrt() as f64 / s_h;
                    pairs.push((x.as_dvec3(), h.point.as_dvec3()));
                    d
                }
                None => cap,
            };
            sum_t += d.min(cap).powi(2);
        }
        for &y in ssample {
            if (y.as_dvec3() - centre.as_dvec3()).length() > window {
                continue;
            }
            n_s += 1;
            let d = match tbvh.closest(inv.apply(y), cap as f32) {
                Some(h) => {
                    let d = h.distance_squared.sqrt() as f64 * sim.scale / s_h;
                    pairs.push((h.point.as_dvec3(), y.as_dvec3()));
                    d
                }
                None => cap,
            };
            sum_s += d.min(cap).powi(2);
        }
        if it == iterations {
            // Too few scan points near the face: the template hangs off the scan.
            let scan_term = if n_s < 20 { cap * cap } else { sum_s / n_s as f64 };
            let score = (0.5 * (sum_t / tsample.len() as f64 + scan_term)).sqrt() * 10.0;
            return Pose { score, sim };
        }
        if pairs.len() < 10 {
            return Pose { score: f64::INFINITY, sim };
        }
        let (x, y): (Vec<DVec3>, Vec<DVec3>) = pairs.into_iter().unzip();
        let w = vec![1.0; x.len()];
        match umeyama(&x, &y, &w, true) {
            Some(mut s) => {
                // Partial overlap pulls the scale; keep it near the hypothesis.
                s.scale = s.scale.clamp(0.8 * s_h, 1.25 * s_h);
                let mx = x.iter().sum::<DVec3>() / x.len() as f64;
                let my = y.iter().sum::<DVec3>() / y.len() as f64;
                s.translation = my - s.scale * (s.rotation * mx);
                sim = s;
            }
            None => return Pose { score: f64::INFINITY, sim },
        }
    }
    unreachable!()
}

/// The scan's plane of mirror symmetry near the samples' centroid `c`, `(p − c)·n = d`:
/// the unit normal, the offset `d` and the trimmed mean distance (mm, scan frame) of the mirrored samples to the scan. 300
/// normals on a hemisphere (Fibonacci), then a local search around the best.
fn symmetry_plane(frame: &ScanFrame, sample: &[Vec3]) -> (DVec3, f64, f64) {
    let c = sample.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / sample.len() as f64;
    let few: Vec<DVec3> = sample.iter().step_by(2).map(|p| p.as_dvec3()).collect();
    let cost = |n: DVec3, d: f64, pts: &[DVec3]| -> f64 {
        let mut e: Vec<f64> = pts
            .iter()
            .map(|&p| {
                let q = p - 2.0 * ((p - c).dot(n) - d) * n;
                frame.bvh.closest(q.as_vec3(), f32::INFINITY).map(|h| h.distance_squared.sqrt() as f64).unwrap_or(f64::INFINITY)
            })
            .collect();
        e.sort_by(f64::total_cmp);
        let keep = (e.len() as f64 * 0.7).ceil() as usize;
        e[..keep].iter().sum::<f64>() / keep as f64
    };
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let count = 300;
    let mut cands: Vec<(f64, DVec3)> = (0..count)
        .into_par_iter()
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / count as f64;
            let r = (1.0 - z * z).sqrt();
            let n = DVec3::new(r * (golden * i as f64).cos(), r * (golden * i as f64).sin(), z);
            (cost(n, 0.0, &few), n)
        })
        .collect();
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let pts: Vec<DVec3> = sample.iter().map(|p| p.as_dvec3()).collect();
    // The step of the offset search scales with the scan's size (its units are unknown).
    let size = (pts.iter().map(|p| (*p - c).length_squared()).sum::<f64>() / pts.len() as f64).sqrt();
    let mut best = (f64::INFINITY, DVec3::X, 0.0);
    for &(_, n0) in cands.iter().take(2) {
        let (mut n, mut d) = (n0, 0.0);
        let mut e = cost(n, d, &pts);
        for step in [0.08, 0.03, 0.01, 0.004] {
            let u = n.any_orthonormal_vector();
            let v = n.cross(u);
            let trials: Vec<(DVec3, f64)> = [u, -u, v, -v]
                .iter()
                .map(|&dir| ((n + dir * step).normalize(), d))
                .chain([(n, d + step * 0.5 * size), (n, d - step * 0.5 * size)])
                .collect();
            for _ in 0..3 {
                let mut improved = false;
                for &(tn, td) in &trials {
                    let te = cost(tn, td, &pts);
                    if te < e {
                        (n, d, e) = (tn, td, te);
                        improved = true;
                    }
                }
                if !improved {
                    break;
                }
            }
        }
        if e < best.0 {
            best = (e, n, d);
        }
    }
    (best.1, best.2, best.0 * 10.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn super_fibonacci_covers_the_rotation_group() {
        let r = super_fibonacci(ROTATIONS);
        // Every random rotation is within 52° of a sample (measured: 50° at most over
        // 20,000 random rotations, 26° on average); the symmetry-plane starts and the
        // ICP's basin cover the rest.
        for seed in 0..200 {
            let q = crate::synthetic::random_rotation(seed);
            let nearest = r.iter().map(|s| rotation_distance_deg(s, &q)).fold(f64::INFINITY, f64::min);
            assert!(nearest < 52.0, "a rotation {nearest:.1}° from every sample");
        }
        // Proper rotations, no two alike.
        for s in &r {
            assert!((s.determinant() - 1.0).abs() < 1e-9);
        }
        assert!(rotation_distance_deg(&r[0], &r[1]) > 5.0);
    }
}
