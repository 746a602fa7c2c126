use std::path::PathBuf;

/// Registration errors name the input (file) and the place in it.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error("{}: {message}", path.display())]
    Scan { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Landmarks { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Albedo { path: PathBuf, message: String },
    #[error("registration failed: {0}")]
    Failed(String),
}
