//! `facerig-usd register`: a raw neutral scan (any topology, units, orientation) into the
//! template's topology, with its albedo in the template's UV layout
//! (docs/registration.md).
//!
//! Argument parsing and the closing line only: the registration and its output folder
//! are `facerig_pipeline::register::register_to_folder`.

use super::TemplateArgs;
use anyhow::Result;
use clap::Args;
use facerig_pipeline::register::{register_to_folder, RegisterRequest, RegisteredFolder};
use facerig_pipeline::spec::{parse_axis, parse_units, RegistrationOptions};
use facerig_register::{Axis, Units};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// The raw scan (.obj, .ply or .stl), any topology.
    #[arg(long, value_name = "RAW.obj|.ply|.stl")]
    pub scan: PathBuf,
    /// The scan's albedo (PNG or EXR) in the scan's own UV layout. Without it, a scan with
    /// vertex colours (PLY red/green/blue, OBJ `v x y z r g b`) has them used instead.
    #[arg(long, value_name = "TEX.png")]
    pub albedo: Option<PathBuf>,
    /// Landmarks on the scan, in its own units: the iBUG 68 points (or the 51 without the
    /// jaw line) as JSON ({"points": [[x,y,z]…]} or {"vertices": [id…]}), a menpo .ljson,
    /// an (N, 3) NumPy .npy, an iBUG .pts, or a text table of x y z rows (.txt, .csv).
    #[arg(long, value_name = "LM.json|.ljson|.npy|.pts|.csv")]
    pub landmarks: Option<PathBuf>,
    /// Reference landmarks to measure the registration against (same formats as
    /// --landmarks; not used by the fit): report.json gets the set-matched error per
    /// iBUG group in mm.
    #[arg(long, value_name = "REF.ljson|.npy|.pts|.csv")]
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
    let request = RegisterRequest {
        scan: a.scan,
        albedo: a.albedo,
        landmarks: a.landmarks,
        check_landmarks: a.check_landmarks,
        texture_size: a.texture_size,
        options: a.options.options(),
    };
    let bar = crate::progress::Bar::default();
    let RegisteredFolder { dir, registration: reg, .. } = register_to_folder(&request, || t.load(), &a.out, a.force, &bar)?;
    let last = reg.stages.iter().rev().find(|s| s.mean_mm.is_finite());
    eprintln!(
        "registered {} → {} ({}, {:.4} cm per unit; up {}, front {}; scan distance mean {:.3} mm, p95 {:.3} mm; {:.1} s)",
        request.scan.display(),
        dir.display(),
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
