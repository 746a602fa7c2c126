//! Apple ARKit's 52 face blendshapes (`ARFaceAnchor.BlendShapeLocation`, the names Live
//! Link Face and most face-capture tools send) and the ICT-FaceKit template's 55 shapes.
//!
//! ICT names its 53 expression shapes after ARKit's, with `_L` / `_R` for the sides where
//! ARKit writes `Left` / `Right`; both mean the subject's own side (ICT's `_L` shapes move
//! the face at +x, the subject's left, as ARKit's `…Left` move the user's left). So:
//!
//! - **49 one to one**: `eyeBlink_L` ↔ `eyeBlinkLeft`, `jawOpen` ↔ `jawOpen`, …;
//! - **2 merged**: ARKit has one `browInnerUp` and one `cheekPuff`, ICT a left and a right
//!   of each: the ARKit shape is the sum of the two (its weight drives both);
//! - **left out of ARKit**: `PupilDilate_L`, `PupilDilate_R` (ARKit has no pupils; an
//!   ARKit-named rig keeps them under their ICT names);
//! - **no ICT shape**: `tongueOut` (the template's tongue has no shape; an ARKit weight for
//!   it is accepted and moves nothing).
//!
//! The table is [`TABLE`]; `rust/python/python/facerig/arkit.json` is the same table for
//! the Python side (the Blender add-on), checked equal by a test here.

use crate::rig::Rig;
use std::collections::BTreeMap;

/// ARKit's 52 blendshape names, in Apple's documentation order.
pub const ARKIT_NAMES: [&str; 52] = [
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft", "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight",
    "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft",
    "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft",
    "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff",
    "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
];

/// How one ICT shape maps to ARKit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mapping {
    /// The ARKit shape of the same motion.
    OneToOne(&'static str),
    /// Half of an ARKit shape that ICT splits into left and right.
    Merged(&'static str),
    /// Not an ARKit shape.
    LeftOut,
}

/// The ARKit name of an ICT shape name (`None` for the pupils and unknown names).
pub fn mapping(ict: &str) -> Option<Mapping> {
    TABLE.iter().find(|(n, _)| *n == ict).map(|&(_, m)| m)
}

/// Every ICT shape (the template's 55, project order) and what it is in ARKit.
pub const TABLE: [(&str, Mapping); 55] = {
    use Mapping::{LeftOut, Merged, OneToOne};
    [
        ("browDown_L", OneToOne("browDownLeft")),
        ("browDown_R", OneToOne("browDownRight")),
        ("browInnerUp_L", Merged("browInnerUp")),
        ("browInnerUp_R", Merged("browInnerUp")),
        ("browOuterUp_L", OneToOne("browOuterUpLeft")),
        ("browOuterUp_R", OneToOne("browOuterUpRight")),
        ("cheekPuff_L", Merged("cheekPuff")),
        ("cheekPuff_R", Merged("cheekPuff")),
        ("cheekSquint_L", OneToOne("cheekSquintLeft")),
        ("cheekSquint_R", OneToOne("cheekSquintRight")),
        ("eyeBlink_L", OneToOne("eyeBlinkLeft")),
        ("eyeBlink_R", OneToOne("eyeBlinkRight")),
        ("eyeLookDown_L", OneToOne("eyeLookDownLeft")),
        ("eyeLookDown_R", OneToOne("eyeLookDownRight")),
        ("eyeLookIn_L", OneToOne("eyeLookInLeft")),
        ("eyeLookIn_R", OneToOne("eyeLookInRight")),
        ("eyeLookOut_L", OneToOne("eyeLookOutLeft")),
        ("eyeLookOut_R", OneToOne("eyeLookOutRight")),
        ("eyeLookUp_L", OneToOne("eyeLookUpLeft")),
        ("eyeLookUp_R", OneToOne("eyeLookUpRight")),
        ("eyeSquint_L", OneToOne("eyeSquintLeft")),
        ("eyeSquint_R", OneToOne("eyeSquintRight")),
        ("eyeWide_L", OneToOne("eyeWideLeft")),
        ("eyeWide_R", OneToOne("eyeWideRight")),
        ("jawForward", OneToOne("jawForward")),
        ("jawLeft", OneToOne("jawLeft")),
        ("jawOpen", OneToOne("jawOpen")),
        ("jawRight", OneToOne("jawRight")),
        ("mouthClose", OneToOne("mouthClose")),
        ("mouthDimple_L", OneToOne("mouthDimpleLeft")),
        ("mouthDimple_R", OneToOne("mouthDimpleRight")),
        ("mouthFrown_L", OneToOne("mouthFrownLeft")),
        ("mouthFrown_R", OneToOne("mouthFrownRight")),
        ("mouthFunnel", OneToOne("mouthFunnel")),
        ("mouthLeft", OneToOne("mouthLeft")),
        ("mouthLowerDown_L", OneToOne("mouthLowerDownLeft")),
        ("mouthLowerDown_R", OneToOne("mouthLowerDownRight")),
        ("mouthPress_L", OneToOne("mouthPressLeft")),
        ("mouthPress_R", OneToOne("mouthPressRight")),
        ("mouthPucker", OneToOne("mouthPucker")),
        ("mouthRight", OneToOne("mouthRight")),
        ("mouthRollLower", OneToOne("mouthRollLower")),
        ("mouthRollUpper", OneToOne("mouthRollUpper")),
        ("mouthShrugLower", OneToOne("mouthShrugLower")),
        ("mouthShrugUpper", OneToOne("mouthShrugUpper")),
        ("mouthSmile_L", OneToOne("mouthSmileLeft")),
        ("mouthSmile_R", OneToOne("mouthSmileRight")),
        ("mouthStretch_L", OneToOne("mouthStretchLeft")),
        ("mouthStretch_R", OneToOne("mouthStretchRight")),
        ("mouthUpperUp_L", OneToOne("mouthUpperUpLeft")),
        ("mouthUpperUp_R", OneToOne("mouthUpperUpRight")),
        ("noseSneer_L", OneToOne("noseSneerLeft")),
        ("noseSneer_R", OneToOne("noseSneerRight")),
        ("PupilDilate_L", LeftOut),
        ("PupilDilate_R", LeftOut),
    ]
};

/// The name a shape gets in an ARKit-named rig: its ARKit name, or its own for the
/// shapes ARKit does not have.
pub fn arkit_name(ict: &str) -> &str {
    match mapping(ict) {
        Some(Mapping::OneToOne(a) | Mapping::Merged(a)) => a,
        _ => ict,
    }
}

/// The ICT shapes an ARKit name drives (two for a merged shape, none for `tongueOut`);
/// `None` if it is not an ARKit name.
pub fn ict_shapes(arkit: &str) -> Option<Vec<&'static str>> {
    if !ARKIT_NAMES.contains(&arkit) {
        return None;
    }
    Some(
        TABLE
            .iter()
            .filter(|(_, m)| matches!(m, Mapping::OneToOne(a) | Mapping::Merged(a) if *a == arkit))
            .map(|&(n, _)| n)
            .collect(),
    )
}

