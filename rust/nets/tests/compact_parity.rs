//! The compact variant in Rust reproduces PyTorch on its golden fixture
//! (`python -m facerig_train fixture --compact-out rust/nets/tests/fixtures/compact_parity.safetensors`):
//! small networks with a linear and a tanh identity code, random support and weights.

use facerig_nets::compact::{Compact, CompactConfig};
use std::path::Path;

const TOLERANCE: f32 = 1e-4;

fn floats(st: &safetensors::SafeTensors, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
    let data = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    (t.shape().to_vec(), data)
}

#[test]
fn compact_matches_pytorch_on_the_golden_fixture() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/compact_parity.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let info = meta.metadata().clone().unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (sshape, support) = floats(&st, "support");
    let (n, v) = (sshape[0], sshape[1]);
    // Shape-major, vertices ascending: the order the export writes and `Compact::load` rebuilds.
    let entries: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| (0..v).map(move |x| (i, x)))
        .filter(|&(i, x)| support[i * v + x] != 0.0)
        .collect();
    let (cshape, c) = floats(&st, "input.c");
    let d = cshape[1];
    for activation in ["linear", "tanh"] {
        let config: CompactConfig = serde_json::from_str(&info[&format!("config.{activation}")]).unwrap();
        assert_eq!(config.activation, activation);
        let prefixed = |name: &str| format!("{activation}.{name}");
        // The network reads its tensors by their plain names: re-serialize this variant's.
        let names: Vec<&str> = if activation == "tanh" {
            vec!["P", "p", "A", "a", "U", "b"]
        } else {
            vec!["P", "A", "a", "U", "b"]
        };
        let views: Vec<(String, safetensors::tensor::TensorView)> = names
            .iter()
            .map(|name| (name.to_string(), st.tensor(&prefixed(name)).unwrap()))
            .collect();
        let own = safetensors::serialize(views, &None).unwrap();
        let own = safetensors::SafeTensors::deserialize(&own).unwrap();
        let net = Compact::from_tensors(&own, config, entries.clone(), &path).unwrap();
        let (_, expected) = floats(&st, &format!("output.{activation}"));
        let mut worst = 0.0f32;
        let mut moved = 0.0f32;
        for b in 0..cshape[0] {
            let offsets = net.offsets(&c[b * d..(b + 1) * d]).unwrap();
            for (i, shape) in offsets.iter().enumerate() {
                for (x, o) in shape.iter().enumerate() {
                    for (k, value) in o.to_array().into_iter().enumerate() {
                        let e = expected[((b * n + i) * 3 + k) * v + x];
                        worst = worst.max((value - e).abs());
                        moved = moved.max(e.abs());
                    }
                }
            }
        }
        assert!(moved > 0.1, "{activation}: the fixture's offsets are not trivial ({moved})");
        assert!(worst < TOLERANCE, "{activation}: max abs diff {worst}");
    }
}

#[test]
fn compact_rejects_an_unknown_activation_and_support_outside_its_shapes() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/compact_parity.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let info = meta.metadata().clone().unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut config: CompactConfig = serde_json::from_str(&info["config.linear"]).unwrap();
    config.activation = "relu".into();
    let err = Compact::from_tensors(&st, config, vec![], &path).err().expect("an unknown activation is an error");
    assert!(err.to_string().contains("relu"), "{err}");
    let config: CompactConfig = serde_json::from_str(&info["config.linear"]).unwrap();
    let err = Compact::from_tensors(&st, config.clone(), vec![(config.shapes, 0)], &path)
        .err()
        .expect("a support entry outside the shapes is an error");
    assert!(err.to_string().contains("outside"), "{err}");
}
