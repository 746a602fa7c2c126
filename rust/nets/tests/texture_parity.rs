//! candle reproduces PyTorch on the texture networks' golden fixture
//! (`python -m facerig_train textures --fixture rust/nets/tests/fixtures/texture_parity.safetensors`):
//! small networks of each kind with random weights and instance-norm affines, fixed inputs
//! (one not a multiple of the downsampling), PyTorch's outputs; max abs diff < 1e-4.
//! Also: the shipped weights (models/) load, give finite maps in range, and the same
//! outputs on a second load.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facerig_nets::model::UpsampleImpl;
use facerig_nets::texture::{SuperRes, TextureNet, TextureNetConfig, TextureNetworks};
use std::collections::HashMap;
use std::path::Path;

const TOLERANCE: f32 = 1e-4;

fn fixture() -> (Vec<u8>, HashMap<String, String>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/texture_parity.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    (bytes, meta.metadata().clone().unwrap())
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn texture_networks_match_pytorch_on_the_golden_fixture() {
    let (bytes, info) = fixture();
    let dev = Device::Cpu;
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &dev).unwrap();
    let get = |name: &str| vb.get_unchecked_dtype(name, DType::F32).unwrap();
    for imp in [UpsampleImpl::Phases, UpsampleImpl::Native] {
        for role in ["albedo", "detail"] {
            let cfg: TextureNetConfig = serde_json::from_str(&info[&format!("config.{role}")]).unwrap();
            let net = TextureNet::load(vb.pp(role), cfg, imp).unwrap();
            let y = net.forward(&get(&format!("input.{role}"))).unwrap();
            let d = max_abs_diff(&y, &get(&format!("output.{role}")));
            assert!(d < TOLERANCE, "{imp:?} {role}: max abs diff {d}");
        }
        let cfg: TextureNetConfig = serde_json::from_str(&info["config.super_res"]).unwrap();
        let sr = SuperRes::load(vb.pp("super_res"), cfg, imp).unwrap();
        let y = sr.forward(&get("input.super_res")).unwrap();
        let d = max_abs_diff(&y, &get("output.super_res"));
        assert!(d < TOLERANCE, "{imp:?} super_res: max abs diff {d}");
    }
    // The detail input is 18 × 14: padded to a multiple of 4 inside, cropped back.
    assert_eq!(get("output.detail").dims(), &[2, 3, 18, 14]);
}

#[test]
fn strain_features_match_pytorch_on_the_golden_fixture() {
    let (bytes, info) = fixture();
    let cfg: TextureNetConfig = serde_json::from_str(&info["config.detail"]).unwrap();
    assert!(cfg.strain_features && cfg.in_channels == 12 + facerig_nets::strain::STRAIN_CHANNELS, "{cfg:?}");
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &Device::Cpu).unwrap();
    let get = |name: &str| -> Vec<f32> { vb.get_unchecked_dtype(name, DType::F32).unwrap().flatten_all().unwrap().to_vec1().unwrap() };
    let dims = vb.get_unchecked_dtype("input.strain_geometry", DType::F32).unwrap().dims().to_vec();
    let (h, w) = (dims[2], dims[3]);
    let ours = facerig_nets::strain::strain_features(&get("input.strain_geometry"), &get("input.strain_offset"), h, w);
    let theirs = get("output.strain");
    let d = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(d < TOLERANCE, "strain features: max abs diff {d}");
    // The fixture strains most texels measurably and within the clamp.
    let spread = theirs.iter().filter(|v| v.abs() > 0.01 && v.abs() < 1.0).count();
    assert!(spread > theirs.len() / 2, "strain fixture exercises the features: {spread} of {}", theirs.len());
}

