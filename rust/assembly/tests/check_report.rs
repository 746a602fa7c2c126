//! What a failed check reports: the worst failing pose with its own value and the
//! template's value at that pose, not the largest value of any pose beside the largest
//! reference of any other (fran's `mouthPress_L` read "4.93 mm (template reference 5.00
//! mm)": both were `mouthRollLower`'s, a pose that passed).

use facerig_assembly::checks::PoseMeasure;
use facerig_assembly::Measures;

fn pose(name: &str, teeth_mm: f32, teeth_points: usize, lash_mm: f32) -> PoseMeasure {
    PoseMeasure {
        name: name.into(),
        teeth_lips_max_mm: teeth_mm,
        teeth_lips_points: teeth_points,
        eyeballs_lids_max_mm: 0.0,
        eyeballs_lids_points: 0,
        lash_lid_max_mm: lash_mm,
        lash_lid_mean_mm: 0.1,
    }
}

fn measures(poses: Vec<PoseMeasure>) -> Measures {
    Measures { poses, lid_gap_mm: [0.0, 0.0], lid_eyeball_mm: [-1.0, -1.0] }
}

#[test]
fn a_failed_check_names_the_failing_pose_with_its_own_numbers() {
    // mouthRollLower: deep in both, within the margin; mouthPress_L: clear in the
    // template, 4.5 mm in the subject (past the 2.5 mm margin); jawOpen: the largest excess
    // in points alone would not be the worst by depth.
    let reference = measures(vec![pose("neutral", 0.0, 0, 1.0), pose("mouthRollLower", 5.0, 282, 1.2), pose("mouthPress_L", 0.0, 0, 0.9), pose("jawOpen", 1.0, 10, 0.9)]);
    let subject = measures(vec![pose("neutral", 0.0, 0, 1.0), pose("mouthRollLower", 4.93, 276, 1.2), pose("mouthPress_L", 4.51, 1, 1.45), pose("jawOpen", 1.2, 12, 0.95)]);
    let r = subject.compare(&reference);
    let t = &r.teeth_through_lips;
    assert!(!t.pass);
    assert_eq!(t.failing_poses, ["mouthPress_L"]);
    assert_eq!(t.worst_pose, "mouthPress_L");
    assert_eq!((t.worst_pose_mm, t.worst_pose_reference_mm), (4.51, 0.0));
    assert_eq!((t.worst_pose_points, t.worst_pose_reference_points), (Some(1), Some(0)));
    // The largest over all poses stay what they were: the summary's value and reference.
    assert_eq!((t.value_mm, t.reference_mm), (4.93, 5.0));
    let l = &r.lash_to_lid;
    assert_eq!(l.failing_poses, ["mouthPress_L"]);
    assert_eq!((l.worst_pose.as_str(), l.worst_pose_mm, l.worst_pose_reference_mm), ("mouthPress_L", 1.45, 0.9));
    assert_eq!(r.failed, ["teeth_through_lips", "lash_to_lid"]);
    // A pose failing on points alone is named when no pose fails on depth.
    let subject = measures(vec![pose("neutral", 0.0, 0, 1.0), pose("mouthRollLower", 4.9, 300, 1.2), pose("mouthPress_L", 0.0, 0, 0.9), pose("jawOpen", 2.0, 400, 0.9)]);
    let t = subject.compare(&reference).teeth_through_lips;
    assert_eq!(t.failing_poses, ["jawOpen"]);
    assert_eq!((t.worst_pose.as_str(), t.worst_pose_points), ("jawOpen", Some(400)));
}
