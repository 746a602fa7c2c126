//! The rig data model (facerig_core::rig) and the writer on the real template.

use facerig_core::identity::sample_identity;
use facerig_core::rig::{Rig, RigError, JOINTS};
use facerig_core::{LoadOptions, Silent, Template};
use facerig_usd_writer::{textures, write_rig, LayerInfo};
use glam::Vec3;
use openusd::usd;
use std::collections::BTreeSet;
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

fn rig() -> &'static Rig {
    static R: OnceLock<Rig> = OnceLock::new();
    R.get_or_init(|| {
        let t = template();
        let (_, neutral) = sample_identity(t, 11, 1.0);
        Rig::build(t, &neutral.positions, &t.blendshapes, "template").unwrap()
    })
}

#[test]
fn one_mesh_per_part_with_seam_copies() {
    let r = rig();
    let t = template();
    let names: Vec<&str> = r.meshes.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, t.parts.iter().map(|p| p.name).collect::<Vec<_>>());
    let c = r.counts();
    assert_eq!((c.meshes, c.faces, c.seam_copies), (17, 26384, 362));
    assert_eq!(c.points, t.vertex_count() + 362);
    for (m, p) in r.meshes.iter().zip(&t.parts) {
        assert_eq!(m.own_points, p.vertices.len());
        assert!(m.template_vertices[..m.own_points].iter().copied().eq(p.vertices.clone()));
        // Copies are lower-part vertices (faces go to their highest vertex's part).
        assert!(m.template_vertices[m.own_points..].iter().all(|&v| v < p.vertices.start));
        assert!(m.face_vertex_indices.iter().all(|&i| (i as usize) < m.points.len()));
        assert_eq!(m.face_vertex_counts.iter().sum::<u32>() as usize, m.face_vertex_indices.len());
        assert_eq!(m.uv_indices.len(), m.face_vertex_indices.len());
        assert!(m.uv_indices.iter().all(|&i| (i as usize) < m.uvs.len()));
        if m.own_points < m.points.len() {
            assert!(["HeadNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight"].contains(&p.name), "{}", p.name);
        }
        // Materials: one binding, or subsets partitioning the faces.
        if m.material.is_none() {
            let mut faces: Vec<u32> = m.subsets.iter().flat_map(|s| s.faces.iter().copied()).collect();
            faces.sort_unstable();
            assert!(faces.iter().copied().eq(0..m.face_vertex_counts.len() as u32), "{}", m.name);
        }
    }
    assert_eq!(
        r.mesh("EyeballLeft").unwrap().subsets.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(),
        ["Iris", "Sclera"]
    );
}

#[test]
fn shapes_are_sparse_nonempty_and_keep_seams_closed() {
    let r = rig();
    let t = template();
    let mut union = BTreeSet::new();
    for m in &r.meshes {
        for s in &m.shapes {
            assert!(!s.point_indices.is_empty());
            assert_eq!(s.point_indices.len(), s.offsets.len());
            assert!(s.point_indices.windows(2).all(|w| w[0] < w[1]));
            let shape = &t.blendshapes[s.blendshape];
            for (&p, &d) in s.point_indices.iter().zip(&s.offsets) {
                let v = m.template_vertices[p as usize];
                let k = shape.indices.binary_search(&v).expect("moved vertex");
                assert_eq!(shape.deltas[k], d);
            }
            // Only the points the shape moves: every moved vertex of this mesh is listed.
            let moved = m.template_vertices.iter().filter(|v| shape.indices.binary_search(v).is_ok()).count();
            assert_eq!(moved, s.point_indices.len());
            union.insert(s.blendshape);
        }
    }
    assert_eq!(union.len(), 55);
    assert_eq!(r.blendshape_names.len(), 55);
}

#[test]
fn evaluate_is_neutral_plus_weighted_deltas() {
    let r = rig();
    let t = template();
    let (_, neutral) = sample_identity(t, 11, 1.0);
    let weights: Vec<f32> = (0..55).map(|k| ((k * 37 % 11) as f32) / 10.0).collect();
    let mut dense = neutral.positions.clone();
    for (s, &w) in t.blendshapes.iter().zip(&weights) {
        s.add_to(&mut dense, w);
    }
    for (m, pts) in r.meshes.iter().zip(r.evaluate(&weights)) {
        for (&v, p) in m.template_vertices.iter().zip(&pts) {
            assert!((dense[v as usize] - *p).abs().max_element() < 1e-5, "{} vertex {v}", m.name);
        }
    }
}

