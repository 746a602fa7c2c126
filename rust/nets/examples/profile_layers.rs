//! Time of each kind of layer of the generator in candle (CPU), to see what limits inference.
use candle_core::{DType, Device, Tensor};
use std::time::Instant;
fn t<F: FnMut() -> Tensor>(name: &str, mut f: F) {
    for _ in 0..3 {
        f();
    }
    let n = 30;
    let s = Instant::now();
    for _ in 0..n {
        f();
    }
    println!(
        "{name:48} {:.3} ms",
        s.elapsed().as_secs_f64() * 1000.0 / n as f64
    );
}
fn main() {
    let d = Device::Cpu;
    let r = |s: &[usize]| Tensor::randn(0f32, 1.0, s, &d).unwrap();
    // encoder convs 4x4 s2
    for (ci, co, h) in [
        (3usize, 32usize, 64usize),
        (168, 32, 64),
        (32, 64, 32),
        (64, 128, 16),
        (128, 128, 8),
    ] {
        let x = r(&[1, ci, h, h]);
        let w = r(&[co, ci, 4, 4]);
        t(&format!("conv4x4s2 {ci}->{co} @{h}"), || {
            x.conv2d(&w, 1, 2, 1, 1).unwrap()
        });
    }
    // decoder transposed convs: native vs 2x2 conv phases
    for (ci, co, h) in [
        (128usize, 128usize, 4usize),
        (128, 64, 8),
        (64, 32, 16),
        (32, 42, 32),
        (32, 123, 32),
    ] {
        let x = r(&[1, ci, h, h]);
        let w = r(&[ci, co, 4, 4]);
        let k = r(&[co, ci, 2, 2]);
        t(&format!("convT native {ci}->{co} @{h}"), || {
            x.conv_transpose2d(&w, 1, 0, 2, 1).unwrap()
        });
        let xp = x
            .pad_with_zeros(2, 1, 1)
            .unwrap()
            .pad_with_zeros(3, 1, 1)
            .unwrap();
        t(&format!("  one 2x2 phase conv {ci}->{co} @{h}"), || {
            xp.narrow(2, 0, h + 1)
                .unwrap()
                .narrow(3, 0, h + 1)
                .unwrap()
                .conv2d(&k, 0, 1, 1, 1)
                .unwrap()
        });
        let y = r(&[1, co, h, h, 2]);
        t(&format!("  stack/reshape interleave {co} @{h}"), || {
            Tensor::stack(&[y.clone(), y.clone()], 3)
                .unwrap()
                .reshape((1, co, 2 * h, 2 * h))
                .unwrap()
        });
    }
    let x = r(&[1, 128, 4, 4]);
    let gn = candle_nn::GroupNorm::new(
        Tensor::ones(128, DType::F32, &d).unwrap(),
        Tensor::zeros(128, DType::F32, &d).unwrap(),
        128,
        128,
        1e-5,
    )
    .unwrap();
    t("group norm 128 @4", || {
        candle_core::Module::forward(&gn, &x).unwrap()
    });
    let o = r(&[1, 55, 3, 64, 64]);
    let idx = Tensor::arange(0u32, 55, &d).unwrap();
    let m = r(&[1, 55, 1, 64, 64]);
    t("index_select 55x3x64x64", || {
        o.index_select(&idx, 1).unwrap()
    });
    t("broadcast_mul mask", || o.broadcast_mul(&m).unwrap());
    println!("threads {}", candle_core::utils::get_num_threads());
}
