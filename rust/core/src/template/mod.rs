//! The ICT-FaceKit template: neutral, 55 blendshapes (the 53 `expressions` of
//! `vertex_indices.json` in that order, then `PupilDilate_L`, `PupilDilate_R`), 100
//! identity modes, 17 parts, 68 landmarks and the vertex sets of `vertex_indices.json`.

mod cache;
mod clean;
mod parts;
mod read;
mod source;

pub use cache::{content_digest, CACHE_ENV};
pub use clean::{Blendshape, ShapeCleaning, DELTA_THRESHOLD_CM};
pub use parts::{part_of_vertex, Part};
pub use source::{Source, SourceKind, TEMPLATE_ENV};

use crate::mesh::{Mesh, MeshError};
use crate::progress::Progress;
use glam::Vec3;
use std::path::{Path, PathBuf};

/// The neutral mesh's file name inside `FaceXModel/`.
pub const NEUTRAL_FILE: &str = "generic_neutral_mesh.obj";
/// The two blendshapes that follow the 53 `expressions`.
pub const PUPIL_SHAPES: [&str; 2] = ["PupilDilate_L", "PupilDilate_R"];
pub const BLENDSHAPE_COUNT: usize = 55;

#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    #[error(
        "ICT-FaceKit template not found (tried: {}).\n  Get it by cloning the public ICT-FaceKit repository \
         (its FaceXModel/ folder) and pass `--template PATH/FaceXModel`, or set {TEMPLATE_ENV}=PATH \
         (a FaceXModel folder or FaceXModel.tar.xz).",
        tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    NotFound { tried: Vec<PathBuf> },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("{}: cannot read the archive: {message}", path.display())]
    Archive { path: PathBuf, message: String },
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("{}: missing {file} ({why})", source_path.display())]
    Missing { source_path: PathBuf, file: String, why: &'static str },
    #[error("{}: broken template cache: {message}", path.display())]
    Cache { path: PathBuf, message: String },
}

impl TemplateError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        TemplateError::Io { path: path.to_owned(), source }
    }
}

/// `vertex_indices.json`, as published.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VertexIndices {
    pub expressions: Vec<String>,
    #[serde(default)]
    pub fitting_expressions: Vec<String>,
    #[serde(default)]
    pub incompatibilities: Vec<serde_json::Value>,
    pub idx_to_fitting_verts: Vec<u32>,
    pub idx_to_rigid_verts: Vec<u32>,
    pub idx_to_lap_rigid_verts: Vec<u32>,
    pub idx_to_landmark_verts: Vec<u32>,
    pub idx_to_rigid_landmark_idx: Vec<u32>,
}

/// What the files hold, before cleaning: the form the cache stores.
pub(crate) struct RawTemplate {
    pub neutral: Mesh,
    /// The 55 blendshape names, in blendshape order.
    pub expression_names: Vec<String>,
    /// `55 × V` dense deltas (shape − neutral), uncleaned.
    pub expression_deltas: Vec<Vec3>,
    pub identity_count: usize,
    /// `K × V` identity modes (identity_k − neutral).
    pub identity_deltas: Vec<Vec3>,
    pub vertex_indices: VertexIndices,
}

/// How the template reached memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LoadOrigin {
    /// Parsed from the source files (and the cache written).
    Source,
    /// Read from the binary cache.
    Cache,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CachePolicy {
    /// Read the cache when it matches the source, write it after a cold load.
    #[default]
    Use,
    /// Ignore an existing cache and write a fresh one.
    Refresh,
    /// Neither read nor write a cache.
    Off,
}

#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// `--template`; else `$FACERIG_TEMPLATE`; else the archive in `shared/`.
    pub template: Option<PathBuf>,
    pub cache: CachePolicy,
    /// Else `$FACERIG_CACHE_DIR`; else the user's cache dir.
    pub cache_dir: Option<PathBuf>,
}

#[derive(Clone, Debug)]
pub struct Template {
    pub source: Source,
    /// SHA-256 identifying the source (see [`Source::digest`]).
    pub digest: String,
    pub origin: LoadOrigin,
    /// The cache file used or written, if any.
    pub cache_file: Option<PathBuf>,
    pub neutral: Mesh,
    /// The 55 cleaned blendshapes in project order.
    pub blendshapes: Vec<Blendshape>,
    pub cleaning: Vec<ShapeCleaning>,
    pub identity_count: usize,
    identity_deltas: Vec<Vec3>,
    pub parts: Vec<Part>,
    pub vertex_indices: VertexIndices,
}

