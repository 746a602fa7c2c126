//! `generate --texture-networks` with the shipped texture networks (models/): the rig gets
//! a full dynamic texture set of the requested size, with finite maps; bad input fails
//! before any work.

use facerig_textures::io::{read_texture, write_png, PngOptions, Texture};
use std::path::Path;
use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facerig-usd")).args(args).output().expect("run facerig-usd")
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn generate_with_texture_networks_writes_finite_maps_of_the_requested_size() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    if !models.join(facerig_nets::texture::ALBEDO_FILE).is_file() {
        // models/ is in the repository: under CI=true a missing network is a failure.
        assert!(std::env::var("CI").as_deref() != Ok("true"), "CI=true and no shipped texture networks in {}", models.display());
        eprintln!("no shipped texture networks: skipped");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    // A 256² skin-coloured albedo with some texture.
    let r = 256;
    let data: Vec<f32> = (0..r * r)
        .flat_map(|i| {
            let (x, y) = ((i % r) as f32, (i / r) as f32);
            let n = 0.03 * ((0.3 * x).sin() * (0.21 * y).cos());
            [0.55 + n, 0.36 + n, 0.3 + n]
        })
        .collect();
    write_png(&dir.path().join("albedo.png"), &Texture::from_data(r, r, 3, data), PngOptions::SRGB8).unwrap();

    let o = run(&["generate", "--blendshapes", "template", "--texture-networks", "--out", &p("none")]);
    assert!(!o.status.success() && stderr(&o).contains("--albedo"), "{}", stderr(&o));
    assert!(!dir.path().join("none").exists(), "no partial output");

    let o = run(&["generate", "--blendshapes", "template", "--albedo", &p("albedo.png"), "--texture-networks", "--texture-res", "128", "--models", models.to_str().unwrap(), "--out", &p("rig")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rig = dir.path().join("rig");
    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(rig.join("textures/dynamic.json")).unwrap()).unwrap();
    assert_eq!(manifest["resolution"], 128);
    assert!(manifest["blendshapes"].as_array().unwrap().len() > 10, "packed influence of the rig's shapes");
    for kind in ["albedo", "specular", "displacement"] {
        let files = &manifest["maps"][kind];
        for v in ["neutral", "compress", "stretch"] {
            let t = read_texture(&rig.join("textures").join(files[v].as_str().unwrap())).unwrap();
            assert_eq!((t.width, t.height), (128, 128), "{kind} {v}");
            assert!(t.data.iter().all(|x| x.is_finite()), "{kind} {v}");
        }
    }
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(rig.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["inputs"]["texture_networks"]["expressions"], 26);
    assert!(rig.join("skin.mtlx").exists(), "the dynamic material as MaterialX");
    // Compress maps differ from the neutral: the networks changed something.
    let a = read_texture(&rig.join("textures").join(manifest["maps"]["albedo"]["compress"].as_str().unwrap())).unwrap();
    let n = read_texture(&rig.join("textures").join(manifest["maps"]["albedo"]["neutral"].as_str().unwrap())).unwrap();
    assert!(a.data.iter().zip(&n.data).any(|(x, y)| (x - y).abs() > 1e-3));
}
