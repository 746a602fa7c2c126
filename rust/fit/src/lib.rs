//! facerig-fit: the blendshape baselines of issue 5 and the evaluation they are judged
//! by (docs/baselines.md).
//!
//! - [`deformation_transfer`]: Sumner & Popović 2004 for meshes in correspondence, one
//!   sparse Cholesky factorization per subject reused for all 55 shapes.
//! - [`solver`]: bounded least squares in [0, 1] (active-set BVLS), the one weight solver.
//! - [`ebfr`]: example-based facial rigging (Li, Weise & Pauly 2010).
//! - [`eval`]: rigid alignment, weight solve and per-region errors of a scan.
//!
//! Plain data in, plain data out: nothing here reads or writes files.

pub mod deformation_transfer;
pub mod ebfr;
pub mod eval;
pub mod solver;
pub mod table;
mod triangles;

pub use deformation_transfer::{DtSetup, Transfer};
pub use eval::{reconstruct_and_measure, EvalSetup, Evaluator, Reconstruction, RegionError, Regions, Rigid, ShapeDeltas};
pub use solver::{bounded_least_squares, solve_box_qp};
pub use triangles::triangulate;

/// Dense per-vertex deltas (as the baselines return them) to sparse blendshapes, keeping
/// the vertices whose delta is longer than `threshold_cm` (the template's cleaning uses
/// `facerig_core::template::DELTA_THRESHOLD_CM`, 1e-4 cm).
pub fn sparse_shapes(names: &[&str], dense: &[Vec<glam::Vec3>], threshold_cm: f32) -> Vec<facerig_core::template::Blendshape> {
    assert_eq!(names.len(), dense.len(), "one name per shape");
    names
        .iter()
        .zip(dense)
        .map(|(name, d)| {
            let (indices, deltas) =
                d.iter().enumerate().filter(|(_, v)| v.length() > threshold_cm).map(|(i, v)| (i as u32, *v)).unzip();
            facerig_core::template::Blendshape { name: name.to_string(), indices, deltas }
        })
        .collect()
}

#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    #[error("{0} holds a non-finite value")]
    NotFinite(&'static str),
    #[error("matrix not positive definite: {0}")]
    NotPositiveDefinite(String),
    #[error("invalid input: {0}")]
    Invalid(String),
}

impl From<facerig_core::linalg::NotPositiveDefinite> for FitError {
    fn from(e: facerig_core::linalg::NotPositiveDefinite) -> Self {
        FitError::NotPositiveDefinite(e.to_string())
    }
}
