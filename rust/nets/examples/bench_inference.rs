//! Inference time of each network stage on the CPU, median of N runs after warm-up, as JSON
//! (`python -m facerig_train bench` runs this and the same networks in PyTorch): `phases`
//! is the shipped path (`facerig_nets::conv`), `native` candle's own layers.
//!
//! `cargo run --release --ignore-rust-version -p facerig-nets --example bench_inference -- [MODELS] [RUNS]`
use candle_core::{DType, Device, Tensor};
use facerig_nets::model::{NetworkFile, UpsampleImpl};
use facerig_nets::predictor::{ESTIMATION_FILE, SINGLE_FILE, TUNING_FILE, WEIGHTS_FILE};
use std::path::PathBuf;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time<F: FnMut()>(runs: usize, mut f: F) -> f64 {
    for _ in 0..3 {
        f();
    }
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1000.0
            })
            .collect(),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| facerig_nets::models_dir(None).unwrap());
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let dev = Device::Cpu;
    let mut out = serde_json::Map::new();
    out.insert(
        "threads".into(),
        candle_core::utils::get_num_threads().into(),
    );
    for imp in [UpsampleImpl::Phases, UpsampleImpl::Native] {
        let key = format!("{imp:?}").to_lowercase();
        let est_path = dir.join(ESTIMATION_FILE);
        let est = NetworkFile::read(&est_path)
            .unwrap()
            .generator(&est_path, &dev, imp)
            .unwrap();
        let r = est.config.resolution;
        let x = (Tensor::randn(0f32, 1.0, (1, 3, r, r), &dev).unwrap() * 0.3).unwrap();
        let mut m = serde_json::Map::new();
        m.insert(
            "estimation_ms".into(),
            time(runs, || {
                est.forward(&x, None).unwrap();
            })
            .into(),
        );
        let initial = est.forward(&x, None).unwrap();
        let tp = dir.join(TUNING_FILE);
        if tp.exists() {
            let ft = NetworkFile::read(&tp)
                .unwrap()
                .generator(&tp, &dev, imp)
                .unwrap();
            m.insert(
                "tuning_ms".into(),
                time(runs, || {
                    ft.forward(&x, Some(&initial)).unwrap();
                })
                .into(),
            );
        }
        let sp = dir.join(SINGLE_FILE);
        if sp.exists() {
            let single = NetworkFile::read(&sp)
                .unwrap()
                .generator(&sp, &dev, imp)
                .unwrap();
            m.insert(
                "single_ms".into(),
                time(runs, || {
                    single.forward(&x, None).unwrap();
                })
                .into(),
            );
        }
        let wp = dir.join(WEIGHTS_FILE);
        if wp.exists() && imp == UpsampleImpl::Phases {
            let bwp = NetworkFile::read(&wp)
                .unwrap()
                .weight_predictor(&wp, &dev)
                .unwrap();
            let rb = bwp.config.resolution;
            let s = Tensor::zeros((1, 3, rb, rb), DType::F32, &dev).unwrap();
            m.insert(
                "weights_ms".into(),
                time(runs, || {
                    bwp.forward(&s).unwrap();
                })
                .into(),
            );
        }
        out.insert(key, m.into());
    }
    println!("{}", serde_json::Value::Object(out));
}
