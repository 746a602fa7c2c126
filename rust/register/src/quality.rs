//! The quality gate (docs/registration.md, "Quality gate"): plausibility figures of a
//! registration and the verdict. A registration can converge, with a small scan
//! distance, onto the wrong place: the non-rigid stages follow any surface. These figures
//! look at what the free-form stages cannot hide: the scale in real units, how far the
//! identity lies from the population, how well a plausible face (the identity fit alone)
//! explains the scan, how far the free-form stages had to move it, the landmarks, the
//! face's left/right symmetry, and how much of the face and of the scan were matched.

use crate::bvh::Bvh;
use crate::init::{FaceCore, InitReport};
use crate::register::{Match, Region, ScaleReport, ScanFrame};
use crate::rigid::umeyama;
use crate::RegisterError;
use facerig_core::Template;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;

/// One plausibility figure against its limit.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub value: f64,
    /// "≤ 3.0", "≥ 0.7", "0.8–1.25".
    pub limit: String,
    pub pass: bool,
    /// What a failure means, in words.
    pub reason: String,
}

#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Quality {
    pub plausible: bool,
    pub checks: Vec<Check>,
    /// The failed checks' reasons.
    pub reasons: Vec<String>,
    /// Figures that are reported but not gated.
    pub mahalanobis: f64,
    pub asymmetry_baseline_mm: f64,
    pub scan_points_in_window: usize,
}

impl Quality {
    /// The error `register` exits with when the fit is implausible.
    pub fn refusal(&self, scan: &Path) -> RegisterError {
        RegisterError::Implausible { path: scan.to_owned(), reasons: self.reasons.join("; ") }
    }
}

/// The limits (docs/registration.md lists them with what they were calibrated on).
pub mod limits {
    /// The subject's head against the template's, where the units are known.
    pub const SIZE: (f64, f64) = (0.75, 1.33);
    /// Centimetres per unit an arbitrary-unit scan may have (10 µm to 10 m).
    pub const CM_PER_UNIT: (f64, f64) = (1e-3, 1e3);
    /// RMS of the identity coefficients per mode (the prior is N(0, 1)).
    pub const IDENTITY_RMS: f64 = 2.5;
    /// Mean distance of the face core to the scan after the identity fit alone (mm).
    pub const IDENTITY_FIT_MM: f64 = 3.0;
    /// RMS of the non-rigid stages' displacement of the face core (mm).
    pub const NON_RIGID_MM: f64 = 6.0;
    /// Landmark residual (mm RMS), with landmarks.
    pub const LANDMARK_MM: f64 = 6.0;
    /// Left/right asymmetry of the face core beyond the template's own (mm RMS).
    pub const ASYMMETRY_MM: f64 = 6.0;
    /// Fraction of the face core with an accepted match.
    pub const CORE_COVERAGE: f64 = 0.7;
    /// Fraction of the scan near the face that the registered surface explains.
    pub const SCAN_MATCHED: f64 = 0.6;
    /// Runner-up pose's score over the kept one's.
    pub const MARGIN: f64 = 1.08;
    /// How far the scan's lips are apart at the mouth's middle (mm): a neutral's are
    /// closed or just parted (docs/registration.md, "Quality gate").
    pub const MOUTH_OPENING_MM: f64 = 6.0;
}

/// What the stages computed, for the figures.
pub(crate) struct Evidence<'a> {
    pub template: &'a Template,
    pub region: &'a Region,
    pub frame: &'a ScanFrame,
    pub core: &'a FaceCore,
    pub scale: &'a ScaleReport,
    pub init: &'a InitReport,
    pub coefficients: &'a [f64],
    /// The identity fit and the final surface over the region (scan frame).
    pub identity_fit: &'a [Vec3],
    pub registered: &'a [Vec3],
    /// The final matches of the region's vertices.
    pub matches: &'a [Option<Match>],
    /// (template vertex, scan-frame point).
    pub landmarks: &'a [(usize, Vec3)],
    /// Template → scan-frame scale (the scan frame is in cm).
    pub similarity_scale: f64,
    /// The scan's lips apart at the mouth's middle (mm; `features::mouth_opening`).
    pub mouth_opening_mm: Option<f64>,
}

fn check(name: &'static str, value: f64, limit: String, pass: bool, reason: String) -> Check {
    Check { name, value, limit, pass, reason }
}

