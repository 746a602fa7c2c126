//! `facerig-usd register`: a raw neutral scan (any topology, units, orientation) into the
//! template's topology, with its albedo in the template's UV layout
//! (docs/registration.md).

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::mesh::{read_mesh, write_mesh};
use facerig_core::Template;
use facerig_register::albedo::{residual_heatmap, transfer_albedo};
use facerig_register::rigid::SimilarityJson;
use facerig_register::{landmarks, register, Axis, Options, Registration, Scan, Units};
use facerig_textures::io::{read_texture, write_png, PngCompression, PngOptions};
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
    /// 68 Multi-PIE landmarks: {"points": [[x,y,z]…]} in scan units or {"vertices": [id…]}.
    #[arg(long, value_name = "LM.json")]
    pub landmarks: Option<PathBuf>,
    /// Output folder: neutral.obj, albedo.png (+ albedo.<UDIM>.png, albedo_mask.<UDIM>.png),
    /// residual.png, report.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: RegisterOptions,
    /// Replace a non-empty --out.
    #[arg(long)]
    pub force: bool,
}

/// Registration settings shared with `generate --register auto`.
#[derive(Args, Clone, Debug, Default)]
pub struct RegisterOptions {
    /// Scan units (mm, cm, m) [default: detected from the bounds].
    #[arg(long, value_parser = parse_units)]
    pub units: Option<Units>,
    /// The scan's up axis (+x, -x, +y, -y, +z, -z) [default: found by the symmetry search].
    #[arg(long, value_parser = parse_axis, allow_hyphen_values = true)]
    pub up: Option<Axis>,
    /// Side of the transferred albedo tiles.
    #[arg(long, default_value_t = 1024)]
    pub texture_size: usize,
}

fn parse_units(s: &str) -> Result<Units, String> {
    Units::parse(s).ok_or_else(|| format!("unknown units {s:?}: mm, cm or m"))
}

fn parse_axis(s: &str) -> Result<Axis, String> {
    Axis::parse(s).ok_or_else(|| format!("unknown axis {s:?}: +x, -x, +y, -y, +z or -z"))
}

/// `generate --register`: what to do with a scan that is not in the template's topology.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RegisterMode {
    #[default]
    Auto,
    Off,
}

/// A registration with what the report says of it.
pub struct Registered {
    pub registration: Registration,
    pub report: serde_json::Value,
}

/// Reads and registers a scan (and its landmarks); no files are written.
pub fn register_scan(template: &Template, scan_path: &Path, landmarks_path: Option<&Path>, options: &RegisterOptions) -> Result<Registered> {
    let started = Instant::now();
    let mesh = read_mesh(scan_path)?;
    let scan = Scan::from_mesh(&mesh, scan_path)?;
    let lms = landmarks_path.map(landmarks::read).transpose()?;
    let opts = Options { units: options.units, up: options.up, ..Options::default() };
    let bar = crate::progress::Bar::default();
    let triangles = scan.triangles.len();
    let reg = register(template, scan, lms.as_deref().zip(landmarks_path), &opts, &bar)?;
    let report = serde_json::json!({
        "scan": { "file": scan_path, "vertices": mesh.positions.len(), "triangles": triangles, "degenerateTrianglesDropped": reg.degenerate_triangles },
        "landmarks": landmarks_path.map(|p| serde_json::json!({ "file": p, "used": reg.landmarks_used })),
        "units": { "found": reg.units.name(), "detected": reg.units_detected },
        "orientation": { "upAxis": reg.up_axis, "given": reg.up_given },
        "outputFromScan": SimilarityJson::from(&reg.output_from_scan),
        "initialization": reg.init,
        "stages": reg.stages,
        "identityCoefficients": reg.coefficients,
        "registerSeconds": started.elapsed().as_secs_f64(),
    });
    Ok(Registered { registration: reg, report })
}

pub fn run(a: RegisterArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let out = prepare_out(&a.out, a.force)?;
    // Inputs are all read and checked before the (long) registration starts.
    let albedo = match &a.albedo {
        Some(p) => Some(read_texture(p)?),
        None => None,
    };
    if a.options.texture_size < 16 || a.options.texture_size > 8192 {
        bail!("--texture-size {}: expected 16 to 8192", a.options.texture_size);
    }
    let template = t.load()?;
    let Registered { registration: reg, mut report } = register_scan(&template, &a.scan, a.landmarks.as_deref(), &a.options)?;
    let dir = out.path();
    let mut neutral = template.neutral.clone();
    neutral.positions = reg.positions.clone();
    write_mesh(&neutral, &dir.join("neutral.obj"))?;
    let mut files = vec!["neutral.obj".to_owned()];
    if let (Some(tex), Some(path)) = (&albedo, &a.albedo) {
        let bar = crate::progress::Bar::default();
        let (tiles, albedo_report) = transfer_albedo(&template, &reg, tex, a.options.texture_size, &bar)
            .with_context(|| format!("{}: albedo transfer", path.display()))?;
        for tile in &tiles {
            write_png(&dir.join(format!("albedo.{}.png", tile.udim)), &tile.albedo, PngOptions::SRGB8)?;
            write_png(&dir.join(format!("albedo_mask.{}.png", tile.udim)), &tile.mask, PngOptions::LINEAR16.with_compression(PngCompression::Fast))?;
            files.push(format!("albedo.{}.png", tile.udim));
            files.push(format!("albedo_mask.{}.png", tile.udim));
        }
        // albedo.png: the face tile (1001), the file `generate --albedo` takes.
        write_png(&dir.join("albedo.png"), &tiles[0].albedo, PngOptions::SRGB8)?;
        files.push("albedo.png".into());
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
        "registered {} → {} ({}; up {}; scan distance mean {:.3} mm, p95 {:.3} mm; {:.1} s)",
        a.scan.display(),
        dest.display(),
        reg.units.name(),
        reg.up_axis,
        last.map(|s| s.mean_mm).unwrap_or(f64::NAN),
        last.map(|s| s.p95_mm).unwrap_or(f64::NAN),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// A temporary sibling of the output folder, moved into place only when everything is
/// written: a failure leaves no partial output.
struct Out {
    dest: PathBuf,
    tmp: tempfile::TempDir,
}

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
    let parent = match dest.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).with_context(|| format!("{}: cannot create {}", dest.display(), parent.display()))?;
    let tmp = tempfile::Builder::new().prefix(".facerig-register-").tempdir_in(&parent).with_context(|| format!("{}: cannot write in {}", dest.display(), parent.display()))?;
    Ok(Out { dest: dest.to_owned(), tmp })
}

impl Out {
    fn path(&self) -> &Path {
        self.tmp.path()
    }

    fn commit(self) -> Result<PathBuf> {
        let tmp = self.tmp.keep();
        if self.dest.exists() {
            std::fs::remove_dir_all(&self.dest).with_context(|| format!("{}: cannot replace it", self.dest.display()))?;
        }
        if let Err(e) = std::fs::rename(&tmp, &self.dest) {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e).with_context(|| format!("{}: cannot move the output into place", self.dest.display()));
        }
        Ok(self.dest)
    }
}
