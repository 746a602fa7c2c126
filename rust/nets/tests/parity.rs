//! candle reproduces PyTorch on the golden fixture (scripts/facerig_train/fixture.py):
//! small networks of every kind, fixed inputs, PyTorch's outputs; max abs diff < 1e-4.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facerig_nets::model::{
    Generator, GeneratorConfig, UpsampleImpl, WeightPredictor, WeightPredictorConfig,
};
use std::collections::HashMap;
use std::path::Path;

const TOLERANCE: f32 = 1e-4;

fn fixture() -> (Vec<u8>, HashMap<String, String>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/parity.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let info = meta.metadata().clone().unwrap();
    (bytes, info)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn candle_matches_pytorch_on_the_golden_fixture() {
    let (bytes, info) = fixture();
    let dev = Device::Cpu;
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &dev).unwrap();
    let get = |name: &str| vb.get_unchecked_dtype(name, DType::F32).unwrap();
    let x = get("input.x");
    let scan = get("input.scan");
    let est_cfg: GeneratorConfig = serde_json::from_str(&info["config.estimation"]).unwrap();
    let ft_cfg: GeneratorConfig = serde_json::from_str(&info["config.tuning"]).unwrap();
    let w_cfg: WeightPredictorConfig = serde_json::from_str(&info["config.weights"]).unwrap();
    assert!(
        est_cfg.active.contains(&false),
        "the fixture covers an inactive shape"
    );
    for imp in [UpsampleImpl::Phases, UpsampleImpl::Native] {
        let est = Generator::load(vb.pp("estimation"), est_cfg.clone(), imp).unwrap();
        let ft = Generator::load(vb.pp("tuning"), ft_cfg.clone(), imp).unwrap();
        let y = est.forward(&x, None).unwrap();
        let d = max_abs_diff(&y, &get("output.estimation"));
        assert!(d < TOLERANCE, "{imp:?} estimation: max abs diff {d}");
        let y_ft = ft.forward(&x, Some(&y)).unwrap();
        let d = max_abs_diff(&y_ft, &get("output.tuning"));
        assert!(d < TOLERANCE, "{imp:?} tuning: max abs diff {d}");
        eprintln!("{imp:?}: estimation and tuning within {TOLERANCE}");
    }
    let bwp = WeightPredictor::load(vb.pp("weights"), w_cfg).unwrap();
    let w = bwp.forward(&scan).unwrap();
    let d = max_abs_diff(&w, &get("output.weights"));
    assert!(d < TOLERANCE, "weights: max abs diff {d}");
}

#[test]
fn output_shapes_follow_the_config() {
    let (bytes, info) = fixture();
    let dev = Device::Cpu;
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &dev).unwrap();
    let cfg: GeneratorConfig = serde_json::from_str(&info["config.estimation"]).unwrap();
    let (n, r) = (cfg.shapes, cfg.resolution);
    let est = Generator::load(vb.pp("estimation"), cfg.clone(), UpsampleImpl::Phases).unwrap();
    for b in [1usize, 3] {
        let x = Tensor::zeros((b, 3, r, r), DType::F32, &dev).unwrap();
        let y = est.forward(&x, None).unwrap();
        assert_eq!(y.dims(), &[b, n, 3, r, r]);
        // An inactive shape's offsets are exactly zero.
        let inactive = cfg.active.iter().position(|a| !a).unwrap();
        let z = y
            .narrow(1, inactive, 1)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(z, 0.0);
    }
    let w_cfg: WeightPredictorConfig = serde_json::from_str(&info["config.weights"]).unwrap();
    let bwp = WeightPredictor::load(vb.pp("weights"), w_cfg.clone()).unwrap();
    let w = bwp
        .forward(
            &Tensor::zeros((4, 3, w_cfg.resolution, w_cfg.resolution), DType::F32, &dev).unwrap(),
        )
        .unwrap();
    assert_eq!(w.dims(), &[4, w_cfg.shapes]);
    let v: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
    assert!(v.iter().all(|&x| x > 0.0 && x < 1.0), "sigmoid outputs");
    // The tuning generator refuses to run without its initial offsets.
    let ft_cfg: GeneratorConfig = serde_json::from_str(&info["config.tuning"]).unwrap();
    let ft = Generator::load(vb.pp("tuning"), ft_cfg, UpsampleImpl::Phases).unwrap();
    assert!(ft
        .forward(
            &Tensor::zeros((1, 3, r, r), DType::F32, &dev).unwrap(),
            None
        )
        .is_err());
}