pub(crate) fn assess(e: &Evidence) -> Quality {
    let s = e.similarity_scale;
    let core = &e.core.vertices;
    let mut checks = Vec::new();

    // Scale.
    if e.scale.unit.is_some() || e.scale.source == "given scale" {
        let (lo, hi) = limits::SIZE;
        let v = e.scale.size_vs_template;
        checks.push(check(
            "size vs template",
            v,
            format!("{lo}–{hi}"),
            v >= lo && v <= hi,
            format!("the face is {v:.2}× the template's size in {}: not an adult head at that scale (wrong --units/--scale?)", e.scale.source),
        ));
    } else {
        let (lo, hi) = limits::CM_PER_UNIT;
        let v = e.scale.cm_per_unit;
        checks.push(check(
            "cm per unit",
            v,
            format!("{lo}–{hi}"),
            v >= lo && v <= hi,
            format!("one scan unit would be {} : no scan is exported at that scale; pass --scale or --units", length_words(v)),
        ));
    }

    // Identity.
    let k = e.coefficients.len().max(1) as f64;
    let mahalanobis = e.coefficients.iter().map(|c| c * c).sum::<f64>().sqrt();
    let rms = mahalanobis / k.sqrt();
    checks.push(check(
        "identity rms (σ)",
        rms,
        format!("≤ {}", limits::IDENTITY_RMS),
        rms <= limits::IDENTITY_RMS,
        format!("the fitted identity is {rms:.2} σ per mode from the population mean (Mahalanobis {mahalanobis:.1}): not a face the model knows"),
    ));

    // How well a plausible face explains the scan, and how far the free-form stages went.
    let capped_mean = |pts: &[Vec3]| -> f64 {
        let cap = s as f32;
        let sum: f64 = core
            .par_iter()
            .map(|&v| e.frame.bvh.closest(pts[v as usize], cap).map(|h| h.distance_squared.sqrt()).unwrap_or(cap) as f64)
            .sum();
        sum / core.len().max(1) as f64 / s * 10.0
    };
    let id_mm = capped_mean(e.identity_fit);
    checks.push(check(
        "identity fit distance (mm)",
        id_mm,
        format!("≤ {}", limits::IDENTITY_FIT_MM),
        id_mm <= limits::IDENTITY_FIT_MM,
        format!("the best plausible face is {id_mm:.1} mm from the scan on average: the template sits on the wrong place, pose or scale"),
    ));
    let moved = (core.iter().map(|&v| (e.registered[v as usize] - e.identity_fit[v as usize]).length_squared() as f64).sum::<f64>() / core.len().max(1) as f64).sqrt() / s * 10.0;
    checks.push(check(
        "non-rigid displacement (mm)",
        moved,
        format!("≤ {}", limits::NON_RIGID_MM),
        moved <= limits::NON_RIGID_MM,
        format!("the free-form stages moved the face {moved:.1} mm (RMS) from the identity fit: the scan is not explained by a face there"),
    ));

    // Landmarks.
    let lm: Vec<f64> = e.landmarks.iter().filter(|(v, _)| *v < e.registered.len()).map(|&(v, p)| (e.registered[v] - p).length_squared() as f64).collect();
    if !lm.is_empty() {
        let r = (lm.iter().sum::<f64>() / lm.len() as f64).sqrt() / s * 10.0;
        checks.push(check(
            "landmark residual (mm)",
            r,
            format!("≤ {}", limits::LANDMARK_MM),
            r <= limits::LANDMARK_MM,
            format!("the registered face misses the landmarks by {r:.1} mm RMS"),
        ));
    }

    // Symmetry: the registered face core against its mirror image (template frame),
    // beyond what the template's own vertex pairing leaves.
    let partners = mirror_partners(e.template, core);
    let inv = {
        // Scan frame → template frame of the registered surface: undo the similarity by
        // the core's own best similarity onto the template (robust to the fit's pose).
        let x: Vec<DVec3> = core.iter().map(|&v| e.registered[v as usize].as_dvec3()).collect();
        let y: Vec<DVec3> = core.iter().map(|&v| e.template.neutral.positions[v as usize].as_dvec3()).collect();
        umeyama(&x, &y, &vec![1.0; x.len()], true)
    };
    let asym = |pts: &dyn Fn(u32) -> DVec3| -> f64 {
        let a: Vec<DVec3> = core.iter().map(|&v| pts(v)).collect();
        let b: Vec<DVec3> = partners.iter().map(|&p| pts(p) * DVec3::new(-1.0, 1.0, 1.0)).collect();
        match umeyama(&b, &a, &vec![1.0; a.len()], false) {
            Some(t) => (a.iter().zip(&b).map(|(p, q)| (t.apply_d(*q) - *p).length_squared()).sum::<f64>() / a.len() as f64).sqrt() * 0.5 * 10.0,
            None => f64::NAN,
        }
    };
    let baseline = asym(&|v| e.template.neutral.positions[v as usize].as_dvec3());
    let asymmetry = match inv {
        Some(t) => asym(&|v| t.apply_d(e.registered[v as usize].as_dvec3())) - baseline,
        None => f64::NAN,
    };
    checks.push(check(
        "asymmetry (mm)",
        asymmetry,
        format!("≤ {}", limits::ASYMMETRY_MM),
        asymmetry <= limits::ASYMMETRY_MM,
        format!("the registered face is {asymmetry:.1} mm (RMS) out of left/right symmetry: features landed on the wrong side or place"),
    ));

    // Coverage of the face core, and the scan near the face that the surface explains.
    let covered = core.iter().filter(|&&v| e.matches.get(v as usize).is_some_and(|m| m.is_some())).count() as f64 / core.len().max(1) as f64;
    checks.push(check(
        "face coverage",
        covered,
        format!("≥ {}", limits::CORE_COVERAGE),
        covered >= limits::CORE_COVERAGE,
        format!("only {:.0} % of the template's face (eyes, nose, mouth, cheeks) found scan under it", covered * 100.0),
    ));
    let rbvh = Bvh::new(e.registered, &e.region.triangles);
    let centre = e.registered_core_centre();
    let window = 1.5 * e.core.radius as f64 * s;
    let mut used: Vec<u32> = e.frame.scan.triangles.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    let step = (used.len() / 20000).max(1);
    let near: Vec<Vec3> = used.iter().step_by(step).map(|&i| e.frame.positions[i as usize]).filter(|p| (p.as_dvec3() - centre).length() <= window).collect();
    let explained = near.par_iter().filter(|&&p| rbvh.closest(p, s as f32).is_some()).count() as f64 / near.len().max(1) as f64;
    checks.push(check(
        "scan matched",
        explained,
        format!("≥ {}", limits::SCAN_MATCHED),
        explained >= limits::SCAN_MATCHED,
        format!("only {:.0} % of the scan around the face lies within 1 cm of the registered face", explained * 100.0),
    ));

    // Orientation margin (the automatic search only).
    if let Some(m) = e.init.runner_up_margin {
        checks.push(check(
            "orientation margin",
            m,
            format!("≥ {}", limits::MARGIN),
            m >= limits::MARGIN,
            format!(
                "two poses fit almost equally (scores {:.2} and {:.2} mm, {:.0}° apart): the orientation is ambiguous; pass --up/--front or --landmarks",
                e.init.best_score_mm,
                e.init.runner_up_score_mm.unwrap_or(f64::NAN),
                e.init.runner_up_angle_deg.unwrap_or(f64::NAN)
            ),
        ));
    }

    // An open mouth: the registration closes the template's lips whatever the scan shows.
    if let Some(v) = e.mouth_opening_mm {
        checks.push(check(
            "mouth opening (mm)",
            v,
            format!("≤ {}", limits::MOUTH_OPENING_MM),
            v <= limits::MOUTH_OPENING_MM,
            format!("the scan shows no surface between the lips over {v:.0} mm at the mouth's middle: an open mouth (an expression scan: the rig's neutral would close it) or a hole across the lips; scan the neutral with the lips together"),
        ));
    }

    let reasons: Vec<String> = checks.iter().filter(|c| !c.pass).map(|c| c.reason.clone()).collect();
    Quality { plausible: reasons.is_empty(), checks, reasons, mahalanobis, asymmetry_baseline_mm: baseline, scan_points_in_window: near.len() }
}

