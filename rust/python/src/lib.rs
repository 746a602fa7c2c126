//! `facerig._facerig`: the native module of the `facerig` Python package.
//!
//! Everything here is a thin layer over the crates the CLI uses. `generate` builds a
//! `GenerateSpec` and runs the pipeline (`rust/pipeline`) the CLI's `generate` and
//! `batch` run, so a rig made from Python is the CLI's rig byte for byte, whatever the
//! pipeline does next (assembly, registration, dynamic textures, texture networks). Long calls release the GIL; arrays cross
//! the boundary without copies where the memory layouts allow it.

use facerig_pipeline::spec::{DEFAULT_SEED, DEFAULT_SIGMA};
use facerig_pipeline::{GenerateSpec, Method};
use facerig_core::mesh::{Mesh as CoreMesh, MeshError, Polygons};
use facerig_core::progress::Silent;
use facerig_core::rig::Rig as CoreRig;
use facerig_core::template::{CachePolicy, LoadOptions, Template as CoreTemplate};
use facerig_usd_writer::{Format, LayerInfo, WriteError};
use glam::Vec3;
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList, PyType};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

// ---------------------------------------------------------------- errors

/// The Python exception for a Rust error, with the CLI's message (`{e:#}`: the context
/// chain joined by ": "). Files that cannot be read or written raise `facerig.FileError`
/// (also an `OSError`), everything else `facerig.InputError` (also a `ValueError`); both
/// are `facerig.FacerigError`. The classes live in `facerig/_errors.py` so that they can
/// have two bases, which pyo3's `create_exception!` cannot give.
fn py_err(e: anyhow::Error) -> PyErr {
    let io = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some()
            || matches!(c.downcast_ref::<MeshError>(), Some(MeshError::Io { .. }))
            || matches!(c.downcast_ref::<WriteError>(), Some(WriteError::Write { .. }))
            // A texture that is not there (a damaged one is an InputError).
            || matches!(c.downcast_ref::<WriteError>(), Some(WriteError::Texture { path, .. }) if !path.exists())
    });
    raise(if io { "FileError" } else { "InputError" }, format!("{e:#}"))
}

fn raise(class: &str, message: String) -> PyErr {
    Python::attach(|py| {
        let ty = py
            .import("facerig._errors")
            .and_then(|m| m.getattr(class))
            .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
        match ty {
            Ok(ty) => PyErr::from_type(ty, message),
            // Only when the package is broken: still say what went wrong.
            Err(_) => PyValueError::new_err(message),
        }
    })
}

fn input_error(message: impl Into<String>) -> PyErr {
    raise("InputError", message.into())
}

type Result<T> = std::result::Result<T, PyErr>;

trait OrPy<T> {
    fn or_py(self) -> Result<T>;
}

impl<T, E: Into<anyhow::Error>> OrPy<T> for std::result::Result<T, E> {
    fn or_py(self) -> Result<T> {
        self.map_err(|e| py_err(e.into()))
    }
}

// ---------------------------------------------------------------- arrays

/// A float32 (rows, 3) array's data as points, borrowed (no copy) when it is
/// C-contiguous; `what` names the argument in errors.
fn points_of<'py>(a: &Bound<'py, PyAny>, what: &str, rows: Option<usize>) -> Result<numpy::PyReadonlyArray2<'py, f32>> {
    let Ok(u) = a.cast::<PyUntypedArray>() else {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a numpy.ndarray of float32 with shape (N, 3), got {}",
            a.get_type().name()?
        )));
    };
    let dtype = u.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<f32>(a.py())) {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected dtype float32, got {} (convert with numpy.asarray(x, dtype=numpy.float32))",
            dtype.str()?
        )));
    }
    let shape = u.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(input_error(format!("{what}: expected shape (N, 3), got {shape:?}")));
    }
    if let Some(n) = rows {
        if shape[0] != n {
            return Err(input_error(format!("{what}: {} points where the template has {n}", shape[0])));
        }
    }
    let arr = a.cast::<PyArray2<f32>>()?.readonly();
    Ok(arr)
}

/// The points of a borrowed array: a view when C-contiguous, else one copy.
fn with_points<R>(arr: &numpy::PyReadonlyArray2<'_, f32>, f: impl FnOnce(&[Vec3]) -> R) -> R {
    match arr.as_slice() {
        Ok(s) => f(bytemuck::cast_slice(s)),
        Err(_) => {
            let owned: Vec<f32> = arr.as_array().iter().copied().collect();
            f(bytemuck::cast_slice(&owned))
        }
    }
}

