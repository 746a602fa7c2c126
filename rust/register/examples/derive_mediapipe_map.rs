//! Derives `rust/register/data/mediapipe_to_ict.json`, the table of MediaPipe face-mesh
//! points → ICT template vertices that `facerig_register::detect` ships with.
//!
//! cargo run --release --ignore-rust-version -p facerig-register --example derive_mediapipe_map -- [--out FILE] [--debug DIR]
//!
//! The template's neutral (Face, HeadNeck and the eyeballs; shading only, it has no albedo)
//! is rendered the way `detect` renders a scan, close-ups on a grid of yaws and pitches in
//! the template's own frame; MediaPipe (`.venv-landmarks` or `$FACERIG_LANDMARK_PYTHON`)
//! finds its 478 points on each, each is lifted to the surface and the per-point medoid of
//! the reliable lifts is taken. A point is kept when it is not on MediaPipe's face contour
//! (a silhouette on a 3D surface, not a feature), at least 3 views lifted it, its lifts agree
//! (spread ≤ 2.5 mm) and it lies on the Face part (≤ 1.5 mm from it: the irises land on the
//! eyeballs and are left out); it maps to the nearest Face vertex. Each of the 68 Multi-PIE
//! landmarks but the jaw line (0–16: a silhouette, not a surface feature) and the brows
//! (17–26: hair, which the template has not) gets the kept point nearest its template vertex
//! and the offset to it, if that is within 8 mm. `--debug DIR` writes the views with the points marked (PPM).

use facerig_core::{LoadOptions, Silent, Template};
use facerig_register::bvh::Bvh;
use facerig_register::detect::{closeup_cameras, combine_lifts, DetectOptions, Detector, MapLandmark, MapPoint, Surface, TemplateMap, MEDIAPIPE_POINTS};
use facerig_register::rigid::Similarity;
use glam::Vec3;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A Multi-PIE landmark farther than this from every kept point gets no entry.
const MAX_LANDMARK_OFFSET_CM: f32 = 0.8;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).map(|i| args[i + 1].clone())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(arg(&args, "--out").unwrap_or_else(|| "rust/register/data/mediapipe_to_ict.json".into()));
    let debug = arg(&args, "--debug").map(PathBuf::from);
    let template = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
    let detector = Detector::find().expect(facerig_register::detect::MISSING_DETECTOR);
    let mut session = detector.start().expect("detector");

    let pos = &template.neutral.positions;
    let parts = ["Face", "HeadNeck", "EyeballLeft", "EyeballRight"];
    let face_part = template.part("Face").unwrap().clone();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut face_triangles: Vec<[u32; 3]> = Vec::new();
    let faces = &template.neutral.faces;
    for name in parts {
        let part = template.part(name).unwrap();
        for f in part.faces.clone() {
            let vs = faces.face(f as usize);
            for k in 1..vs.len() - 1 {
                let t = [vs[0], vs[k], vs[k + 1]];
                triangles.push(t);
                if name == "Face" {
                    face_triangles.push(t);
                }
            }
        }
    }
    let surface = Surface::new(pos, &triangles, None, None);
    let face_bvh = Bvh::new(pos, &face_triangles);

    // The narrow face (vertices 0–6705, docs/design.md#part-subranges): centre and half-size of the close-ups.
    let narrow = &pos[..6706];
    let (lo, hi) = narrow.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(a, b), &p| (a.min(p), b.max(p)));
    let face_center = (lo + hi) * 0.5;
    let face_half = 0.5 * (hi - lo).x.max((hi - lo).y) * 1.1;
    eprintln!("template narrow face: centre {face_center:?} cm, size {:?} cm, close-up half-size {face_half:.2} cm", hi - lo);
    let mut map = TemplateMap {
        generator: "cargo run --release --ignore-rust-version -p facerig-register --example derive_mediapipe_map".into(),
        mediapipe: session.mediapipe_version.clone(),
        template: template.id(),
        face_center: face_center.to_array(),
        face_half,
        points: Vec::new(),
        landmarks68: Vec::new(),
        skipped: BTreeMap::new(),
    };

    // The close-ups `detect` takes on a scan: MediaPipe's points move with the view, so the
    // table is made from the same views for the same bias.
    let options = DetectOptions::default();
    let angles = options.closeups.clone();
    let depth = surface.radius * 3.0;
    let cams = closeup_cameras(&Similarity::IDENTITY, &map, &angles, options.closeup_size, depth);
    let images: Vec<_> = cams.iter().map(|c| surface.render(c)).collect();
    let faces2d = session.detect(&images).expect("detection");
    let mut lifted = Vec::new();
    for (k, ((cam, face), img)) in cams.iter().zip(&faces2d).zip(&images).enumerate() {
        let Some(face) = face else {
            eprintln!("view {k} (yaw {}, pitch {}): no face", angles[k].0, angles[k].1);
            continue;
        };
        eprintln!("view {k} (yaw {}, pitch {}): score {:.3}", angles[k].0, angles[k].1, face.score);
        let lifts = surface.lift(cam, &face.points);
        if let Some(dir) = &debug {
            std::fs::create_dir_all(dir).unwrap();
            let mut img = img.clone();
            let (good, bad): (Vec<_>, Vec<_>) = face.points.iter().zip(&lifts).partition(|(_, l)| l.is_some_and(|l| l.reliable));
            img.mark(&bad.iter().map(|p| *p.0).collect::<Vec<_>>(), [255, 0, 0]);
            img.mark(&good.iter().map(|p| *p.0).collect::<Vec<_>>(), [0, 255, 0]);
            img.write_ppm(&dir.join(format!("template_view{k:02}.ppm"))).unwrap();
        }
        lifted.push(lifts);
    }
    assert!(lifted.len() * 2 > cams.len(), "MediaPipe found the template's face on only {} of {} views", lifted.len(), cams.len());
    let combined = combine_lifts(&lifted);

    let oval: std::collections::HashSet<u16> = session.face_oval.iter().copied().collect();
    let mut skip = |why: &str, i: u16| map.skipped.entry(why.to_string()).or_default().push(i);
    let mut points = Vec::new();
    for i in 0..MEDIAPIPE_POINTS as u16 {
        if oval.contains(&i) {
            skip("face_oval", i);
            continue;
        }
        let Some((p, spread, count)) = combined[i as usize] else {
            skip("never_lifted", i);
            continue;
        };
        if count < lifted.len().min(3) || spread > 0.25 {
            skip("unstable", i);
            continue;
        }
        let on_face = face_bvh.closest(p, f32::INFINITY).map(|h| h.distance_squared.sqrt()).unwrap_or(f32::INFINITY);
        if on_face > 0.15 {
            skip("not_on_face_part", i);
            continue;
        }
        let vertex = face_part
            .vertices
            .clone()
            .min_by(|&a, &b| (pos[a as usize] - p).length_squared().total_cmp(&(pos[b as usize] - p).length_squared()))
            .unwrap();
        points.push(MapPoint {
            mp: i,
            vertex,
            vertex_position: round3(pos[vertex as usize]),
            lifted: round3(p),
            spread_mm: (spread * 100.0).round() / 10.0,
        });
    }
    for (k, &lv) in template.landmarks().iter().enumerate() {
        // The jaw line (0–16) is a silhouette on a 3D surface, and the brows (17–26) are hair
        // the shading-only template render does not show: neither gets an entry.
        if k < 27 {
            map.landmarks68.push(None);
            continue;
        }
        let l = pos[lv as usize];
        let best = points
            .iter()
            .min_by(|a, b| (Vec3::from(a.lifted) - l).length_squared().total_cmp(&(Vec3::from(b.lifted) - l).length_squared()))
            .unwrap();
        let offset = l - Vec3::from(best.lifted);
        if offset.length() > MAX_LANDMARK_OFFSET_CM {
            map.landmarks68.push(None);
            continue;
        }
        map.landmarks68.push(Some(MapLandmark { mp: best.mp, offset: round3(offset), distance_mm: (offset.length() * 100.0).round() / 10.0 }));
    }
    map.points = points;
    let spreads: Vec<f32> = map.points.iter().map(|p| p.spread_mm).collect();
    eprintln!(
        "kept {} of {MEDIAPIPE_POINTS} MediaPipe points (median spread {:.2} mm); skipped {:?}",
        map.points.len(),
        median(&spreads),
        map.skipped.iter().map(|(k, v)| (k.as_str(), v.len())).collect::<Vec<_>>()
    );
    let d68: Vec<String> = map.landmarks68.iter().enumerate().filter_map(|(k, e)| e.as_ref().map(|e| format!("{k}:{:.1}", e.distance_mm))).collect();
    eprintln!("68-landmark offsets (mm): {}", d68.join(" "));
    let text = to_json(&map);
    std::fs::write(&out, text).unwrap();
    eprintln!("wrote {}", out.display());
}

