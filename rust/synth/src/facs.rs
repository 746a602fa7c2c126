//! The FACS expression set: 26 expressions built from ICT-FaceKit's action-unit table
//! (docs/design.md#facs-action-units), each a 0/1 labelling of the 55 blendshapes. Upper- and lower-face action
//! units are paired so one scan's motions overlap little; non-AU shapes (`mouthClose`,
//! `mouthLeft/Right`, the pupil dilations) and single-side expressions complete the
//! coverage. The 20-expression subset drops the redundant single-side ones and the lone
//! jaw opening, and still labels every blendshape.

/// Action unit → template shapes (docs/design.md#facs-action-units).
pub const ACTION_UNITS: &[(&str, &[&str])] = &[
    ("AU1", &["browInnerUp_L", "browInnerUp_R"]),
    ("AU2", &["browOuterUp_L", "browOuterUp_R"]),
    ("AU2L", &["browOuterUp_L"]),
    ("AU4", &["browDown_L", "browDown_R"]),
    ("AU5", &["eyeWide_L", "eyeWide_R"]),
    ("AU6", &["cheekSquint_L", "cheekSquint_R"]),
    ("AU7", &["eyeSquint_L", "eyeSquint_R"]),
    ("AU9", &["noseSneer_L", "noseSneer_R"]),
    ("AU10", &["mouthShrugUpper"]),
    ("AU11", &["mouthUpperUp_L", "mouthUpperUp_R"]),
    ("AU12", &["mouthSmile_L", "mouthSmile_R"]),
    ("AU12L", &["mouthSmile_L"]),
    ("AU12R", &["mouthSmile_R"]),
    ("AU14", &["mouthDimple_L", "mouthDimple_R"]),
    ("AU15", &["mouthFrown_L", "mouthFrown_R"]),
    ("AU16", &["mouthLowerDown_L", "mouthLowerDown_R"]),
    ("AU17", &["mouthShrugLower"]),
    ("AU18", &["mouthPucker"]),
    ("AU20", &["mouthStretch_L", "mouthStretch_R"]),
    ("AU22", &["mouthFunnel"]),
    ("AU24", &["mouthPress_L", "mouthPress_R"]),
    ("AU27", &["jawOpen"]),
    ("AU28", &["mouthRollLower", "mouthRollUpper"]),
    ("AU29", &["jawForward"]),
    ("AU30L", &["jawLeft"]),
    ("AU30R", &["jawRight"]),
    ("AU33", &["cheekPuff_L", "cheekPuff_R"]),
    ("AU45", &["eyeBlink_L", "eyeBlink_R"]),
    ("AU45L", &["eyeBlink_L"]),
    ("AU45R", &["eyeBlink_R"]),
    ("AU61", &["eyeLookOut_L", "eyeLookIn_R"]),
    ("AU62", &["eyeLookOut_R", "eyeLookIn_L"]),
    ("AU63", &["eyeLookUp_L", "eyeLookUp_R"]),
    ("AU64", &["eyeLookDown_L", "eyeLookDown_R"]),
    // Not action units, named after their shapes.
    ("mouthClose", &["mouthClose"]),
    ("mouthLeft", &["mouthLeft"]),
    ("mouthRight", &["mouthRight"]),
    ("pupilDilate", &["PupilDilate_L", "PupilDilate_R"]),
];

/// The 26 expressions, by their action units.
pub const FACS_26: [&[&str]; 26] = [
    &["AU1", "AU2"],
    &["AU4", "AU20"],
    &["AU5", "AU22"],
    &["AU6", "AU12"],
    &["AU7", "AU15"],
    &["AU9", "AU17"],
    &["AU10", "AU45"],
    &["AU11", "AU63"],
    &["AU14", "AU64"],
    &["AU16", "AU61"],
    &["AU24", "AU62"],
    &["AU27"],
    &["AU28"],
    &["AU18"],
    &["AU29"],
    &["AU30L"],
    &["AU30R"],
    &["AU33"],
    &["AU27", "mouthClose"],
    &["mouthLeft", "pupilDilate"],
    &["mouthRight"],
    &["AU12L"],
    &["AU12R"],
    &["AU45L"],
    &["AU45R"],
    &["AU2L"],
];

/// 1-based indices (E01 …) of FACS_26 that form the 20-expression set.
pub const FACS_20: [usize; 20] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 14, 15, 16, 17, 18, 19, 20, 21];

pub const SET_26: &str = "facs26";
pub const SET_20: &str = "facs20";

/// `E05_AU7+AU15`.
pub fn expression_name(index: usize, aus: &[&str]) -> String {
    format!("E{:02}_{}", index + 1, aus.join("+"))
}

/// The shapes an action unit (or named shape group) turns on.
pub fn shapes_of(au: &str) -> &'static [&'static str] {
    ACTION_UNITS.iter().find(|(name, _)| *name == au).map(|(_, s)| *s).unwrap_or_else(|| panic!("unknown action unit {au}"))
}

/// The 26 expression definitions against a blendshape order.
pub fn expressions(blendshape_names: &[&str]) -> Vec<facerig_core::dataset::ExpressionDef> {
    FACS_26
        .iter()
        .enumerate()
        .map(|(i, aus)| {
            let mut labels = vec![0u8; blendshape_names.len()];
            for au in aus.iter() {
                for shape in shapes_of(au) {
                    let k = blendshape_names.iter().position(|n| n == shape).unwrap_or_else(|| panic!("no blendshape {shape}"));
                    labels[k] = 1;
                }
            }
            facerig_core::dataset::ExpressionDef {
                name: expression_name(i, aus),
                aus: aus.iter().map(|s| s.to_string()).collect(),
                labels,
            }
        })
        .collect()
}
