//! The dynamic skin material written with openusd and read back with openusd: the inline
//! MaterialX network, its weight inputs and FaceRigAPI's dynamic assets (pxr, MaterialX and
//! Blender check the same files in tests/test_dynamic_material.py).

use facerig_core::identity::sample_identity;
use facerig_core::rig::Rig;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_usd_writer::skin::{self, node_count, standard_dynamic_skin};
use facerig_usd_writer::{write_rig, write_rig_with, write_skin_mtlx, LayerInfo, WriteOptions, SKIN_MTLX};
use openusd::usd;
use std::sync::OnceLock;

fn rig() -> &'static Rig {
    static R: OnceLock<Rig> = OnceLock::new();
    R.get_or_init(|| {
        let t = Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template");
        let (_, neutral) = sample_identity(&t, 11, 1.0);
        Rig::build(&t, &neutral.positions, &t.blendshapes, "template").unwrap()
    })
}

/// The rig with the first `shapes` blendshapes in its dynamic skin.
fn dynamic_rig(shapes: usize) -> Rig {
    let mut rig = rig().clone();
    let names: Vec<String> = rig.blendshape_names[..shapes].to_vec();
    rig.materials.iter_mut().find(|m| m.name == "Skin").unwrap().dynamic = Some(standard_dynamic_skin(&names));
    rig
}

/// Every prim under `path`, depth first.
fn subtree(stage: &usd::Stage, path: &str) -> Vec<usd::Prim> {
    let mut out = vec![stage.prim(path).unwrap()];
    let mut k = 0;
    while k < out.len() {
        let children = out[k].children().unwrap();
        out.extend(children);
        k += 1;
    }
    out
}

#[test]
fn the_inline_network_reads_back_with_every_connection_defined() {
    let rig = dynamic_rig(5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.usda");
    write_rig(&rig, &LayerInfo::default(), &path).unwrap();
    let stage = usd::Stage::open(path.to_str().unwrap()).unwrap();

    let mut shaders = 0;
    let mut connections = 0;
    for prim in subtree(&stage, "/FaceRig/Looks/Skin") {
        if prim.type_name().unwrap().as_deref() == Some("Shader") {
            shaders += 1;
        }
        for attr in prim.attributes().unwrap() {
            for target in attr.connections().unwrap() {
                connections += 1;
                assert!(stage.attribute(target.clone()).unwrap().is_defined().unwrap(), "{} → {target}", attr.path());
            }
        }
    }
    // 3 influence textures; + standard_surface, displacement; + the 4 PreviewSurface prims.
    assert_eq!(shaders, node_count(5, 3) + 2 + 4);
    assert!(connections > 60, "{connections}");

    let material = stage.prim("/FaceRig/Looks/Skin").unwrap();
    for name in &rig.blendshape_names[..5] {
        let input = material.attribute(format!("inputs:bs_{name}"));
        assert_eq!(input.get::<f32>().unwrap(), Some(0.0), "{name}");
        assert!(input.time_samples().unwrap().is_none_or(|s| s.is_empty()));
    }
    assert!(!material.attribute(format!("inputs:bs_{}", rig.blendshape_names[5])).is_defined().unwrap());
    let surface = material.attribute("outputs:mtlx:surface").connections().unwrap();
    assert_eq!(surface.len(), 1);
    assert_eq!(surface[0].to_string(), "/FaceRig/Looks/Skin/SR_skin.outputs:out");
    let id = stage.prim("/FaceRig/Looks/Skin/NG_skin_dynamic/weights_02").unwrap().attribute("info:id");
    assert_eq!(id.get::<openusd::sdf::Value>().unwrap(), Some(openusd::sdf::Value::token("ND_combine2_vector4VV")));
    let weight = stage.prim(format!("/FaceRig/Looks/Skin/NG_skin_dynamic/weight_{}", rig.blendshape_names[4]).as_str()).unwrap();
    assert_eq!(
        weight.attribute("inputs:in").connections().unwrap()[0].to_string(),
        format!("/FaceRig/Looks/Skin/NG_skin_dynamic.inputs:bs_{}", rig.blendshape_names[4])
    );

    let root = stage.prim("/FaceRig").unwrap();
    let shapes = root.attribute("faceRig:influenceShapes").get::<openusd::sdf::Value>().unwrap();
    let want: Vec<&str> = rig.blendshape_names[..5].iter().map(String::as_str).chain([""]).collect();
    assert_eq!(shapes, Some(openusd::sdf::Value::token_vec(want)));
}

#[test]
fn skin_mtlx_is_the_same_network() {
    let rig = dynamic_rig(4);
    let dir = tempfile::tempdir().unwrap();
    let written = write_skin_mtlx(&rig, dir.path()).unwrap().unwrap();
    assert_eq!(written, dir.path().join(SKIN_MTLX));
    let net = skin::rig_skin_network(&rig).unwrap().unwrap();
    assert_eq!(std::fs::read_to_string(&written).unwrap(), skin::mtlx_document(&net));
    // No temporary file is left behind; a rig without a dynamic skin writes nothing.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    let plain = tempfile::tempdir().unwrap();
    assert_eq!(write_skin_mtlx(self::rig(), plain.path()).unwrap(), None);
    assert_eq!(std::fs::read_dir(plain.path()).unwrap().count(), 0);
}

#[test]
fn animated_weights_copy_the_skel_animation() {
    let rig = dynamic_rig(2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.usdc");
    write_rig_with(&rig, &LayerInfo::default(), &path, &WriteOptions { animate_material_weights: true, ..Default::default() }).unwrap();
    let stage = usd::Stage::open(path.to_str().unwrap()).unwrap();
    let input = stage.prim("/FaceRig/Looks/Skin").unwrap().attribute(format!("inputs:bs_{}", rig.blendshape_names[1]));
    let a = &rig.animation;
    assert_eq!(input.time_samples().unwrap().map(|s| s.len()), Some(a.times.len()));
    for (k, &t) in a.times.iter().enumerate() {
        assert_eq!(input.get_at::<f32>(usd::TimeCode::new(t)).unwrap(), Some(a.weights[k][1]), "t = {t}");
    }
}

#[test]
fn a_bad_dynamic_skin_is_an_error_and_writes_nothing() {
    let mut rig = dynamic_rig(3);
    let skin = rig.materials.iter_mut().find(|m| m.name == "Skin").unwrap();
    skin.dynamic.as_mut().unwrap().influence[1].shapes[0] = Some("notAShape".into());
    let dir = tempfile::tempdir().unwrap();
    let e = write_rig(&rig, &LayerInfo::default(), &dir.path().join("rig.usdc")).unwrap_err().to_string();
    assert!(e.contains("notAShape") && e.contains("Skin"), "{e}");
    assert!(write_skin_mtlx(&rig, dir.path()).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
