//! Assembly on the real template: fit from the skin alone, drive by the face, and the
//! checks, which must hold for assembled rigs and fail for unassembled ones.

use facerig_assembly::{unassembled, Assembler, Checker, Measures};
use facerig_core::identity::sample_identity;
use facerig_core::template::Blendshape;
use facerig_core::{LoadOptions, Silent, Template};
use glam::Vec3;
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

fn assembler() -> &'static Assembler {
    static A: OnceLock<Assembler> = OnceLock::new();
    A.get_or_init(|| Assembler::new(template()).expect("assembler"))
}

fn checker() -> &'static (Checker, Measures) {
    static C: OnceLock<(Checker, Measures)> = OnceLock::new();
    C.get_or_init(|| {
        let t = template();
        let c = Checker::new(t).expect("checker");
        let r = c.measure(&t.neutral.positions, &t.blendshapes);
        (c, r)
    })
}

fn dense(b: &Blendshape, v: usize) -> Vec<Vec3> {
    b.dense(v)
}

#[test]
fn the_template_assembles_to_itself() {
    let t = template();
    let a = assembler().assemble(t, &t.neutral.positions, &t.blendshapes).unwrap();
    let worst = a.neutral.positions.iter().zip(&t.neutral.positions).map(|(p, q)| p.distance(*q)).fold(0.0, f32::max);
    assert!(worst < 1e-3, "neutral moved by {worst} cm");
    let v = t.vertex_count();
    for (s, r) in a.shapes.iter().zip(&t.blendshapes) {
        let (ds, dr) = (dense(s, v), dense(r, v));
        let worst = ds.iter().zip(&dr).map(|(p, q)| p.distance(*q)).fold(0.0, f32::max);
        // Projecting the lower teeth's motion to a rigid one changes jawOpen's (slightly
        // non-rigid) template offsets by 0.23 mm; everything else stays within µm.
        assert!(worst < 0.03, "{}: secondary offsets differ by {} mm", s.name, 10.0 * worst);
    }
    for d in &a.drive.shapes {
        for (k, w) in d.own_weight.iter().enumerate() {
            // A region the shape does not move keeps the prior's 1 too.
            assert!((w - 1.0).abs() < 0.02, "{}: own weight {w} in region {k}", d.name);
        }
    }
}

#[test]
fn the_neutral_fit_reads_only_the_skin_and_recovers_a_sampled_identity() {
    let t = template();
    let skin = assembler().skin().end as usize;
    for seed in [3u64, 11] {
        let (_, mesh) = sample_identity(t, seed, 1.0);
        let truth = mesh.positions;
        // A scan whose secondary parts are garbage (far away and non-finite).
        let mut scan = truth.clone();
        for (k, p) in scan[skin..].iter_mut().enumerate() {
            *p = if k % 3 == 0 { Vec3::splat(f32::NAN) } else { *p + Vec3::new(5.0, -3.0, 2.0) };
        }
        let fit = assembler().fit_neutral(t, &scan).unwrap();
        let clean = assembler().fit_neutral(t, &truth).unwrap();
        assert_eq!(fit.positions[..skin], truth[..skin], "the skin is the scan's");
        assert!(fit.positions.iter().zip(&clean.positions).all(|(a, b)| a.distance(*b) < 1e-5), "secondary parts depend on the skin only");
        let eyeballs = 21451..24591;
        // Lashes turned up off a pupil (lashes.rs; seed 11's right eye) differ from the
        // identity's by the turn: lashes_turn_out_of_the_pupils_line_of_sight checks them.
        let turned: Vec<std::ops::Range<u32>> = fit.report.seat.eyes.iter().zip(["EyelashesLeft", "EyelashesRight"]).filter(|(e, _)| e.lash_lift.strands_turned > 0).map(|(_, n)| t.part(n).unwrap().vertices.clone()).collect();
        let err: Vec<f32> = (skin..truth.len())
            .filter(|i| !eyeballs.contains(i) && !turned.iter().any(|r| r.contains(&(*i as u32))))
            .map(|i| 10.0 * fit.positions[i].distance(truth[i]))
            .collect();
        let mean = err.iter().sum::<f32>() / err.len() as f32;
        let max = err.iter().copied().fold(0.0, f32::max);
        // The PCA identity is recovered from the skin; the teeth differ from the
        // identity's (slightly non-rigid) ones by well under a millimetre.
        assert!(mean < 0.2 && max < 1.5, "seed {seed}: secondary parts {mean:.3} mm mean, {max:.3} mm max from the identity's");
        // The eyeballs sit where the identity's do (they are not turned with them).
        for sclera in facerig_assembly::parts::SCLERA {
            let centre = |p: &[Vec3]| facerig_core::rig::fit_sphere(&sclera.clone().map(|i| p[i as usize]).collect::<Vec<_>>()).unwrap();
            let d = 10.0 * centre(&fit.positions).distance(centre(&truth));
            assert!(d < 0.3, "seed {seed}: eyeball centre {d:.3} mm from the identity's");
        }
        assert!(fit.report.skin_residual_rms_mm < 0.05);
        for b in &fit.report.bodies {
            assert!((0.8..1.25).contains(&b.scale), "{}: scale {}", b.name, b.scale);
        }
        // The eyeballs keep looking straight ahead (the eye joints turn them for gaze):
        // the iris centre lies in the same direction from the eyeball centre.
        let rest = &t.neutral.positions;
        for (eyeball, iris) in [(21451usize..23021, 22221usize..23021), (23021..24591, 23791..24591)] {
            let mean = |p: &[Vec3], r: std::ops::Range<usize>| r.clone().map(|i| p[i]).sum::<Vec3>() / r.len() as f32;
            let dir = |p: &[Vec3]| (mean(p, iris.clone()) - mean(p, eyeball.clone())).normalize();
            let angle = dir(&fit.positions).angle_between(dir(rest)).to_degrees();
            assert!(angle < 0.1, "seed {seed}: the eyeball turned by {angle}°");
        }
    }
}