fn round3(v: Vec3) -> [f32; 3] {
    v.to_array().map(|x| (x * 1000.0).round() / 1000.0)
}

fn median(v: &[f32]) -> f32 {
    let mut s = v.to_vec();
    s.sort_by(f32::total_cmp);
    s.get(s.len() / 2).copied().unwrap_or(f32::NAN)
}

/// One line per table entry (readable diffs when the table is regenerated).
fn to_json(map: &TemplateMap) -> String {
    let line = |v: &serde_json::Value| serde_json::to_string(v).unwrap();
    let mut s = String::from("{\n");
    for (k, v) in [
        ("generator", serde_json::json!(map.generator)),
        ("mediapipe", serde_json::json!(map.mediapipe)),
        ("template", serde_json::json!(map.template)),
        ("face_center", serde_json::json!(map.face_center)),
        ("face_half", serde_json::json!(map.face_half)),
    ] {
        s += &format!("  \"{k}\": {},\n", line(&v));
    }
    let rows = |items: Vec<String>| items.join(",\n    ");
    s += &format!("  \"points\": [\n    {}\n  ],\n", rows(map.points.iter().map(|p| line(&serde_json::to_value(p).unwrap())).collect()));
    s += &format!("  \"landmarks68\": [\n    {}\n  ],\n", rows(map.landmarks68.iter().map(|p| line(&serde_json::to_value(p).unwrap())).collect()));
    s += &format!("  \"skipped\": {}\n}}\n", line(&serde_json::to_value(&map.skipped).unwrap()));
    s
}
