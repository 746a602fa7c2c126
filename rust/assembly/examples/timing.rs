//! Assembly on fixed inputs, timed, with a digest of everything it outputs: how a speed-up
//! of the assembly code is shown to be exact (docs/performance.md). The inputs are what
//! `generate` hands to assembly (a sampled identity's neutral and the compact network's
//! shapes for it), saved once, so the code before and after a change runs on the same
//! bytes even while the networks or the pipeline change around it.
//!
//! cargo run --release --ignore-rust-version -p facerig-assembly --example timing -- dump FILE [--seed N]
//! cargo run --release --ignore-rust-version -p facerig-assembly --example timing -- run FILE
//!
//! `dump` writes the inputs of `generate --seed N` (default 7) to FILE (safetensors);
//! `run` assembles them as `generate` does (`assemble_and_check`, the template and its
//! assembly cache as `FACERIG_CACHE_DIR` has them) and prints the report's timings, how
//! the preparation was had, and an XXH3-64 digest of the assembled neutral, every shape's
//! indices and offsets (bits) and the report section but its timings.

use facerig_core::identity::sample_identity;
use facerig_core::template::Blendshape;
use facerig_core::{LoadOptions, Silent, Template};
use glam::Vec3;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::hash::Hasher;
use std::path::Path;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(cmd), Some(file)) = (args.first(), args.get(1)) else {
        eprintln!("usage: timing dump FILE [--seed N] | timing run FILE");
        std::process::exit(2);
    };
    let t0 = Instant::now();
    let template = Template::load(&LoadOptions::default(), &Silent).unwrap_or_else(|e| fail(&format!("template: {e}")));
    let template_s = t0.elapsed().as_secs_f64();
    match cmd.as_str() {
        "dump" => {
            let seed = match args.iter().position(|a| a == "--seed") {
                Some(k) => args.get(k + 1).and_then(|s| s.parse().ok()).unwrap_or_else(|| fail("--seed N: a whole number")),
                None => 7,
            };
            let neutral = sample_identity(&template, seed, 1.0).1.positions;
            let dir = facerig_nets::models_dir(None).unwrap_or_else(|e| fail(&format!("models: {e}")));
            let predictor = facerig_nets::Predictor::load(&template, &dir).unwrap_or_else(|e| fail(&format!("networks: {e}")));
            let shapes = predictor.predict(&template, &neutral, facerig_nets::Stage::Compact).unwrap_or_else(|e| fail(&format!("blendshapes: {e}")));
            dump(Path::new(file), &neutral, &shapes).unwrap_or_else(|e| fail(&format!("{file}: {e}")));
            println!("{file}: seed {seed}, {} vertices, {} shapes", neutral.len(), shapes.len());
        }
        "run" => {
            let (neutral, shapes) = load(Path::new(file)).unwrap_or_else(|e| fail(&format!("{file}: {e}")));
            let t0 = Instant::now();
            let a = facerig_assembly::assemble_and_check(&template, &neutral, &shapes).unwrap_or_else(|e| fail(&format!("assembly: {e}")));
            let assembly_s = t0.elapsed().as_secs_f64();
            let mut report = a.report.clone();
            let timings = report.as_object_mut().and_then(|r| r.remove("timings")).unwrap_or_default();
            let preparation = report.as_object_mut().and_then(|r| r.remove("preparation")).unwrap_or_default();
            let mut h = twox_hash::XxHash3_64::with_seed(0);
            h.write(bytemuck::cast_slice(&a.assembly.neutral.positions));
            for s in &a.assembly.shapes {
                h.write(s.name.as_bytes());
                h.write(bytemuck::cast_slice(&s.indices));
                h.write(bytemuck::cast_slice(&s.deltas));
            }
            let geometry = h.finish();
            let mut h = twox_hash::XxHash3_64::with_seed(0);
            h.write(serde_json::to_string(&report).unwrap_or_default().as_bytes());
            println!("template_s {template_s:.3} assembly_s {assembly_s:.3} preparation {preparation}");
            println!("timings {timings}");
            println!("digest geometry {geometry:016x} report {:016x} checks pass {}", h.finish(), report["checks"]["pass"]);
        }
        other => fail(&format!("{other}: not dump or run")),
    }
}

fn fail(msg: &str) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1);
}

fn dump(path: &Path, neutral: &[Vec3], shapes: &[Blendshape]) -> Result<(), String> {
    let mut tensors: Vec<(String, Dtype, Vec<usize>, &[u8])> = vec![("neutral".into(), Dtype::F32, vec![neutral.len(), 3], bytemuck::cast_slice(neutral))];
    for (k, s) in shapes.iter().enumerate() {
        tensors.push((format!("{k}.indices"), Dtype::U32, vec![s.indices.len()], bytemuck::cast_slice(&s.indices)));
        tensors.push((format!("{k}.deltas"), Dtype::F32, vec![s.deltas.len(), 3], bytemuck::cast_slice(&s.deltas)));
    }
    let views = tensors
        .iter()
        .map(|(n, dt, shape, data)| TensorView::new(*dt, shape.clone(), data).map(|t| (n.clone(), t)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let names: Vec<&str> = shapes.iter().map(|s| s.name.as_str()).collect();
    let meta = HashMap::from([("names".to_owned(), serde_json::to_string(&names).map_err(|e| e.to_string())?)]);
    let bytes = safetensors::serialize(views, &Some(meta)).map_err(|e| e.to_string())?;
    std::fs::write(path, bytes).map_err(|e| e.to_string())
}

fn load(path: &Path) -> Result<(Vec<Vec3>, Vec<Blendshape>), String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| e.to_string())?;
    let names: Vec<String> =
        serde_json::from_str(header.metadata().as_ref().and_then(|m| m.get("names")).ok_or("no shape names in the metadata")?).map_err(|e| e.to_string())?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| e.to_string())?;
    let f32s = |name: &str| -> Result<Vec<Vec3>, String> {
        let t = st.tensor(name).map_err(|e| format!("{name}: {e}"))?;
        if t.dtype() != Dtype::F32 || t.shape().len() != 2 || t.shape()[1] != 3 {
            return Err(format!("{name}: {:?} {:?}, expected n × 3 f32", t.dtype(), t.shape()));
        }
        Ok(bytemuck::pod_collect_to_vec(t.data()))
    };
    let neutral = f32s("neutral")?;
    let shapes = names
        .into_iter()
        .enumerate()
        .map(|(k, name)| {
            let t = st.tensor(&format!("{k}.indices")).map_err(|e| format!("{k}.indices: {e}"))?;
            if t.dtype() != Dtype::U32 {
                return Err(format!("{k}.indices: {:?}, expected u32", t.dtype()));
            }
            let indices: Vec<u32> = bytemuck::pod_collect_to_vec(t.data());
            let deltas = f32s(&format!("{k}.deltas"))?;
            if deltas.len() != indices.len() || indices.iter().any(|&i| i as usize >= neutral.len()) {
                return Err(format!("shape {name}: {} indices, {} deltas", indices.len(), deltas.len()));
            }
            Ok(Blendshape { name, indices, deltas })
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok((neutral, shapes))
}
