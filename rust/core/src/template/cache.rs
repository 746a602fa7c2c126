//! The binary template cache: one safetensors file under the user's cache directory,
//! keyed by the source's digest, so a warm load skips parsing 387 MB of OBJ text.
//! It holds the raw (uncleaned) data; cleaning is cheap and re-run on every load, so
//! a change of cleaning rules never needs a cache flush.

use super::{RawTemplate, TemplateError, VertexIndices};
use crate::mesh::{FaceRun, Mesh, Polygons};
use glam::{Vec2, Vec3};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Bump when the layout below changes: old files are then simply not found.
const LAYOUT_VERSION: &str = "3";

/// Environment variable overriding the cache directory.
pub const CACHE_ENV: &str = "FACERIG_CACHE_DIR";

pub fn cache_dir(explicit: Option<&Path>) -> Option<PathBuf> {
    explicit
        .map(Path::to_owned)
        .or_else(|| std::env::var_os(CACHE_ENV).map(PathBuf::from))
        .or_else(|| dirs::cache_dir().map(|d| d.join("facerig-usd")))
}

pub fn cache_file(dir: &Path, digest: &str) -> PathBuf {
    dir.join(format!("template-v{LAYOUT_VERSION}-{}.safetensors", &digest[..32.min(digest.len())]))
}

fn f32_bytes<T: bytemuck::Pod>(v: &[T]) -> &[u8] {
    bytemuck::cast_slice(v)
}

pub fn write(path: &Path, raw: &RawTemplate, digest: &str) -> Result<(), TemplateError> {
    let v = raw.neutral.vertex_count();
    let n_expr = raw.expression_names.len();
    let n_id = raw.identity_count;
    let m = &raw.neutral;
    let tensors: Vec<(&str, Dtype, Vec<usize>, &[u8])> = vec![
        ("neutral.positions", Dtype::F32, vec![v, 3], f32_bytes(&m.positions)),
        ("neutral.uvs", Dtype::F32, vec![m.uvs.len(), 2], f32_bytes(&m.uvs)),
        ("faces.offsets", Dtype::U32, vec![m.faces.offsets.len()], f32_bytes(&m.faces.offsets)),
        ("faces.vertices", Dtype::U32, vec![m.faces.vertices.len()], f32_bytes(&m.faces.vertices)),
        ("faces.uvs", Dtype::U32, vec![m.faces.uvs.len()], f32_bytes(&m.faces.uvs)),
        ("expressions.deltas", Dtype::F32, vec![n_expr, v, 3], f32_bytes(&raw.expression_deltas)),
        ("identities.deltas", Dtype::F32, vec![n_id, v, 3], f32_bytes(&raw.identity_deltas)),
    ];
    let views = tensors
        .into_iter()
        .map(|(name, dt, shape, data)| TensorView::new(dt, shape, data).map(|t| (name, t)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TemplateError::Cache { path: path.to_owned(), message: e.to_string() })?;
    let runs = |r: &[FaceRun]| serde_json::to_string(&r.iter().map(|x| (&x.name, x.first_face)).collect::<Vec<_>>()).unwrap();
    let meta: HashMap<String, String> = [
        ("layout", LAYOUT_VERSION.to_owned()),
        ("source_digest", digest.to_owned()),
        ("expression_names", serde_json::to_string(&raw.expression_names).unwrap()),
        ("vertex_indices", serde_json::to_string(&raw.vertex_indices).unwrap()),
        ("material_library", serde_json::to_string(&m.material_library).unwrap()),
        ("materials", runs(&m.materials)),
        ("groups", runs(&m.groups)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let bytes = safetensors::serialize(views, &Some(meta))
        .map_err(|e| TemplateError::Cache { path: path.to_owned(), message: e.to_string() })?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| TemplateError::io(dir, e))?;
    }
    crate::fsutil::write_atomically(path, |w| std::io::Write::write_all(w, &bytes)).map_err(|e| TemplateError::io(path, e))
}

/// Reads a cache file; `Ok(None)` when it is absent or does not match `digest`.
pub fn read(path: &Path, digest: &str) -> Result<Option<RawTemplate>, TemplateError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TemplateError::io(path, e)),
    };
    let bad = |message: String| TemplateError::Cache { path: path.to_owned(), message };
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("source_digest").map(String::as_str) != Some(digest) || meta.get("layout").map(String::as_str) != Some(LAYOUT_VERSION) {
        return Ok(None);
    }
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let tensor = |name: &str| st.tensor(name).map(|t| t.data()).map_err(|e| bad(format!("{name}: {e}")));
    let json = |name: &str| meta.get(name).cloned().ok_or_else(|| bad(format!("metadata {name} missing")));
    let parse_runs = |s: String| -> Result<Vec<FaceRun>, TemplateError> {
        let v: Vec<(String, u32)> = serde_json::from_str(&s).map_err(|e| bad(e.to_string()))?;
        Ok(v.into_iter().map(|(name, first_face)| FaceRun { name, first_face }).collect())
    };
    let neutral = Mesh {
        positions: bytemuck::pod_collect_to_vec::<u8, Vec3>(tensor("neutral.positions")?),
        uvs: bytemuck::pod_collect_to_vec::<u8, Vec2>(tensor("neutral.uvs")?),
        normals: Vec::new(),
        faces: Polygons {
            offsets: bytemuck::pod_collect_to_vec(tensor("faces.offsets")?),
            vertices: bytemuck::pod_collect_to_vec(tensor("faces.vertices")?),
            uvs: bytemuck::pod_collect_to_vec(tensor("faces.uvs")?),
            normals: Vec::new(),
        },
        material_library: serde_json::from_str(&json("material_library")?).map_err(|e| bad(e.to_string()))?,
        materials: parse_runs(json("materials")?)?,
        groups: parse_runs(json("groups")?)?,
    };
    let expression_names: Vec<String> =
        serde_json::from_str(&json("expression_names")?).map_err(|e| bad(e.to_string()))?;
    let vertex_indices: VertexIndices =
        serde_json::from_str(&json("vertex_indices")?).map_err(|e| bad(e.to_string()))?;
    let identity_deltas: Vec<Vec3> = bytemuck::pod_collect_to_vec(tensor("identities.deltas")?);
    let identity_count = identity_deltas.len() / neutral.vertex_count().max(1);
    Ok(Some(RawTemplate {
        expression_deltas: bytemuck::pod_collect_to_vec(tensor("expressions.deltas")?),
        neutral,
        expression_names,
        identity_deltas,
        identity_count,
        vertex_indices,
    }))
}
