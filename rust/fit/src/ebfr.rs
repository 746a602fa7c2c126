//! Example-based facial rigging (Li, Weise & Pauly 2010), on meshes in the template's
//! topology (docs/baselines.md, "EBFR").
//!
//! Unknowns: the subject's blendshapes as per-triangle deformation-gradient offsets
//! `D_i,t` from the subject neutral (so shape `i` is the Poisson solve of `I + D_i`), and
//! the weights `α_ij` of every scan `j`. Scans are first rigidly aligned to the subject
//! neutral ([`crate::eval::rigid_align`] on the evaluation's rigid vertices). With
//! `R_j,t = ∇S_j,t − I` the scan's gradient offset and `D*_i,t = Q_i,t − I` the
//! deformation-transferred template shape (the prior), each outer iteration k:
//!
//! 1. **Shapes** (weights fixed), independently per triangle:
//!    `min Σ_j ‖R_j,t − Σ_i α_ij D_i,t‖²_F + β_k Σ_i w_i,t ‖D_i,t − D*_i,t‖²_F`, with
//!    `w_i,t = ((1 + ‖D*_i,t‖_F) / (κ + ‖D*_i,t‖_F))^θ` (strong where the template shape
//!    does not move: 100 at κ = 0.1, θ = 2), a 55 × 55 SPD system per triangle. Shapes
//!    no scan uses stay at the prior.
//! 2. **Back to vertices**: the Poisson solve of deformation transfer (same factored
//!    matrix, same anchors) with targets `I + D_i,t`.
//! 3. **Weights** (shapes fixed), per scan on the face-region vertices:
//!    `min ‖B α_j − (S_j − B_0)‖² + γ Σ_i (B ᵀB)_ii (α_ij − α*_ij)²`, `α ∈ [0, 1]`, by
//!    the bounded least-squares solver; `α*` are the initial weights (FACS labels), and
//!    the prior is scaled per shape by its own curvature so that γ is unit-free.
//!
//! Vertices outside the deformation-transfer region get the template delta.

use crate::deformation_transfer::Transfer;
use crate::eval::{rigid_align, EvalSetup, Rigid};
use crate::solver::{normal_equations, solve_box_qp, BoxOptions, DenseCholesky};
use crate::FitError;
use facerig_core::Template;
use glam::{DMat3, Mat3, Vec3};
use rayon::prelude::*;

/// Parameters of [`fit`]; the defaults are what docs/baselines.md reports.
#[derive(Clone, Debug, PartialEq)]
pub struct EbfrParams {
    /// Prior weight β per outer iteration (its length is the iteration count).
    pub betas: Vec<f64>,
    /// κ and θ of the per-triangle prior weights.
    pub kappa: f64,
    pub theta: f64,
    /// Relative strength γ of the pull of the weights towards the initial weights.
    pub gamma: f64,
    /// Rigidly align the scans to the subject neutral first.
    pub align: bool,
}

impl Default for EbfrParams {
    fn default() -> Self {
        EbfrParams { betas: vec![0.25, 0.15, 0.1, 0.05], kappa: 0.1, theta: 2.0, gamma: 0.1, align: true }
    }
}

