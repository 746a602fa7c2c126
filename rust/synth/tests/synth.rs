//! The synthetic database: determinism, labels, the personalization's measured size and
//! predictable share, noise and misalignment levels, and the reader's errors.

use facerig_core::dataset::{check, Dataset, Split};
use facerig_core::template::CachePolicy;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_synth::generate::plan_subjects;
use facerig_synth::perform::expression;
use facerig_synth::truth::Truth;
use facerig_synth::{generate, Population, SynthOptions};
use glam::{Quat, Vec3};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod common;
use common::files;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        let cache = std::env::temp_dir().join(format!("facerig-synth-cache-{}", std::process::id()));
        let t = Template::load(&LoadOptions { cache: CachePolicy::Use, cache_dir: Some(cache.clone()), ..Default::default() }, &Silent).unwrap();
        std::fs::remove_dir_all(&cache).ok();
        t
    })
}

fn population() -> &'static Population {
    static P: OnceLock<Population> = OnceLock::new();
    P.get_or_init(|| Population::new(template()))
}

fn make(dir: &Path, subjects: usize, seed: u64, performances: usize) -> PathBuf {
    let out = dir.join(format!("ds-{subjects}-{seed}-{performances}"));
    generate(template(), &SynthOptions { subjects, seed, performances, force: false, textures: None }, &out, &Silent).unwrap();
    out
}


#[test]
fn same_seed_same_bytes_other_seed_other_subjects() {
    let dir = tempfile::tempdir().unwrap();
    let a = files(&make(dir.path(), 4, 3, 2));
    let b_dir = dir.path().join("again");
    std::fs::create_dir(&b_dir).unwrap();
    let b = files(&make(&b_dir, 4, 3, 2));
    assert_eq!(a.len(), b.len());
    for (k, v) in &a {
        assert!(b.get(k) == Some(v), "{} differs between two runs with one seed", k.display());
    }
    let c_root = make(dir.path(), 4, 4, 2);
    let c = files(&c_root);
    assert_ne!(a.get(Path::new("subjects/S0001/neutral.ply")), c.get(Path::new("subjects/S0001/neutral.ply")));
    // Disjoint subjects: no identity is shared between the two databases.
    let ta = Truth::open(&dir.path().join("ds-4-3-2")).unwrap();
    let tc = Truth::open(&c_root).unwrap();
    for i in 1..=4 {
        for j in 1..=4 {
            let (x, y) = (ta.subject(&format!("S{i:04}")).unwrap(), tc.subject(&format!("S{j:04}")).unwrap());
            assert_ne!(x.meta.identity, y.meta.identity);
        }
    }
    // Nothing is left behind but the database itself.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).filter(|n| n.to_string_lossy().starts_with(".synth")).collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn labels_cover_every_shape_and_splits_follow_the_paper() {
    let dir = tempfile::tempdir().unwrap();
    let root = make(dir.path(), 4, 1, 1);
    let ds = Dataset::open(&root).unwrap();
    let meta = &ds.meta;
    assert_eq!(meta.blendshape_names.len(), 55);
    assert_eq!(meta.expression_set("facs26").len(), 26);
    assert_eq!(meta.expression_set("facs20").len(), 20);
    assert!(meta.uncovered("facs26").is_empty(), "{:?}", meta.uncovered("facs26"));
    assert!(meta.uncovered("facs20").is_empty(), "{:?}", meta.uncovered("facs20"));
    let e = meta.expression("E04_AU6+AU12").expect("named by its AUs");
    let on: Vec<&str> = e.labels.iter().enumerate().filter(|(_, &l)| l == 1).map(|(i, _)| meta.blendshape_names[i].as_str()).collect();
    assert_eq!(on, ["cheekSquint_L", "cheekSquint_R", "mouthSmile_L", "mouthSmile_R"]);
    // Little overlap: no shape is labelled in more than 3 of the 26.
    for i in 0..55 {
        let n = meta.expressions.iter().filter(|e| e.labels[i] == 1).count();
        assert!((1..=3).contains(&n), "{} labelled {n} times", meta.blendshape_names[i]);
    }
    for split in [Split::Train, Split::Test] {
        let sets: std::collections::BTreeSet<&str> = ds.subjects_in(split).map(|s| s.set.as_str()).collect();
        assert_eq!(sets.len(), 2, "{split}: {sets:?}");
    }
    let full = plan_subjects(178, 1);
    let count = |split: Split, set: &str| full.iter().filter(|s| s.split == split && s.set == set).count();
    assert_eq!(count(Split::Train, "facs26") + count(Split::Train, "facs20"), 137);
    assert_eq!(count(Split::Test, "facs26") + count(Split::Test, "facs20"), 41);
    assert_eq!(count(Split::Train, "facs26") + count(Split::Test, "facs26"), 78);
    assert!(count(Split::Test, "facs26") > 0 && count(Split::Test, "facs20") > 0);
    assert_ne!(plan_subjects(178, 1), plan_subjects(178, 2), "the seed draws the split");
}