/// Points as a new (N, 3) float32 array that takes over the Vec's buffer (no copy).
fn points_array<'py>(py: Python<'py>, points: Vec<Vec3>) -> Bound<'py, PyArray2<f32>> {
    let n = points.len();
    let flat: Vec<f32> = match bytemuck::allocation::try_cast_vec(points) {
        Ok(v) => v,
        Err((_, points)) => bytemuck::cast_slice(&points).to_vec(),
    };
    Array2::from_shape_vec((n, 3), flat).expect("n × 3 values").into_pyarray(py)
}

/// Marks an array read-only (a cached array handed out many times must not be edited).
fn read_only<'py, T>(a: Bound<'py, T>) -> PyResult<Bound<'py, T>> {
    a.as_any().call_method1("setflags", (false,))?;
    Ok(a)
}

fn digest_points(points: &[Vec3]) -> String {
    facerig_pipeline::hex(&Sha256::digest(bytemuck::cast_slice::<Vec3, u8>(points)))
}

// ---------------------------------------------------------------- template

fn load_template(path: Option<PathBuf>, cache: bool) -> anyhow::Result<CoreTemplate> {
    let options = LoadOptions { template: path, cache: if cache { CachePolicy::Use } else { CachePolicy::Off }, cache_dir: None };
    Ok(CoreTemplate::load(&options, &Silent)?)
}

/// The default template (FACERIG_TEMPLATE or shared/), loaded once per process.
static DEFAULT_TEMPLATE: Mutex<Option<Arc<CoreTemplate>>> = Mutex::new(None);

fn default_template(py: Python<'_>) -> Result<Arc<CoreTemplate>> {
    if let Some(t) = DEFAULT_TEMPLATE.lock().unwrap().as_ref() {
        return Ok(t.clone());
    }
    let t = Arc::new(py.detach(|| load_template(None, true)).or_py()?);
    *DEFAULT_TEMPLATE.lock().unwrap() = Some(t.clone());
    Ok(t)
}

/// The ICT-FaceKit template: neutral mesh, parts, identity PCA, 55 blendshapes.
#[pyclass(module = "facerig._facerig", frozen)]
struct Template {
    inner: Arc<CoreTemplate>,
}

#[pymethods]
impl Template {
    /// Loads the template. `path`: a FaceXModel folder, a clone of ICT-FaceKit or
    /// FaceXModel.tar.xz; None: $FACERIG_TEMPLATE, then shared/ict-facekit beside the
    /// repository (the CLI's default, loaded once per process). `cache`: use the binary
    /// cache (~/.cache/facerig-usd, $FACERIG_CACHE_DIR).
    #[staticmethod]
    #[pyo3(signature = (path=None, cache=true))]
    fn load(py: Python<'_>, path: Option<PathBuf>, cache: bool) -> Result<Template> {
        if path.is_none() && cache {
            return Ok(Template { inner: default_template(py)? });
        }
        let t = py.detach(|| load_template(path, cache)).or_py()?;
        Ok(Template { inner: Arc::new(t) })
    }

    /// Template id (name and digest prefix), as the rig's layer metadata records it.
    #[getter]
    fn id(&self) -> String {
        self.inner.id()
    }

    /// SHA-256 of the template's source.
    #[getter]
    fn digest(&self) -> String {
        self.inner.digest.clone()
    }

    #[getter]
    fn vertex_count(&self) -> usize {
        self.inner.vertex_count()
    }

    #[getter]
    fn identity_count(&self) -> usize {
        self.inner.identity_count
    }

    /// The 55 blendshape names in project order.
    #[getter]
    fn blendshape_names(&self) -> Vec<String> {
        self.inner.blendshape_names().into_iter().map(String::from).collect()
    }

    /// Part names (one USD Mesh each) in template order.
    #[getter]
    fn parts(&self) -> Vec<String> {
        self.inner.parts.iter().map(|p| p.name.to_string()).collect()
    }

    /// The template's neutral as a Mesh (its faces and UVs).
    #[getter]
    fn neutral(&self, py: Python<'_>) -> Result<Mesh> {
        Mesh::from_core(py, self.inner.neutral.clone(), Source::None)
    }

    /// A random identity of the template's PCA, as `facerig-usd sample` makes it:
    /// coefficients ~ N(0, sigma²) from a ChaCha8 stream seeded with `seed`. The Mesh
    /// remembers the seed, so `generate` records it as the CLI does without --scan.
    #[pyo3(signature = (seed, sigma=1.0))]
    fn sample_identity(&self, py: Python<'_>, seed: u64, sigma: f32) -> Result<Mesh> {
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(input_error("sigma must be a finite number ≥ 0"));
        }
        let t = self.inner.clone();
        let (_, mesh) = py.detach(|| facerig_core::identity::sample_identity(&t, seed, sigma));
        let digest = digest_points(&mesh.positions);
        Mesh::from_core(py, mesh, Source::Sample { seed, sigma, digest })
    }

    fn __repr__(&self) -> String {
        format!("Template({}, {} vertices, {} blendshapes)", self.inner.id(), self.inner.vertex_count(), self.inner.blendshapes.len())
    }
}

