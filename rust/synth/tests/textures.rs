//! Synthetic skin textures (docs/textures-synth.md), measured on generated subjects:
//! wrinkles only where the skin is compressed past the threshold, flush and blanch
//! following the area strain, finite in-range maps, deterministic bytes, and the
//! dataset's texture layout, reader and check.

use facerig_core::dataset::{check, check_with, Dataset, TextureKey};
use facerig_core::template::CachePolicy;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_synth::perform::expression;
use facerig_synth::skin::{self, SkinAtlas, SkinPopulation, SubjectSkin, TextureOptions};
use facerig_synth::subject::Subject;
use facerig_synth::truth::Truth;
use facerig_synth::{generate, Population, SynthOptions};
use facerig_textures::io::{read_exr, read_png, read_texture};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod common;
use common::files;

const RES: usize = 256;
const SEED: u64 = 5;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        let cache = std::env::temp_dir().join(format!("facerig-textures-cache-{}", std::process::id()));
        let t = Template::load(&LoadOptions { cache: CachePolicy::Use, cache_dir: Some(cache.clone()), ..Default::default() }, &Silent).unwrap();
        std::fs::remove_dir_all(&cache).ok();
        t
    })
}

fn population() -> &'static Population {
    static P: OnceLock<Population> = OnceLock::new();
    P.get_or_init(|| Population::new(template()))
}

fn atlas() -> &'static SkinAtlas {
    static A: OnceLock<SkinAtlas> = OnceLock::new();
    A.get_or_init(|| SkinAtlas::new(template(), RES))
}

fn options(subjects: usize, seed: u64, textures: bool) -> SynthOptions {
    SynthOptions {
        subjects,
        seed,
        performances: 0,
        force: false,
        textures: textures.then_some(TextureOptions { resolution: RES, contact_sheet: true }),
    }
}

/// One database with textures, shared by the tests that only read it.
fn database() -> &'static (tempfile::TempDir, PathBuf) {
    static D: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    D.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("db");
        generate(template(), &options(2, SEED, true), &out, &Silent).unwrap();
        (dir, out)
    })
}


