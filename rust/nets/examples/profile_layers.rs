//! Time of each kind of layer of the networks on the CPU, candle's own layers beside the
//! project's (`facerig_nets::conv`), in one run, to see what limits inference:
//!
//!     cargo run --release --ignore-rust-version -p facerig-nets --example profile_layers [-- --texture]
//!
//! Each line: the layer, candle's time, `conv`'s time, their ratio and `conv`'s GMAC/s.
//! `--texture` adds the texture networks' layers at 1K.
use candle_core::{DType, Device, Tensor};
use facerig_nets::conv::{Act, Conv2d, ConvT2d, InstanceNorm, Map};
use std::time::Instant;

fn time<F: FnMut()>(n: usize, mut f: F) -> f64 {
    f();
    let s = Instant::now();
    for _ in 0..n {
        f();
    }
    s.elapsed().as_secs_f64() * 1000.0 / n as f64
}

fn row(name: &str, macs: f64, candle: f64, ours: f64) {
    println!("{name:40} candle {candle:9.3} ms   conv {ours:9.3} ms   {:5.2}x   {:5.1} GMAC/s", candle / ours, macs / ours / 1e6);
}

fn main() {
    let texture = std::env::args().any(|a| a == "--texture");
    let d = Device::Cpu;
    let r = |s: &[usize]| Tensor::randn(0f32, 1.0, s, &d).unwrap();
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let n = |h: usize| if h >= 512 { 2 } else if h >= 128 { 5 } else { 30 };
    // (c_in, c_out, k, stride, input size): the generators' encoder convolutions and
    // residual blocks, then (with --texture) the texture networks' at 1K.
    let mut convs = vec![(3usize, 32usize, 4usize, 2usize, 64usize), (168, 32, 4, 2, 64), (32, 64, 4, 2, 32), (64, 128, 4, 2, 16), (128, 128, 4, 2, 8), (128, 128, 3, 1, 4)];
    let mut convts = vec![(128usize, 128usize, 4usize), (128, 64, 8), (64, 32, 16), (32, 42, 32), (32, 123, 32)];
    if texture {
        convs.extend([(15, 16, 3, 1, 1024), (16, 32, 4, 2, 1024), (32, 64, 4, 2, 512), (64, 64, 3, 1, 256), (16, 3, 3, 1, 1024)]);
        convts.extend([(64, 32, 256), (32, 16, 512)]);
    }
    for (ci, co, k, s, h) in convs {
        let x = r(&[1, ci, h, h]);
        let w = r(&[co, ci, k, k]);
        let b = Tensor::zeros((1, co, 1, 1), DType::F32, &d).unwrap();
        let conv = Conv2d::new(&v(&w), &vec![0.0; co], ci, co, k, s, 1).unwrap();
        let m = Map::from_tensor(&x).unwrap().remove(0);
        let oh = (h + 2 - k) / s + 1;
        let macs = (oh * oh * co * ci * k * k) as f64;
        let tc = time(n(h), || {
            x.conv2d(&w, 1, s, 1, 1).unwrap().broadcast_add(&b).unwrap().relu().unwrap();
        });
        let to = time(n(h), || {
            conv.forward(&m, Act::Relu).unwrap();
        });
        row(&format!("conv {k}x{k}/{s} {ci}->{co} @{h}"), macs, tc, to);
    }
    for (ci, co, h) in convts {
        let x = r(&[1, ci, h, h]);
        let w = r(&[ci, co, 4, 4]);
        let conv = ConvT2d::new(&v(&w), &vec![0.0; co], ci, co).unwrap();
        let m = Map::from_tensor(&x).unwrap().remove(0);
        let macs = (4 * h * h * co * ci * 4) as f64;
        let tc = time(n(2 * h), || {
            x.conv_transpose2d(&w, 1, 0, 2, 1).unwrap();
        });
        let to = time(n(2 * h), || {
            conv.forward(&m, Act::Identity).unwrap();
        });
        row(&format!("convT {ci}->{co} @{h}->{}", 2 * h), macs, tc, to);
    }
    for (c, h) in [(128usize, 4usize), (64, 256)].into_iter().filter(|&(_, h)| texture || h < 256) {
        let x = r(&[1, c, h, h]);
        let gn = candle_nn::GroupNorm::new(Tensor::ones(c, DType::F32, &d).unwrap(), Tensor::zeros(c, DType::F32, &d).unwrap(), c, c, 1e-5).unwrap();
        let norm = InstanceNorm::new(&vec![1.0; c], &vec![0.0; c], 1e-5).unwrap();
        let id = Conv2d::new(&(0..c * c).map(|i| if i % (c + 1) == 0 { 1.0 } else { 0.0 }).collect::<Vec<_>>(), &vec![0.0; c], c, c, 1, 1, 0).unwrap();
        let m = Map::from_tensor(&x).unwrap().remove(0);
        let tc = time(n(h), || {
            candle_core::Module::forward(&gn, &x).unwrap();
        });
        // conv's norm takes its sums from the convolution before it; a 1×1 identity
        // convolution stands in for that one here (its time is included).
        let to = time(n(h), || {
            let (mut y, s) = id.forward_stats(&m, Act::Identity).unwrap();
            norm.apply(&mut y, &s, Act::Relu, None).unwrap();
        });
        row(&format!("instance norm {c} @{h} (conv: + 1x1 conv)"), (h * h * c * c) as f64, tc, to);
    }
    println!("threads {}", rayon::current_num_threads());
}
