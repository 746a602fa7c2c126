//! Stage 1, the scan: read it once, and register it into the template's topology when
//! it is a raw scan (docs/registration.md). `facerig-usd register` and `generate` on a
//! raw scan run the same [`register_scan`]; `register`'s output folder (the neutral,
//! the albedo in the template's tiles, the residual map, the report) is
//! [`register_to_folder`].

use crate::output::{Output, REPORT};
use crate::spec::{DetectMode, RegisterMode, RegistrationOptions};
use crate::util::{hex, GENERATOR, VERSION};
use anyhow::{bail, Context, Result};
use facerig_core::mesh::{parse_mesh, write_mesh, Mesh};
use facerig_core::{Progress, Template};
use facerig_register::albedo::{residual_heatmap, transfer_albedo};
use facerig_register::rigid::SimilarityJson;
use facerig_register::{landmarks, register, Options, Registration, Scan};
use facerig_textures::io::{write_png, PngCompression, PngOptions};
use facerig_textures::Texture;
use glam::Vec3;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::borrow::Borrow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// A registration with what the report says of it.
pub struct Registered {
    pub registration: Registration,
    pub report: serde_json::Value,
}

/// Registers a scan already read (and its landmarks); no files are written. An
/// implausible fit is refused with its reasons unless `accept_implausible`.
pub fn register_scan(
    template: &Template,
    mesh: &Mesh,
    scan_path: &Path,
    landmarks_path: Option<&Path>,
    albedo: Option<std::sync::Arc<facerig_textures::Texture>>,
    options: &RegistrationOptions,
    progress: &dyn Progress,
) -> Result<Registered> {
    let started = Instant::now();
    let scan = Scan::from_mesh(mesh, scan_path)?;
    let lms = landmarks_path.map(landmarks::read).transpose()?;
    let detector = match (options.detect_landmarks, landmarks_path) {
        (DetectMode::Auto, None) => facerig_register::detect::Detector::find(),
        _ => None,
    };
    if options.detect_landmarks == DetectMode::Auto && landmarks_path.is_none() && detector.is_none() {
        eprintln!("note: {}", facerig_register::detect::MISSING_DETECTOR);
    }
    let opts = Options { units: options.units, scale: options.scale, up: options.up, front: options.front, detector, albedo, ..Options::default() };
    let triangles = scan.triangles.len();
    let reg = register(template, scan, lms.as_deref().zip(landmarks_path), &opts, progress)?;
    let report = serde_json::json!({
        "scan": { "file": scan_path, "vertices": mesh.positions.len(), "triangles": triangles, "degenerateTrianglesDropped": reg.degenerate_triangles },
        "landmarks": landmarks_path.map(|p| serde_json::json!({ "file": p, "used": reg.landmarks_used })),
        "scale": reg.scale,
        "orientation": { "upAxis": reg.up_axis, "frontAxis": reg.front_axis, "upGiven": reg.up_given, "frontGiven": reg.front_given },
        "quality": reg.quality,
        "detection": reg.detection,
        "acceptedImplausible": !reg.quality.plausible,
        "outputFromScan": SimilarityJson::from(&reg.output_from_scan),
        "initialization": reg.init,
        "stages": reg.stages,
        "identityCoefficients": reg.coefficients,
        "registerSeconds": started.elapsed().as_secs_f64(),
    });
    if !reg.quality.plausible && !options.accept_implausible {
        return Err(reg.quality.refusal(scan_path).into());
    }
    if !reg.quality.plausible {
        eprintln!("warning: {}: implausible registration written anyway (--accept-implausible): {}", scan_path.display(), reg.quality.reasons.join("; "));
    }
    Ok(Registered { registration: reg, report })
}

/// A coloured scan without an albedo map: its vertex colours as an albedo in a UV layout
/// of its own (`albedo::vertex_color_atlas`), so the detector sees the face's colours and
/// the transfer brings them into the template's tiles. Otherwise the scan as it is.
pub fn vertex_colors_as_albedo(mesh: Mesh, albedo: Option<Arc<Texture>>) -> (Mesh, Option<Arc<Texture>>, bool) {
    if albedo.is_some() {
        return (mesh, albedo, false);
    }
    match facerig_register::albedo::vertex_color_atlas(&mesh) {
        Some((atlas, texture)) => (atlas, Some(Arc::new(texture)), true),
        None => (mesh, None, false),
    }
}

/// Reads a scan file once (bytes → SHA-256 and mesh).
pub fn read_scan(path: &Path) -> Result<(Mesh, String)> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read the scan", path.display()))?;
    let mesh = parse_mesh(&bytes, path)?;
    Ok((mesh, hex(&Sha256::digest(&bytes))))
}

