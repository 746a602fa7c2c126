//! Evaluation helpers: rigid alignment, the regions, and reconstruct-and-measure.

mod common;

use common::{rotation, template};
use facerig_fit::eval::{rigid_align, EvalSetup, Evaluator, Rigid};
use facerig_fit::reconstruct_and_measure;
use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn rigid_alignment_recovers_a_known_rotation_and_translation() {
    let t = template();
    let setup = EvalSetup::from_template(t);
    let neutral = &t.neutral.positions;
    for seed in 0..5 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = rotation(&mut rng, 25.0);
        let shift = Vec3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let moved: Vec<Vec3> = neutral.iter().map(|&p| r * p + shift).collect();
        // The transform taking the moved mesh back onto the neutral is the inverse.
        let back = rigid_align(&moved, neutral, &setup.rigid_vertices).unwrap();
        let truth = Rigid { rotation: r.as_dmat3(), translation: shift.as_dvec3() }.inverse();
        let rot_err = (back.rotation - truth.rotation).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(rot_err < 1e-5, "seed {seed}: rotation off by {rot_err}");
        assert!((back.translation - truth.translation).length() < 1e-4, "seed {seed}");
        let err = back.apply_all(&moved).iter().zip(neutral).map(|(p, q)| p.distance(*q)).fold(0.0, f32::max);
        assert!(err < 1e-4, "seed {seed}: aligned mesh off by {err} cm");
        assert!(back.rotation.determinant() > 0.0);
    }
    assert!(rigid_align(neutral, neutral, &[0, 1]).is_err());
}

#[test]
fn regions_partition_the_face() {
    let t = template();
    let setup = EvalSetup::from_template(t);
    assert_eq!(setup.face, 0..9409);
    assert_eq!(setup.regions.of_vertex.len(), 9409);
    let sizes = setup.regions.sizes();
    eprintln!("regions {:?} sizes {sizes:?}; rigid vertices {}", setup.regions.names, setup.rigid_vertices.len());
    assert_eq!(&setup.regions.names[..6], &["brows", "eyes", "nose", "mouth", "cheeks", "jaw"]);
    assert!(sizes.iter().all(|&s| s > 100), "{sizes:?}");
    // Landmarks fall in their own region.
    let lm = t.landmarks();
    assert_eq!(setup.regions.of_vertex[lm[19] as usize], 0);
    assert_eq!(setup.regions.of_vertex[lm[37] as usize], 1);
    assert_eq!(setup.regions.of_vertex[lm[30] as usize], 2);
    assert_eq!(setup.regions.of_vertex[lm[51] as usize], 3);
    assert_eq!(setup.regions.of_vertex[lm[8] as usize], 5);
    assert_eq!(setup.rigid_vertices.len(), 784);
}

#[test]
fn a_scan_made_from_the_shapes_is_reconstructed_exactly() {
    let t = template();
    let setup = EvalSetup::from_template(t);
    let neutral = &t.neutral.positions;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let evaluator = Evaluator::new(neutral, &t.blendshapes, &setup).unwrap();
    for _ in 0..3 {
        // A few active shapes (no two from the same side pair, so they are identifiable).
        let mut w = vec![0.0f32; 55];
        for i in [rng.random_range(0..10), rng.random_range(20..30), rng.random_range(40..50)] {
            w[i] = rng.random_range(0.2..0.9);
        }
        let mut scan = neutral.clone();
        for (b, &wi) in t.blendshapes.iter().zip(&w) {
            b.add_to(&mut scan, wi);
        }
        let r = rotation(&mut rng, 4.0);
        let scan: Vec<Vec3> = scan.iter().map(|&p| r * p + Vec3::new(0.2, -0.3, 0.1)).collect();
        let rec = evaluator.measure(&scan).unwrap();
        assert!(rec.error_mm < 0.01, "error {} mm", rec.error_mm);
        for (i, (x, y)) in rec.weights.iter().zip(&w).enumerate() {
            // Pupil dilations do not touch the face: their weight stays 0.
            assert!((x - y).abs() < 2e-3, "weight {i}: {x} vs {y}");
        }
        assert!(rec.per_region.iter().all(|r| r.error_mm < 0.02));
        let again = reconstruct_and_measure(neutral, &t.blendshapes, &scan, &setup).unwrap();
        assert_eq!(again.weights, rec.weights);
        // Dense deltas give the same answer as sparse ones.
        let dense: Vec<Vec<Vec3>> = t.blendshapes.iter().map(|b| b.dense(t.vertex_count())).collect();
        let d = reconstruct_and_measure(neutral, &dense, &scan, &setup).unwrap();
        assert!((d.error_mm - rec.error_mm).abs() < 1e-9);
    }
}

#[test]
fn weights_stay_in_the_box_and_errors_add_up() {
    // An expression the shapes cannot reach: weights clipped to [0, 1], per-region
    // errors average to the total.
    let t = template();
    let setup = EvalSetup::from_template(t);
    let neutral = &t.neutral.positions;
    let mut scan = neutral.clone();
    t.blendshape("jawOpen").unwrap().add_to(&mut scan, 1.6);
    t.blendshape("mouthSmile_L").unwrap().add_to(&mut scan, -0.5);
    let rec = reconstruct_and_measure(neutral, &t.blendshapes, &scan, &setup).unwrap();
    assert!(rec.weights.iter().all(|w| (0.0..=1.0).contains(w)));
    assert!(rec.error_mm > 0.1);
    let total: f64 = rec.per_region.iter().map(|r| r.error_mm * r.vertices as f64).sum::<f64>() / 9409.0;
    assert!((total - rec.error_mm).abs() < 1e-6);
    assert!(reconstruct_and_measure(neutral, &t.blendshapes, &scan[..10], &setup).is_err());
}
