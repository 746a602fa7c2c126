//! Scans of a subject: FACS performances (labels with jitter and unwanted activations),
//! random performance expressions, combination correctives, registration noise and a
//! small rigid misalignment.

use crate::population::{shape_region, Population};
use crate::subject::{normals, Subject};
use glam::{Quat, Vec3};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Weight jitter of labelled shapes: `label × (1 + N(0, 0.1))`.
pub const LABEL_JITTER_SD: f32 = 0.1;
/// Probability that an unlabelled shape is on, for eye and brow shapes / the others.
pub const UNWANTED_P_UPPER: f64 = 0.12;
pub const UNWANTED_P_OTHER: f64 = 0.06;
pub const UNWANTED_RANGE: (f32, f32) = (0.05, 0.3);
/// Weights above this count as active for correctives.
pub const ACTIVE: f32 = 0.05;
pub const MAX_ROTATION_DEG: f32 = 0.2;
pub const MAX_TRANSLATION_CM: f32 = 0.02;

/// What a scan truly is: the weights that made it and the rigid motion applied,
/// `scan = R · expression + t`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanTruth {
    pub weights: Vec<f32>,
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
    pub translation: [f32; 3],
}

/// FACS performance weights: jittered labels plus unwanted activations.
pub fn facs_weights(labels: &[u8], names: &[&str], rng: &mut impl Rng) -> Vec<f32> {
    labels
        .iter()
        .zip(names)
        .map(|(&l, name)| {
            if l == 1 {
                (1.0 + LABEL_JITTER_SD * rng.sample::<f32, _>(StandardNormal)).clamp(0.0, 1.0)
            } else {
                let upper = matches!(shape_region(name), "eye" | "brow");
                let p = if upper { UNWANTED_P_UPPER } else { UNWANTED_P_OTHER };
                if rng.random_bool(p) {
                    rng.random_range(UNWANTED_RANGE.0..UNWANTED_RANGE.1)
                } else {
                    0.0
                }
            }
        })
        .collect()
}

fn side(name: &str) -> (&str, Option<char>) {
    match name.strip_suffix("_L").map(|b| (b, 'L')).or_else(|| name.strip_suffix("_R").map(|b| (b, 'R'))) {
        Some((base, s)) => (base, Some(s)),
        None => (name, None),
    }
}

/// Shapes that pull the same tissue opposite ways are never combined.
fn antagonists(a: &str, b: &str) -> bool {
    const PAIRS: [(&str, &str); 9] = [
        ("jawLeft", "jawRight"),
        ("mouthLeft", "mouthRight"),
        ("eyeLookIn", "eyeLookOut"),
        ("eyeLookUp", "eyeLookDown"),
        ("eyeBlink", "eyeWide"),
        ("browDown", "browInnerUp"),
        ("browDown", "browOuterUp"),
        ("mouthSmile", "mouthFrown"),
        ("mouthPucker", "mouthStretch"),
    ];
    let ((ba, sa), (bb, sb)) = (side(a), side(b));
    sa == sb && PAIRS.iter().any(|&(x, y)| (ba == x && bb == y) || (ba == y && bb == x))
}

/// A random, sparse, plausible expression: 2–5 driving shapes at U(0.2, 1), each
/// mirrored to the other side with probability 0.6, antagonists excluded.
pub fn performance_weights(names: &[&str], rng: &mut impl Rng) -> Vec<f32> {
    let mut w = vec![0.0f32; names.len()];
    let drivers = rng.random_range(2..=5);
    let candidates: Vec<usize> = (0..names.len()).filter(|&i| !names[i].starts_with("Pupil")).collect();
    let mut tries = 0;
    let mut placed = 0;
    while placed < drivers && tries < 100 {
        tries += 1;
        let i = candidates[rng.random_range(0..candidates.len())];
        if w[i] > 0.0 || (0..names.len()).any(|j| w[j] > 0.0 && antagonists(names[i], names[j])) {
            continue;
        }
        w[i] = rng.random_range(0.2..1.0);
        placed += 1;
        if let (base, Some(s)) = side(names[i]) {
            let other = format!("{base}_{}", if s == 'L' { 'R' } else { 'L' });
            if let Some(j) = names.iter().position(|n| *n == other) {
                if w[j] == 0.0 && rng.random_bool(0.6) && !(0..names.len()).any(|k| w[k] > 0.0 && antagonists(names[j], names[k])) {
                    w[j] = (w[i] * rng.random_range(0.8..1.2)).min(1.0);
                }
            }
        }
    }
    w
}

/// The noiseless, aligned expression: `S_0 + Σ w_i B_i + Σ_pairs κ w_a w_b R_ab (B_a + B_b)`.
pub fn expression(pop: &Population, subject: &Subject, weights: &[f32]) -> Vec<Vec3> {
    let mut p = subject.neutral.clone();
    for (b, &w) in subject.blendshapes.iter().zip(weights) {
        if w != 0.0 {
            b.add_to(&mut p, w);
        }
    }
    let active: Vec<usize> = (0..weights.len()).filter(|&i| weights[i] > ACTIVE).collect();
    for (k, &a) in active.iter().enumerate() {
        for &b in &active[k + 1..] {
            if let Some((kappa, rot)) = pop.corrective(a, b) {
                let s = kappa * weights[a] * weights[b];
                for shape in [&subject.blendshapes[a], &subject.blendshapes[b]] {
                    for (&i, &d) in shape.indices.iter().zip(&shape.deltas) {
                        p[i as usize] += s * (rot * d);
                    }
                }
            }
        }
    }
    p
}

/// A scan of `weights`: the expression plus registration noise, moved by a small rigid
/// misalignment about `centre`.
pub fn scan(pop: &Population, subject: &Subject, weights: Vec<f32>, centre: Vec3, rng: &mut impl Rng) -> (Vec<Vec3>, ScanTruth) {
    let mut p = expression(pop, subject, &weights);
    let noise = pop.noise(&normals(rng, pop.noise_field_count()));
    let (rotation, translation) = misalignment(rng, centre);
    for (x, n) in p.iter_mut().zip(&noise) {
        *x = rotation * (*x + *n) + translation;
    }
    (p, ScanTruth { weights, rotation: rotation.to_array(), translation: translation.to_array() })
}

/// A rotation of at most 0.2° about a random axis through `centre`, then a shift of at
/// most 0.2 mm; returned as `x ↦ R x + t`.
fn misalignment(rng: &mut impl Rng, centre: Vec3) -> (Quat, Vec3) {
    let dir = |rng: &mut dyn rand::RngCore| {
        Vec3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal)).normalize_or(Vec3::Y)
    };
    let axis = dir(rng);
    let angle = rng.random_range(0.0..MAX_ROTATION_DEG).to_radians();
    let shift = dir(rng) * rng.random_range(0.0..MAX_TRANSLATION_CM);
    let r = Quat::from_axis_angle(axis, angle);
    (r, centre - r * centre + shift)
}

/// The neutral scan: the true neutral plus registration noise (it defines the frame, so
/// it is not moved).
pub fn neutral_scan(pop: &Population, subject: &Subject, rng: &mut impl Rng) -> Vec<Vec3> {
    let noise = pop.noise(&normals(rng, pop.noise_field_count()));
    subject.neutral.iter().zip(&noise).map(|(x, n)| *x + *n).collect()
}
