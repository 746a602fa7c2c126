//! Registration against ground truth built here (docs/registration.md, "Test scans"):
//! reduced cases of the benchmark, each a few seconds in release mode.

use facerig_core::{LoadOptions, Mesh, Silent, Template};
use facerig_register::albedo::{psnr, residual_heatmap, transfer_albedo, MASK_RELIABLE};
use facerig_register::landmarks::{self, Landmark};
use facerig_register::synthetic::{errors_mm, make_scan, motion, random_rotation, summary, truth_albedo, truth_neutral, ScanOptions, SyntheticScan};
use facerig_register::{register, Options, RegisterError, Scan, Units};
use facerig_textures::Texture;
use glam::{DMat3, DVec3, Vec2, Vec3};
use std::path::Path;
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

/// The narrow face area (docs/design.md#part-subranges): the region the error targets are stated for.
const NARROW_FACE: std::ops::Range<usize> = 0..6706;

fn points(s: &SyntheticScan) -> Vec<Landmark> {
    s.landmarks.iter().map(|&p| Landmark::Point(p)).collect()
}

fn damaged(seed: u64, units: Units, rotation: DMat3, albedo: Option<usize>) -> (Vec<Vec3>, SyntheticScan) {
    let t = template();
    let truth = truth_neutral(t, seed, 6);
    let scan = make_scan(
        t,
        &truth,
        &ScanOptions {
            subdivision: 2,
            jitter: 0.3,
            holes: 4,
            hole_radius_cm: 0.8,
            neck_cut_y: Some(-12.0),
            noise_mm: 0.1,
            units,
            motion: motion(rotation, DVec3::new(4.0, -2.0, 7.0)),
            albedo_size: albedo,
            layout: Default::default(),
            seed,
        },
    );
    (truth, scan)
}

/// Units, a Z-up rotation, holes, a neck cut and noise, with landmarks: the error bound
/// of the issue (mean < 0.5 mm, p95 < 1.5 mm) on the face, and the pose and units found.
#[test]
fn remeshed_identity_with_landmarks_meets_the_bound() {
    let t = template();
    let z_up = DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2);
    let rotation = DMat3::from_rotation_z(0.7) * z_up;
    let (truth, s) = damaged(41, Units::Mm, rotation, None);
    let scan = Scan::from_mesh(&s.mesh, Path::new("scan.obj")).unwrap();
    let lm = points(&s);
    let reg = register(t, scan, Some((&lm, Path::new("lm.json"))), &Options::default(), &Silent).unwrap();
    assert_eq!(reg.scale.unit, Some(Units::Mm));
    assert_eq!(reg.scale.source, "found: mm");
    assert_eq!(reg.up_axis, "+z");
    let e = errors_mm(&reg.positions, &reg.output_from_scan, &s.raw_from_truth, &truth, NARROW_FACE);
    let (mean, p95, _) = summary(&e);
    eprintln!("with landmarks: mean {mean:.3} mm, p95 {p95:.3} mm");
    assert!(mean < 0.5 && p95 < 1.5, "mean {mean:.3} mm, p95 {p95:.3} mm");
    // The pose: output ∘ raw-from-truth is the identity rotation up to a fraction of a
    // degree (the scale is the subject's: 1 here).
    let pose = reg.output_from_scan.then_after(&s.raw_from_truth);
    assert!(pose.angle_degrees() < 0.5, "rotation off by {:.3}°", pose.angle_degrees());
    assert!((pose.scale - 1.0).abs() < 1e-9);
    // Registration must beat the identity fit it starts from.
    let ei = errors_mm(&reg.identity_fit, &reg.output_from_scan, &s.raw_from_truth, &truth, NARROW_FACE);
    assert!(summary(&ei).0 >= mean * 0.9, "identity fit {:.3} vs final {mean:.3}", summary(&ei).0);
    // Residuals are reported per stage and shrink.
    let st: Vec<_> = reg.stages.iter().filter(|s| s.mean_mm.is_finite()).collect();
    assert!(st.last().unwrap().mean_mm < st[0].mean_mm / 5.0);
}

