//! The registration pipeline (docs/registration.md):
//!
//! 1. units and up axis → the *scan frame* (cm, centred on the scan's surface centroid);
//! 2. initial similarity template → scan frame: Umeyama on the landmarks, or the automatic
//!    search (the scan's mirror-symmetry plane, then 24 turns about its normal, each
//!    refined by a short two-sided trimmed ICP; the best score wins);
//! 3. identity fit: the 100 ICT modes and a similarity increment, jointly (Gauss–Newton),
//!    against closest points (point-to-plane + a little point-to-point) and landmarks,
//!    with a Gaussian prior;
//! 4. non-rigid ICP on Face + HeadNeck with decreasing stiffness (Amberg et al. 2007's
//!    schedule, on per-vertex displacements from the identity fit);
//! 5. a Laplacian detail step that pulls the surface onto the scan while keeping the
//!    non-rigid result's Laplacian coordinates;
//! 6. secondary parts from the fitted identity, moved along with the face.
//!
//! Matches are rejected by distance (a multiple of the median, clamped), by normal angle,
//! and where the closest point is on the scan's boundary (holes, the neck cut).

use crate::bvh::Bvh;
use crate::landmarks::{self, Landmark};
use crate::rigid::{jacobi_eigen, umeyama, Similarity};
use crate::scan::{rotation_between, Axis, Scan, Units};
use crate::solve::{dense_spd_solve, SparseSpd};
use crate::RegisterError;
use facerig_core::{Progress, Template};
use faer::sparse::Triplet;
use glam::{DMat3, DVec3, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// Registration settings; the defaults are what docs/registration.md measures.
#[derive(Clone, Debug)]
pub struct Options {
    /// Scan units; detected from the bounds when `None`.
    pub units: Option<Units>,
    /// The scan's up axis; found by the automatic search when `None` (and no landmarks).
    pub up: Option<Axis>,
    pub identity_iterations: usize,
    /// Weight of the N(0, 1) prior on the identity coefficients.
    pub identity_prior: f64,
    /// Over-relaxation of the identity updates (1 = none).
    pub identity_relaxation: f64,
    /// Stiffness schedule of the non-rigid ICP (graph-Laplacian weight per level).
    pub stiffness: Vec<f64>,
    pub iterations_per_stiffness: usize,
    /// Matches whose normals differ by more than this are rejected (degrees).
    pub max_normal_angle_deg: f64,
    /// Weight of the data term against the Laplacian term of the detail step; 0 skips it.
    pub detail_weight: f64,
    pub detail_iterations: usize,
    /// Seed of the sample choices of the automatic initialization.
    pub seed: u64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            units: None,
            up: None,
            identity_iterations: 25,
            identity_prior: 1.0,
            identity_relaxation: 1.5,
            stiffness: vec![50.0, 20.0, 8.0, 3.0, 1.0],
            iterations_per_stiffness: 3,
            max_normal_angle_deg: 60.0,
            detail_weight: 1.0,
            detail_iterations: 2,
            seed: 1,
        }
    }
}

/// Residual of one stage: unsigned distance from the template vertices (Face +
/// HeadNeck) to the scan, over the vertices with an accepted match.
#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub stage: String,
    pub seconds: f64,
    pub mean_mm: f64,
    pub p95_mm: f64,
    pub max_mm: f64,
    /// Fraction of Face + HeadNeck vertices with an accepted match.
    pub matched: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct InitReport {
    /// "landmarks" or "auto".
    pub method: String,
    pub starts: usize,
    /// Two-sided trimmed RMS distance (mm) of the kept start, and of the runner-up
    /// (auto only) — a small gap means the orientation was ambiguous.
    pub best_score_mm: f64,
    pub runner_up_score_mm: Option<f64>,
    /// Landmark residual after the initial similarity (mm), with landmarks.
    pub landmark_rms_mm: Option<f64>,
}

/// The result: the scan in the template's topology.
pub struct Registration {
    /// Every template vertex, in the *output frame*: centimetres, the template's
    /// orientation (+Y up, face towards +Z), the subject's own size.
    pub positions: Vec<Vec3>,
    /// Raw scan coordinates → output frame.
    pub output_from_scan: Similarity,
    pub units: Units,
    pub units_detected: bool,
    /// The scan axis found to be up (the raw axis closest to the template's +Y).
    pub up_axis: String,
    pub up_given: bool,
    pub coefficients: Vec<f32>,
    pub init: InitReport,
    pub stages: Vec<StageReport>,
    /// Unsigned distance (mm) from each template vertex to the scan after registration;
    /// NaN outside Face + HeadNeck or where no match is accepted.
    pub vertex_residual_mm: Vec<f32>,
    pub degenerate_triangles: usize,
    pub landmarks_used: usize,
    /// The identity fit alone (PCA modes and similarity), every vertex, output frame:
    /// what the non-rigid stages start from.
    pub identity_fit: Vec<Vec3>,
    pub(crate) frame: ScanFrame,
    /// The registered template in the scan frame (what texture transfer queries).
    pub(crate) scan_frame_positions: Vec<Vec3>,
}

/// The scan in the scan frame with its search structure.
pub(crate) struct ScanFrame {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub bvh: Bvh,
    pub scan: Scan,
    /// Raw → scan frame.
    pub from_raw: Similarity,
}

/// A match of one template vertex on the scan (scan frame).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Match {
    pub target: Vec3,
    pub normal: Vec3,
    pub distance: f32,
    pub triangle: u32,
    pub bary: [f32; 3],
}

impl ScanFrame {
    /// Closest point with the scan's interpolated normal; `None` beyond `max_distance` or on
    /// the boundary.
    pub fn closest(&self, q: Vec3, max_distance: f32) -> Option<Match> {
        self.closest_with_boundary(q, max_distance).and_then(|(m, boundary)| (!boundary).then_some(m))
    }

