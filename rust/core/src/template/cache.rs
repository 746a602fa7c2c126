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
/// 4: a `content_digest` (XXH3-64 of every tensor's bytes and every other metadata
/// entry) checked on load, so a file edited or damaged in place is never used.
const LAYOUT_VERSION: &str = "4";

/// The tensors, in the order the content digest hashes them.
const TENSORS: [&str; 7] =
    ["neutral.positions", "neutral.uvs", "faces.offsets", "faces.vertices", "faces.uvs", "expressions.deltas", "identities.deltas"];

/// XXH3-64 of the tensors' bytes (in the order given, each with its length) and of every
/// metadata entry but the digest itself (sorted by key), as 16 hex digits: the check every
/// safetensors cache of the project (this one, the assembly's) records and verifies on load.
pub fn content_digest<'a>(tensors: impl IntoIterator<Item = &'a [u8]>, meta: &HashMap<String, String>) -> String {
    use std::hash::Hasher;
    let mut h = twox_hash::XxHash3_64::with_seed(0);
    for t in tensors {
        h.write(&(t.len() as u64).to_le_bytes());
        h.write(t);
    }
    let mut keys: Vec<&String> = meta.keys().filter(|k| k.as_str() != "content_digest").collect();
    keys.sort();
    for k in keys {
        for part in [k.as_bytes(), meta[k].as_bytes()] {
            h.write(&(part.len() as u64).to_le_bytes());
            h.write(part);
        }
    }
    format!("{:016x}", h.finish())
}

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
    let bytes = serialize(path, raw, digest)?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| TemplateError::io(dir, e))?;
    }
    crate::fsutil::write_atomically(path, |w| std::io::Write::write_all(w, &bytes)).map_err(|e| TemplateError::io(path, e))
}

/// The cache file's bytes (`path` only names it in errors).
pub(crate) fn serialize(path: &Path, raw: &RawTemplate, digest: &str) -> Result<Vec<u8>, TemplateError> {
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
    let data: Vec<&[u8]> = tensors.iter().map(|t| t.3).collect();
    let views = tensors
        .into_iter()
        .map(|(name, dt, shape, data)| TensorView::new(dt, shape, data).map(|t| (name, t)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TemplateError::Cache { path: path.to_owned(), message: e.to_string() })?;
    let runs = |r: &[FaceRun]| serde_json::to_string(&r.iter().map(|x| (&x.name, x.first_face)).collect::<Vec<_>>()).unwrap();
    let mut meta: HashMap<String, String> = [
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
    debug_assert!(TENSORS.iter().zip(&views).all(|(a, (b, _))| a == b));
    meta.insert("content_digest".to_owned(), content_digest(data, &meta));
    safetensors::serialize(views, &Some(meta)).map_err(|e| TemplateError::Cache { path: path.to_owned(), message: e.to_string() })
}

/// Reads a cache file; `Ok(None)` when it is absent or made for another source or
/// layout; `Err(Cache)` when it is damaged (not safetensors, a tensor missing or of the
/// wrong size, its content digest not matching: edited in place).
pub fn read(path: &Path, digest: &str) -> Result<Option<RawTemplate>, TemplateError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TemplateError::Cache { path: path.to_owned(), message: format!("cannot read it: {e}") }),
    };
    parse(&bytes, path, digest)
}

