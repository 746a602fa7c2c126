//! Landmarks the scan's own shape defines: the nose line, iBUG 27–30 (docs/real-scans.md,
//! "Landmarks: where the error is").
//!
//! ICT's nose landmark vertices are fixed places on the template's nose; a real nose's
//! bridge and tip are not where the template's lie after a smooth fit (james: the
//! registered bridge top 8.2 mm below the annotated one, the tip's neighbourhood flat
//! enough that the fit slides). The profile defines them: the **pronasale** (30) is the
//! most anterior point of the nose, the **soft-tissue nasion** (27) the deepest point of
//! the midline between the tip and the brows, and the iBUG bridge points 28 and 29 divide
//! the midline profile between them in thirds (the 300-W markup spaces them evenly). Each
//! extremum is the stationary point of a quadric fitted to depth samples around it, not
//! the single deepest or highest sample: a nose tip is flat across and a bridge nearly flat
//! along, so the extreme sample wanders with the scan's noise.
//!
//! Depth is measured along the face's front (the registration's face frame: the template
//! → scan rotation), by rays cast onto the scan, so a hole gives no sample, never a wrong one.

use crate::register::ScanFrame;
use facerig_core::linalg::DenseCholesky;
use glam::{DMat3, Vec3};
use rayon::prelude::*;

/// Spacing of the depth samples (cm).
const STEP_CM: f32 = 0.025;
/// Half-size of the window each quadric is fitted in (cm): the tip lobule and the
/// nasion's concavity are about a centimetre across.
const WINDOW_CM: f32 = 0.5;
/// How far the tip may lie from the registered tip vertex (cm).
const TIP_SEARCH_CM: f32 = 1.0;
/// Half-width of the midline strip whose depths make the profile (cm).
const STRIP_CM: f32 = 0.1;
/// The nasion is looked for at least this far above the tip (cm): the bridge's lower
/// half is convex and never the deepest.
const NASION_MIN_RISE_CM: f32 = 1.0;
/// Fixed-point rounds of each quadric fit (recentred on the stationary point).
const ROUNDS: usize = 4;
/// Rays start this far in front of the registered tip (cm).
const REACH_CM: f32 = 10.0;

/// The face frame at the registered nose tip: `u` to the subject's left (template +X),
/// `v` up, depth towards the front.
struct FaceView<'a> {
    frame: &'a ScanFrame,
    origin: Vec3,
    right: Vec3,
    up: Vec3,
    front: Vec3,
}

impl FaceView<'_> {
    /// The scan's depth under (u, v): how far in front of the origin's plane the first
    /// surface along the face's front lies; `None` where the ray finds no scan.
    fn depth(&self, u: f32, v: f32) -> Option<f32> {
        let o = self.origin + self.right * u + self.up * v + self.front * REACH_CM;
        self.frame.bvh.ray_cast(o, -self.front, 2.0 * REACH_CM).map(|h| REACH_CM - h.t)
    }

    fn point(&self, u: f32, v: f32, depth: f32) -> Vec3 {
        self.origin + self.right * u + self.up * v + self.front * depth
    }

    fn coords(&self, p: Vec3) -> (f32, f32) {
        let d = p - self.origin;
        (d.dot(self.right), d.dot(self.up))
    }
}