/// What one outer iteration did.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationReport {
    pub beta: f64,
    pub gamma: f64,
    /// Mean per-vertex error (mm, face region) over the scans with the refined shapes
    /// and the weights before re-estimation.
    pub error_after_shapes_mm: f64,
    /// The same after the weights were re-estimated.
    pub error_after_weights_mm: f64,
    /// Mean |Δα| of the re-estimation.
    pub mean_weight_change: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct EbfrReport {
    /// Mean error of the initialization: transferred template shapes, initial weights.
    pub initial_error_mm: f64,
    pub iterations: Vec<IterationReport>,
    /// The scan → neutral alignment applied to each scan.
    pub alignments: Vec<Rigid>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct EbfrResult {
    /// The subject's blendshapes, dense deltas from the subject neutral (cm).
    pub blendshapes: Vec<Vec<Vec3>>,
    /// Final weights of every scan.
    pub weights: Vec<Vec<f32>>,
    pub report: EbfrReport,
}

/// EBFR for one subject from the template: builds the deformation transfer (factored
/// once) and the evaluation setup, then runs [`fit_with`].
pub fn fit(
    template: &Template,
    subject_neutral: &[Vec3],
    scans: &[Vec<Vec3>],
    initial_weights: &[Vec<f32>],
    params: &EbfrParams,
) -> Result<EbfrResult, FitError> {
    let transfer = Transfer::for_template(template, subject_neutral)?;
    let setup = EvalSetup::from_template(template);
    let v = template.vertex_count();
    let deltas: Vec<Vec<Vec3>> = template.blendshapes.par_iter().map(|b| b.dense(v)).collect();
    fit_with(&transfer, &deltas, &setup, scans, initial_weights, params)
}

/// EBFR with a prepared transfer and the template's dense deltas.
pub fn fit_with(
    transfer: &Transfer,
    template_deltas: &[Vec<Vec3>],
    setup: &EvalSetup,
    scans: &[Vec<Vec3>],
    initial_weights: &[Vec<f32>],
    params: &EbfrParams,
) -> Result<EbfrResult, FitError> {
    let v = transfer.vertex_count();
    let n = template_deltas.len();
    let j_count = scans.len();
    if initial_weights.len() != j_count {
        return Err(FitError::Dimension(format!("{} scans but {} weight vectors", j_count, initial_weights.len())));
    }
    if let Some(k) = scans.iter().position(|s| s.len() != v) {
        return Err(FitError::Dimension(format!("scan {k} has {} vertices, the template {v}", scans[k].len())));
    }
    if let Some(k) = initial_weights.iter().position(|w| w.len() != n) {
        return Err(FitError::Dimension(format!("weights of scan {k} have {} entries for {n} shapes", initial_weights[k].len())));
    }
    if let Some(k) = template_deltas.iter().position(|d| d.len() != v) {
        return Err(FitError::Dimension(format!("template delta {k} has {} vertices, not {v}", template_deltas[k].len())));
    }
    if scans.iter().flatten().any(|p| !p.is_finite()) {
        return Err(FitError::NotFinite("a scan"));
    }
    if params.betas.is_empty() || params.betas.iter().any(|&b| b.is_nan() || b <= 0.0) || params.gamma.is_nan() || params.gamma < 0.0 {
        return Err(FitError::Invalid(format!("EBFR parameters: betas {:?} must be positive, gamma {} ≥ 0", params.betas, params.gamma)));
    }
    let neutral = transfer.subject_neutral();

    // Align the scans.
    let alignments: Vec<Rigid> = if params.align {
        scans.par_iter().map(|s| rigid_align(s, &neutral, &setup.rigid_vertices)).collect::<Result<_, _>>()?
    } else {
        vec![Rigid::IDENTITY; j_count]
    };
    let scans: Vec<Vec<Vec3>> = scans.par_iter().zip(&alignments).map(|(s, a)| a.apply_all(s)).collect();

    let prior_anchor = |s: usize, a: usize| {
        let i = transfer.anchors()[a] as usize;
        (neutral[i] + template_deltas[s][i]).as_dvec3()
    };
    let outside = |s: usize, i: usize| template_deltas[s][i];

    // Initialization: the transferred template shapes and the initial weights.
    let template_refs: Vec<&[Vec3]> = template_deltas.iter().map(Vec::as_slice).collect();
    let mut shapes = transfer.transfer_deltas(&template_refs);
    let initial: Vec<Vec<f64>> = initial_weights.iter().map(|w| w.iter().map(|&x| (x as f64).clamp(0.0, 1.0)).collect()).collect();
    let mut alpha = initial.clone();
    let initial_error_mm = mean_error(&neutral, &shapes, &scans, &alpha, setup);

    let tris = transfer.triangles().len();
    let mut iterations = Vec::new();
    let mut offsets = vec![Mat3::ZERO; n * tris];
    for &beta in &params.betas {
        // 1. Shapes in gradient space, per triangle.
        let active: Vec<usize> = (0..n).filter(|&i| alpha.iter().any(|a| a[i] != 0.0)).collect();
        let na = active.len();
        let mut ata = vec![0.0f64; na * na];
        for (c, &ic) in active.iter().enumerate() {
            for (r, &ir) in active.iter().enumerate() {
                ata[c * na + r] = alpha.iter().map(|a| a[ir] * a[ic]).sum();
            }
        }
        // α restricted to the active shapes, one row per scan.
        let alpha_act: Vec<Vec<f64>> = alpha.iter().map(|a| active.iter().map(|&i| a[i]).collect()).collect();
        // With fewer scans than active shapes the per-triangle system
        // (W + αᵀα) Y = αᵀ E is solved through Woodbury's identity,
        // Y = W⁻¹αᵀ (I + α W⁻¹ αᵀ)⁻¹ E, a J × J system instead of na × na.
        let woodbury = j_count < na;
        let dim = if woodbury { j_count } else { na };
        offsets.par_chunks_mut(n).enumerate().for_each_init(
            || (DenseCholesky::with_capacity(dim), vec![0.0f64; dim * dim], vec![0.0f64; dim * 9]),
            |(chol, m, rhs), (t, out)| {
                let prior: Vec<DMat3> =
                    (0..n).map(|i| transfer.template_gradient_of_delta(&template_deltas[i], t) - DMat3::IDENTITY).collect();
                for i in 0..n {
                    out[i] = prior[i].as_mat3();
                }
                if na == 0 {
                    return;
                }
                // Per active shape: prior offset (9 numbers) and prior weight β w_i,t.
                let prior_act: Vec<[f64; 9]> = active.iter().map(|&i| prior[i].to_cols_array()).collect();
                let weight: Vec<f64> = prior_act
                    .iter()
                    .map(|p| {
                        let norm = p.iter().map(|x| x * x).sum::<f64>().sqrt();
                        beta * ((1.0 + norm) / (params.kappa + norm)).powf(params.theta)
                    })
                    .collect();
                // E_j = R_j − Σ_i α_ij D*_i: what the prior leaves unexplained in scan j.
                let e: Vec<[f64; 9]> = scans
                    .iter()
                    .zip(&alpha_act)
                    .map(|(s, a)| {
                        let mut r = (transfer.subject_gradient_at(s, t) - DMat3::IDENTITY).to_cols_array();
                        for (k, &ak) in a.iter().enumerate() {
                            if ak != 0.0 {
                                r.iter_mut().zip(&prior_act[k]).for_each(|(x, p)| *x -= ak * p);
                            }
                        }
                        r
                    })
                    .collect();
                // Y (na × 9): the correction of the prior, D = D* + Y.
                let mut y = vec![[0.0f64; 9]; na];
                if woodbury {
                    for j1 in 0..j_count {
                        for j2 in 0..=j1 {
                            let mut v = if j1 == j2 { 1.0 } else { 0.0 };
                            for k in 0..na {
                                v += alpha_act[j1][k] * alpha_act[j2][k] / weight[k];
                            }
                            m[j2 * dim + j1] = v;
                            m[j1 * dim + j2] = v;
                        }
                    }
                    for (j, ej) in e.iter().enumerate() {
                        for c in 0..9 {
                            rhs[c * dim + j] = ej[c];
                        }
                    }
                    chol.factor(m, dim).expect("I + αW⁻¹αᵀ is positive definite");
                    chol.solve_many(rhs, 9);
                    for (k, yk) in y.iter_mut().enumerate() {
                        for c in 0..9 {
                            let s: f64 = (0..j_count).map(|j| alpha_act[j][k] * rhs[c * dim + j]).sum();
                            yk[c] = s / weight[k];
                        }
                    }
                } else {
                    m.copy_from_slice(&ata);
                    for k in 0..na {
                        m[k * na + k] += weight[k];
                        for c in 0..9 {
                            rhs[c * na + k] = (0..j_count).map(|j| alpha_act[j][k] * e[j][c]).sum();
                        }
                    }
                    // SPD by construction (αᵀα ⪰ 0 plus a positive diagonal).
                    chol.factor(m, na).expect("W + αᵀα is positive definite");
                    chol.solve_many(rhs, 9);
                    for (k, yk) in y.iter_mut().enumerate() {
                        for c in 0..9 {
                            yk[c] = rhs[c * na + k];
                        }
                    }
                }
                for (k, &i) in active.iter().enumerate() {
                    let mut cols = [0.0f32; 9];
                    for c in 0..9 {
                        cols[c] = (prior_act[k][c] + y[k][c]) as f32;
                    }
                    out[i] = Mat3::from_cols_array(&cols);
                }
            },
        );

        // 2. Back to vertices.
        shapes = transfer.solve(n, |s, t| DMat3::IDENTITY + offsets[t * n + s].as_dmat3(), prior_anchor, outside);
        let error_after_shapes_mm = mean_error(&neutral, &shapes, &scans, &alpha, setup);

        // 3. Weights, per scan.
        let (a, rows) = face_matrix(&shapes, setup);
        let (h, _) = normal_equations(&a, rows, n, &vec![0.0; rows]);
        let mut hp = h.clone();
        for i in 0..n {
            hp[i * n + i] += params.gamma * h[i * n + i];
        }
        let new_alpha: Vec<Vec<f64>> = scans
            .par_iter()
            .zip(&initial)
            .map(|(scan, a0)| {
                let b = face_rhs(scan, &neutral, setup);
                let mut g = crate::solver::at_b(&a, rows, n, &b);
                for i in 0..n {
                    g[i] += params.gamma * h[i * n + i] * a0[i];
                }
                solve_box_qp(&hp, &g, &vec![0.0; n], &vec![1.0; n], None, &BoxOptions::default()).map(|s| s.x)
            })
            .collect::<Result<_, _>>()?;
        let change = new_alpha.iter().zip(&alpha).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs())).sum::<f64>()
            / (j_count * n).max(1) as f64;
        alpha = new_alpha;
        let error_after_weights_mm = mean_error(&neutral, &shapes, &scans, &alpha, setup);
        iterations.push(IterationReport { beta, gamma: params.gamma, error_after_shapes_mm, error_after_weights_mm, mean_weight_change: change });
    }

    Ok(EbfrResult {
        blendshapes: shapes,
        weights: alpha.iter().map(|a| a.iter().map(|&x| x as f32).collect()).collect(),
        report: EbfrReport { initial_error_mm, iterations, alignments },
    })
}