/// The generator's view of subject `index` of the database: its skin (rebuilt from
/// truth/ exactly as `synth` built it) and its noiseless FACS expressions.
fn subject_skin(root: &Path, index: usize) -> (SubjectSkin<'static>, Vec<(String, Vec<glam::Vec3>)>, Subject) {
    let ds = Dataset::open(root).unwrap();
    let s = &ds.subjects()[index];
    let t = Truth::open(root).unwrap().subject(&s.id).unwrap();
    let subject = t.subject();
    let names = template().blendshape_names();
    let sp = SkinPopulation::new(template().identity_count);
    let (skin, truth) = skin::subject_skin(atlas(), &sp, population(), &names, &subject, &mut skin::texture_rng(SEED, index));
    let written: skin::SkinTruth = serde_json::from_str(&std::fs::read_to_string(root.join("truth").join(&s.id).join("skin.json")).unwrap()).unwrap();
    assert_eq!(written, truth, "truth/skin.json holds the subject's skin parameters");
    let expressions = ds.facs_expressions(s).iter().map(|e| (e.name.clone(), expression(population(), &subject, &t.meta.facs[&e.name].weights))).collect();
    (skin, expressions, subject)
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

/// Wrinkle energy (mean squared wrinkle height) appears where a principal direction is
/// compressed past the threshold and is zero elsewhere; it grows with the compression
/// and with the subject's wrinkle propensity. Measured on the generator's subject and
/// confirmed on the written displacement maps.
#[test]
fn wrinkles_appear_only_where_compression_exceeds_the_threshold() {
    let (_, root) = database();
    let (skin, expressions, subject) = subject_skin(root, 0);
    let (threshold, drawable) = skin.wrinkle_gate();
    let face = &atlas().face;
    let ds = Dataset::open(root).unwrap();
    let s = &ds.subjects()[0];
    let neutral_disp = read_exr(&ds.texture_path(s, TextureKey::Neutral, "displacement", 1001).unwrap()).unwrap();
    let (mut inside, mut outside, mut file_in, mut file_out) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut by_excess = [(0.0f64, 0usize); 3];
    for (name, positions) in &expressions {
        let e = skin.expression_maps(positions);
        let disp = read_exr(&ds.texture_path(s, TextureKey::Facs(name), "displacement", 1001).unwrap()).unwrap();
        for i in 0..face.texel_count() {
            if face.kind[i] != skin::atlas::TexelKind::Skin || face.map.coverage[i] != 1 {
                continue;
            }
            let c = e.strain[i].compression();
            let w2 = (e.wrinkle[i] as f64).powi(2);
            let d2 = ((disp.data[i] - neutral_disp.data[i]) as f64).powi(2);
            if c <= threshold[i] {
                outside.push(w2);
                file_out.push(d2);
            } else if c > threshold[i] + 0.05 && drawable[i] >= 1.0 {
                inside.push(w2);
                file_in.push(d2);
                let bin = (((c - threshold[i] - 0.05) / 0.05) as usize).min(2);
                by_excess[bin].0 += w2;
                by_excess[bin].1 += 1;
            }
        }
    }
    let (e_in, e_out) = (mean(inside.iter().copied()), mean(outside.iter().copied()));
    eprintln!("wrinkle energy: inside {e_in:.4} mm² ({} texels), outside {e_out:.2e} mm² ({} texels)", inside.len(), outside.len());
    assert!(inside.len() > 1000, "the FACS set compresses skin past the threshold: {} texels", inside.len());
    assert!(e_in > 0.003, "wrinkles where compressed: {e_in} mm²");
    assert_eq!(e_out, 0.0, "no wrinkle below the threshold");
    // On the files: expression minus neutral displacement (wrinkles plus pore changes).
    let (f_in, f_out) = (mean(file_in.into_iter()), mean(file_out.into_iter()));
    eprintln!("displacement change energy in the files: inside {f_in:.4} mm², outside {f_out:.2e} mm²");
    assert!(f_in > 50.0 * f_out, "files: inside {f_in}, outside {f_out}");
    // Deeper with more compression.
    let rms: Vec<f64> = by_excess.iter().map(|(s, n)| (s / (*n).max(1) as f64).sqrt()).collect();
    eprintln!("wrinkle RMS by compression beyond threshold (+5–10 %, +10–15 %, > 15 %): {rms:?}");
    assert!(rms[0] < rms[1] && rms[1] < rms[2], "{rms:?}");
    // Twice the propensity, twice the wrinkle (the same keys and strain).
    let (_, positions) = expressions.iter().find(|(n, _)| n.starts_with("E01")).unwrap();
    let base = skin.expression_maps(positions);
    let mut params = skin.params.clone();
    params.wrinkle_propensity *= 2.0;
    let doubled = SubjectSkin::new(atlas(), params, skin.keys(), &subject.neutral, &[]).expression_maps(positions);
    for i in 0..face.texel_count() {
        assert!((doubled.wrinkle[i] - 2.0 * base.wrinkle[i]).abs() <= 1e-4 * (1.0 + base.wrinkle[i].abs()), "texel {i}");
    }
}

/// Compressed skin flushes (more blood: redder), stretched skin blanches (paler), and
/// specular intensity rises under stretch.
#[test]
fn flush_and_blanch_follow_the_area_strain() {
    let (_, root) = database();
    let (skin, expressions, _) = subject_skin(root, 1);
    let neutral = skin.neutral_maps();
    let face = &atlas().face;
    let redness = |a: &[f32], i: usize| (a[3 * i] / a[3 * i + 1].max(1e-6)) as f64;
    let (mut flush, mut blanch, mut spec_up) = ((0usize, 0usize, 0.0f64), (0usize, 0usize, 0.0f64), (0usize, 0usize));
    for (_, positions) in &expressions {
        let e = skin.expression_maps(positions);
        for i in 0..face.texel_count() {
            if face.kind[i] != skin::atlas::TexelKind::Skin || face.map.coverage[i] != 1 {
                continue;
            }
            let j = e.strain[i].area();
            let dr = redness(&e.maps.albedo.data, i) - redness(&neutral[0].albedo.data, i);
            if j < 0.9 {
                flush.0 += 1;
                flush.1 += (dr > 0.0) as usize;
                flush.2 += dr;
            } else if j > 1.1 {
                blanch.0 += 1;
                blanch.1 += (dr < 0.0) as usize;
                blanch.2 += dr;
                spec_up.0 += 1;
                spec_up.1 += (e.maps.specular.data[i] > neutral[0].specular.data[i]) as usize;
            }
        }
    }
    let share = |(n, k, _): (usize, usize, f64)| k as f64 / n.max(1) as f64;
    eprintln!(
        "compressed (J < 0.9): {} texels, {:.1} % redder, mean Δ(R/G) {:+.4}; stretched (J > 1.1): {} texels, {:.1} % paler, mean Δ(R/G) {:+.4}, specular up on {:.1} %",
        flush.0,
        100.0 * share(flush),
        flush.2 / flush.0.max(1) as f64,
        blanch.0,
        100.0 * share(blanch),
        blanch.2 / blanch.0.max(1) as f64,
        100.0 * spec_up.1 as f64 / spec_up.0.max(1) as f64
    );
    assert!(flush.0 > 1000 && blanch.0 > 1000, "both signs of strain occur: {} / {}", flush.0, blanch.0);
    assert!(share(flush) > 0.97, "compression flushes");
    assert!(share(blanch) > 0.97, "stretch blanches");
    assert!(flush.2 > 0.0 && blanch.2 < 0.0);
    assert!(spec_up.1 as f64 > 0.9 * spec_up.0 as f64, "specular rises under stretch");
}

/// Every written map has the declared size and channels, is finite and inside its
/// range; `dataset check` decodes them all; the reader names them.
#[test]
fn written_maps_are_finite_in_range_and_checked() {
    let (_, root) = database();
    let ds = Dataset::open(root).unwrap();
    let t = ds.textures().expect("the dataset declares textures").clone();
    assert_eq!((t.resolution, t.neutral_tiles.as_slice(), t.expression_tiles.as_slice()), (RES, &[1001, 1002][..], &[1001][..]));
    let mut count = 0;
    for s in ds.subjects() {
        let list = ds.texture_files(s);
        assert_eq!(list.len(), 3 * (2 + ds.facs_expressions(s).len()));
        for (path, map) in list {
            let tex = read_texture(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((tex.width, tex.height, tex.channels), (RES, RES, map.channels), "{}", path.display());
            let (lo, hi, finite) = tex.summary();
            assert!(finite && lo >= map.range[0] && hi <= map.range[1], "{}: {lo}…{hi}", path.display());
            assert!(hi > lo, "{}: a constant map", path.display());
            if map.name == "displacement" {
                // Plausible skin relief: sub-millimetre pores and lines, folds of a few mm at most.
                assert!(lo > -4.0 && hi < 2.0, "{}: {lo}…{hi} mm", path.display());
            }
            count += 1;
        }
        let sheet = ds.contact_sheet_path(s).unwrap();
        let (img, _) = read_png(&sheet).unwrap();
        assert_eq!(img.channels, 3);
        assert!(img.height > img.width / 2, "{}×{}", img.width, img.height);
    }
    // Albedo is skin-coloured: red above green above blue on average over the face.
    let s = &ds.subjects()[0];
    let (albedo, info) = read_png(&ds.texture_path(s, TextureKey::Neutral, "albedo", 1001).unwrap()).unwrap();
    assert_eq!(info.space, facerig_textures::io::ColorSpace::Srgb);
    let m = |c: usize| albedo.data.iter().skip(c).step_by(3).sum::<f32>() / (RES * RES) as f32;
    assert!(m(0) > m(1) && m(1) > m(2), "{} {} {}", m(0), m(1), m(2));

    let validate = |p: &Path, r: [f32; 2]| facerig_textures::io::check_texture_file(p, Some((r[0], r[1]))).map(|_| ()).map_err(|e| e.to_string());
    let report = check_with(&ds, &Silent, Some(&validate));
    assert!(report.ok(), "{:#?}", report.problems);
    assert_eq!(report.textures, count);

    // The reader's errors name what is unknown.
    let e = ds.texture_path(s, TextureKey::Facs("E01_AU1+AU2"), "albedo", 1002).unwrap_err().to_string();
    assert!(e.contains("texture tile") && e.contains("albedo.1002"), "{e}");
    assert!(ds.texture_path(s, TextureKey::Neutral, "normal", 1001).unwrap_err().to_string().contains("texture map 'normal'"));
    assert!(ds.texture_path(s, TextureKey::Facs("E99"), "albedo", 1001).unwrap_err().to_string().contains("FACS expression 'E99'"));
    let p = ds.texture_path(s, TextureKey::Facs("E04_AU6+AU12"), "specular", 1001).unwrap();
    assert!(p.ends_with("subjects/S0001/textures/facs/E04_AU6+AU12/specular.1001.exr"), "{}", p.display());
}

/// A damaged, missing or out-of-range texture is reported by file.
#[test]
fn check_reports_damaged_textures() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("db");
    generate(template(), &options(1, 9, true), &root, &Silent).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let s = ds.subjects()[0].clone();
    let albedo = ds.texture_path(&s, TextureKey::Neutral, "albedo", 1002).unwrap();
    let bytes = std::fs::read(&albedo).unwrap();
    std::fs::write(&albedo, &bytes[..bytes.len() / 3]).unwrap();
    let first = ds.facs_expressions(&s)[0].name.clone();
    std::fs::remove_file(ds.texture_path(&s, TextureKey::Facs(&first), "specular", 1001).unwrap()).unwrap();
    let disp = ds.texture_path(&s, TextureKey::Neutral, "displacement", 1001).unwrap();
    let mut t = read_exr(&disp).unwrap();
    t.data[7] = f32::NAN;
    t.data[8] = 50.0;
    facerig_textures::io::write_exr(&disp, &t, facerig_textures::io::ExrOptions::HALF).unwrap();

    // Without decoders only the missing file shows; with them all three.
    assert_eq!(check(&ds, &Silent).problems.len(), 1);
    let validate = |p: &Path, r: [f32; 2]| facerig_textures::io::check_texture_file(p, Some((r[0], r[1]))).map(|_| ()).map_err(|e| e.to_string());
    let report = check_with(&ds, &Silent, Some(&validate));
    let all = report.problems.join("\n");
    assert_eq!(report.problems.len(), 3, "{all}");
    assert!(all.contains("albedo.1002.png"), "{all}");
    assert!(all.contains(&format!("{first}/specular.1001.exr: missing")), "{all}");
    // The EXR reader refuses a non-finite texel itself, naming it (docs/reliability.md).
    assert!(all.contains("displacement.1001.exr") && all.contains("texel (7, 0)") && all.contains("NaN"), "{all}");
}

/// The same seed gives the same bytes; textures leave the geometry's bytes untouched;
/// another seed gives other skin.
#[test]
fn same_seed_same_bytes_and_geometry_unchanged() {
    let (_, root) = database();
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("again");
    generate(template(), &options(2, SEED, true), &again, &Silent).unwrap();
    let (a, b) = (files(root), files(&again));
    assert_eq!(a.len(), b.len());
    for (k, v) in &a {
        assert!(b.get(k) == Some(v), "{} differs between two runs with one seed", k.display());
    }
    // Without textures: every geometry and truth file is the same as with them.
    let plain = dir.path().join("plain");
    generate(template(), &options(2, SEED, false), &plain, &Silent).unwrap();
    let c = files(&plain);
    for (k, v) in &c {
        if k != Path::new("dataset.json") {
            assert!(a.get(k) == Some(v), "{} changes when textures are on", k.display());
        }
    }
    let extra: Vec<&PathBuf> = a.keys().filter(|k| !c.contains_key(*k)).collect();
    assert!(extra.iter().all(|k| k.components().any(|c| c.as_os_str() == "textures") || k.ends_with("skin.json")), "{extra:?}");
    assert!(!String::from_utf8_lossy(&c[Path::new("dataset.json")]).contains("\"textures\""), "no textures entry without textures");
    // Another seed: other skin.
    let other = dir.path().join("other");
    generate(template(), &options(1, SEED + 1, true), &other, &Silent).unwrap();
    let n = Path::new("subjects/S0001/textures/neutral/albedo.1001.png");
    assert_ne!(files(&other).get(n), a.get(n));
}

/// An old dataset.json (no `textures` field) still reads, and declares no textures.
#[test]
fn datasets_without_textures_still_read() {
    let (_, root) = database();
    let text = std::fs::read_to_string(root.join("dataset.json")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json.as_object_mut().unwrap().remove("textures");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("dataset.json"), serde_json::to_string(&json).unwrap()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert!(ds.textures().is_none());
    let s = &ds.subjects()[0];
    assert!(ds.texture_files(s).is_empty() && ds.contact_sheet_path(s).is_none());
    assert!(ds.texture_path(s, TextureKey::Neutral, "albedo", 1001).unwrap_err().to_string().contains("declares no textures"));
}

/// Redrawing a subject's hidden patterns (wrinkle fields and pore layout) leaves what the
/// texture networks see unchanged away from the static lines, the neutral albedo, while
/// it moves the expression's wrinkles and the pores: the premise of `texture-nets bound`.
#[test]
fn redrawn_hidden_patterns_change_the_wrinkles_but_not_the_neutral_albedo_away_from_static_lines() {
    let (_dir, root) = database();
    let (skin_true, expressions, subject) = subject_skin(root, 0);
    let keys = skin_true.keys().with_hidden_patterns_redrawn(&mut skin::redraw_rng(SEED, 0, 0));
    let sources = skin::static_sources(population(), &template().blendshape_names(), &subject);
    let redrawn = SubjectSkin::new(atlas(), skin_true.params.clone(), keys, &subject.neutral, &sources);
    let tile = &atlas().face;
    let away: Vec<usize> = (0..tile.texel_count())
        .filter(|&i| tile.kind[i] == skin::atlas::TexelKind::Skin && { let r = &tile.regions[i]; r.forehead.max(r.glabella).max(r.crows_feet) == 0.0 })
        .collect();
    assert!(away.len() > 1000, "skin texels away from the static lines: {}", away.len());
    let (a, b) = (&skin_true.neutral_maps()[0], &redrawn.neutral_maps()[0]);
    for &i in &away {
        assert_eq!(a.albedo.data[3 * i..3 * i + 3], b.albedo.data[3 * i..3 * i + 3], "neutral albedo at texel {i}");
    }
    let differs = |x: &[f32], y: &[f32]| away.iter().filter(|&&i| (x[i] - y[i]).abs() > 1e-4).count();
    assert!(differs(&a.displacement.data, &b.displacement.data) > away.len() / 20, "pores move with the redraw");
    // The expression with the most wrinkles: the redraw moves them (same amount, new places).
    let (_, geometry) = expressions
        .iter()
        .max_by_key(|(_, g)| skin_true.expression_maps(g).wrinkle.iter().filter(|w| w.abs() > 0.01).count())
        .unwrap();
    let (wa, wb) = (skin_true.expression_maps(geometry).wrinkle, redrawn.expression_maps(geometry).wrinkle);
    let energy = |w: &[f32]| away.iter().map(|&i| (w[i] as f64).powi(2)).sum::<f64>();
    let moved = away.iter().map(|&i| ((wa[i] - wb[i]) as f64).powi(2)).sum::<f64>();
    assert!(energy(&wa) > 0.0 && energy(&wb) > 0.0);
    assert!(moved > 0.5 * energy(&wa), "wrinkles moved: {moved} against energy {}", energy(&wa));
    assert!((energy(&wb) / energy(&wa) - 1.0).abs() < 0.5, "same amount of wrinkles: {} vs {}", energy(&wb), energy(&wa));
}
