//! The evaluation protocol (docs/design.md#evaluation; docs/baselines.md): a scan is
//! rigidly aligned to the subject's neutral (Kabsch, no scale) on the rigid vertices,
//! the blending weights are solved by bounded least squares in [0, 1] on the face region
//! (part `Face`, vertices 0–9408), and the error is the mean per-vertex Euclidean
//! distance in millimetres over the face region, overall and per region.

use crate::solver::{at_b, normal_equations, solve_box_qp, BoxOptions};
use crate::FitError;
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::{DMat3, DVec3, Vec3};
use std::ops::Range;

/// A rotation and translation: `p ↦ rotation · p + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Rigid {
    pub const IDENTITY: Rigid = Rigid { rotation: DMat3::IDENTITY, translation: DVec3::ZERO };

    pub fn apply(&self, p: Vec3) -> Vec3 {
        (self.rotation * p.as_dvec3() + self.translation).as_vec3()
    }

    pub fn apply_all(&self, points: &[Vec3]) -> Vec<Vec3> {
        points.iter().map(|&p| self.apply(p)).collect()
    }

    pub fn inverse(&self) -> Rigid {
        let rt = self.rotation.transpose();
        Rigid { rotation: rt, translation: -(rt * self.translation) }
    }

    /// Rotation angle in degrees.
    pub fn angle_degrees(&self) -> f64 {
        let c = ((self.rotation.x_axis.x + self.rotation.y_axis.y + self.rotation.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }
}

/// The rigid transform (no scale) that best maps `from[i]` onto `to[i]` over `indices`
/// in the least-squares sense (Kabsch / Procrustes, reflection excluded).
pub fn rigid_align(from: &[Vec3], to: &[Vec3], indices: &[u32]) -> Result<Rigid, FitError> {
    if from.len() != to.len() {
        return Err(FitError::Dimension(format!("rigid alignment: {} points onto {}", from.len(), to.len())));
    }
    if indices.len() < 3 {
        return Err(FitError::Invalid(format!("rigid alignment needs at least 3 points, got {}", indices.len())));
    }
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= from.len()) {
        return Err(FitError::Dimension(format!("rigid alignment: vertex {bad} of {}", from.len())));
    }
    let k = indices.len() as f64;
    let (mut cp, mut cq) = (DVec3::ZERO, DVec3::ZERO);
    for &i in indices {
        cp += from[i as usize].as_dvec3();
        cq += to[i as usize].as_dvec3();
    }
    cp /= k;
    cq /= k;
    if !cp.is_finite() || !cq.is_finite() {
        return Err(FitError::NotFinite("rigid alignment points"));
    }
    // Cross-covariance H = Σ (p − p̄)(q − q̄)ᵀ.
    let mut h = faer::Mat::<f64>::zeros(3, 3);
    for &i in indices {
        let p = from[i as usize].as_dvec3() - cp;
        let q = to[i as usize].as_dvec3() - cq;
        for r in 0..3 {
            for c in 0..3 {
                h[(r, c)] += p[r] * q[c];
            }
        }
    }
    let svd = h.svd().map_err(|e| FitError::Invalid(format!("rigid alignment SVD: {e:?}")))?;
    let (u, v) = (svd.U(), svd.V());
    let to_d = |m: faer::MatRef<'_, f64>| {
        DMat3::from_cols(
            DVec3::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
            DVec3::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
            DVec3::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
        )
    };
    let (u, v) = (to_d(u), to_d(v));
    // R = V diag(1, 1, sign det(V Uᵀ)) Uᵀ.
    let s = (v * u.transpose()).determinant().signum();
    let rotation = v * DMat3::from_diagonal(DVec3::new(1.0, 1.0, s)) * u.transpose();
    Ok(Rigid { rotation, translation: cq - rotation * cp })
}

