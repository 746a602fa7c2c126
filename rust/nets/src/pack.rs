//! The training pack: everything the PyTorch training package needs from a capture
//! database, as one safetensors file, so Python only does tensors (`facerig-usd
//! train-data`). Only `subjects/` is read (neutrals, FACS scans, FACS labels), through
//! [`facerig_core::dataset::Dataset`], which cannot reach `truth/`.
//!
//! Tensors (`S` subjects, `K` FACS scans, `N` = 55 shapes, `V` face vertices, `R` the
//! geometry-image resolution, `Rb` the weight predictor's):
//!
//! | name | dtype, shape | what |
//! |---|---|---|
//! | `neutral_image` | f32 `[S, 3, R, R]` | identity offset of the input identity (cm), [`FaceSpace::identity_image`] of [`face::IdentityInput::neutral`] |
//! | `identity_coeffs` | f32 `[S, 100]` | MAP identity coefficients of the neutral ([`face::identity_fit`], the input the compact variant sees at inference) |
//! | `subject_split` | u8 `[S]` | 0 train, 1 test |
//! | `scan_subject` | i64 `[K]` | subject of each scan |
//! | `scan_expression` | i64 `[K]` | index into the metadata's expressions |
//! | `scan_labels` | f32 `[K, N]` | the expression's FACS labels (0/1) |
//! | `scan_offset` | f32 `[K, V, 3]` | scan rigidly aligned to the neutral, minus the neutral (cm) |
//! | `scan_image` | f16 `[K, 3, Rb, Rb]` | `scan_offset` as a geometry image (the weight predictor's input) |
//! | `template_delta` | f32 `[N, V, 3]` | template shapes on the face region (cm) |
//! | `reg_g`, `reg_m` | f32 `[N]`, `[N, V]` | regularizer weights |
//! | `shape_active` | u8 `[N]` | shape moves the face region |
//! | `branch_a`, `branch_b` | i64 | shape indices of the two generator branches |
//! | `sample_index`, `sample_weight` | i64, f32 `[V, T]` | bilinear taps of each face vertex at `R` |
//! | `coverage` | u8 `[R, R]` | texels a chart covers (1), extrapolated (2), empty (0) |
//!
//! The metadata key `facerig_pack` holds a JSON [`PackMeta`].

use crate::face::{self, FaceSpace};
use crate::NetsError;
use facerig_core::dataset::{Dataset, Split};
use facerig_core::progress::Progress;
use facerig_core::Template;
use facerig_fit::eval::{rigid_align, EvalSetup};
use glam::Vec3;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;
use std::path::Path;

pub const PACK_VERSION: u32 = 1;

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PackMeta {
    pub version: u32,
    pub resolution: usize,
    pub bwp_resolution: usize,
    pub dataset: String,
    pub dataset_seed: Option<u64>,
    /// The synthetic population's version the dataset was drawn from (docs/synth.md).
    #[serde(default)]
    pub population_version: Option<u32>,
    pub template_digest: String,
    pub shape_names: Vec<String>,
    pub expressions: Vec<String>,
    pub subjects: Vec<String>,
    pub face_vertices: [u32; 2],
    pub branch_a: Vec<String>,
    pub branch_b: Vec<String>,
    pub rigid_vertices: usize,
}

#[derive(Clone, Debug)]
pub struct PackOptions {
    pub resolution: usize,
    pub bwp_resolution: usize,
    /// Only the first `n` subjects (tests, quick runs).
    pub max_subjects: Option<usize>,
}

impl Default for PackOptions {
    fn default() -> Self {
        PackOptions {
            resolution: crate::DEFAULT_RESOLUTION,
            bwp_resolution: crate::DEFAULT_BWP_RESOLUTION,
            max_subjects: None,
        }
    }
}

/// One FACS scan: expression index, labels, aligned offset on the face, its image.
type ScanData = (usize, Vec<f32>, Vec<Vec3>, Vec<f32>);

struct SubjectData {
    image: Vec<f32>,
    coeffs: Vec<f32>,
    split: u8,
    scans: Vec<ScanData>,
}