impl Template {
    /// Locates and loads the template (see [`LoadOptions`]).
    pub fn load(options: &LoadOptions, progress: &dyn Progress) -> Result<Template, TemplateError> {
        let source = source::locate(options.template.as_deref())?;
        let digest = source.digest()?;
        let cache_file = match options.cache {
            CachePolicy::Off => None,
            _ => cache::cache_dir(options.cache_dir.as_deref()).map(|d| cache::cache_file(&d, &digest)),
        };
        let cached = match (&cache_file, options.cache) {
            // A damaged cache is not the user's problem: say which file, and rebuild it
            // from the source.
            (Some(path), CachePolicy::Use) => match cache::read(path, &digest) {
                Ok(raw) => raw,
                Err(e) => {
                    eprintln!("warning: {e}; rebuilding it from {}", source.path.display());
                    None
                }
            },
            _ => None,
        };
        let from_source = |progress: &dyn Progress| -> Result<RawTemplate, TemplateError> {
            let raw = read::read_source(&source, progress)?;
            if let Some(path) = &cache_file {
                // The cache is an optimisation: failing to write it only costs speed.
                if let Err(e) = cache::write(path, &raw, &digest) {
                    eprintln!("warning: template cache not written: {e}");
                }
            }
            Ok(raw)
        };
        if let Some(raw) = cached {
            let path = cache_file.clone().expect("read from a cache file");
            match Template::from_raw(raw, source.clone(), digest.clone(), LoadOrigin::Cache, cache_file.clone()) {
                Ok(t) => return Ok(t),
                // Its digest matched but its contents do not make a template: the cache's
                // fault (written by a faulty build), not the source's.
                Err(e) => eprintln!("warning: {}: broken template cache: {e}; rebuilding it from {}", path.display(), source.path.display()),
            }
        }
        let raw = from_source(progress)?;
        Template::from_raw(raw, source, digest, LoadOrigin::Source, cache_file)
    }

    fn from_raw(
        raw: RawTemplate,
        source: Source,
        digest: String,
        origin: LoadOrigin,
        cache_file: Option<PathBuf>,
    ) -> Result<Template, TemplateError> {
        let parts = parts::template_parts();
        parts::check_parts(&parts, &raw.neutral)
            .map_err(|message| TemplateError::Invalid { path: source.path.join(NEUTRAL_FILE), message })?;
        let v = raw.neutral.vertex_count();
        let (blendshapes, cleaning) = raw
            .expression_names
            .iter()
            .enumerate()
            .map(|(k, name)| clean::clean(name, &raw.expression_deltas[k * v..(k + 1) * v], &parts))
            .unzip();
        let vi = &raw.vertex_indices;
        for (what, list) in [
            ("idx_to_fitting_verts", &vi.idx_to_fitting_verts),
            ("idx_to_rigid_verts", &vi.idx_to_rigid_verts),
            ("idx_to_lap_rigid_verts", &vi.idx_to_lap_rigid_verts),
            ("idx_to_landmark_verts", &vi.idx_to_landmark_verts),
        ] {
            if let Some(bad) = list.iter().find(|&&i| i as usize >= v) {
                return Err(TemplateError::Invalid {
                    path: source.path.join("vertex_indices.json"),
                    message: format!("{what} holds vertex {bad}, the neutral has {v} vertices"),
                });
            }
        }
        Ok(Template {
            source,
            digest,
            origin,
            cache_file,
            neutral: raw.neutral,
            blendshapes,
            cleaning,
            identity_count: raw.identity_count,
            identity_deltas: raw.identity_deltas,
            parts,
            vertex_indices: raw.vertex_indices,
        })
    }

    pub fn vertex_count(&self) -> usize {
        self.neutral.vertex_count()
    }

    /// Identity mode `k` (identity_k − neutral), one delta per vertex.
    pub fn identity_mode(&self, k: usize) -> &[Vec3] {
        let v = self.vertex_count();
        &self.identity_deltas[k * v..(k + 1) * v]
    }

    pub fn blendshape_names(&self) -> Vec<&str> {
        self.blendshapes.iter().map(|b| b.name.as_str()).collect()
    }

    pub fn blendshape(&self, name: &str) -> Option<&Blendshape> {
        self.blendshapes.iter().find(|b| b.name == name)
    }

    pub fn part(&self, name: &str) -> Option<&Part> {
        self.parts.iter().find(|p| p.name == name)
    }