/// The four nose-line landmarks (iBUG 27, 28, 29, 30) on the scan (scan frame), from the
/// registered surface `registered` (template vertices, scan frame), the template's
/// landmark vertices and the template → scan rotation. `Err` says why the scan's shape
/// gave none (a hole at the tip, no concavity between tip and brows).
pub(crate) fn nose_line(frame: &ScanFrame, face_rotation: &DMat3, registered: &[Vec3], landmark_vertices: &[u32]) -> Result<[(usize, Vec3); 4], String> {
    if landmark_vertices.len() < 68 {
        return Err(format!("the template has {} landmark vertices, not the iBUG 68", landmark_vertices.len()));
    }
    let axis = |v: glam::DVec3| (*face_rotation * v).as_vec3().normalize();
    let view = FaceView {
        frame,
        origin: registered[landmark_vertices[30] as usize],
        right: axis(glam::DVec3::X),
        up: axis(glam::DVec3::Y),
        front: axis(glam::DVec3::Z),
    };
    let (tip_u, tip_v) = nose_tip(&view)?;
    let tip_depth = view.depth(tip_u, tip_v).ok_or("no scan under the fitted nose tip")?;
    // The brows' height bounds the nasion's search: above them is the forehead.
    let brow_v = landmark_vertices[17..27].iter().map(|&v| view.coords(registered[v as usize]).1).sum::<f32>() / 10.0;
    let profile = midline_profile(&view, tip_u, tip_v, brow_v);
    let (nasion_v, nasion_depth) = nasion(&profile, tip_v + NASION_MIN_RISE_CM, brow_v)?;
    // The bridge between tip and nasion, by arc length along the profile.
    let mut bridge: Vec<(f32, f32)> = vec![(tip_v, tip_depth)];
    bridge.extend(profile.iter().filter(|p| p.0 > tip_v && p.0 < nasion_v).copied());
    bridge.push((nasion_v, nasion_depth));
    let mut arc = vec![0.0f32];
    for w in bridge.windows(2) {
        arc.push(arc[arc.len() - 1] + ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt());
    }
    let total = arc[arc.len() - 1];
    let at = |fraction: f32| -> (f32, f32) {
        let s = fraction * total;
        let k = arc.partition_point(|&a| a < s).clamp(1, arc.len() - 1);
        let t = ((s - arc[k - 1]) / (arc[k] - arc[k - 1]).max(1e-9)).clamp(0.0, 1.0);
        (bridge[k - 1].0 + t * (bridge[k].0 - bridge[k - 1].0), bridge[k - 1].1 + t * (bridge[k].1 - bridge[k - 1].1))
    };
    let (v28, d28) = at(2.0 / 3.0);
    let (v29, d29) = at(1.0 / 3.0);
    Ok([
        (27, view.point(tip_u, nasion_v, nasion_depth)),
        (28, view.point(tip_u, v28, d28)),
        (29, view.point(tip_u, v29, d29)),
        (30, view.point(tip_u, tip_v, tip_depth)),
    ])
}

/// The pronasale: the most anterior sample within [`TIP_SEARCH_CM`] of the registered tip,
/// then the maximum of a quadric `d(u, v)` fitted within [`WINDOW_CM`], recentred.
fn nose_tip(view: &FaceView) -> Result<(f32, f32), String> {
    let reach = TIP_SEARCH_CM + WINDOW_CM;
    let n = (reach / STEP_CM).round() as i32;
    let samples: Vec<(f32, f32, f32)> = (-n..=n)
        .into_par_iter()
        .flat_map_iter(|i| (-n..=n).map(move |j| (i as f32 * STEP_CM, j as f32 * STEP_CM)))
        .filter_map(|(u, v)| view.depth(u, v).map(|d| (u, v, d)))
        .collect();
    let start = samples
        .iter()
        .filter(|s| s.0 * s.0 + s.1 * s.1 <= TIP_SEARCH_CM * TIP_SEARCH_CM)
        .max_by(|a, b| a.2.total_cmp(&b.2))
        .ok_or("no scan around the registered nose tip")?;
    let (mut cu, mut cv) = (start.0, start.1);
    for _ in 0..ROUNDS {
        let near: Vec<[f64; 3]> = samples
            .iter()
            .filter(|s| (s.0 - cu).powi(2) + (s.1 - cv).powi(2) <= WINDOW_CM * WINDOW_CM)
            .map(|s| [(s.0 - cu) as f64, (s.1 - cv) as f64, s.2 as f64])
            .collect();
        // d = c0 + c1 u + c2 v + c3 u² + c4 uv + c5 v²: least squares by normal equations.
        let basis = |u: f64, v: f64| [1.0, u, v, u * u, u * v, v * v];
        let c = least_squares::<6>(near.iter().map(|s| (basis(s[0], s[1]), s[2])))
            .ok_or("too few scan samples at the nose tip for its shape")?;
        let (h11, h12, h22) = (2.0 * c[3], c[4], 2.0 * c[5]);
        let det = h11 * h22 - h12 * h12;
        if !(h11 < 0.0 && det > 0.0) {
            return Err("the scan around the nose tip is not a cap (no maximum of depth)".into());
        }
        // Stationary point: H s = −∇.
        let (du, dv) = ((-c[1] * h22 + c[2] * h12) / det, (-c[2] * h11 + c[1] * h12) / det);
        cu += du as f32;
        cv += dv as f32;
        if cu * cu + cv * cv > TIP_SEARCH_CM * TIP_SEARCH_CM {
            return Err(format!("the nose's most anterior point is more than {} mm from the registered tip", TIP_SEARCH_CM * 10.0));
        }
    }
    Ok((cu, cv))
}

