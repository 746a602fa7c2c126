//! `facerig-usd template info`.

use super::TemplateArgs;
use anyhow::Result;
use clap::Subcommand;
use facerig_core::template::{Template, DELTA_THRESHOLD_CM};
use std::time::Instant;

#[derive(Subcommand)]
pub enum TemplateCommand {
    /// Counts and names of the template's vertices, faces, parts, blendshapes and
    /// identity modes, and what the delta cleaning removed.
    Info {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// List every blendshape with its moved-vertex count and largest delta.
        #[arg(long)]
        shapes: bool,
    },
}

pub fn run(cmd: TemplateCommand, args: &TemplateArgs) -> Result<()> {
    match cmd {
        TemplateCommand::Info { json, shapes } => {
            let t0 = Instant::now();
            let t = args.load()?;
            let seconds = t0.elapsed().as_secs_f64();
            if json {
                println!("{}", serde_json::to_string_pretty(&info_json(&t, seconds))?);
            } else {
                print_info(&t, seconds, shapes);
            }
            Ok(())
        }
    }
}

struct CleaningTotals {
    below: usize,
    below_max_cm: f32,
    outside: usize,
    outside_max_cm: f32,
    kept: usize,
}

fn totals(t: &Template) -> CleaningTotals {
    let c = &t.cleaning;
    CleaningTotals {
        below: c.iter().map(|s| s.below_threshold).sum(),
        below_max_cm: c.iter().map(|s| s.below_threshold_max_cm).fold(0.0, f32::max),
        outside: c.iter().map(|s| s.outside_part).sum(),
        outside_max_cm: c.iter().map(|s| s.outside_part_max_cm).fold(0.0, f32::max),
        kept: c.iter().map(|s| s.kept).sum(),
    }
}

fn info_json(t: &Template, seconds: f64) -> serde_json::Value {
    let c = totals(t);
    serde_json::json!({
        "template_id": t.id(),
        "source": t.source,
        "digest": t.digest,
        "loaded_from": t.origin,
        "cache_file": t.cache_file,
        "load_seconds": seconds,
        "vertices": t.vertex_count(),
        "faces": t.neutral.face_count(),
        "texture_coordinates": t.neutral.uvs.len(),
        "parts": t.parts.iter().map(|p| serde_json::json!({
            "name": p.name, "vertices": [p.vertices.start, p.vertices.end - 1], "faces": [p.faces.start, p.faces.end - 1]
        })).collect::<Vec<_>>(),
        "blendshapes": t.blendshapes.iter().map(|b| serde_json::json!({
            "name": b.name, "vertices": b.indices.len(), "max_delta_cm": b.max_delta()
        })).collect::<Vec<_>>(),
        "identity_modes": t.identity_count,
        "landmarks": t.landmarks().len(),
        "vertex_sets": {
            "fitting": t.vertex_indices.idx_to_fitting_verts.len(),
            "rigid": t.vertex_indices.idx_to_rigid_verts.len(),
            "lap_rigid": t.vertex_indices.idx_to_lap_rigid_verts.len(),
            "rigid_landmarks": t.vertex_indices.idx_to_rigid_landmark_idx.len(),
        },
        "cleaning": {
            "threshold_cm": DELTA_THRESHOLD_CM,
            "kept_deltas": c.kept,
            "removed_below_threshold": c.below,
            "removed_below_threshold_max_cm": c.below_max_cm,
            "removed_outside_part": c.outside,
            "removed_outside_part_max_cm": c.outside_max_cm,
            "per_shape": t.cleaning,
        },
    })
}

fn print_info(t: &Template, seconds: f64, shapes: bool) {
    let c = totals(t);
    println!("template      {}", t.id());
    println!("source        {} ({:?})", t.source.path.display(), t.source.kind);
    println!("loaded from   {:?} in {seconds:.2} s", t.origin);
    if let Some(f) = &t.cache_file {
        println!("cache         {}", f.display());
    }
    println!("vertices      {}", t.vertex_count());
    println!("faces         {}", t.neutral.face_count());
    println!("uvs           {}", t.neutral.uvs.len());
    println!("parts         {}", t.parts.len());
    for p in &t.parts {
        println!(
            "  {:<20} vertices {:>5}–{:<5} faces {:>5}–{:<5}",
            p.name,
            p.vertices.start,
            p.vertices.end - 1,
            p.faces.start,
            p.faces.end - 1
        );
    }
    println!("blendshapes   {}", t.blendshapes.len());
    if shapes {
        for b in &t.blendshapes {
            println!("  {:<20} {:>6} vertices  max {:.4} cm", b.name, b.indices.len(), b.max_delta());
        }
    } else {
        println!("  {}", t.blendshape_names().join(" "));
    }
    println!("identity modes {}", t.identity_count);
    println!("landmarks     {}", t.landmarks().len());
    let vi = &t.vertex_indices;
    println!(
        "vertex sets   fitting {}, rigid {}, lap_rigid {}, rigid landmarks {}",
        vi.idx_to_fitting_verts.len(),
        vi.idx_to_rigid_verts.len(),
        vi.idx_to_lap_rigid_verts.len(),
        vi.idx_to_rigid_landmark_idx.len()
    );
    println!(
        "cleaning      kept {} deltas; removed {} below {DELTA_THRESHOLD_CM} cm (longest {:.2e} cm) and {} outside \
         the pupil shapes' eyeballs (longest {:.4} cm)",
        c.kept, c.below, c.below_max_cm, c.outside, c.outside_max_cm
    );
}
