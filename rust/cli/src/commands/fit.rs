//! `facerig-usd fit`: a rig from a subject's own expression scans, by example-based
//! facial rigging (Li, Weise & Pauly 2010), written by the same USD writer as `generate`.

use facerig_pipeline::output::{write_output, Output};
use facerig_pipeline::register::read_neutral;
use facerig_pipeline::spec::{RegisterMode, RegistrationOptions};
use facerig_pipeline::subject::finish_subject;
use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::mesh::read_mesh;
use facerig_core::template::{Template, DELTA_THRESHOLD_CM};
use facerig_fit::ebfr::{self, EbfrParams};
use facerig_fit::sparse_shapes;
use facerig_usd_writer::{textures, Format};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct FitArgs {
    /// The subject's neutral scan (.obj or .ply, ICT-FaceKit topology).
    #[arg(long, value_name = "NEUTRAL")]
    neutral: PathBuf,
    /// Folder of the subject's expression scans (.obj/.ply, ICT-FaceKit topology).
    #[arg(long, value_name = "DIR")]
    scans: PathBuf,
    /// Initial weights per scan, JSON: `{"<scan file stem>": ["mouthSmile_L", …]}` (the
    /// shapes labelled on) or `{"<stem>": {"jawOpen": 1.0, …}}`. A scan not listed must be
    /// named after an expression of the FACS set (`E04_AU6+AU12.ply` or `AU6+AU12.ply`).
    #[arg(long, value_name = "labels.json")]
    labels: Option<PathBuf>,
    /// Skin albedo (PNG, sRGB) for the face tile, or a <UDIM> pattern.
    #[arg(long, value_name = "ALBEDO.png")]
    albedo: Option<PathBuf>,
    /// Output folder: rig.<format>, textures/, report.json.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// usdc (default), usda or usdz.
    #[arg(long, default_value = "usdc", value_parser = |s: &str| s.parse::<Format>())]
    format: Format,
    /// Replace --out even if it holds something other than an earlier facerig-usd output.
    #[arg(long)]
    force: bool,
}

/// Scan files of a folder, sorted by name.
fn scan_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot read the scans folder", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| matches!(p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref(), Some("obj" | "ply")))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no .obj or .ply scans", dir.display());
    }
    Ok(files)
}

fn stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Initial weights of each scan: its entry in --labels if it has one, else the labels
/// of the FACS expression it is named after.
fn initial_weights(template: &Template, files: &[PathBuf], labels: Option<&Path>) -> Result<Vec<Vec<f32>>> {
    let names = template.blendshape_names();
    let index = |name: &str, whence: &str| -> Result<usize> {
        names.iter().position(|n| *n == name).with_context(|| format!("{whence}: '{name}' is not one of the 55 blendshapes"))
    };
    let doc: BTreeMap<String, serde_json::Value> = match labels {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{}: not a JSON object of scans", path.display()))?
        }
        None => BTreeMap::new(),
    };
    let facs = facerig_synth::facs::expressions(&names);
    files
        .iter()
        .map(|f| {
            let key = stem(f);
            let mut w = vec![0.0f32; names.len()];
            if let Some(entry) = doc.get(&key) {
                let whence = format!("{}: \"{key}\"", labels.unwrap_or(Path::new("")).display());
                match entry {
                    serde_json::Value::Array(list) => {
                        for v in list {
                            let n = v.as_str().with_context(|| format!("{whence}: expected shape names"))?;
                            w[index(n, &whence)?] = 1.0;
                        }
                    }
                    serde_json::Value::Object(map) => {
                        for (n, v) in map {
                            let x = v
                                .as_f64()
                                .filter(|x| (0.0..=1.0).contains(x))
                                .with_context(|| format!("{whence}: weight of {n} must be a number in [0, 1]"))?;
                            w[index(n, &whence)?] = x as f32;
                        }
                    }
                    _ => bail!("{whence}: expected a list of shape names or an object of weights"),
                }
                return Ok(w);
            }
            let e = facs
                .iter()
                .find(|e| e.name == key || e.name.split_once('_').is_some_and(|(_, aus)| aus == key))
                .with_context(|| {
                    format!("{}: not named after a FACS expression (e.g. E04_AU6+AU12) and not in --labels", f.display())
                })?;
            Ok(e.labels.iter().map(|&l| l as f32).collect())
        })
        .collect()
}

pub fn run(a: FitArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let albedo = textures::check_albedo(a.albedo.as_deref())?;
    let files = scan_files(&a.scans)?;
    let out = Output::prepare(&a.out, a.force, "fit")?;
    let template = t.load()?;
    let n = read_neutral(&template, &a.neutral, RegisterMode::Auto, None, &RegistrationOptions::default(), &crate::progress::Bar::default())?;
    let (neutral, mut inputs, subject_json) = (n.positions, n.inputs, n.report);
    let weights = initial_weights(&template, &files, a.labels.as_deref())?;
    let mut scans = Vec::with_capacity(files.len());
    for f in &files {
        let mesh = read_mesh(f)?;
        if let Some(why) = mesh.topology_mismatch(&template.neutral) {
            bail!("{}: the scan is not in the template's topology: {why}", f.display());
        }
        scans.push(mesh.positions);
    }
    let t0 = Instant::now();
    let result = ebfr::fit(&template, &neutral, &scans, &weights, &EbfrParams::default())
        .with_context(|| format!("fitting {} scans of {}", scans.len(), a.scans.display()))?;
    let fit_s = t0.elapsed().as_secs_f64();
    let shapes = sparse_shapes(&template.blendshape_names(), &result.blendshapes, DELTA_THRESHOLD_CM);
    inputs.insert("scans".into(), files.len().to_string());
    let json = serde_json::json!({
        "neutral": subject_json,
        "scans": files,
        "ebfr": {
            "initial_error_mm": result.report.initial_error_mm,
            "iterations": result.report.iterations.iter().map(|i| serde_json::json!({
                "beta": i.beta, "gamma": i.gamma,
                "error_after_shapes_mm": i.error_after_shapes_mm, "error_after_weights_mm": i.error_after_weights_mm,
            })).collect::<Vec<_>>(),
        },
    });
    let timings = BTreeMap::from([("ebfr_s", fit_s)]);
    let mut subject = finish_subject(&template, &neutral, &shapes, "ebfr", &a.neutral.display().to_string(), inputs, json, timings)?;
    let path = write_output(&mut subject, &albedo, out, a.format, Default::default(), started, &[])?.rig;
    eprintln!(
        "EBFR: {} scans, error {:.3} → {:.3} mm",
        scans.len(),
        result.report.initial_error_mm,
        result.report.iterations.last().map_or(result.report.initial_error_mm, |i| i.error_after_weights_mm)
    );
    println!("{}", path.display());
    Ok(())
}
