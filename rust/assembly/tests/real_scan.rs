//! A real scan's default rig passes every assembly check (docs/assembly.md, "Real
//! scans"): james (menpo3d, BSD-3) and fran (VTK, BSD-3), each registered to the
//! template (tests/data/README.md). Before the eyes and the mouth were seated on the
//! scan, james's rig failed three checks: the eyeballs through the lids at 68 poses
//! (4.42 mm, 3.2 mm at the neutral), the lashes off the lids at 77 (1.83 mm) and the teeth
//! through the lips at 2 (4.99 mm). Fran's failed the teeth through the lips at
//! `mouthPress_L` with the 64-hidden compact network (one tooth vertex 4.4 mm deeper than
//! the template's, which no push of the lips lowered).

use facerig_core::{LoadOptions, Silent, Template};
use glam::Vec3;

/// A registered neutral: the fixture's skin (tests/data/<name>_skin.f32), the template's
/// secondary parts (assembly reads the skin only).
fn registered(template: &Template, name: &str) -> Vec<Vec3> {
    let path = format!("{}/tests/data/{name}_skin.f32", env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    assert_eq!(bytes.len(), 11_248 * 12, "{path}: 11,248 vertices of 3 f32");
    let f: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let mut p = template.neutral.positions.clone();
    for (k, x) in f.chunks_exact(3).enumerate() {
        p[k] = Vec3::new(x[0], x[1], x[2]);
    }
    p
}

/// The default rig's assembly (the compact network's shapes, as `generate` makes them),
/// asserted to pass every check.
fn default_rig_passes(template: &Template, neutral: &[Vec3]) -> facerig_assembly::Assembled {
    let dir = facerig_nets::models_dir(None).expect("models/");
    let predictor = facerig_nets::Predictor::load(template, &dir).expect("blendshape networks");
    let shapes = predictor.predict(template, neutral, facerig_nets::Stage::Compact).expect("blendshapes");
    let a = facerig_assembly::assemble_and_check(template, neutral, &shapes).expect("assembly");
    let c = &a.report["checks"];
    for k in ["teeth_through_lips", "eyeballs_through_lids", "lid_gap_at_blink", "lash_to_lid", "lid_eyeball_contact"] {
        assert_eq!(c[k]["pass"], true, "{k}: {} mm at {}, failing at {}", c[k]["value_mm"], c[k]["worst_pose"], c[k]["failing_poses"]);
    }
    assert_eq!(c["pass"], true);
    a
}

#[test]
fn a_laser_scanned_faces_default_rig_passes_every_assembly_check() {
    let template = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
    let neutral = registered(&template, "fran");
    default_rig_passes(&template, &neutral);
}

#[test]
fn a_real_scans_default_rig_passes_every_assembly_check() {
    let template = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
    let neutral = registered(&template, "james");
    let a = default_rig_passes(&template, &neutral);
    // The eyes at the neutral as the template has them: nothing in front of the lids,
    // the lashes on them, the margins on the eyeballs.
    let checker = facerig_assembly::Checker::new(&template).expect("checker");
    let still: Vec<_> = template.blendshapes.iter().map(|b| facerig_core::template::Blendshape { name: b.name.clone(), indices: vec![], deltas: vec![] }).collect();
    let at_rest = checker.measure(&a.assembly.neutral.positions, &still);
    let p = &at_rest.poses[0];
    assert!(p.eyeballs_lids_max_mm < 0.5 && p.lash_lid_max_mm < 1.01 && p.teeth_lips_points == 0, "at the neutral: {p:?}");
    assert!(at_rest.lid_eyeball_mm.iter().all(|m| (m + 0.98).abs() < 0.1), "margins {:?} mm from the eyeballs", at_rest.lid_eyeball_mm);
    // What did it: the PCA does not explain these lids (residual ≥ 1 mm), so each eye is
    // seated (gate 1); the eyeballs go back ~2.5 mm under the scanned lids, and the
    // teeth, which stood 1.7 mm in the closed lips, back behind them.
    let seat = &a.report["neutral"]["seat"];
    for e in seat["eyes"].as_array().unwrap() {
        assert_eq!(e["gate"], 1.0, "{e}");
        assert!(e["shift_mm"][2].as_f64().unwrap() < -1.0, "{e}");
        assert!(e["lid_inside_before_mm"].as_f64().unwrap() > 1.0 && e["lid_inside_after_mm"].as_f64().unwrap() < 0.1, "{e}");
        let scale = e["scale"].as_f64().unwrap();
        assert!((0.8..1.2).contains(&scale), "{e}");
    }
    let teeth = &seat["teeth"];
    assert!(teeth["points_before"].as_u64().unwrap() > 20 && teeth["points_after"] == 0, "{teeth}");
    assert!(teeth["moved_back_mm"].as_f64().unwrap() > 1.0, "{teeth}");
    // The skin moved only at the lids (the margins onto the eyeballs), by millimetres.
    let skin = 11_248;
    let moved: Vec<usize> = (0..skin).filter(|&i| a.assembly.neutral.positions[i] != neutral[i]).collect();
    let max = moved.iter().map(|&i| a.assembly.neutral.positions[i].distance(neutral[i])).fold(0.0, f32::max);
    assert!(!moved.is_empty() && moved.len() < 1500 && max < 0.3, "{} skin vertices moved, up to {} mm", moved.len(), 10.0 * max);
}

/// The sampled identity of `generate --seed 2`: the default network's right blink,
/// lengthened to close its lids, left the lash roots behind the lid margin (1.53 mm at
/// eyeBlink_R against the template's 0.90 mm), until the lashes were kept on the lids.
#[test]
fn a_lengthened_blink_keeps_the_lashes_on_the_lid() {
    let template = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
    let neutral = facerig_core::identity::sample_identity(&template, 2, 1.0).1.positions;
    let a = default_rig_passes(&template, &neutral);
    let follow = a.report["lashes_on_lids"].as_array().expect("lashes_on_lids");
    assert_eq!(follow.len(), 2);
    for eye in follow {
        assert_eq!(eye["strands_on_lid"], eye["strands"], "{eye}");
        assert!(eye["shapes_changed"].as_u64().unwrap() > 0, "{eye}");
    }
    assert!(a.report["checks"]["lash_to_lid"]["value_mm"].as_f64().unwrap() < 1.2);
}
