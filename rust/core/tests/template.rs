//! Template invariants on the real ICT-FaceKit data (../shared/ict-facekit), the
//! folder/archive equivalence, cache invalidation, and identity sampling.

use facerig_core::identity::{sample_coefficients, sample_identity};
use facerig_core::template::{CachePolicy, LoadOrigin, SourceKind, DELTA_THRESHOLD_CM};
use facerig_core::{LoadOptions, Silent, Template, TemplateError};
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn archive() -> PathBuf {
    let t = facerig_core::template::Source::locate_default().expect("ICT-FaceKit archive in ../shared");
    assert_eq!(t.kind, SourceKind::Archive);
    t.path
}

/// The archive, loaded once per test binary through a private cache.
fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        let cache = std::env::temp_dir().join(format!("facerig-test-cache-{}", std::process::id()));
        let t = Template::load(&LoadOptions { template: Some(archive()), cache: CachePolicy::Use, cache_dir: Some(cache.clone()) }, &Silent)
            .unwrap();
        std::fs::remove_dir_all(&cache).ok();
        t
    })
}

/// The upstream folder, unpacked (and checksum-verified) by shared/ict-facekit/unpack
/// under the user's cache dir — never beside ../shared, which CI mounts read-only.
fn unpacked_folder() -> PathBuf {
    static F: OnceLock<PathBuf> = OnceLock::new();
    F.get_or_init(|| {
        let dest = dirs::cache_dir().unwrap_or_else(std::env::temp_dir).join("facerig-usd").join("ict-unpacked");
        let script = archive().parent().unwrap().join("unpack");
        let out = std::process::Command::new("bash").arg(&script).arg(&dest).output().expect("run unpack");
        assert!(out.status.success(), "unpack failed: {}", String::from_utf8_lossy(&out.stderr));
        dest.join("FaceXModel")
    })
    .clone()
}

#[test]
fn counts_match_ict_facekit() {
    let t = template();
    assert_eq!(t.vertex_count(), 26_719);
    assert_eq!(t.neutral.face_count(), 26_384);
    assert_eq!(t.neutral.uvs.len(), 28_911);
    assert_eq!(t.blendshapes.len(), 55);
    assert_eq!(t.identity_count, 100);
    assert_eq!(t.parts.len(), 17);
    assert_eq!(t.landmarks().len(), 68);
    assert_eq!(t.vertex_indices.idx_to_fitting_verts.len(), 7_801);
    assert_eq!(t.vertex_indices.idx_to_rigid_verts.len(), 1_487);
    let names = t.blendshape_names();
    assert_eq!(&names[..53], t.vertex_indices.expressions.iter().map(String::as_str).collect::<Vec<_>>().as_slice());
    assert_eq!(&names[53..], &["PupilDilate_L", "PupilDilate_R"]);
    assert!(!names.contains(&"cheekRaiser_L"));
    assert_eq!(t.landmarks()[..3], [1225, 1888, 1052]);
}

#[test]
fn parts_cover_every_vertex_and_face_exactly_once() {
    let t = template();
    let mut vertex_owner = vec![0u8; t.vertex_count()];
    let mut face_owner = vec![0u8; t.neutral.face_count()];
    for p in &t.parts {
        p.vertices.clone().for_each(|v| vertex_owner[v as usize] += 1);
        p.faces.clone().for_each(|f| face_owner[f as usize] += 1);
    }
    assert!(vertex_owner.iter().all(|&n| n == 1));
    assert!(face_owner.iter().all(|&n| n == 1));
    // docs/design.md#part-seams: 360 faces mix two parts.
    let mixed = (0..t.neutral.face_count())
        .filter(|&f| {
            let vs = t.neutral.faces.face(f);
            let owner = |v: u32| facerig_core::template::part_of_vertex(&t.parts, v);
            vs.iter().any(|&v| owner(v) != owner(vs[0]))
        })
        .count();
    assert_eq!(mixed, 360);
}

