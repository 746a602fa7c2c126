//! `facerig-usd sample`: a random identity's neutral.

use super::TemplateArgs;
use anyhow::{Context, Result};
use clap::Args;
use facerig_core::identity::sample_identity;
use facerig_core::mesh::write_mesh;
use std::path::PathBuf;

#[derive(Args)]
pub struct SampleArgs {
    /// Random seed: the same seed gives the same face, byte for byte.
    #[arg(long)]
    seed: u64,
    /// Standard deviation of the identity coefficients (1 = the model's own spread).
    #[arg(long, default_value_t = 1.0)]
    sigma: f32,
    /// Output mesh (.obj, with the template's UVs; or .ply, binary).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Also write the identity coefficients as JSON.
    #[arg(long, value_name = "FILE")]
    coefficients: Option<PathBuf>,
}

pub fn run(a: SampleArgs, t: &TemplateArgs) -> Result<()> {
    anyhow::ensure!(a.sigma.is_finite() && a.sigma >= 0.0, "--sigma must be a finite number ≥ 0, got {}", a.sigma);
    let template = t.load()?;
    let (coefficients, mut mesh) = sample_identity(&template, a.seed, a.sigma);
    // The template's .mtl is not copied next to the output, so do not point at it.
    mesh.material_library = None;
    write_mesh(&mesh, &a.out)?;
    if let Some(path) = &a.coefficients {
        let doc = serde_json::json!({ "seed": a.seed, "sigma": a.sigma, "template": template.id(), "coefficients": coefficients });
        std::fs::write(path, serde_json::to_string_pretty(&doc)?).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    println!("{}", a.out.display());
    Ok(())
}
