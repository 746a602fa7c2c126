//! Prints the geometry-image round-trip table of docs/foundation.md: per-vertex
//! attributes through the face region's UV layout at several resolutions, errors in mm
//! over the face-region vertices (mean, 99th percentile, max).
//!
//! cargo run --release --ignore-rust-version -p facerig-core --example geometry_image_roundtrip

use facerig_core::geometry_image::{round_trip_errors, UvLayout};
use facerig_core::identity::sample_identity;
use facerig_core::{LoadOptions, Silent, Template};
use glam::Vec3;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let t = Template::load(&LoadOptions::default(), &Silent)?;
    let layout = UvLayout::face_region(&t);
    let jaw = t.blendshape("jawOpen").ok_or("no jawOpen")?.dense(t.vertex_count());
    let (_, subject) = sample_identity(&t, 7, 1.0);
    let identity_offset: Vec<Vec3> = subject.positions.iter().zip(&t.neutral.positions).map(|(a, b)| *a - *b).collect();
    let attributes: [(&str, &[Vec3]); 3] = [
        ("neutral positions", &t.neutral.positions),
        ("jawOpen delta", &jaw),
        ("identity offset (seed 7)", &identity_offset),
    ];
    println!("face region: {} vertices, {} triangles", layout.vertices().len(), layout.triangle_count());
    println!("| attribute | R | mean (mm) | p99 (mm) | max (mm) | rasterize + sample (ms) |");
    println!("|---|---|---|---|---|---|");
    for (name, values) in attributes {
        for r in [128, 256, 512, 1024] {
            let t0 = Instant::now();
            let mut e = round_trip_errors(&layout, values, r);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            e.sort_by(f32::total_cmp);
            let mean = e.iter().sum::<f32>() / e.len() as f32;
            let p99 = e[e.len() * 99 / 100];
            let max = *e.last().unwrap();
            println!("| {name} | {r} | {:.4} | {:.3} | {:.3} | {ms:.1} |", mean * 10.0, p99 * 10.0, max * 10.0);
        }
    }
    Ok(())
}
