//! Automatic landmarks on a real scan against its annotated 68 (docs/registration.md,
//! "Automatic landmarks"): per-landmark error (mm) and time per stage.
//!
//! cargo run --release --ignore-rust-version -p facerig-register --example detect_bench -- \
//!     --scan james.obj [--albedo james.png] --ljson james.ljson [--rotations N] [--directions N] [--rolls N] [--map TABLE.json] [--debug DIR]
//!
//! The scan is converted to cm by its detected unit and centred; `--rotations N` adds N
//! runs on the scan turned by random rotations (seeds 1..N), the annotations turned with it.
//! The ljson is menpo's (james.ljson of menpo3d): its groups are in another order than
//! Multi-PIE's; the landmark reader puts them in Multi-PIE order by their labels. Any
//! landmark file `register --check-landmarks` reads works (a partial one is scored on its points:
//! flame-fitting's 51 as `{"points": [...]}`, MeshMonk's 5 as 68 with nulls, as
//! scripts/real_scans.py writes them). Without `--albedo` the views are the shading alone.

use facerig_core::mesh::read_mesh;
use facerig_register::detect::{detect_landmarks_with, DetectOptions, Detected, Detector, TemplateMap};
use facerig_register::synthetic::random_rotation;
use facerig_register::{landmarks, Scan, Units};
use facerig_textures::io::read_texture;
use glam::{DMat3, Vec3};
use std::path::PathBuf;

const NAMES: [(usize, &str); 7] =
    [(36, "right eye outer"), (39, "right eye inner"), (42, "left eye inner"), (45, "left eye outer"), (30, "nose tip"), (48, "mouth right"), (54, "mouth left")];

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).map(|i| args[i + 1].clone())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(seed) = arg(&args, "--synthetic") {
        return synthetic(&args, seed.parse().unwrap());
    }
    let scan_path = PathBuf::from(arg(&args, "--scan").expect("--scan"));
    let ljson = PathBuf::from(arg(&args, "--ljson").expect("--ljson"));
    let rotations: u64 = arg(&args, "--rotations").map(|s| s.parse().unwrap()).unwrap_or(0);
    let mut options = DetectOptions::default();
    if let Some(d) = arg(&args, "--directions") {
        options.directions = d.parse().unwrap();
    }
    if let Some(r) = arg(&args, "--rolls") {
        options.rolls = r.parse().unwrap();
    }
    options.debug_dir = arg(&args, "--debug").map(PathBuf::from);
    let mesh = read_mesh(&scan_path).expect("scan");
    let scan = Scan::from_mesh(&mesh, &scan_path).expect("scan");
    let albedo = arg(&args, "--albedo").map(|p| read_texture(&PathBuf::from(p)).expect("albedo"));
    let (lo, hi) = scan.bounds();
    let units = Units::detect((hi - lo).max_element() as f64);
    let to_cm = units.to_cm() as f32;
    let centre = scan.centroid().as_vec3();
    let positions: Vec<Vec3> = scan.raw_positions.iter().map(|&p| (p - centre) * to_cm).collect();
    // The landmark reader puts the .ljson's labelled blocks in Multi-PIE order; a partial
    // annotation (the 51 without the jaw line, MeshMonk's 5 as 68 with nulls) is scored on
    // the points it has.
    let given = landmarks::resolve(&landmarks::read_reference(&ljson).expect("--ljson"), &scan.raw_positions, &ljson).expect("--ljson");
    let mut annotated: Vec<Option<Vec3>> = vec![None; landmarks::COUNT];
    for &(i, p) in &given {
        annotated[i] = Some((p - centre) * to_cm);
    }
    eprintln!("{}: {} vertices, {} triangles, units {}, albedo {}", scan_path.display(), positions.len(), scan.triangles.len(), units.name(), albedo.is_some());
    let detector = Detector::find().expect(facerig_register::detect::MISSING_DETECTOR);
    let map = match arg(&args, "--map") {
        Some(p) => serde_json::from_slice(&std::fs::read(p).expect("--map")).expect("--map parses"),
        None => TemplateMap::embedded(),
    };

    let mut all = Vec::new();
    for seed in 0..=rotations {
        let r = if seed == 0 { DMat3::IDENTITY } else { random_rotation(seed) }.as_mat3();
        let pos: Vec<Vec3> = positions.iter().map(|&p| r * p).collect();
        let truth: Vec<Option<Vec3>> = annotated.iter().map(|p| p.map(|p| r * p)).collect();
        let det = detect_landmarks_with(&detector, &pos, &scan.triangles, scan.triangle_uvs.as_deref(), albedo.as_ref(), &map, &options).expect("detection");
        let Some(det) = det else {
            println!("rotation seed {seed}: no face found");
            continue;
        };
        if seed == 0 && args.iter().any(|a| a == "--roll-sweep") {
            roll_sweep(&detector, &pos, &scan.triangles, scan.triangle_uvs.as_deref(), albedo.as_ref(), &det);
        }
        let errors = report(seed, &det, &truth, r);
        all.push(errors);
    }
    if all.len() > 1 {
        // f32::max skips the NaN of a point the annotation lacks (printed as 0.00).
        let worst: Vec<f32> = (0..NAMES.len()).map(|i| all.iter().map(|e| e[i]).fold(0.0, f32::max)).collect();
        println!("worst over {} runs: {}", all.len(), NAMES.iter().zip(&worst).map(|((_, n), e)| format!("{n} {e:.2}")).collect::<Vec<_>>().join(", "));
    }
}