#[test]
fn lashes_and_teeth_follow_the_face() {
    let t = template();
    let v = t.vertex_count();
    let names = t.blendshape_names();
    let blink = names.iter().position(|n| *n == "eyeBlink_L").unwrap();
    let jaw = names.iter().position(|n| *n == "jawOpen").unwrap();
    // Personalized shapes that move the face by half (blink) and 0.7 (jaw) of the
    // template's; their secondary parts must follow by the same amount.
    let mut shapes = t.blendshapes.clone();
    let skin = assembler().skin().end;
    for (k, f) in [(blink, 0.5f32), (jaw, 0.7)] {
        let s = &mut shapes[k];
        for (i, d) in s.indices.iter().zip(s.deltas.iter_mut()) {
            *d *= if *i < skin { f } else { 0.0 };
        }
    }
    let a = assembler().assemble(t, &t.neutral.positions, &shapes).unwrap();
    let lashes = t.part("EyelashesLeft").unwrap().vertices.clone();
    let (got, want) = (dense(&a.shapes[blink], v), dense(&t.blendshapes[blink], v));
    let ratio: Vec<f32> = lashes.clone().filter(|&i| want[i as usize].length() > 0.05).map(|i| got[i as usize].length() / want[i as usize].length()).collect();
    assert!(!ratio.is_empty());
    let mean = ratio.iter().sum::<f32>() / ratio.len() as f32;
    assert!((mean - 0.5).abs() < 0.03, "lashes follow a half blink by {mean}");
    let (got, want) = (dense(&a.shapes[jaw], v), dense(&t.blendshapes[jaw], v));
    let lower = facerig_assembly::parts::TEETH_LOWER;
    let ratio: f32 = lower.clone().map(|i| got[i as usize].length()).sum::<f32>() / lower.clone().map(|i| want[i as usize].length()).sum::<f32>();
    assert!((ratio - 0.7).abs() < 0.07, "lower teeth follow the jaw by {ratio}");
    // The lower teeth move rigidly: pairwise distances are kept.
    let (i, j) = (lower.start as usize, lower.end as usize - 1);
    let rest = &t.neutral.positions;
    let d0 = rest[i].distance(rest[j]);
    let d1 = (rest[i] + got[i]).distance(rest[j] + got[j]);
    assert!((d0 - d1).abs() < 1e-3, "{d0} vs {d1}");
    // Shapes that move no face vertex (pupil dilations) keep the template's own offsets.
    let pupil = names.iter().position(|n| *n == "PupilDilate_L").unwrap();
    assert_eq!(a.shapes[pupil].indices, t.blendshapes[pupil].indices);
}

