//! Inference time of the texture networks on the CPU (`facerig_nets::conv`), per network, at 512² and 1K
//! (and the networks' own resolution), against the paper's V100 figures:
//!
//!     cargo run --release --ignore-rust-version -p facerig-nets --example texture_bench -- [MODELS] [RUNS]
//!
//! Prints one line per network and size: median and best of RUNS (after one warm-up).

use candle_core::{Device, Tensor};
use facerig_nets::resample::lanczos_resize;
use facerig_nets::strain::strain_features;
use facerig_nets::texture::TextureNetworks;
use std::path::PathBuf;
use std::time::Instant;

fn time<F: FnMut()>(runs: usize, mut f: F) -> (f64, f64) {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (t[t.len() / 2], t[0])
}

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = args.next().map(PathBuf::from).unwrap_or_else(|| PathBuf::from("models"));
    let runs: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(5);
    let nets = TextureNetworks::load(&dir).expect("texture networks");
    let dev = Device::Cpu;
    println!("threads {}", rayon::current_num_threads());
    for r in [nets.resolution(), 512, 1024] {
        let x1 = Tensor::rand(0f32, 1f32, (1, nets.albedo.config.in_channels, r, r), &dev).unwrap();
        let x2 = Tensor::rand(0f32, 1f32, (1, nets.detail.config.in_channels, r, r), &dev).unwrap();
        let (m1, b1) = time(runs, || {
            nets.albedo.forward(&x1).unwrap();
        });
        let (m2, b2) = time(runs, || {
            nets.detail.forward(&x2).unwrap();
        });
        println!("{r}: network 1 (albedo) median {m1:.1} ms (best {b1:.1}); network 2 (specular, displacement) median {m2:.1} ms (best {b2:.1})");
        if nets.albedo.config.strain_features || nets.detail.config.strain_features {
            let g: Vec<f32> = (0..3 * r * r).map(|i| ((i % 101) as f32).sin()).collect();
            let o: Vec<f32> = g.iter().map(|v| 0.01 * v).collect();
            let (ms, bs) = time(runs, || {
                strain_features(&g, &o, r, r);
            });
            println!("{r}: strain features (once for both networks) median {ms:.1} ms (best {bs:.1})");
        }
    }
    for r in [256usize, 512] {
        let maps: Vec<f32> = (0..5 * r * r).map(|i| (i % 97) as f32 / 97.0).collect();
        let (ml, bl) = time(runs, || {
            lanczos_resize(&maps, 5, r, 2 * r);
        });
        let sr = nets.super_res.as_ref().map(|sr| {
            let x = Tensor::from_slice(&maps, (1, 5, r, r), &dev).unwrap();
            time(runs, || {
                sr.forward(&x).unwrap();
            })
        });
        match sr {
            Some((ms, bs)) => println!("{r} → {}: Lanczos-3 median {ml:.1} ms (best {bl:.1}); super-resolution network median {ms:.1} ms (best {bs:.1})", 2 * r),
            None => println!("{r} → {}: Lanczos-3 median {ml:.1} ms (best {bl:.1}); no super-resolution network", 2 * r),
        }
    }
}