// ---------------------------------------------------------------- mesh

/// Where a Mesh's points came from, so `generate` can record what the CLI records.
/// `digest` is of the points when they were made: an edited array is not that source.
#[derive(Clone)]
enum Source {
    File { path: PathBuf, digest: String },
    Sample { seed: u64, sigma: f32, digest: String },
    None,
}

/// A polygon mesh: points as a (N, 3) float32 array, faces as USD-style counts and
/// indices.
#[pyclass(module = "facerig._facerig", frozen)]
struct Mesh {
    positions: Py<PyArray2<f32>>,
    /// Everything but the positions (faces, UVs, normals, groups).
    rest: CoreMesh,
    source: Source,
}

impl Mesh {
    fn from_core(py: Python<'_>, mut mesh: CoreMesh, source: Source) -> Result<Mesh> {
        let positions = points_array(py, std::mem::take(&mut mesh.positions)).unbind();
        Ok(Mesh { positions, rest: mesh, source })
    }

    /// The mesh with its current points (one copy: the writers take a core Mesh).
    fn to_core(&self, py: Python<'_>) -> Result<CoreMesh> {
        let arr = self.positions.bind(py).readonly();
        let mut mesh = self.rest.clone();
        mesh.positions = with_points(&arr, |p| p.to_vec());
        Ok(mesh)
    }

    /// The source if the points are still the ones it gave.
    fn unchanged_source(&self, py: Python<'_>) -> Source {
        let arr = self.positions.bind(py).readonly();
        let now = with_points(&arr, digest_points);
        match &self.source {
            Source::File { digest, .. } | Source::Sample { digest, .. } if *digest == now => self.source.clone(),
            _ => Source::None,
        }
    }
}

#[pymethods]
impl Mesh {
    /// A mesh from points ((N, 3) float32, kept as given: no copy) and optional faces
    /// (`face_counts[f]` corners each, `face_indices` the corners' vertex ids).
    #[new]
    #[pyo3(signature = (positions, face_counts=None, face_indices=None))]
    fn new(positions: &Bound<'_, PyAny>, face_counts: Option<Vec<u32>>, face_indices: Option<Vec<u32>>) -> Result<Mesh> {
        let n = points_of(positions, "positions", None)?.as_array().nrows();
        let mut rest = CoreMesh::default();
        match (face_counts, face_indices) {
            (None, None) => {}
            (Some(counts), Some(indices)) => {
                let total: u64 = counts.iter().map(|&c| c as u64).sum();
                if total != indices.len() as u64 {
                    return Err(input_error(format!("face_counts add up to {total} corners but face_indices has {}", indices.len())));
                }
                if let Some(c) = counts.iter().find(|&&c| c < 3) {
                    return Err(input_error(format!("a face has {c} corners (at least 3)")));
                }
                if let Some(i) = indices.iter().find(|&&i| i as usize >= n) {
                    return Err(input_error(format!("face_indices: vertex {i} is out of range ({n} points)")));
                }
                let mut offsets = Vec::with_capacity(counts.len() + 1);
                offsets.push(0u32);
                for c in counts {
                    offsets.push(offsets.last().unwrap() + c);
                }
                rest.faces = Polygons { offsets, vertices: indices, ..Default::default() };
            }
            _ => return Err(input_error("face_counts and face_indices go together")),
        }
        Ok(Mesh { positions: positions.cast::<PyArray2<f32>>()?.clone().unbind(), rest, source: Source::None })
    }

    /// The points, (N, 3) float32: the mesh's own array (edits change the mesh).
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.positions.bind(py).clone()
    }

    #[getter]
    fn vertex_count(&self, py: Python<'_>) -> usize {
        self.positions.bind(py).shape()[0]
    }

    #[getter]
    fn face_count(&self) -> usize {
        self.rest.faces.len()
    }

    /// Corners per face, (F,) uint32.
    #[getter]
    fn face_counts<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<u32>> {
        let o = &self.rest.faces.offsets;
        o.windows(2).map(|w| w[1] - w[0]).collect::<Vec<u32>>().into_pyarray(py)
    }

    /// Vertex id of every corner, face after face, (sum(face_counts),) uint32.
    #[getter]
    fn face_indices<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<u32>> {
        self.rest.faces.vertices.clone().into_pyarray(py)
    }

    /// The faces fan-triangulated, (T, 3) uint32 (for rendering).
    fn triangles<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<u32>> {
        let f = &self.rest.faces;
        let tris: Vec<u32> = f.triangle_corners().flat_map(|c| c.map(|k| f.vertices[k])).collect();
        let n = tris.len() / 3;
        Array2::from_shape_vec((n, 3), tris).expect("3 per triangle").into_pyarray(py)
    }

    /// Where the points came from: the file, "sampled identity (seed S, sigma σ)", or
    /// None (made from an array, or edited since).
    #[getter]
    fn source(&self, py: Python<'_>) -> Option<String> {
        match self.unchanged_source(py) {
            Source::File { path, .. } => Some(path.display().to_string()),
            Source::Sample { seed, sigma, .. } => Some(format!("sampled identity (seed {seed}, sigma {sigma})")),
            Source::None => None,
        }
    }

    /// Writes an OBJ, or a binary little-endian PLY (with faces when the mesh has
    /// them), chosen by the extension, as `facerig-usd sample` does.
    fn write(&self, py: Python<'_>, path: PathBuf) -> Result<()> {
        let mesh = self.to_core(py)?;
        py.detach(|| facerig_core::mesh::write_mesh(&mesh, &path)).or_py()
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!("Mesh({} vertices, {} faces)", self.vertex_count(py), self.face_count())
    }
}

