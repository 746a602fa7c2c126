//! Automatic landmarks (docs/registration.md, "Automatic landmarks") on a real scan — the
//! menpo3d `james` scan with its 68 annotated landmarks (tests/data/real/james at the repository root) — as given
//! and turned by arbitrary rotations, and on a synthetic identity of the template, whose
//! true vertex positions are known. They need the mediapipe environment
//! (`scripts/landmarks-env.sh`): without it they skip with a message, except under CI=true,
//! where they fail.

use facerig_core::mesh::read_mesh;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_register::detect::{detect_landmarks, Detected, Detector, Surface, TemplateMap, MISSING_DETECTOR};
use facerig_register::synthetic::{make_scan, motion, random_rotation, truth_neutral, ScanOptions};
use facerig_register::{landmarks, Scan, Units};
use facerig_textures::io::read_texture;
use facerig_textures::Texture;
use glam::{DMat3, DVec3, Mat3, Quat, Vec3};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn detector() -> Option<Detector> {
    match Detector::find() {
        Some(d) => Some(d),
        None if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("CI=true and {MISSING_DETECTOR}"),
        None => {
            eprintln!("SKIPPED: {MISSING_DETECTOR}");
            None
        }
    }
}

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

struct James {
    scan: Scan,
    albedo: Texture,
    /// cm, centred on the scan's centroid.
    positions: Vec<Vec3>,
    /// The 68 annotations in Multi-PIE order, same frame.
    annotated: Vec<Vec3>,
}

fn james() -> &'static James {
    static J: OnceLock<James> = OnceLock::new();
    J.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/real/james");
        let obj = dir.join("james.obj");
        let scan = Scan::from_mesh(&read_mesh(&obj).unwrap(), &obj).unwrap();
        let albedo = read_texture(&dir.join("james_albedo.png")).unwrap();
        let (lo, hi) = scan.bounds();
        let units = Units::detect((hi - lo).max_element() as f64);
        assert_eq!(units, Units::Mm);
        let c = scan.centroid().as_vec3();
        let to_cm = |p: Vec3| (p - c) * 0.1;
        let positions = scan.raw_positions.iter().map(|&p| to_cm(p)).collect();
        // The landmark reader puts the .ljson's labelled blocks in Multi-PIE order.
        let ljson = dir.join("james.ljson");
        let given = landmarks::resolve(&landmarks::read(&ljson).unwrap(), &scan.raw_positions, &ljson).unwrap();
        assert_eq!(given.len(), 68);
        let annotated = given.iter().map(|&(_, p)| to_cm(p)).collect();
        James { scan, albedo, positions, annotated }
    })
}

/// Multi-PIE landmarks checked, with their names.
const KEY: [(usize, &str); 7] =
    [(36, "right eye outer corner"), (39, "right eye inner corner"), (42, "left eye inner corner"), (45, "left eye outer corner"), (30, "nose tip"), (48, "right mouth corner"), (54, "left mouth corner")];
/// Per landmark, mm (measured: ≤ 4.6 mm over rotations; docs/registration.md).
const KEY_TOLERANCE_MM: f32 = 6.0;
/// Mean over the seven, mm (measured ≈ 2.2 mm).
const KEY_MEAN_TOLERANCE_MM: f32 = 3.5;

fn detect_james(detector: &Detector, rotation: Mat3) -> (Detected, Vec<Vec3>) {
    let j = james();
    let positions: Vec<Vec3> = j.positions.iter().map(|&p| rotation * p).collect();
    let det = detect_landmarks(detector, &positions, &j.scan.triangles, j.scan.triangle_uvs.as_deref(), Some(&j.albedo), &TemplateMap::embedded())
        .expect("detection runs")
        .expect("a face is found on james");
    (det, j.annotated.iter().map(|&p| rotation * p).collect())
}

fn check_key_landmarks(det: &Detected, truth: &[Vec3], what: &str) {
    let mut errors = Vec::new();
    for (k, name) in KEY {
        let p = det.landmarks68[k].unwrap_or_else(|| panic!("{what}: {name} (landmark {k}) not detected"));
        let e = (p - truth[k]).length() * 10.0;
        eprintln!("{what}: {name}: {e:.2} mm");
        assert!(e <= KEY_TOLERANCE_MM, "{what}: {name} is {e:.2} mm from the annotation");
        errors.push(e);
    }
    let mean = errors.iter().sum::<f32>() / errors.len() as f32;
    eprintln!("{what}: mean {mean:.2} mm, {} correspondences, {} views, {:.2} s", det.correspondences.len(), det.views_tried, det.seconds);
    assert!(mean <= KEY_MEAN_TOLERANCE_MM, "{what}: mean error {mean:.2} mm");
    assert!(det.correspondences.len() >= 250, "{what}: only {} correspondences", det.correspondences.len());
}

