//! EBFR parameter sweep on synthetic subjects (docs/baselines.md): own FACS scans and
//! held-out combinations, eval protocol, mm.
#[path = "../tests/common/mod.rs"]
mod common;
use common::*;
use facerig_fit::ebfr::{fit_with, EbfrParams};
use facerig_fit::eval::{EvalSetup, Evaluator};
use facerig_fit::Transfer;
use glam::Vec3;
fn mean(ev: &Evaluator, scans: &[Vec<Vec3>]) -> f64 {
    scans.iter().map(|s| ev.measure(s).unwrap().error_mm).sum::<f64>() / scans.len() as f64
}
fn main() {
    let t = template();
    let expressions: Vec<Vec<usize>> = facs_expressions(t).into_iter().map(|(_, e)| e).collect();
    let held: Vec<Vec<usize>> = (0..12).map(|k| vec![expressions[k][0], expressions[(k * 7 + 3) % expressions.len()][0], expressions[(k * 5 + 11) % expressions.len()][0]]).collect();
    let setup = EvalSetup::from_template(t);
    let deltas: Vec<Vec<Vec3>> = t.blendshapes.iter().map(|b| b.dense(t.vertex_count())).collect();
    let half = vec![0.25, 0.15, 0.1, 0.05];
    let configs: Vec<(&str, EbfrParams)> = vec![
        ("default", EbfrParams::default()),
        ("b0.5 g0.05", EbfrParams { betas: vec![0.5, 0.3, 0.2, 0.1], gamma: 0.05, ..Default::default() }),
        ("b/2 g0.05", EbfrParams { betas: half.clone(), gamma: 0.05, ..Default::default() }),
        ("b/2 g0.1", EbfrParams { betas: half.clone(), gamma: 0.1, ..Default::default() }),
        ("b/2 g0.5", EbfrParams { betas: half.clone(), gamma: 0.5, ..Default::default() }),
        ("b/2 6it", EbfrParams { betas: vec![0.25, 0.15, 0.1, 0.05, 0.05, 0.05], gamma: 0.1, ..Default::default() }),
    ];
    let noise: f32 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(0.0);
    for seed in [21u64, 34] {
        let mut s = subject(t, seed, &expressions);
        {
            use rand::SeedableRng;
            use rand_distr::{Distribution, Normal};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
            let nd = Normal::new(0.0f32, noise.max(1e-12)).unwrap();
            for scan in &mut s.scans {
                for p in scan.iter_mut() {
                    *p += Vec3::new(nd.sample(&mut rng), nd.sample(&mut rng), nd.sample(&mut rng));
                }
            }
        }
        let h = subject(t, seed, &held);
        let st = Transfer::for_template(t, &s.neutral).unwrap();
        let dt = st.transfer_shapes(&t.blendshapes);
        let ev = |shapes: &Vec<Vec<Vec3>>| Evaluator::new(&s.neutral, shapes, &setup).unwrap();
        let e_t = Evaluator::new(&s.neutral, &t.blendshapes, &setup).unwrap();
        let e_dt = ev(&dt);
        let e_truth = ev(&s.truth);
        println!("seed {seed}: template facs {:.4} held {:.4} | dt facs {:.4} held {:.4} | truth facs {:.4} held {:.4}",
            mean(&e_t, &s.scans), mean(&e_t, &h.scans), mean(&e_dt, &s.scans), mean(&e_dt, &h.scans), mean(&e_truth, &s.scans), mean(&e_truth, &h.scans));
        for (name, p) in &configs {
            let t0 = std::time::Instant::now();
            let r = fit_with(&st, &deltas, &setup, &s.scans, &s.labels, p).unwrap();
            let e = ev(&r.blendshapes);
            let werr: f64 = r.weights.iter().zip(&s.true_weights).flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64)).sum::<f64>() / (r.weights.len() * 55) as f64;
            println!("  {name:10} facs {:.4} held {:.4}  fit {:.4}  |w - w_true| {:.4}  {:.1} s", mean(&e, &s.scans), mean(&e, &h.scans), r.report.iterations.last().unwrap().error_after_weights_mm, werr, t0.elapsed().as_secs_f64());
        }
    }
}
