//! Registration of real scans of real people (tests/data/real/README.md: where each came
//! from and its licence). What the synthetic tests cannot show: a real face's detail,
//! its own units and axes, hair, shoulders, a face-only patch.

use facerig_core::mesh::read_mesh;
use facerig_core::{LoadOptions, Mesh, Silent, Template};
use facerig_register::landmarks::{self, mean_without_jaw};
use facerig_register::synthetic::random_rotation;
use facerig_register::{register, Options, RegisterError, Registration, Scan, Units};
use glam::{DMat3, DVec3, Vec3};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template"))
}

fn real(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/real").join(name)
}

fn read(name: &str) -> Mesh {
    read_mesh(&real(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn register_mesh(mesh: &Mesh, name: &str, options: &Options) -> Result<Registration, RegisterError> {
    let scan = Scan::from_mesh(mesh, Path::new(name))?;
    register(template(), scan, None, options, &Silent)
}

/// The mesh moved by `x ↦ k R x + t` (a scan in other units and axes).
fn moved(mesh: &Mesh, k: f32, r: DMat3, t: Vec3) -> Mesh {
    let mut m = mesh.clone();
    let r = r.as_mat3();
    m.positions.iter_mut().for_each(|p| *p = k * (r * *p) + t);
    m
}

/// The registered landmarks back in the scan's own coordinates.
fn raw_landmarks(reg: &Registration) -> Vec<Vec3> {
    let inv = reg.output_from_scan.inverse();
    reg.landmarks(template()).iter().map(|&p| inv.apply(p)).collect()
}

/// james (menpo3d, mm) and its own 68 annotated landmarks on it (james.ljson), read once
/// for the tests that register it.
fn james() -> &'static (Mesh, Vec<(usize, Vec3)>) {
    static J: OnceLock<(Mesh, Vec<(usize, Vec3)>)> = OnceLock::new();
    J.get_or_init(|| {
        let mesh = read("james/james.obj");
        let lm = landmarks::read(&real("james/james.ljson")).unwrap();
        let annotation = landmarks::resolve(&lm, &mesh.positions, Path::new("james.ljson")).unwrap();
        (mesh, annotation)
    })
}

/// A james registration's landmark error against its annotation, set-matched within each
/// iBUG group (what `register --check-landmarks` reports): the mean without the jaw line
/// and the groups, printed under `what`.
fn james_errors(reg: &Registration, what: &str) -> (f64, Vec<landmarks::GroupError>) {
    let groups = reg.landmark_errors(template(), &james().1);
    let mean = mean_without_jaw(&groups);
    eprintln!("james {what} (set-matched, no jaw): {mean:.2} mm {groups:?}");
    (mean, groups)
}

/// `register`'s options with the detector, which these tests need (`bash
/// scripts/landmarks-env.sh`): without it they fail rather than skip.
fn with_detector() -> Options {
    let detector = facerig_register::detect::Detector::find().unwrap_or_else(|| panic!("{}", facerig_register::detect::MISSING_DETECTOR));
    Options { detector: Some(detector), ..Options::default() }
}

/// james without landmarks: the registration finds mm and the face, within the measured
/// landmark error.
#[test]
fn james_registers_without_landmarks() {
    let mesh = &james().0;
    let reg = register_mesh(mesh, "james.obj", &Options::default()).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert_eq!(reg.scale.unit, Some(Units::Mm), "{:?}", reg.scale);
    assert!((0.85..1.2).contains(&reg.scale.size_vs_template), "{:?}", reg.scale);
    assert_eq!((reg.up_axis.as_str(), reg.front_axis.as_str()), ("+y", "+z"));
    let (mean, groups) = james_errors(&reg, "landmark error");
    // Measured 2.96 mm with the nose line from the profile (3.27 before it; geometry only:
    // no detector here, docs/real-scans.md); a wrong registration is 40+ mm.
    assert!(mean < 3.2, "{mean:.2} mm: {groups:?}");
    let nose = groups.iter().find(|g| g.group == "nose").unwrap();
    assert!(nose.mean < 2.0, "{nose:?}");
    for g in &groups {
        if g.group != "jaw" {
            assert!(g.mean < 7.0, "{g:?}");
        }
    }
}

/// james as `register` runs by default (the detector on renders with the albedo, no
/// landmarks): the landmark error the target is stated for, set-matched within each iBUG
/// group without the jaw line, < 2.5 mm (docs/real-scans.md).
#[test]
fn james_with_the_detector_is_within_the_landmark_target() {
    let albedo = facerig_textures::io::read_albedo(&real("james/james_albedo.png")).unwrap();
    let options = Options { albedo: Some(std::sync::Arc::new(albedo)), ..with_detector() };
    let reg = register_mesh(&james().0, "james.obj", &options).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert_eq!(reg.detection.status, "used", "{:?}", reg.detection.status);
    assert!(reg.detection.nose.starts_with("profile"), "{}", reg.detection.nose);
    let (mean, groups) = james_errors(&reg, "with the detector");
    // Measured 1.93 mm (nose 1.25: the nose line from the profile, 2.94 without it;
    // mouth 2.10: the inner lips by iBUG's convention, 2.85 as ICT's vertices).
    assert!(mean < 2.2, "{mean:.2} mm: {groups:?}");
    let group = |name: &str| groups.iter().find(|g| g.group == name).unwrap().mean;
    assert!(group("nose") < 2.0 && group("mouth") < 2.4, "{groups:?}");
}

/// james with its own 68 annotated landmarks given (`--landmarks james.ljson`): the
/// registered landmarks land on them (the jaw line and the inner lips aside: neither is
/// pulled, docs/registration.md), where the non-rigid levels alone left them 2.66 mm off.
#[test]
fn given_landmarks_are_where_the_registered_face_puts_them() {
    let mesh = &james().0;
    let lm = landmarks::read(&real("james/james.ljson")).unwrap();
    let scan = Scan::from_mesh(mesh, Path::new("james.obj")).unwrap();
    let reg = register(template(), scan, Some((&lm, &real("james/james.ljson"))), &Options::default(), &Silent).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    let (mean, groups) = james_errors(&reg, "its own landmarks given");
    // Measured 0.30 mm (brows 0.05, nose 0.08, eyes 0.09, mouth 0.66: its inner lips).
    assert!(mean < 0.5, "{mean:.2} mm: {groups:?}");
    assert!(groups.iter().filter(|g| ["brows", "nose", "eyes"].contains(&g.group)).all(|g| g.mean < 0.3), "{groups:?}");
}

/// james as a coloured scan without a texture (what structured-light scanners write: PLY
/// `red green blue` per vertex): its albedo sampled at each vertex, the UVs dropped. The
/// colours become an albedo in a layout of their own (`albedo::vertex_color_atlas`), the
/// detector sees the face and its points are used: measured 2.09 mm (2.02 through the CLI
/// from a PLY of nearest-texel colours), where the same scan without colours is an
/// untextured one (2.73, brows 6.04) and with its texture 1.93.
#[test]
fn a_coloured_scan_without_a_texture_is_registered_from_its_colours() {
    let mesh = &james().0;
    let albedo = facerig_textures::io::read_albedo(&real("james/james_albedo.png")).unwrap();
    let mut coloured = facerig_core::Mesh { positions: mesh.positions.clone(), faces: facerig_core::mesh::Polygons { uvs: Vec::new(), normals: Vec::new(), ..mesh.faces.clone() }, ..Default::default() };
    coloured.colors = vec![Vec3::ZERO; mesh.positions.len()];
    for (corner, &v) in mesh.faces.vertices.iter().enumerate() {
        let rgb = facerig_register::albedo::bilinear_wrap(&albedo, mesh.uvs[mesh.faces.uvs[corner] as usize]);
        coloured.colors[v as usize] = Vec3::from(rgb.map(|c| facerig_textures::io::png::linear_to_srgb(c as f64) as f32));
    }
    let (atlas, texture) = facerig_register::albedo::vertex_color_atlas(&coloured).unwrap();
    let options = Options { albedo: Some(std::sync::Arc::new(texture)), ..with_detector() };
    let reg = register_mesh(&atlas, "james_coloured.ply", &options).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert_eq!(reg.detection.status, "used", "{}", reg.detection.status);
    let (mean, groups) = james_errors(&reg, "vertex colours, no texture");
    assert!(mean < 2.3, "{mean:.2} mm: {groups:?}");
}

/// james without its albedo (an untextured scan) and with the detector: the detector sees
/// only the shading, so its points are not used as landmarks and the registration is the
/// geometry's (docs/real-scans.md, "Untextured scans": with them james was 3.26 mm, the
/// geometry alone 2.96).
#[test]
fn an_untextured_scan_is_registered_from_its_geometry_not_the_detectors_points() {
    let reg = register_mesh(&james().0, "james.obj", &with_detector()).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert!(reg.detection.status.starts_with("not used: an untextured scan"), "{}", reg.detection.status);
    let (mean, groups) = james_errors(&reg, "untextured, detector found");
    // Measured 2.96 mm (the geometry's); 3.26 with the detector's points as landmarks.
    assert!(mean < 3.1, "{mean:.2} mm: {groups:?}");
}

/// Each real scan turned by a random rotation, in other units (a DCC export at 4.3 cm
/// per unit, micrometre-free photogrammetry units) and moved: the registration lands on
/// the same face (its landmarks, mapped back, within 2 mm of the unmoved registration's)
/// and finds the scale.
#[test]
fn real_scans_in_any_units_and_orientation() {
    for (name, seed, k) in [("james/james.obj", 5, 1.0 / 43.0), ("lee_perry_smith/LeePerrySmith.obj", 6, 3.7), ("fran/fran_cut.obj", 7, 1000.0 / 2.54)] {
        let mesh = read(name);
        let base = register_mesh(&mesh, name, &Options::default()).unwrap();
        assert!(base.quality.plausible, "{name}: {:?}", base.quality.reasons);
        let r = random_rotation(seed);
        let t = Vec3::new(12.0, -3.0, 40.0);
        let other = moved(&mesh, k as f32, r, t);
        let reg = register_mesh(&other, name, &Options::default()).unwrap_or_else(|e| panic!("{name} moved: {e}"));
        assert!(reg.quality.plausible, "{name} moved: {:?}", reg.quality.reasons);
        // Same scale, in the new units.
        let ratio = reg.scale.cm_per_unit * k / base.scale.cm_per_unit;
        assert!((ratio - 1.0).abs() < 0.03, "{name}: {:?} vs {:?} (×{k})", reg.scale, base.scale);
        // Same landmarks on the scan, in mm of the unmoved registration.
        let a = raw_landmarks(&base);
        let b: Vec<Vec3> = raw_landmarks(&reg).iter().map(|&p| (r.transpose().as_mat3() * (p - t)) / k as f32).collect();
        let mm = base.scale.cm_per_unit as f32 * 10.0;
        let err: f32 = a.iter().zip(&b).skip(17).map(|(p, q)| p.distance(*q) * mm).sum::<f32>() / 51.0;
        eprintln!("{name}: moved registration's landmarks {err:.2} mm from the unmoved one's; scale {:?}", reg.scale.source);
        assert!(err < 2.0, "{name}: {err:.2} mm");
        let pose = DMat3::from_cols_array(&base.output_from_scan.rotation.to_cols_array()) * r.transpose();
        let angle = glam::DQuat::from_mat3(&(reg.output_from_scan.rotation.transpose() * pose)).to_axis_angle().1.to_degrees();
        assert!(angle.abs() < 3.0 || (360.0 - angle.abs()) < 3.0, "{name}: pose off by {angle:.1}°");
    }
}

/// Given a wrong up axis, the fit cannot find the face: it is refused with its reasons,
/// never reported as a success.
#[test]
fn a_wrong_up_axis_is_refused_not_a_silent_success() {
    let mesh = read("lee_perry_smith/LeePerrySmith.obj");
    let options = Options { up: Some(facerig_register::Axis::parse("-y").unwrap()), front: Some(facerig_register::Axis::parse("+z").unwrap()), ..Default::default() };
    let reg = register_mesh(&mesh, "lps.obj", &options).unwrap();
    assert!(!reg.quality.plausible, "an upside-down fit passed the gate: {:?}", reg.quality.checks);
    let e = reg.quality.refusal(Path::new("lps.obj")).to_string();
    assert!(e.starts_with("lps.obj: the registration is implausible:"), "{e}");
}

/// Damaged and absurd scans: named errors before any work.
#[test]
fn damaged_real_scans_get_named_errors() {
    let mesh = read("fran/fran_cut.obj");
    let check = |m: &Mesh| match register_mesh(m, "fran.obj", &Options::default()) {
        Err(e) => e.to_string(),
        Ok(r) if !r.quality.plausible => r.quality.refusal(Path::new("fran.obj")).to_string(),
        Ok(_) => panic!("a damaged scan registered as a success"),
    };
    // One stray vertex at 1e4 (and one at 1e30).
    for far in [1e4f32, 1e30] {
        let mut m = mesh.clone();
        m.positions[100] = Vec3::new(far, 0.0, 0.0);
        let e = check(&m);
        assert!(e.contains("fran.obj: vertex 101 at") && e.contains("stray"), "{e}");
    }
    // Every point at zero.
    let mut m = mesh.clone();
    m.positions.iter_mut().for_each(|p| *p = Vec3::ZERO);
    assert!(check(&m).contains("zero area"), "{}", check(&m));
    // ×1000 of a metre scan read as…: a millimetre head of 300 m.
    let e = check(&moved(&mesh, 1e6, DMat3::IDENTITY, Vec3::ZERO));
    assert!(e.contains("in no standard unit is that a head"), "{e}");
}

/// The face patch in metres facing ≈ 40° off +X: the front axis found is +x.
#[test]
fn fran_patch_in_metres() {
    let reg = register_mesh(&read("fran/fran_cut.obj"), "fran.obj", &Options::default()).unwrap();
    assert!(reg.quality.plausible, "{:?}", reg.quality.reasons);
    assert_eq!(reg.scale.unit, Some(Units::M));
    assert_eq!(reg.front_axis, "+x");
    let _ = DVec3::ZERO;
}

/// An export that splits every vertex (each triangle its own three corners, as some
/// exporters write UV seams and normal creases, here everywhere): the registration welds
/// corners at one position into one surface vertex and lands where the welded scan does.
/// Unwelded, james as such a soup was refused (two poses 5° apart scoring alike).
#[test]
fn a_scan_with_split_vertices_registers_as_the_welded_one() {
    let obj = read("fran/fran_cut.obj");
    let mut soup = facerig_core::Mesh { uvs: obj.uvs.clone(), ..Default::default() };
    for f in 0..obj.faces.len() {
        for (&v, &t) in obj.faces.face(f).iter().zip(obj.faces.face_uvs(f)) {
            soup.faces.vertices.push(soup.positions.len() as u32);
            soup.faces.uvs.push(t);
            soup.positions.push(obj.positions[v as usize]);
        }
        soup.faces.offsets.push(soup.faces.vertices.len() as u32);
    }
    let (a, b) = (register_mesh(&obj, "fran.obj", &Options::default()).unwrap(), register_mesh(&soup, "fran_soup.obj", &Options::default()).unwrap());
    assert!(b.quality.plausible, "{:?}", b.quality.reasons);
    assert_eq!((b.scale.unit, b.up_axis.as_str(), b.front_axis.as_str()), (a.scale.unit, a.up_axis.as_str(), a.front_axis.as_str()));
    let apart: Vec<f32> = raw_landmarks(&a).iter().zip(raw_landmarks(&b)).map(|(p, q)| p.distance(q) * 1000.0).collect();
    let mean = apart.iter().sum::<f32>() / apart.len() as f32;
    eprintln!("fran welded vs split: registered landmarks {mean:.3} mm apart (mean)");
    assert!(mean < 0.5, "{mean:.3} mm");
}

/// A scanner's STL export (a triangle soup, welded on reading) registers as the same scan
/// as OBJ does: fran_cut written as binary STL and read back, its UVs gone.
#[test]
fn a_real_scan_as_stl_registers_as_its_obj_does() {
    let obj = read("fran/fran_cut.obj");
    let mut bytes = Vec::new();
    facerig_core::mesh::stl::write(&obj, &mut bytes).unwrap();
    let stl = facerig_core::mesh::parse_mesh(&bytes, Path::new("fran_cut.stl")).unwrap();
    assert_eq!((stl.positions.len(), stl.faces.len()), (obj.positions.len(), obj.faces.len()), "welding gives back the scan's vertices");
    let (a, b) = (register_mesh(&obj, "fran.obj", &Options::default()).unwrap(), register_mesh(&stl, "fran.stl", &Options::default()).unwrap());
    assert!(b.quality.plausible, "{:?}", b.quality.reasons);
    assert_eq!((b.scale.unit, b.up_axis.as_str(), b.front_axis.as_str()), (a.scale.unit, a.up_axis.as_str(), a.front_axis.as_str()));
    let apart: Vec<f32> = raw_landmarks(&a).iter().zip(raw_landmarks(&b)).map(|(p, q)| p.distance(q) * 1000.0).collect();
    let mean = apart.iter().sum::<f32>() / apart.len() as f32;
    eprintln!("fran OBJ vs STL: registered landmarks {mean:.3} mm apart (mean), {:.3} max", apart.iter().fold(0.0f32, |m, &d| m.max(d)));
    assert!(mean < 0.5, "{mean:.3} mm");
}
