//! `facerig-usd synth`: the whole database, one subject per task, written into a
//! temporary folder beside the destination and renamed into place when complete.

use crate::facs::{self, SET_20, SET_26};
use crate::perform::{facs_weights, neutral_scan, performance_weights, scan, ScanTruth};
use crate::population::{Population, POPULATION_VERSION};
use crate::skin::{self, SkinAtlas, SkinPopulation, TextureOptions};
use crate::subject::make_subject;
use crate::{truth, SynthError};
use facerig_core::dataset::{DatasetMeta, Split, SubjectMeta, DATASET_FORMAT_VERSION};
use facerig_core::mesh::ply::{self, PlyOptions};
use facerig_core::mesh::Mesh;
use facerig_core::template::Template;
use facerig_core::Progress;
use glam::Vec3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Clone, Debug)]
pub struct SynthOptions {
    pub subjects: usize,
    pub seed: u64,
    pub performances: usize,
    /// Replace an existing database at the destination.
    pub force: bool,
    /// Skin textures per subject (docs/textures-synth.md); `None`: geometry only.
    pub textures: Option<TextureOptions>,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions { subjects: 178, seed: 1, performances: 20, force: false, textures: None }
    }
}

/// The paper's proportions: 41 of 178 subjects in test, 78 of 178 with 26 expressions.
/// Small databases keep both sets in both splits whenever there are 4+ subjects.
pub fn plan_subjects(n: usize, seed: u64) -> Vec<SubjectMeta> {
    let scaled = |k: usize, of: usize| ((n * k) as f64 / of as f64).round() as usize;
    let n_test = if n >= 4 { scaled(41, 178).max(2) } else { scaled(41, 178).min(n.saturating_sub(1)) };
    let n_train = n - n_test;
    let n26 = scaled(78, 178);
    let both = |total: usize, want: usize| if total >= 2 { want.clamp(1, total - 1) } else { want.min(total) };
    let n26_test = both(n_test, ((n_test * 78) as f64 / 178.0).round() as usize);
    let n26_train = both(n_train, n26.saturating_sub(n26_test));
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut metas: Vec<Option<SubjectMeta>> = vec![None; n];
    for (rank, &i) in order.iter().enumerate() {
        let (split, set) = if rank < n26_test {
            (Split::Test, SET_26)
        } else if rank < n_test {
            (Split::Test, SET_20)
        } else if rank < n_test + n26_train {
            (Split::Train, SET_26)
        } else {
            (Split::Train, SET_20)
        };
        metas[i] = Some(SubjectMeta { id: format!("S{:04}", i + 1), split, set: set.to_owned() });
    }
    metas.into_iter().map(Option::unwrap).collect()
}

/// The subject's own random stream: independent of every other subject and of the
/// number of threads, so the bytes depend on the seed alone.
pub fn subject_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1 + index as u64);
    rng
}

pub fn dataset_meta(template: &Template, options: &SynthOptions) -> DatasetMeta {
    let names = template.blendshape_names();
    let expressions = facs::expressions(&names);
    let set26: Vec<String> = expressions.iter().map(|e| e.name.clone()).collect();
    let set20: Vec<String> = facs::FACS_20.iter().map(|&k| expressions[k - 1].name.clone()).collect();
    DatasetMeta {
        version: DATASET_FORMAT_VERSION,
        generator: format!("facerig-usd synth {}", env!("CARGO_PKG_VERSION")),
        seed: Some(options.seed),
        population_version: Some(POPULATION_VERSION),
        template_digest: template.digest.clone(),
        vertex_count: template.vertex_count(),
        blendshape_names: names.iter().map(|s| s.to_string()).collect(),
        expressions,
        expression_sets: BTreeMap::from([(SET_26.to_owned(), set26), (SET_20.to_owned(), set20)]),
        performances_per_subject: options.performances,
        subjects: plan_subjects(options.subjects, options.seed),
        textures: options.textures.as_ref().map(skin::write::texture_meta),
    }
}

fn write_points(path: &Path, points: Vec<Vec3>) -> Result<(), SynthError> {
    let mesh = Mesh { positions: points, ..Default::default() };
    let mut buf = Vec::with_capacity(mesh.positions.len() * 12 + 200);
    ply::write(&mesh, &mut buf, PlyOptions { faces: false, ..Default::default() }).expect("in-memory write");
    std::fs::write(path, buf).map_err(|e| SynthError::io(path, e))
}

/// Centre of the rigid misalignment: the centroid of the template's rigid vertices.
fn rigid_centre(template: &Template, neutral: &[Vec3]) -> Vec3 {
    let idx = &template.vertex_indices.idx_to_rigid_verts;
    idx.iter().map(|&i| neutral[i as usize]).sum::<Vec3>() / idx.len().max(1) as f32
}