    /// Closest point within `max_distance`, and whether it lies on the scan's boundary.
    pub fn closest_with_boundary(&self, q: Vec3, max_distance: f32) -> Option<(Match, bool)> {
        let hit = self.bvh.closest(q, max_distance)?;
        let boundary = self.scan.on_boundary(hit.triangle, hit.feature);
        let t = self.scan.triangles[hit.triangle as usize];
        let n = (0..3).map(|k| self.normals[t[k] as usize] * hit.bary[k]).sum::<Vec3>().normalize_or_zero();
        Some((Match { target: hit.point, normal: n, distance: hit.distance_squared.sqrt(), triangle: hit.triangle, bary: hit.bary }, boundary))
    }
}

/// The template region that is fitted to the scan (Face + HeadNeck) and its topology.
pub(crate) struct Region {
    /// Vertices `0..count` (Face and HeadNeck are the first two parts).
    pub count: usize,
    pub triangles: Vec<[u32; 3]>,
    /// CSR adjacency over the region's edges.
    pub adj_offsets: Vec<usize>,
    pub adj: Vec<u32>,
}

impl Region {
    pub fn new(template: &Template) -> Region {
        let count = template.part("HeadNeck").map(|p| p.vertices.end as usize).unwrap_or(11248);
        let f = &template.neutral.faces;
        let mut triangles = Vec::new();
        for face in 0..f.len() {
            let vs = f.face(face);
            if vs.iter().any(|&v| v as usize >= count) {
                continue;
            }
            for k in 1..vs.len() - 1 {
                triangles.push([vs[0], vs[k], vs[k + 1]]);
            }
        }
        let mut edges: Vec<(u32, u32)> = Vec::new();
        for face in 0..f.len() {
            let vs = f.face(face);
            if vs.iter().any(|&v| v as usize >= count) {
                continue;
            }
            for k in 0..vs.len() {
                let (a, b) = (vs[k], vs[(k + 1) % vs.len()]);
                edges.push((a, b));
                edges.push((b, a));
            }
        }
        edges.sort_unstable();
        edges.dedup();
        let mut adj_offsets = vec![0usize; count + 1];
        for &(a, _) in &edges {
            adj_offsets[a as usize + 1] += 1;
        }
        for i in 0..count {
            adj_offsets[i + 1] += adj_offsets[i];
        }
        let adj = edges.iter().map(|e| e.1).collect();
        Region { count, triangles, adj_offsets, adj }
    }

    pub fn neighbours(&self, i: usize) -> &[u32] {
        &self.adj[self.adj_offsets[i]..self.adj_offsets[i + 1]]
    }

    pub fn normals(&self, positions: &[Vec3]) -> Vec<Vec3> {
        crate::scan::area_weighted_normals(&self.triangles, positions, self.count)
    }
}

/// Matches every point against the scan with the rejection rules; the distance threshold
/// is `clamp(factor × median, lo, hi)` over the raw matches within `hi`.
fn match_all(frame: &ScanFrame, points: &[Vec3], normals: &[Vec3], cos_max: f32, factor: f32, lo: f32, hi: f32) -> Vec<Option<Match>> {
    let raw: Vec<Option<Match>> = points
        .par_iter()
        .zip(normals.par_iter())
        .map(|(&p, &n)| frame.closest(p, hi).filter(|m| m.normal.dot(n) >= cos_max))
        .collect();
    let mut d: Vec<f32> = raw.iter().flatten().map(|m| m.distance).collect();
    if d.is_empty() {
        return raw;
    }
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable_by(mid, f32::total_cmp).1;
    let limit = (factor * median).clamp(lo, hi);
    raw.into_iter().map(|m| m.filter(|m| m.distance <= limit)).collect()
}

fn stats_mm(d: &mut [f32]) -> (f64, f64, f64) {
    if d.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    d.sort_unstable_by(f32::total_cmp);
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64 * 10.0;
    let p95 = d[((d.len() - 1) as f64 * 0.95).round() as usize] as f64 * 10.0;
    (mean, p95, *d.last().unwrap() as f64 * 10.0)
}

