//! An ARKit-named rig (docs/arkit.md) on the real template: `rename_rig` and the writer's
//! `ShapeNames::Arkit`.

use facerig_core::arkit::{rename_rig, weights_by_name, ARKIT_NAMES};
use facerig_core::identity::sample_identity;
use facerig_core::rig::Rig;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_usd_writer::{build_stage_with, LayerInfo, ShapeNames, WriteOptions};

fn rig() -> Rig {
    let t = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
    let (_, neutral) = sample_identity(&t, 11, 1.0);
    Rig::build(&t, &neutral.positions, &t.blendshapes, "template").unwrap()
}

#[test]
fn an_arkit_rig_poses_as_the_ict_rig() {
    let ict = rig();
    let ark = rename_rig(&ict);
    assert_eq!(ark.blendshape_names.len(), 53);
    let arkit_named: Vec<&String> = ark.blendshape_names.iter().filter(|n| ARKIT_NAMES.contains(&n.as_str())).collect();
    assert_eq!(arkit_named.len(), 51);
    assert!(ark.blendshape_names.iter().any(|n| n == "browInnerUp") && ark.blendshape_names.iter().any(|n| n == "PupilDilate_L"));
    assert_eq!(ark.animation.weights[0].len(), 53);
    assert_eq!(ark.animation.times.len(), 2 * 53 + 1);

    // Weights by ARKit names on the ARKit rig = the same weights by ARKit names mapped onto
    // the ICT rig (a merged weight sets both halves).
    let mut state = 12345u32;
    let mut rand = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (state >> 8) as f32 / (1u32 << 24) as f32
    };
    for _ in 0..4 {
        let pairs: Vec<(&str, f32)> = ARKIT_NAMES.iter().map(|&n| (n, rand())).collect();
        let on_ark = weights_by_name(&ark.blendshape_names, pairs.iter().copied()).unwrap();
        let on_ict = weights_by_name(&ict.blendshape_names, pairs.iter().copied()).unwrap();
        let (a, b) = (ark.evaluate(&on_ark), ict.evaluate(&on_ict));
        let worst = a.iter().flatten().zip(b.iter().flatten()).map(|(p, q)| (*p - *q).abs().max_element()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{worst} cm");
    }
    // Each merged shape's offsets are the sum of its halves', point by point.
    let face = |r: &Rig| r.meshes.iter().position(|m| m.name == "Face").unwrap();
    let (fa, fi) = (&ark.meshes[face(&ark)], &ict.meshes[face(&ict)]);
    let k = ark.blendshape_names.iter().position(|n| n == "cheekPuff").unwrap();
    let s = fa.shapes.iter().find(|s| s.blendshape == k).unwrap();
    let halves: Vec<_> = ["cheekPuff_L", "cheekPuff_R"]
        .iter()
        .map(|n| {
            let i = ict.blendshape_names.iter().position(|x| x == n).unwrap();
            fi.shapes.iter().find(|s| s.blendshape == i).unwrap()
        })
        .collect();
    let mut union: Vec<u32> = halves.iter().flat_map(|h| h.point_indices.iter().copied()).collect();
    union.sort_unstable();
    union.dedup();
    assert_eq!(s.point_indices, union);

    // The writer names everything by ARKit.
    let options = WriteOptions { shape_names: ShapeNames::Arkit, ..Default::default() };
    build_stage_with(&ict, &LayerInfo::default(), "rig.usda", &options).unwrap();
    assert_eq!("arkit".parse::<ShapeNames>().unwrap(), ShapeNames::Arkit);
    assert!("apple".parse::<ShapeNames>().is_err());
}
