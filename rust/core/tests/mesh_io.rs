//! OBJ and PLY: exact round trips and specific errors for malformed files.

use facerig_core::mesh::ply::{Encoding, PlyOptions};
use facerig_core::mesh::{obj, ply, read_mesh, write_mesh, FaceRun, Mesh, MeshError, Polygons};
use glam::{Vec2, Vec3};
use std::path::{Path, PathBuf};

/// A mesh exercising what OBJ can hold: triangles to heptagons, a UV seam (one
/// position with two UVs), normals, materials and groups, awkward float values.
fn fixture() -> Mesh {
    let positions: Vec<Vec3> = (0..12)
        .map(|i| {
            let t = i as f32 * 0.7;
            Vec3::new(t.sin() * 1.0e-7 + t, t.cos() * 12345.678, -0.0 + (i as f32) / 3.0)
        })
        .collect();
    let mut positions = positions;
    // Extremes that must survive: -0, the smallest normal, the largest coordinate
    // accepted (mesh::COORDINATE_LIMIT; beyond it a reader refuses the file).
    positions[3] = Vec3::new(-0.0, f32::MIN_POSITIVE, facerig_core::mesh::COORDINATE_LIMIT);
    let uvs: Vec<Vec2> = (0..14).map(|i| Vec2::new(i as f32 / 13.0, 1.0 - i as f32 / 7.0)).collect();
    let normals = vec![Vec3::X, Vec3::Y, Vec3::new(0.6, 0.0, -0.8)];
    let faces_v: Vec<Vec<u32>> = vec![vec![0, 1, 2], vec![2, 1, 3, 4], vec![4, 5, 6, 7, 8], vec![8, 9, 10, 11, 0, 1, 2]];
    let mut faces = Polygons::default();
    let mut uvi = 0;
    for f in &faces_v {
        for &v in f {
            faces.vertices.push(v);
            faces.uvs.push(uvi % 14);
            faces.normals.push(v % 3);
            uvi += 1;
        }
        faces.offsets.push(faces.vertices.len() as u32);
    }
    // A seam: position 2 appears with different UVs in faces 0, 1 and 3.
    assert_ne!(faces.uvs[2], faces.uvs[3]);
    Mesh {
        positions,
        uvs,
        normals,
        colors: Vec::new(),
        faces,
        material_library: Some("look.mtl".into()),
        materials: vec![FaceRun { name: "M_A".into(), first_face: 0 }, FaceRun { name: "M_B".into(), first_face: 2 }],
        groups: vec![FaceRun { name: "left side".into(), first_face: 1 }],
    }
}

fn obj_text(mesh: &Mesh) -> Vec<u8> {
    let mut buf = Vec::new();
    obj::write(mesh, &mut buf).unwrap();
    buf
}

#[test]
fn obj_round_trip_is_bit_exact() {
    let m = fixture();
    let back = obj::parse(&obj_text(&m), Path::new("mem.obj")).unwrap();
    assert!(back.bit_eq(&m), "{back:?}\n!=\n{m:?}");
    // And once more through a real file, via the extension-dispatching API.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.obj");
    write_mesh(&m, &path).unwrap();
    assert!(read_mesh(&path).unwrap().bit_eq(&m));
}

#[test]
fn obj_negative_indices_and_corner_forms() {
    let text = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n\
f -4/-3 -3/-2 -2/-1\n# comment\nf 1 2 3 4 # trailing comment\n";
    // Mixing `v/vt` and `v` corners in one file is refused (the corner arrays would not line up)...
    let err = obj::parse(text, Path::new("neg.obj")).unwrap_err().to_string();
    assert!(err.contains("neg.obj: line 10") && err.contains("layout"), "{err}");
    // ...while negative indices resolve relative to what is defined so far.
    let text = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nf -4/-3 -3/-2 -2/-1\nf 1/1 3/3 4/2\n";
    let m = obj::parse(text, Path::new("neg.obj")).unwrap();
    assert_eq!(m.faces.face(0), &[0, 1, 2]);
    assert_eq!(m.faces.face_uvs(0), &[0, 1, 2]);
    assert_eq!(m.faces.face(1), &[0, 2, 3]);
    let m = obj::parse(b"v 0 0 0\nv 1 0 0\nv 1 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n", Path::new("n.obj")).unwrap();
    assert_eq!(m.faces.normals, vec![0, 0, 0]);
    assert!(m.faces.uvs.is_empty());
}

