//! `facerig-usd register`: a raw neutral scan (any topology, units, orientation) into the
//! template's topology, with its albedo in the template's UV layout
//! (docs/registration.md).

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::mesh::write_mesh;
use facerig_core::Template;
use facerig_register::albedo::{residual_heatmap, transfer_albedo};
use facerig_pipeline::register::{read_scan, register_scan, Registered};
use facerig_pipeline::spec::{parse_axis, parse_units, RegistrationOptions};
use facerig_register::{landmarks, Axis, Registration, Units};
use facerig_textures::io::{write_png, PngCompression, PngOptions};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// The raw scan (.obj or .ply), any topology.
    #[arg(long, value_name = "RAW.obj|.ply")]
    pub scan: PathBuf,
    /// The scan's albedo (PNG or EXR) in the scan's own UV layout.
    #[arg(long, value_name = "TEX.png")]
    pub albedo: Option<PathBuf>,
    /// Landmarks on the scan, in its own units: iBUG 68 ({"points": [[x,y,z]…]} or
    /// {"vertices": [id…]}), the 51-point variant without the jaw line, or a menpo .ljson.
    #[arg(long, value_name = "LM.json|LM.ljson")]
    pub landmarks: Option<PathBuf>,
    /// Reference landmarks to measure the registration against (same formats as
    /// --landmarks; not used by the fit): report.json gets the set-matched error per
    /// iBUG group in mm.
    #[arg(long, value_name = "REF.ljson")]
    pub check_landmarks: Option<PathBuf>,
    /// Output folder: neutral.obj, albedo.png (+ albedo.<UDIM>.png, albedo_mask.<UDIM>.png),
    /// residual.png, report.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: RegistrationArgs,
    /// Side of the transferred albedo tiles.
    #[arg(long, default_value_t = 1024)]
    pub texture_size: usize,
    /// Replace a non-empty --out.
    #[arg(long)]
    pub force: bool,
}

/// Registration settings shared with `generate` on a raw scan.
#[derive(Args, Clone, Debug, Default)]
pub struct RegistrationArgs {
    /// Scan units (mm, cm, m, in) [default: found from the fit's scale, the standard units
    /// as a prior; arbitrary units are found too].
    #[arg(long, value_parser = parse_units)]
    pub units: Option<Units>,
    /// Centimetres per scan unit, for a scan in a unit of its own (e.g. 4.3 for a DCC
    /// export at 4.3 cm per unit); overrides --units.
    #[arg(long, value_name = "CM_PER_UNIT", value_parser = parse_scale)]
    pub scale: Option<f64>,
    /// The scan's up axis (+x, -x, +y, -y, +z, -z) [default: found by the pose search].
    #[arg(long, value_parser = parse_axis, allow_hyphen_values = true)]
    pub up: Option<Axis>,
    /// The scan axis the face looks along (+x … -z) [default: found by the pose search].
    #[arg(long, value_parser = parse_axis, allow_hyphen_values = true)]
    pub front: Option<Axis>,
    /// Automatic landmarks when none are given: `auto` runs the face-landmark detector
    /// (mediapipe, installed by scripts/landmarks-env.sh) on renders of the scan when it
    /// is there, `off` registers from geometry only.
    #[arg(long, value_enum, default_value_t = DetectMode::Auto)]
    pub detect_landmarks: DetectMode,
    /// Write (or rig) an implausible registration anyway (flagged in report.json) instead
    /// of refusing it with its reasons.
    #[arg(long)]
    pub accept_implausible: bool,
}

impl RegistrationArgs {
    pub fn options(&self) -> RegistrationOptions {
        RegistrationOptions {
            units: self.units,
            scale: self.scale,
            up: self.up,
            front: self.front,
            detect_landmarks: self.detect_landmarks.into(),
            accept_implausible: self.accept_implausible,
        }
    }
}

fn parse_scale(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number (centimetres per scan unit)"))?;
    facerig_pipeline::spec::check_scale(v).map_err(|e| e.to_string())?;
    Ok(v)
}