/// Reads an OBJ, PLY or STL mesh (by extension), as the CLI reads scans.
#[pyfunction]
fn read_mesh(py: Python<'_>, path: PathBuf) -> Result<Mesh> {
    let mesh = py.detach(|| facerig_core::mesh::read_mesh(&path)).or_py()?;
    let digest = digest_points(&mesh.positions);
    Mesh::from_core(py, mesh, Source::File { path, digest })
}

// ---------------------------------------------------------------- generate

/// What the neutral argument of `generate` is.
enum Neutral {
    /// A scan file, read as `--scan` reads it.
    Scan(PathBuf),
    /// A sampled identity, as the CLI without `--scan`.
    Sample { seed: u64, sigma: f32 },
    /// Points (and maybe faces) rigged through a PLY file (see `generate`).
    Points(CoreMesh),
}

/// The spec of `generate`'s options: the keyword arguments as a JSON object read into a
/// `GenerateSpec`, as a batch manifest line is, so the values and their errors are the
/// manifest's and the CLI's.
fn spec_of(options: serde_json::Map<String, serde_json::Value>) -> Result<GenerateSpec> {
    serde_json::from_value(serde_json::Value::Object(options)).map_err(|e| input_error(e.to_string()))
}

/// `facerig-usd generate` from Python: the rig of a neutral (the pipeline the CLI runs).
///
/// neutral: a scan path (OBJ/PLY: in ICT-FaceKit topology, or a raw scan, registered
///   first), a Mesh, or (N, 3) float32 points; None rigs a sampled identity (`seed`,
///   default 7; `sigma`, default 1), as the CLI without --scan. An edited Mesh or an array
///   is rigged as the PLY `neutral.ply` that `Mesh.write` makes of it (docs/python-api.md).
/// template: a loaded Template (default: the default template, loaded once).
/// albedo, blendshapes, iris, models, format, force, dynamic_textures, texture_networks,
///   texture_res, landmarks, register, units, scale, up, front, detect_landmarks,
///   accept_implausible, shape_names ("ict" or "arkit"): the CLI's options (blendshapes: one of BLENDSHAPE_METHODS;
///   default learned-compact; up/front as "+y", "-z", …).
/// out: write the CLI's output folder there (rig.<format>, textures/, report.json,
///   skin.mtlx); without it nothing is written (Rig.write_usd writes the layer).
///
/// Returns a Rig. Raises InputError / FileError with the CLI's messages.
#[pyfunction]
#[pyo3(signature = (neutral=None, *, template=None, albedo=None, blendshapes="learned-compact", out=None, format="usdc",
                    force=false, iris="brown", models=None, seed=None, sigma=None, dynamic_textures=None,
                    texture_networks=false, texture_res=None, landmarks=None, register="auto", units=None, scale=None,
                    up=None, front=None, detect_landmarks="auto", accept_implausible=false, shape_names="ict"))]