#[test]
fn checks_hold_for_assembled_rigs_and_fail_for_unassembled_ones() {
    let t = template();
    let (checker, reference) = checker();
    let own = reference.compare(reference);
    assert!(own.assembly_pass, "the reference passes against itself: {:?}", own.failed);
    for seed in [1u64, 5, 7] {
        let (_, mesh) = sample_identity(t, seed, 1.0);
        // The subject as a scan whose secondary parts were never placed: the template's.
        let (scan, shapes) = unassembled(t, &mesh.positions, &t.blendshapes).unwrap();
        let a = assembler().assemble(t, &scan, &t.blendshapes).unwrap();
        let assembled = checker.measure(&a.neutral.positions, &a.shapes).compare(reference);
        assert!(assembled.assembly_pass, "seed {seed}: assembled rig fails {:?}", assembled.failed);
        let bad = checker.measure(&scan, &shapes).compare(reference);
        assert!(!bad.assembly_pass, "seed {seed}: the unassembled rig passes");
        assert!(!bad.lash_to_lid.pass, "seed {seed}: lashes left behind are not detected");
        assert!(bad.lash_to_lid.value_mm > assembled.lash_to_lid.value_mm + 0.3);
        assert_eq!(assembled.poses, 55 + 26);
    }
}

#[test]
fn a_blink_that_does_not_close_is_reported() {
    let t = template();
    let (checker, reference) = checker();
    let names = t.blendshape_names();
    let mut shapes = t.blendshapes.clone();
    for side in ["eyeBlink_L", "eyeBlink_R"] {
        let k = names.iter().position(|n| *n == side).unwrap();
        shapes[k].deltas.iter_mut().for_each(|d| *d *= 0.6);
    }
    let r = checker.measure(&t.neutral.positions, &shapes).compare(reference);
    assert!(!r.lid_gap_at_blink.pass && !r.lids_close, "a 60 % blink: gap {} mm", r.lid_gap_at_blink.value_mm);
    assert!(r.lid_gap_at_blink.value_mm > 2.0);
    assert!(r.assembly_pass, "the lid gap is the face's, not assembly's");
}

#[test]
fn bad_input_is_an_error_that_says_what() {
    let t = template();
    let a = assembler();
    let e = a.fit_neutral(t, &t.neutral.positions[..100]).unwrap_err().to_string();
    assert!(e.contains("100 vertices"), "{e}");
    let mut p = t.neutral.positions.clone();
    p[42] = Vec3::new(f32::NAN, 0.0, 0.0);
    let e = a.fit_neutral(t, &p).unwrap_err().to_string();
    assert!(e.contains("vertex 42"), "{e}");
    let mut shapes = t.blendshapes.clone();
    shapes.swap(0, 1);
    let fit = a.fit_neutral(t, &t.neutral.positions).unwrap();
    let e = a.drive(t, &fit, &shapes).unwrap_err().to_string();
    assert!(e.contains("expected"), "{e}");
    let e = a.drive(t, &fit, &shapes[..3]).unwrap_err().to_string();
    assert!(e.contains("3 blendshapes"), "{e}");
}

/// The blink closure shortens the slit a blink carried to another face leaves, touches
/// only the two blinks, and on the template's own face closes its 0.9 mm slit.
#[test]
fn blinks_close_on_sampled_faces_and_nothing_else_changes() {
    let t = template();
    let (checker, _) = checker();
    for seed in [2u64, 4] {
        let (_, mesh) = sample_identity(t, seed, 1.0);
        let mut shapes = t.blendshapes.clone();
        let before: Vec<f32> = [0, 1].map(|k| checker.blink_profile(&mesh.positions, &shapes, k, 41).into_iter().fold(0.0, f32::max)).to_vec();
        let closed = checker.close_blinks(&mesh.positions, &mut shapes);
        for (k, c) in closed.iter().enumerate() {
            assert!(c.gap_after_mm < 0.5, "seed {seed} {}: {} mm left (was {} mm)", c.shape, c.gap_after_mm, c.gap_before_mm);
            assert!(c.gap_after_mm <= c.gap_before_mm && before[k] >= 0.0);
            assert!(c.max_scale >= 1.0 && c.max_scale <= 6.0);
        }
        for (a, b) in shapes.iter().zip(&t.blendshapes) {
            if !a.name.starts_with("eyeBlink_") {
                assert_eq!(a, b, "{} changed", a.name);
            }
        }
    }
    let mut own = t.blendshapes.clone();
    let c = checker.close_blinks(&t.neutral.positions, &mut own);
    assert!(c.iter().all(|c| c.gap_before_mm > 0.5 && c.gap_after_mm < 0.5), "{c:?}");
}