#[test]
fn the_cascade_matches_pytorch_with_strain_fed_to_both_networks() {
    // `predict` builds each network's input itself (scales, strain last, network 1's clamped
    // albedo into network 2): the order and scaling must be PyTorch's.
    let (bytes, info) = fixture();
    let dev = Device::Cpu;
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &dev).unwrap();
    let net = |role: &str| {
        let cfg: TextureNetConfig = serde_json::from_str(&info[&format!("config.{role}")]).unwrap();
        assert!(cfg.strain_features, "{role}: the fixture feeds strain to both networks");
        TextureNet::load(vb.pp(role), cfg, UpsampleImpl::Phases).unwrap()
    };
    let nets = TextureNetworks::from_networks(net("albedo"), net("detail"));
    let get = |name: &str| -> Vec<f32> { vb.get_unchecked_dtype(name, DType::F32).unwrap().flatten_all().unwrap().to_vec1().unwrap() };
    let r = vb.get_unchecked_dtype("input.cascade_albedo", DType::F32).unwrap().dims()[3];
    let maps = nets.predict(&get("input.cascade_albedo"), &get("input.cascade_geometry"), &get("input.cascade_offset"), r).unwrap();
    for (name, ours) in [("albedo", &maps.albedo), ("specular", &maps.specular), ("displacement", &maps.displacement)] {
        let theirs = get(&format!("output.cascade_{name}"));
        assert_eq!(ours.len(), theirs.len(), "{name}");
        let d = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(d < TOLERANCE, "cascade {name}: max abs diff {d}");
    }
    // The fixture's albedo moves measurably, so the comparison covers network 1's output.
    let moved = maps.albedo.iter().zip(&get("input.cascade_albedo")).filter(|(a, b)| (*a - *b).abs() > 1e-3).count();
    assert!(moved > maps.albedo.len() / 2, "{moved} of {} albedo texels moved", maps.albedo.len());
}

fn shipped() -> Option<TextureNetworks> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    if !TextureNetworks::has(&dir) {
        // models/ is in the repository: under CI=true a missing network is a failure.
        assert!(std::env::var("CI").as_deref() != Ok("true"), "CI=true and no shipped texture networks in {}", dir.display());
        eprintln!("no shipped texture networks in {}: skipped", dir.display());
        return None;
    }
    Some(TextureNetworks::load(&dir).unwrap())
}

#[test]
fn shipped_networks_give_finite_maps_in_range_and_the_same_outputs_after_reloading() {
    let Some(nets) = shipped() else { return };
    let r = 64;
    // A smooth albedo, a curved geometry and an offset that pulls one corner in.
    let mut albedo = vec![0.0f32; 3 * r * r];
    let mut geometry = vec![0.0f32; 3 * r * r];
    let mut offset = vec![0.0f32; 3 * r * r];
    for y in 0..r {
        for x in 0..r {
            let (u, v) = (x as f32 / r as f32, y as f32 / r as f32);
            let i = y * r + x;
            for (c, base) in [0.55f32, 0.35, 0.3].iter().enumerate() {
                albedo[c * r * r + i] = base + 0.05 * (7.0 * u).sin() * (5.0 * v).cos();
            }
            geometry[i] = 20.0 * (u - 0.5);
            geometry[r * r + i] = 20.0 * (0.5 - v);
            geometry[2 * r * r + i] = 5.0 - 10.0 * ((u - 0.5).powi(2) + (v - 0.5).powi(2));
            offset[i] = -0.3 * u * v;
            offset[r * r + i] = 0.2 * u * u;
        }
    }
    let a = nets.predict(&albedo, &geometry, &offset, r).unwrap();
    assert_eq!((a.albedo.len(), a.specular.len(), a.displacement.len()), (3 * r * r, r * r, r * r));
    assert!(a.albedo.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(a.specular.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(a.displacement.iter().all(|v| v.is_finite() && v.abs() < 10.0));
    let again = TextureNetworks::load(&nets.dir).unwrap().predict(&albedo, &geometry, &offset, r).unwrap();
    assert_eq!(a.albedo, again.albedo);
    assert_eq!(a.specular, again.specular);
    assert_eq!(a.displacement, again.displacement);
    // Zero offset: the albedo network starts from (and stays near) the neutral albedo.
    let zero = nets.predict(&albedo, &geometry, &vec![0.0; 3 * r * r], r).unwrap();
    let mean_change: f32 = zero.albedo.iter().zip(&albedo).map(|(p, q)| (p - q).abs()).sum::<f32>() / albedo.len() as f32;
    assert!(mean_change < 0.05, "neutral in, albedo moved by {mean_change} on average");
}