#[test]
fn cleaned_deltas_are_finite_sparse_and_pupils_stay_in_their_eyeball() {
    let t = template();
    for b in &t.blendshapes {
        assert_eq!(b.indices.len(), b.deltas.len());
        assert!(b.indices.windows(2).all(|w| w[0] < w[1]), "{}: indices not ascending", b.name);
        assert!(b.deltas.iter().all(|d| d.is_finite() && d.length() > DELTA_THRESHOLD_CM), "{}", b.name);
        assert!(!b.indices.is_empty(), "{} moves nothing", b.name);
    }
    for (shape, part) in [("PupilDilate_L", "EyeballLeft"), ("PupilDilate_R", "EyeballRight")] {
        let range = t.part(part).unwrap().vertices.clone();
        let b = t.blendshape(shape).unwrap();
        assert!(b.indices.iter().all(|i| range.contains(i)), "{shape} moves vertices outside {part}");
        let c = t.cleaning.iter().find(|c| c.name == shape).unwrap();
        assert!(c.outside_part > 0, "{shape}: docs/design.md#template-facts says it moves vertices outside its eyeball");
    }
    // docs/design.md#template-facts figures, recomputed: jawOpen is the largest shape (teeth and tongue move).
    let jaw = t.blendshape("jawOpen").unwrap();
    assert!((jaw.max_delta() - 4.2).abs() < 0.05, "jawOpen max {}", jaw.max_delta());
    assert!(jaw.indices.len() > 15_000);
    for b in ["eyeLookIn_L", "eyeLookIn_R"] {
        let m = t.blendshape(b).unwrap().max_delta();
        assert!((m - 0.25).abs() < 0.02, "{b} max {m}");
    }
    // Gaze shapes move lids, not eyeballs.
    let eyeball = t.part("EyeballLeft").unwrap().vertices.clone();
    assert!(t.blendshape("eyeLookUp_L").unwrap().indices.iter().all(|i| !eyeball.contains(i)));
    // Identity modes: docs/design.md#template-files says mean |mode 0| is 0.33 cm, max 1.5 cm.
    let m0 = t.identity_mode(0);
    let mean = m0.iter().map(|d| d.length()).sum::<f32>() / m0.len() as f32;
    assert!((mean - 0.33).abs() < 0.02, "mode 0 mean {mean}");
    assert!((0..t.identity_count).all(|k| t.identity_mode(k).iter().all(|d| d.is_finite())));
}