/// Anything that gives a blendshape's non-zero deltas: the template's sparse
/// [`Blendshape`], or a dense delta per vertex (`Vec<Vec3>`).
pub trait ShapeDeltas: Sync {
    fn for_each_delta(&self, f: &mut dyn FnMut(u32, Vec3));
}

impl ShapeDeltas for Blendshape {
    fn for_each_delta(&self, f: &mut dyn FnMut(u32, Vec3)) {
        for (&i, &d) in self.indices.iter().zip(&self.deltas) {
            f(i, d);
        }
    }
}

impl ShapeDeltas for Vec<Vec3> {
    fn for_each_delta(&self, f: &mut dyn FnMut(u32, Vec3)) {
        for (i, &d) in self.iter().enumerate() {
            if d != Vec3::ZERO {
                f(i as u32, d);
            }
        }
    }
}

impl ShapeDeltas for &[Vec3] {
    fn for_each_delta(&self, f: &mut dyn FnMut(u32, Vec3)) {
        for (i, &d) in self.iter().enumerate() {
            if d != Vec3::ZERO {
                f(i as u32, d);
            }
        }
    }
}

/// The evaluation regions of the face, defined once on the template and carried to
/// every subject by vertex index (docs/baselines.md, "Regions").
#[derive(Clone, Debug, PartialEq)]
pub struct Regions {
    pub names: Vec<&'static str>,
    /// Region of each face-region vertex (index into `names`).
    pub of_vertex: Vec<u8>,
}

/// The region names, in report order; `other` is what lies beyond every seed's radius
/// (forehead top, temples, ears, under the chin).
pub const REGION_NAMES: [&str; 7] = ["brows", "eyes", "nose", "mouth", "cheeks", "jaw", "other"];
/// Each region's seed radius (cm), in the order of [`REGION_NAMES`].
pub const REGION_RADII_CM: [f32; 6] = [2.0, 1.5, 1.8, 1.5, 3.0, 2.0];

impl Regions {
    /// Nearest-seed regions on the template neutral. Seeds are the 68 Multi-PIE
    /// landmarks: brows 17–26, eyes 36–47, nose 27–35, mouth 48–67, jaw 3–13 (the lower
    /// contour and chin); cheeks have no landmarks, so their seeds are midpoints of
    /// landmark pairs per side: (eye bottom 41, mouth corner 48), (outer eye 36, contour
    /// 2), (nose wing 31, contour 3), (41, contour 1), mirrored (46/54, 45/14, 35/13,
    /// 46/15). Each face-region vertex takes the region of the seed with the smallest
    /// distance relative to its region's radius ([`REGION_RADII_CM`]), or `other` when
    /// that exceeds 1.
    pub fn from_template(template: &Template, face: Range<u32>) -> Regions {
        let lm = template.landmarks();
        let p = &template.neutral.positions;
        let at = |k: usize| p[lm[k] as usize];
        let mut seeds: Vec<(Vec3, u8)> = Vec::new();
        let mut add = |range: std::ops::RangeInclusive<usize>, region: u8| {
            for k in range {
                seeds.push((at(k), region));
            }
        };
        add(17..=26, 0);
        add(36..=47, 1);
        add(27..=35, 2);
        add(48..=67, 3);
        add(3..=13, 5);
        for (a, b) in [(41, 48), (36, 2), (31, 3), (41, 1), (46, 54), (45, 14), (35, 13), (46, 15)] {
            seeds.push(((at(a) + at(b)) * 0.5, 4));
        }
        let other = (REGION_NAMES.len() - 1) as u8;
        let of_vertex = face
            .map(|i| {
                let q = p[i as usize];
                let (rel, region) = seeds
                    .iter()
                    .map(|&(s, r)| (s.distance(q) / REGION_RADII_CM[r as usize], r))
                    .fold((f32::MAX, other), |best, c| if c.0 < best.0 { c } else { best });
                if rel <= 1.0 {
                    region
                } else {
                    other
                }
            })
            .collect();
        Regions { names: REGION_NAMES.to_vec(), of_vertex }
    }

