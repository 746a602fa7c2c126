//! `facerig-usd generate`: a neutral scan (or a sampled identity) in, a USD face rig out.
//! The flags become a [`GenerateSpec`] and the pipeline (`rust/pipeline`) runs it: the
//! same code as `batch` and Python's `facerig.generate`.
//!
//! Everything is written into a temporary folder beside `--out` and renamed into place
//! at the end, so a failure leaves no partial rig behind.

use super::register::RegistrationArgs;
use super::TemplateArgs;
use anyhow::Result;
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::Args;
use facerig_pipeline::spec::{parse_format, parse_iris, parse_shape_names, RegisterMode};
use facerig_pipeline::{prepare, Destination, GenerateSpec, Method, METHODS};
use facerig_usd_writer::{Format, ShapeNames};
use std::path::PathBuf;
use std::time::Instant;

/// `--blendshapes`: the pipeline's method registry, with each method's help.
fn method_parser() -> impl TypedValueParser<Value = Method> {
    PossibleValuesParser::new(METHODS.iter().map(|m| PossibleValue::new(m.name).help(m.help))).map(|s| Method::parse(&s).expect("a listed method"))
}

fn register_parser() -> impl TypedValueParser<Value = RegisterMode> {
    PossibleValuesParser::new(["auto", "off"]).map(|s| if s == "off" { RegisterMode::Off } else { RegisterMode::Auto })
}

/// Where the subject's neutral comes from and how its blendshapes are made.
#[derive(Args, Clone, Debug)]
pub struct SubjectArgs {
    /// Neutral scan (.obj, .ply or .stl). In the template's topology it is rigged as it is; any
    /// other mesh (a raw scan) is registered into it first (see --register and the
    /// registration options). Without it, a sampled identity of the template's PCA (see
    /// --seed) is the subject.
    #[arg(long, value_name = "NEUTRAL")]
    pub scan: Option<PathBuf>,
    /// A --scan not in the template's topology: register it automatically (auto) or
    /// refuse it (off).
    #[arg(long, default_value = "auto", value_parser = register_parser())]
    pub register: RegisterMode,
    /// Landmarks on a raw --scan, in its own units (iBUG 68 or 51 as JSON, menpo .ljson,
    /// .npy, .pts or an x y z table; see `register --help`), for its registration.
    #[arg(long, value_name = "LM.json|.ljson|.npy|.pts|.csv", requires = "scan")]
    pub landmarks: Option<PathBuf>,
    #[command(flatten)]
    pub registration: RegistrationArgs,
    /// Seed of the sampled identity used when no --scan is given [default: 7].
    #[arg(long, conflicts_with = "scan")]
    pub seed: Option<u64>,
    /// Spread of the sampled identity (1 = the model's own) [default: 1].
    #[arg(long, conflicts_with = "scan")]
    pub sigma: Option<f32>,
    /// How the blendshapes are made.
    #[arg(long, default_value = "learned-compact", value_parser = method_parser())]
    pub blendshapes: Method,
    /// Folder of the blendshape networks [default: $FACERIG_MODELS, then models/ of the
    /// repository].
    #[arg(long, value_name = "DIR")]
    pub models: Option<PathBuf>,
    /// Iris colour (the eye textures are generic): brown, hazel, green, blue or grey.
    #[arg(long, default_value = "brown", value_parser = parse_iris)]
    pub iris: facerig_assembly::Iris,
}

impl SubjectArgs {
    /// The spec of these flags (no textures, usdc).
    pub fn spec(&self) -> GenerateSpec {
        let r = &self.registration;
        GenerateSpec {
            scan: self.scan.clone(),
            landmarks: self.landmarks.clone(),
            register: self.register,
            seed: self.seed,
            sigma: self.sigma,
            blendshapes: self.blendshapes,
            models: self.models.clone(),
            iris: self.iris,
            units: r.units,
            scale: r.scale,
            up: r.up,
            front: r.front,
            detect_landmarks: r.detect_landmarks.into(),
            accept_implausible: r.accept_implausible,
            ..GenerateSpec::default()
        }
    }
}

#[derive(Args)]
pub struct GenerateArgs {
    #[command(flatten)]
    pub subject: SubjectArgs,
    /// Skin albedo (PNG, sRGB) for the face UV tile, or a pattern with <UDIM> naming the
    /// tiles 1001 (face) and 1002 (head and neck). Without it the skin is neutral grey.
    #[arg(long, value_name = "ALBEDO.png")]
    pub albedo: Option<PathBuf>,
    /// Output folder: rig.<format>, textures/, report.json. An existing folder is
    /// replaced only if it is empty or an earlier facerig-usd output.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// USD format of the rig file: usdc (binary, default), usda (text) or usdz (a
    /// package with the textures inside).
    #[arg(long, default_value = "usdc", value_parser = parse_format)]
    pub format: Format,
    /// Replace --out even if it holds something other than an earlier facerig-usd output.
    #[arg(long)]
    pub force: bool,
    /// A baked dynamic texture set (`facerig-usd textures bake`): the rig gets its
    /// neutral, compress and stretch maps (albedo, specular, displacement), influence maps
    /// of its own blendshapes, and the dynamic skin material. The set's neutral albedo is
    /// the face tile's albedo (an --albedo face tile must be the same file).
    #[arg(long, value_name = "DIR")]
    pub dynamic_textures: Option<PathBuf>,
    /// Make the dynamic texture set with the texture networks (models/texture_*.safetensors)
    /// from the --albedo face tile alone: expression maps for the template's FACS
    /// expressions on the rig's own blendshapes, then the same compress/stretch extraction
    /// and dynamic material as --dynamic-textures (docs/texture-nets.md).
    #[arg(long, conflicts_with = "dynamic_textures")]
    pub texture_networks: bool,
    /// Texels per side of the --texture-networks maps [default: the albedo's].
    #[arg(long, value_name = "N", requires = "texture_networks")]
    pub texture_res: Option<usize>,
    /// Names of the blendshapes in the file: ict (the template's 55) or arkit (Apple
    /// ARKit's 52, so iPhone / Live Link Face capture drives the rig directly: 49 one to
    /// one, browInnerUp and cheekPuff merged from their halves, the two pupil shapes kept;
    /// table in docs/arkit.md).
    #[arg(long, default_value = "ict", value_parser = parse_shape_names)]
    pub shape_names: ShapeNames,
}

impl GenerateArgs {
    pub fn spec(&self) -> GenerateSpec {
        GenerateSpec {
            albedo: self.albedo.clone(),
            format: self.format,
            dynamic_textures: self.dynamic_textures.clone(),
            texture_networks: self.texture_networks,
            texture_res: self.texture_res,
            shape_names: self.shape_names,
            ..self.subject.spec()
        }
    }
}

pub fn run(a: GenerateArgs, t: &TemplateArgs) -> Result<()> {
    // Cheap checks first: nothing is loaded before they pass.
    let mut prepared = prepare(&a.spec(), Some(Destination { force: a.force, ..Destination::new(&a.out) }))?;
    let t0 = Instant::now();
    let template = t.load()?;
    prepared.template_s = Some(t0.elapsed().as_secs_f64());
    let generated = prepared.run(&template, &crate::progress::Bar::default())?;
    println!("{}", generated.written.expect("written to --out").rig.display());
    Ok(())
}