/// A neutral in the template's topology, with the layer inputs and report of its scan.
pub struct Neutral {
    pub positions: Vec<Vec3>,
    pub inputs: BTreeMap<String, String>,
    pub report: serde_json::Value,
}

/// Reads a neutral scan; one not in the template's topology is registered into it
/// (`register: auto`, with `landmarks` and the registration options) and the report
/// records how.
pub fn read_neutral(
    template: &Template,
    path: &Path,
    mode: RegisterMode,
    landmarks: Option<&Path>,
    options: &RegistrationOptions,
    progress: &dyn Progress,
) -> Result<Neutral> {
    let (mesh, sha) = read_scan(path)?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut inputs = BTreeMap::from([("scan".to_owned(), name), ("scanSha256".to_owned(), sha.clone())]);
    if let Some(why) = mesh.topology_mismatch(&template.neutral) {
        if mode == RegisterMode::Off || mesh.faces.is_empty() {
            bail!(
                "{}: the scan is not in the template's topology: {why} (pass --register auto, or register it \
                 first with `facerig-usd register`)",
                path.display()
            );
        }
        let (mesh, colors, _) = vertex_colors_as_albedo(mesh, None);
        let r = register_scan(template, &mesh, path, landmarks, colors, options, progress)
            .with_context(|| format!("{}: automatic registration ({why})", path.display()))?;
        inputs.insert("registered".to_owned(), "auto".to_owned());
        let report = serde_json::json!({ "scan": { "file": path, "sha256": sha, "registration": r.report } });
        return Ok(Neutral { positions: r.registration.positions, inputs, report });
    }
    if let Some(lm) = landmarks {
        bail!(
            "--landmarks {}: {} is already in the template's topology, so it is not registered and its landmarks \
             would not be used; leave them out",
            lm.display(),
            path.display()
        );
    }
    let checks = facerig_register::quality::check_template_topology(template, &mesh.positions, path)?;
    Ok(Neutral { positions: mesh.positions, inputs, report: serde_json::json!({ "scan": { "file": path, "sha256": sha, "checks": checks } }) })
}

/// What `facerig-usd register` takes: a raw scan and what goes with it.
#[derive(Clone, Debug)]
pub struct RegisterRequest {
    /// The raw scan (.obj, .ply or .stl), any topology.
    pub scan: PathBuf,
    /// Its albedo (PNG or EXR) in the scan's own UV layout: transferred into the
    /// template's tiles.
    pub albedo: Option<PathBuf>,
    /// Landmarks on the scan, used by the fit.
    pub landmarks: Option<PathBuf>,
    /// Reference landmarks the result is measured against (report.json's
    /// `landmarkCheck`), not used by the fit.
    pub check_landmarks: Option<PathBuf>,
    /// Side of the transferred albedo tiles.
    pub texture_size: usize,
    pub options: RegistrationOptions,
}

/// What [`register_to_folder`] wrote.
pub struct RegisteredFolder {
    /// The output folder, in place.
    pub dir: PathBuf,
    pub registration: Registration,
    /// report.json as written.
    pub report: serde_json::Value,
}