/// A weight per shape of `names` (the rig's ICT shape names) from `{name: weight}` where a
/// name is an ICT shape name, a shape's ARKit name (a merged one sets both of its ICT
/// shapes), or an ARKit name with no ICT shape (`tongueOut`: ignored). An unknown name, or
/// two names that set the same shape, is an error.
pub fn weights_by_name<'a>(names: &[String], weights: impl IntoIterator<Item = (&'a str, f32)>) -> Result<Vec<f32>, String> {
    let mut out = vec![0.0; names.len()];
    let mut set_by: Vec<Option<&str>> = vec![None; names.len()];
    for (name, w) in weights {
        let targets: Vec<usize> = match names.iter().position(|n| n == name) {
            Some(i) => vec![i],
            None => match ict_shapes(name) {
                Some(ict) => ict.iter().filter_map(|s| names.iter().position(|n| n == s)).collect(),
                None => {
                    return Err(format!("no blendshape {name} (neither one of the rig's shapes nor an ARKit name)"));
                }
            },
        };
        for i in targets {
            if let Some(other) = set_by[i] {
                return Err(format!("{name} and {other} both set {}", names[i]));
            }
            set_by[i] = Some(name);
            out[i] = w;
        }
    }
    Ok(out)
}

/// The rig with ARKit shape names: one-to-one shapes renamed, each merged pair one shape
/// (per mesh, the union of the two point sets with the offsets summed), the pupils kept
/// under their ICT names; the FACS tour re-made over the new shapes, the dynamic skin's
/// influence channels renamed (a merged shape drives both of its halves' channels). The
/// shapes are in the order of their first ICT shape.
pub fn rename_rig(rig: &Rig) -> Rig {
    let mut new_names: Vec<String> = Vec::new();
    let mut index_of: Vec<usize> = Vec::with_capacity(rig.blendshape_names.len());
    for n in &rig.blendshape_names {
        let a = arkit_name(n).to_owned();
        let k = match new_names.iter().position(|x| *x == a) {
            Some(k) => k,
            None => {
                new_names.push(a);
                new_names.len() - 1
            }
        };
        index_of.push(k);
    }
    let mut out = rig.clone();
    for mesh in &mut out.meshes {
        let mut merged: BTreeMap<usize, BTreeMap<u32, glam::Vec3>> = BTreeMap::new();
        for s in &mesh.shapes {
            let slot = merged.entry(index_of[s.blendshape]).or_default();
            for (&i, &d) in s.point_indices.iter().zip(&s.offsets) {
                *slot.entry(i).or_insert(glam::Vec3::ZERO) += d;
            }
        }
        mesh.shapes = merged
            .into_iter()
            .map(|(blendshape, points)| crate::rig::MeshShape {
                blendshape,
                point_indices: points.keys().copied().collect(),
                offsets: points.values().copied().collect(),
            })
            .collect();
    }
    for m in &mut out.materials {
        if let Some(d) = &mut m.dynamic {
            for t in &mut d.influence {
                for s in t.shapes.iter_mut().flatten() {
                    *s = arkit_name(s).to_owned();
                }
            }
        }
    }
    out.animation = crate::rig::facs_tour(&new_names, &out.skeleton);
    out.blendshape_names = new_names;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_covers_arkit_and_ict() {
        let mapped: std::collections::BTreeSet<&str> =
            TABLE.iter().filter_map(|(_, m)| match m { Mapping::OneToOne(a) | Mapping::Merged(a) => Some(*a), Mapping::LeftOut => None }).collect();
        assert_eq!(mapped.len(), 51);
        for a in &mapped {
            assert!(ARKIT_NAMES.contains(a), "{a}");
        }
        let missing: Vec<_> = ARKIT_NAMES.iter().filter(|a| !mapped.contains(*a)).collect();
        assert_eq!(missing, [&"tongueOut"]);
        assert_eq!(TABLE.iter().filter(|(_, m)| matches!(m, Mapping::OneToOne(_))).count(), 49);
        assert_eq!(TABLE.iter().filter(|(_, m)| matches!(m, Mapping::Merged(_))).count(), 4);
        // ICT's `_L`/`_R` are ARKit's `Left`/`Right`, nothing else changes.
        for (ict, m) in TABLE {
            if let Mapping::OneToOne(a) = m {
                let want = ict.replace("_L", "Left").replace("_R", "Right");
                assert_eq!(a, want);
            }
        }
        assert_eq!(ict_shapes("browInnerUp").unwrap(), ["browInnerUp_L", "browInnerUp_R"]);
        assert_eq!(ict_shapes("tongueOut").unwrap(), Vec::<&str>::new());
        assert!(ict_shapes("eyeBlink_L").is_none());
    }

    #[test]
    fn the_python_table_is_this_one() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../python/python/facerig/arkit.json");
        let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert_eq!(doc["arkit"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect::<Vec<_>>(), ARKIT_NAMES);
        let rows = doc["ict"].as_array().unwrap();
        assert_eq!(rows.len(), TABLE.len());
        for (row, (ict, m)) in rows.iter().zip(TABLE) {
            assert_eq!(row[0].as_str().unwrap(), ict);
            let (kind, name) = match m {
                Mapping::OneToOne(a) => ("one-to-one", Some(a)),
                Mapping::Merged(a) => ("merged", Some(a)),
                Mapping::LeftOut => ("left-out", None),
            };
            assert_eq!(row[1].as_str().unwrap(), kind, "{ict}");
            assert_eq!(row[2].as_str(), name, "{ict}");
        }
    }

    #[test]
    fn weights_by_either_name() {
        let names: Vec<String> = TABLE.iter().map(|(n, _)| n.to_string()).collect();
        let w = weights_by_name(&names, [("jawOpen", 0.5), ("eyeBlinkLeft", 1.0), ("browInnerUp", 0.25), ("tongueOut", 1.0)]).unwrap();
        let at = |n: &str| w[names.iter().position(|x| x == n).unwrap()];
        assert_eq!((at("jawOpen"), at("eyeBlink_L"), at("browInnerUp_L"), at("browInnerUp_R")), (0.5, 1.0, 0.25, 0.25));
        assert_eq!(w.iter().filter(|&&x| x != 0.0).count(), 4);
        assert!(weights_by_name(&names, [("eyeBlink_L", 1.0), ("eyeBlinkLeft", 1.0)]).unwrap_err().contains("both set"));
        assert!(weights_by_name(&names, [("smile", 1.0)]).unwrap_err().contains("no blendshape smile"));
    }
}
