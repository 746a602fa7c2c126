//! Baseline benchmarks (docs/baselines.md):
//!
//! cargo bench --ignore-rust-version -p facerig-fit --bench fit
//!
//! - deformation transfer for one sampled subject: factor, all 55 shapes, both;
//! - EBFR for one subject on 10 synthetic FACS scans (4 outer iterations);
//! - the evaluation of one scan (alignment + 55-weight BVLS + errors), and the BVLS alone.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{facs_expressions, subject, template};
use criterion::{criterion_group, criterion_main, Criterion};
use facerig_fit::ebfr::{fit_with, EbfrParams};
use facerig_fit::eval::{EvalSetup, Evaluator};
use facerig_fit::solver::{solve_box_qp, BoxOptions};
use facerig_fit::Transfer;
use glam::Vec3;
use rayon::prelude::*;
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let t = template();
    let neutral = facerig_core::identity::sample_identity(t, 9, 1.0).1.positions;

    let mut g = c.benchmark_group("deformation_transfer");
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("factor (one subject)", |b| b.iter(|| Transfer::for_template(t, &neutral).unwrap()));
    let transfer = Transfer::for_template(t, &neutral).unwrap();
    g.bench_function("55 shapes (factored)", |b| b.iter(|| transfer.transfer_shapes(&t.blendshapes)));
    g.bench_function("factor + 55 shapes", |b| {
        b.iter(|| Transfer::for_template(t, &neutral).unwrap().transfer_shapes(&t.blendshapes))
    });
    g.finish();

    let all: Vec<Vec<usize>> = facs_expressions(t).into_iter().map(|(_, e)| e).collect();
    let ten: Vec<Vec<usize>> = all.iter().step_by(all.len() / 10).take(10).cloned().collect();
    let s = subject(t, 21, &ten);
    let setup = EvalSetup::from_template(t);
    let st = Transfer::for_template(t, &s.neutral).unwrap();
    let v = t.vertex_count();
    let deltas: Vec<Vec<Vec3>> = t.blendshapes.par_iter().map(|b| b.dense(v)).collect();
    let mut g = c.benchmark_group("ebfr");
    g.sample_size(10).measurement_time(Duration::from_secs(40));
    g.bench_function("10 scans, 4 iterations (factored)", |b| {
        b.iter(|| fit_with(&st, &deltas, &setup, &s.scans, &s.labels, &EbfrParams::default()).unwrap())
    });
    g.finish();

    let dt = st.transfer_shapes(&t.blendshapes);
    let ev = Evaluator::new(&s.neutral, &dt, &setup).unwrap();
    let mut g = c.benchmark_group("eval");
    g.bench_function("Evaluator::new (55 dense shapes)", |b| b.iter(|| Evaluator::new(&s.neutral, &dt, &setup).unwrap()));
    g.bench_function("measure one scan", |b| b.iter(|| ev.measure(&s.scans[3]).unwrap()));
    // The 55-variable box QP alone, on that scan's normal equations.
    let face = setup.face.clone();
    let rows = 3 * face.len();
    let a: Vec<f64> = dt.iter().flat_map(|d| face.clone().flat_map(|i| d[i as usize].as_dvec3().to_array())).collect();
    let aligned = ev.measure(&s.scans[3]).unwrap().alignment.apply_all(&s.scans[3]);
    let bvec: Vec<f64> = face.clone().flat_map(|i| (aligned[i as usize] - s.neutral[i as usize]).as_dvec3().to_array()).collect();
    let (h, gv) = facerig_fit::solver::normal_equations(&a, rows, 55, &bvec);
    g.bench_function("BVLS, 55 weights", |b| {
        b.iter(|| solve_box_qp(&h, &gv, &[0.0; 55], &[1.0; 55], None, &BoxOptions::default()).unwrap())
    });
    g.finish();
}

criterion_group!(fit, benches);
criterion_main!(fit);