/// Measured on generated data read back from truth/: the personalization is 15–40 %
/// of each shape's RMS, and 60–75 % of its variance is predictable from identity.
#[test]
fn personalization_size_and_predictable_share_are_within_spec() {
    let dir = tempfile::tempdir().unwrap();
    let root = make(dir.path(), 60, 11, 0);
    let ds = Dataset::open(&root).unwrap();
    let truth = Truth::open(&root).unwrap();
    let data: Vec<_> = ds.subjects().iter().map(|s| {
        let t = truth.subject(&s.id).unwrap();
        (t.meta.identity, t.blendshapes)
    }).collect();
    let stats = facerig_synth::stats::measure(population(), template(), &data, 8);
    for s in &stats.shapes {
        assert!((0.15..=0.40).contains(&s.relative_rms), "{}: {:.3}", s.name, s.relative_rms);
    }
    assert!((0.60..=0.75).contains(&stats.predictable), "predictable share {:.3}", stats.predictable);
    // Not predictable at all for some shape would make the learned method pointless there.
    assert!(stats.shapes.iter().all(|s| s.predictable > 0.3), "{:?}", stats.shapes.iter().map(|s| s.predictable).collect::<Vec<_>>());
}

/// Population version 2: no vertex's personalization is out of proportion to its own
/// motion. Version 1's first-order surface shift moved mouth-corner vertices in `jawOpen`
/// by a median 8× (up to 20×) their template motion, and its RMS-sized bumps 3 cm per
/// unit on the jaw; both fail here.
#[test]
fn personalized_shapes_stay_in_proportion_to_the_template_motion() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let (t, p) = (template(), population());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for (i, b) in t.blendshapes.iter().enumerate() {
        let mut ratios = Vec::new();
        for _ in 0..16 {
            let z: Vec<f32> = (0..facerig_synth::population::PARAMS_PER_SHAPE).map(|_| StandardNormal.sample(&mut rng)).collect();
            let d = p.personalize_shape(t, i, &z);
            let mut ratio: f32 = 0.0;
            for (x, s) in d.iter().zip(&b.deltas) {
                let dev = (*x - *s).length();
                if s.length() > 0.3 {
                    ratio = ratio.max(dev / s.length());
                } else if s.length() < 0.02 {
                    // Vertices the shape leaves still stay nearly still (cm).
                    assert!(dev < 0.15, "{}: a still vertex moves {dev:.3} cm", b.name);
                }
            }
            ratios.push(ratio);
        }
        ratios.sort_by(f32::total_cmp);
        let (median, max) = (ratios[ratios.len() / 2], ratios[ratios.len() - 1]);
        assert!(median < 1.2 && max < 2.5, "{}: per-vertex deviation / template motion: median {median:.2}, max {max:.2}", b.name);
    }
}