/// The midline's depth profile from the tip to the brows: (v, depth) every [`STEP_CM`],
/// each the mean over the strip `u ± STRIP_CM`; rows with fewer than half the strip's
/// samples (a hole) are left out.
fn midline_profile(view: &FaceView, u: f32, from_v: f32, to_v: f32) -> Vec<(f32, f32)> {
    let rows = ((to_v - from_v) / STEP_CM).floor().max(0.0) as i32;
    let half = (STRIP_CM / STEP_CM).round() as i32;
    (0..=rows)
        .into_par_iter()
        .filter_map(|r| {
            let v = from_v + r as f32 * STEP_CM;
            let d: Vec<f32> = (-half..=half).filter_map(|k| view.depth(u + k as f32 * STEP_CM, v)).collect();
            (2 * d.len() > (2 * half + 1) as usize).then(|| (v, d.iter().sum::<f32>() / d.len() as f32))
        })
        .collect()
}

/// The soft-tissue nasion on the profile between `from_v` and `to_v`: the deepest row,
/// then the minimum of a parabola fitted within [`WINDOW_CM`], recentred.
fn nasion(profile: &[(f32, f32)], from_v: f32, to_v: f32) -> Result<(f32, f32), String> {
    let range: Vec<(f32, f32)> = profile.iter().filter(|p| p.0 >= from_v && p.0 <= to_v).copied().collect();
    let expected = ((to_v - from_v) / STEP_CM).max(1.0);
    if (range.len() as f32) < 0.8 * expected {
        return Err(format!("the scan's midline between the nose and the brows is {:.0} % holes", 100.0 * (1.0 - range.len() as f32 / expected)));
    }
    let mut cv = range.iter().min_by(|a, b| a.1.total_cmp(&b.1)).ok_or("no midline between the nose and the brows")?.0;
    let mut depth = 0.0f64;
    for _ in 0..ROUNDS {
        let c = least_squares::<3>(range.iter().filter(|p| (p.0 - cv).abs() <= WINDOW_CM).map(|p| {
            let v = (p.0 - cv) as f64;
            ([1.0, v, v * v], p.1 as f64)
        }))
        .ok_or("too few midline samples at the nasion")?;
        if c[2] <= 0.0 {
            return Err("the midline between the nose and the brows has no concavity (no nasion)".into());
        }
        let dv = -c[1] / (2.0 * c[2]);
        cv += dv as f32;
        depth = c[0] + c[1] * dv + c[2] * dv * dv;
        if cv < from_v || cv > to_v {
            return Err("the midline's deepest point is not between the nose and the brows".into());
        }
    }
    Ok((cv, depth as f32))
}

/// Least squares `argmin Σ (a·c − b)²` over the rows, by the normal equations; `None`
/// when they are singular (too few or degenerate rows).
fn least_squares<const K: usize>(rows: impl Iterator<Item = ([f64; K], f64)>) -> Option<[f64; K]> {
    let (mut h, mut g) = (vec![0.0; K * K], vec![0.0; K]);
    let mut count = 0;
    for (a, b) in rows {
        for i in 0..K {
            g[i] += a[i] * b;
            for j in 0..K {
                h[i * K + j] += a[i] * a[j];
            }
        }
        count += 1;
    }
    if count < 2 * K {
        return None;
    }
    let chol = DenseCholesky::of(&h, K).ok()?;
    chol.solve(&mut g);
    g.iter().all(|x| x.is_finite()).then(|| std::array::from_fn(|i| g[i]))
}

/// Rays within this far in front of the lips' inner midpoint that hit nothing, or hit
/// more than this behind it, pass between the lips (cm): the closed lips' contact crease
/// is a few millimetres deep, an open mouth shows the teeth, the mouth's inside or the
/// back of the head through a hole.
const MOUTH_OPEN_DEPTH_CM: f32 = 1.0;
/// The midline columns the opening is measured in (cm from the mouth's middle): the median
/// of three, so a single ray through a nick in the scan decides nothing.
const MOUTH_COLUMNS_CM: [f32; 3] = [-0.3, 0.0, 0.3];
/// How far beyond the registered lips (iBUG 51, 57) the opening is looked for (cm).
const MOUTH_MARGIN_CM: f32 = 0.5;