/// What texture generation shares across subjects.
struct TextureContext<'a> {
    atlas: SkinAtlas,
    population: SkinPopulation,
    options: &'a TextureOptions,
}

fn write_subject(
    pop: &Population,
    template: &Template,
    meta: &DatasetMeta,
    index: usize,
    root: &Path,
    textures: Option<&TextureContext>,
) -> Result<(), SynthError> {
    let s = &meta.subjects[index];
    let mut rng = subject_rng(meta.seed.unwrap_or(0), index);
    let subject = make_subject(pop, template, s.id.clone(), &mut rng);
    let dir = root.join("subjects").join(&s.id);
    for sub in ["facs", "performance"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(|e| SynthError::io(&dir, e))?;
    }
    write_points(&dir.join("neutral.ply"), neutral_scan(pop, &subject, &mut rng))?;
    let names: Vec<&str> = meta.blendshape_names.iter().map(String::as_str).collect();
    let centre = rigid_centre(template, &subject.neutral);
    let mut facs_truth = BTreeMap::new();
    for name in meta.expression_set(&s.set) {
        let e = meta.expression(name).expect("validated set");
        let (points, t) = scan(pop, &subject, facs_weights(&e.labels, &names, &mut rng), centre, &mut rng);
        write_points(&dir.join("facs").join(format!("{name}.ply")), points)?;
        facs_truth.insert(name.clone(), t);
    }
    let mut perf_truth: BTreeMap<String, ScanTruth> = BTreeMap::new();
    for k in 1..=meta.performances_per_subject {
        let name = format!("P{k:02}");
        let (points, t) = scan(pop, &subject, performance_weights(&names, &mut rng), centre, &mut rng);
        write_points(&dir.join("performance").join(format!("{name}.ply")), points)?;
        perf_truth.insert(name, t);
    }
    if let Some(tx) = textures {
        // Own stream: the geometry above is byte-identical with or without textures.
        let mut trng = skin::texture_rng(meta.seed.unwrap_or(0), index);
        let (skin, skin_truth) = skin::subject_skin(&tx.atlas, &tx.population, pop, &names, &subject, &mut trng);
        // Strain from the subject's true, noiseless expression of each scan.
        let expressions: Vec<(String, Vec<Vec3>)> = meta
            .expression_set(&s.set)
            .iter()
            .map(|name| (name.clone(), crate::perform::expression(pop, &subject, &facs_truth[name].weights)))
            .collect();
        skin::write::write_subject_textures(root, &skin, &skin_truth, &expressions, tx.options)?;
    }
    truth::write_subject(&root.join("truth").join(&s.id), &subject, facs_truth, perf_truth)
}

/// Generates the database at `out`. Nothing appears at `out` unless every subject was
/// written.
pub fn generate(template: &Template, options: &SynthOptions, out: &Path, progress: &dyn Progress) -> Result<DatasetMeta, SynthError> {
    if options.subjects == 0 {
        return Err(SynthError::Invalid { path: out.to_owned(), message: "--subjects must be at least 1".into() });
    }
    if let Some(t) = &options.textures {
        if !(skin::MIN_RESOLUTION..=skin::MAX_RESOLUTION).contains(&t.resolution) {
            return Err(SynthError::Invalid {
                path: out.to_owned(),
                message: format!("--texture-res {} is outside {}–{}", t.resolution, skin::MIN_RESOLUTION, skin::MAX_RESOLUTION),
            });
        }
    }
    if out.exists() && !options.force {
        return Err(SynthError::Invalid { path: out.to_owned(), message: "already exists (pass --force to replace it)".into() });
    }
    // Built beside `out` and swapped in whole (facerig_core::fsutil::OutputDir).
    let tmp = facerig_core::fsutil::OutputDir::create(out, "synth").map_err(|e| SynthError::io(out, e))?;

    let pop = Population::new(template);
    let meta = dataset_meta(template, options);
    let textures = options.textures.as_ref().map(|o| TextureContext {
        atlas: SkinAtlas::new(template, o.resolution),
        population: SkinPopulation::new(template.identity_count),
        options: o,
    });
    progress.start("generating subjects", meta.subjects.len() as u64);
    (0..meta.subjects.len())
        .into_par_iter()
        .try_for_each(|i| {
            let r = write_subject(&pop, template, &meta, i, tmp.path(), textures.as_ref());
            progress.advance(1);
            r
        })?;
    progress.finish();
    let json = tmp.path().join("dataset.json");
    std::fs::write(&json, serde_json::to_string_pretty(&meta).expect("serializable")).map_err(|e| SynthError::io(&json, e))?;

    tmp.commit().map_err(|e| SynthError::io(out, e))?;
    Ok(meta)
}
