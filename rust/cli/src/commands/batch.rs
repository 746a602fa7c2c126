//! `facerig-usd batch`: many rigs from a manifest (JSON Lines: `id`, `scan`, optional
//! `albedo`, `landmarks` and any `generate` option), each written atomically to
//! DIR/<id>/, with DIR/summary.json and summary.csv (docs/batch.md). The work is the
//! pipeline's (`facerig_pipeline::batch`), shared with `python -m facerig.batch`.

use super::TemplateArgs;
use anyhow::{bail, Result};
use clap::Args;
use facerig_core::Progress;
use facerig_pipeline::batch::{self, Row, Shard, Status};
use std::path::PathBuf;

/// Subjects run at once by default. Measured on the 2-core machine (docs/batch.md): two
/// subjects at a time over the shared template keep both cores busy through the stages
/// that run on one thread (assembly's serial parts, the USD write), where one subject at
/// a time with rayon inside leaves a core idle.
pub const DEFAULT_JOBS: usize = 2;

#[derive(Args)]
pub struct BatchArgs {
    /// The manifest: one JSON object a line, {"id": "S01", "scan": "S01.obj", …}; relative
    /// paths are relative to its folder.
    #[arg(value_name = "MANIFEST.jsonl", required_unless_present = "merge")]
    pub manifest: Option<PathBuf>,
    /// The batch folder: DIR/<id>/ per subject, DIR/summary.json and summary.csv.
    #[arg(long, value_name = "DIR", required_unless_present = "merge")]
    pub out: Option<PathBuf>,
    /// Subjects generated at once (they share one loaded template) [default: 2, see
    /// docs/batch.md].
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Run only the K-th of N contiguous slices of the manifest (a render-farm task);
    /// writes DIR/summary.shard-K-of-N.json. Join the shards with --merge DIR.
    #[arg(long, value_name = "K/N", value_parser = Shard::parse)]
    pub shard: Option<Shard>,
    /// Join DIR's shard summaries into DIR/summary.json and summary.csv.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["manifest", "out", "jobs", "shard"])]
    pub merge: Option<PathBuf>,
}

pub fn run(a: BatchArgs, t: &TemplateArgs) -> Result<()> {
    if let Some(dir) = &a.merge {
        let s = batch::merge(dir)?;
        return finish(&s, &dir.join(batch::SUMMARY_JSON));
    }
    let (manifest_path, out) = (a.manifest.expect("clap: required"), a.out.expect("clap: required"));
    let jobs = a.jobs.unwrap_or(DEFAULT_JOBS);
    if jobs == 0 {
        bail!("--jobs 0: at least one subject at a time");
    }
    // The whole manifest is checked before the template is loaded or anything written.
    let manifest = batch::read_manifest(&manifest_path)?;
    let template = t.load()?;
    let n = match a.shard {
        Some(s) => s.range(manifest.entries.len()).len(),
        None => manifest.entries.len(),
    };
    let bar = crate::progress::Bar::default();
    bar.start("subjects", n as u64);
    let on_done = |r: &Row| {
        let line = match r.status {
            Status::Failed => format!("{}: failed: {}", r.id, r.error.as_deref().unwrap_or("")),
            Status::Skipped => format!("{}: up to date, skipped", r.id),
            Status::Ok => format!("{}: ok ({:.1} s)", r.id, r.seconds),
        };
        bar.println(&line);
        bar.advance(1);
    };
    let summary = batch::run(&template, &manifest, &out, jobs, a.shard, &on_done)?;
    bar.finish();
    let name = a.shard.map(|s| s.summary_name()).unwrap_or_else(|| batch::SUMMARY_JSON.to_owned());
    finish(&summary, &out.join(name))
}

/// Prints the summary's path; fails (non-zero exit) when any subject failed.
fn finish(s: &batch::Summary, path: &std::path::Path) -> Result<()> {
    eprintln!("{} ok, {} skipped, {} failed in {:.1} s", s.ok, s.skipped, s.failed, s.wall_seconds);
    println!("{}", path.display());
    if s.failed > 0 {
        let ids: Vec<&str> = s.subjects.iter().filter(|r| r.status == Status::Failed).map(|r| r.id.as_str()).collect();
        bail!("{} of {} subjects failed ({}): see {}", s.failed, s.subjects.len(), ids.join(", "), path.display());
    }
    Ok(())
}
