//! `facerig-usd textures bake|blend|eval`: dynamic textures (docs/dynamic-textures.md).

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use super::textures_eval::subject_inputs;
use facerig_core::dataset::Dataset;
use facerig_core::rig::SkinMap;
use facerig_textures::dynamic::set::{write_map, DynamicSet, MANIFEST};
use facerig_textures::dynamic::{BakeOptions, Units};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Subcommand)]
pub enum TexturesCommand {
    /// Bake a subject's dynamic texture set from its expression scans and textures:
    /// compress and stretch maps (albedo, specular, displacement) by a per-texel softmax
    /// over the expressions' influence, the reference influence, and each expression's
    /// influence map. `generate --dynamic-textures DIR` puts the set into a rig.
    Bake(BakeArgs),
    /// Blend a rig's dynamic textures for one weight vector: writes albedo.1001.png,
    /// specular.1001.exr and displacement.1001.exr.
    Blend(BlendArgs),
    /// Measure dynamic against static textures on a synthetic database: for every
    /// subject of a split and FACS expression, maps blended from the true weights and
    /// the true blendshapes against the true expression maps (docs/dynamic-textures.md).
    Eval(super::textures_eval::EvalArgs),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum UnitsArg {
    /// Edge-length change over the neutral edge length (strain).
    Relative,
    /// Edge-length change in centimetres (the raw definition).
    Centimetres,
}

impl From<UnitsArg> for Units {
    fn from(u: UnitsArg) -> Units {
        match u {
            UnitsArg::Relative => Units::Relative,
            UnitsArg::Centimetres => Units::Centimetres,
        }
    }
}

#[derive(Args, Clone, Debug)]
pub struct BakeOptionArgs {
    /// What an influence value measures.
    #[arg(long, value_enum, default_value_t = UnitsArg::Relative)]
    pub units: UnitsArg,
    /// Softmax temperature, in --units (0.02 = 2 % strain). Lower: each texel takes the
    /// expressions that strain it most; higher: the mean expression.
    #[arg(long, default_value_t = BakeOptions::default().temperature)]
    pub temperature: f32,
    /// Smallest reference influence a blendshape's influence is divided by, in --units.
    #[arg(long, default_value_t = BakeOptions::default().reference_floor)]
    pub reference_floor: f32,
    /// Exponent p of the normalized blendshape influence min(1, I/R)^p (> 1: mild strain
    /// fades in less of the strongest expressions' wrinkles).
    #[arg(long, default_value_t = BakeOptions::default().exponent)]
    pub influence_exponent: f32,
}

impl BakeOptionArgs {
    fn options(&self) -> BakeOptions {
        BakeOptions { units: self.units.into(), temperature: self.temperature, reference_floor: self.reference_floor, exponent: self.influence_exponent, ..BakeOptions::default() }
    }
}

#[derive(Args)]
pub struct BakeArgs {
    /// Capture database with textures (see docs/textures-synth.md for the layout).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Subject id (e.g. S0001).
    #[arg(long)]
    pub subject: String,
    /// Output folder (created; an existing one must be empty or an earlier bake).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: BakeOptionArgs,
}

#[derive(Args)]
pub struct BlendArgs {
    /// A rig folder written by `generate --dynamic-textures` (reads textures/dynamic.json).
    #[arg(long)]
    pub rig: PathBuf,
    /// Weights: a JSON object {"jawOpen": 0.7, …} (others 0) or an array with one weight
    /// per blendshape of the rig, in its order.
    #[arg(long, value_name = "W.json")]
    pub weights: PathBuf,
    /// Output folder for the blended maps.
    #[arg(long)]
    pub out: PathBuf,
    /// Clamp weights outside [-2, 2] to it instead of refusing them.
    #[arg(long)]
    pub clamp_weights: bool,
}

pub fn run(cmd: TexturesCommand, t: &TemplateArgs) -> Result<()> {
    match cmd {
        TexturesCommand::Bake(a) => bake(a, t),
        TexturesCommand::Blend(a) => blend(a),
        TexturesCommand::Eval(a) => super::textures_eval::run(a, t),
    }
}

fn bake(a: BakeArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let ds = Dataset::open(&a.dataset)?;
    let subject = ds.subject(&a.subject).with_context(|| format!("{}: no subject {:?}", ds.display_root(), a.subject))?.clone();
    let (neutral_maps, expressions) = subject_inputs(&ds, &subject)?;
    let neutral = ds.neutral(&subject)?;
    let resolution = ds.textures().map(|m| m.resolution).unwrap_or(1024);
    let out = FolderOutput::prepare(&a.out)?;
    let template = t.load()?;
    let region = facerig_textures::dynamic::FaceRegion::new(&template, resolution);
    let mut manifest = facerig_textures::dynamic::bake(&region, &neutral, &neutral_maps, &expressions, a.options.options(), out.path(), &crate::progress::Bar::default())?;
    manifest.source = BTreeMap::from([
        ("dataset".to_owned(), ds.display_root()),
        ("subject".to_owned(), subject.id.clone()),
        ("template".to_owned(), template.digest.clone()),
    ]);
    DynamicSet { dir: out.path().to_owned(), manifest: manifest.clone() }.write_manifest()?;
    let dir = out.commit()?;
    let s = manifest.softmax.as_ref();
    eprintln!(
        "baked {} expressions at {r}×{r} in {:.1} s (softmax mean max weight compress {:.2}, stretch {:.2})",
        manifest.expressions.len(),
        started.elapsed().as_secs_f64(),
        s.map_or(0.0, |s| s.mean_max_weight[0]),
        s.map_or(0.0, |s| s.mean_max_weight[1]),
        r = manifest.resolution
    );
    println!("{}", dir.display());
    Ok(())
}

/// Reads a weights file: an object by name or an array in the rig's order.
pub fn read_weights(path: &Path, names: &[String]) -> Result<BTreeMap<String, f32>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the weights", path.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let number = |v: &serde_json::Value, at: &str| -> Result<f32> {
        let x = v.as_f64().with_context(|| format!("{}: {at}: not a number", path.display()))? as f32;
        if !x.is_finite() {
            bail!("{}: {at}: not finite", path.display());
        }
        Ok(x)
    };
    let mut out = BTreeMap::new();
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in &map {
                if !names.contains(k) {
                    bail!("{}: {k:?} is not a blendshape of the rig", path.display());
                }
                out.insert(k.clone(), number(v, k)?);
            }
        }
        serde_json::Value::Array(list) => {
            if list.len() != names.len() {
                bail!("{}: {} weights, the rig has {} blendshapes", path.display(), list.len(), names.len());
            }
            for (i, (v, n)) in list.iter().zip(names).enumerate() {
                out.insert(n.clone(), number(v, &format!("weight {i}"))?);
            }
        }
        _ => bail!("{}: expected an object of weights by name or an array", path.display()),
    }
    Ok(out)
}