/// Reads the database and writes the pack to `out` (atomically). Returns the metadata.
pub fn write_pack(
    template: &Template,
    dataset: &Dataset,
    options: &PackOptions,
    out: &Path,
    progress: &dyn Progress,
) -> Result<PackMeta, NetsError> {
    let space = FaceSpace::new(template, options.resolution);
    let bwp_space = FaceSpace::new(template, options.bwp_resolution);
    let setup = EvalSetup::from_template(template);
    let face = space.vertices.clone();
    let projector = face::identity_fit(template, face.clone());
    let v = face.len();
    let deltas = face::face_deltas(template, &face);
    let (branch_a, branch_b) = face::branches(&deltas);
    let (g, m) = face::regularizer_weights(&deltas);
    let active = face::active_shapes(&deltas);
    let meta = &dataset.meta;
    if meta
        .blendshape_names
        .iter()
        .map(String::as_str)
        .ne(template.blendshapes.iter().map(|b| b.name.as_str()))
    {
        return Err(NetsError::Invalid(format!(
            "{}: the dataset's blendshape order differs from the template's",
            dataset.display_root()
        )));
    }
    let subjects: Vec<_> = meta
        .subjects
        .iter()
        .take(options.max_subjects.unwrap_or(usize::MAX))
        .collect();
    progress.start("reading subjects", subjects.len() as u64);
    let data: Vec<SubjectData> = subjects
        .par_iter()
        .map(|s| -> Result<SubjectData, NetsError> {
            let neutral = dataset.neutral(s)?;
            // The networks' input exactly as inference computes it (face::IdentityInput).
            let input = face::IdentityInput::of(template, &projector, &neutral)?;
            let image = space.identity_image(template, &input.neutral(template));
            let coeffs = input.coefficients;
            let mut scans = Vec::new();
            for e in dataset.facs_expressions(s) {
                let scan = dataset.facs_scan(s, &e.name)?;
                let rigid = rigid_align(&scan, &neutral, &setup.rigid_vertices)
                    .map_err(|err| NetsError::Invalid(format!("{}: {}: {err}", s.id, e.name)))?;
                let aligned = rigid.apply_all(&scan);
                let full: Vec<Vec3> = aligned.iter().zip(&neutral).map(|(a, n)| *a - *n).collect();
                let offset = full[face.start as usize..face.end as usize].to_vec();
                let img = bwp_space.rasterize_chw(&full);
                let index = meta
                    .expressions
                    .iter()
                    .position(|x| x.name == e.name)
                    .expect("expression of the set");
                scans.push((
                    index,
                    e.labels.iter().map(|&l| l as f32).collect(),
                    offset,
                    img,
                ));
            }
            progress.advance(1);
            Ok(SubjectData {
                image,
                coeffs,
                split: (s.split == Split::Test) as u8,
                scans,
            })
        })
        .collect::<Result<_, _>>()?;
    progress.finish();

    let n = template.blendshapes.len();
    let s_count = data.len();
    let k_count: usize = data.iter().map(|d| d.scans.len()).sum();
    let r = options.resolution;
    let rb = options.bwp_resolution;
    let mut neutral_image = Vec::with_capacity(s_count * 3 * r * r);
    let mut split = Vec::with_capacity(s_count);
    let mut coeffs = Vec::with_capacity(s_count * projector.modes());
    let mut scan_subject = Vec::with_capacity(k_count);
    let mut scan_expression = Vec::with_capacity(k_count);
    let mut scan_labels = Vec::with_capacity(k_count * n);
    let mut scan_offset: Vec<f32> = Vec::with_capacity(k_count * v * 3);
    let mut scan_image: Vec<u16> = Vec::with_capacity(k_count * 3 * rb * rb);
    for (j, d) in data.iter().enumerate() {
        neutral_image.extend_from_slice(&d.image);
        coeffs.extend_from_slice(&d.coeffs);
        split.push(d.split);
        for (e, labels, offset, img) in &d.scans {
            scan_subject.push(j as i64);
            scan_expression.push(*e as i64);
            scan_labels.extend_from_slice(labels);
            scan_offset.extend(offset.iter().flat_map(|p| p.to_array()));
            scan_image.extend(img.iter().map(|&x| f32_to_f16(x)));
        }
    }
    let template_delta: Vec<f32> = deltas.iter().flatten().flat_map(|p| p.to_array()).collect();
    let reg_m: Vec<f32> = m.iter().flatten().copied().collect();
    let (sample_index, sample_weight, taps) = space.tap_tensors();
    let coverage = face_coverage(template, r);
    let idx = |list: &[usize]| list.iter().map(|&i| i as i64).collect::<Vec<_>>();
    let (ba, bb) = (idx(&branch_a), idx(&branch_b));
    let active_u8: Vec<u8> = active.iter().map(|&a| a as u8).collect();

    let pack_meta = PackMeta {
        version: PACK_VERSION,
        resolution: r,
        bwp_resolution: rb,
        dataset: dataset.display_root(),
        dataset_seed: meta.seed,
        population_version: meta.population_version,
        template_digest: template.digest.clone(),
        shape_names: meta.blendshape_names.clone(),
        expressions: meta.expressions.iter().map(|e| e.name.clone()).collect(),
        subjects: subjects.iter().map(|s| s.id.clone()).collect(),
        face_vertices: [face.start, face.end],
        branch_a: branch_a
            .iter()
            .map(|&i| meta.blendshape_names[i].clone())
            .collect(),
        branch_b: branch_b
            .iter()
            .map(|&i| meta.blendshape_names[i].clone())
            .collect(),
        rigid_vertices: setup.rigid_vertices.len(),
    };
    let mut tensors = Tensors::default();
    tensors.f32("neutral_image", &[s_count, 3, r, r], &neutral_image);
    tensors.f32("identity_coeffs", &[s_count, projector.modes()], &coeffs);
    tensors.u8("subject_split", &[s_count], &split);
    tensors.i64("scan_subject", &[k_count], &scan_subject);
    tensors.i64("scan_expression", &[k_count], &scan_expression);
    tensors.f32("scan_labels", &[k_count, n], &scan_labels);
    tensors.f32("scan_offset", &[k_count, v, 3], &scan_offset);
    tensors.raw(
        "scan_image",
        Dtype::F16,
        &[k_count, 3, rb, rb],
        bytemuck_u16(&scan_image),
    );
    tensors.f32("template_delta", &[n, v, 3], &template_delta);
    tensors.f32("reg_g", &[n], &g);
    tensors.f32("reg_m", &[n, v], &reg_m);
    tensors.u8("shape_active", &[n], &active_u8);
    tensors.i64("branch_a", &[ba.len()], &ba);
    tensors.i64("branch_b", &[bb.len()], &bb);
    tensors.i64("sample_index", &[v, taps], &sample_index);
    tensors.f32("sample_weight", &[v, taps], &sample_weight);
    tensors.u8("coverage", &[r, r], &coverage);
    let metadata = HashMap::from([(
        "facerig_pack".to_owned(),
        serde_json::to_string(&pack_meta).expect("json"),
    )]);
    tensors.write(out, metadata)?;
    Ok(pack_meta)
}

