//! Assembly as `generate` runs it: fit, drive and check one subject, with the report
//! section (`report.json["assembly"]`). The template's precomputation and its reference
//! measurements are kept for the process (a manifest of subjects pays them once).

use crate::{AssemblyError, Assembler, Assembly, Checker, LidClearances, Measures, ToothDepths};
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::Vec3;
use std::sync::{Arc, Mutex};
use std::time::Instant;

mod cache;

struct Prepared {
    digest: String,
    assembler: Arc<Assembler>,
    checker: Arc<Checker>,
    reference: Arc<Measures>,
    tooth_depths: Arc<ToothDepths>,
    lid_clearances: Arc<LidClearances>,
    /// How the preparation was had and how long it took, for the first subject assembled
    /// after [`prepare`] ran it ahead (the others are told "kept in the process").
    pending: Option<(&'static str, f64)>,
}

/// The preparation, how it was had ("kept in the process", "read from the cache",
/// "computed") and how long that took (s).
type Preparation = (Arc<Assembler>, Arc<Checker>, Arc<Measures>, Arc<ToothDepths>, Arc<LidClearances>, &'static str, f64);

/// Runs assembly's template-side preparation for `template` now and keeps it for the
/// process, so that the next [`assemble_and_check`] starts from it: `generate` runs it
/// beside the blendshape networks, which do not need it (docs/performance.md, fifth
/// round). That subject's report still says how it was had and how long it took.
pub fn prepare(template: &Template) -> Result<(), AssemblyError> {
    prepared_with(template, false).map(|_| ())
}

fn prepared(template: &Template) -> Result<Preparation, AssemblyError> {
    prepared_with(template, true)
}

/// The preparation, from the process' copy when it is this template's; `take` hands its
/// pending how and time to this caller.
///
/// The copy is looked up and stored under a lock but made outside it. Making it runs on
/// rayon, and a rayon worker that waits inside a join runs other queued work meanwhile:
/// another subject's [`prepare`] (`generate` runs it in a join), which would then wait for
/// a lock its own thread holds. A batch of two subjects at once hung so, about one run
/// in fifty. Two subjects that miss at once each make it; the first stored is kept.
fn prepared_with(template: &Template, take: bool) -> Result<Preparation, AssemblyError> {
    if let Some(kept) = kept_preparation(template, take) {
        return Ok(kept);
    }
    let t0 = Instant::now();
    let (prepared, how) = prepare_afresh(template)?;
    let seconds = t0.elapsed().as_secs_f64();
    let mut cache = PREPARED.lock().unwrap_or_else(|e| e.into_inner());
    let kept = match cache.as_mut().filter(|p| p.digest == template.digest) {
        // Another subject stored its copy first: share that one (the same values).
        Some(first) => first,
        None => cache.insert(Prepared { pending: (!take).then_some((how, seconds)), ..prepared }),
    };
    Ok(kept.shared(how, seconds))
}

/// The process' copy of one template's preparation.
static PREPARED: Mutex<Option<Prepared>> = Mutex::new(None);

fn kept_preparation(template: &Template, take: bool) -> Option<Preparation> {
    let mut cache = PREPARED.lock().unwrap_or_else(|e| e.into_inner());
    let p = cache.as_mut().filter(|p| p.digest == template.digest)?;
    let (how, seconds) = if take { p.pending.take() } else { None }.unwrap_or(("kept in the process", 0.0));
    Some(p.shared(how, seconds))
}

impl Prepared {
    /// This copy's parts for one subject, told how it was had and how long that took.
    fn shared(&self, how: &'static str, seconds: f64) -> Preparation {
        (self.assembler.clone(), self.checker.clone(), self.reference.clone(), self.tooth_depths.clone(), self.lid_clearances.clone(), how, seconds)
    }
}

/// Makes the preparation: the checker and assembler, and the template's own measurements
/// (from the cache file when there is one for it); how they were had.
fn prepare_afresh(template: &Template) -> Result<(Prepared, &'static str), AssemblyError> {
    // One Checker for the checks and the assembler's seating (each step runs on every
    // core by itself).
    let checker = Arc::new(Checker::new(template).map_err(AssemblyError::Template)?);
    let assembler = Arc::new(Assembler::with_checker(template, checker.clone())?);
    // The template's own measurements: from the cache file beside the template cache
    // when the template came from its cache (a freshly parsed template, e.g.
    // --refresh-cache, measures afresh and rewrites it); none with --no-cache.
    let file = template.cache_file.as_deref().and_then(|f| f.parent()).map(|dir| {
        let key = cache::key(template, &checker.poses);
        (cache::file(dir, &key), key)
    });
    let from_file = match &file {
        Some((path, key)) if template.origin == facerig_core::template::LoadOrigin::Cache => match cache::read(path, key) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("warning: {e}; measuring the template again");
                None
            }
        },
        _ => None,
    };
    let (measured, how) = match from_file {
        Some(p) => (p, "read from the cache"),
        None => {
            let (n, b) = (&template.neutral.positions, &template.blendshapes);
            let (reference, (tooth_depths, lid_clearances)) =
                rayon::join(|| checker.measure(n, b), || rayon::join(|| checker.tooth_depths(n, b), || checker.lid_clearances(n, b)));
            let p = cache::Prepared { reference, tooth_depths, lid_clearances };
            if let Some((path, key)) = &file {
                // The cache is an optimisation: failing to write it only costs speed.
                if let Err(e) = cache::write(path, &p, key) {
                    eprintln!("warning: assembly cache not written: {e}");
                }
            }
            (p, "computed")
        }
    };
    let prepared = Prepared {
        digest: template.digest.clone(),
        assembler,
        checker,
        reference: Arc::new(measured.reference),
        tooth_depths: Arc::new(measured.tooth_depths),
        lid_clearances: Arc::new(measured.lid_clearances),
        pending: None,
    };
    Ok((prepared, how))
}