#[allow(clippy::too_many_arguments)]
fn generate(
    py: Python<'_>,
    neutral: Option<&Bound<'_, PyAny>>,
    template: Option<PyRef<'_, Template>>,
    albedo: Option<PathBuf>,
    blendshapes: &str,
    out: Option<PathBuf>,
    format: &str,
    force: bool,
    iris: &str,
    models: Option<PathBuf>,
    seed: Option<u64>,
    sigma: Option<f32>,
    dynamic_textures: Option<PathBuf>,
    texture_networks: bool,
    texture_res: Option<usize>,
    landmarks: Option<PathBuf>,
    register: &str,
    units: Option<&str>,
    scale: Option<f64>,
    up: Option<&str>,
    front: Option<&str>,
    detect_landmarks: &str,
    accept_implausible: bool,
    shape_names: &str,
) -> Result<Rig> {
    use serde_json::json;
    let mut options = serde_json::Map::new();
    options.insert("blendshapes".into(), json!(blendshapes));
    options.insert("iris".into(), json!(iris));
    options.insert("format".into(), json!(format));
    options.insert("register".into(), json!(register));
    options.insert("detect_landmarks".into(), json!(detect_landmarks));
    options.insert("texture_networks".into(), json!(texture_networks));
    options.insert("accept_implausible".into(), json!(accept_implausible));
    options.insert("shape_names".into(), json!(shape_names));
    let optional: [(&str, serde_json::Value); 9] = [
        ("albedo", json!(albedo)),
        ("models", json!(models)),
        ("dynamic_textures", json!(dynamic_textures)),
        ("texture_res", json!(texture_res)),
        ("landmarks", json!(landmarks)),
        ("units", json!(units)),
        ("scale", json!(scale)),
        ("up", json!(up)),
        ("front", json!(front)),
    ];
    for (k, v) in optional {
        if !v.is_null() {
            options.insert(k.into(), v);
        }
    }
    let mut spec = spec_of(options)?;
    for (what, given) in [("dynamic_textures", spec.dynamic_textures.is_some()), ("texture_networks", spec.texture_networks)] {
        if given && out.is_none() {
            return Err(input_error(format!("{what} needs out= (the dynamic texture maps are written there)")));
        }
    }
    let template = match template {
        Some(t) => t.inner.clone(),
        None => default_template(py)?,
    };
    let what = match neutral {
        None => Neutral::Sample { seed: seed.unwrap_or(DEFAULT_SEED), sigma: sigma.unwrap_or(DEFAULT_SIGMA) },
        Some(_) if seed.is_some() || sigma.is_some() => {
            return Err(input_error("seed and sigma sample an identity: pass them without a neutral"));
        }
        Some(n) => {
            if let Ok(m) = n.cast::<Mesh>() {
                let m = m.get();
                match m.unchanged_source(py) {
                    Source::File { path, .. } => Neutral::Scan(path),
                    Source::Sample { seed, sigma, .. } => Neutral::Sample { seed, sigma },
                    Source::None => {
                        let mesh = m.to_core(py)?;
                        if mesh.positions.len() != template.vertex_count() {
                            return Err(input_error(format!(
                                "neutral: {} points where the template has {}",
                                mesh.positions.len(),
                                template.vertex_count()
                            )));
                        }
                        Neutral::Points(mesh)
                    }
                }
            } else if n.cast::<PyUntypedArray>().is_ok() {
                let arr = points_of(n, "neutral", Some(template.vertex_count()))?;
                let positions = with_points(&arr, |p| p.to_vec());
                Neutral::Points(CoreMesh { positions, ..Default::default() })
            } else if let Ok(p) = n.extract::<PathBuf>() {
                Neutral::Scan(p)
            } else {
                return Err(PyTypeError::new_err(format!(
                    "neutral: expected a path, a facerig.Mesh or a (N, 3) float32 array, got {}",
                    n.get_type().name()?
                )));
            }
        }
    };

    let vertex_count = template.vertex_count();
    let result = py.detach(move || -> anyhow::Result<(CoreRig, BTreeMap<String, String>, serde_json::Value, Option<PathBuf>)> {
        // An array is rigged as the scan file `neutral.ply` that `Mesh.write` makes of it,
        // so its layer inputs (file name, SHA-256) say exactly what the CLI would say of
        // that file.
        let scratch = tempfile::Builder::new().prefix(".facerig-neutral-").tempdir()?;
        match what {
            Neutral::Scan(p) => spec.scan = Some(p),
            // The CLI's default subject leaves seed and sigma unset; the same values given
            // are the same rig (the layer records the values, not whether they were given).
            Neutral::Sample { seed, sigma } => (spec.seed, spec.sigma) = (Some(seed), Some(sigma)),
            Neutral::Points(mesh) => {
                let path = scratch.path().join("neutral.ply");
                facerig_core::mesh::write_mesh(&mesh, &path)?;
                spec.scan = Some(path);
            }
        }
        let destination = out.as_deref().map(|dir| facerig_pipeline::Destination { force, ..facerig_pipeline::Destination::new(dir) });
        let generated = facerig_pipeline::prepare(&spec, destination)?.run(&template, &Silent)?;
        Ok((generated.rig, generated.inputs, generated.assembly, generated.written.map(|w| w.rig)))
    });
    let (rig, inputs, assembly, path) = result.map_err(|e| {
        // Errors about the scratch file speak of the array it holds.
        let message = format!("{e:#}");
        if message.contains(".facerig-neutral-") {
            let cleaned = message
                .split(": ")
                .map(|part| if part.contains(".facerig-neutral-") && part.ends_with("neutral.ply") { "neutral (array)" } else { part })
                .collect::<Vec<_>>()
                .join(": ");
            input_error(cleaned)
        } else {
            py_err(e)
        }
    })?;
    Ok(Rig::new(rig, inputs, assembly, path, vertex_count))
}

