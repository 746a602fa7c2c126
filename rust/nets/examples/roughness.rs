//! The learned shapes' roughness on given neutrals (registered real scans) against sampled
//! identities: per neutral, the mean over shapes of `mean |uniform Laplacian|` of the
//! shape's deltas on the face relative to the template shape's own (facerig_nets::smooth),
//! and the Mahalanobis distance of its identity input — with three inputs side by side:
//! the plain least-squares fit (the input before the MAP fit), the MAP fit unscaled, and
//! the networks' input (MAP, scaled back to the training range).
//!
//! cargo run --release --ignore-rust-version -p facerig-nets --example roughness -- \
//!     [--stage learned-compact] [--samples 10] [--truth DATASET --truth-subjects 10] \
//!     [--shapes jawOpen,mouthSmile_L,mouthPucker] [NEUTRAL.obj …]
//!
//! `--shapes` also prints the named shapes' own roughness (the networks' input), sampled
//! mean and per neutral: the mean over 53 shapes can hide one shape that crumples.
//!
//! `--truth` also measures the true personalized shapes of a synthetic database's first
//! subjects (its `truth/`), the roughness a learned shape would have if it were right.
use facerig_core::identity::sample_identity;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_nets::face::IdentityInput;
use facerig_nets::smooth::{mean_relative_roughness, UniformLaplacian};
use facerig_nets::{models_dir, Predictor, Stage};
use facerig_core::template::Blendshape;
use glam::Vec3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut stage, mut samples, mut files) = (Stage::Compact, 10u64, Vec::new());
    let (mut truth, mut truth_subjects): (Option<std::path::PathBuf>, usize) = (None, 10);
    let mut named: Vec<String> = Vec::new();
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
            "--truth" => truth = Some(args.next().ok_or("--truth DATASET")?.into()),
            "--truth-subjects" => truth_subjects = args.next().ok_or("--truth-subjects N")?.parse()?,
            "--shapes" => named = args.next().ok_or("--shapes A,B,…")?.split(',').map(str::to_string).collect(),
            f => files.push(std::path::PathBuf::from(f)),
        }
    }
    let t = Template::load(&LoadOptions::default(), &Silent)?;
    let predictor = Predictor::load(&t, &models_dir(None)?)?;
    let lap = UniformLaplacian::new(&t, predictor.space.vertices.clone());
    let named_idx: Vec<usize> = named
        .iter()
        .map(|n| t.blendshapes.iter().position(|b| &b.name == n).ok_or_else(|| format!("--shapes: no blendshape {n} in the template")))
        .collect::<Result<_, _>>()?;
    let ls = facerig_core::identity::IdentityFit::new(&t, predictor.space.vertices.clone(), 0.0);
    // [least squares, MAP, MAP scaled back to the training range (the networks' input)],
    // and the --shapes' own roughness with the networks' input.
    let measure = |neutral: &[Vec3]| -> Result<([(f64, f64); 3], Vec<f64>), Box<dyn std::error::Error>> {
        let input = predictor.identity_input(&t, neutral)?;
        let unscaled = |estimate: facerig_core::identity::IdentityEstimate| IdentityInput {
            coefficients: estimate.coefficients.clone(),
            shrink: 1.0,
            training_max: input.training_max,
            estimate,
        };
        let inputs = [unscaled(ls.fit(&t, neutral)?), unscaled(input.estimate.clone()), input.clone()];
        let mut out = [(0.0, 0.0); 3];
        let mut per_named = Vec::new();
        for (o, i) in out.iter_mut().zip(&inputs) {
            let shapes = predictor.predict_for(&t, i, stage)?;
            let norm = i.coefficients.iter().map(|c| (*c as f64).powi(2)).sum::<f64>().sqrt();
            let per_shape = lap.relative_roughness(&t, &shapes);
            *o = (mean_relative_roughness(&per_shape), norm);
            // The last input is the networks' own.
            per_named = named_idx.iter().map(|&k| per_shape[k].unwrap_or(f64::NAN)).collect();
        }
        Ok((out, per_named))
    };
    let show_named = |r: &[f64]| named.iter().zip(r).map(|(n, v)| format!("{n} {v:.3}")).collect::<Vec<_>>().join(", ");
    println!("stage {}; per input: roughness × template (Mahalanobis of the input)", stage.method_name());
    let names = ["least squares", "MAP", "MAP, training range (used)"];
    let mut sampled = [0.0f64; 3];
    let mut sampled_named = vec![0.0f64; named.len()];
    for seed in 0..samples {
        let (_, mesh) = sample_identity(&t, 1000 + seed, 1.0);
        let (r, rn) = measure(&mesh.positions)?;
        println!("sampled identity seed {}: {}", 1000 + seed, r.iter().map(|(a, m)| format!("{a:.3} ({m:.1})")).collect::<Vec<_>>().join(", "));
        sampled.iter_mut().zip(&r).for_each(|(s, (a, _))| *s += a / samples.max(1) as f64);
        sampled_named.iter_mut().zip(&rn).for_each(|(s, a)| *s += a / samples.max(1) as f64);
    }
    for (n, s) in names.iter().zip(&sampled) {
        println!("sampled identities (mean of {samples}), {n}: {s:.3} × template");
    }
    if !named.is_empty() {
        println!("sampled identities (mean of {samples}), per shape: {}", show_named(&sampled_named));
    }
    if let Some(db) = &truth {
        let mut sum = 0.0;
        let mut sum_named = vec![0.0f64; named.len()];
        for k in 1..=truth_subjects {
            let path = db.join("truth").join(format!("S{k:04}")).join("blendshapes.safetensors");
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let st = safetensors::SafeTensors::deserialize(&bytes)?;
            let shapes: Vec<Blendshape> = t
                .blendshapes
                .iter()
                .map(|b| -> Result<Blendshape, Box<dyn std::error::Error>> {
                    let get = |n: String| st.tensor(&n).map(|x| x.data().to_vec());
                    Ok(Blendshape {
                        name: b.name.clone(),
                        // Little-endian u32 ids and f32 xyz, as facerig_synth::truth writes them.
                        indices: get(format!("{}.indices", b.name))?.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                        deltas: get(format!("{}.deltas", b.name))?
                            .chunks_exact(12)
                            .map(|c| Vec3::from_array(std::array::from_fn(|k| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]))))
                            .collect(),
                    })
                })
                .collect::<Result<_, _>>()?;
            let per_shape = lap.relative_roughness(&t, &shapes);
            sum += mean_relative_roughness(&per_shape) / truth_subjects as f64;
            sum_named.iter_mut().zip(&named_idx).for_each(|(s, &k)| *s += per_shape[k].unwrap_or(f64::NAN) / truth_subjects as f64);
        }
        println!("true shapes of {truth_subjects} subjects of {}: {sum:.3} × template", db.display());
        if !named.is_empty() {
            println!("true shapes of {truth_subjects} subjects, per shape: {}", show_named(&sum_named));
        }
    }
    for f in &files {
        let mesh = facerig_core::mesh::read_mesh(f)?;
        let (r, rn) = measure(&mesh.positions)?;
        for ((n, s), (a, m)) in names.iter().zip(&sampled).zip(&r) {
            println!("{}, {n}: {a:.3} × template, {:.2} × the sampled identities' (input Mahalanobis {m:.1})", f.display(), a / s);
        }
        if !named.is_empty() {
            let ratio: Vec<f64> = rn.iter().zip(&sampled_named).map(|(a, s)| a / s).collect();
            println!("{}, per shape: {}; × the sampled: {}", f.display(), show_named(&rn), show_named(&ratio));
        }
    }
    Ok(())
}