#[test]
fn james_landmarks_match_the_annotation() {
    let Some(d) = detector() else { return };
    let (det, truth) = detect_james(&d, Mat3::IDENTITY);
    check_key_landmarks(&det, &truth, "james");
    // james looks roughly along +Z with +Y up (its head is turned ≈ 13° in the scan).
    assert!(det.up.angle_between(Vec3::Y).to_degrees() < 25.0, "up {:?}", det.up);
    assert!((-det.view_dir).angle_between(Vec3::Z).to_degrees() < 25.0, "view {:?}", det.view_dir);
}

/// The brows (iBUG 17–26) from dlib's iBUG shape predictor: all ten found, set-matched per
/// brow against the annotation (the annotator's order within a brow is a convention), in
/// mm (measured 2.56 mm; MediaPipe's contours, the brows before, 5.5 mm).
const BROW_MEAN_TOLERANCE_MM: f64 = 3.5;

#[test]
fn james_brows_follow_the_ibug_convention() {
    let Some(d) = detector() else { return };
    let (det, truth) = detect_james(&d, Mat3::IDENTITY);
    let brows: Vec<Vec3> = (17..27).map(|k| det.landmarks68[k].unwrap_or_else(|| panic!("brow landmark {k} not detected (dlib missing from .venv-landmarks?)"))).collect();
    let mut predicted = vec![Vec3::splat(f32::NAN); 68];
    predicted[17..27].copy_from_slice(&brows);
    let reference: Vec<(usize, Vec3)> = (17..27).map(|k| (k, truth[k] * 10.0)).collect();
    let predicted: Vec<Vec3> = predicted.iter().map(|&p| p * 10.0).collect();
    let groups = landmarks::set_matched_errors(&predicted, &reference);
    assert_eq!(groups.len(), 1);
    eprintln!("james brows: {:.2} mm", groups[0].mean);
    assert!(groups[0].mean <= BROW_MEAN_TOLERANCE_MM, "james's detected brows are {:.2} mm from the annotation", groups[0].mean);
}

#[test]
fn rotated_james_gives_the_same_landmarks() {
    let Some(d) = detector() else { return };
    let (reference, _) = detect_james(&d, Mat3::IDENTITY);
    for seed in [3, 17] {
        let r = random_rotation(seed).as_mat3();
        let (det, truth) = detect_james(&d, r);
        check_key_landmarks(&det, &truth, &format!("james rotated (seed {seed})"));
        // The orientation estimate turns with the scan.
        let up = det.up.angle_between(r * reference.up).to_degrees();
        let view = det.view_dir.angle_between(r * reference.view_dir).to_degrees();
        assert!(up < 3.0 && view < 3.0, "seed {seed}: up off by {up:.2}°, view by {view:.2}°");
    }
}

/// A sampled identity (Face + HeadNeck, shading only: the renders have no albedo), turned
/// and moved: every correspondence against the true position of its template vertex.
#[test]
fn synthetic_identity_correspondences_are_within_millimetres() {
    let Some(d) = detector() else { return };
    let t = template();
    let truth = truth_neutral(t, 7, 6);
    let rotation = random_rotation(29);
    let s = make_scan(
        t,
        &truth,
        &ScanOptions {
            subdivision: 2,
            jitter: 0.3,
            holes: 2,
            hole_radius_cm: 0.8,
            neck_cut_y: Some(-12.0),
            noise_mm: 0.1,
            units: Units::Mm,
            motion: motion(rotation, DVec3::new(4.0, -2.0, 7.0)),
            albedo_size: None,
            layout: Default::default(),
            seed: 7,
        },
    );
    let scan = Scan::from_mesh(&s.mesh, Path::new("synthetic.obj")).unwrap();
    let centre = scan.centroid().as_vec3();
    let frame = |p: Vec3| (p - centre) * 0.1;
    let positions: Vec<Vec3> = scan.raw_positions.iter().map(|&p| frame(p)).collect();
    let det = detect_landmarks(&d, &positions, &scan.triangles, None, None, &TemplateMap::embedded()).unwrap().expect("a face");
    let mut e: Vec<f32> = det.correspondences.iter().map(|&(v, p)| (p - frame(s.raw_from_truth.apply(truth[v as usize]))).length() * 10.0).collect();
    e.sort_by(f32::total_cmp);
    let (median, p90) = (e[e.len() / 2], e[e.len() * 9 / 10]);
    let off = DMat3::from_cols_array(&det.template_to_input.rotation.mul_mat3(&s.raw_from_truth.rotation.transpose()).to_cols_array());
    let angle = glam::DQuat::from_mat3(&off).to_axis_angle().1.to_degrees();
    eprintln!("synthetic: {} correspondences, median {median:.2} mm, p90 {p90:.2} mm, pose off by {angle:.2}°, scale {:.4}", e.len(), det.template_to_input.scale);
    assert!(e.len() >= 250, "{} correspondences", e.len());
    assert!(median < 3.0 && p90 < 6.0, "median {median:.2} mm, p90 {p90:.2} mm");
    assert!(angle < 2.0, "pose off by {angle:.2}°");
    // The truth is the template's size up to its identity (a similarity, not exactly 1).
    let scale = det.template_to_input.scale / (s.raw_from_truth.scale * 0.1);
    assert!((scale - 1.0).abs() < 0.05, "scale {scale}");
}