/// Column-major `3·|face| × n` matrix of the shapes on the face region.
fn face_matrix(shapes: &[Vec<Vec3>], setup: &EvalSetup) -> (Vec<f64>, usize) {
    let face = setup.face.clone();
    let rows = 3 * face.len();
    let mut a = vec![0.0f64; rows * shapes.len()];
    a.par_chunks_mut(rows).zip(shapes).for_each(|(col, s)| {
        for (k, i) in face.clone().enumerate() {
            col[3 * k..3 * k + 3].copy_from_slice(&s[i as usize].as_dvec3().to_array());
        }
    });
    (a, rows)
}

fn face_rhs(scan: &[Vec3], neutral: &[Vec3], setup: &EvalSetup) -> Vec<f64> {
    setup.face.clone().flat_map(|i| (scan[i as usize] - neutral[i as usize]).as_dvec3().to_array()).collect()
}

/// Mean per-vertex error (mm) over the face region and the scans.
fn mean_error(neutral: &[Vec3], shapes: &[Vec<Vec3>], scans: &[Vec<Vec3>], alpha: &[Vec<f64>], setup: &EvalSetup) -> f64 {
    if scans.is_empty() {
        return 0.0;
    }
    let total: f64 = scans
        .par_iter()
        .zip(alpha)
        .map(|(scan, a)| {
            setup
                .face
                .clone()
                .map(|i| {
                    let i = i as usize;
                    let mut p = neutral[i].as_dvec3();
                    for (s, &w) in shapes.iter().zip(a) {
                        if w != 0.0 {
                            p += w * s[i].as_dvec3();
                        }
                    }
                    10.0 * p.distance(scan[i].as_dvec3())
                })
                .sum::<f64>()
                / setup.face.len() as f64
        })
        .sum();
    total / scans.len() as f64
}