/// The template's shapes with every delta of both blinks changed by `alter`.
fn with_blinks_altered(t: &Template, alter: impl Fn(&mut Vec3)) -> Vec<Blendshape> {
    let names = t.blendshape_names();
    let mut shapes = t.blendshapes.clone();
    for side in ["eyeBlink_L", "eyeBlink_R"] {
        let k = names.iter().position(|n| *n == side).unwrap();
        shapes[k].deltas.iter_mut().for_each(&alter);
    }
    shapes
}

/// A blink that also slides the lid sideways (the networks' blinks move the lid margin
/// by up to 4 mm in x) is corrected where its vertices end up: it closes.
#[test]
fn a_blink_that_slides_sideways_still_closes() {
    let t = template();
    let (checker, _) = checker();
    let (_, mesh) = sample_identity(t, 3, 1.0);
    let mut shapes = with_blinks_altered(t, |d| {
        *d *= 0.6;
        d.x += 0.4 * d.y; // the lid slides towards the nose as it comes down
    });
    let closed = checker.close_blinks(&mesh.positions, &mut shapes);
    for c in &closed {
        assert!(c.gap_before_mm > 2.0, "{}: the altered blink should leave the eye open ({} mm)", c.shape, c.gap_before_mm);
        assert!(c.gap_after_mm < 0.5, "{}: {} mm left (was {} mm)", c.shape, c.gap_after_mm, c.gap_before_mm);
    }
}

/// Adds to `shape` a pull of `cm` straight back on the lips in front of the front teeth
/// (Face and mouth lining: every vertex before the mouth socket's end within 6 mm of the
/// teeth's front, 2 cm of the midline and 3 mm of their height).
fn pull_front_lips_back(t: &Template, shape: &mut Blendshape, cm: f32) {
    let rest = &t.neutral.positions;
    let teeth = t.part("Teeth").unwrap().vertices.clone();
    let front = teeth.clone().map(|v| rest[v as usize].z).fold(f32::MIN, f32::max);
    let (lo, hi) = teeth.clone().map(|v| rest[v as usize].y).fold((f32::MAX, f32::MIN), |(a, b), y| (a.min(y), b.max(y)));
    let mut dense = shape.dense(t.vertex_count());
    for (v, d) in dense.iter_mut().enumerate().take(t.part("MouthSocket").unwrap().vertices.end as usize) {
        let p = rest[v];
        if p.z > front - 0.6 && p.x.abs() < 2.0 && p.y > lo - 0.3 && p.y < hi + 0.3 {
            d.z -= cm;
        }
    }
    let moved: Vec<u32> = (0..dense.len() as u32).filter(|&v| dense[v as usize] != Vec3::ZERO).collect();
    shape.deltas = moved.iter().map(|&v| dense[v as usize]).collect();
    shape.indices = moved;
}

/// Lips that a shape sinks onto the teeth are pushed off them, only in that shape; the
/// template's own rig (the allowance) is left exactly as it is.
#[test]
fn lips_sunk_into_the_teeth_are_pushed_off_them() {
    let t = template();
    let (checker, _) = checker();
    let rest = &t.neutral.positions;
    let allowed = checker.tooth_depths(rest, &t.blendshapes);
    let mut own = t.blendshapes.clone();
    assert!(checker.clear_teeth(rest, &mut own, &allowed).is_empty(), "the template's own lips were moved");
    assert_eq!(own, t.blendshapes);

    // mouthSmile_L with the lips pulled 2.5 mm back into the teeth.
    let k = t.blendshape_names().iter().position(|n| *n == "mouthSmile_L").unwrap();
    let mut shapes = t.blendshapes.clone();
    pull_front_lips_back(t, &mut shapes[k], 0.25);
    let sunk = shapes[k].clone();
    let fixed = checker.clear_teeth(rest, &mut shapes, &allowed);
    assert_eq!(fixed.len(), 1, "{fixed:?}");
    let f = &fixed[0];
    assert_eq!(f.shape, "mouthSmile_L");
    assert!(f.points_before > 50 && f.excess_before_mm > 1.0, "the sunk lips were not found: {f:?}");
    assert!(f.points_after * 10 < f.points_before && f.excess_after_mm < 0.5, "the lips were not pushed off: {f:?}");
    assert!(f.max_push_mm <= 3.0 + 1e-3, "{f:?}");
    for (i, (a, b)) in shapes.iter().zip(&t.blendshapes).enumerate() {
        if i != k {
            assert_eq!(a, b, "{} changed", a.name);
        }
    }
    assert_ne!(shapes[k], sunk);
}

