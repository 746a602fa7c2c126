//! `facerig-usd synth`: the synthetic capture database.

use super::TemplateArgs;
use anyhow::Result;
use clap::Args;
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
}

pub fn run(a: SynthArgs, t: &TemplateArgs) -> Result<()> {
    let template = t.load()?;
    let options = SynthOptions { subjects: a.subjects, seed: a.seed, performances: a.performances, force: a.force, ..Default::default() };
    let t0 = Instant::now();
    let meta = generate(&template, &options, &a.out, &crate::progress::Bar::default())?;
    let scans: usize = meta.subjects.iter().map(|s| 1 + meta.expression_set(&s.set).len() + meta.performances_per_subject).sum();
    eprintln!("{} subjects, {scans} scans in {:.1} s", meta.subjects.len(), t0.elapsed().as_secs_f64());
    println!("{}", a.out.display());
    Ok(())
}