/// The assembled subject, the report section and one warning line per failed check.
pub struct Assembled {
    pub assembly: Assembly,
    pub report: serde_json::Value,
    pub warnings: Vec<String>,
}

/// Fits the secondary parts to `neutral` (its skin only), rebuilds every shape's
/// secondary offsets from its face motion, and checks the result against the template.
pub fn assemble_and_check(template: &Template, neutral: &[Vec3], shapes: &[Blendshape]) -> Result<Assembled, AssemblyError> {
    let shapes_in = shapes;
    let (assembler, checker, reference, tooth_depths, lid_clearances, preparation, prepare_s) = prepared(template)?;
    let t0 = Instant::now();
    let fit = assembler.fit_neutral(template, neutral)?;
    let fit_s = t0.elapsed().as_secs_f64();
    // The blinks close on the subject's own lids before the parts follow them.
    let t0 = Instant::now();
    let mut closed = shapes.to_vec();
    let blinks = checker.close_blinks(&fit.positions, &mut closed);
    let blink_s = t0.elapsed().as_secs_f64();
    // Every shape's lids stay over the eyeballs (turned by the shape's gaze).
    let t0 = Instant::now();
    let lids = checker.keep_lids_over(&fit.positions, &mut closed, &lid_clearances);
    let lids_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let (mut shapes, drive) = assembler.drive(template, &fit, &closed)?;
    let drive_s = t0.elapsed().as_secs_f64();
    // The lips, which the method made, are kept off the teeth, which the jaw carries.
    let t0 = Instant::now();
    let lips = checker.clear_teeth(&fit.positions, &mut shapes, &tooth_depths);
    let combinations = checker.clear_combinations(&fit.positions, &mut shapes, &tooth_depths);
    let lips_s = t0.elapsed().as_secs_f64();
    // The lashes on the lids as the shapes finally move them.
    let lash_follow = assembler.keep_lashes_on_lids(&fit.positions, &mut shapes);
    let t0 = Instant::now();
    let checks = checker.measure(&fit.positions, &shapes).compare(&reference);
    let checks_s = t0.elapsed().as_secs_f64();
    // For measurements (docs/assembly.md): the same checks on the input as given, e.g.
    // a sampled identity's own parts with the method's secondary offsets.
    let input_checks = std::env::var_os("FACERIG_ASSEMBLY_INPUT_CHECKS")
        .map(|_| serde_json::to_value(checker.measure(neutral, shapes_in).compare(&reference)).unwrap_or_default());
    let mut warnings = Vec::new();
    for name in &checks.failed {
        let c = match *name {
            "teeth_through_lips" => &checks.teeth_through_lips,
            "eyeballs_through_lids" => &checks.eyeballs_through_lids,
            "lid_gap_at_blink" => &checks.lid_gap_at_blink,
            "lash_to_lid" => &checks.lash_to_lid,
            _ => &checks.lid_eyeball_contact,
        };
        let points = |p: Option<usize>| p.map(|p| format!(", {p} points")).unwrap_or_default();
        let at = match c.failing_poses.as_slice() {
            [one] => one.clone(),
            many => format!("{} poses ({}{})", many.len(), many[..many.len().min(3)].join(", "), if many.len() > 3 { ", …" } else { "" }),
        };
        warnings.push(format!(
            "assembly check {name} fails at {at}, worst {}: {:.2} mm{} (the template's rig there: {:.2} mm{}); {}",
            c.worst_pose,
            c.worst_pose_mm,
            points(c.worst_pose_points),
            c.worst_pose_reference_mm,
            points(c.worst_pose_reference_points),
            c.threshold
        ));
    }
    let mut report = serde_json::json!({
        "method": "identity PCA ridge fit on the skin (Face + HeadNeck); secondary parts from the fitted identity plus the carried skin residual; eyeballs and teeth placed by a similarity; where the PCA does not explain the lids or lips (real scans), eyeballs seated under the lids, lids resting on them, eye parts and lashes on them, teeth behind the lips; offsets from per-region regularized least squares of the template shapes on the face; blinks closed, every shape's lids kept over the eyeballs, lips kept off the teeth (docs/assembly.md)",
        "neutral": &fit.report,
        "blink_closure": &blinks,
        "lids_over_eyeballs": &lids,
        "lip_clearance": &lips,
        "combination_clearance": &combinations,
        "lashes_on_lids": &lash_follow,
        "drive": &drive,
        "checks": &checks,
        "preparation": preparation,
        "timings": { "prepare_s": prepare_s, "fit_s": fit_s, "blink_s": blink_s, "lids_s": lids_s, "drive_s": drive_s, "lips_s": lips_s, "checks_s": checks_s },
    });
    if let Some(c) = input_checks {
        report["input_checks"] = c;
    }
    Ok(Assembled { assembly: Assembly { neutral: fit, shapes, drive }, report, warnings })
}