/// A weak blink (a third of the template's, going back as it comes down) needs its lid
/// motion lengthened about three times; lengthened along the delta, the lid would cut
/// through the eyeball. It closes over the eyeball instead: the eyeball check holds at
/// the blink.
#[test]
fn a_weak_blink_closes_over_the_eyeball_not_through_it() {
    let t = template();
    let (checker, reference) = checker();
    let (_, mesh) = sample_identity(t, 4, 1.0);
    let mut shapes = with_blinks_altered(t, |d| {
        *d *= 0.3;
        d.z += 0.5 * d.y; // and back, towards the eyeball, as it comes down
    });
    let closed = checker.close_blinks(&mesh.positions, &mut shapes);
    for c in &closed {
        assert!(c.max_scale > 2.5 && c.gap_after_mm < 0.5, "{c:?}");
    }
    let m = checker.measure(&mesh.positions, &shapes);
    for (p, r) in m.poses.iter().zip(&reference.poses).filter(|(p, _)| p.name.starts_with("eyeBlink")) {
        assert!(
            p.eyeballs_lids_points <= r.eyeballs_lids_points + facerig_assembly::checks::EYE_EXTRA_POINTS
                && p.eyeballs_lids_max_mm <= r.eyeballs_lids_max_mm + facerig_assembly::checks::EYE_MARGIN_MM,
            "{}: {} eyeball points through the lid, {:.2} mm (reference {} points, {:.2} mm)",
            p.name, p.eyeballs_lids_points, p.eyeballs_lids_max_mm, r.eyeballs_lids_points, r.eyeballs_lids_max_mm
        );
    }
}

/// Teeth a shape carries farther than its lips (the jaw's offsets of `jawLeft` at 2.5×)
/// go through the lips however far they are pushed; the jaw's parts keep a share of the
/// motion that clears them, and nothing else changes.
#[test]
fn teeth_carried_past_the_lips_keep_a_share_of_the_jaw_motion() {
    let t = template();
    let (checker, _) = checker();
    let rest = &t.neutral.positions;
    let allowed = checker.tooth_depths(rest, &t.blendshapes);
    let k = t.blendshape_names().iter().position(|n| *n == "jawLeft").unwrap();
    let mut shapes = t.blendshapes.clone();
    let jaw = [t.part("Teeth").unwrap().vertices.clone(), t.part("GumsTongue").unwrap().vertices.clone()];
    let shape = &mut shapes[k];
    for (v, d) in shape.indices.iter().zip(shape.deltas.iter_mut()) {
        if jaw.iter().any(|r| r.contains(v)) {
            *d *= 2.5;
        }
    }
    let fixed = checker.clear_teeth(rest, &mut shapes, &allowed);
    let f = fixed.iter().find(|f| f.shape == "jawLeft").expect("jawLeft was not cleared");
    assert!(f.excess_before_mm > 1.0, "the teeth should go through the lips: {f:?}");
    assert!(f.teeth_motion < 1.0 && f.teeth_motion >= 0.3, "{f:?}");
    assert!(f.points_after == 0, "{f:?}");
    for (i, (a, b)) in shapes.iter().zip(&t.blendshapes).enumerate() {
        if i != k {
            assert_eq!(a, b, "{} changed", a.name);
        }
    }
}