/// How far the scan's lips are apart at the mouth's middle (cm): along the face's up,
/// from the registered lower lip's lowest point (iBUG 57) to the upper lip's highest (51)
/// and [`MOUTH_MARGIN_CM`] beyond,
/// the longest run of rays (face frame, every [`STEP_CM`]) that pass between the lips,
/// the median over [`MOUTH_COLUMNS_CM`]. A neutral scan's lips are closed or just parted;
/// the registration closes the template's lips whatever the scan shows, so an open mouth
/// (an expression scan) would otherwise become a closed-mouth neutral without a word.
/// `None` where the template has no iBUG 68 landmarks.
pub(crate) fn mouth_opening(frame: &ScanFrame, face_rotation: &DMat3, registered: &[Vec3], landmark_vertices: &[u32]) -> Option<f32> {
    if landmark_vertices.len() < 68 {
        return None;
    }
    let axis = |v: glam::DVec3| (*face_rotation * v).as_vec3().normalize();
    let at = |i: usize| registered[landmark_vertices[i] as usize];
    let view = FaceView { frame, origin: (at(62) + at(66)) * 0.5, right: axis(glam::DVec3::X), up: axis(glam::DVec3::Y), front: axis(glam::DVec3::Z) };
    // A margin beyond the registered lips: on an open mouth they need not reach the scan's.
    let (v_lo, v_hi) = (view.coords(at(57)).1 - MOUTH_MARGIN_CM, view.coords(at(51)).1 + MOUTH_MARGIN_CM);
    let rows = ((v_hi - v_lo) / STEP_CM).floor().max(0.0) as i32;
    let mut runs: Vec<f32> = MOUTH_COLUMNS_CM
        .iter()
        .map(|&u| {
            let (mut best, mut run) = (0i32, 0i32);
            for r in 0..=rows {
                let open = view.depth(u, v_lo + r as f32 * STEP_CM).is_none_or(|d| d < -MOUTH_OPEN_DEPTH_CM);
                run = if open { run + 1 } else { 0 };
                best = best.max(run);
            }
            best as f32 * STEP_CM
        })
        .collect();
    runs.sort_by(f32::total_cmp);
    Some(runs[1])
}

/// The iBUG eye landmarks per eye, in the order [`eye_openness`] reads them: a corner, the
/// two upper lid points, the other corner, the two lower lid points (right eye 36–41, left
/// eye 42–47).
pub(crate) const EYES: [[usize; 6]; 2] = [[36, 37, 38, 39, 40, 41], [42, 43, 44, 45, 46, 47]];

/// How open an eye is: the mean distance of the upper lid points from the line between the
/// corners plus that of the lower lid points, over the corners' distance (a height to
/// width ratio: the template's identities 0.48 ± 0.04).
pub(crate) fn eye_openness(p: &[Vec3; 6]) -> f32 {
    let (a, chord) = (p[0], p[3] - p[0]);
    let width2 = chord.length_squared().max(f32::MIN_POSITIVE);
    let off = |q: Vec3| {
        let d = q - a;
        (d - chord * (d.dot(chord) / width2)).length()
    };
    ((off(p[1]) + off(p[2])) * 0.5 + (off(p[4]) + off(p[5])) * 0.5) / width2.sqrt()
}

/// Identities sampled for [`population_openness`]: the standard error of an sd from 400
/// samples is about 1/√800 ≈ 3.5 % of it (the two eyes of an identity are not independent,
/// so 400 counts, not 800).
const POPULATION_SAMPLES: usize = 400;

/// Mean and standard deviation of [`eye_openness`] over the template's identity model
/// (coefficients N(0, 1), both eyes of each sampled identity; a fixed seed, so the same
/// template gives the same figures).
pub(crate) fn population_openness(template: &facerig_core::Template, landmark_vertices: &[u32]) -> (f32, f32) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xE7E5);
    let neutral = &template.neutral.positions;
    let mut values = Vec::with_capacity(2 * POPULATION_SAMPLES);
    for _ in 0..POPULATION_SAMPLES {
        let c: Vec<f32> = (0..template.identity_count).map(|_| rng.sample::<f32, _>(rand_distr::StandardNormal)).collect();
        let at = |i: usize| {
            let v = landmark_vertices[i] as usize;
            c.iter().enumerate().fold(neutral[v], |p, (k, &ck)| p + ck * template.identity_mode(k)[v])
        };
        for eye in EYES {
            values.push(eye_openness(&eye.map(at)));
        }
    }
    let n = values.len() as f32;
    let mean = values.iter().sum::<f32>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / (n - 1.0);
    (mean, var.sqrt())
}