#[test]
fn ply_round_trips_are_exact() {
    let m = fixture();
    let dir = tempfile::tempdir().unwrap();
    for encoding in [Encoding::Ascii, Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian] {
        for faces in [true, false] {
            let mut buf = Vec::new();
            ply::write(&m, &mut buf, PlyOptions { encoding, faces }).unwrap();
            let path = dir.path().join(format!("{encoding:?}-{faces}.ply"));
            std::fs::write(&path, &buf).unwrap();
            let back = read_mesh(&path).unwrap();
            let pos = |x: &Mesh| x.positions.iter().map(|p| p.to_array().map(f32::to_bits)).collect::<Vec<_>>();
            assert_eq!(pos(&back), pos(&m), "{encoding:?} faces={faces}");
            if faces {
                assert_eq!(back.faces.offsets, m.faces.offsets);
                assert_eq!(back.faces.vertices, m.faces.vertices);
            } else {
                assert!(back.faces.is_empty());
            }
        }
    }
}

#[test]
fn ply_reads_foreign_layouts() {
    // Doubles, extra properties, a skipped element, an int face list named vertex_index.
    let mut bytes = b"ply\nformat binary_little_endian 1.0\ncomment from a scanner\nelement vertex 3\n\
property double x\nproperty double y\nproperty double z\nproperty uchar red\n\
element camera 1\nproperty float k\nelement face 1\nproperty list int int vertex_index\nend_header\n"
        .to_vec();
    for (i, p) in [[0.0f64, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 2.5, -1.0]].iter().enumerate() {
        for c in p {
            bytes.extend(c.to_le_bytes());
        }
        bytes.push(i as u8);
    }
    bytes.extend(7.0f32.to_le_bytes());
    bytes.extend(3i32.to_le_bytes());
    for i in [0i32, 1, 2] {
        bytes.extend(i.to_le_bytes());
    }
    let m = ply::parse(&bytes, Path::new("scan.ply")).unwrap();
    assert_eq!(m.positions[2], Vec3::new(0.0, 2.5, -1.0));
    assert_eq!(m.faces.face(0), &[0, 1, 2]);
}

fn write_tmp(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn binary_ply_header(vertices: usize) -> Vec<u8> {
    format!("ply\nformat binary_little_endian 1.0\nelement vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\nend_header\n").into_bytes()
}

/// Each malformed file gives its own message, naming the file and the place.
#[test]
fn malformed_files_give_specific_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut truncated = binary_ply_header(3);
    truncated.extend([0u8; 4 * 3 * 2 + 5]); // 2 vertices and a bit of the third
    let mut nan_ply = binary_ply_header(2);
    for v in [0.0f32, 1.0, 2.0, 3.0, f32::NAN, 5.0] {
        nan_ply.extend(v.to_le_bytes());
    }
    // The NaN is in vertex 1, which starts 12 bytes into the body.
    let nan_at = format!("byte {}", binary_ply_header(2).len() + 12);
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        ("bad_number.obj", b"v 0 0 0\nv 1 x 0\n".to_vec(), vec!["bad_number.obj: line 2", "bad number 'x'"]),
        ("index_range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n".to_vec(), vec!["line 4", "vertex index 9 out of range"]),
        ("index_zero.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n".to_vec(), vec!["line 4", "vertex index 0 out of range"]),
        ("nonfinite.obj", b"v 0 0 0\nv inf 0 0\n".to_vec(), vec!["line 2", "non-finite value 'inf'"]),
        ("two_corners.obj", b"v 0 0 0\nv 1 0 0\n\nf 1 2\n".to_vec(), vec!["line 4", "face with 2 corners"]),
        ("short_vertex.obj", b"v 0 0\n".to_vec(), vec!["line 1", "vertex has 2 coordinates"]),
        ("uv_range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n".to_vec(), vec!["line 5", "texture coordinate index 2 out of range"]),
        ("truncated.ply", truncated, vec!["truncated.ply: byte", "truncated binary data"]),
        ("nan.ply", nan_ply, vec![nan_at.as_str(), "non-finite"]),
        ("not_ply.ply", b"plx\nformat ascii 1.0\n".to_vec(), vec!["line 1", "not a PLY file"]),
        ("ascii_bad.ply", b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 q 0\n".to_vec(), vec!["line 9", "bad number 'q'"]),
        ("face_range.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n".to_vec(), vec!["face 0: vertex index 7 out of range"]),
        ("no_header_end.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n".to_vec(), vec!["no end_header"]),
    ];
    let mut messages = Vec::new();
    for (name, bytes, expected) in &cases {
        let path = write_tmp(dir.path(), name, bytes);
        let err = read_mesh(&path).expect_err(name).to_string();
        for e in expected {
            assert!(err.contains(e), "{name}: expected '{e}' in: {err}");
        }
        assert!(err.contains(name), "{name}: error does not name the file: {err}");
        messages.push(err);
    }
    messages.sort();
    messages.dedup();
    assert_eq!(messages.len(), cases.len(), "errors are not all distinct");

    let missing = read_mesh(&dir.path().join("absent.obj")).unwrap_err();
    assert!(matches!(missing, MeshError::Io { .. }), "{missing}");
    assert!(missing.to_string().contains("absent.obj"));
    let unknown = read_mesh(&dir.path().join("mesh.off")).unwrap_err();
    assert!(unknown.to_string().contains("unsupported mesh format"), "{unknown}");
}