/// `--detect-landmarks`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DetectMode {
    #[default]
    Auto,
    Off,
}

impl From<DetectMode> for facerig_pipeline::spec::DetectMode {
    fn from(d: DetectMode) -> Self {
        match d {
            DetectMode::Auto => facerig_pipeline::spec::DetectMode::Auto,
            DetectMode::Off => facerig_pipeline::spec::DetectMode::Off,
        }
    }
}

pub fn run(a: RegisterArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let out = prepare_out(&a.out, a.force)?;
    // Inputs are all read and checked before the (long) registration starts; the albedo's
    // decode (a 4K PNG: seconds) beside the template's and the scan's.
    let (albedo, inputs) = std::thread::scope(|s| {
        let albedo = s.spawn(|| a.albedo.as_deref().map(facerig_textures::io::read_albedo).transpose());
        let inputs = || -> Result<_> {
            if a.texture_size < 16 || a.texture_size > 8192 {
                bail!("--texture-size {}: expected 16 to 8192", a.texture_size);
            }
            let reference = a.check_landmarks.as_deref().map(landmarks::read_reference).transpose()?;
            let template = t.load()?;
            let (mesh, _) = read_scan(&a.scan)?;
            Ok((reference, template, mesh))
        };
        (albedo.join().expect("albedo reader thread"), inputs())
    });
    let albedo = albedo?.map(std::sync::Arc::new);
    let (reference, template, mesh) = inputs?;
    let bar = crate::progress::Bar::default();
    let Registered { registration: reg, mut report } = register_scan(&template, &mesh, &a.scan, a.landmarks.as_deref(), albedo.clone(), &a.options.options(), &bar)?;
    if let (Some(reference), Some(path)) = (&reference, &a.check_landmarks) {
        report["landmarkCheck"] = landmark_check(&template, &reg, reference, path)?;
    }
    let dir = out.path();
    let mut neutral = template.neutral.clone();
    neutral.positions = reg.positions.clone();
    write_mesh(&neutral, &dir.join("neutral.obj"))?;
    let mut files = vec!["neutral.obj".to_owned()];
    if let (Some(tex), Some(path)) = (&albedo, &a.albedo) {
        let bar = crate::progress::Bar::default();
        let (tiles, albedo_report) = transfer_albedo(&template, &reg, tex, a.texture_size, &bar)
            .with_context(|| format!("{}: albedo transfer", path.display()))?;
        let mask = PngOptions::LINEAR16.with_compression(PngCompression::Fast);
        let mut pngs: Vec<(String, &facerig_textures::Texture, PngOptions)> = Vec::new();
        for tile in &tiles {
            pngs.push((format!("albedo.{}.png", tile.udim), &tile.albedo, PngOptions::SRGB8));
            pngs.push((format!("albedo_mask.{}.png", tile.udim), &tile.mask, mask));
        }
        // albedo.png: the face tile (1001), the file `generate --albedo` takes.
        pngs.push(("albedo.png".into(), &tiles[0].albedo, PngOptions::SRGB8));
        // Encoded side by side (each file is one deflate stream on one core).
        pngs.par_iter().try_for_each(|(name, texture, options)| write_png(&dir.join(name), texture, *options))?;
        files.extend(pngs.into_iter().map(|p| p.0));
        report["albedo"] = serde_json::json!({ "file": path, "transfer": albedo_report });
    }
    let heat = residual_heatmap(&template, &reg.vertex_residual_mm, 512);
    write_png(&dir.join("residual.png"), &heat, PngOptions::SRGB8)?;
    files.push("residual.png".into());
    report["files"] = serde_json::json!(files);
    report["generator"] = serde_json::json!(format!("facerig-usd {}", env!("CARGO_PKG_VERSION")));
    report["totalSeconds"] = serde_json::json!(started.elapsed().as_secs_f64());
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(dir.join("report.json"), text + "\n").with_context(|| format!("{}: cannot write report.json", dir.display()))?;
    let dest = out.commit()?;
    let last = reg.stages.iter().rev().find(|s| s.mean_mm.is_finite());
    eprintln!(
        "registered {} → {} ({}, {:.4} cm per unit; up {}, front {}; scan distance mean {:.3} mm, p95 {:.3} mm; {:.1} s)",
        a.scan.display(),
        dest.display(),
        reg.scale.source,
        reg.scale.cm_per_unit,
        reg.up_axis,
        reg.front_axis,
        last.map(|s| s.mean_mm).unwrap_or(f64::NAN),
        last.map(|s| s.p95_mm).unwrap_or(f64::NAN),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The registered face's 68 landmarks against reference ones, set-matched within each
/// iBUG group, in mm (docs/real-scans.md states the target on the groups but the jaw).
fn landmark_check(template: &Template, reg: &Registration, reference: &[landmarks::Landmark], path: &Path) -> Result<serde_json::Value> {
    let raw = landmarks::resolve(reference, reg.raw_positions(), path)?;
    let groups = reg.landmark_errors(template, &raw);
    // The detector's own points against the same reference (what the fit was given).
    let detected: Vec<(usize, glam::Vec3)> = reg.detection.landmarks.iter().enumerate().filter_map(|(i, p)| p.map(|p| (i, glam::Vec3::from(p)))).collect();
    let detector_groups = if detected.is_empty() {
        None
    } else {
        let to_cm = |p: glam::Vec3| reg.output_from_scan.apply(p);
        let full: Vec<glam::Vec3> = (0..landmarks::COUNT).map(|i| detected.iter().find(|d| d.0 == i).map(|d| to_cm(d.1)).unwrap_or(glam::Vec3::splat(f32::NAN))).collect();
        let reference: Vec<(usize, glam::Vec3)> = raw.iter().filter(|(i, _)| detected.iter().any(|d| d.0 == *i)).map(|&(i, p)| (i, to_cm(p))).collect();
        Some(landmarks::set_matched_errors(&full, &reference).into_iter().map(|g| landmarks::GroupError { mean: g.mean * 10.0, ..g }).collect::<Vec<_>>())
    };
    let cm = |v: glam::Vec3| v.to_array();
    Ok(serde_json::json!({
        "file": path,
        "groupsMm": groups,
        "meanWithoutJawMm": landmarks::mean_without_jaw(&groups),
        "detectorGroupsMm": detector_groups,
        "predictedCm": reg.landmarks(template).iter().map(|&p| cm(p)).collect::<Vec<_>>(),
        "referenceCm": raw.iter().map(|&(i, p)| (i, cm(reg.output_from_scan.apply(p)))).collect::<Vec<_>>(),
    }))
}

/// The output folder, built beside `--out` and swapped in whole when everything is
/// written (`facerig_core::fsutil::OutputDir`): a failure or a kill leaves no partial
/// output, and an earlier output stays in place until the new one replaces it.
struct Out(facerig_core::fsutil::OutputDir);

fn prepare_out(dest: &Path, force: bool) -> Result<Out> {
    if dest.exists() {
        if !dest.is_dir() {
            bail!("{}: --out exists and is not a folder", dest.display());
        }
        let empty = std::fs::read_dir(dest).map(|mut d| d.next().is_none()).unwrap_or(false);
        if !empty && !force && !dest.join("report.json").is_file() {
            bail!("{}: --out exists and is neither empty nor an earlier output; pass --force to replace it", dest.display());
        }
    }
    let out = facerig_core::fsutil::OutputDir::create(dest, "register").with_context(|| format!("{}: cannot prepare the output folder", dest.display()))?;
    Ok(Out(out))
}

impl Out {
    fn path(&self) -> &Path {
        self.0.path()
    }

    fn commit(self) -> Result<PathBuf> {
        let dest = self.0.dest().to_owned();
        self.0.commit().with_context(|| format!("{}: cannot move the output into place", dest.display()))
    }
}