// ---------------------------------------------------------------- batch

/// `facerig.batch`'s native half: the manifest's checked entries, as
/// `[(line, id, spec_json)]` (errors name the line, as the CLI's).
#[pyfunction]
fn _batch_read_manifest(py: Python<'_>, manifest: PathBuf) -> Result<Vec<(usize, String, String)>> {
    let m = py.detach(|| facerig_pipeline::batch::read_manifest(&manifest)).or_py()?;
    m.entries.into_iter().map(|e| Ok((e.line, e.id, serde_json::to_string(&e.spec).or_py()?))).collect()
}

/// Runs one manifest entry into `out/<id>/` over the default template (loaded once per
/// process: a Dask worker loads it for its first subject); returns the summary row as
/// JSON. Never raises for the subject's own failure (that is the row's `error`).
#[pyfunction]
fn _batch_run_entry(py: Python<'_>, line: usize, id: String, spec_json: String, out: PathBuf) -> Result<String> {
    let spec: GenerateSpec = serde_json::from_str(&spec_json).map_err(|e| input_error(format!("line {line}: {e}")))?;
    let template = default_template(py)?;
    let entry = facerig_pipeline::batch::Entry { line, id, spec };
    let row = py.detach(|| facerig_pipeline::batch::run_entry(&template, &entry, &out, &Default::default()));
    serde_json::to_string(&row).or_py()
}

/// Writes `out/summary.json` and `summary.csv` (or a shard's summary) from rows as JSON,
/// the same writer as the CLI's.
#[pyfunction]
#[pyo3(signature = (out, manifest, rows, runner, wall_seconds, jobs=None))]
fn _batch_write_summary(py: Python<'_>, out: PathBuf, manifest: PathBuf, rows: Vec<String>, runner: &str, wall_seconds: f64, jobs: Option<usize>) -> Result<String> {
    let rows: Vec<facerig_pipeline::batch::Row> = rows.iter().map(|r| serde_json::from_str(r)).collect::<std::result::Result<_, _>>().or_py()?;
    py.detach(|| -> anyhow::Result<String> {
        let m = facerig_pipeline::batch::read_manifest(&manifest)?;
        let summary = facerig_pipeline::batch::Summary::new(&m, None, jobs, runner, rows, wall_seconds);
        facerig_pipeline::batch::write_summary(&out, &summary)?;
        Ok(serde_json::to_string(&summary)?)
    })
    .or_py()
}

// ---------------------------------------------------------------- rig

/// A generated rig: the personalized neutral and blendshapes over template vertices,
/// plus everything the USD file holds.
#[pyclass(module = "facerig._facerig", frozen)]
struct Rig {
    rig: Arc<CoreRig>,
    /// The layer's `customLayerData.inputs`, as `generate` wrote (or would write) them.
    inputs: BTreeMap<String, String>,
    assembly: serde_json::Value,
    path: Option<PathBuf>,
    vertex_count: usize,
    neutral: PyOnceLock<Py<PyArray2<f32>>>,
    deltas: PyOnceLock<Py<PyArray3<f32>>>,
}

impl Rig {
    fn new(rig: CoreRig, inputs: BTreeMap<String, String>, assembly: serde_json::Value, path: Option<PathBuf>, vertex_count: usize) -> Rig {
        Rig { rig: Arc::new(rig), inputs, assembly, path, vertex_count, neutral: PyOnceLock::new(), deltas: PyOnceLock::new() }
    }

    /// Mesh points back in template vertex order: each template vertex is an own point
    /// of exactly one part (the rest are seam copies of other parts' vertices).
    fn scatter(&self, per_mesh: &[Vec<Vec3>]) -> Vec<Vec3> {
        let mut out = vec![Vec3::ZERO; self.vertex_count];
        for (m, points) in self.rig.meshes.iter().zip(per_mesh) {
            for (p, &t) in m.template_vertices.iter().enumerate().take(m.own_points) {
                out[t as usize] = points[p];
            }
        }
        out
    }