#[test]
fn skeleton_and_animation() {
    let r = rig();
    assert_eq!(r.skeleton.joints.iter().map(|j| j.path.as_str()).collect::<Vec<_>>(), JOINTS);
    let a = &r.animation;
    assert_eq!((a.start, a.end, a.times.len()), (0.0, 550.0, 111));
    assert_eq!(a.times[1], 5.0);
    assert_eq!(a.weights[1][0], 1.0);
    assert!(a.weights.iter().all(|w| w.len() == 55));
    // Eye joints sit inside their eyeballs.
    for (joint, mesh) in [(2, "EyeballLeft"), (3, "EyeballRight")] {
        let c = r.skeleton.joints[joint].bind_world.w_axis.truncate();
        let pts = &r.mesh(mesh).unwrap().points;
        let (lo, hi) = pts.iter().fold((Vec3::MAX, Vec3::MIN), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        assert!(c.cmpgt(lo).all() && c.cmplt(hi).all(), "{mesh}: {c} outside {lo}..{hi}");
        assert_eq!(r.mesh(mesh).unwrap().joint, joint);
    }
}

#[test]
fn build_rejects_bad_input() {
    let t = template();
    let mut neutral = t.neutral.positions.clone();
    assert!(matches!(Rig::build(t, &neutral[1..], &t.blendshapes, "template"), Err(RigError::VertexCount { .. })));
    neutral[42] = Vec3::new(f32::NAN, 0.0, 0.0);
    let e = Rig::build(t, &neutral, &t.blendshapes, "template").unwrap_err();
    assert!(e.to_string().contains("vertex 42"), "{e}");
    let mut shapes = t.blendshapes.clone();
    shapes.swap(0, 1);
    assert!(matches!(Rig::build(t, &t.neutral.positions, &shapes, "template"), Err(RigError::ShapeName { .. })));
    let mut shapes = t.blendshapes.clone();
    shapes[3].deltas.pop();
    assert!(matches!(Rig::build(t, &t.neutral.positions, &shapes, "template"), Err(RigError::BadShape { .. })));
}

#[test]
fn writer_round_trips_through_openusd_and_is_deterministic() {
    let r = rig();
    let dir = tempfile::tempdir().unwrap();
    let checked = textures::check_albedo(None).unwrap();
    textures::write_skin_albedo(&checked, dir.path()).unwrap();
    let info = LayerInfo { generator: "test".into(), version: "0".into(), inputs: Default::default() };
    for name in ["a.usda", "a.usdc", "b.usdc", "a.usdz"] {
        write_rig(r, &info, &dir.path().join(name)).unwrap();
    }
    assert_eq!(std::fs::read(dir.path().join("a.usdc")).unwrap(), std::fs::read(dir.path().join("b.usdc")).unwrap());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".facerig"))
        .collect();
    assert!(leftovers.is_empty());
    for name in ["a.usda", "a.usdc", "a.usdz"] {
        let stage = usd::Stage::open(dir.path().join(name).to_str().unwrap()).unwrap();
        assert_eq!(stage.default_prim().unwrap().as_str(), "FaceRig");
        let mut shapes = 0;
        let mut paths = Vec::new();
        stage.traverse(usd::PrimPredicate::DEFAULT, |p| paths.push(p.clone())).unwrap();
        for p in &paths {
            if stage.prim(p.clone()).unwrap().type_name().unwrap().is_some_and(|t| t.as_str() == "BlendShape") {
                shapes += 1;
            }
        }
        assert_eq!(shapes, r.counts().blendshape_prims, "{name}");
        let pts: Vec<openusd::gf::Vec3f> =
            stage.attribute("/FaceRig/Face.points").unwrap().get().unwrap().expect("Face points");
        assert_eq!(pts.len(), r.meshes[0].points.len());
        assert_eq!(pts[100].x, r.meshes[0].points[100].x);
    }
}
