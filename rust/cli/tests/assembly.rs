//! `generate` assembles the secondary parts (docs/assembly.md): report section, a scan
//! whose secondary parts are wrong gives the same rig as the clean sample, `--iris`.

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facerig-usd")).args(args).output().expect("run facerig-usd")
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn generate_assembles_secondary_parts_from_the_skin_and_reports_the_checks() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    // A sampled identity, and the same identity as a scan whose secondary parts (every
    // vertex from 11248 on: sockets, teeth, eyes, lashes) are 3 cm off.
    let obj = t.join("s.obj");
    let o = run(&["sample", "--seed", "3", "--out", obj.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&obj).unwrap();
    let mut v = 0;
    let moved: Vec<String> = text
        .lines()
        .map(|l| {
            if let Some(rest) = l.strip_prefix("v ") {
                v += 1;
                if v > 11248 {
                    let xyz: Vec<f32> = rest.split_whitespace().map(|x| x.parse().unwrap()).collect();
                    return format!("v {} {} {}", xyz[0] + 3.0, xyz[1], xyz[2] - 1.0);
                }
            }
            l.to_string()
        })
        .collect();
    let bad = t.join("bad.obj");
    std::fs::write(&bad, moved.join("\n") + "\n").unwrap();

    let (a, b) = (t.join("a"), t.join("b"));
    let o = run(&["generate", "--seed", "3", "--blendshapes", "template", "--format", "usda", "--iris", "blue", "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&["generate", "--scan", bad.to_str().unwrap(), "--blendshapes", "template", "--format", "usda", "--out", b.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (ra, rb) = (report(&a), report(&b));
    let (sa, sb) = (&ra["assembly"], &rb["assembly"]);
    assert_eq!(sa["iris"], "blue");
    assert_eq!(sb["iris"], "brown");
    assert_eq!(sa["checks"]["poses"], 81);
    assert_eq!(sa["drive"]["shapes"].as_array().unwrap().len(), 55);
    assert!(ra["timings"]["assembly_s"].as_f64().unwrap() > 0.0);
    // The template's blink, carried to this face, leaves 2.4 mm; closed, the lids meet.
    assert_eq!(sa["checks"]["lids_close"], true, "{}", sa["blink_closure"]);
    assert!(sa["blink_closure"][0]["gap_before_mm"].as_f64().unwrap() > 1.0, "{}", sa["blink_closure"]);
    assert!(sa["lip_clearance"].is_array() && sa["timings"]["lips_s"].is_number(), "{}", sa["timings"]);
    // The sample's own parts are already placed: assembly moves them little; the bad
    // scan's by the 3.2 cm they were off.
    assert!(sa["neutral"]["secondary_moved_mean_mm"].as_f64().unwrap() < 0.5, "{}", sa["neutral"]);
    assert!(sb["neutral"]["secondary_moved_mean_mm"].as_f64().unwrap() > 25.0, "{}", sb["neutral"]);
    // Both give the same placement (it reads only the skin).
    for (x, y) in sa["neutral"]["bodies"].as_array().unwrap().iter().zip(sb["neutral"]["bodies"].as_array().unwrap()) {
        for k in 0..3 {
            let (p, q) = (x["translation_mm"][k].as_f64().unwrap(), y["translation_mm"][k].as_f64().unwrap());
            assert!((p - q).abs() < 0.01, "{}: {p} vs {q}", x["name"]);
        }
    }
    for r in [sa, sb] {
        let c = &r["checks"];
        assert_eq!(c["assembly_pass"], true, "{}", c["failed"]);
        for k in ["teeth_through_lips", "eyeballs_through_lids", "lid_gap_at_blink", "lash_to_lid", "lid_eyeball_contact"] {
            assert!(c[k]["value_mm"].is_number() && c[k]["reference_mm"].is_number(), "{k}: {}", c[k]);
        }
    }
    // The rig's iris is a texture of the chosen colour (blue: more blue than red over the
    // iris, where a brown iris has more red), connected to the Iris material's diffuse.
    let usda = std::fs::read_to_string(a.join("rig.usda")).unwrap();
    let iris = &usda[usda.find("def Material \"Iris\"").expect("an Iris material")..];
    let iris = &iris[..iris.find("def Material \"LacrimalFluid\"").unwrap_or(iris.len())];
    assert!(iris.contains("inputs:diffuseColor.connect") && iris.contains("@./textures/iris.png@"), "{iris}");
    let blue_over_red = |rig: &std::path::Path| {
        let tex = facerig_textures::io::read_texture(&rig.join("textures/iris.png")).unwrap();
        let (mut red, mut blue) = (0.0f64, 0.0f64);
        for px in tex.data.chunks_exact(tex.channels) {
            red += f64::from(px[0]);
            blue += f64::from(px[2]);
        }
        blue / red
    };
    let (blue, brown) = (blue_over_red(&a), blue_over_red(&b));
    assert!(blue > 1.0 && brown < 1.0, "iris texture blue/red: --iris blue {blue:.2}, brown {brown:.2}");

    let o = run(&["generate", "--iris", "purple", "--out", t.join("c").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("one of: brown, hazel, green, blue, grey"));
    assert!(!t.join("c").exists());
}

/// The default network's shapes on a sampled face pass every assembly check: its lips
/// end up in the teeth at 20 shapes (5 failing poses as given), and the lip clearance
/// brings them out (docs/assembly.md).
#[test]
fn generate_default_rig_keeps_the_teeth_behind_the_lips() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rig");
    let o = run(&["generate", "--seed", "3", "--format", "usda", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = report(&out);
    let a = &r["assembly"];
    let teeth = &a["checks"]["teeth_through_lips"];
    let failing = teeth["failing_poses"].as_array().unwrap();
    assert!(failing.is_empty(), "teeth through the lips at {} poses: {failing:?}", failing.len());
    assert_eq!(a["checks"]["assembly_pass"], true, "{}", a["checks"]["failed"]);
    let cleared = a["lip_clearance"].as_array().unwrap();
    assert!(cleared.len() >= 5, "{} shapes cleared", cleared.len());
    let left: u64 = cleared.iter().map(|c| c["points_after"].as_u64().unwrap()).sum();
    let before: u64 = cleared.iter().map(|c| c["points_before"].as_u64().unwrap()).sum();
    assert!(left * 2 < before, "{left} of {before} contacts left");
}
