//! The learned shapes' roughness on given neutrals (registered real scans) against sampled
//! identities: per neutral, the mean over shapes of `mean |uniform Laplacian|` of the
//! shape's deltas on the face relative to the template shape's own (facerig_nets::smooth),
//! and the Mahalanobis distance of its identity input.
//!
//! cargo run --release --ignore-rust-version -p facerig-nets --example roughness -- \
//!     [--stage learned-compact] [--samples 10] [NEUTRAL.obj …]
use facerig_core::identity::sample_identity;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_nets::smooth::{mean_relative_roughness, UniformLaplacian};
use facerig_nets::{models_dir, Predictor, Stage};
use glam::Vec3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut stage, mut samples, mut files) = (Stage::Compact, 10u64, Vec::new());
    while let Some(a) = args.next() {
        match a.as_str() {
            "--stage" => {
                let name = args.next().ok_or("--stage NAME")?;
                stage = [Stage::Full, Stage::Estimation, Stage::SingleBranch, Stage::Compact]
                    .into_iter()
                    .find(|s| s.method_name() == name)
                    .ok_or_else(|| format!("unknown stage {name}"))?;
            }
            "--samples" => samples = args.next().ok_or("--samples N")?.parse()?,
            f => files.push(std::path::PathBuf::from(f)),
        }
    }
    let t = Template::load(&LoadOptions::default(), &Silent)?;
    let predictor = Predictor::load(&t, &models_dir(None)?)?;
    let lap = UniformLaplacian::new(&t, predictor.space.vertices.clone());
    let measure = |neutral: &[Vec3]| -> Result<(f64, f64), Box<dyn std::error::Error>> {
        let input = predictor.identity_input(&t, neutral)?;
        let shapes = predictor.predict_for(&t, &input, stage)?;
        Ok((mean_relative_roughness(&lap.relative_roughness(&t, &shapes)), input.estimate.mahalanobis))
    };
    println!("stage {}", stage.method_name());
    let mut sampled = Vec::new();
    for seed in 0..samples {
        let (_, mesh) = sample_identity(&t, 1000 + seed, 1.0);
        let (r, m) = measure(&mesh.positions)?;
        println!("sampled identity seed {}: roughness {r:.3} × template, Mahalanobis {m:.1}", 1000 + seed);
        sampled.push(r);
    }
    let base = sampled.iter().sum::<f64>() / sampled.len().max(1) as f64;
    println!("sampled identities (mean of {}): {base:.3} × template", sampled.len());
    for f in &files {
        let mesh = facerig_core::mesh::read_mesh(f)?;
        let (r, m) = measure(&mesh.positions)?;
        println!("{}: roughness {r:.3} × template ({:.2} × the sampled identities'), Mahalanobis {m:.1}", f.display(), r / base);
    }
    Ok(())
}