    /// The 68 landmark vertices, Multi-PIE order.
    pub fn landmarks(&self) -> &[u32] {
        &self.vertex_indices.idx_to_landmark_verts
    }

    /// A short identifier for files and USD metadata.
    pub fn id(&self) -> String {
        format!("ict-facekit-facexmodel@{}", &self.digest[..12])
    }
}

/// Entry points for the fuzzer (rust/fuzz): the cache and archive readers on bytes.
#[doc(hidden)]
pub mod fuzzing {
    use super::{cache, source, RawTemplate, TemplateError, VertexIndices};
    use crate::mesh::{obj, FaceRun, Mesh, Polygons};
    use glam::{Vec2, Vec3};
    use std::path::Path;

    const DIGEST: &str = "fuzz-source-digest";

    fn tiny() -> RawTemplate {
        let neutral = Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::ONE],
            uvs: vec![Vec2::ZERO, Vec2::X, Vec2::Y, Vec2::ONE],
            normals: Vec::new(),
            colors: Vec::new(),
            faces: Polygons { offsets: vec![0, 3, 6], vertices: vec![0, 1, 2, 1, 3, 2], uvs: vec![0, 1, 2, 1, 3, 2], normals: Vec::new() },
            material_library: Some("m.mtl".into()),
            materials: vec![FaceRun { name: "skin".into(), first_face: 0 }],
            groups: vec![FaceRun { name: "face".into(), first_face: 0 }],
        };
        RawTemplate {
            neutral,
            expression_names: vec!["jawOpen".into(), "eyeBlink_L".into()],
            expression_deltas: (0..8).map(|i| Vec3::splat(i as f32 * 0.1)).collect(),
            identity_count: 1,
            identity_deltas: vec![Vec3::X; 4],
            vertex_indices: VertexIndices { expressions: vec!["jawOpen".into()], idx_to_landmark_verts: vec![0, 1], ..Default::default() },
        }
    }

    /// A valid cache file of a 4-vertex template.
    pub fn cache_seed() -> Vec<u8> {
        cache::serialize(Path::new("seed.safetensors"), &tiny(), DIGEST).expect("serializable")
    }

    /// The cache reader on `bytes`: `Ok(true)` when it would be used.
    pub fn read_cache(bytes: &[u8]) -> Result<bool, TemplateError> {
        Ok(cache::parse(bytes, Path::new("fuzz.safetensors"), DIGEST)?.is_some())
    }

    /// A tar holding what the archive holds, in miniature: two OBJs and vertex_indices.json.
    pub fn archive_seed() -> Vec<u8> {
        let mut b = tar::Builder::new(Vec::new());
        let mut add = |name: &str, body: &[u8]| {
            let mut h = tar::Header::new_gnu();
            h.set_size(body.len() as u64);
            h.set_mode(0o644);
            h.set_cksum();
            b.append_data(&mut h, format!("FaceXModel/{name}"), body).expect("in memory");
        };
        let obj = b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl skin\nf 1/1 2/2 3/3\n";
        add(super::NEUTRAL_FILE, obj);
        add("shapes/jawOpen.obj", b"v 0 -1 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n");
        add("vertex_indices.json", serde_json::to_string(&tiny().vertex_indices).unwrap().as_bytes());
        b.into_inner().expect("in memory")
    }

    /// The archive reader's tar walk on `bytes` (uncompressed tar), each `.obj` parsed
    /// and `vertex_indices.json` decoded as a cold load does. Returns the files read.
    pub fn read_archive(bytes: &[u8]) -> Result<usize, TemplateError> {
        let mut n = 0;
        let path = Path::new("fuzz.tar");
        source::walk_tar(std::io::Cursor::new(bytes), path, |name, p, body| {
            n += 1;
            if name.ends_with(".obj") {
                obj::parse(&body, &p)?;
            } else if name == "vertex_indices.json" {
                serde_json::from_slice::<VertexIndices>(&body)
                    .map_err(|e| TemplateError::Invalid { path: p.clone(), message: e.to_string() })?;
            }
            Ok(())
        })?;
        Ok(n)
    }

    /// The xz layer too (`FaceXModel.tar.xz` as given).
    pub fn read_archive_xz(bytes: &[u8]) -> Result<usize, TemplateError> {
        let mut n = 0;
        let xz = xz2::read::XzDecoder::new(std::io::Cursor::new(bytes));
        source::walk_tar(xz, Path::new("fuzz.tar.xz"), |_, _, _| {
            n += 1;
            Ok(())
        })?;
        Ok(n)
    }
}
