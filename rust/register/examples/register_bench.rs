//! The measurements of docs/registration.md: synthetic scans with known truth under
//! several conditions (units, orientation, holes, noise, landmarks), registered, and the
//! per-vertex error (mm) over the face against the truth, the albedo PSNR, the time.
//!
//! cargo run --release --ignore-rust-version -p facerig-register --example register_bench -- [--quick] [--synth DIR] [--only NAME]
//!
//! `--synth DIR` adds neutrals of a capture database (`DIR/subjects/S*/neutral.ply`) as
//! truths besides the sampled identities.

use facerig_core::{LoadOptions, Silent, Template};
use facerig_register::albedo::{fill_from_neighbours, fill_holes, psnr, sample_skin_tiles, skin_layouts, transfer_albedo, Lookup, MASK_RELIABLE};
use facerig_register::landmarks::Landmark;
use facerig_register::synthetic::{errors_mm, make_scan, motion, random_rotation, summary, rasterize_uv, truth_albedo, truth_neutral, ScanLayout, ScanOptions};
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
    println!("| truth | condition | triangles | face mean (mm) | face p95 (mm) | narrow-face mean / p95 (mm) | albedo PSNR all / reliable (dB), atlas | albedo PSNR all / reliable (dB), cylindrical | register (s) | albedo (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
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
                layout: ScanLayout::Atlas,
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
            // The albedo through the scan's atlas layout (the registration above) and through
            // the cylindrical one (same geometry: the registration is run again on it).
            let (psnr_db, asecs, psnr_cyl) = match &synthetic.albedo {
                Some(a) => {
                    let t1 = Instant::now();
                    let (tiles, _) = transfer_albedo(&template, &reg, a, 1024, &Silent).unwrap();
                    let asecs = t1.elapsed().as_secs_f64();
                    let db = face_psnr(&template, &reg, a, &tiles[0], &synthetic.mesh);
                    let cyl = make_scan(&template, truth, &ScanOptions { layout: ScanLayout::Cylindrical, ..opts.clone() });
                    let scan = Scan::from_mesh(&cyl.mesh, Path::new("synthetic.obj")).unwrap();
                    let reg_cyl = register(&template, scan, c.landmarks.then_some((&lms[..], Path::new("lm.json"))), &options, &Silent).unwrap();
                    let a_cyl = cyl.albedo.as_ref().unwrap();
                    let (tiles, _) = transfer_albedo(&template, &reg_cyl, a_cyl, 1024, &Silent).unwrap();
                    let db_cyl = face_psnr(&template, &reg_cyl, a_cyl, &tiles[0], &cyl.mesh);
                    (db, format!("{asecs:.2}"), db_cyl)
                }
                None => ("–".into(), "–".into(), "–".into()),
            };
            println!("| {tname} | {} | {} | {mean:.3} | {p95:.3} | {nmean_p95} | {psnr_db} | {psnr_cyl} | {secs:.2} | {asecs} |", c.name, synthetic.triangles);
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

/// PSNR of the face tile (1001) against the truth, "all chart texels / reliable texels";
/// with REGISTER_BENCH_ALBEDO=1 also where the error is.
fn face_psnr(template: &Template, reg: &facerig_register::Registration, scan_albedo: &Texture, face_tile: &facerig_register::albedo::AlbedoTile, scan: &facerig_core::Mesh) -> String {
    let size = face_tile.albedo.width;
    let truth_tex = Texture::from_fn(size, size, 3, |x, y, out| {
        let uv = Vec2::new((x as f32 + 0.5) / size as f32, 1.0 - (y as f32 + 0.5) / size as f32);
        out.copy_from_slice(&truth_albedo(uv));
    });
    let mask: Vec<bool> = face_tile.mask.data.iter().map(|&m| m > 0.0).collect();
    let reliable: Vec<bool> = face_tile.mask.data.iter().map(|&m| m == MASK_RELIABLE).collect();
    if std::env::var_os("REGISTER_BENCH_ALBEDO").is_some() {
        albedo_breakdown(template, reg, scan_albedo, &face_tile.albedo, &truth_tex, scan);
    }
    format!("{:.1} / {:.1}", psnr(&face_tile.albedo, &truth_tex, &mask), psnr(&face_tile.albedo, &truth_tex, &reliable))
}

/// Where the face tile's albedo error is (REGISTER_BENCH_ALBEDO=1): PSNR and share of the
/// squared error by lookup class, by distance (texels) from the nearest unreliable chart
/// texel and from the chart edge, by match distance, near the scan texture's edges, and
/// the raw lookups that the reliability test rejected.
fn albedo_breakdown(template: &Template, reg: &facerig_register::Registration, scan_albedo: &Texture, out: &Texture, truth: &Texture, scan: &facerig_core::Mesh) {
    let t0 = Instant::now();
    let mut tiles = sample_skin_tiles(template, reg, scan_albedo, out.width, &facerig_core::Silent).unwrap();
    eprintln!("    sampling both tiles {:.2} s", t0.elapsed().as_secs_f64());
    for t in &tiles {
        let n = t.samples.len();
        let chart: Vec<bool> = (0..n).map(|i| t.in_chart(i)).collect();
        let mut known: Vec<bool> = t.samples.iter().map(|s| s.lookup == Lookup::Reliable).collect();
        let mut tex = Texture::from_fn(out.width, out.height, 3, |x, y, o| o.copy_from_slice(&t.samples[y * out.width + x].colour));
        let unknown = (0..n).filter(|&i| chart[i] && !known[i]).count();
        let t0 = Instant::now();
        fill_holes(&mut tex, &mut known, &chart).unwrap();
        let t1 = t0.elapsed().as_secs_f64();
        fill_from_neighbours(&mut tex, &mut known, usize::MAX);
        eprintln!("    tile {}: {unknown} chart texels to fill: membrane {t1:.2} s, then ring fill outside the charts {:.2} s", t.udim, t0.elapsed().as_secs_f64() - t1);
    }
    let tile = tiles.remove(0);
    // The head-and-neck tile (the cylindrical layout's back seam is there): reliable
    // lookups on triangles across the seam, or within 2 scan texels of u = 0 / 1, against
    // the others.
    {
        let head = &tiles[0];
        let size = out.width;
        let sw = scan_albedo.width as f32;
        let truth_uv = |i: usize| Vec2::new(1.0 + ((i % size) as f32 + 0.5) / size as f32, 1.0 - ((i / size) as f32 + 0.5) / size as f32);
        let seam_triangle = |t: u32| (0..3).any(|k| scan.uvs[scan.faces.uvs[3 * t as usize + k] as usize].x > 1.0);
        let near_seam = |i: usize| {
            let x = head.samples[i].scan_uv.x.rem_euclid(1.0) * sw;
            x.min(sw - x) < 2.0
        };
        for (label, sel) in [("on a seam triangle", 0), ("within 2 scan texels of u = 0 / 1", 1), ("elsewhere", 2)] {
            let (mut se, mut count) = (0.0f64, 0usize);
            for (i, smp) in head.samples.iter().enumerate() {
                if !head.in_chart(i) || smp.lookup != Lookup::Reliable {
                    continue;
                }
                let on = seam_triangle(smp.scan_triangle);
                let near = near_seam(i);
                if (sel == 0 && !on) || (sel == 1 && !near) || (sel == 2 && (on || near)) {
                    continue;
                }
                let t = truth_albedo(truth_uv(i));
                se += (0..3).map(|c| ((smp.colour[c] - t[c]) as f64).powi(2)).sum::<f64>() / 3.0;
                count += 1;
            }
            eprintln!("    head tile, reliable, {label:<36} {count:>7} texels, PSNR {:>5.1} dB", 10.0 * (count as f64 / se.max(1e-20)).log10());
        }
    }
    let n = out.width * out.height;
    let w = out.width;
    let chart: Vec<bool> = (0..n).map(|i| tile.in_chart(i)).collect();
    let reliable: Vec<bool> = (0..n).map(|i| chart[i] && tile.samples[i].lookup == Lookup::Reliable).collect();
    // 4-neighbour grid distance from a set of seed texels.
    let distance_from = |seed: &dyn Fn(usize) -> bool| {
        let mut d = vec![u32::MAX; n];
        let mut front: Vec<usize> = (0..n).filter(|&i| seed(i)).collect();
        for &i in &front {
            d[i] = 0;
        }
        let mut k = 0;
        while !front.is_empty() {
            k += 1;
            let mut next = Vec::new();
            for &i in &front {
                let (x, y) = (i % w, i / w);
                for j in [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < w).then(|| i + w)].into_iter().flatten() {
                    if d[j] == u32::MAX {
                        d[j] = k;
                        next.push(j);
                    }
                }
            }
            front = next;
        }
        d
    };
    let rim = distance_from(&|i| chart[i] && !reliable[i]);
    let edge = distance_from(&|i| !chart[i]);
    let se = |a: &Texture, i: usize| (0..3).map(|c| ((a.data[i * 3 + c] - truth.data[i * 3 + c]) as f64).powi(2)).sum::<f64>() / 3.0;
    let total: f64 = (0..n).filter(|&i| chart[i]).map(|i| se(out, i)).sum();
    let chart_count = chart.iter().filter(|&&c| c).count();
    let line = |label: &str, sel: &dyn Fn(usize) -> bool| {
        let idx: Vec<usize> = (0..n).filter(|&i| chart[i] && sel(i)).collect();
        let s: f64 = idx.iter().map(|&i| se(out, i)).sum();
        let db = 10.0 * (idx.len() as f64 / s.max(1e-20)).log10();
        eprintln!("    {label:<44} {:>7} texels ({:>5.2} %), PSNR {db:>5.1} dB, {:>5.1} % of the squared error", idx.len(), 100.0 * idx.len() as f64 / chart_count as f64, 100.0 * s / total);
    };
    let raw = |label: &str, sel: &dyn Fn(usize) -> bool| {
        let idx: Vec<usize> = (0..n).filter(|&i| chart[i] && sel(i)).collect();
        let raw = Texture::from_fn(out.width, out.height, 3, |x, y, o| o.copy_from_slice(&tile.samples[y * w + x].colour));
        let s: f64 = idx.iter().map(|&i| se(&raw, i)).sum();
        let f: f64 = idx.iter().map(|&i| se(out, i)).sum();
        eprintln!("    raw lookup of {label:<30} {:>7} texels, PSNR raw {:>5.1} dB, filled {:>5.1} dB", idx.len(), 10.0 * (idx.len() as f64 / s.max(1e-20)).log10(), 10.0 * (idx.len() as f64 / f.max(1e-20)).log10());
    };
    eprintln!("    face tile: {chart_count} chart texels, limit {:.2} mm", tile.limit * 10.0);
    // The previous fill (every unreliable texel ring by ring from its neighbours), for comparison.
    let mut ring = Texture::filled(out.width, out.height, 3, 0.0);
    let mut known = vec![false; n];
    for (i, s) in tile.samples.iter().enumerate() {
        if s.lookup == Lookup::Reliable {
            ring.data[i * 3..i * 3 + 3].copy_from_slice(&s.colour);
            known[i] = true;
        }
    }
    let mut membrane = ring.clone();
    let mut membrane_known = known.clone();
    let t0 = Instant::now();
    fill_holes(&mut membrane, &mut membrane_known, &chart).unwrap();
    eprintln!("    membrane fill of the face tile {:.2} s", t0.elapsed().as_secs_f64());
    let t0 = Instant::now();
    fill_from_neighbours(&mut ring, &mut known, usize::MAX);
    eprintln!("    ring fill of the face tile {:.2} s", t0.elapsed().as_secs_f64());
    let ring_se: f64 = (0..n).filter(|&i| chart[i] && !reliable[i]).map(|i| se(&ring, i)).sum();
    let filled_count = (0..n).filter(|&i| chart[i] && !reliable[i]).count();
    eprintln!("    ring-by-ring fill instead: filled texels PSNR {:.1} dB, all chart texels {:.1} dB", 10.0 * (filled_count as f64 / ring_se.max(1e-20)).log10(), psnr(&ring, truth, &chart));
    line("all chart texels", &|_| true);
    line("reliable", &|i| reliable[i]);
    line("filled", &|i| !reliable[i]);
    for (l, c) in [("filled: boundary", Lookup::Boundary), ("filled: normal", Lookup::Normal), ("filled: far", Lookup::Far), ("filled: no point within 3 mm", Lookup::NoPoint)] {
        line(l, &|i| tile.samples[i].lookup == c);
    }
    // Where the template's rest surface under the texel is (the neck cut is at y = −12 cm).
    let layout = &skin_layouts(template)[0].1;
    let rest_y = |i: usize| {
        let t = tile.map.triangle[i] as usize;
        let vs = layout.triangle_vertices(t);
        (0..3).map(|k| template.neutral.positions[vs[k] as usize].y * tile.map.weights[i][k]).sum::<f32>()
    };
    line("filled, rest y < −11 cm (under the neck cut)", &|i| !reliable[i] && rest_y(i) < -11.0);
    line("filled, rest y ≥ −11 cm", &|i| !reliable[i] && rest_y(i) >= -11.0);
    line("reliable, rest y < −9 cm", &|i| reliable[i] && rest_y(i) < -9.0);
    for (lo, hi) in [(1, 2), (3, 5), (6, 10), (11, 20), (21, u32::MAX)] {
        line(&format!("reliable, {lo}–{hi} texels from an unreliable one"), &|i| reliable[i] && (lo..=hi).contains(&rim[i]));
    }
    for (lo, hi) in [(1, 2), (3, 5), (6, u32::MAX)] {
        line(&format!("reliable, {lo}–{hi} texels from the chart edge"), &|i| reliable[i] && (lo..=hi).contains(&edge[i]));
    }
    let lim = tile.limit;
    for (lo, hi) in [(0.0, 0.25), (0.25, 0.5), (0.5, 1.01)] {
        line(&format!("reliable, distance {lo}–{hi} × limit"), &|i| reliable[i] && (lo * lim..hi * lim).contains(&tile.samples[i].distance));
    }
    let (sw, sh) = (scan_albedo.width as f32, scan_albedo.height as f32);
    let near_edge = |i: usize| {
        let uv = tile.samples[i].scan_uv;
        let (x, y) = (uv.x.rem_euclid(1.0) * sw, uv.y.rem_euclid(1.0) * sh);
        x.min(sw - x) < 1.0 || y.min(sh - y) < 1.0
    };
    line("reliable, ≤ 5 texels from the chart edge, error > 0.05", &|i| reliable[i] && edge[i] <= 5 && se(out, i) > 0.0025);
    line("reliable, ≤ 20 texels from an unreliable one, error > 0.05", &|i| reliable[i] && rim[i] <= 20 && se(out, i) > 0.0025);
    line("reliable, error > 0.05", &|i| reliable[i] && se(out, i) > 0.0025);
    line("reliable, within 1 texel of the scan map edge", &|i| reliable[i] && near_edge(i));
    line("reliable, scan UV u > 1 (seam triangle)", &|i| reliable[i] && tile.samples[i].scan_uv.x > 1.0);
    for (l, c) in [("boundary", Lookup::Boundary), ("normal", Lookup::Normal), ("far", Lookup::Far)] {
        raw(l, &|i| tile.samples[i].lookup == c);
    }
    // The scan's own UV layout: which scan triangle last wrote each texel of its albedo
    // (as the synthetic render does), and whether the texel a lookup reads belongs to a
    // triangle far from the one hit (the layout overlaps itself there).
    let (sw, sh) = (scan_albedo.width, scan_albedo.height);
    let mut owner = vec![u32::MAX; sw * sh];
    let tri_uv = |t: usize| [0, 1, 2].map(|k| scan.uvs[scan.faces.uvs[3 * t + k] as usize]);
    let flipped: Vec<bool> = (0..scan.faces.len()).map(|t| { let c = tri_uv(t); (c[1] - c[0]).perp_dot(c[2] - c[0]) < 0.0 }).collect();
    let majority_flipped = flipped.iter().filter(|&&f| f).count() * 2 > flipped.len();
    let corner_uv: Vec<[Vec2; 3]> = (0..scan.faces.len()).map(tri_uv).collect();
    rasterize_uv(&corner_uv, sw, |i, t, _| owner[i] = t as u32);
    let (lo, hi) = scan.positions.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), &p| (a.min(p), b.max(p)));
    let far = 0.02 * (hi - lo).length();
    let centroid = |t: u32| { let f = scan.faces.face(t as usize); (0..3).map(|k| scan.positions[f[k] as usize]).sum::<Vec3>() / 3.0 };
    let foreign = |i: usize| {
        let s = &tile.samples[i];
        if s.scan_triangle == u32::MAX { return false; }
        let x = ((s.scan_uv.x.rem_euclid(1.0) * sw as f32) as usize).min(sw - 1);
        let y = (((1.0 - s.scan_uv.y) * sh as f32).max(0.0) as usize).min(sh - 1);
        let o = owner[y * sw + x];
        o != u32::MAX && (centroid(o) - centroid(s.scan_triangle)).length() > far
    };
    eprintln!("    scan layout: {} of {} triangles flipped in UV", flipped.iter().filter(|&&f| f != majority_flipped).count(), flipped.len());
    line("reliable, reads a texel of a far scan triangle", &|i| reliable[i] && foreign(i));
    line("reliable, error > 0.05, reads a far triangle's texel", &|i| reliable[i] && se(out, i) > 0.0025 && foreign(i));
    line("reliable, hit triangle flipped in the scan UV", &|i| reliable[i] && flipped[tile.samples[i].scan_triangle as usize] != majority_flipped);
}
