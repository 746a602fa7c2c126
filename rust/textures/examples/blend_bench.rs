//! Run-time blend benchmark (docs/dynamic-textures.md): the template's 55 blendshapes'
//! real influence maps at each resolution given, random neutral/compress/stretch maps
//! (albedo RGB in `f32`; specular and displacement random half floats, as a rig's half EXR
//! files hold, so the blender holds them as halves the way it does a rig's). Per resolution it prints one JSON line with the
//! shapes' names, each shape's bounding box (rows, columns), which `scripts/bench_blend.py`
//! gives the NumPy version of the same equation so both do the same work, and the
//! influence's layout ([`Blender::layout`]); then, for each line `fresh W,W,…` (a blend
//! into fresh memory, [`Blender::blend`]) or `reuse W,W,…` (into one output kept for the
//! whole run, [`Blender::blend_into`]) on stdin, it blends once at those weights and
//! prints the milliseconds, and `next` moves on to the next resolution. The script alternates Rust and NumPy runs, so both see the
//! same machine load (this machine is shared and noisy).
//!
//! .venv/bin/python scripts/bench_blend.py 1024 4096

use facerig_core::template::{LoadOptions, Template};
use facerig_core::Silent;
use facerig_textures::dynamic::{normalized_influence, BlendMap, Blender, FaceRegion, ShapeInfluence, Units};
use facerig_textures::Texture;
use std::io::{BufRead, Write};
use std::time::Instant;

fn main() {
    let resolutions: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().expect("a resolution")).collect();
    let template = Template::load(&LoadOptions::default(), &Silent).expect("template");
    for res in resolutions {
        let t0 = Instant::now();
        let region = FaceRegion::new(&template, res);
        let neutral = &template.neutral.positions;
        let lengths = region.rings.mean_lengths(neutral);
        let zero = Texture::filled(res, res, 2, 0.0);
        let shapes: Vec<ShapeInfluence> = template
            .blendshapes
            .iter()
            .map(|b| {
                let mut p = neutral.clone();
                b.add_to(&mut p, 1.0);
                // Reference 0 → divided by the floor: the influence's support is what
                // matters for the timing.
                ShapeInfluence::new(&b.name, &normalized_influence(&region.influence(&lengths, &p, Units::Relative), &zero, 0.05, 1.5))
            })
            .collect();
        let mut seed = 1u64;
        // Values in [0, 1): any f32, or multiples of 2^-11 (every one a half float).
        let mut rnd = |ch: usize, half: bool| {
            Texture::from_data(res, res, ch, (0..res * res * ch).map(|_| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let bits = if half { 11 } else { 24 };
                (seed >> (64 - bits)) as f32 / (1u64 << bits) as f32
            }).collect())
        };
        let maps: Vec<BlendMap> = [(3, false), (1, true), (1, true)].iter().map(|&(ch, h)| BlendMap::new(rnd(ch, h), &rnd(ch, h), &rnd(ch, h))).collect();
        let extents: Vec<[usize; 4]> = shapes.iter().map(|s| [s.row0, s.row0 + s.rows, s.col0, s.col0 + s.cols]).collect();
        let blender = Blender::new(maps, shapes);
        let setup_s = t0.elapsed().as_secs_f64();
        let line = serde_json::json!({
            "resolution": res,
            "shapes": blender.names().len(),
            "names": blender.names(),
            "threads": rayon::current_num_threads(),
            "setup_s": setup_s,
            "extents": extents,
            "layout": blender.layout(),
        });
        println!("{line}");
        std::io::stdout().flush().unwrap();
        let mut kept = blender.output();
        for command in std::io::stdin().lock().lines() {
            let command = command.expect("stdin");
            let Some((how, weights)) = command.trim().split_once(' ') else { break };
            let weights: Vec<f32> = weights.split(',').map(|w| w.parse().expect("a weight")).collect();
            let t = Instant::now();
            // A fresh output is freed after the clock stops, as NumPy's is.
            let fresh = match how {
                "fresh" => Some(blender.blend(&weights)),
                "reuse" => {
                    blender.blend_into(&weights, &mut kept);
                    None
                }
                _ => panic!("unknown command {how:?}"),
            };
            let ms = t.elapsed().as_secs_f64() * 1e3;
            std::hint::black_box((fresh, kept.maps()));
            println!("{ms}");
            std::io::stdout().flush().unwrap();
        }
    }
}
