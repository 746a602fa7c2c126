//! Errors of mesh reading and writing. Every error names the file and, where the
//! problem sits inside it, the line (text formats) or byte offset (binary formats),
//! so a user can open the file at the right place.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file a problem was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// 1-based line number in a text file.
    Line(usize),
    /// 0-based byte offset in a binary file.
    Byte(u64),
    /// The problem concerns the file as a whole.
    File,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(n) => write!(f, "line {n}"),
            Location::Byte(n) => write!(f, "byte {n}"),
            Location::File => Ok(()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("{}: cannot {action}: {source}", path.display())]
    Io { path: PathBuf, action: &'static str, #[source] source: std::io::Error },

    #[error("{}{}{location}: {message}", path.display(), if matches!(location, Location::File) { "" } else { ": " })]
    Malformed { path: PathBuf, location: Location, message: String },

    #[error("{}: unsupported mesh format (expected .obj, .ply or .stl)", path.display())]
    UnknownFormat { path: PathBuf },
}

impl MeshError {
    pub fn malformed(path: &Path, location: Location, message: impl Into<String>) -> Self {
        MeshError::Malformed { path: path.to_owned(), location, message: message.into() }
    }

    pub fn io(path: &Path, action: &'static str, source: std::io::Error) -> Self {
        MeshError::Io { path: path.to_owned(), action, source }
    }
}
