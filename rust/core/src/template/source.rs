//! Where the template comes from: an unpacked `FaceXModel/` folder (as in the public
//! ICT-FaceKit repository) or the `FaceXModel.tar.xz` archive, read as a stream.

use super::TemplateError;
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};

/// Environment variable naming the template source.
pub const TEMPLATE_ENV: &str = "FACERIG_TEMPLATE";

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Folder,
    Archive,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Source {
    pub path: PathBuf,
    pub kind: SourceKind,
}

/// Finds the source: `explicit` (`--template`), then `$FACERIG_TEMPLATE`, then
/// `shared/ict-facekit/FaceXModel.tar.xz` beside the repository this binary was built
/// from or installed in.
pub fn locate(explicit: Option<&Path>) -> Result<Source, TemplateError> {
    let mut tried = Vec::new();
    let given = explicit.map(Path::to_owned).or_else(|| std::env::var_os(TEMPLATE_ENV).map(PathBuf::from));
    if let Some(path) = given {
        return classify(&path).ok_or(TemplateError::NotFound { tried: vec![path] });
    }
    for candidate in default_candidates() {
        if let Some(s) = classify(&candidate) {
            return Ok(s);
        }
        tried.push(candidate);
    }
    Err(TemplateError::NotFound { tried })
}

impl Source {
    /// The default source alone (ignoring `$FACERIG_TEMPLATE`): the archive in `shared/`.
    pub fn locate_default() -> Result<Source, TemplateError> {
        let candidates = default_candidates();
        candidates.iter().find_map(|c| classify(c)).ok_or(TemplateError::NotFound { tried: candidates })
    }

    pub fn locate(explicit: Option<&Path>) -> Result<Source, TemplateError> {
        locate(explicit)
    }
}

fn default_candidates() -> Vec<PathBuf> {
    let rel = Path::new("shared/ict-facekit/FaceXModel.tar.xz");
    let mut roots: Vec<PathBuf> = Vec::new();
    // The repository the crate was compiled in (rust/core → repo root → its parent).
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    if let Some(parent) = manifest.ancestors().nth(3) {
        roots.push(parent.to_owned());
    }
    // Ancestors of the executable and of the working directory, for moved checkouts.
    for start in [std::env::current_exe().ok(), std::env::current_dir().ok()].into_iter().flatten() {
        roots.extend(start.ancestors().skip(1).map(Path::to_owned));
    }
    let mut out: Vec<PathBuf> = Vec::new();
    for r in roots {
        let c = r.join(rel);
        if !out.contains(&c) {
            out.push(c);
        }
    }
    out
}

/// A folder holding `generic_neutral_mesh.obj` (either `FaceXModel/` itself or its
/// parent), or a `.tar.xz` file.
fn classify(path: &Path) -> Option<Source> {
    if path.is_dir() {
        for dir in [path.to_owned(), path.join("FaceXModel")] {
            if dir.join("generic_neutral_mesh.obj").is_file() {
                return Some(Source { path: dir, kind: SourceKind::Folder });
            }
        }
        None
    } else if path.is_file() {
        Some(Source { path: path.to_owned(), kind: SourceKind::Archive })
    } else {
        None
    }
}

impl Source {
    /// A digest that changes whenever the source does. For the archive it is the
    /// SHA-256 of its bytes (23 MB, fast); for a folder, of every file's name, size and
    /// modification time, since hashing 387 MB of OBJ text would dominate a warm load.
    pub fn digest(&self) -> Result<String, TemplateError> {
        let mut h = Sha256::new();
        match self.kind {
            SourceKind::Archive => {
                let mut f = std::fs::File::open(&self.path).map_err(|e| TemplateError::io(&self.path, e))?;
                let mut buf = vec![0u8; 1 << 20];
                loop {
                    let n = f.read(&mut buf).map_err(|e| TemplateError::io(&self.path, e))?;
                    if n == 0 {
                        break;
                    }
                    h.update(&buf[..n]);
                }
            }
            SourceKind::Folder => {
                h.update(b"folder-metadata-v1");
                for (name, path) in self.folder_files()? {
                    let meta = std::fs::metadata(&path).map_err(|e| TemplateError::io(&path, e))?;
                    let mtime = meta
                        .modified()
                        .ok()
                        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                        .map_or(0, |d| d.as_nanos());
                    h.update(name.as_bytes());
                    h.update(meta.len().to_le_bytes());
                    h.update(mtime.to_le_bytes());
                }
            }
        }
        Ok(hex(&h.finalize()))
    }

    fn folder_files(&self) -> Result<Vec<(String, PathBuf)>, TemplateError> {
        let mut files = Vec::new();
        let rd = std::fs::read_dir(&self.path).map_err(|e| TemplateError::io(&self.path, e))?;
        for entry in rd {
            let entry = entry.map_err(|e| TemplateError::io(&self.path, e))?;
            let path = entry.path();
            if path.is_file() {
                files.push((entry.file_name().to_string_lossy().into_owned(), path));
            }
        }
        files.sort();
        Ok(files)
    }

    /// Number of files the source holds (for progress bars), when cheap to know.
    pub fn file_count_hint(&self) -> u64 {
        match self.kind {
            SourceKind::Folder => self.folder_files().map(|f| f.len() as u64).unwrap_or(0),
            SourceKind::Archive => 160, // FaceXModel as published
        }
    }

    /// Calls `visit(file_name, display_path, bytes)` for every regular file of the model,
    /// streaming the archive entry by entry (nothing is unpacked to disk).
    pub fn for_each_file(
        &self,
        mut visit: impl FnMut(String, PathBuf, Vec<u8>) -> Result<(), TemplateError>,
    ) -> Result<(), TemplateError> {
        match self.kind {
            SourceKind::Folder => {
                for (name, path) in self.folder_files()? {
                    let bytes = std::fs::read(&path).map_err(|e| TemplateError::io(&path, e))?;
                    visit(name, path, bytes)?;
                }
            }
            SourceKind::Archive => {
                let file = std::fs::File::open(&self.path).map_err(|e| TemplateError::io(&self.path, e))?;
                let xz = xz2::read::XzDecoder::new(std::io::BufReader::with_capacity(1 << 20, file));
                walk_tar(xz, &self.path, visit)?;
            }
        }
        Ok(())
    }
}

/// Calls `visit(file_name, display_path, bytes)` for every regular file of a tar stream
/// (`path` names the archive in errors and display paths).
pub(crate) fn walk_tar(
    reader: impl Read,
    path: &Path,
    mut visit: impl FnMut(String, PathBuf, Vec<u8>) -> Result<(), TemplateError>,
) -> Result<(), TemplateError> {
    let bad = |e: std::io::Error| TemplateError::Archive { path: path.to_owned(), message: e.to_string() };
    let mut archive = tar::Archive::new(reader);
    for entry in archive.entries().map_err(bad)? {
        let mut entry = entry.map_err(bad)?;
        if !entry.header().entry_type().is_file() {
            continue;
        }
        let inner = entry.path().map_err(bad)?.into_owned();
        let Some(name) = inner.file_name().map(|n| n.to_string_lossy().into_owned()) else { continue };
        // The header's size is a claim: reserve at most 64 MiB up front (the largest
        // published file is 7 MB); a longer entry just grows.
        let mut bytes = Vec::with_capacity(entry.size().min(1 << 26) as usize);
        entry.read_to_end(&mut bytes).map_err(bad)?;
        visit(name, path.join(inner), bytes)?;
    }
    Ok(())
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