/// Registers `scan` onto the template. `landmarks` (with the file they came from) are
/// Multi-PIE points on the scan.
pub fn register(
    template: &Template,
    scan: Scan,
    landmarks: Option<(&[Landmark], &Path)>,
    options: &Options,
    progress: &dyn Progress,
) -> Result<Registration, RegisterError> {
    let mut stages = Vec::new();
    let region = Region::new(template);
    let n = region.count;
    let cos_max = options.max_normal_angle_deg.to_radians().cos() as f32;

    // 1. Units and up axis.
    let t0 = Instant::now();
    let (lo, hi) = scan.bounds();
    let extent = (hi - lo).max_element() as f64;
    let (units, units_detected) = match options.units {
        Some(u) => (u, false),
        None => (Units::detect(extent), true),
    };
    let up_rot = options.up.map(|a| rotation_between(a.vector(), DVec3::Y)).unwrap_or(DMat3::IDENTITY);
    let centroid = scan.centroid();
    let u = units.to_cm();
    let from_raw = Similarity { scale: u, rotation: up_rot, translation: -(u * (up_rot * centroid)) };
    let positions: Vec<Vec3> = scan.raw_positions.iter().map(|&p| from_raw.apply(p)).collect();
    let mut normals = scan.vertex_normals(&positions);
    progress.start("register: scan BVH", 1);
    let bvh = Bvh::new(&positions, &scan.triangles);
    progress.advance(1);
    progress.finish();
    let lm_raw = match landmarks {
        Some((l, path)) => Some(landmarks::resolve(l, &scan.raw_positions, path)?),
        None => None,
    };
    let degenerate_triangles = scan.degenerate_triangles;
    let mut frame = ScanFrame { positions, normals: Vec::new(), bvh, scan, from_raw };
    let lm_scan: Vec<(usize, Vec3)> = lm_raw.iter().flatten().map(|&(i, p)| (i, from_raw.apply(p))).collect();
    let lm_vertices: Vec<u32> = template.landmarks().to_vec();
    if !lm_scan.is_empty() && lm_vertices.len() != landmarks::COUNT {
        return Err(RegisterError::Failed(format!("the template has {} landmarks, not {}", lm_vertices.len(), landmarks::COUNT)));
    }

    let neutral = &template.neutral.positions;
    let template_normals = region.normals(neutral);
    // Scan winding: the normals must point outwards like the template's; decided after the
    // initialization (from the majority of matches), until then matched unsigned.
    frame.normals = normals.clone();
    stages.push(StageReport { stage: "scan".into(), seconds: t0.elapsed().as_secs_f64(), mean_mm: f64::NAN, p95_mm: f64::NAN, max_mm: f64::NAN, matched: 0.0 });

    // 2. Initialization.
    let t1 = Instant::now();
    let (mut sim, init) = if lm_scan.len() >= landmarks::MIN_GIVEN {
        let x: Vec<DVec3> = lm_scan.iter().map(|&(i, _)| neutral[lm_vertices[i] as usize].as_dvec3()).collect();
        let y: Vec<DVec3> = lm_scan.iter().map(|&(_, p)| p.as_dvec3()).collect();
        let w = vec![1.0; x.len()];
        let s = umeyama(&x, &y, &w, true).ok_or_else(|| {
            RegisterError::Landmarks { path: landmarks.map(|l| l.1.to_owned()).unwrap_or_default(), message: "the landmarks are degenerate (collinear or coincident)".into() }
        })?;
        let rms = (x.iter().zip(&y).map(|(a, b)| (s.apply_d(*a) - *b).length_squared()).sum::<f64>() / x.len() as f64).sqrt() * 10.0;
        (s, InitReport { method: "landmarks".into(), starts: 1, best_score_mm: f64::NAN, runner_up_score_mm: None, landmark_rms_mm: Some(rms) })
    } else {
        auto_init(template, &region, &frame, options, progress)?
    };
    // Refine the start with a few rigid-plus-scale ICP steps (landmarks kept as pairs).
    let sample: Vec<u32> = (0..n as u32).step_by(2).collect();
    {
        let tn: Vec<Vec3> = sample.iter().map(|&i| template_normals[i as usize]).collect();
        for _ in 0..10 {
            let pts: Vec<Vec3> = sample.iter().map(|&i| sim.apply(neutral[i as usize])).collect();
            let nrm: Vec<Vec3> = tn.iter().map(|&v| sim.rotate(v)).collect();
            let m = match_all(&frame, &pts, &nrm, -1.0, 3.0, 0.3, 3.0);
            let (mut x, mut y, mut w) = (Vec::new(), Vec::new(), Vec::new());
            for (k, mm) in m.iter().enumerate() {
                if let Some(mm) = mm {
                    x.push(neutral[sample[k] as usize].as_dvec3());
                    y.push(mm.target.as_dvec3());
                    w.push(1.0);
                }
            }
            let lw = if lm_scan.is_empty() { 0.0 } else { 0.5 * x.len() as f64 / lm_scan.len() as f64 };
            for &(i, p) in &lm_scan {
                x.push(neutral[lm_vertices[i] as usize].as_dvec3());
                y.push(p.as_dvec3());
                w.push(lw);
            }
            if let Some(s) = umeyama(&x, &y, &w, true) {
                sim = s;
            }
        }
    }
    // Orient the scan's normals like the template's (majority vote over the matches).
    {
        let pts: Vec<Vec3> = sample.iter().map(|&i| sim.apply(neutral[i as usize])).collect();
        let nrm: Vec<Vec3> = sample.iter().map(|&i| sim.rotate(template_normals[i as usize])).collect();
        let m = match_all(&frame, &pts, &nrm, -1.0, 3.0, 0.2, 1.0);
        let agree: f32 = m.iter().zip(&nrm).filter_map(|(m, n)| m.map(|m| m.normal.dot(*n).signum())).sum();
        if agree < 0.0 {
            for v in &mut normals {
                *v = -*v;
            }
            frame.normals = normals;
        }
    }
    stages.push(stage_report("initialization", t1, &frame, &(0..n).map(|i| sim.apply(neutral[i])).collect::<Vec<_>>(), &region, cos_max));

    // 3. Identity fit.
    let t2 = Instant::now();
    let k_modes = template.identity_count;
    let mut c = vec![0.0f64; k_modes];
    let basis = Basis::new(template, n);
    let mut x_t: Vec<Vec3> = neutral[..n].to_vec();
    progress.start("register: identity fit", options.identity_iterations as u64);
    for it in 0..options.identity_iterations {
        let nrm_t = region.normals(&x_t);
        let pts: Vec<Vec3> = (0..n).map(|i| sim.apply(x_t[i])).collect();
        let nrm: Vec<Vec3> = nrm_t.iter().map(|&v| sim.rotate(v)).collect();
        let (lo, hi) = if it == 0 { (0.5, 3.0) } else { (0.2, 1.5) };
        let tq = Instant::now();
        let m = match_all(&frame, &pts, &nrm, cos_max, 3.0, lo, hi);
        let tq = tq.elapsed().as_secs_f64();
        let inv = sim.inverse();
        // Every second vertex: neighbours carry nearly the same information, and the
        // solve's cost is linear in the matches.
        let valid: Vec<(usize, Vec3, Vec3)> = m
            .iter()
            .enumerate()
            .step_by(2)
            .filter_map(|(i, mm)| mm.map(|mm| (i, inv.apply(mm.target), inv.rotate(mm.normal))))
            .collect();
        if valid.len() < 100 {
            return Err(RegisterError::Failed(format!(
                "the identity fit found only {} matches between the template and {}: is it a face scan?",
                valid.len(),
                frame.scan.path.display()
            )));
        }
        let lm_t: Vec<(u32, Vec3)> = lm_scan.iter().map(|&(i, p)| (lm_vertices[i], inv.apply(p))).collect();
        let ts = Instant::now();
        let solved = solve_identity(template, &basis, &x_t, &valid, &lm_t, options.identity_prior)?;
        // Over-relaxation of the coefficients: closest-point updates move the fit along
        // the surface only part of the way per iteration (the last iterations take the
        // plain solution).
        let omega = if it + 3 < options.identity_iterations { options.identity_relaxation } else { 1.0 };
        c = c.iter().zip(&solved[..k_modes]).map(|(&old, &new)| old + omega * (new - old)).collect();
        let g = &solved[k_modes..];
        let w = DVec3::new(g[0], g[1], g[2]);
        let increment = Similarity {
            scale: 1.0 + g[6],
            rotation: if w.length() > 0.0 { DMat3::from_axis_angle(w.normalize(), w.length()) } else { DMat3::IDENTITY },
            translation: DVec3::new(g[3], g[4], g[5]),
        };
        sim = sim.then_after(&increment);
        if std::env::var_os("FACERIG_REGISTER_PROFILE").is_some() {
            eprintln!("identity iteration {it}: match {tq:.3} s, solve {:.3} s, {} matches", ts.elapsed().as_secs_f64(), valid.len());
        }
        let cf: Vec<f32> = c.iter().map(|&v| v as f32).collect();
        x_t = identity_region(template, &cf, n);
        progress.advance(1);
    }
    progress.finish();
    let coefficients: Vec<f32> = c.iter().map(|&v| v as f32).collect();
    let identity_full = facerig_core::identity::neutral_from_coefficients(template, &coefficients);
    let y0: Vec<Vec3> = identity_full.iter().map(|&p| sim.apply(p)).collect();
    stages.push(stage_report("identity fit", t2, &frame, &y0[..n], &region, cos_max));

    // 4. Non-rigid ICP on the region: displacements d from the identity fit.
    let t3 = Instant::now();
    let lm_pairs: Vec<(usize, Vec3)> = lm_scan.iter().map(|&(i, p)| (lm_vertices[i] as usize, p)).collect();
    let mut y: Vec<Vec3> = y0[..n].to_vec();
    let levels = options.stiffness.len() * options.iterations_per_stiffness;
    progress.start("register: non-rigid ICP", levels as u64);
    for (li, &alpha) in options.stiffness.iter().enumerate() {
        for _ in 0..options.iterations_per_stiffness {
            let nrm = region.normals(&y);
            let hi = if li == 0 { 1.0 } else { 0.6 };
            let m = match_all(&frame, &y, &nrm, cos_max, 3.0, 0.15, hi);
            // Landmarks fade with the stiffness: they guide the coarse levels, the surface
            // decides the fine ones (jaw-line landmarks are not precise on real scans).
            let beta = if lm_pairs.is_empty() { 0.0 } else { 2.0 * alpha / options.stiffness[0] };
            y = nicp_step(&region, &y0[..n], &m, &lm_pairs, alpha, beta)?;
            progress.advance(1);
        }
    }
    progress.finish();
    stages.push(stage_report("non-rigid ICP", t3, &frame, &y, &region, cos_max));

    // 5. Laplacian detail step.
    if options.detail_weight > 0.0 && options.detail_iterations > 0 {
        let t4 = Instant::now();
        progress.start("register: detail", options.detail_iterations as u64);
        for _ in 0..options.detail_iterations {
            let nrm = region.normals(&y);
            let m = match_all(&frame, &y, &nrm, cos_max, 3.0, 0.05, 0.3);
            y = detail_step(&region, &y, &m, options.detail_weight)?;
            progress.advance(1);
        }
        progress.finish();
        stages.push(stage_report("Laplacian detail", t4, &frame, &y, &region, cos_max));
    }

    // 6. Secondary parts: the identity fit, moved along with the face.
    let t5 = Instant::now();
    let mut full = y0.clone();
    full[..n].copy_from_slice(&y);
    place_secondary(template, &y0, &mut full, n);
    stages.push(StageReport { stage: "secondary parts".into(), seconds: t5.elapsed().as_secs_f64(), mean_mm: f64::NAN, p95_mm: f64::NAN, max_mm: f64::NAN, matched: 0.0 });

    // Per-vertex residuals for the heat map.
    let nrm = region.normals(&y);
    let m = match_all(&frame, &y, &nrm, cos_max, 1e9, 1.0, 1.0);
    let mut vertex_residual_mm = vec![f32::NAN; full.len()];
    for (i, mm) in m.iter().enumerate() {
        if let Some(mm) = mm {
            vertex_residual_mm[i] = mm.distance * 10.0;
        }
    }

    // Output frame: undo the rotation and translation of the template → scan similarity,
    // keep its scale (the subject's size).
    let rt = sim.rotation.transpose();
    let out = Similarity { scale: 1.0, rotation: rt, translation: -(rt * sim.translation) };
    let output_from_scan = out.then_after(&frame.from_raw);
    let positions = full.iter().map(|&p| out.apply(p)).collect();
    let identity_fit = y0.iter().map(|&p| out.apply(p)).collect();
    // The raw axis that ends up closest to +Y.
    let up_raw = output_from_scan.rotation.transpose() * DVec3::Y;
    let k = (0..3).max_by(|&a, &b| up_raw[a].abs().total_cmp(&up_raw[b].abs())).unwrap();
    let up_axis = Axis { index: k, negative: up_raw[k] < 0.0 }.name();
    Ok(Registration {
        positions,
        output_from_scan,
        units,
        units_detected,
        up_axis,
        up_given: options.up.is_some(),
        coefficients,
        init,
        stages,
        vertex_residual_mm,
        degenerate_triangles,
        landmarks_used: lm_scan.len(),
        identity_fit,
        frame,
        scan_frame_positions: full,
    })
}