impl Evidence<'_> {
    fn registered_core_centre(&self) -> DVec3 {
        let c = &self.core.vertices;
        c.iter().map(|&v| self.registered[v as usize].as_dvec3()).sum::<DVec3>() / c.len().max(1) as f64
    }
}

/// For each vertex, the template vertex nearest its mirror image across x = 0 (the
/// template's sagittal plane), among `vertices`.
fn mirror_partners(template: &Template, vertices: &[u32]) -> Vec<u32> {
    let p = &template.neutral.positions;
    vertices
        .par_iter()
        .map(|&v| {
            let m = p[v as usize] * Vec3::new(-1.0, 1.0, 1.0);
            *vertices.iter().min_by(|&&a, &&b| p[a as usize].distance_squared(m).total_cmp(&p[b as usize].distance_squared(m))).unwrap()
        })
        .collect()
}

/// A length in words for error messages ("1.0 µm", "4.3 cm", "12 m").
fn length_words(cm: f64) -> String {
    if cm < 1e-1 {
        format!("{:.3} µm", cm * 1e4)
    } else if cm < 100.0 {
        format!("{cm:.2} cm")
    } else {
        format!("{:.1} m", cm / 100.0)
    }
}

/// Before any work: a scan whose extent is no head size in any standard unit (a ×1000
/// export, a millimetre scan of a building) is refused unless the user gives the scale.
pub(crate) fn check_extent(path: &Path, extent: f64) -> Result<(), RegisterError> {
    let unit = crate::Units::detect(extent);
    let cm = extent * unit.to_cm();
    if !(1.5..=600.0).contains(&cm) {
        return Err(RegisterError::Scan {
            path: path.to_owned(),
            message: format!(
                "the scan spans {extent:.4e} units: in no standard unit is that a head (as {}, {}); pass --units or --scale (cm per unit) if it is right",
                unit.name(),
                length_words(cm)
            ),
        });
    }
    Ok(())
}