/// [`read`] on the file's bytes.
pub(crate) fn parse(bytes: &[u8], path: &Path, digest: &str) -> Result<Option<RawTemplate>, TemplateError> {
    let bad = |message: String| TemplateError::Cache { path: path.to_owned(), message };
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("source_digest").map(String::as_str) != Some(digest) || meta.get("layout").map(String::as_str) != Some(LAYOUT_VERSION) {
        return Ok(None);
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
    let tensor = |name: &str| st.tensor(name).map(|t| t.data()).map_err(|e| bad(format!("{name}: {e}")));
    let data = TENSORS.iter().map(|n| tensor(n)).collect::<Result<Vec<_>, _>>()?;
    let Some(recorded) = meta.get("content_digest") else { return Err(bad("no content digest".into())) };
    let actual = content_digest(data, &meta);
    if *recorded != actual {
        return Err(bad(format!("its contents changed since it was written (content digest {actual}, recorded {recorded})")));
    }
    let json = |name: &str| meta.get(name).cloned().ok_or_else(|| bad(format!("metadata {name} missing")));
    let parse_runs = |s: String| -> Result<Vec<FaceRun>, TemplateError> {
        let v: Vec<(String, u32)> = serde_json::from_str(&s).map_err(|e| bad(e.to_string()))?;
        Ok(v.into_iter().map(|(name, first_face)| FaceRun { name, first_face }).collect())
    };
    let neutral = Mesh {
        positions: bytemuck::pod_collect_to_vec::<u8, Vec3>(tensor("neutral.positions")?),
        uvs: bytemuck::pod_collect_to_vec::<u8, Vec2>(tensor("neutral.uvs")?),
        normals: Vec::new(),
        colors: Vec::new(),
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
    let expression_deltas: Vec<Vec3> = bytemuck::pod_collect_to_vec(tensor("expressions.deltas")?);
    let v = neutral.vertex_count();
    let identity_count = identity_deltas.len() / v.max(1);
    if v == 0 || identity_deltas.len() != identity_count * v || expression_deltas.len() != expression_names.len() * v {
        return Err(bad(format!(
            "tensor sizes disagree: {v} vertices, {} expression and {} identity deltas for {} expressions",
            expression_deltas.len(),
            identity_deltas.len(),
            expression_names.len()
        )));
    }
    let f = &neutral.faces;
    let corners_ok = f.offsets.first() == Some(&0)
        && f.offsets.windows(2).all(|w| w[0] < w[1])
        && f.offsets.last().is_some_and(|&n| n as usize == f.vertices.len())
        && (f.uvs.is_empty() || f.uvs.len() == f.vertices.len())
        && f.vertices.iter().all(|&i| (i as usize) < v)
        && f.uvs.iter().all(|&i| (i as usize) < neutral.uvs.len());
    if !corners_ok {
        return Err(bad("face tensors inconsistent with the vertex and uv counts".into()));
    }
    Ok(Some(RawTemplate {
        expression_deltas,
        neutral,
        expression_names,
        identity_deltas,
        identity_count,
        vertex_indices,
    }))
}

#[cfg(test)]
mod tests {
    use super::super::fuzzing::{cache_seed, read_cache};

    #[test]
    fn a_cache_edited_in_place_is_refused_as_the_cache() {
        let good = cache_seed();
        assert!(read_cache(&good).unwrap());
        // Two floats changed, same size: the last two of the identity deltas.
        let mut bad = good.clone();
        let n = bad.len();
        bad[n - 8..n - 4].copy_from_slice(&0.67f32.to_le_bytes());
        bad[n - 4..].copy_from_slice(&1.5f32.to_le_bytes());
        let e = read_cache(&bad).unwrap_err().to_string();
        assert!(e.starts_with("fuzz.safetensors: broken template cache: its contents changed"), "{e}");
        // Truncated, or not safetensors at all: the cache is blamed too.
        for b in [&good[..good.len() / 2], &b"garbage"[..]] {
            let e = read_cache(b).unwrap_err().to_string();
            assert!(e.contains("broken template cache"), "{e}");
        }
    }

    /// The digest's share of a warm load, on the real cache (run by hand:
    /// `cargo test --release -p facerig-core --lib cache_load_cost -- --ignored --nocapture`).
    #[test]
    #[ignore = "needs the real template cache; a measurement"]
    fn cache_load_cost() {
        let dir = super::cache_dir(None).unwrap();
        let file = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("template-v4-"))
            .expect("a v4 cache (run any command once)");
        let bytes = std::fs::read(&file).unwrap();
        let digest = safetensors::SafeTensors::read_metadata(&bytes).unwrap().1.metadata().clone().unwrap()["source_digest"].clone();
        let mut load = Vec::new();
        let mut hash = Vec::new();
        for _ in 0..7 {
            let t = std::time::Instant::now();
            let raw = super::read(&file, &digest).unwrap().unwrap();
            load.push(t.elapsed().as_secs_f64() * 1e3);
            let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
            let meta = safetensors::SafeTensors::read_metadata(&bytes).unwrap().1.metadata().clone().unwrap();
            let t = std::time::Instant::now();
            let data: Vec<&[u8]> = super::TENSORS.iter().map(|n| st.tensor(n).unwrap().data()).collect();
            std::hint::black_box(super::content_digest(data, &meta));
            hash.push(t.elapsed().as_secs_f64() * 1e3);
            drop(raw);
        }
        load.sort_by(f64::total_cmp);
        hash.sort_by(f64::total_cmp);
        println!("{} ({} MB): read + parse + digest median {:.1} ms, the digest alone median {:.1} ms", file.display(), bytes.len() / 1_000_000, load[3], hash[3]);
    }
}
