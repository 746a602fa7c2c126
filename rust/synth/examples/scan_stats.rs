//! Measures a synthetic database's scans against its truth (docs/synth.md): the
//! registration-noise RMS over the face, the rigid misalignment, the unwanted-activation
//! rate of the FACS scans and the mean active-shape count of the performances.
//!
//! cargo run --release --ignore-rust-version -p facerig-synth --example scan_stats -- data/synth [SUBJECTS]

use facerig_core::dataset::Dataset;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_synth::perform::expression;
use facerig_synth::truth::Truth;
use facerig_synth::Population;
use glam::{Quat, Vec3};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(args.next().ok_or("usage: scan_stats DATASET [SUBJECTS]")?);
    let limit: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(20);
    let template = Template::load(&LoadOptions::default(), &Silent)?;
    let pop = Population::new(&template);
    let ds = Dataset::open(&root)?;
    let truth = Truth::open(&root)?;
    let face = template.part("Face").unwrap().vertices.clone();
    let (mut sq, mut n) = (0.0f64, 0usize);
    let (mut max_deg, mut max_shift_mm) = (0.0f32, 0.0f32);
    let (mut unwanted, mut unlabelled, mut active, mut perfs) = (0usize, 0usize, 0usize, 0usize);
    for s in ds.subjects().iter().take(limit) {
        let t = truth.subject(&s.id)?;
        let subject = t.subject();
        let idx = &template.vertex_indices.idx_to_rigid_verts;
        let centre = idx.iter().map(|&i| t.neutral[i as usize]).sum::<Vec3>() / idx.len() as f32;
        let mut scans = Vec::new();
        for e in ds.facs_expressions(s) {
            scans.push((ds.facs_scan(s, &e.name)?, t.meta.facs[&e.name].clone(), Some(e.labels.clone())));
        }
        for p in ds.performance_names(s) {
            scans.push((ds.performance_scan(s, &p)?, t.meta.performance[&p].clone(), None));
        }
        for (points, st, labels) in scans {
            let r = Quat::from_array(st.rotation);
            let tr = Vec3::from_array(st.translation);
            max_deg = max_deg.max(r.to_axis_angle().1.to_degrees());
            max_shift_mm = max_shift_mm.max((tr - (centre - r * centre)).length() * 10.0);
            let clean = expression(&pop, &subject, &st.weights);
            for v in face.clone() {
                sq += (r.inverse() * (points[v as usize] - tr) - clean[v as usize]).length_squared() as f64;
                n += 1;
            }
            match labels {
                Some(l) => {
                    for (w, l) in st.weights.iter().zip(l) {
                        if l == 0 {
                            unlabelled += 1;
                            unwanted += (*w > 0.0) as usize;
                        }
                    }
                }
                None => {
                    perfs += 1;
                    active += st.weights.iter().filter(|w| **w > 0.0).count();
                }
            }
        }
    }
    println!("| measure | value |\n|---|---|");
    println!("| subjects measured | {} |", limit.min(ds.subjects().len()));
    println!("| registration noise RMS over the face (mm) | {:.4} |", (sq / n as f64).sqrt() * 10.0);
    println!("| largest rotation (deg) | {max_deg:.3} |");
    println!("| largest translation (mm) | {max_shift_mm:.3} |");
    println!("| unwanted activations per unlabelled shape (FACS) | {:.3} |", unwanted as f64 / unlabelled.max(1) as f64);
    println!("| active shapes per performance expression | {:.2} |", active as f64 / perfs.max(1) as f64);
    Ok(())
}