#[test]
fn folder_and_archive_give_identical_templates_and_the_cache_follows_the_source() {
    let folder = unpacked_folder();
    let cache = tempfile::tempdir().unwrap();
    let opts = |p: &Path| LoadOptions { template: Some(p.to_owned()), cache: CachePolicy::Use, cache_dir: Some(cache.path().to_owned()) };

    let from_folder = Template::load(&opts(&folder), &Silent).unwrap();
    assert_eq!(from_folder.origin, LoadOrigin::Source);
    assert_eq!(from_folder.source.kind, SourceKind::Folder);
    let a = template();
    assert!(from_folder.neutral.bit_eq(&a.neutral));
    assert_eq!(from_folder.blendshapes, a.blendshapes);
    assert_eq!(from_folder.cleaning, a.cleaning);
    assert_eq!(from_folder.vertex_indices, a.vertex_indices);
    for k in 0..a.identity_count {
        assert_eq!(from_folder.identity_mode(k), a.identity_mode(k));
    }
    // The parent of FaceXModel/ (a clone of the ICT-FaceKit repository) is accepted too.
    let via_parent = Template::load(&opts(folder.parent().unwrap()), &Silent).unwrap();
    assert_eq!(via_parent.origin, LoadOrigin::Cache);

    // A warm load comes from the cache and equals the cold one.
    let warm = Template::load(&opts(&folder), &Silent).unwrap();
    assert_eq!(warm.origin, LoadOrigin::Cache);
    assert!(warm.neutral.bit_eq(&from_folder.neutral));
    assert_eq!(warm.blendshapes, from_folder.blendshapes);

    // Change one file of a copy: the digest changes, the cache misses, the data follows.
    let copy = tempfile::tempdir().unwrap();
    let copy_dir = copy.path().join("FaceXModel");
    std::fs::create_dir(&copy_dir).unwrap();
    for entry in std::fs::read_dir(&folder).unwrap() {
        let p = entry.unwrap().path();
        let dst = copy_dir.join(p.file_name().unwrap());
        if std::fs::hard_link(&p, &dst).is_err() {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
    let copy_first = Template::load(&opts(&copy_dir), &Silent).unwrap();
    let modified = copy_dir.join("identity099.obj");
    let text = std::fs::read_to_string(&modified).unwrap();
    let first_v = text.find("\nv ").unwrap() + 1;
    let end = first_v + text[first_v..].find('\n').unwrap();
    let new_text = format!("{}v 1000 2000 3000{}", &text[..first_v], &text[end..]);
    std::fs::remove_file(&modified).unwrap(); // break the hard link, keep the original intact
    std::fs::write(&modified, new_text).unwrap();
    let changed = Template::load(&opts(&copy_dir), &Silent).unwrap();
    assert_ne!(changed.digest, copy_first.digest);
    assert_eq!(changed.origin, LoadOrigin::Source);
    assert_eq!(changed.identity_mode(99)[0], Vec3::new(1000.0, 2000.0, 3000.0) - a.neutral.positions[0]);
    assert_eq!(Template::load(&opts(&copy_dir), &Silent).unwrap().origin, LoadOrigin::Cache);
}

#[test]
fn broken_sources_are_named_in_the_error() {
    let folder = unpacked_folder();
    let copy = tempfile::tempdir().unwrap();
    let dir = copy.path();
    for entry in std::fs::read_dir(&folder).unwrap() {
        let p = entry.unwrap().path();
        let dst = dir.join(p.file_name().unwrap());
        if std::fs::hard_link(&p, &dst).is_err() {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
    let load = || Template::load(&LoadOptions { template: Some(dir.to_owned()), cache: CachePolicy::Off, cache_dir: None }, &Silent);
    // An expression with a vertex fewer.
    let shape = dir.join("mouthSmile_L.obj");
    let text = std::fs::read_to_string(&shape).unwrap();
    let cut = text.find("\nv ").unwrap() + 1;
    let end = cut + text[cut..].find('\n').unwrap() + 1;
    std::fs::remove_file(&shape).unwrap();
    std::fs::write(&shape, format!("{}{}", &text[..cut], &text[end..])).unwrap();
    let err = load().unwrap_err().to_string();
    assert!(err.contains("mouthSmile_L.obj"), "{err}");
    std::fs::remove_file(&shape).unwrap();
    let err = load().unwrap_err();
    assert!(matches!(err, TemplateError::Missing { .. }), "{err}");
    assert!(err.to_string().contains("mouthSmile_L.obj"), "{err}");

    let nowhere = Template::load(&LoadOptions { template: Some("/no/such/FaceXModel".into()), ..Default::default() }, &Silent)
        .unwrap_err()
        .to_string();
    assert!(nowhere.contains("/no/such/FaceXModel") && nowhere.contains("ICT-FaceKit") && nowhere.contains("--template"), "{nowhere}");
}

#[test]
fn identity_sampling_is_deterministic_and_seed_dependent() {
    let t = template();
    let (c7, m7) = sample_identity(t, 7, 1.0);
    let (c7b, m7b) = sample_identity(t, 7, 1.0);
    let (c8, m8) = sample_identity(t, 8, 1.0);
    assert_eq!(c7, c7b);
    assert!(m7.bit_eq(&m7b));
    assert_ne!(c7, c8);
    assert!(!m7.bit_eq(&m8));
    assert_eq!(c7.len(), 100);
    // N(0, 1): over 100 000 draws the moments are close.
    let many = sample_coefficients(1, 2.0, 100_000);
    let mean = many.iter().sum::<f32>() / many.len() as f32;
    let var = many.iter().map(|c| (c - mean).powi(2)).sum::<f32>() / many.len() as f32;
    assert!(mean.abs() < 0.03 && (var.sqrt() - 2.0).abs() < 0.03, "mean {mean} sd {}", var.sqrt());
    // The face moves, the topology stays.
    let moved = m7.positions.iter().zip(&t.neutral.positions).filter(|(a, b)| (**a - **b).length() > 0.01).count();
    assert!(moved > 20_000, "only {moved} vertices moved");
    assert!(m7.topology_mismatch(&t.neutral).is_none());
    assert_eq!(sample_identity(t, 7, 0.0).1.positions, t.neutral.positions);
}