/// Registers a raw scan (with its albedo) and writes the output folder as one
/// transaction: neutral.obj, albedo.<UDIM>.png, albedo_mask.<UDIM>.png, albedo.png (the
/// face tile, what `generate --albedo` takes), residual.png, report.json. `template`
/// is called once, beside the albedo's decode (a 4K PNG: seconds): a loaded template
/// (`|| Ok(&template)`) or its loader. Every input is read and checked before the (long)
/// registration starts, and nothing is left at `dest` on an error.
pub fn register_to_folder<T: Borrow<Template>>(
    request: &RegisterRequest,
    template: impl FnOnce() -> Result<T>,
    dest: &Path,
    force: bool,
    progress: &dyn Progress,
) -> Result<RegisteredFolder> {
    let started = Instant::now();
    let out = Output::prepare_registration(dest, force)?;
    let r = request;
    let (albedo, inputs) = std::thread::scope(|s| {
        let albedo = s.spawn(|| r.albedo.as_deref().map(facerig_textures::io::read_albedo).transpose());
        let inputs = || -> Result<_> {
            if r.texture_size < 16 || r.texture_size > 8192 {
                bail!("--texture-size {}: expected 16 to 8192", r.texture_size);
            }
            let reference = r.check_landmarks.as_deref().map(landmarks::read_reference).transpose()?;
            let template = template()?;
            let (mesh, _) = read_scan(&r.scan)?;
            Ok((reference, template, mesh))
        };
        (albedo.join().expect("albedo reader thread"), inputs())
    });
    let (reference, template, mesh) = inputs?;
    let (mesh, albedo, from_colors) = vertex_colors_as_albedo(mesh, albedo?.map(Arc::new));
    let albedo_source = if from_colors { Some(r.scan.clone()) } else { r.albedo.clone() };
    let template = template.borrow();
    let Registered { registration: reg, mut report } = register_scan(template, &mesh, &r.scan, r.landmarks.as_deref(), albedo.clone(), &r.options, progress)?;
    if let (Some(reference), Some(path)) = (&reference, &r.check_landmarks) {
        report["landmarkCheck"] = landmark_check(template, &reg, reference, path)?;
    }
    let dir = out.path();
    let mut neutral = template.neutral.clone();
    neutral.positions = reg.positions.clone();
    write_mesh(&neutral, &dir.join("neutral.obj"))?;
    let mut files = vec!["neutral.obj".to_owned()];
    if let (Some(tex), Some(path)) = (&albedo, &albedo_source) {
        let (tiles, albedo_report) = transfer_albedo(template, &reg, tex, r.texture_size, progress)
            .with_context(|| format!("{}: albedo transfer", path.display()))?;
        let mask = PngOptions::LINEAR16.with_compression(PngCompression::Fast);
        let mut pngs: Vec<(String, &Texture, PngOptions)> = Vec::new();
        for tile in &tiles {
            pngs.push((format!("albedo.{}.png", tile.udim), &tile.albedo, PngOptions::SRGB8));
            pngs.push((format!("albedo_mask.{}.png", tile.udim), &tile.mask, mask));
        }
        // albedo.png: the face tile (1001), the file `generate --albedo` takes.
        pngs.push(("albedo.png".into(), &tiles[0].albedo, PngOptions::SRGB8));
        // Encoded side by side (each file is one deflate stream on one core).
        pngs.par_iter().try_for_each(|(name, texture, options)| write_png(&dir.join(name), texture, *options))?;
        files.extend(pngs.into_iter().map(|p| p.0));
        report["albedo"] = serde_json::json!({ "file": path, "source": if from_colors { "the scan's vertex colours" } else { "texture" }, "transfer": albedo_report });
    }
    let heat = residual_heatmap(template, &reg.vertex_residual_mm, 512);
    write_png(&dir.join("residual.png"), &heat, PngOptions::SRGB8)?;
    files.push("residual.png".into());
    report["files"] = serde_json::json!(files);
    report["generator"] = serde_json::json!(format!("{GENERATOR} {VERSION}"));
    report["totalSeconds"] = serde_json::json!(started.elapsed().as_secs_f64());
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(dir.join(REPORT), text + "\n").with_context(|| format!("{}: cannot write report.json", dir.display()))?;
    let dir = out.commit()?;
    Ok(RegisteredFolder { dir, registration: reg, report })
}

/// The registered face's 68 landmarks against reference ones, set-matched within each
/// iBUG group, in mm (docs/real-scans.md states the target on the groups but the jaw).
fn landmark_check(template: &Template, reg: &Registration, reference: &[landmarks::Landmark], path: &Path) -> Result<serde_json::Value> {
    let raw = landmarks::resolve(reference, reg.raw_positions(), path)?;
    let groups = reg.landmark_errors(template, &raw);
    // The detector's own points against the same reference (what the fit was given).
    let detected: Vec<(usize, Vec3)> = reg.detection.landmarks.iter().enumerate().filter_map(|(i, p)| p.map(|p| (i, Vec3::from(p)))).collect();
    let detector_groups = if detected.is_empty() {
        None
    } else {
        let to_cm = |p: Vec3| reg.output_from_scan.apply(p);
        let full: Vec<Vec3> = (0..landmarks::COUNT).map(|i| detected.iter().find(|d| d.0 == i).map(|d| to_cm(d.1)).unwrap_or(Vec3::splat(f32::NAN))).collect();
        let reference: Vec<(usize, Vec3)> = raw.iter().filter(|(i, _)| detected.iter().any(|d| d.0 == *i)).map(|&(i, p)| (i, to_cm(p))).collect();
        Some(landmarks::set_matched_errors(&full, &reference).into_iter().map(|g| landmarks::GroupError { mean: g.mean * 10.0, ..g }).collect::<Vec<_>>())
    };
    let cm = |v: Vec3| v.to_array();
    Ok(serde_json::json!({
        "file": path,
        "groupsMm": groups,
        "meanWithoutJawMm": landmarks::mean_without_jaw(&groups),
        "detectorGroupsMm": detector_groups,
        "predictedCm": reg.landmarks(template).iter().map(|&p| cm(p)).collect::<Vec<_>>(),
        "referenceCm": raw.iter().map(|&(i, p)| (i, cm(reg.output_from_scan.apply(p)))).collect::<Vec<_>>(),
    }))
}
