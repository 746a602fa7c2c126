//! Stage 1, the scan: read it once, and register it into the template's topology when
//! it is a raw scan (docs/registration.md). `facerig-usd register` and `generate` on a
//! raw scan run the same [`register_scan`].

use crate::spec::{DetectMode, RegisterMode, RegistrationOptions};
use crate::util::hex;
use anyhow::{bail, Context, Result};
use facerig_core::mesh::{parse_mesh, Mesh};
use facerig_core::{Progress, Template};
use facerig_register::rigid::SimilarityJson;
use facerig_register::{landmarks, register, Options, Registration, Scan};
use glam::Vec3;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::Path;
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
        let r = register_scan(template, &mesh, path, landmarks, None, options, progress)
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