#[test]
fn writing_to_a_missing_directory_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/m.obj");
    let err = write_mesh(&fixture(), &path).unwrap_err().to_string();
    assert!(err.contains("m.obj") && err.contains("cannot write"), "{err}");
    assert!(!path.exists());
}

#[test]
fn coordinates_beyond_the_limit_are_refused_by_both_readers() {
    let mut m = fixture();
    m.positions[3].z = 3.4e38;
    let e = obj::parse(&obj_text(&m), Path::new("big.obj")).unwrap_err().to_string();
    assert!(e.starts_with("big.obj: line 6: value '") && e.contains("outside ±1e6"), "{e}");
    let mut buf = Vec::new();
    ply::write(&m, &mut buf, PlyOptions { encoding: Encoding::BinaryLittleEndian, faces: true }).unwrap();
    let e = ply::parse(&buf, Path::new("big.ply")).unwrap_err().to_string();
    assert!(e.contains("vertex 3 has a coordinate outside ±1e6"), "{e}");
}

/// Vertex colours, as scanners write them: PLY `red green blue` as uchar (0–255),
/// ushort or float, OBJ `v x y z r g b` as 0–1 or 0–255; put in [0, 1], and written back.
#[test]
fn vertex_colours_are_read_in_every_layout_and_written_back() {
    let head = |ty: &str| format!("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty {ty} red\nproperty {ty} green\nproperty {ty} blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n");
    let expected = vec![Vec3::new(1.0, 0.0, 0.6), Vec3::new(0.2, 0.4, 0.6), Vec3::ZERO];
    let cases: Vec<(&str, String)> = vec![
        ("uchar", format!("{}0 0 0 255 0 153\n1 0 0 51 102 153\n0 1 0 0 0 0\n3 0 1 2\n", head("uchar"))),
        ("ushort", format!("{}0 0 0 65535 0 39321\n1 0 0 13107 26214 39321\n0 1 0 0 0 0\n3 0 1 2\n", head("ushort"))),
        ("float", format!("{}0 0 0 1 0 0.6\n1 0 0 0.2 0.4 0.6\n0 1 0 0 0 0\n3 0 1 2\n", head("float"))),
    ];
    for (ty, text) in cases {
        let m = ply::parse(text.as_bytes(), Path::new("c.ply")).unwrap();
        assert!(m.colors.iter().zip(&expected).all(|(a, b)| a.distance(*b) < 1e-6), "{ty}: {:?}", m.colors);
    }
    let obj01 = obj::parse(b"v 0 0 0 1 0 0.6\nv 1 0 0 0.2 0.4 0.6\nv 0 1 0 0 0 0\nf 1 2 3\n", Path::new("c.obj")).unwrap();
    let obj255 = obj::parse(b"v 0 0 0 255 0 153\nv 1 0 0 51 102 153\nv 0 1 0 0 0 0\nf 1 2 3\n", Path::new("c.obj")).unwrap();
    for m in [&obj01, &obj255] {
        assert!(m.colors.iter().zip(&expected).all(|(a, b)| a.distance(*b) < 1e-6), "{:?}", m.colors);
    }
    // Colours on only some vertices are not kept (a vertex's `w`, or a partial export).
    let partial = obj::parse(b"v 0 0 0 1 0 0\nv 1 0 0\nv 0 1 0 1\nf 1 2 3\n", Path::new("p.obj")).unwrap();
    assert!(partial.colors.is_empty());
    // Written back: OBJ as given, PLY as uchar (so within half a step of 1/255).
    let back = obj::parse(&obj_text(&obj01), Path::new("b.obj")).unwrap();
    assert_eq!(back.colors, obj01.colors);
    for encoding in [Encoding::Ascii, Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian] {
        let mut bytes = Vec::new();
        ply::write(&obj01, &mut bytes, PlyOptions { encoding, faces: true }).unwrap();
        let m = ply::parse(&bytes, Path::new("b.ply")).unwrap();
        assert!(m.colors.iter().zip(&expected).all(|(a, b)| a.distance(*b) < 0.5 / 255.0 * 1.8), "{encoding:?}: {:?}", m.colors);
    }
}