/// dlib in its own process beside MediaPipe's (how `detect_landmarks` runs it on textured
/// scans) gives exactly the points that the MediaPipe process gives when it runs dlib
/// itself: the same images, the same model, the same numbers to the last bit.
#[test]
fn dlib_beside_mediapipe_gives_the_in_process_points() {
    let Some(d) = detector() else { return };
    let j = james();
    let surface = Surface::new(&j.positions, &j.scan.triangles, j.scan.triangle_uvs.as_deref(), Some(&j.albedo));
    assert!(surface.textured());
    // james looks along +Z: frontal, and turned 15° either way.
    let images: Vec<_> = [0.0f32, -15.0, 15.0]
        .iter()
        .map(|&yaw| surface.render(&surface.camera(Quat::from_rotation_y(yaw.to_radians()) * -Vec3::Z, Vec3::Y, 400)))
        .collect();
    let alone = d.start().expect("MediaPipe process").detect_with(&images, true).expect("detection with dlib in the MediaPipe process");
    let beside = d.start_with_ibug68().expect("MediaPipe and dlib processes").detect_with(&images, true).expect("detection with dlib beside");
    let mut with_dlib = 0;
    for (k, (a, b)) in alone.iter().zip(&beside).enumerate() {
        let (a, b) = (a.as_ref().unwrap_or_else(|| panic!("view {k}: no face")), b.as_ref().expect("the same faces"));
        assert_eq!(a.score.to_bits(), b.score.to_bits(), "view {k}: detector score");
        assert_eq!(a.points, b.points, "view {k}: MediaPipe's points");
        assert_eq!(a.ibug68, b.ibug68, "view {k}: dlib's points");
        with_dlib += a.ibug68.is_some() as usize;
    }
    assert!(with_dlib >= 2, "dlib found james on {with_dlib} of 3 views (dlib missing from .venv-landmarks?)");
}

/// No face on a sphere: `Ok(None)`, not an error or a made-up face.
#[test]
fn no_face_on_a_sphere() {
    let Some(d) = detector() else { return };
    let (mut positions, mut triangles) = (Vec::new(), Vec::new());
    let (nu, nv) = (48u32, 24u32);
    for j in 0..=nv {
        for i in 0..nu {
            let (th, ph) = (std::f32::consts::PI * j as f32 / nv as f32, std::f32::consts::TAU * i as f32 / nu as f32);
            positions.push(Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()) * 10.0);
        }
    }
    for j in 0..nv {
        for i in 0..nu {
            let (a, b, c, e) = (j * nu + i, j * nu + (i + 1) % nu, (j + 1) * nu + i, (j + 1) * nu + (i + 1) % nu);
            triangles.push([a, c, b]);
            triangles.push([b, c, e]);
        }
    }
    let det = detect_landmarks(&d, &positions, &triangles, None, None, &TemplateMap::embedded()).unwrap();
    assert!(det.is_none(), "a face on a sphere: {:?}", det.map(|d| d.score));
}

/// The shipped table matches the template it was made from: every vertex on the Face
/// part at the position recorded, 68 landmark entries, none on the jaw line or the brows.
#[test]
fn embedded_table_matches_the_template() {
    let t = template();
    let map = TemplateMap::embedded();
    assert_eq!(map.template, t.id(), "the table was derived from another template: rerun the derive_mediapipe_map example");
    let face = t.part("Face").unwrap();
    assert!(map.points.len() >= 300, "{} points", map.points.len());
    for p in &map.points {
        assert!(face.vertices.contains(&p.vertex), "mp {} → vertex {} is not on the Face part", p.mp, p.vertex);
        let d = (Vec3::from(p.vertex_position) - t.neutral.positions[p.vertex as usize]).length();
        assert!(d < 1e-3, "mp {}: vertex {} moved by {d} cm", p.mp, p.vertex);
        assert!((Vec3::from(p.lifted) - Vec3::from(p.vertex_position)).length() < 0.6, "mp {} lifted far from its vertex", p.mp);
    }
    assert_eq!(map.landmarks68.len(), 68);
    assert!(map.landmarks68[..27].iter().all(Option::is_none));
    for k in [30, 36, 39, 42, 45, 48, 54] {
        assert!(map.landmarks68[k].is_some(), "landmark {k} has no entry");
    }
}