/// A sampled identity of the template as a synthetic scan (shading only, no eyeballs: the
/// scan is Face + HeadNeck), turned by `--rotations` random rotations: the error of every
/// correspondence against the true position of its template vertex, and of the 68.
fn synthetic(args: &[String], seed: u64) {
    use facerig_core::{LoadOptions, Silent, Template};
    use facerig_register::synthetic::{make_scan, motion, truth_neutral, ScanOptions};
    let template = Template::load(&LoadOptions::default(), &Silent).expect("template");
    let truth = truth_neutral(&template, seed, 6);
    let rotations: u64 = arg(args, "--rotations").map(|s| s.parse().unwrap()).unwrap_or(0);
    let detector = Detector::find().expect(facerig_register::detect::MISSING_DETECTOR);
    let map = TemplateMap::embedded();
    for r in 0..=rotations {
        let rot = if r == 0 { DMat3::IDENTITY } else { random_rotation(100 + r) };
        let s = make_scan(
            &template,
            &truth,
            &ScanOptions {
                subdivision: 2,
                jitter: 0.3,
                holes: 0,
                hole_radius_cm: 0.8,
                neck_cut_y: Some(-12.0),
                noise_mm: 0.1,
                units: Units::Mm,
                motion: motion(rot, glam::DVec3::new(4.0, -2.0, 7.0)),
                albedo_size: None,
                layout: Default::default(),
                seed,
            },
        );
        let scan = Scan::from_mesh(&s.mesh, std::path::Path::new("synthetic.obj")).unwrap();
        let to_cm = Units::Mm.to_cm() as f32;
        let centre = scan.centroid().as_vec3();
        let frame = |p: Vec3| (p - centre) * to_cm;
        let positions: Vec<Vec3> = scan.raw_positions.iter().map(|&p| frame(p)).collect();
        let det = detect_landmarks_with(&detector, &positions, &scan.triangles, None, None, &map, &DetectOptions::default()).expect("detection");
        let Some(det) = det else {
            println!("synthetic seed {seed}, rotation {r}: no face found");
            continue;
        };
        let mut e: Vec<f32> = det.correspondences.iter().map(|&(v, p)| (p - frame(s.raw_from_truth.apply(truth[v as usize]))).length() * 10.0).collect();
        e.sort_by(f32::total_cmp);
        let q = |f: f32| e[((e.len() - 1) as f32 * f) as usize];
        let e68: Vec<String> = det.landmarks68.iter().enumerate().filter_map(|(k, p)| p.map(|p| format!("{k}:{:.1}", (p - frame(s.landmarks[k])).length() * 10.0))).collect();
        let rot_err = det.template_to_input.rotation.mul_mat3(&s.raw_from_truth.rotation.transpose());
        println!(
            "synthetic seed {seed}, rotation {r}: {} correspondences, error median {:.2} mm, p90 {:.2}, max {:.2}; pose off by {:.2}°, scale {:.3} (truth {:.3}); {:.2} s\n  68 (mm): {}",
            e.len(),
            q(0.5),
            q(0.9),
            q(1.0),
            glam::DQuat::from_mat3(&rot_err).to_axis_angle().1.to_degrees(),
            det.template_to_input.scale,
            s.raw_from_truth.scale * to_cm as f64,
            det.seconds,
            e68.join(" ")
        );
    }
}