    /// Vertex count of each region.
    pub fn sizes(&self) -> Vec<usize> {
        let mut n = vec![0; self.names.len()];
        self.of_vertex.iter().for_each(|&r| n[r as usize] += 1);
        n
    }
}

/// What the evaluation measures on: rigid vertices, the face region and its regions.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSetup {
    /// Vertices the scan is rigidly aligned on.
    pub rigid_vertices: Vec<u32>,
    /// The vertices weights are solved on and errors measured over (contiguous).
    pub face: Range<u32>,
    pub regions: Regions,
}

/// Rigid vertices are kept when no template shape moves them by more than this (cm).
pub const RIGID_MAX_MOTION_CM: f32 = 0.01;

impl EvalSetup {
    /// Face region = part `Face`; rigid vertices = `idx_to_rigid_verts` less those a
    /// template shape moves by more than [`RIGID_MAX_MOTION_CM`] (0.1 mm): 784 of the
    /// 1,487 (`jawOpen` moves some of the listed mouth-socket vertices by 3.9 cm, which
    /// would pull an open-mouth scan's alignment).
    pub fn from_template(template: &Template) -> EvalSetup {
        let face = template.part("Face").expect("Face part").vertices.clone();
        let mut motion = vec![0.0f32; template.vertex_count()];
        for b in &template.blendshapes {
            for (&i, d) in b.indices.iter().zip(&b.deltas) {
                motion[i as usize] = motion[i as usize].max(d.length());
            }
        }
        let rigid_vertices = template
            .vertex_indices
            .idx_to_rigid_verts
            .iter()
            .copied()
            .filter(|&i| motion[i as usize] <= RIGID_MAX_MOTION_CM)
            .collect();
        let regions = Regions::from_template(template, face.clone());
        EvalSetup { rigid_vertices, face, regions }
    }
}

/// One region's error.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionError {
    pub name: &'static str,
    pub vertices: usize,
    pub error_mm: f64,
}

/// The result of reconstructing one scan.
#[derive(Clone, Debug, PartialEq)]
pub struct Reconstruction {
    /// One weight per blendshape, in [0, 1].
    pub weights: Vec<f32>,
    /// Mean per-vertex Euclidean distance over the face region, mm.
    pub error_mm: f64,
    pub per_region: Vec<RegionError>,
    /// The scan → neutral alignment that was applied.
    pub alignment: Rigid,
    /// Per face-region vertex distance, mm.
    pub per_vertex_mm: Vec<f32>,
}

/// Reconstructs scans of one subject from one set of blendshapes: `H = AᵀA` is formed
/// once, each scan then costs an alignment, `Aᵀb` and a 55-variable box QP.
pub struct Evaluator<'a> {
    setup: &'a EvalSetup,
    neutral: Vec<Vec3>,
    /// Column-major `3·|face| × n` matrix of the deltas on the face region.
    a: Vec<f64>,
    h: Vec<f64>,
    shapes: usize,
}