    /// Weight vectors from a dict {name: weight} or numbers of shape (55,) or (K, 55);
    /// true when batched (K, 55).
    fn weights_from(&self, w: &Bound<'_, PyAny>) -> Result<(Vec<Vec<f32>>, bool)> {
        let names = &self.rig.blendshape_names;
        if let Ok(d) = w.cast::<PyDict>() {
            let mut v = vec![0.0f32; names.len()];
            for (k, x) in d.iter() {
                let k: String = k.extract()?;
                let i = names.iter().position(|n| *n == k).ok_or_else(|| input_error(format!("weights: no blendshape {k}")))?;
                v[i] = x.extract::<f32>().map_err(|_| input_error(format!("weights: {k} is not a number")))?;
            }
            return Ok((vec![v], false));
        }
        let (rows, batched): (Vec<Vec<f32>>, bool) = if let Ok(a) = w.extract::<numpy::PyArrayLike2<'_, f32, numpy::AllowTypeChange>>() {
            (a.as_array().rows().into_iter().map(|r| r.to_vec()).collect(), true)
        } else if let Ok(a) = w.extract::<numpy::PyArrayLike1<'_, f32, numpy::AllowTypeChange>>() {
            (vec![a.as_array().to_vec()], false)
        } else {
            return Err(PyTypeError::new_err("weights: expected a dict {name: weight}, or numbers of shape (55,) or (K, 55)"));
        };
        for r in &rows {
            if r.len() != names.len() {
                return Err(input_error(format!("weights: {} weights, the rig has {} blendshapes", r.len(), names.len())));
            }
        }
        Ok((rows, batched))
    }
}

#[pymethods]
impl Rig {
    /// The rig's neutral, (N, 3) float32 in template vertex order (after assembly: the
    /// secondary parts are refitted to the skin). Read-only; the same array every call.
    #[getter]
    fn neutral<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray2<f32>>> {
        let a = self.neutral.get_or_try_init(py, || -> PyResult<_> {
            let per_mesh: Vec<Vec<Vec3>> = self.rig.meshes.iter().map(|m| m.points.clone()).collect();
            Ok(read_only(points_array(py, self.scatter(&per_mesh)))?.unbind())
        })?;
        Ok(a.bind(py).clone())
    }

    /// Dense deltas, (55, N, 3) float32 (blendshape order of `blendshape_names`; zero
    /// where a shape does not move a vertex). Read-only; built once.
    #[getter]
    fn deltas<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyArray3<f32>>> {
        let a = self.deltas.get_or_try_init(py, || -> PyResult<_> {
            let (s, n) = (self.rig.blendshape_names.len(), self.vertex_count);
            // Not detached: PyOnceLock's initializer runs attached (a ~20 ms fill).
            let flat = {
                let mut flat = vec![0.0f32; s * n * 3];
                for m in &self.rig.meshes {
                    for shape in &m.shapes {
                        for (&p, d) in shape.point_indices.iter().zip(&shape.offsets) {
                            if (p as usize) < m.own_points {
                                let t = m.template_vertices[p as usize] as usize;
                                flat[(shape.blendshape * n + t) * 3..][..3].copy_from_slice(&d.to_array());
                            }
                        }
                    }
                }
                flat
            };
            let arr = Array3::from_shape_vec((s, n, 3), flat).expect("s × n × 3").into_pyarray(py);
            Ok(read_only(arr)?.unbind())
        })?;
        Ok(a.bind(py).clone())
    }

    /// The 55 blendshape names (project order).
    #[getter]
    fn blendshape_names(&self) -> Vec<String> {
        self.rig.blendshape_names.clone()
    }

    /// How the blendshapes were made (the CLI's --blendshapes name).
    #[getter]
    fn method(&self) -> String {
        self.rig.blendshape_method.clone()
    }

    #[getter]
    fn template_id(&self) -> String {
        self.rig.template_id.clone()
    }

    /// The layer's customLayerData["inputs"] (what the rig was made from, with digests).
    #[getter]
    fn inputs(&self) -> BTreeMap<String, String> {
        self.inputs.clone()
    }

    /// Counts (meshes, points, blendshape prims, offsets, …), as report.json has them.
    #[getter]
    fn counts<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyAny>> {
        json_to_py(py, &serde_json::to_value(self.rig.counts()).or_py()?)
    }

    /// report.json["assembly"]: the secondary parts' fit and checks.
    #[getter]
    fn assembly<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyAny>> {
        json_to_py(py, &self.assembly)
    }

    /// The rig file `generate(out=...)` wrote, else None.
    #[getter]
    fn path(&self) -> Option<PathBuf> {
        self.path.clone()
    }

    /// Points for blendshape weights, before skinning: `neutral + Σ_s w_s deltas_s`.
    /// `weights`: (55,) → (N, 3); (K, 55) → (K, N, 3); or a dict {name: weight}
    /// (missing shapes 0) → (N, 3). The same sum as `facerig-usd rig evaluate`.
    fn evaluate<'py>(&self, py: Python<'py>, weights: &Bound<'py, PyAny>) -> Result<Bound<'py, PyAny>> {
        let (rows, batched) = self.weights_from(weights)?;
        let rig = self.rig.clone();
        let points: Vec<Vec<Vec3>> = py.detach(|| rows.iter().map(|w| self.scatter(&rig.evaluate(w))).collect());
        if !batched {
            let p = points.into_iter().next().expect("one weight vector");
            return Ok(points_array(py, p).into_any());
        }
        let k = points.len();
        let flat: Vec<f32> = points.iter().flat_map(|p| bytemuck::cast_slice::<Vec3, f32>(p).iter().copied()).collect();
        Ok(Array3::from_shape_vec((k, self.vertex_count, 3), flat).expect("k × n × 3").into_pyarray(py).into_any())
    }

