//! `facerig-usd synth`: the synthetic capture database.

use super::TemplateArgs;
use anyhow::Result;
use clap::Args;
use facerig_synth::skin::TextureOptions;
use facerig_synth::{generate, SynthOptions};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct SynthArgs {
    /// Number of subjects (the paper's database has 178: 137 train / 41 test).
    #[arg(long, default_value_t = 178)]
    subjects: usize,
    /// Draws the subjects, their idiosyncrasies, performances and noise. The population
    /// (how identity shapes personalization) is fixed and versioned with the code.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Performance expressions per subject (for tracking evaluation).
    #[arg(long, default_value_t = 20)]
    performances: usize,
    /// Output folder (written to a temporary folder beside it, then renamed).
    #[arg(long, value_name = "DATASET")]
    out: PathBuf,
    /// Replace an existing folder at --out.
    #[arg(long)]
    force: bool,
    /// Also make skin textures per subject (neutral albedo, specular, displacement on
    /// tiles 1001 and 1002; per FACS expression on 1001) at --texture-res. Off by
    /// default: 178 subjects take ~30 s without textures, minutes with them.
    #[arg(long)]
    textures: bool,
    /// Texels per side of each texture tile (implies --textures) [default: 1024; 512 for
    /// quick sets].
    #[arg(long, value_name = "N")]
    texture_res: Option<usize>,
    /// With textures, skip the per-subject contact sheet (textures/contact_sheet.png).
    #[arg(long)]
    no_contact_sheet: bool,
}

pub fn run(a: SynthArgs, t: &TemplateArgs) -> Result<()> {
    let template = t.load()?;
    let textures = (a.textures || a.texture_res.is_some()).then(|| TextureOptions {
        resolution: a.texture_res.unwrap_or(TextureOptions::default().resolution),
        contact_sheet: !a.no_contact_sheet,
    });
    let options = SynthOptions { subjects: a.subjects, seed: a.seed, performances: a.performances, force: a.force, textures };
    let t0 = Instant::now();
    let meta = generate(&template, &options, &a.out, &crate::progress::Bar::default())?;
    let scans: usize = meta.subjects.iter().map(|s| 1 + meta.expression_set(&s.set).len() + meta.performances_per_subject).sum();
    match &meta.textures {
        Some(t) => {
            let maps: usize = meta.subjects.iter().map(|s| t.maps.len() * (t.neutral_tiles.len() + t.expression_tiles.len() * meta.expression_set(&s.set).len())).sum();
            eprintln!("{} subjects, {scans} scans, {maps} texture maps at {} in {:.1} s", meta.subjects.len(), t.resolution, t0.elapsed().as_secs_f64());
        }
        None => eprintln!("{} subjects, {scans} scans in {:.1} s", meta.subjects.len(), t0.elapsed().as_secs_f64()),
    }
    println!("{}", a.out.display());
    Ok(())
}
