//! `facerig-usd rig evaluate`: the Rust side of the USD checks. It builds the same rig
//! `generate` builds, in memory, from the same inputs, and evaluates blendshape weights
//! on it (points + Σ w offsets, per mesh, before skinning); tests compare the result
//! with what UsdSkel computes from the written file.

use super::generate::{build_subject, SubjectArgs};
use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum RigCommand {
    /// Evaluate blendshape weights on the in-memory rig and write the points as JSON.
    Evaluate {
        #[command(flatten)]
        subject: SubjectArgs,
        /// JSON: a list of weight vectors, each a list of one weight per blendshape
        /// (project order) or an object {shape name: weight}.
        #[arg(long, value_name = "W.json")]
        weights: PathBuf,
        /// Output JSON: {"blendshapes": [...], "meshes": [{"name", "path", "points": [per weight vector: [[x, y, z], ...]]}]}.
        #[arg(long, value_name = "POINTS.json")]
        out: PathBuf,
    },
}

pub fn run(cmd: RigCommand, t: &TemplateArgs) -> Result<()> {
    match cmd {
        RigCommand::Evaluate { subject, weights, out } => {
            let text = std::fs::read_to_string(&weights).with_context(|| format!("{}: cannot read", weights.display()))?;
            let doc: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", weights.display()))?;
            let template = t.load()?;
            let subject = build_subject(&template, &subject)?;
            let rig = &subject.rig;
            let names = &rig.blendshape_names;
            let Some(list) = doc.as_array() else { bail!("{}: expected a list of weight vectors", weights.display()) };
            let mut vectors = Vec::new();
            for (k, item) in list.iter().enumerate() {
                let place = || format!("{}: weight vector {k}", weights.display());
                let w: Vec<f32> = match item {
                    serde_json::Value::Array(a) => {
                        if a.len() != names.len() {
                            bail!("{}: {} weights, the rig has {} blendshapes", place(), a.len(), names.len());
                        }
                        a.iter().map(|v| v.as_f64().map(|x| x as f32)).collect::<Option<_>>().with_context(|| format!("{}: not a number", place()))?
                    }
                    serde_json::Value::Object(o) => {
                        let mut w = vec![0.0; names.len()];
                        for (name, v) in o {
                            let i = names.iter().position(|n| n == name).with_context(|| format!("{}: no blendshape {name}", place()))?;
                            w[i] = v.as_f64().with_context(|| format!("{}: {name} is not a number", place()))? as f32;
                        }
                        w
                    }
                    _ => bail!("{}: expected a list or an object", place()),
                };
                vectors.push(w);
            }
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