fn blend(a: BlendArgs) -> Result<()> {
    let set = DynamicSet::open(&a.rig.join("textures")).with_context(|| format!("{}: not a rig with dynamic textures", a.rig.display()))?;
    let weights = read_weights(&a.weights, &set.manifest.blendshape_names)?;
    let t0 = Instant::now();
    let blender = set.blender()?;
    let load_s = t0.elapsed().as_secs_f64();
    let w: Vec<f32> = blender.names().iter().map(|n| weights.get(n).copied().unwrap_or(0.0)).collect();
    let t0 = Instant::now();
    let policy = if a.clamp_weights { facerig_core::weights::OutOfRange::Clamp } else { facerig_core::weights::OutOfRange::Refuse };
    let maps = blender.blend_checked(&w, policy, &a.weights.display().to_string()).map_err(anyhow::Error::msg)?;
    let blend_s = t0.elapsed().as_secs_f64();
    let out = FolderOutput::prepare(&a.out)?;
    for (kind, map) in SkinMap::ALL.iter().zip(&maps) {
        write_map(&out.path().join(facerig_textures::dynamic::set::map_file(*kind, None)), *kind, map)?;
    }
    let dir = out.commit()?;
    eprintln!("blended {} shapes at {r}×{r}: load {load_s:.2} s, blend {:.1} ms", blender.names().len(), blend_s * 1e3, r = set.manifest.resolution);
    println!("{}", dir.display());
    Ok(())
}

/// An output folder: an existing one is replaced only when empty or holding an earlier
/// output (a `dynamic.json`, or only maps this command writes); the writing itself is the
/// one output transaction, `fsutil::OutputDir` (built beside, swapped in).
pub struct FolderOutput {
    out: facerig_core::fsutil::OutputDir,
}

impl FolderOutput {
    pub fn prepare(dest: &Path) -> Result<FolderOutput> {
        if dest.exists() {
            if !dest.is_dir() {
                bail!("{}: --out exists and is not a folder", dest.display());
            }
            let ours = |e: &std::fs::DirEntry| {
                let n = e.file_name().to_string_lossy().into_owned();
                n == MANIFEST || n == "influence" || SkinMap::ALL.iter().any(|k| n.starts_with(k.name()))
            };
            let entries: Vec<_> = std::fs::read_dir(dest).with_context(|| format!("{}: cannot read", dest.display()))?.flatten().collect();
            if !entries.iter().all(ours) {
                bail!("{}: --out holds files that are not an earlier output; choose another folder or remove it", dest.display());
            }
        }
        let out = facerig_core::fsutil::OutputDir::create(dest, "textures").with_context(|| format!("{}: cannot prepare the output", dest.display()))?;
        Ok(FolderOutput { out })
    }

    /// The folder to fill.
    pub fn path(&self) -> &Path {
        self.out.path()
    }

    pub fn commit(self) -> Result<PathBuf> {
        let dest = self.out.dest().to_owned();
        self.out.commit().with_context(|| format!("{}: cannot move the output into place", dest.display()))
    }
}