fn stage_report(stage: &str, t: Instant, frame: &ScanFrame, y: &[Vec3], region: &Region, cos_max: f32) -> StageReport {
    let seconds = t.elapsed().as_secs_f64();
    let nrm = region.normals(y);
    // A fixed rule for every stage so the numbers compare: within 1 cm, normals agree.
    let m = match_all(frame, y, &nrm, cos_max, 1e9, 1.0, 1.0);
    let mut d: Vec<f32> = m.iter().flatten().map(|m| m.distance).collect();
    let matched = d.len() as f64 / y.len() as f64;
    let (mean_mm, p95_mm, max_mm) = stats_mm(&mut d);
    StageReport { stage: stage.into(), seconds, mean_mm, p95_mm, max_mm, matched }
}

/// The identity's region vertices for coefficients `c`.
fn identity_region(template: &Template, c: &[f32], n: usize) -> Vec<Vec3> {
    let mut x = template.neutral.positions[..n].to_vec();
    for (k, &ck) in c.iter().enumerate() {
        if ck != 0.0 {
            for (p, d) in x.iter_mut().zip(&template.identity_mode(k)[..n]) {
                *p += ck * *d;
            }
        }
    }
    x
}

/// Scale of the data terms: residuals are taken as σ = 1 mm, and the sum is normalized to
/// `REFERENCE_POINTS` effective observations — neighbouring residuals are correlated, so
/// counting every vertex as independent would make the prior irrelevant.
const SIGMA_CM: f64 = 0.1;
const REFERENCE_POINTS: f64 = 2000.0;
/// Point-to-point weight relative to point-to-plane: a little keeps the fit from
/// sliding freely along flat regions; more slows the tangential convergence (measured:
/// 0.02 at 20 iterations ≈ 0.1 at 30; 1.0 is 5× worse).
const POINT_TO_POINT: f64 = 0.02;

