//! facerig-synth: a synthetic capture database with the structure of the paper's
//! light-stage data, simulated from ICT-FaceKit (docs/synth.md).

pub mod facs;
pub mod generate;
pub mod perform;
pub mod population;
pub mod skin;
pub mod stats;
pub mod subject;
pub mod truth;

pub use generate::{generate, SynthOptions};
pub use population::Population;

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

impl SynthError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        SynthError::Io { path: path.to_owned(), source }
    }
}