/// Coverage of the face tile at `r` (1 inside a chart, 2 extrapolated margin, 0 empty).
pub fn face_coverage(template: &Template, r: usize) -> Vec<u8> {
    let layout = facerig_core::geometry_image::UvLayout::face_region(template);
    layout
        .rasterize(&vec![Vec3::ZERO; template.vertex_count()], r)
        .coverage
}

/// Named tensors as little-endian bytes, written as one safetensors file.
#[derive(Default)]
pub struct Tensors {
    items: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
}

impl Tensors {
    pub fn raw(&mut self, name: &str, dtype: Dtype, shape: &[usize], bytes: Vec<u8>) {
        self.items
            .push((name.to_owned(), dtype, shape.to_vec(), bytes));
    }
    pub fn f32(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}");
        self.raw(
            name,
            Dtype::F32,
            shape,
            data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        );
    }
    pub fn i64(&mut self, name: &str, shape: &[usize], data: &[i64]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}");
        self.raw(
            name,
            Dtype::I64,
            shape,
            data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        );
    }
    /// Stored as IEEE half precision.
    pub fn f16(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}");
        self.raw(
            name,
            Dtype::F16,
            shape,
            data.iter().flat_map(|&x| f32_to_f16(x).to_le_bytes()).collect(),
        );
    }
    pub fn u8(&mut self, name: &str, shape: &[usize], data: &[u8]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}");
        self.raw(name, Dtype::U8, shape, data.to_vec());
    }
    pub fn write(&self, path: &Path, metadata: HashMap<String, String>) -> Result<(), NetsError> {
        let views: Vec<(String, TensorView<'_>)> = self
            .items
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                (
                    name.clone(),
                    TensorView::new(*dtype, shape.clone(), bytes).expect("consistent tensor"),
                )
            })
            .collect();
        let bytes = safetensors::serialize(views, &Some(metadata))
            .map_err(|e| NetsError::Invalid(format!("{}: {e}", path.display())))?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| NetsError::Io {
                path: parent.to_owned(),
                source,
            })?;
        }
        facerig_core::fsutil::write_atomically(path, |w| w.write_all(&bytes)).map_err(|source| {
            NetsError::Io {
                path: path.to_owned(),
                source,
            }
        })
    }
}

fn bytemuck_u16(data: &[u16]) -> Vec<u8> {
    data.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// IEEE half precision (round to nearest even).
pub fn f32_to_f16(x: f32) -> u16 {
    half::f16::from_f32(x).to_bits()
}
