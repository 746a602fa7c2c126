//! The measured figures of docs/textures-synth.md:
//!
//! `cargo run --release --ignore-rust-version -p facerig-synth --example texture_figures -- [RES] [IMAGE_DIR]`
//!
//! 1. Strain of the 26 FACS expressions (template shapes at their labels, on the template
//!    neutral) on the face tile (1001) and the head tile (1002): is the head tile worth
//!    expression maps?
//! 2. Per expression, for subject S0001 of seed 1: compressed share, wrinkle RMS inside /
//!    outside the compressed region, flush and blanch.
//! 3. Timings of the stages for one subject.
//! 4. A gallery of three subjects (written to IMAGE_DIR, default docs/img/textures-synth).

use facerig_core::geometry_image::UvLayout;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_synth::facs;
use facerig_synth::generate::{dataset_meta, subject_rng};
use facerig_synth::perform::{expression, facs_weights};
use facerig_synth::skin::atlas::TexelKind;
use facerig_synth::skin::strain::{texel_strain, vertex_metrics};
use facerig_synth::skin::{self, sheet, SkinAtlas, SkinPopulation};
use facerig_synth::subject::make_subject;
use facerig_synth::{Population, SynthOptions};
use facerig_textures::io::{exr::encode_exr, png::encode_png, ExrOptions, PngCompression, PngOptions};
use facerig_textures::Texture;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let res: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(512);
    let image_dir = std::path::PathBuf::from(args.get(2).cloned().unwrap_or("docs/img/textures-synth".into()));
    let t = Template::load(&LoadOptions::default(), &Silent).unwrap();
    let names = t.blendshape_names();
    let exprs = facs::expressions(&names);

    // 1. Template strain on both tiles.
    println!("## Template strain per tile (FACS labels on the template neutral, R = 256)\n");
    println!("| expression | 1001: compressed > 8 % | 1001: abs(ln J) > 0.1 | 1002: compressed > 8 % | 1002: abs(ln J) > 0.1 | 1002: max compression |");
    println!("|---|---|---|---|---|---|");
    let face = UvLayout::face_region(&t);
    let head = UvLayout::from_part(&t.neutral, t.part("HeadNeck").unwrap().faces.clone(), 1.0);
    let maps = [face.texel_map(256), head.texel_map(256)];
    let layouts = [&face, &head];
    let gn: Vec<Vec<f32>> = layouts.iter().map(|l| vertex_metrics(l, &t.neutral.positions)).collect();
    let (mut worst_head, mut worst_name) = (0.0f32, String::new());
    for e in &exprs {
        let mut p = t.neutral.positions.clone();
        for (k, &l) in e.labels.iter().enumerate() {
            if l == 1 {
                t.blendshapes[k].add_to(&mut p, 1.0);
            }
        }
        let mut cells = Vec::new();
        let mut head_max = 0.0f32;
        for k in 0..2 {
            let ge = vertex_metrics(layouts[k], &p);
            let s = texel_strain(&maps[k], layouts[k], &gn[k], &ge);
            let cov: Vec<usize> = (0..s.len()).filter(|&i| maps[k].coverage[i] == 1).collect();
            let share = |f: &dyn Fn(usize) -> bool| 100.0 * cov.iter().filter(|&&i| f(i)).count() as f32 / cov.len() as f32;
            cells.push(share(&|i| s[i].compression() > 0.08));
            cells.push(share(&|i| s[i].area().ln().abs() > 0.1));
            if k == 1 {
                head_max = cov.iter().map(|&i| s[i].compression()).fold(0.0, f32::max);
            }
        }
        if head_max > worst_head {
            worst_head = head_max;
            worst_name = e.name.clone();
        }
        println!("| {} | {:.1} % | {:.1} % | {:.2} % | {:.2} % | {:.2} |", e.name, cells[0], cells[1], cells[2], cells[3], head_max);
    }
    println!("\nlargest head-tile compression: {worst_head:.2} ({worst_name})\n");

    // 2. One subject, per expression.
    let pop = Population::new(&t);
    let t0 = Instant::now();
    let atlas = SkinAtlas::new(&t, res);
    let atlas_s = t0.elapsed().as_secs_f64();
    let sp = SkinPopulation::new(t.identity_count);
    let meta = dataset_meta(&t, &SynthOptions { subjects: 178, ..Default::default() });
    let make = |index: usize| {
        let s = &meta.subjects[index];
        let mut rng = subject_rng(1, index);
        let subject = make_subject(&pop, &t, s.id.clone(), &mut rng);
        // The scans' draws, in generation order: neutral noise first, then each FACS scan.
        let _ = facerig_synth::perform::neutral_scan(&pop, &subject, &mut rng);
        let centre = t.vertex_indices.idx_to_rigid_verts.iter().map(|&i| subject.neutral[i as usize]).sum::<glam::Vec3>()
            / t.vertex_indices.idx_to_rigid_verts.len() as f32;
        let mut expressions = Vec::new();
        for name in meta.expression_set(&s.set) {
            let e = meta.expression(name).unwrap();
            let w = facs_weights(&e.labels, &names, &mut rng);
            let (_, truth) = facerig_synth::perform::scan(&pop, &subject, w, centre, &mut rng);
            expressions.push((name.clone(), expression(&pop, &subject, &truth.weights)));
        }
        (subject, expressions)
    };
    let (subject, expressions) = make(0);
    let t0 = Instant::now();
    let (sk, truth) = skin::subject_skin(&atlas, &sp, &pop, &names, &subject, &mut skin::texture_rng(1, 0));
    let setup_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let neutral = sk.neutral_maps();
    let neutral_s = t0.elapsed().as_secs_f64();
    let (threshold, drawable) = sk.wrinkle_gate();
    println!("## S0001 (seed 1) at {res}: {:?}\n", truth.params);
    println!("| expression | compressed past threshold | wrinkle RMS inside (mm) | outside (mm) | deepest (mm) | Δ R/G where J < 0.9 | Δ R/G where J > 1.1 |");
    println!("|---|---|---|---|---|---|---|");
    let mut expr_s = 0.0;
    let mut encode = [0.0f64; 3];
    let face_tile = &atlas.face;
    let redness = |a: &Texture, i: usize| (a.data[3 * i] / a.data[3 * i + 1].max(1e-6)) as f64;
    let mut sheet_entries = vec![("N".to_string(), sheet::thumbnail_maps(&neutral[0], atlas.mm_per_texel))];
    for (name, positions) in &expressions {
        let t0 = Instant::now();
        let e = sk.expression_maps(positions);
        expr_s += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let _ = encode_png(&e.maps.albedo, PngOptions { compression: PngCompression::Fast, ..PngOptions::SRGB8 }).unwrap();
        encode[0] += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let _ = encode_exr(&e.maps.specular, ExrOptions::HALF).unwrap();
        encode[1] += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let _ = encode_exr(&e.maps.displacement, ExrOptions::HALF).unwrap();
        encode[2] += t0.elapsed().as_secs_f64();
        let (mut inn, mut out, mut deepest, mut n_skin) = (Vec::new(), Vec::new(), 0.0f32, 0usize);
        let (mut flush, mut blanch) = (Vec::new(), Vec::new());
        for i in 0..face_tile.texel_count() {
            if face_tile.kind[i] != TexelKind::Skin || face_tile.map.coverage[i] != 1 {
                continue;
            }
            n_skin += 1;
            let c = e.strain[i].compression();
            let w = e.wrinkle[i] as f64;
            deepest = deepest.min(e.wrinkle[i]);
            if c > threshold[i] && drawable[i] > 0.0 {
                inn.push(w * w);
            } else {
                out.push(w * w);
            }
            let j = e.strain[i].area();
            let dr = redness(&e.maps.albedo, i) - redness(&neutral[0].albedo, i);
            if j < 0.9 {
                flush.push(dr);
            } else if j > 1.1 {
                blanch.push(dr);
            }
        }
        let rms = |v: &[f64]| (v.iter().sum::<f64>() / v.len().max(1) as f64).sqrt();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        println!(
            "| {name} | {:.1} % | {:.3} | {:.3} | {:.2} | {:+.3} | {:+.3} |",
            100.0 * inn.len() as f64 / n_skin as f64,
            rms(&inn),
            rms(&out),
            -deepest,
            mean(&flush),
            mean(&blanch)
        );
        sheet_entries.push((sheet::short_label(name), sheet::thumbnail_maps(&e.maps, atlas.mm_per_texel)));
    }
    let n = expressions.len() as f64;
    println!("\n## Timings at {res} (one thread, S0001: {} expressions)\n", expressions.len());
    println!("| stage | ms |");
    println!("|---|---|");
    println!("| atlas (both tiles, once per database) | {:.0} |", 1e3 * atlas_s);
    println!("| subject set-up (parameters, noise, static lines) | {:.0} |", 1e3 * setup_s);
    println!("| neutral maps (both tiles) | {:.0} |", 1e3 * neutral_s);
    println!("| expression maps (mean per expression) | {:.0} |", 1e3 * expr_s / n);
    println!("| albedo PNG encode (mean) | {:.1} |", 1e3 * encode[0] / n);
    println!("| specular EXR encode (mean) | {:.1} |", 1e3 * encode[1] / n);
    println!("| displacement EXR encode (mean) | {:.1} |", 1e3 * encode[2] / n);

    // 4. Gallery: three subjects × (neutral albedo, neutral relief, E01 relief, E04 albedo, E04 relief, E14 relief).
    std::fs::create_dir_all(&image_dir).unwrap();
    let thumb = 160;
    let picks = ["E01_AU1+AU2", "E04_AU6+AU12", "E14_AU18"];
    let subjects = [0usize, 1, 3];
    let cols = 6;
    let gap = 4;
    let mut gallery = Texture::filled(cols * (thumb + gap) + gap, subjects.len() * (thumb + gap) + gap, 3, 0.02);
    for (row, &index) in subjects.iter().enumerate() {
        let (subject, expressions) = make(index);
        let (sk, _) = skin::subject_skin(&atlas, &sp, &pop, &names, &subject, &mut skin::texture_rng(1, index));
        let neutral = sk.neutral_maps();
        let relief = |m: &skin::Maps| {
            let r = sheet::downscale(&sheet::relief(&m.displacement, atlas.mm_per_texel), thumb);
            Texture { data: r.data.iter().map(|&v| facerig_textures::io::png::srgb_to_linear(v as f64) as f32).collect(), ..r }
        };
        let get = |name: &str| sk.expression_maps(&expressions.iter().find(|(n, _)| n == name).unwrap().1).maps;
        let (e1, e4, e14) = (get(picks[0]), get(picks[1]), get(picks[2]));
        let tiles = [
            sheet::downscale(&neutral[0].albedo, thumb),
            relief(&neutral[0]),
            relief(&e1),
            sheet::downscale(&e4.albedo, thumb),
            relief(&e4),
            relief(&e14),
        ];
        for (col, tile) in tiles.iter().enumerate() {
            let (x0, y0) = (gap + col * (thumb + gap), gap + row * (thumb + gap));
            for y in 0..tile.height {
                for x in 0..tile.width {
                    let v = tile.texel(x, y);
                    let rgb = if tile.channels == 3 { [v[0], v[1], v[2]] } else { [v[0]; 3] };
                    gallery.texel_mut(x0 + x, y0 + y).copy_from_slice(&rgb);
                }
            }
        }
    }
    let path = image_dir.join("gallery.png");
    facerig_textures::io::write_png(&path, &gallery, PngOptions::SRGB8).unwrap();
    // And S0001's whole contact sheet.
    let refs: Vec<(String, &skin::Maps)> = sheet_entries.iter().map(|(l, m)| (l.clone(), m)).collect();
    let path2 = image_dir.join("contact_sheet_S0001.png");
    facerig_textures::io::write_png(&path2, &sheet::contact_sheet_prepared(&refs), PngOptions::SRGB8).unwrap();
    println!("\nwrote {} and {}", path.display(), path2.display());
}
