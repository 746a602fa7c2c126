//! `facerig-usd mesh info`.

use super::TemplateArgs;
use anyhow::Result;
use clap::Subcommand;
use facerig_core::mesh::{read_mesh, Mesh};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum MeshCommand {
    /// Counts, bounds, a units guess, and whether the mesh is in the template's topology
    /// (with the first mismatch). Exits non-zero if the file cannot be read.
    Info {
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// A head is about 30 cm tall: pick the unit that makes the largest extent closest.
pub fn guess_units(mesh: &Mesh) -> Option<(&'static str, f32)> {
    let extent = mesh.bounds()?.size().max_element();
    if extent <= 0.0 {
        return None;
    }
    let units = [("metres", 0.3f32), ("centimetres", 30.0), ("millimetres", 300.0)];
    let best = units
        .iter()
        .min_by(|a, b| (extent / a.1).log10().abs().total_cmp(&(extent / b.1).log10().abs()))
        .unwrap();
    Some((best.0, extent))
}

pub fn run(cmd: MeshCommand, t: &TemplateArgs) -> Result<()> {
    let MeshCommand::Info { file, json } = cmd;
    let mesh = read_mesh(&file)?;
    let topology = match t.load() {
        Ok(template) => match mesh.topology_mismatch(&template.neutral) {
            None => serde_json::json!({ "template_topology": true }),
            Some(why) => serde_json::json!({ "template_topology": false, "first_mismatch": why }),
        },
        Err(e) => serde_json::json!({ "template_topology": null, "template_error": format!("{e}") }),
    };
    let bounds = mesh.bounds();
    let units = guess_units(&mesh);
    let doc = serde_json::json!({
        "file": file,
        "vertices": mesh.vertex_count(),
        "faces": mesh.face_count(),
        "texture_coordinates": mesh.uvs.len(),
        "normals": mesh.normals.len(),
        "vertex_colors": !mesh.colors.is_empty(),
        "max_corners": mesh.faces.max_corners(),
        "materials": mesh.materials.iter().map(|m| &m.name).collect::<Vec<_>>(),
        "groups": mesh.groups.iter().map(|m| &m.name).collect::<Vec<_>>(),
        "bounds": bounds.map(|b| [b.min.to_array(), b.max.to_array()]),
        "units_guess": units.map(|u| u.0),
        "largest_extent": units.map(|u| u.1),
        "topology": topology,
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!("file          {}", file.display());
    println!("vertices      {}", mesh.vertex_count());
    println!("faces         {} (up to {} corners)", mesh.face_count(), mesh.faces.max_corners());
    println!("uvs           {}", mesh.uvs.len());
    println!("normals       {}", mesh.normals.len());
    println!("colours       {}", if mesh.colors.is_empty() { "none" } else { "one per vertex (register uses them when no --albedo is given)" });
    if !mesh.materials.is_empty() {
        println!("materials     {}", mesh.materials.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(" "));
    }
    if !mesh.groups.is_empty() {
        println!("groups        {}", mesh.groups.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(" "));
    }
    if let Some(b) = bounds {
        println!("bounds        min {:?} max {:?}", b.min.to_array(), b.max.to_array());
    }
    if let Some((unit, extent)) = units {
        println!("units guess   {unit} (largest extent {extent:.3})");
    }
    match (topology["template_topology"].as_bool(), topology.get("first_mismatch")) {
        (Some(true), _) => println!("topology      ICT-FaceKit template"),
        (Some(false), Some(why)) => println!("topology      not the template's: {}", why.as_str().unwrap_or("")),
        _ => println!("topology      unknown ({})", topology["template_error"].as_str().unwrap_or("")),
    }
    Ok(())
}