/// Two shapes that each keep the lips clear of the teeth (both smiles pull the front lips
/// back 1.5 mm) sink them together, at the FACS combination that holds both
/// (`E04_AU6+AU12`). The combination's clearance pushes them off there, and neither
/// smile alone gets worse.
#[test]
fn lips_two_shapes_sink_together_are_pushed_off_at_their_combination() {
    let t = template();
    let (checker, reference) = checker();
    let rest = &t.neutral.positions;
    let allowed = checker.tooth_depths(rest, &t.blendshapes);
    let names = t.blendshape_names();
    let smiles: Vec<usize> = ["mouthSmile_L", "mouthSmile_R"].iter().map(|n| names.iter().position(|m| m == n).unwrap()).collect();
    let mut shapes = t.blendshapes.clone();
    for &k in &smiles {
        pull_front_lips_back(t, &mut shapes[k], 0.15);
    }
    checker.clear_teeth(rest, &mut shapes, &allowed);
    let pose = |m: &Measures, name: &str| m.poses.iter().find(|p| p.name == name).unwrap().clone();
    let before = checker.measure(rest, &shapes);
    let fixed = checker.clear_combinations(rest, &mut shapes, &allowed);
    let after = checker.measure(rest, &shapes);
    let f = fixed.iter().find(|f| f.shape == "E04_AU6+AU12").expect("the combination was not found");
    assert!(f.points_before > 20 && f.into.as_deref().is_some_and(|s| s.starts_with("mouthSmile")), "{f:?}");
    assert!(f.points_after * 10 < f.points_before, "{f:?}");
    let (b, a, r) = (pose(&before, "E04_AU6+AU12"), pose(&after, "E04_AU6+AU12"), pose(reference, "E04_AU6+AU12"));
    // Back to the template's own contacts at that combination (the allowance).
    assert!(b.teeth_lips_points > r.teeth_lips_points + 50, "{b:?} vs {r:?}");
    assert!(a.teeth_lips_points <= r.teeth_lips_points + 10, "{a:?} vs {r:?}");
    for &k in &smiles {
        let (b, a) = (pose(&before, names[k]), pose(&after, names[k]));
        assert!(a.teeth_lips_points <= b.teeth_lips_points + 2 && a.teeth_lips_max_mm <= b.teeth_lips_max_mm + 0.05, "{}: {a:?} vs {b:?}", names[k]);
    }
}

/// The front-view centre of eye `k`'s pupil: the iris vertices of its pupil's rim (UV
/// radius < 0.12 about the iris disc's centre, in front of the eyeball).
fn pupil_centre(t: &Template, p: &[Vec3], k: usize) -> glam::Vec2 {
    let part = t.part(["EyeballLeft", "EyeballRight"][k]).unwrap();
    let sclera = facerig_assembly::parts::SCLERA[k].clone();
    let z = sclera.clone().map(|i| p[i as usize].z).sum::<f32>() / sclera.len() as f32;
    let mut rim = std::collections::BTreeSet::new();
    for f in part.faces.start as usize..part.faces.end as usize {
        for (&v, &u) in t.neutral.faces.face(f).iter().zip(t.neutral.faces.face_uvs(f)) {
            if !sclera.contains(&v) && t.neutral.uvs[u as usize].distance(glam::Vec2::splat(0.5)) < 0.12 && p[v as usize].z > z {
                rim.insert(v);
            }
        }
    }
    rim.iter().map(|&v| p[v as usize].truncate()).sum::<glam::Vec2>() / rim.len() as f32
}

#[test]
fn lashes_turn_out_of_the_pupils_line_of_sight() {
    let t = template();
    // The default rig's identity (`generate --seed 7`): the PCA pitches its eyes down by
    // 4.4° / 5.9° with the lids; set straight, the pupils come up under lids that rest
    // 2.0 / 1.45 mm above their centres, and the template's drooping lashes hung across
    // them (a lash vertex 0.59 / 0.76 mm from the pupil's centre, seen from the front).
    let (_, mesh) = sample_identity(t, 7, 1.0);
    let fit = assembler().fit_neutral(t, &mesh.positions).unwrap();
    for (k, (eye, lashes)) in fit.report.seat.eyes.iter().zip(["EyelashesLeft", "EyelashesRight"]).enumerate() {
        let l = &eye.lash_lift;
        assert!(l.closest_before_mm < 0.8 && l.strands_turned > 0, "eye {k}: {l:?}");
        assert!(l.largest_turn_deg < 30.0, "eye {k}: {l:?}");
        // No lash vertex in front of the pupil's opening now (measured here, not taken
        // from the report): 1.3 mm, the hole in the iris mesh.
        let c = pupil_centre(t, &fit.positions, k);
        let p = &fit.positions;
        let near = t.part(lashes).unwrap().vertices.clone().map(|v| p[v as usize].truncate().distance(c)).fold(f32::INFINITY, f32::min);
        assert!(10.0 * near > 1.3, "eye {k}: a lash vertex {:.2} mm from the pupil's centre", 10.0 * near);
    }
    // The template's lashes clear its pupils (2.8 mm): left as they are.
    let a = assembler().fit_neutral(t, &t.neutral.positions).unwrap();
    assert!(a.report.seat.eyes.iter().all(|e| e.lash_lift.strands_turned == 0));
}
