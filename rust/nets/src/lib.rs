//! facerig-nets: the blendshape generation networks of Li et al. 2020
//! (docs/design.md#blendshape-model) — inference in candle, the training-data export the PyTorch
//! training package (`scripts/facerig_train`) reads, and weight loading.
//!
//! - [`face`]: the face region's geometry images, sampling taps, branches, regularizer weights.
//! - [`pack`]: the training pack (`facerig-usd train-data`).
//! - [`model`]: the networks (candle), built from the config in each weight file.
//! - [`conv`]: the networks' convolutions on the CPU (implicit GEMM over pixel-major maps).
//! - [`predictor`]: a subject's learned blendshapes from its neutral.

pub mod compact;
pub mod conv;
pub mod eval;
pub mod face;
pub mod model;
pub mod pack;
pub mod predictor;
pub mod resample;
pub mod smooth;
pub mod strain;
pub mod texture;

pub use model::{Generator, UpsampleImpl, WeightPredictor};
pub use predictor::{models_dir, Predictor, Stage};

use std::path::PathBuf;

/// Geometry-image resolution of the generator's input and output (docs/blendshape-nets.md).
pub const DEFAULT_RESOLUTION: usize = 64;
/// Resolution of the blending weight predictor's input (the expression scan's offset).
pub const DEFAULT_BWP_RESOLUTION: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum NetsError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Dataset(#[from] facerig_core::dataset::DatasetError),
    #[error("{0}")]
    Invalid(String),
    #[error("{}: {message}", path.display())]
    Model { path: PathBuf, message: String },
    #[error("network: {0}")]
    Candle(#[from] candle_core::Error),
}
