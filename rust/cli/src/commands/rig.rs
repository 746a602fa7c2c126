//! `facerig-usd rig evaluate`: the Rust side of the USD checks. It builds the same rig
//! `generate` builds, in memory, from the same inputs, and evaluates blendshape weights
//! on it (points + Σ w offsets, per mesh, before skinning); tests compare the result
//! with what UsdSkel computes from the written file.

use super::generate::SubjectArgs;
use facerig_pipeline::subject::build_subject;
use super::TemplateArgs;
use anyhow::{Context, Result};
use clap::Subcommand;
use facerig_core::weights::OutOfRange;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum RigCommand {
    /// Evaluate blendshape weights on the in-memory rig and write the points as JSON.
    Evaluate {
        #[command(flatten)]
        subject: SubjectArgs,
        /// JSON: a list of weight vectors, each a list of one weight per blendshape
        /// (project order) or an object {shape name: weight}, by the template's names or
        /// Apple ARKit's (`browInnerUp` sets both `browInnerUp_L` and `_R`; docs/arkit.md).
        #[arg(long, value_name = "W.json")]
        weights: PathBuf,
        /// Output JSON: {"blendshapes": [...], "meshes": [{"name", "path", "points": [per weight vector: [[x, y, z], ...]]}]}.
        #[arg(long, value_name = "POINTS.json")]
        out: PathBuf,
        /// Clamp weights outside [-2, 2] to it instead of refusing them.
        #[arg(long)]
        clamp_weights: bool,
    },
}

pub fn run(cmd: RigCommand, t: &TemplateArgs) -> Result<()> {
    match cmd {
        RigCommand::Evaluate { subject, weights, out, clamp_weights } => {
            let bytes = std::fs::read(&weights).with_context(|| format!("{}: cannot read", weights.display()))?;
            let template = t.load()?;
            // Names and values checked before the rig is built (seconds of work).
            let names: Vec<String> = template.blendshape_names().iter().map(|n| n.to_string()).collect();
            let policy = if clamp_weights { OutOfRange::Clamp } else { OutOfRange::Refuse };
            let parse = |names: &[String]| {
                facerig_core::weights::parse_vectors(&bytes, &weights, names, policy, &|n, p| facerig_core::arkit::weights_by_name(n, p))
                    .map_err(anyhow::Error::msg)
            };
            let mut vectors = parse(&names)?;
            let subject = build_subject(&template, &subject.spec(), &crate::progress::Bar::default())?;
            let rig = &subject.rig;
            if rig.blendshape_names != names {
                vectors = parse(&rig.blendshape_names)?;
            }
            let names = &rig.blendshape_names;
            let evaluated: Vec<_> = vectors.iter().map(|w| rig.evaluate(w)).collect();
            let meshes: Vec<_> = rig
                .meshes
                .iter()
                .enumerate()
                .map(|(m, mesh)| {
                    let points: Vec<Vec<[f32; 3]>> = evaluated.iter().map(|e| e[m].iter().map(|p| p.to_array()).collect()).collect();
                    serde_json::json!({ "name": mesh.name, "path": format!("{}/{}", facerig_usd_writer::ROOT, mesh.name), "points": points })
                })
                .collect();
            let doc = serde_json::json!({ "blendshapes": names, "meshes": meshes });
            facerig_core::fsutil::write_atomically(&out, |w| {
                serde_json::to_writer(&mut *w, &doc)?;
                Ok(())
            })
            .with_context(|| format!("{}: cannot write", out.display()))?;
            println!("{}", out.display());
            Ok(())
        }
    }
}