/// The identity modes over the region, laid out per vertex and axis (`[v][axis][k]`), so
/// a match reads one contiguous block instead of 100 scattered mode arrays.
struct Basis {
    k: usize,
    data: Vec<f64>,
}

impl Basis {
    fn new(template: &Template, n: usize) -> Basis {
        let k = template.identity_count;
        let mut data = vec![0.0; n * 3 * k];
        for m in 0..k {
            for (v, d) in template.identity_mode(m)[..n].iter().enumerate() {
                for a in 0..3 {
                    data[(v * 3 + a) * k + m] = d[a] as f64;
                }
            }
        }
        Basis { k, data }
    }

    fn row(&self, v: usize, axis: usize) -> &[f64] {
        &self.data[(v * 3 + axis) * self.k..(v * 3 + axis + 1) * self.k]
    }
}

/// The MAP identity coefficients for matches `(vertex, target, target normal)` and
/// landmarks `(vertex, target)`, all in the template frame.
fn solve_identity(template: &Template, basis: &Basis, current: &[Vec3], matches: &[(usize, Vec3, Vec3)], landmarks: &[(u32, Vec3)], prior: f64) -> Result<Vec<f64>, RegisterError> {
    use faer::{Accum, Mat, Par};
    let km = basis.k;
    // Unknowns: the km coefficients, then a small rotation ω, a translation τ and a scale
    // change σ of the similarity, linearized at the current shape (x + ω×x + τ + σx):
    // solving them jointly converges far faster than alternating with Umeyama.
    let k = km + 7;
    let rigid = |v: usize, axis: usize| -> [f64; 7] {
        let x = current[v].as_dvec3();
        let mut r = [0.0; 7];
        // (ω × x)_axis
        match axis {
            0 => { r[1] = x.z; r[2] = -x.y; }
            1 => { r[0] = -x.z; r[2] = x.x; }
            _ => { r[0] = x.y; r[1] = -x.x; }
        }
        r[3 + axis] = 1.0;
        r[6] = x[axis];
        r
    };
    let neutral = &template.neutral.positions;
    let w_data = REFERENCE_POINTS / matches.len() as f64 / (SIGMA_CM * SIGMA_CM);
    // σ_landmark = 2 mm, weighted as a tenth of the reference observations.
    let w_lm = if landmarks.is_empty() { 0.0 } else { 0.1 * REFERENCE_POINTS / landmarks.len() as f64 / (0.2 * 0.2) };
    // Rows of the weighted least-squares system (√w · a, √w · b), then H = AᵀA, g = Aᵀb
    // by faer's matrix product.
    let rows = 4 * matches.len() + 3 * landmarks.len();
    // Aᵀ, column-major: each row of A is one contiguous column here.
    let mut at = Mat::<f64>::zeros(k, rows);
    let mut b = Mat::<f64>::zeros(rows, 1);
    let mut r = 0;
    let (sd, sp, sl) = (w_data.sqrt(), (w_data * POINT_TO_POINT).sqrt(), w_lm.sqrt());
    for &(v, q, nq) in matches {
        let res = (q - neutral[v]).as_dvec3();
        let n = nq.as_dvec3();
        let (rx, ry, rz) = (basis.row(v, 0), basis.row(v, 1), basis.row(v, 2));
        let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
        for m in 0..km {
            col[m] = sd * (n.x * rx[m] + n.y * ry[m] + n.z * rz[m]);
        }
        let (g0, g1, g2) = (rigid(v, 0), rigid(v, 1), rigid(v, 2));
        for j in 0..7 {
            col[km + j] = sd * (n.x * g0[j] + n.y * g1[j] + n.z * g2[j]);
        }
        b[(r, 0)] = sd * n.dot(res);
        r += 1;
        for axis in 0..3 {
            let row = basis.row(v, axis);
            let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
            for m in 0..km {
                col[m] = sp * row[m];
            }
            let g = rigid(v, axis);
            for j in 0..7 {
                col[km + j] = sp * g[j];
            }
            b[(r, 0)] = sp * res[axis];
            r += 1;
        }
    }
    for &(v, q) in landmarks {
        let res = (q - neutral[v as usize]).as_dvec3();
        for axis in 0..3 {
            let row = basis.row(v as usize, axis);
            let col = at.col_mut(r).try_as_col_major_mut().unwrap().as_slice_mut();
            for m in 0..km {
                col[m] = sl * row[m];
            }
            let g = rigid(v as usize, axis);
            for j in 0..7 {
                col[km + j] = sl * g[j];
            }
            b[(r, 0)] = sl * res[axis];
            r += 1;
        }
    }
    let mut h = Mat::<f64>::zeros(k, k);
    let mut g = Mat::<f64>::zeros(k, 1);
    faer::linalg::matmul::matmul(&mut h, Accum::Replace, &at, at.transpose(), 1.0, Par::rayon(0));
    faer::linalg::matmul::matmul(&mut g, Accum::Replace, &at, &b, 1.0, Par::rayon(0));
    let mut hv = vec![0.0; k * k];
    for i in 0..k {
        for j in 0..k {
            hv[i * k + j] = h[(i, j)];
        }
        // The prior on the coefficients; the similarity increments only get a tiny ridge.
        hv[i * k + i] += if i < km { prior } else { 1e-9 * (1.0 + hv[i * k + i]) };
    }
    let gv: Vec<f64> = (0..k).map(|i| g[(i, 0)]).collect();
    dense_spd_solve(&hv, &gv, k)
}

