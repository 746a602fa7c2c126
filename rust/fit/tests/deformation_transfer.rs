//! Deformation transfer on the real template: exact on affine deformations, identity at
//! zero deltas, anchors fixed, all 55 shapes.

mod common;

use common::template;
use facerig_fit::deformation_transfer::{DtSetup, DT_PARTS};
use facerig_fit::Transfer;
use glam::{Mat3, Vec3};

fn subject(seed: u64) -> Vec<Vec3> {
    facerig_core::identity::sample_identity(template(), seed, 1.0).1.positions
}

fn max_dist(a: &[Vec3], b: &[Vec3]) -> f32 {
    a.iter().zip(b).map(|(p, q)| p.distance(*q)).fold(0.0, f32::max)
}

#[test]
fn setup_covers_the_skin_parts_and_anchors_unmoved_vertices() {
    let t = template();
    let s = DtSetup::from_template(t);
    let last = t.part(DT_PARTS[4]).unwrap();
    assert!(s.triangles.iter().flatten().all(|&i| i < last.vertices.end));
    // Quads split: more triangles than faces.
    assert!(s.triangles.len() > last.faces.end as usize);
    assert!(s.anchors.len() > 500, "{} anchors", s.anchors.len());
    for b in &t.blendshapes {
        assert!(b.indices.iter().all(|i| s.anchors.binary_search(i).is_err()), "{} moves an anchor", b.name);
    }
}

/// `x ↦ a·x + shift` applied as the template expression, anchors at the mapped subject
/// neutral; returns (max, mean) error over the solved region against the mapped subject.
fn affine_error(a: Mat3, shift: Vec3) -> (f32, f32) {
    let t = template();
    let neutral = subject(3);
    let transfer = Transfer::for_template(t, &neutral).unwrap();
    let map = |p: Vec3| a * p + shift;
    let expression: Vec<Vec3> = t.neutral.positions.iter().map(|&p| map(p)).collect();
    let anchors: Vec<Vec3> = transfer.anchors().iter().map(|&i| map(neutral[i as usize])).collect();
    let out = transfer.transfer_anchored(&expression, &anchors).unwrap();
    let region: Vec<usize> = (0..neutral.len()).filter(|&i| transfer.in_region(i as u32)).collect();
    assert_eq!(region.len(), 14_062);
    let errs: Vec<f32> = region.iter().map(|&i| out[i].distance(map(neutral[i]))).collect();
    (errs.iter().cloned().fold(0.0, f32::max), errs.iter().sum::<f32>() / errs.len() as f32)
}

#[test]
fn similarity_deformation_is_reproduced_exactly() {
    // Rotation, uniform scale and translation: Sumner's fourth vertex (the normal scaled
    // by 1/√|n|) maps exactly as the edges do, so every Q_t equals the map.
    let a = 1.07 * Mat3::from_axis_angle(Vec3::new(0.3, -0.8, 0.5).normalize(), 0.35);
    let (max, mean) = affine_error(a, Vec3::new(0.3, -0.2, 0.5));
    assert!(max < 1e-4, "similarity reproduced to {max} cm (mean {mean})");
}

#[test]
fn general_affine_deformation_is_reproduced_closely() {
    // A general (anisotropic, sheared) map moves a triangle's normal by cof(A), not A,
    // so Sumner's gradients equal A only in each triangle's plane; where the subject's
    // triangle is tilted against the template's, the out-of-plane part leaks in
    // (docs/baselines.md). Measured: max 1.37 mm, mean 0.31 mm for this ~10 % stretch and shear.
    let a = Mat3::from_cols(Vec3::new(1.1, 0.05, -0.02), Vec3::new(-0.08, 0.93, 0.04), Vec3::new(0.03, -0.06, 1.05));
    let (max, mean) = affine_error(a, Vec3::new(0.3, -0.2, 0.5));
    eprintln!("general affine: max {max} cm, mean {mean} cm");
    assert!(max < 0.2 && mean < 0.05, "affine reproduced to max {max} cm, mean {mean} cm");
}

#[test]
fn zero_deltas_leave_the_subject_neutral_unchanged() {
    let t = template();
    let neutral = subject(11);
    let transfer = Transfer::for_template(t, &neutral).unwrap();
    let out = transfer.transfer(&t.neutral.positions);
    let err = max_dist(&out, &neutral);
    assert!(err < 1e-5, "zero deltas moved the neutral by {err} cm");
    let d = transfer.transfer_delta(&vec![Vec3::ZERO; neutral.len()]);
    assert!(d.iter().all(|v| v.length() < 1e-5));
}

#[test]
fn on_the_template_itself_transfer_returns_the_template_shapes() {
    // Source and target neutral coincide: the source gradients are realisable exactly.
    let t = template();
    let transfer = Transfer::for_template(t, &t.neutral.positions).unwrap();
    let shapes = transfer.transfer_shapes(&t.blendshapes);
    assert_eq!(shapes.len(), 55);
    for (b, d) in t.blendshapes.iter().zip(&shapes) {
        let want = b.dense(t.vertex_count());
        let err = max_dist(d, &want);
        assert!(err < 1e-3, "{}: {err} cm", b.name);
    }
}

#[test]
fn all_shapes_on_a_sampled_subject_are_finite_and_anchored() {
    let t = template();
    let neutral = subject(5);
    let transfer = Transfer::for_template(t, &neutral).unwrap();
    let shapes = transfer.transfer_shapes(&t.blendshapes);
    for (b, d) in t.blendshapes.iter().zip(&shapes) {
        assert!(d.iter().all(|v| v.is_finite()), "{}", b.name);
        assert!(transfer.anchors().iter().all(|&a| d[a as usize] == Vec3::ZERO), "{}", b.name);
        // Outside the region: the template delta (delta transfer).
        let dense = b.dense(t.vertex_count());
        assert!((14_062..t.vertex_count()).all(|i| d[i] == dense[i]), "{}", b.name);
        // A transferred shape moves about as much as the template one.
        let (m, tm) = (d.iter().map(|v| v.length()).fold(0.0, f32::max), b.max_delta());
        assert!(m > 0.5 * tm && m < 2.0 * tm, "{}: max {m} vs template {tm}", b.name);
    }
}

#[test]
fn sparse_shapes_round_trip_the_dense_deltas() {
    let t = template();
    let transfer = Transfer::for_template(t, &subject(2)).unwrap();
    let dense = transfer.transfer_shapes(&t.blendshapes[..3]);
    let names: Vec<&str> = t.blendshapes[..3].iter().map(|b| b.name.as_str()).collect();
    let sparse = facerig_fit::sparse_shapes(&names, &dense, facerig_core::template::DELTA_THRESHOLD_CM);
    for (s, d) in sparse.iter().zip(&dense) {
        assert!(!s.indices.is_empty());
        let back = s.dense(t.vertex_count());
        assert!(back.iter().zip(d).all(|(a, b)| a.distance(*b) <= facerig_core::template::DELTA_THRESHOLD_CM));
    }
    assert_eq!(sparse[0].name, t.blendshapes[0].name);
}

#[test]
fn mismatched_inputs_are_errors() {
    let t = template();
    let short = &t.neutral.positions[..100];
    assert!(Transfer::for_template(t, short).is_err());
    let setup = DtSetup { triangles: vec![[0, 1, 2]], anchors: vec![] };
    let err = Transfer::new(&t.neutral.positions, &t.neutral.positions, &setup).err().unwrap().to_string();
    assert!(err.contains("no anchor"), "{err}");
}
