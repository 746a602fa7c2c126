//! The measurements of docs/registration.md: synthetic scans with known truth under
//! several conditions (units, orientation, holes, noise, landmarks), registered, and the
//! per-vertex error (mm) over the face against the truth, the albedo PSNR, the time.
//!
//! cargo run --release --ignore-rust-version -p facerig-register --example register_bench -- [--quick] [--synth DIR] [--only NAME]
//!
//! `--synth DIR` adds neutrals of a capture database (`DIR/subjects/S*/neutral.ply`) as
//! truths besides the sampled identities.

use facerig_core::{LoadOptions, Silent, Template};
use facerig_register::albedo::{psnr, transfer_albedo};
use facerig_register::landmarks::Landmark;
use facerig_register::synthetic::{errors_mm, make_scan, motion, random_rotation, summary, truth_albedo, truth_neutral, ScanOptions};
use facerig_register::{register, Options, Scan, Units};
use facerig_textures::Texture;
use glam::{DMat3, DVec3, Vec2, Vec3};
use std::path::Path;
use std::time::Instant;

struct Condition {
    name: &'static str,
    units: Units,
    rotation: DMat3,
    holes: usize,
    neck: bool,
    noise_mm: f32,
    landmarks: bool,
    subdivision: usize,
    albedo: bool,
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let only = args.iter().position(|a| a == "--only").map(|i| args[i + 1].clone());
    let synth = args.iter().position(|a| a == "--synth").map(|i| args[i + 1].clone());
    let template = Template::load(&LoadOptions::default(), &Silent).expect("template");
    let z_up = DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2); // +Y → +Z
    let conditions = vec![
        Condition { name: "clean, cm, template axes, landmarks", units: Units::Cm, rotation: DMat3::IDENTITY, holes: 0, neck: false, noise_mm: 0.0, landmarks: true, subdivision: 2, albedo: true },
        Condition { name: "mm, Z up + yaw 40°, holes, neck cut, noise 0.1 mm, landmarks", units: Units::Mm, rotation: DMat3::from_rotation_z(0.7) * z_up, holes: 4, neck: true, noise_mm: 0.1, landmarks: true, subdivision: 2, albedo: true },
        Condition { name: "mm, Z up + yaw 40°, holes, neck cut, noise 0.1 mm, no landmarks", units: Units::Mm, rotation: DMat3::from_rotation_z(0.7) * z_up, holes: 4, neck: true, noise_mm: 0.1, landmarks: false, subdivision: 2, albedo: true },
        Condition { name: "m, random rotation, holes, neck cut, noise 0.2 mm, landmarks", units: Units::M, rotation: random_rotation(11), holes: 6, neck: true, noise_mm: 0.2, landmarks: true, subdivision: 2, albedo: false },
        Condition { name: "m, random rotation, holes, neck cut, noise 0.2 mm, no landmarks", units: Units::M, rotation: random_rotation(11), holes: 6, neck: true, noise_mm: 0.2, landmarks: false, subdivision: 2, albedo: false },
        Condition { name: "mm, random rotation, noise 0.5 mm, no landmarks", units: Units::Mm, rotation: random_rotation(5), holes: 2, neck: true, noise_mm: 0.5, landmarks: false, subdivision: 2, albedo: false },
        Condition { name: "500k triangles, mm, random rotation, holes, neck cut, noise 0.1 mm, no landmarks", units: Units::Mm, rotation: random_rotation(23), holes: 4, neck: true, noise_mm: 0.1, landmarks: false, subdivision: 5, albedo: true },
    ];
    let mut truths: Vec<(String, Vec<Vec3>)> = Vec::new();
    let bumps: usize = args.iter().position(|a| a == "--bumps").map(|i| args[i + 1].parse().unwrap()).unwrap_or(6);
    let seeds_env: Vec<u64> = std::env::var("REG_SEEDS").map(|v| v.split(',').map(|x| x.parse().unwrap()).collect()).unwrap_or_default();
    let seeds: &[u64] = if !seeds_env.is_empty() { &seeds_env } else if quick { &[101] } else { &[101, 202, 303] };
    for &s in seeds {
        truths.push((format!("identity seed {s} + {bumps} bumps"), truth_neutral(&template, s, bumps)));
    }
    if let Some(dir) = synth {
        for id in ["S0001", "S0002"] {
            let p = Path::new(&dir).join("subjects").join(id).join("neutral.ply");
            if let Ok(m) = facerig_core::mesh::read_mesh(&p) {
                truths.push((format!("synth {id}"), m.positions));
            }
        }
    }
    let mut options = Options::default();
    if let Ok(v) = std::env::var("REG_PRIOR") { options.identity_prior = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("REG_OMEGA") { options.identity_relaxation = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("REG_ITERS") { options.identity_iterations = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("REG_DETAIL") { options.detail_weight = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("REG_STIFF") { options.stiffness = v.split(',').map(|x| x.parse().unwrap()).collect(); }
    let face = 0..template.part("Face").unwrap().vertices.end as usize;
    let narrow = 0..6706usize;
    println!("| truth | condition | triangles | face mean (mm) | face p95 (mm) | narrow-face mean / p95 (mm) | albedo PSNR (dB) | register (s) | albedo (s) |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (ti, (tname, truth)) in truths.iter().enumerate() {
        for (ci, c) in conditions.iter().enumerate() {
            if only.as_ref().is_some_and(|o| !c.name.contains(o.as_str())) {
                continue;
            }
            if c.subdivision > 2 && ti > 0 {
                continue; // the timing case once
            }
            let opts = ScanOptions {
                subdivision: c.subdivision,
                jitter: 0.3,
                holes: c.holes,
                hole_radius_cm: 0.8,
                neck_cut_y: c.neck.then_some(-12.0),
                noise_mm: c.noise_mm,
                units: c.units,
                motion: motion(c.rotation, DVec3::new(3.0, -5.0, 8.0)),
                albedo_size: c.albedo.then_some(2048),
                seed: 1000 + ci as u64 + 17 * ti as u64,
            };
            let synthetic = make_scan(&template, truth, &opts);
            let scan = Scan::from_mesh(&synthetic.mesh, Path::new("synthetic.obj")).unwrap();
            let lms: Vec<Landmark> = synthetic.landmarks.iter().map(|&p| Landmark::Point(p)).collect();
            if std::env::var_os("FACERIG_REGISTER_PROFILE").is_some() {
                eprintln!("truth rotation {:?}", glam::DQuat::from_mat3(&synthetic.raw_from_truth.rotation));
            }
            let t0 = Instant::now();
            let reg = register(&template, scan, c.landmarks.then_some((&lms[..], Path::new("lm.json"))), &options, &Silent).unwrap();
            let secs = t0.elapsed().as_secs_f64();
            let e = errors_mm(&reg.positions, &reg.output_from_scan, &synthetic.raw_from_truth, truth, face.clone());
            let en = errors_mm(&reg.positions, &reg.output_from_scan, &synthetic.raw_from_truth, truth, narrow.clone());
            let (mean, p95, _) = summary(&e);
            let (nmean, np95, _) = summary(&en);
            let nmean_p95 = format!("{nmean:.3} / {np95:.3}");
            let (psnr_db, asecs) = match &synthetic.albedo {
                Some(a) => {
                    let t1 = Instant::now();
                    let (tiles, _) = transfer_albedo(&template, &reg, a, 1024, &Silent).unwrap();
                    let asecs = t1.elapsed().as_secs_f64();
                    let face_tile = &tiles[0];
                    let truth_tex = Texture::from_fn(1024, 1024, 3, |x, y, out| {
                        let uv = Vec2::new((x as f32 + 0.5) / 1024.0, 1.0 - (y as f32 + 0.5) / 1024.0);
                        out.copy_from_slice(&truth_albedo(uv));
                    });
                    let mask: Vec<bool> = face_tile.mask.data.iter().map(|&m| m > 0.0).collect();
                    (format!("{:.1}", psnr(&face_tile.albedo, &truth_tex, &mask)), format!("{asecs:.2}"))
                }
                None => ("–".into(), "–".into()),
            };
            println!("| {tname} | {} | {} | {mean:.3} | {p95:.3} | {nmean_p95} | {psnr_db} | {secs:.2} | {asecs} |", c.name, synthetic.triangles);
            if std::env::var_os("REGISTER_BENCH_STAGES").is_some() {
                for s in &reg.stages {
                    eprintln!("    {:<18} {:>6.2} s  scan distance mean {:.3} p95 {:.3} mm, matched {:.3}", s.stage, s.seconds, s.mean_mm, s.p95_mm, s.matched);
                }
                eprintln!("    init {:?}", reg.init);
                let ei = errors_mm(&reg.identity_fit, &reg.output_from_scan, &synthetic.raw_from_truth, truth, face.clone());
                eprintln!("    identity-fit truth error (face): {:?}", summary(&ei));
                let mut worst: Vec<(f64, usize)> = e.iter().enumerate().map(|(i, &x)| (x, i)).collect();
                worst.sort_by(|a, b| b.0.total_cmp(&a.0));
                eprintln!("    worst vertices: {:?}", &worst[..12]);
                let buckets = [0usize, 2000, 4000, 6706, 8000, 9409];
                for w in buckets.windows(2) {
                    eprintln!("    vertices {}..{}: {:?}", w[0], w[1], summary(&e[w[0]..w[1]]));
                }
            }
        }
    }
}