impl<'a> Evaluator<'a> {
    pub fn new<S: ShapeDeltas>(neutral: &[Vec3], blendshapes: &[S], setup: &'a EvalSetup) -> Result<Evaluator<'a>, FitError> {
        if (setup.face.end as usize) > neutral.len() {
            return Err(FitError::Dimension(format!(
                "the face region ends at vertex {}, the neutral has {}",
                setup.face.end,
                neutral.len()
            )));
        }
        let f0 = setup.face.start;
        let rows = 3 * setup.face.len();
        let n = blendshapes.len();
        let mut a = vec![0.0f64; rows * n];
        for (j, s) in blendshapes.iter().enumerate() {
            let col = &mut a[j * rows..(j + 1) * rows];
            s.for_each_delta(&mut |i, d| {
                if setup.face.contains(&i) {
                    let r = 3 * (i - f0) as usize;
                    col[r] = d.x as f64;
                    col[r + 1] = d.y as f64;
                    col[r + 2] = d.z as f64;
                }
            });
        }
        if a.iter().any(|v| !v.is_finite()) {
            return Err(FitError::NotFinite("blendshape deltas"));
        }
        let (h, _) = normal_equations(&a, rows, n, &vec![0.0; rows]);
        Ok(Evaluator { setup, neutral: neutral.to_vec(), a, h, shapes: n })
    }

    /// Aligns `scan` to the neutral, solves the weights and measures the error.
    pub fn measure(&self, scan: &[Vec3]) -> Result<Reconstruction, FitError> {
        if scan.len() != self.neutral.len() {
            return Err(FitError::Dimension(format!("scan has {} vertices, the neutral {}", scan.len(), self.neutral.len())));
        }
        let alignment = rigid_align(scan, &self.neutral, &self.setup.rigid_vertices)?;
        let aligned = alignment.apply_all(scan);
        self.measure_aligned(&aligned, alignment)
    }

    /// Solves and measures a scan that is already in the neutral's frame.
    pub fn measure_aligned(&self, aligned: &[Vec3], alignment: Rigid) -> Result<Reconstruction, FitError> {
        let face = self.setup.face.clone();
        let rows = 3 * face.len();
        let mut b = vec![0.0f64; rows];
        for (k, i) in face.clone().enumerate() {
            let d = (aligned[i as usize] - self.neutral[i as usize]).as_dvec3();
            b[3 * k..3 * k + 3].copy_from_slice(&d.to_array());
        }
        if b.iter().any(|v| !v.is_finite()) {
            return Err(FitError::NotFinite("scan"));
        }
        let g = at_b(&self.a, rows, self.shapes, &b);
        let n = self.shapes;
        let w = solve_box_qp(&self.h, &g, &vec![0.0; n], &vec![1.0; n], None, &BoxOptions::default())?.x;
        // Residual r = A w − b per vertex.
        let mut r = b.iter().map(|v| -v).collect::<Vec<_>>();
        for (j, &wj) in w.iter().enumerate() {
            if wj != 0.0 {
                for (ri, aij) in r.iter_mut().zip(&self.a[j * rows..(j + 1) * rows]) {
                    *ri += aij * wj;
                }
            }
        }
        let per_vertex_mm: Vec<f32> = r.chunks_exact(3).map(|c| (10.0 * DVec3::from_slice(c).length()) as f32).collect();
        let regions = &self.setup.regions;
        let mut sum = vec![0.0f64; regions.names.len()];
        let mut count = vec![0usize; regions.names.len()];
        for (k, &e) in per_vertex_mm.iter().enumerate() {
            let g = regions.of_vertex.get(k).copied().unwrap_or((regions.names.len() - 1) as u8) as usize;
            sum[g] += e as f64;
            count[g] += 1;
        }
        let error_mm = per_vertex_mm.iter().map(|&e| e as f64).sum::<f64>() / per_vertex_mm.len().max(1) as f64;
        let per_region = regions
            .names
            .iter()
            .enumerate()
            .map(|(g, &name)| RegionError { name, vertices: count[g], error_mm: if count[g] > 0 { sum[g] / count[g] as f64 } else { 0.0 } })
            .collect();
        Ok(Reconstruction { weights: w.iter().map(|&v| v as f32).collect(), error_mm, per_region, alignment, per_vertex_mm })
    }
}

/// The whole protocol for one scan: align `scan` to `neutral`, solve the weights of
/// `blendshapes` in [0, 1], measure. For many scans of one subject use [`Evaluator`].
pub fn reconstruct_and_measure<S: ShapeDeltas>(
    neutral: &[Vec3],
    blendshapes: &[S],
    scan: &[Vec3],
    setup: &EvalSetup,
) -> Result<Reconstruction, FitError> {
    Evaluator::new(neutral, blendshapes, setup)?.measure(scan)
}