    /// Writes the rig's USD layer (format from the extension, or `format`, which must
    /// agree with it), with the same layer metadata `generate` writes, so `rig.usda`
    /// here and the CLI's `rig.usda` are the same bytes. Textures are not written (a
    /// rig with albedo references textures/ beside the file; `generate(out=...)` writes
    /// the whole folder).
    #[pyo3(signature = (path, format=None))]
    fn write_usd(&self, py: Python<'_>, path: PathBuf, format: Option<&str>) -> Result<PathBuf> {
        let by_ext = Format::from_path(&path);
        if let Some(f) = format {
            let f: Format = f.parse().map_err(input_error)?;
            if by_ext.as_ref().ok() != Some(&f) {
                return Err(input_error(format!("{}: the extension does not match format '{}'", path.display(), f.extension())));
            }
        }
        by_ext.or_py()?;
        let info = LayerInfo { generator: facerig_pipeline::GENERATOR.into(), version: facerig_pipeline::VERSION.into(), inputs: self.inputs.clone() };
        let rig = self.rig.clone();
        py.detach(|| facerig_usd_writer::write_rig(&rig, &info, &path)).or_py()?;
        Ok(path)
    }

    fn __repr__(&self) -> String {
        format!("Rig({}, {} blendshapes, {} vertices)", self.rig.blendshape_method, self.rig.blendshape_names.len(), self.vertex_count)
    }
}

fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> Result<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).or_py()?;
    py.import("json")?.call_method1("loads", (text,))
}

// ---------------------------------------------------------------- eval

/// The reconstruction benchmark (Table 2) on a capture database: `{split: {method:
/// row}}`, the content of the CLI's eval.json.
#[pyfunction]
#[pyo3(name = "eval", signature = (dataset, methods=None, *, splits=None, subjects=None, models=None, template=None))]
fn eval_table<'py>(
    py: Python<'py>,
    dataset: PathBuf,
    methods: Option<Vec<String>>,
    splits: Option<Vec<String>>,
    subjects: Option<usize>,
    models: Option<PathBuf>,
    template: Option<PyRef<'_, Template>>,
) -> Result<Bound<'py, PyAny>> {
    use facerig_fit::table::{Method as TableMethod, TableOptions};
    let methods = methods.unwrap_or_else(|| ["template", "dt", "ebfr", "truth"].map(String::from).to_vec());
    let splits = splits.unwrap_or_else(|| vec!["train".into(), "test".into()]);
    let splits = splits
        .iter()
        .map(|s| s.parse::<facerig_core::dataset::Split>())
        .collect::<std::result::Result<Vec<_>, String>>()
        .map_err(input_error)?;
    let template = match template {
        Some(t) => t.inner.clone(),
        None => default_template(py)?,
    };
    let table = py.detach(move || -> anyhow::Result<facerig_fit::table::Table> {
        let data = facerig_core::dataset::Dataset::open(&dataset)?;
        let owned = facerig_cli::commands::eval::methods_by_name(&template, &dataset, &methods, models.as_deref())?;
        let refs: Vec<&dyn TableMethod> = owned.iter().map(|m| m.as_ref()).collect();
        let options = TableOptions { splits, max_subjects: subjects, heatmap: None };
        Ok(facerig_fit::table::evaluate(&template, &data, &refs, &options, &Silent)?)
    });
    let table = table.or_py()?;
    json_to_py(py, &serde_json::to_value(&table.splits).or_py()?)
}

// ---------------------------------------------------------------- module

#[pymodule]
fn _facerig(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Template>()?;
    m.add_class::<Mesh>()?;
    m.add_class::<Rig>()?;
    m.add_function(wrap_pyfunction!(read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(generate, m)?)?;
    m.add_function(wrap_pyfunction!(eval_table, m)?)?;
    m.add_function(wrap_pyfunction!(_batch_read_manifest, m)?)?;
    m.add_function(wrap_pyfunction!(_batch_run_entry, m)?)?;
    m.add_function(wrap_pyfunction!(_batch_write_summary, m)?)?;
    m.add("__version__", facerig_pipeline::VERSION)?;
    m.add("BLENDSHAPE_METHODS", PyList::new(m.py(), Method::names())?)?;
    Ok(())
}