/// What `generate` checked of a scan already in the template's topology.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct TopologyChecks {
    /// The Face part's similarity from the template: its scale and rotation (degrees).
    pub size_vs_template: f64,
    pub rotation_deg: f64,
    /// Largest distance (cm) of a vertex from where that similarity puts the template's.
    pub largest_offset_cm: f64,
}

/// The checks `register` makes, for a scan already in the template's topology (which
/// skips registration): finite points, the template's units (cm) and orientation, no
/// stray vertex. A scan in mm or m, turned, or with an exploded vertex is refused with
/// what is wrong, before any work.
pub fn check_template_topology(template: &Template, positions: &[Vec3], path: &Path) -> Result<TopologyChecks, RegisterError> {
    let err = |message: String| RegisterError::Scan { path: path.to_owned(), message };
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        return Err(err(format!("vertex {} has a non-finite position {:?}", i + 1, positions[i].to_array())));
    }
    let neutral = &template.neutral.positions;
    let face = template.part("Face").map(|p| p.vertices.clone()).unwrap_or(0..neutral.len() as u32);
    // Every 4th Face vertex is plenty for a similarity; refitted on the pairs within 3×
    // the median residual, so one stray vertex cannot tilt it (it is named below).
    let x: Vec<DVec3> = face.clone().step_by(4).map(|v| neutral[v as usize].as_dvec3()).collect();
    let y: Vec<DVec3> = face.step_by(4).map(|v| positions[v as usize].as_dvec3()).collect();
    let degenerate = || err("the Face vertices are degenerate (all at one point or on a line)".into());
    let first = umeyama(&x, &y, &vec![1.0; x.len()], true).ok_or_else(degenerate)?;
    let mut r: Vec<f64> = x.iter().zip(&y).map(|(a, b)| (first.apply_d(*a) - *b).length()).collect();
    let w: Vec<f64> = {
        let mut sorted = r.clone();
        sorted.sort_by(f64::total_cmp);
        let limit = 3.0 * sorted[sorted.len() / 2] + 1e-9;
        r.iter_mut().map(|d| if *d <= limit { 1.0 } else { 0.0 }).collect()
    };
    let sim = umeyama(&x, &y, &w, true).ok_or_else(degenerate)?;
    let (lo, hi) = limits::SIZE;
    if !(lo..=hi).contains(&sim.scale) {
        let hint = [(10.0, "millimetres"), (0.01, "metres"), (1.0 / 2.54, "inches")]
            .iter()
            .find(|(k, _)| (sim.scale / k).ln().abs() < 0.3)
            .map(|(_, u)| format!(" (it looks like {u})"))
            .unwrap_or_default();
        return Err(err(format!(
            "the scan is in the template's topology but {:.3}× its size{hint}: a template-topology neutral must be in centimetres like the template; rescale it, or give the raw scan to `facerig-usd register`",
            sim.scale
        )));
    }
    let angle = sim.angle_degrees();
    if angle > 30.0 {
        return Err(err(format!(
            "the scan is in the template's topology but turned {angle:.0}° from the template's orientation (+Y up, face towards +Z): register the raw scan with `facerig-usd register`, which finds the orientation"
        )));
    }
    // Stray vertices: any vertex far from where the similarity puts the template's own
    // (identities move a vertex by a few cm at most).
    let (worst, offset) = positions
        .par_iter()
        .enumerate()
        .map(|(i, p)| (i, (sim.apply(neutral[i]) - *p).length() as f64 / sim.scale))
        .reduce(|| (0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    if offset > STRAY_OFFSET_CM {
        return Err(err(format!(
            "vertex {} at {:?} is {offset:.1} cm from where the template puts it: a stray vertex (an export error); fix or remove the scan",
            worst + 1,
            positions[worst].to_array()
        )));
    }
    Ok(TopologyChecks { size_vs_template: sim.scale, rotation_deg: angle, largest_offset_cm: offset })
}

/// How far (cm) a template-topology vertex may sit from the template's own after the
/// similarity: σ = 3 identities move none by more than ≈ 4 cm.
pub const STRAY_OFFSET_CM: f64 = 10.0;