/// Which in-plane rolls and yaws of the frontal whole-scan view MediaPipe still finds the face in.
fn roll_sweep(detector: &Detector, pos: &[Vec3], tris: &[[u32; 3]], uvs: Option<&[[glam::Vec2; 3]]>, albedo: Option<&facerig_textures::Texture>, det: &Detected) {
    use facerig_register::detect::Surface;
    let surface = Surface::new(pos, tris, uvs, albedo);
    let mut session = detector.start().unwrap();
    let size = DetectOptions::default().search_size;
    let rolls: Vec<f32> = (0..24).map(|k| k as f32 * 15.0).collect();
    let cams: Vec<_> = rolls.iter().map(|&a| surface.camera(det.view_dir, glam::Quat::from_axis_angle(det.view_dir, a.to_radians()) * det.up, size)).collect();
    let faces = session.detect(&cams.iter().map(|c| surface.render(c)).collect::<Vec<_>>()).unwrap();
    let found: Vec<String> = rolls.iter().zip(&faces).map(|(a, f)| format!("{a}°:{}", f.as_ref().map(|f| format!("{:.2}", f.score)).unwrap_or("-".into()))).collect();
    println!("roll sweep (frontal, {size} px; detector score or -): {}", found.join(" "));
    let right = det.view_dir.cross(det.up);
    let yaws: Vec<f32> = (-9..=9).map(|k| k as f32 * 10.0).collect();
    let cams: Vec<_> = yaws.iter().map(|&a| { let q = glam::Quat::from_axis_angle(det.up, a.to_radians()); surface.camera(q * det.view_dir, det.up, size) }).collect();
    let faces = session.detect(&cams.iter().map(|c| surface.render(c)).collect::<Vec<_>>()).unwrap();
    let found: Vec<String> = yaws.iter().zip(&faces).map(|(a, f)| format!("{a}°:{}", f.as_ref().map(|f| format!("{:.2}", f.score)).unwrap_or("-".into()))).collect();
    println!("yaw sweep: {}", found.join(" "));
    let cams: Vec<_> = yaws.iter().map(|&a| { let q = glam::Quat::from_axis_angle(right, a.to_radians()); surface.camera(q * det.view_dir, q * det.up, size) }).collect();
    let faces = session.detect(&cams.iter().map(|c| surface.render(c)).collect::<Vec<_>>()).unwrap();
    let found: Vec<String> = yaws.iter().zip(&faces).map(|(a, f)| format!("{a}°:{}", f.as_ref().map(|f| format!("{:.2}", f.score)).unwrap_or("-".into()))).collect();
    println!("pitch sweep: {}", found.join(" "));
}

fn report(seed: u64, det: &Detected, truth: &[Option<Vec3>], r: glam::Mat3) -> Vec<f32> {
    let t = &det.timings;
    println!(
        "rotation seed {seed}: score {:.3}, {} correspondences, fit residual {:.2} mm, faces {}/{} of {} views, {:.2} s (setup {:.2}, detector start {:.2}, search render {:.2}, search detect {:.2}, close-up render {:.2}, close-up detect {:.2}, lift+fit {:.2})",
        det.score,
        det.correspondences.len(),
        det.residual_mm,
        det.faces_found.0,
        det.faces_found.1,
        det.views_tried,
        det.seconds,
        t.setup,
        t.detector_start,
        t.search_render,
        t.search_detect,
        t.closeup_render,
        t.closeup_detect,
        t.lift_and_fit
    );
    // The face's axes against the scan's own (+Y up, +Z forward for james), turned by r.
    let up_err = det.up.angle_between(r * Vec3::Y).to_degrees();
    let fwd_err = (-det.view_dir).angle_between(r * Vec3::Z).to_degrees();
    println!("  face up vs scan +Y: {up_err:.1}°, forward vs scan +Z: {fwd_err:.1}°");
    let mut errs = Vec::new();
    for (k, name) in NAMES {
        let Some(t) = truth[k] else {
            errs.push(f32::NAN);
            print!("  {name} not annotated;");
            continue;
        };
        let e = det.landmarks68[k].map(|p| (p - t).length() * 10.0).unwrap_or(f32::INFINITY);
        errs.push(e);
        print!("  {name} {e:.2} mm;");
    }
    println!();
    // The groups as `register --check-landmarks` reports them (set-matched, mm): the
    // figure docs/real-scans.md compares the registration's with.
    let found: Vec<Vec3> = det.landmarks68.iter().map(|p| p.unwrap_or(Vec3::splat(f32::NAN))).collect();
    let reference: Vec<(usize, Vec3)> = truth.iter().enumerate().filter_map(|(i, t)| Some((i, (*t)?))).filter(|(i, _)| det.landmarks68[*i].is_some()).collect();
    let groups = landmarks::set_matched_errors(&found, &reference);
    println!("  set-matched groups (mm): {}", groups.iter().map(|g| format!("{} {:.2} ({})", g.group, g.mean * 10.0, g.count)).collect::<Vec<_>>().join(", "));
    let mut rest: Vec<String> = Vec::new();
    for k in 17..68 {
        if let Some(p) = det.landmarks68[k] {
            if let Some(t) = truth[k] {
                rest.push(format!("{k}:{:.1}", (p - t).length() * 10.0));
            }
        }
    }
    println!("  all (Multi-PIE index: mm): {}", rest.join(" "));
    if std::env::var_os("DETECT_BENCH_RAW").is_some() {
        for (mp, k) in [(33usize, 36usize), (133, 39), (362, 42), (263, 45), (1, 30), (4, 30), (61, 48), (291, 54)] {
            if let (Some(p), Some(t)) = (det.mediapipe[mp], truth[k]) {
                let d = (p - t) * 10.0;
                let q = det.landmarks68[k].map(|q| (q - t) * 10.0);
                println!("  raw mp {mp} vs annotation {k}: {:.2} mm {:?}; table landmark {:?}", d.length(), d.to_array().map(|x| (x * 10.0).round() / 10.0), q.map(|q| q.to_array().map(|x| (x * 10.0).round() / 10.0)));
            }
        }
    }
    errs
}