/// One non-rigid step: displacements `d` from `y0` minimizing
/// `Σ w |y0 + d − q|² + α Σ_edges |d_i − d_j|² + β Σ_landmarks |y0 + d − L|² + ε|d|²`.
fn nicp_step(region: &Region, y0: &[Vec3], m: &[Option<Match>], landmarks: &[(usize, Vec3)], alpha: f64, beta: f64) -> Result<Vec<Vec3>, RegisterError> {
    let n = region.count;
    // ε keeps vertices of a patch with no match at all (a large hole) determined.
    let eps = 1e-6;
    let mut diag = vec![eps; n];
    let mut rhs = vec![0.0f64; 3 * n];
    for (i, mm) in m.iter().enumerate() {
        if let Some(mm) = mm {
            diag[i] += 1.0;
            let r = (mm.target - y0[i]).as_dvec3();
            for a in 0..3 {
                rhs[a * n + i] += r[a];
            }
        }
    }
    for &(v, p) in landmarks {
        diag[v] += beta;
        let r = (p - y0[v]).as_dvec3();
        for a in 0..3 {
            rhs[a * n + v] += beta * r[a];
        }
    }
    let mut trip = Vec::with_capacity(n + region.adj.len() / 2);
    for i in 0..n {
        let nb = region.neighbours(i);
        trip.push(Triplet::new(i, i, diag[i] + alpha * nb.len() as f64));
        for &j in nb {
            if (j as usize) < i {
                trip.push(Triplet::new(i, j as usize, -alpha));
            }
        }
    }
    let solver = SparseSpd::new(n, &trip, "non-rigid ICP")?;
    solver.solve(&mut rhs, 3);
    Ok((0..n).map(|i| y0[i] + DVec3::new(rhs[i], rhs[n + i], rhs[2 * n + i]).as_vec3()).collect())
}

/// The Laplacian detail step: `argmin ‖L x − L y‖² + w Σ_matched |x − q|²` with the
/// uniform Laplacian `L = I − D⁻¹A`: the surface is pulled onto the scan while its
/// Laplacian coordinates (local shape) stay those of the non-rigid result.
fn detail_step(region: &Region, y: &[Vec3], m: &[Option<Match>], weight: f64) -> Result<Vec<Vec3>, RegisterError> {
    let n = region.count;
    // Row i of L: +1 at i, −1/deg at each neighbour.
    let row = |i: usize| -> Vec<(usize, f64)> {
        let nb = region.neighbours(i);
        let mut r = vec![(i, 1.0)];
        if !nb.is_empty() {
            let w = 1.0 / nb.len() as f64;
            r.extend(nb.iter().map(|&j| (j as usize, -w)));
        }
        r
    };
    let mut trip = Vec::new();
    // δ = L y, rhs = Lᵀ δ + w q.
    let mut rhs = vec![0.0f64; 3 * n];
    for i in 0..n {
        let r = row(i);
        let delta: DVec3 = r.iter().map(|&(j, w)| y[j].as_dvec3() * w).sum();
        for &(a, wa) in &r {
            for a3 in 0..3 {
                rhs[a3 * n + a] += wa * delta[a3];
            }
            for &(b, wb) in &r {
                if b <= a {
                    trip.push(Triplet::new(a, b, wa * wb));
                }
            }
        }
    }
    for i in 0..n {
        let mut d = 1e-6;
        if let Some(mm) = m[i] {
            d += weight;
            for a3 in 0..3 {
                rhs[a3 * n + i] += weight * mm.target[a3] as f64;
            }
        } else {
            // Unmatched vertices keep their place softly (a hole gives no target).
            d += 1e-3 * weight;
            for a3 in 0..3 {
                rhs[a3 * n + i] += 1e-3 * weight * y[i][a3] as f64;
            }
        }
        trip.push(Triplet::new(i, i, d));
    }
    let solver = SparseSpd::new(n, &trip, "Laplacian detail step")?;
    solver.solve(&mut rhs, 3);
    Ok((0..n).map(|i| DVec3::new(rhs[i], rhs[n + i], rhs[2 * n + i]).as_vec3()).collect())
}

/// Parts that move as one piece (their shape is the identity's): the mouth interior
/// and the eyeballs. Every other secondary vertex (sockets, lacrimal fluid, eye blend
/// and occlusion, lashes) follows the face vertices near it.
const RIGID_PARTS: [&str; 4] = ["GumsTongue", "Teeth", "EyeballLeft", "EyeballRight"];