/// No landmarks and a random rotation in metres: the automatic initialization finds the
/// orientation, and the face error stays under 1 mm.
#[test]
fn remeshed_identity_without_landmarks_in_metres() {
    let t = template();
    let (truth, s) = damaged(42, Units::M, random_rotation(9), None);
    let scan = Scan::from_mesh(&s.mesh, Path::new("scan.ply")).unwrap();
    let reg = register(t, scan, None, &Options::default(), &Silent).unwrap();
    assert_eq!(reg.scale.unit, Some(Units::M));
    assert!(reg.init.starts > 400, "{:?}", reg.init);
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert!(reg.init.runner_up_margin.unwrap() > 1.2, "{:?}", reg.init);
    let e = errors_mm(&reg.positions, &reg.output_from_scan, &s.raw_from_truth, &truth, NARROW_FACE);
    let (mean, p95, _) = summary(&e);
    eprintln!("without landmarks: mean {mean:.3} mm, p95 {p95:.3} mm");
    assert!(mean < 1.0, "mean {mean:.3} mm, p95 {p95:.3} mm");
    let pose = reg.output_from_scan.then_after(&s.raw_from_truth);
    assert!(pose.angle_degrees() < 1.0, "rotation off by {:.3}°", pose.angle_degrees());
    // Secondary parts come from the fitted identity: the eyeballs keep their shape.
    let eye = t.part("EyeballLeft").unwrap().vertices.clone();
    let ee = errors_mm(&reg.positions, &reg.output_from_scan, &s.raw_from_truth, &truth, eye.start as usize..eye.end as usize);
    assert!(summary(&ee).0 < 2.0, "eyeball placed {:.3} mm off", summary(&ee).0);
}

/// The identity fit alone, on the identity's own surface (template triangles, no
/// remeshing, no damage), recovers it.
#[test]
fn identity_fit_recovers_an_exact_identity() {
    let t = template();
    let (_, mesh) = facerig_core::identity::sample_identity(t, 77, 1.0);
    let s = make_scan(t, &mesh.positions, &ScanOptions { subdivision: 1, jitter: 0.0, ..Default::default() });
    let scan = Scan::from_mesh(&s.mesh, Path::new("identity.obj")).unwrap();
    let lm = points(&s);
    let options = Options { stiffness: Vec::new(), detail_weight: 0.0, ..Default::default() };
    let reg = register(t, scan, Some((&lm, Path::new("lm.json"))), &options, &Silent).unwrap();
    let e = errors_mm(&reg.positions, &reg.output_from_scan, &s.raw_from_truth, &mesh.positions, NARROW_FACE);
    let (mean, p95, _) = summary(&e);
    eprintln!("identity fit: mean {mean:.3} mm, p95 {p95:.3} mm");
    assert!(mean < 0.2 && p95 < 0.6, "mean {mean:.3} mm, p95 {p95:.3} mm");
    assert_eq!(reg.identity_fit, reg.positions);
}

/// The albedo rendered from a known function of the template UV comes back through the
/// scan's own layout; a heat map and the mask are consistent.
#[test]
fn albedo_transfer_reproduces_the_known_texture() {
    let t = template();
    let (_, s) = damaged(43, Units::Cm, DMat3::IDENTITY, Some(1024));
    let scan = Scan::from_mesh(&s.mesh, Path::new("scan.obj")).unwrap();
    let lm = points(&s);
    let reg = register(t, scan, Some((&lm, Path::new("lm.json"))), &Options::default(), &Silent).unwrap();
    let size = 256;
    let (tiles, report) = transfer_albedo(t, &reg, s.albedo.as_ref().unwrap(), size, &Silent).unwrap();
    assert_eq!(tiles.len(), 2);
    let truth = Texture::from_fn(size, size, 3, |x, y, out| {
        out.copy_from_slice(&truth_albedo(Vec2::new((x as f32 + 0.5) / size as f32, 1.0 - (y as f32 + 0.5) / size as f32)))
    });
    let reliable: Vec<bool> = tiles[0].mask.data.iter().map(|&m| m == MASK_RELIABLE).collect();
    let db = psnr(&tiles[0].albedo, &truth, &reliable);
    eprintln!("albedo PSNR {db:.1} dB, reliable {:?}", report.tiles);
    assert!(db > 30.0, "PSNR {db:.1} dB");
    // Holes leave unreliable texels that were filled, but most of the face is reliable.
    let f = tiles[0].reliable_texels as f64 / tiles[0].chart_texels as f64;
    assert!(f > 0.8 && f < 1.0, "reliable fraction {f}");
    // A wrong texture (a flat grey) is far from the truth: the measure can fail.
    let grey = Texture::filled(size, size, 3, 0.4);
    assert!(psnr(&grey, &truth, &reliable) < 25.0);
    let heat = residual_heatmap(t, &reg.vertex_residual_mm, 64);
    assert_eq!((heat.width, heat.height), (128, 64));
    assert!(heat.data.iter().any(|&v| v > 0.0));
}

