//! The `facerig-usd` binary end to end: the foundation's "Done when" checks.

use std::path::Path;
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_facerig-usd"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run facerig-usd")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn template_info_reports_the_ict_facekit_counts() {
    let o = run(&["template", "info", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let info: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(info["vertices"], 26_719);
    assert_eq!(info["faces"], 26_384);
    assert_eq!(info["blendshapes"].as_array().unwrap().len(), 55);
    assert_eq!(info["parts"].as_array().unwrap().len(), 17);
    assert_eq!(info["identity_modes"], 100);
    assert!(info["cleaning"]["removed_below_threshold"].as_u64().unwrap() > 100_000);
    assert!(info["cleaning"]["removed_outside_part"].as_u64().unwrap() > 0);
    let text = stdout(&run(&["template", "info"]));
    for needle in ["vertices      26719", "blendshapes   55", "parts         17", "identity modes 100", "cleaning"] {
        assert!(text.contains(needle), "missing '{needle}' in:\n{text}");
    }
}

#[test]
fn sample_writes_a_valid_deterministic_face_that_differs_from_the_neutral() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.obj");
    let b = dir.path().join("b.obj");
    let c = dir.path().join("c.obj");
    for (seed, path) in [("7", &a), ("7", &b), ("8", &c)] {
        let o = run(&["sample", "--seed", seed, "--out", path.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(stdout(&o).trim(), path.to_str().unwrap(), "prints where the mesh is");
    }
    let (ba, bb, bc) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), std::fs::read(&c).unwrap());
    assert_eq!(ba, bb, "same seed, same bytes");
    assert_ne!(ba, bc);
    let info = run(&["mesh", "info", "--json", a.to_str().unwrap()]);
    assert!(info.status.success(), "{}", stderr(&info));
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(info["vertices"], 26_719);
    assert_eq!(info["topology"]["template_topology"], true);
    assert_eq!(info["units_guess"], "centimetres");
    // It is not the neutral.
    let sampled = facerig_core::mesh::read_mesh(&a).unwrap();
    let t = facerig_core::Template::load(&Default::default(), &facerig_core::Silent).unwrap();
    let moved = sampled.positions.iter().zip(&t.neutral.positions).filter(|(p, q)| (**p - **q).length() > 1e-3).count();
    assert!(moved > 20_000, "{moved} vertices moved");
}

#[test]
fn mesh_info_on_a_malformed_obj_names_the_line_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.obj");
    std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n").unwrap();
    let o = run(&["mesh", "info", path.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("broken.obj: line 4") && err.contains("bad vertex index 'x'"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn mesh_info_reports_the_first_topology_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tri.ply");
    let m = facerig_core::Mesh {
        positions: vec![glam::Vec3::ZERO, glam::Vec3::X * 20.0, glam::Vec3::Y * 30.0],
        faces: facerig_core::mesh::Polygons { offsets: vec![0, 3], vertices: vec![0, 1, 2], uvs: vec![], normals: vec![] },
        ..Default::default()
    };
    facerig_core::mesh::write_mesh(&m, &path).unwrap();
    let o = run(&["mesh", "info", path.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("not the template's: 3 vertices where the template has 26719"), "{text}");
}

#[test]
fn every_subcommand_has_help_and_bad_input_exits_non_zero() {
    for args in [&["--help"][..], &["template", "info", "--help"], &["sample", "--help"], &["mesh", "info", "--help"]] {
        let o = run(args);
        assert!(o.status.success() && stdout(&o).contains("Usage"), "{args:?}");
    }
    let o = run(&["sample", "--seed", "1", "--sigma=-1", "--out", "/tmp/x.obj"]);
    assert!(!o.status.success() && stderr(&o).contains("--sigma"), "{}", stderr(&o));
    let o = run(&["--template", "/no/such/dir", "template", "info"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("ICT-FaceKit template not found") && stderr(&o).contains("--template"), "{}", stderr(&o));
    let o = run(&["sample", "--seed", "1", "--out", "/no/such/dir/x.obj"]);
    assert!(!o.status.success() && stderr(&o).contains("x.obj"), "{}", stderr(&o));
    assert!(!Path::new("/no/such/dir/x.obj").exists());
}

#[test]
fn synth_writes_a_database_that_dataset_check_accepts_and_damage_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let o = run(&["synth", "--subjects", "4", "--seed", "9", "--performances", "2", "--out", db.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&["dataset", "check", db.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("4 subjects") && stdout(&o).contains("0 problems"), "{}", stdout(&o));
    // The same destination is refused without --force.
    let o = run(&["synth", "--subjects", "1", "--out", db.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("already exists"), "{}", stderr(&o));
    std::fs::remove_file(db.join("subjects/S0002/performance/P02.ply")).unwrap();
    let o = run(&["dataset", "check", db.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stdout(&o).contains("S0002/performance/P02.ply: missing"), "{}", stdout(&o));
}

/// Table 2 on a 2-subject database (one per split): the JSON other tools read, and the
/// ordering the issue expects on the performance expressions no method fitted.
#[test]
fn eval_writes_the_table_and_truth_beats_ebfr_beats_template() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let o = run(&["synth", "--subjects", "4", "--seed", "21", "--performances", "4", "--out", db.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("eval");
    let o = run(&["eval", "--dataset", db.to_str().unwrap(), "--methods", "template,dt,ebfr,truth", "--subjects", "1", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("| ebfr |"), "{}", stdout(&o));
    let table: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
    for split in ["train", "test"] {
        let row = |m: &str| table[split][m]["performance_mm"].as_f64().unwrap();
        assert!(row("truth") < row("ebfr") && row("ebfr") < row("template"), "{split}: {}", table[split]);
        let facs = |m: &str| table[split][m]["facs_mm"].as_f64().unwrap();
        assert!(facs("ebfr") < facs("template"), "{split}");
        assert!(table[split]["template"]["regions"]["mouth"].as_f64().unwrap() > 0.0);
        assert_eq!(table[split]["dt"]["subjects"], 1);
    }
    assert!(std::fs::read_to_string(out.join("eval.md")).unwrap().contains("Paper (Table 2"));
    let heatmaps: Vec<_> = std::fs::read_dir(out.join("heatmaps")).unwrap().collect();
    assert_eq!(heatmaps.len(), 4, "one heatmap per method");
    let o = run(&["eval", "--dataset", db.to_str().unwrap(), "--methods", "magic"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown method 'magic'"), "{}", stderr(&o));
}

/// The ceiling row: the population's mean shapes given the true identity lie between the
/// truth and the template, and every row reports the share of that gap it closes.
#[test]
fn eval_bound_lies_between_truth_and_template_and_the_gap_closed_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let o = run(&["synth", "--subjects", "4", "--seed", "22", "--performances", "4", "--out", db.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("eval");
    let o = run(&["eval", "--dataset", db.to_str().unwrap(), "--methods", "template,truth,bound", "--subjects", "1", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
    for split in ["train", "test"] {
        for key in ["facs_mm", "performance_mm"] {
            let e = |m: &str| table[split][m][key].as_f64().unwrap();
            assert!(e("truth") < e("bound") && e("bound") < e("template"), "{split} {key}: {}", table[split]);
        }
        assert_eq!(table[split]["bound"]["gap_closed_facs"].as_f64(), Some(1.0));
        assert_eq!(table[split]["template"]["gap_closed_performance"].as_f64(), Some(0.0));
        assert!(table[split]["truth"]["gap_closed_facs"].as_f64().unwrap() > 1.0);
    }
    assert!(std::fs::read_to_string(out.join("eval.md")).unwrap().contains("gap closed (FACS, perf.)"));
}

/// `fit` from a subject's own scans, named after the FACS set, and `generate --blendshapes dt`.
#[test]
fn fit_and_dt_rigs_are_written_by_the_same_writer() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let o = run(&["synth", "--subjects", "1", "--seed", "5", "--performances", "0", "--out", db.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let subject = db.join("subjects/S0001");
    let scans = dir.path().join("scans");
    std::fs::create_dir(&scans).unwrap();
    for e in ["E01_AU1+AU2", "E04_AU6+AU12", "E13_AU28", "E19_AU27+mouthClose", "E05_AU7+AU15", "E06_AU9+AU17"] {
        std::fs::copy(subject.join(format!("facs/{e}.ply")), scans.join(format!("{e}.ply"))).unwrap();
    }
    let out = dir.path().join("rig");
    let neutral = subject.join("neutral.ply");
    let o = run(&["fit", "--neutral", neutral.to_str().unwrap(), "--scans", scans.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("EBFR: 6 scans"), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["inputs"]["blendshapes"], "ebfr");
    let its = report["inputs"]["subject"]["ebfr"]["iterations"].as_array().unwrap();
    assert!(its.last().unwrap()["error_after_weights_mm"].as_f64().unwrap() < report["inputs"]["subject"]["ebfr"]["initial_error_mm"].as_f64().unwrap());
    assert!(out.join("rig.usdc").is_file());

    // A scan that is not named after the FACS set needs --labels; bad labels are named.
    std::fs::copy(subject.join("facs/E13_AU28.ply"), scans.join("mystery.ply")).unwrap();
    let o = run(&["fit", "--neutral", neutral.to_str().unwrap(), "--scans", scans.to_str().unwrap(), "--out", dir.path().join("r2").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("mystery.ply: not named after a FACS expression (e.g. E04_AU6+AU12) and not in --labels"), "{}", stderr(&o));
    let labels = dir.path().join("labels.json");
    std::fs::write(&labels, r#"{"mystery": ["mouthRollLower", "notAShape"]}"#).unwrap();
    let o = run(&["fit", "--neutral", neutral.to_str().unwrap(), "--scans", scans.to_str().unwrap(), "--labels", labels.to_str().unwrap(), "--out", dir.path().join("r2").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("'notAShape' is not one of the 55 blendshapes"), "{}", stderr(&o));
    assert!(!dir.path().join("r2").exists(), "no partial output");

    let dt = dir.path().join("dt");
    let o = run(&["generate", "--scan", neutral.to_str().unwrap(), "--blendshapes", "dt", "--out", dt.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(dt.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["inputs"]["blendshapes"], "dt");
}

/// Dynamic textures end to end on a 2-subject database at 64²: bake a subject's set, put
/// it into a generated rig, blend the rig's maps, measure; and the errors of bad input.
#[test]
fn dynamic_textures_bake_generate_blend_and_eval() {
    use facerig_textures::io::read_texture;
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let o = run(&["synth", "--subjects", "2", "--seed", "3", "--performances", "0", "--texture-res", "64", "--no-contact-sheet", "--out", &p("db")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&["textures", "bake", "--dataset", &p("db"), "--subject", "S0001", "--out", &p("bake")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("bake/dynamic.json")).unwrap()).unwrap();
    assert_eq!(manifest["resolution"], 64);
    assert!(manifest["expressions"].as_array().unwrap().len() >= 20);

    let scan = p("db/subjects/S0001/neutral.ply");
    let o = run(&["generate", "--scan", &scan, "--blendshapes", "template", "--dynamic-textures", &p("bake"), "--out", &p("rig")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rig = dir.path().join("rig");
    assert!(rig.join("textures/influence_00.1001.png").exists() && rig.join("textures/dynamic.json").exists());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(rig.join("report.json")).unwrap()).unwrap();
    assert!(report["files_bytes"]["textures/albedo_compress.1001.png"].as_u64().unwrap() > 0, "{}", report["files_bytes"]);
    assert!(report["inputs"]["dynamic_textures"]["shapes_with_influence"].as_u64().unwrap() > 20);

    // All weights zero: the neutral maps; jawOpen at 1 changes them.
    std::fs::write(dir.path().join("zero.json"), "{}").unwrap();
    let o = run(&["textures", "blend", "--rig", &p("rig"), "--weights", &p("zero.json"), "--out", &p("blend0")]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["albedo.1001.png", "specular.1001.exr", "displacement.1001.exr"] {
        let (a, b) = (read_texture(&dir.path().join("blend0").join(f)).unwrap(), read_texture(&rig.join("textures").join(f)).unwrap());
        let worst = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "{f}: weight 0 differs from the neutral by {worst}");
    }
    std::fs::write(dir.path().join("jaw.json"), r#"{"jawOpen": 1.0, "mouthSmile_L": 1.0}"#).unwrap();
    let o = run(&["textures", "blend", "--rig", &p("rig"), "--weights", &p("jaw.json"), "--out", &p("blend1")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (read_texture(&dir.path().join("blend1/displacement.1001.exr")).unwrap(), read_texture(&rig.join("textures/displacement.1001.exr")).unwrap());
    assert!(a.data.iter().zip(&b.data).any(|(x, y)| (x - y).abs() > 1e-3), "jawOpen and a smile change the displacement");

    // Bad input: an unknown shape, a different albedo, a broken manifest.
    std::fs::write(dir.path().join("bad.json"), r#"{"jawOpen": 1.0, "noSuchShape": 0.5}"#).unwrap();
    let o = run(&["textures", "blend", "--rig", &p("rig"), "--weights", &p("bad.json"), "--out", &p("blend2")]);
    assert!(!o.status.success() && stderr(&o).contains("bad.json") && stderr(&o).contains("noSuchShape"), "{}", stderr(&o));
    assert!(!dir.path().join("blend2").exists(), "no partial output");
    // A weight far outside [-2, 2] is refused naming the shape (it made ±inf texels), or
    // clamped with --clamp-weights.
    std::fs::write(dir.path().join("huge.json"), r#"{"jawOpen": 1e30}"#).unwrap();
    let o = run(&["textures", "blend", "--rig", &p("rig"), "--weights", &p("huge.json"), "--out", &p("blend3")]);
    assert!(!o.status.success() && stderr(&o).contains("huge.json") && stderr(&o).contains("jawOpen"), "{}", stderr(&o));
    assert!(!dir.path().join("blend3").exists(), "no partial output");
    let o = run(&["textures", "blend", "--rig", &p("rig"), "--weights", &p("huge.json"), "--clamp-weights", "--out", &p("blend3")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let other = p("db/subjects/S0002/textures/neutral/albedo.1001.png");
    let o = run(&["generate", "--scan", &scan, "--blendshapes", "template", "--albedo", &other, "--dynamic-textures", &p("bake"), "--out", &p("rig2")]);
    assert!(!o.status.success() && stderr(&o).contains("--albedo"), "{}", stderr(&o));
    assert!(!dir.path().join("rig2").exists());
    std::fs::write(dir.path().join("bake/dynamic.json"), "{\"format\": 1}").unwrap();
    let o = run(&["generate", "--scan", &scan, "--blendshapes", "template", "--dynamic-textures", &p("bake"), "--out", &p("rig3")]);
    assert!(!o.status.success() && stderr(&o).contains("bake/dynamic.json"), "{}", stderr(&o));

    let o = run(&["textures", "eval", "--dataset", &p("db"), "--split", "train", "--limit", "1", "--out", &p("eval")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let eval: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("eval/eval.json")).unwrap()).unwrap();
    let rows = eval["variants"][0]["rows"].as_array().unwrap();
    let face = rows.iter().find(|r| r["map"] == "albedo" && r["region"] == "face").unwrap();
    assert!(face["rmse_dynamic"].as_f64().unwrap() < face["rmse_static"].as_f64().unwrap(), "{face}");

    // The bound rebuilds the database's skins (it refuses if they differ from the files)
    // and predicts with the mean change over redrawn hidden patterns: no worse than the
    // neutral (the conditional mean minimizes the squared error), better where wrinkles form.
    let o = run(&["texture-nets", "bound", "--dataset", &p("db"), "--split", "train", "--limit", "1", "--draws", "4", "--out", &p("bound")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bound: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("bound/bound.json")).unwrap()).unwrap();
    assert!(bound["rebuild_max_error_mm"].as_f64().unwrap() < 0.01, "{}", bound["rebuild_max_error_mm"]);
    let rows = bound["rows"].as_array().unwrap();
    let row = |map: &str, predictor: &str, region: &str| rows.iter().find(|r| r["map"] == map && r["predictor"] == predictor && r["region"] == region).unwrap_or_else(|| panic!("no {map} {predictor} {region}"));
    for map in ["albedo", "specular", "displacement"] {
        let r = row(map, "neutral + mean change", "compress");
        assert!(r["rmse_bound"].as_f64().unwrap() < r["rmse_neutral"].as_f64().unwrap(), "{r}");
    }
    assert!(row("specular", "neutral × mean ratio", "stretch, no static lines")["count"].as_u64().unwrap() > 0);

    // The evaluations share their selection (`EvalSelection`): an empty one is refused.
    for command in [&["textures", "eval"][..], &["texture-nets", "eval"][..], &["texture-nets", "bound"][..]] {
        let o = run(&[command, &["--dataset", &p("db"), "--split", "test", "--limit", "0"][..]].concat());
        assert!(!o.status.success() && stderr(&o).contains("no subjects in the test split"), "{command:?}: {}", stderr(&o));
    }
}

/// `register`: a synthetic scan in mm with its own UVs, albedo and landmarks → the
/// template-topology neutral, albedo tiles, mask, heat map and report; bad inputs leave
/// no output; `generate --scan` registers a foreign-topology scan (and `--register off`
/// refuses it).
#[test]
fn register_scan_and_generate_from_it() {
    use facerig_register::synthetic::{make_scan, motion, truth_neutral, ScanOptions};
    let template = facerig_core::Template::load(&facerig_core::LoadOptions::default(), &facerig_core::Silent).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = |s: &str| dir.path().join(s).to_string_lossy().into_owned();
    let truth = truth_neutral(&template, 5, 4);
    let rot = glam::DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2);
    let s = make_scan(
        &template,
        &truth,
        &ScanOptions { subdivision: 2, holes: 2, noise_mm: 0.1, units: facerig_register::Units::Mm, motion: motion(rot, glam::DVec3::ZERO), albedo_size: Some(512), ..Default::default() },
    );
    facerig_core::mesh::write_mesh(&s.mesh, &dir.path().join("scan.obj")).unwrap();
    facerig_textures::io::write_png(&dir.path().join("tex.png"), s.albedo.as_ref().unwrap(), facerig_textures::io::PngOptions::SRGB8).unwrap();
    let lm: Vec<[f32; 3]> = s.landmarks.iter().map(|p| p.to_array()).collect();
    std::fs::write(dir.path().join("lm.json"), serde_json::json!({ "points": lm }).to_string()).unwrap();

    let o = run(&["register", "--scan", &p("scan.obj"), "--albedo", &p("tex.png"), "--landmarks", &p("lm.json"), "--texture-size", "128", "--out", &p("reg")]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["neutral.obj", "albedo.png", "albedo.1001.png", "albedo.1002.png", "albedo_mask.1001.png", "residual.png", "report.json"] {
        assert!(dir.path().join("reg").join(f).is_file(), "{f} missing");
    }
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("reg/report.json")).unwrap()).unwrap();
    assert_eq!(report["scale"]["source"], "found: mm", "{report}");
    assert_eq!(report["quality"]["plausible"], true, "{report}");
    assert_eq!(report["orientation"]["upAxis"], "+z", "{report}");
    assert!(report["stages"].as_array().unwrap().iter().any(|s| s["stage"] == "non-rigid ICP"));
    let neutral = facerig_core::mesh::read_mesh(&dir.path().join("reg/neutral.obj")).unwrap();
    assert!(neutral.topology_mismatch(&template.neutral).is_none());

    // Bad inputs: wrong landmark count, unreadable texture, NaN in the scan.
    std::fs::write(dir.path().join("lm10.json"), serde_json::json!({ "points": lm[..10] }).to_string()).unwrap();
    let o = run(&["register", "--scan", &p("scan.obj"), "--landmarks", &p("lm10.json"), "--out", &p("bad1")]);
    assert!(!o.status.success() && stderr(&o).contains("lm10.json") && stderr(&o).contains("68"), "{}", stderr(&o));
    std::fs::write(dir.path().join("broken.png"), b"not a png").unwrap();
    let o = run(&["register", "--scan", &p("scan.obj"), "--albedo", &p("broken.png"), "--out", &p("bad2")]);
    assert!(!o.status.success() && stderr(&o).contains("broken.png"), "{}", stderr(&o));
    std::fs::write(dir.path().join("nan.obj"), "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n").unwrap();
    let o = run(&["register", "--scan", &p("nan.obj"), "--out", &p("bad3")]);
    assert!(!o.status.success() && stderr(&o).contains("nan.obj"), "{}", stderr(&o));
    std::fs::write(dir.path().join("empty.obj"), "# nothing\n").unwrap();
    let o = run(&["register", "--scan", &p("empty.obj"), "--out", &p("bad4")]);
    assert!(!o.status.success() && stderr(&o).contains("empty.obj"), "{}", stderr(&o));
    for d in ["bad1", "bad2", "bad3", "bad4"] {
        assert!(!dir.path().join(d).exists(), "{d}: partial output");
    }

    // generate: refused with --register off, registered by default.
    let o = run(&["generate", "--scan", &p("scan.obj"), "--register", "off", "--blendshapes", "template", "--out", &p("rig0")]);
    assert!(!o.status.success() && stderr(&o).contains("not in the template's topology"), "{}", stderr(&o));
    let o = run(&["generate", "--scan", &p("scan.obj"), "--blendshapes", "template", "--out", &p("rig")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rig = std::fs::read_to_string(dir.path().join("rig/report.json")).unwrap();
    assert!(rig.contains("\"registration\"") && rig.contains("non-rigid ICP"), "the rig's report records the registration");
}

fn real(name: &str) -> String {
    format!("{}/../../tests/data/real/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// A real scan (menpo3d's james, BSD-3) through the CLI as a new user runs it: no
/// landmarks, no units; the report says what was found and checks the result against
/// the scan's own annotations. Then absurd inputs: refused with the file and the reason,
/// a non-zero exit, nothing written.
#[test]
fn real_scan_registers_and_absurd_ones_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).to_string_lossy().into_owned();
    let o = run(&["register", "--scan", &real("james/james.obj"), "--check-landmarks", &real("james/james.ljson"), "--texture-size", "64", "--out", &p("james")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("found: mm"), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("james/report.json")).unwrap()).unwrap();
    assert_eq!(report["quality"]["plausible"], true, "{}", report["quality"]);
    let mean = report["landmarkCheck"]["meanWithoutJawMm"].as_f64().unwrap();
    assert!(mean < 3.6, "landmark error {mean} mm");
    assert!(report["detection"]["status"].is_string());

    // Told the wrong units, the fit is refused with its reason, and nothing is written.
    let o = run(&["register", "--scan", &real("james/james.obj"), "--units", "cm", "--detect-landmarks", "off", "--out", &p("wrong")]);
    assert!(!o.status.success(), "wrong units accepted: {}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("james.obj: the registration is implausible") && e.contains("template's size"), "{e}");
    assert!(!dir.path().join("wrong").exists());

    // A binary PLY whose header claims 4e9 vertices: refused from the file's size.
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    ply.extend_from_slice(&[0u8; 64]);
    std::fs::write(dir.path().join("huge.ply"), &ply).unwrap();
    for cmd in [["mesh", "info"].as_slice(), ["register", "--scan"].as_slice()] {
        let mut args: Vec<String> = cmd.iter().map(|s| s.to_string()).collect();
        args.push(p("huge.ply"));
        if cmd[0] == "register" {
            args.extend(["--out".into(), p("huge")]);
        }
        let o = bin().args(&args).output().unwrap();
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains("huge.ply") && e.contains("claims 4000000000 vertex records"), "{e}");
    }

    // generate on template-topology neutrals that are absurd: × 0.01 (metres), a stray vertex.
    let o = run(&["sample", "--seed", "3", "--out", &p("n.obj")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mesh = facerig_core::mesh::read_mesh(&dir.path().join("n.obj")).unwrap();
    let mut small = mesh.clone();
    small.positions.iter_mut().for_each(|v| *v *= 0.01);
    facerig_core::mesh::write_mesh(&small, &dir.path().join("small.obj")).unwrap();
    let o = run(&["generate", "--scan", &p("small.obj"), "--blendshapes", "template", "--out", &p("rig-small")]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("small.obj") && e.contains("0.010× its size") && e.contains("metres"), "{e}");
    let mut stray = mesh.clone();
    stray.positions[500] = glam::Vec3::new(1e4, 0.0, 0.0);
    facerig_core::mesh::write_mesh(&stray, &dir.path().join("stray.obj")).unwrap();
    let o = run(&["generate", "--scan", &p("stray.obj"), "--blendshapes", "template", "--out", &p("rig-stray")]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("vertex 501") && e.contains("stray"), "{e}");
    for d in ["rig-small", "rig-stray", "huge"] {
        assert!(!dir.path().join(d).exists(), "{d}: partial output");
    }
}

#[test]
fn generate_names_the_shapes_as_arkit_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rig");
    let o = run(&["generate", "--blendshapes", "template", "--format", "usda", "--shape-names", "arkit", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let usda = std::fs::read_to_string(out.join("rig.usda")).unwrap();
    // ARKit's names in the file, the template's gone (docs/arkit.md: 49 renamed, the
    // brow and cheek halves merged, the pupils kept under their own names).
    for name in ["eyeBlinkLeft", "jawOpen", "browInnerUp", "cheekPuff", "mouthSmileRight"] {
        assert!(usda.contains(&format!("\"{name}\"")), "{name} missing");
    }
    for name in ["eyeBlink_L", "browInnerUp_L", "cheekPuff_R"] {
        assert!(!usda.contains(&format!("\"{name}\"")), "{name} still there");
    }
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["shape_names"], "arkit");
    let bad = run(&["generate", "--shape-names", "maya", "--out", dir.path().join("x").to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("expected ict or arkit"), "{}", stderr(&bad));
    assert!(!dir.path().join("x").exists());
}