/// Moves the vertices from `n` on by the non-rigid displacement of the nearest Face
/// vertices (inverse-distance weights over the 8 nearest, in the identity fit).
fn place_secondary(template: &Template, y0: &[Vec3], full: &mut [Vec3], n: usize) {
    let face_end = template.part("Face").map(|p| p.vertices.end as usize).unwrap_or(n).min(n);
    let disp: Vec<Vec3> = (0..face_end).map(|i| full[i] - y0[i]).collect();
    let moved: Vec<Vec3> = (n..full.len())
        .into_par_iter()
        .map(|v| {
            let p = y0[v];
            let mut best: Vec<(f32, usize)> = Vec::with_capacity(9);
            for (i, q) in y0[..face_end].iter().enumerate() {
                let d = (*q - p).length_squared();
                if best.len() < 8 || d < best[best.len() - 1].0 {
                    let at = best.partition_point(|b| b.0 < d);
                    best.insert(at, (d, i));
                    best.truncate(8);
                }
            }
            let (mut sum, mut wsum) = (Vec3::ZERO, 0.0);
            for &(d, i) in &best {
                let w = 1.0 / (d + 1e-4);
                sum += disp[i] * w;
                wsum += w;
            }
            sum / wsum
        })
        .collect();
    let mut offset = moved;
    for name in RIGID_PARTS {
        if let Some(part) = template.part(name) {
            let r = part.vertices.start as usize - n..part.vertices.end as usize - n;
            let mean = offset[r.clone()].iter().sum::<Vec3>() / r.len() as f32;
            offset[r].iter_mut().for_each(|o| *o = mean);
        }
    }
    for (k, o) in offset.iter().enumerate() {
        full[n + k] = y0[n + k] + *o;
    }
}

/// The automatic initialization: the scan's mirror-symmetry plane gives the template's x
/// axis up to sign; 12 turns about it for each sign (with `--up`, only the turns whose up
/// is within 45° of it) start a short two-sided trimmed ICP with scale; the two best are
/// refined further and the lowest score is kept.
fn auto_init(template: &Template, region: &Region, frame: &ScanFrame, options: &Options, progress: &dyn Progress) -> Result<(Similarity, InitReport), RegisterError> {
    let neutral = &template.neutral.positions[..region.count];
    let tbvh = Bvh::new(neutral, &region.triangles);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(options.seed);
    let tsample: Vec<Vec3> = neutral.iter().step_by(12).copied().collect();
    let mut used: Vec<u32> = frame.scan.triangles.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    used.shuffle(&mut rng);
    let ssample: Vec<Vec3> = used.iter().take(1000).map(|&i| frame.positions[i as usize]).collect();

    let pca = |pts: &[Vec3]| -> (DVec3, DMat3, f64) {
        let m = pts.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / pts.len() as f64;
        let mut c = [[0.0; 3]; 3];
        for p in pts {
            let d = (p.as_dvec3() - m).to_array();
            for i in 0..3 {
                for j in 0..3 {
                    c[i][j] += d[i] * d[j];
                }
            }
        }
        let (vals, vecs) = jacobi_eigen::<3>(c);
        let mut idx = [0, 1, 2];
        idx.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
        let col = |k: usize| DVec3::new(vecs[0][idx[k]], vecs[1][idx[k]], vecs[2][idx[k]]);
        let rms = (vals.iter().sum::<f64>() / pts.len() as f64).sqrt();
        (m, DMat3::from_cols(col(0), col(1), col(2)), rms)
    };
    let (tm, _, tr) = pca(&tsample);
    let (sm, _, sr) = pca(&ssample);
    let s0 = (sr / tr).clamp(0.7, 1.4);

    // The face's bilateral symmetry fixes the template's x axis (its sagittal-plane
    // normal) up to sign; a head is not symmetric front/back or top/bottom, so the plane
    // found is the sagittal one. The remaining freedom, a turn about that normal, is
    // sampled every 30° and left to ICP, which is reliable over such small gaps.
    let (normal, symmetry_mm) = symmetry_plane(frame, &ssample);
    let mut rotations = Vec::new();
    for sign in [1.0, -1.0] {
        let base = rotation_between(DVec3::X, normal * sign);
        for k in 0..12 {
            let r = DMat3::from_axis_angle(normal * sign, k as f64 * std::f64::consts::PI / 6.0) * base;
            // With a given up axis only the starts whose up is within 45° of it remain.
            if options.up.is_some() && (r * DVec3::Y).y < std::f64::consts::FRAC_1_SQRT_2 {
                continue;
            }
            rotations.push(r);
        }
    }
    progress.start("register: orientation search", rotations.len() as u64 + 2);
    let mut scored: Vec<(f64, Similarity)> = rotations
        .par_iter()
        .map(|&r| {
            let s = Similarity { scale: s0, rotation: r, translation: sm - s0 * (r * tm) };
            let out = two_sided_icp(frame, &tbvh, &tsample, &ssample, s, 12, s0);
            progress.advance(1);
            out
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    if std::env::var_os("FACERIG_REGISTER_PROFILE").is_some() {
        for (sc, s) in &scored {
            eprintln!("start: score {:.3} mm scale {:.3} rotation {:?}", sc * 10.0, s.scale, glam::DQuat::from_mat3(&s.rotation));
        }
    }
    let tsample2: Vec<Vec3> = neutral.iter().step_by(5).copied().collect();
    let ssample2: Vec<Vec3> = used.iter().take(3000).map(|&i| frame.positions[i as usize]).collect();
    let mut refined: Vec<(f64, Similarity)> = scored
        .iter()
        .take(2)
        .collect::<Vec<_>>()
        .par_iter()
        .map(|&&(_, s)| {
            let out = two_sided_icp(frame, &tbvh, &tsample2, &ssample2, s, 15, s0);
            progress.advance(1);
            out
        })
        .collect();
    progress.finish();
    refined.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The runner-up is the best start that ended in a different pose (> 20° away).
    let best = refined[0];
    let runner_up = refined
        .iter()
        .chain(scored.iter())
        .filter(|(_, s)| (s.rotation.transpose() * best.1.rotation).to_cols_array().iter().zip(DMat3::IDENTITY.to_cols_array()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) > 0.35)
        .map(|r| r.0)
        .next();
    if !best.0.is_finite() {
        return Err(RegisterError::Failed(format!("{}: no orientation of the template matches the scan", frame.scan.path.display())));
    }
    Ok((
        best.1,
        InitReport {
            method: format!("auto (symmetry plane, {symmetry_mm:.2} mm mirror residual; {} turns about its normal)", rotations.len()),
            starts: rotations.len(),
            best_score_mm: best.0 * 10.0,
            runner_up_score_mm: runner_up.map(|v| v * 10.0),
            landmark_rms_mm: None,
        },
    ))
}

/// The scan's plane of mirror symmetry through its centroid: the unit normal and the
/// trimmed mean distance (mm) of the mirrored samples to the scan. 300 normals on a
/// hemisphere (Fibonacci), then a local search around the best with shrinking steps.
fn symmetry_plane(frame: &ScanFrame, sample: &[Vec3]) -> (DVec3, f64) {
    let c = sample.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / sample.len() as f64;
    let few: Vec<DVec3> = sample.iter().step_by(2).map(|p| p.as_dvec3()).collect();
    let cost = |n: DVec3, d: f64, pts: &[DVec3]| -> f64 {
        let mut e: Vec<f64> = pts
            .iter()
            .map(|&p| {
                let q = p - 2.0 * ((p - c).dot(n) - d) * n;
                frame.bvh.closest(q.as_vec3(), f32::INFINITY).map(|h| h.distance_squared.sqrt() as f64).unwrap_or(f64::INFINITY)
            })
            .collect();
        e.sort_by(f64::total_cmp);
        let keep = (e.len() as f64 * 0.7).ceil() as usize;
        e[..keep].iter().sum::<f64>() / keep as f64
    };
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let count = 300;
    let mut cands: Vec<(f64, DVec3)> = (0..count)
        .into_par_iter()
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / count as f64; // hemisphere z > 0
            let r = (1.0 - z * z).sqrt();
            let n = DVec3::new(r * (golden * i as f64).cos(), r * (golden * i as f64).sin(), z);
            (cost(n, 0.0, &few), n)
        })
        .collect();
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let pts: Vec<DVec3> = sample.iter().map(|p| p.as_dvec3()).collect();
    let mut best = (f64::INFINITY, DVec3::X, 0.0);
    for &(_, n0) in cands.iter().take(2) {
        let (mut n, mut d) = (n0, 0.0);
        let mut e = cost(n, d, &pts);
        for step in [0.08, 0.03, 0.01, 0.004] {
            let u = n.any_orthonormal_vector();
            let v = n.cross(u);
            let trials: Vec<(DVec3, f64)> = [(u, 0.0), (-u, 0.0), (v, 0.0), (-v, 0.0)]
                .iter()
                .map(|&(dir, _)| ((n + dir * step).normalize(), d))
                .chain([(n, d + step * 5.0), (n, d - step * 5.0)])
                .collect();
            for _ in 0..3 {
                let mut improved = false;
                for &(tn, td) in &trials {
                    let te = cost(tn, td, &pts);
                    if te < e {
                        (n, d, e) = (tn, td, te);
                        improved = true;
                    }
                }
                if !improved {
                    break;
                }
            }
        }
        if e < best.0 {
            best = (e, n, d);
        }
    }
    (best.1, best.0 * 10.0)
}

