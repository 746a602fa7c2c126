//! `facerig-usd dataset check|stats`.

use super::TemplateArgs;
use anyhow::{bail, Result};
use clap::Subcommand;
use facerig_core::dataset::{check_with, Dataset};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Check a capture database: every scan present, in template topology, finite;
    /// labels and expression sets consistent; when it declares textures, every map
    /// present, decodable, finite and in its range. Lists every problem; exits non-zero
    /// if any.
    Check {
        dataset: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Measure a synthetic database's personalization from its truth/: size relative to
    /// each template shape, and the share the identity predicts (docs/synth.md).
    Stats {
        dataset: PathBuf,
        /// Subjects to measure (the first N).
        #[arg(long, default_value_t = 60)]
        subjects: usize,
        /// Idiosyncratic draws per subject for E[P | identity].
        #[arg(long, default_value_t = 16)]
        draws: usize,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: DatasetCommand, t: &TemplateArgs) -> Result<()> {
    match cmd {
        DatasetCommand::Check { dataset, json } => {
            let ds = Dataset::open(&dataset)?;
            let validate = |path: &std::path::Path, range: [f32; 2]| {
                facerig_textures::io::check_texture_file(path, Some((range[0], range[1]))).map(|_| ()).map_err(|e| e.to_string())
            };
            let report = check_with(&ds, &crate::progress::Bar::default(), Some(&validate));
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else if ds.textures().is_some() {
                println!(
                    "{}: {} subjects, {} scans, {} textures, {} problems",
                    dataset.display(),
                    report.subjects,
                    report.scans,
                    report.textures,
                    report.problems.len()
                );
            } else {
                println!("{}: {} subjects, {} scans, {} problems", dataset.display(), report.subjects, report.scans, report.problems.len());
                for p in &report.problems {
                    println!("  {p}");
                }
            }
            if !report.ok() {
                bail!("{}: {} problems", dataset.display(), report.problems.len());
            }
            Ok(())
        }
        DatasetCommand::Stats { dataset, subjects, draws, json } => {
            let template = t.load()?;
            let ds = Dataset::open(&dataset)?;
            let truth = facerig_synth::truth::Truth::open(&dataset)?;
            let mut data = Vec::new();
            for s in ds.subjects().iter().take(subjects) {
                let st = truth.subject(&s.id)?;
                data.push((st.meta.identity, st.blendshapes));
            }
            let pop = facerig_synth::Population::new(&template);
            let stats = facerig_synth::stats::measure(&pop, &template, &data, draws);
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
            } else {
                println!("subjects measured         {}", stats.subjects);
                println!("predictable from identity {:.1} %", 100.0 * stats.predictable);
                println!(
                    "personalization / shape RMS  min {:.1} %  median {:.1} %  max {:.1} %",
                    100.0 * stats.relative_rms_min,
                    100.0 * stats.relative_rms_median,
                    100.0 * stats.relative_rms_max
                );
                for s in &stats.shapes {
                    println!("  {:<18} {:>5.1} %  predictable {:>5.1} %", s.name, 100.0 * s.relative_rms, 100.0 * s.predictable);
                }
            }
            Ok(())
        }
    }
}