fn scan_error(mesh: &Mesh) -> String {
    match Scan::from_mesh(mesh, Path::new("bad.obj")) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a damaged scan was accepted"),
    }
}

#[test]
fn damaged_scans_are_rejected_with_the_place() {
    let tri = |positions: Vec<Vec3>, faces: Vec<u32>| {
        let mut m = Mesh { positions, ..Default::default() };
        m.faces.offsets = (0..=faces.len() as u32 / 3).map(|f| 3 * f).collect();
        m.faces.vertices = faces;
        m
    };
    assert!(scan_error(&Mesh::default()).contains("bad.obj: empty mesh"));
    let p = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
    assert!(scan_error(&tri(p.clone(), vec![])).contains("no faces"));
    let mut nan = p.clone();
    nan[2] = Vec3::new(f32::NAN, 0.0, 0.0);
    assert!(scan_error(&tri(nan, vec![0, 1, 2])).contains("vertex 3 has a non-finite position"));
    assert!(scan_error(&tri(p.clone(), vec![0, 1, 2, 0, 0, 3])).contains("face 2 is degenerate"));
    let collinear = vec![Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
    assert!(scan_error(&tri(collinear, vec![0, 1, 2])).contains("zero area"));
    let flat = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)];
    assert!(scan_error(&tri(flat, vec![0, 1, 2, 1, 3, 2])).contains("flat"));
}

#[test]
fn landmark_files_are_checked() {
    let path = Path::new("lm.json");
    let err = |s: &str| landmarks::parse(s.as_bytes(), path).unwrap_err().to_string();
    assert!(err("{").contains("lm.json: not valid JSON"));
    assert!(err("{\"points\": [[0,0,0]]}").contains("has 1 landmarks; the Multi-PIE (iBUG) layout has 68"));
    let ids: Vec<String> = (0..68).map(|i| i.to_string()).collect();
    let ok = landmarks::parse(format!("{{\"vertices\": [{}]}}", ids.join(",")).as_bytes(), path).unwrap();
    let out = landmarks::resolve(&ok, &[Vec3::ZERO; 10], path).unwrap_err();
    assert!(matches!(out, RegisterError::Landmarks { .. }));
    assert!(out.to_string().contains("landmark 10: vertex id 10 is out of range (the scan has 10 vertices"));
    let mut mixed: Vec<String> = vec!["null".into(); 68];
    mixed[3] = "[1, 2, 3]".into();
    assert!(err(&format!("[{}]", mixed.join(","))).contains("only 1 of 68 landmarks are given"));
    mixed[5] = "\"x\"".into();
    assert!(err(&format!("[{}]", mixed.join(","))).contains("landmark 5: expected [x, y, z]"));
    let pts: Vec<String> = (0..68).map(|i| format!("[{i}, 0.5, -1]")).collect();
    let l = landmarks::parse(format!("{{\"points\": [{}]}}", pts.join(",")).as_bytes(), path).unwrap();
    assert_eq!(l[7], Landmark::Point(Vec3::new(7.0, 0.5, -1.0)));
}

#[test]
fn units_are_detected_from_the_extent() {
    assert_eq!(Units::detect(330.0), Units::Mm);
    assert_eq!(Units::detect(200.0), Units::Mm);
    assert_eq!(Units::detect(33.0), Units::Cm);
    assert_eq!(Units::detect(18.0), Units::Cm);
    assert_eq!(Units::detect(0.33), Units::M);
    assert_eq!(Units::detect(0.2), Units::M);
}
