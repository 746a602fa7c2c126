//! The shipped weights (models/): candle reproduces PyTorch's outputs for them
//! (tests/fixtures/shipped.safetensors, made by `python -m facerig_train fixture --models
//! models --shipped-out …`), and the predictor makes finite shapes that differ from the
//! template's.

use candle_core::{DType, Device, Tensor};
use facerig_core::{LoadOptions, Silent, Template};
use facerig_nets::model::{NetworkFile, UpsampleImpl};
use facerig_nets::predictor::{ESTIMATION_FILE, SINGLE_FILE, TUNING_FILE, WEIGHTS_FILE};
use facerig_nets::{models_dir, Predictor, Stage};
use glam::Vec3;
use std::path::{Path, PathBuf};

const TOLERANCE: f32 = 1e-4;

fn models() -> PathBuf {
    models_dir(Some(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
    ))
    .unwrap()
}

fn subsample(t: &Tensor, stride: usize) -> Vec<f32> {
    let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
    v.into_iter().step_by(stride).collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn shipped_weights_reproduce_pytorch() {
    let dir = models();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/shipped.safetensors");
    let bytes = std::fs::read(&fixture).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let stride: usize = meta.metadata().as_ref().unwrap()["stride"].parse().unwrap();
    let dev = Device::Cpu;
    let vb = candle_nn::VarBuilder::from_buffered_safetensors(bytes, DType::F32, &dev).unwrap();
    let get = |n: &str| vb.get_unchecked_dtype(n, DType::F32).unwrap();
    let x = get("input.x");
    let load = |file: &str| {
        let p = dir.join(file);
        NetworkFile::read(&p)
            .unwrap()
            .generator(&p, &dev, UpsampleImpl::Phases)
            .unwrap()
    };
    let est = load(ESTIMATION_FILE);
    let y = est.forward(&x, None).unwrap();
    let d = max_diff(
        &subsample(&y, stride),
        &get("output.estimation").to_vec1::<f32>().unwrap(),
    );
    assert!(d < TOLERANCE, "estimation: {d}");
    let ft = load(TUNING_FILE);
    let d = max_diff(
        &subsample(&ft.forward(&x, Some(&y)).unwrap(), stride),
        &get("output.tuning").to_vec1::<f32>().unwrap(),
    );
    assert!(d < TOLERANCE, "tuning: {d}");
    let single = load(SINGLE_FILE);
    let d = max_diff(
        &subsample(&single.forward(&x, None).unwrap(), stride),
        &get("output.single").to_vec1::<f32>().unwrap(),
    );
    assert!(d < TOLERANCE, "single branch: {d}");
    let p = dir.join(WEIGHTS_FILE);
    let bwp = NetworkFile::read(&p)
        .unwrap()
        .weight_predictor(&p, &dev)
        .unwrap();
    let w = bwp.forward(&get("input.scan")).unwrap();
    let d = max_diff(&subsample(&w, 1), &subsample(&get("output.weights"), 1));
    assert!(d < TOLERANCE, "weights: {d}");
}

#[test]
fn predictor_gives_finite_blendshapes_that_differ_from_the_template() {
    let t = Template::load(&LoadOptions::default(), &Silent).unwrap();
    let predictor = Predictor::load(&t, &models()).unwrap();
    let (_, mesh) = facerig_core::identity::sample_identity(&t, 7, 1.0);
    let face = t.part("Face").unwrap().vertices.clone();
    let v = t.vertex_count();
    for stage in [
        Stage::Full,
        Stage::Estimation,
        Stage::SingleBranch,
        Stage::Compact,
    ] {
        assert!(predictor.has(stage), "{stage:?} shipped");
        let shapes = predictor.predict(&t, &mesh.positions, stage).unwrap();
        assert_eq!(shapes.len(), 55);
        let mut largest = 0.0f32;
        for (s, b) in shapes.iter().zip(&t.blendshapes) {
            assert_eq!(s.name, b.name);
            assert!(
                s.deltas.iter().all(|d| d.is_finite()),
                "{stage:?} {}: finite",
                s.name
            );
            assert!(s.indices.windows(2).all(|w| w[0] < w[1]));
            let (ds, db) = (s.dense(v), b.dense(v));
            for i in 0..v {
                let diff = (ds[i] - db[i]).length();
                if face.contains(&(i as u32)) {
                    largest = largest.max(diff);
                } else {
                    assert_eq!(
                        ds[i], db[i],
                        "{stage:?} {}: vertex {i} outside the face keeps the template delta",
                        s.name
                    );
                }
            }
        }
        assert!(
            largest > 1e-3,
            "{stage:?}: the shapes differ from the template (largest {largest} cm)"
        );
        // The pupils' face-region offsets are zero.
        let pupil = &shapes[53];
        assert_eq!(
            pupil.dense(v)[..face.end as usize],
            t.blendshapes[53].dense(v)[..face.end as usize]
        );
        let _: Vec<Vec3> = pupil.deltas.clone();
    }
    // Stage outputs are deterministic.
    let a = predictor.offsets(&t, &mesh.positions, Stage::Full).unwrap();
    let b = predictor.offsets(&t, &mesh.positions, Stage::Full).unwrap();
    assert_eq!(a, b);
}

/// A predictor loaded for one stage gives that stage's blendshapes bit for bit as the
/// one that loads every network, and says which it has not loaded.
#[test]
fn a_predictor_loaded_for_one_stage_predicts_as_the_full_one() {
    let t = Template::load(&LoadOptions::default(), &Silent).unwrap();
    let full = Predictor::load(&t, &models()).unwrap();
    let compact = Predictor::load_for(&t, &models(), Stage::Compact).unwrap();
    assert!(compact.has(Stage::Compact));
    for stage in [Stage::Full, Stage::Estimation, Stage::SingleBranch] {
        assert!(!compact.has(stage), "{stage:?} not loaded");
    }
    assert_eq!(compact.space.resolution, full.space.resolution);
    let (_, mesh) = facerig_core::identity::sample_identity(&t, 7, 1.0);
    let bits = |shapes: Vec<facerig_core::template::Blendshape>| -> Vec<(String, Vec<u32>, Vec<[u32; 3]>)> {
        shapes.into_iter().map(|s| (s.name, s.indices, s.deltas.iter().map(|d| d.to_array().map(f32::to_bits)).collect())).collect()
    };
    assert_eq!(
        bits(compact.predict(&t, &mesh.positions, Stage::Compact).unwrap()),
        bits(full.predict(&t, &mesh.positions, Stage::Compact).unwrap())
    );
    let e = compact.predict(&t, &mesh.positions, Stage::Estimation).err().expect("not loaded");
    assert!(e.to_string().contains("not loaded"), "{e}");
    let estimation = Predictor::load_for(&t, &models(), Stage::Estimation).unwrap();
    assert!(estimation.has(Stage::Estimation) && !estimation.has(Stage::Full) && !estimation.has(Stage::Compact));
}