#[test]
fn the_shift_limiter_keeps_the_delta_inside_its_neighbourhood() {
    use facerig_synth::population::{limit_shift, SHIFT_LOCAL_MAX};
    let range = (Vec3::new(-0.2, -1.3, -1.1), Vec3::new(0.0, 0.0, 0.1));
    // A small term inside the range is left alone.
    let s = Vec3::new(-0.1, -1.0, -0.5);
    let t = Vec3::new(0.01, -0.05, 0.02);
    assert!((limit_shift(s, t, range) - t).length() < 1e-6);
    // A gradient taken across a mouth corner: bounded by the share and the range.
    let big = Vec3::new(0.0, 3.0, 1.0);
    let l = limit_shift(s, big, range);
    assert!(l.length() <= SHIFT_LOCAL_MAX * s.length() + 1e-6, "{l}");
    let shifted = s - l;
    assert!(shifted.cmpge(range.0 - 1e-6).all() && shifted.cmple(range.1 + 1e-6).all(), "{shifted}");
    // A vertex the shape leaves still gets no motion from its neighbours' gradient.
    assert_eq!(limit_shift(Vec3::ZERO, big, range), Vec3::ZERO);
}

#[test]
fn scans_carry_the_documented_noise_misalignment_and_activations() {
    let dir = tempfile::tempdir().unwrap();
    let root = make(dir.path(), 6, 5, 3);
    let ds = Dataset::open(&root).unwrap();
    let truth = Truth::open(&root).unwrap();
    let (mut noise_sq, mut noise_n) = (0.0f64, 0usize);
    let (mut unwanted, mut unlabelled) = (0usize, 0usize);
    let face = template().part("Face").unwrap().vertices.clone();
    for s in ds.subjects() {
        let t = truth.subject(&s.id).unwrap();
        let subject = t.subject();
        let mut scans: Vec<(Vec<Vec3>, &facerig_synth::perform::ScanTruth, Option<&[u8]>)> = Vec::new();
        for e in ds.facs_expressions(s) {
            scans.push((ds.facs_scan(s, &e.name).unwrap(), &t.meta.facs[&e.name], Some(&e.labels)));
        }
        for p in ds.performance_names(s) {
            scans.push((ds.performance_scan(s, &p).unwrap(), &t.meta.performance[&p], None));
        }
        for (points, st, labels) in scans {
            let r = Quat::from_array(st.rotation);
            assert!(r.to_axis_angle().1.to_degrees() <= 0.2 + 1e-4, "rotation {}", r.to_axis_angle().1.to_degrees());
            let clean = expression(population(), &subject, &st.weights);
            let t3 = Vec3::from_array(st.translation);
            for v in face.clone() {
                let n = r.inverse() * (points[v as usize] - t3) - clean[v as usize];
                noise_sq += n.length_squared() as f64;
                noise_n += 1;
            }
            assert!(st.weights.iter().all(|w| (0.0..=1.0).contains(w)));
            if let Some(labels) = labels {
                for (w, l) in st.weights.iter().zip(labels) {
                    if *l == 0 {
                        unlabelled += 1;
                        unwanted += (*w > 0.0) as usize;
                    }
                }
            }
        }
        // The neutral scan is the true neutral plus noise, unmoved.
        let neutral = ds.neutral(s).unwrap();
        let d: f32 = face.clone().map(|v| (neutral[v as usize] - t.neutral[v as usize]).length_squared()).sum::<f32>() / face.len() as f32;
        assert!((0.003..0.03).contains(&d.sqrt()), "neutral noise {} cm", d.sqrt());
    }
    let rms_mm = (noise_sq / noise_n as f64).sqrt() * 10.0;
    assert!((0.05..0.2).contains(&rms_mm), "registration noise {rms_mm} mm");
    let rate = unwanted as f64 / unlabelled as f64;
    assert!((0.05..0.12).contains(&rate), "unwanted activation rate {rate}");
}