/// Two-sided trimmed ICP with scale from `start`; returns (score, similarity), the score
/// being the mean of the two directions' 80 %-trimmed RMS distances (cm).
fn two_sided_icp(frame: &ScanFrame, tbvh: &Bvh, tsample: &[Vec3], ssample: &[Vec3], start: Similarity, iterations: usize, s0: f64) -> (f64, Similarity) {
    let mut sim = start;
    let mut score = f64::INFINITY;
    for it in 0..=iterations {
        let inv = sim.inverse();
        // template → scan
        let mut pairs: Vec<(DVec3, DVec3, f64)> = Vec::with_capacity(tsample.len() + ssample.len());
        let mut d1 = Vec::with_capacity(tsample.len());
        for &x in tsample {
            if let Some(h) = frame.bvh.closest(sim.apply(x), f32::INFINITY) {
                let d = h.distance_squared.sqrt() as f64;
                d1.push(d);
                pairs.push((x.as_dvec3(), h.point.as_dvec3(), d));
            }
        }
        let mut d2 = Vec::with_capacity(ssample.len());
        for &y in ssample {
            if let Some(h) = tbvh.closest(inv.apply(y), f32::INFINITY) {
                let d = h.distance_squared.sqrt() as f64 * sim.scale;
                d2.push(d);
                pairs.push((h.point.as_dvec3(), y.as_dvec3(), d));
            }
        }
        let trimmed = |d: &mut Vec<f64>| -> (f64, f64) {
            if d.is_empty() {
                return (f64::INFINITY, f64::INFINITY);
            }
            d.sort_by(f64::total_cmp);
            let keep = (d.len() as f64 * 0.8).ceil() as usize;
            let rms = (d[..keep].iter().map(|x| x * x).sum::<f64>() / keep as f64).sqrt();
            (rms, d[keep - 1])
        };
        let (r1, c1) = trimmed(&mut d1);
        let (r2, c2) = trimmed(&mut d2);
        score = 0.5 * (r1 + r2);
        if it == iterations {
            break;
        }
        let cut = c1.max(c2);
        let (x, y, w): (Vec<DVec3>, Vec<DVec3>, Vec<f64>) = {
            let kept: Vec<_> = pairs.into_iter().filter(|p| p.2 <= cut).collect();
            (kept.iter().map(|p| p.0).collect(), kept.iter().map(|p| p.1).collect(), vec![1.0; kept.len()])
        };
        match umeyama(&x, &y, &w, true) {
            Some(mut s) => {
                // Partial overlap pulls the scale; keep it near the size ratio.
                s.scale = s.scale.clamp(0.7 * s0, 1.4 * s0);
                let mx = x.iter().sum::<DVec3>() / x.len() as f64;
                let my = y.iter().sum::<DVec3>() / y.len() as f64;
                s.translation = my - s.scale * (s.rotation * mx);
                sim = s;
            }
            None => return (f64::INFINITY, sim),
        }
    }
    (score, sim)
}
