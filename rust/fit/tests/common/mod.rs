//! Shared test data: the template (loaded once) and synthetic subjects with
//! personalized shapes that differ from the template, FACS-labelled scans and their
//! true weights.
#![allow(dead_code)]

use facerig_core::{LoadOptions, Silent, Template};
use facerig_fit::Transfer;
use glam::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::OnceLock;

pub fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

/// FACS expressions (docs/design.md#facs-action-units, plus single-side and combination ones) as
/// shape indices.
pub fn facs_expressions(t: &Template) -> Vec<(String, Vec<usize>)> {
    let lr = |s: &str| vec![format!("{s}_L"), format!("{s}_R")];
    let one = |s: &str| vec![s.to_string()];
    let list: Vec<(&str, Vec<String>)> = vec![
        ("AU1", lr("browInnerUp")),
        ("AU2", lr("browOuterUp")),
        ("AU4", lr("browDown")),
        ("AU5", lr("eyeWide")),
        ("AU6", lr("cheekSquint")),
        ("AU7", lr("eyeSquint")),
        ("AU9", lr("noseSneer")),
        ("AU10", one("mouthShrugUpper")),
        ("AU11", lr("mouthUpperUp")),
        ("AU12", lr("mouthSmile")),
        ("AU14", lr("mouthDimple")),
        ("AU15", lr("mouthFrown")),
        ("AU16", lr("mouthLowerDown")),
        ("AU17", one("mouthShrugLower")),
        ("AU18", one("mouthPucker")),
        ("AU20", lr("mouthStretch")),
        ("AU22", one("mouthFunnel")),
        ("AU24", lr("mouthPress")),
        ("AU27", one("jawOpen")),
        ("AU28", vec!["mouthRollLower".into(), "mouthRollUpper".into()]),
        ("AU29", one("jawForward")),
        ("AU30L", one("jawLeft")),
        ("AU30R", one("jawRight")),
        ("AU33", lr("cheekPuff")),
        ("AU45", lr("eyeBlink")),
        ("AU61", vec!["eyeLookOut_L".into(), "eyeLookIn_R".into()]),
        ("AU62", vec!["eyeLookOut_R".into(), "eyeLookIn_L".into()]),
        ("AU63", lr("eyeLookUp")),
        ("AU64", lr("eyeLookDown")),
        ("AU27+mouthClose", vec!["jawOpen".into(), "mouthClose".into()]),
        ("mouthLeft", one("mouthLeft")),
        ("mouthRight", one("mouthRight")),
        ("AU12L", one("mouthSmile_L")),
        ("AU4R", one("browDown_R")),
        ("AU45L", one("eyeBlink_L")),
        ("AU1+2", [lr("browInnerUp"), lr("browOuterUp")].concat()),
        ("AU6+12", [lr("cheekSquint"), lr("mouthSmile")].concat()),
    ];
    let names = t.blendshape_names();
    list.into_iter()
        .map(|(name, shapes)| {
            let idx = shapes
                .iter()
                .map(|s| names.iter().position(|n| n == s).unwrap_or_else(|| panic!("no template shape {s}")))
                .collect();
            (name.to_string(), idx)
        })
        .collect()
}

/// A synthetic subject: a sampled identity, "true" personalized shapes (the transferred
/// template shapes with a per-shape amplitude, a smooth spatial modulation and a small
/// rotation of the delta direction), and scans of the given expressions with true
/// weights below the 0/1 labels and a small rigid misalignment.
pub struct Subject {
    pub neutral: Vec<Vec3>,
    pub truth: Vec<Vec<Vec3>>,
    pub scans: Vec<Vec<Vec3>>,
    pub labels: Vec<Vec<f32>>,
    pub true_weights: Vec<Vec<f32>>,
}

pub fn rotation(rng: &mut ChaCha8Rng, max_degrees: f32) -> Mat3 {
    let axis = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
    Mat3::from_axis_angle(axis, rng.random_range(-max_degrees..max_degrees).to_radians())
}

pub fn subject(t: &Template, seed: u64, expressions: &[Vec<usize>]) -> Subject {
    let (_, mesh) = facerig_core::identity::sample_identity(t, seed, 1.0);
    let neutral = mesh.positions;
    let transfer = Transfer::for_template(t, &neutral).unwrap();
    let dt = transfer.transfer_shapes(&t.blendshapes);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let truth: Vec<Vec<Vec3>> = dt
        .into_iter()
        .map(|d| {
            let amp: f32 = rng.random_range(0.8..1.25);
            let rot = rotation(&mut rng, 12.0);
            let dir = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize()
                * (std::f32::consts::TAU / 8.0);
            let phase: f32 = rng.random_range(0.0..std::f32::consts::TAU);
            d.iter()
                .zip(&neutral)
                .map(|(&x, &p)| amp * (1.0 + 0.25 * (dir.dot(p) + phase).sin()) * (rot * x))
                .collect()
        })
        .collect();
    let n = truth.len();
    let mut scans = Vec::new();
    let mut labels = Vec::new();
    let mut true_weights = Vec::new();
    for e in expressions {
        let mut l = vec![0.0f32; n];
        let mut w = vec![0.0f32; n];
        for &i in e {
            l[i] = 1.0;
            w[i] = rng.random_range(0.7..1.0);
        }
        let mut p = neutral.clone();
        for (i, &wi) in w.iter().enumerate() {
            if wi != 0.0 {
                p.iter_mut().zip(&truth[i]).for_each(|(q, d)| *q += wi * *d);
            }
        }
        let r = rotation(&mut rng, 3.0);
        let shift = Vec3::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
        scans.push(p.iter().map(|&q| r * q + shift).collect());
        labels.push(l);
        true_weights.push(w);
    }
    Subject { neutral, truth, scans, labels, true_weights }
}