#[test]
fn the_reader_reports_damage_by_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = make(dir.path(), 4, 2, 1);
    let ds = Dataset::open(&root).unwrap();
    assert!(check(&ds, &Silent).ok());
    let s = ds.subjects()[0].clone();
    let first = ds.facs_expressions(&s)[0].name.clone();
    let second = ds.facs_expressions(&s)[1].name.clone();
    // 1. a missing expression scan
    std::fs::remove_file(ds.facs_path(&s, &first)).unwrap();
    // 2. a scan with a vertex too few
    let short = facerig_core::Mesh { positions: vec![Vec3::ZERO; 26_718], ..Default::default() };
    facerig_core::mesh::write_mesh(&short, &ds.facs_path(&s, &second)).unwrap();
    // 3. a NaN coordinate in the neutral
    let neutral_path = ds.neutral_path(&s);
    let mut bytes = std::fs::read(&neutral_path).unwrap();
    let body = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    bytes[body + 12 * 5..body + 12 * 5 + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&neutral_path, bytes).unwrap();

    let report = check(&ds, &Silent);
    assert_eq!(report.problems.len(), 3, "{:#?}", report.problems);
    let all = report.problems.join("\n");
    assert!(all.contains(&format!("{first}.ply: missing")), "{all}");
    assert!(all.contains(&format!("{second}.ply: 26718 vertices, the dataset's template has 26719")), "{all}");
    assert!(all.contains("neutral.ply: byte") && all.contains("vertex 5 has a non-finite coordinate"), "{all}");
    assert!(ds.facs_scan(&s, "E99_AU0").unwrap_err().to_string().contains("no FACS expression 'E99_AU0'"));

    // A broken dataset.json is an error naming it.
    std::fs::write(root.join("dataset.json"), "{").unwrap();
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(err.contains("dataset.json") && err.contains("bad JSON"), "{err}");
    // An existing destination is not overwritten without --force.
    let again = generate(template(), &SynthOptions { subjects: 1, seed: 2, performances: 0, force: false, textures: None }, &root, &Silent);
    assert!(again.unwrap_err().to_string().contains("already exists"));
}

#[test]
fn conditional_mean_given_the_identity_is_converged_and_closer_to_the_truth_than_the_template() {
    use facerig_synth::subject::{conditional_mean_blendshapes, make_subject, CONDITIONAL_MEAN_PAIRS};
    use rand::SeedableRng;
    let (t, pop) = (template(), population());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let s = make_subject(pop, t, "S".into(), &mut rng);
    let a = conditional_mean_blendshapes(pop, t, &s.identity, CONDITIONAL_MEAN_PAIRS, 1);
    let b = conditional_mean_blendshapes(pop, t, &s.identity, CONDITIONAL_MEAN_PAIRS, 2);
    let sq = |x: &[facerig_core::template::Blendshape], y: &[facerig_core::template::Blendshape]| -> f64 {
        x.iter().zip(y).map(|(p, q)| p.deltas.iter().zip(&q.deltas).map(|(u, v)| (*u - *v).length_squared() as f64).sum::<f64>()).sum()
    };
    let personalization = sq(&s.blendshapes, &t.blendshapes).sqrt();
    // Two independent Monte Carlo estimates agree to a few % of the personalization.
    let mc = sq(&a, &b).sqrt() / personalization;
    assert!(mc < 0.05, "two estimates differ by {mc:.3} of the personalization");
    // 70 % of the parameters' variance is the identity's: knowing it leaves about √0.3 of
    // the personalization unexplained; the template leaves all of it.
    let left = sq(&a, &s.blendshapes).sqrt() / personalization;
    assert!(left < 0.8, "the conditional mean leaves {left:.3} of the personalization");
    assert!(a.iter().zip(&t.blendshapes).all(|(x, y)| x.indices == y.indices && x.name == y.name));
}
