//! EBFR on a synthetic subject whose true shapes differ from the transferred template:
//! it lowers the reconstruction error of the subject's own FACS scans relative to its
//! initialization (deformation-transferred template shapes, label weights).

mod common;

use common::{facs_expressions, subject, template};
use facerig_fit::ebfr::{fit_with, EbfrParams};
use facerig_fit::eval::{EvalSetup, Evaluator};
use facerig_fit::Transfer;
use glam::Vec3;
use rayon::prelude::*;

fn mean_error(ev: &Evaluator, scans: &[Vec<Vec3>]) -> f64 {
    scans.iter().map(|s| ev.measure(s).unwrap().error_mm).sum::<f64>() / scans.len() as f64
}

#[test]
fn ebfr_lowers_the_error_of_its_own_facs_scans() {
    let t = template();
    let expressions: Vec<Vec<usize>> = facs_expressions(t).into_iter().map(|(_, e)| e).collect();
    let s = subject(t, 21, &expressions);
    let setup = EvalSetup::from_template(t);
    let transfer = Transfer::for_template(t, &s.neutral).unwrap();
    let v = t.vertex_count();
    let template_deltas: Vec<Vec<Vec3>> = t.blendshapes.par_iter().map(|b| b.dense(v)).collect();
    let dt = transfer.transfer_shapes(&t.blendshapes);

    let start = std::time::Instant::now();
    let result = fit_with(&transfer, &template_deltas, &setup, &s.scans, &s.labels, &EbfrParams::default()).unwrap();
    let seconds = start.elapsed().as_secs_f64();
    let report = &result.report;
    eprintln!("EBFR on {} scans in {seconds:.2} s; initial (DT + labels) {:.4} mm", s.scans.len(), report.initial_error_mm);
    for (k, it) in report.iterations.iter().enumerate() {
        eprintln!(
            "  iteration {k}: beta {:.2} gamma {:.2}: after shapes {:.4} mm, after weights {:.4} mm, mean |dα| {:.4}",
            it.beta, it.gamma, it.error_after_shapes_mm, it.error_after_weights_mm, it.mean_weight_change
        );
    }
    // The fit's own objective went down.
    let last = report.iterations.last().unwrap();
    assert!(last.error_after_weights_mm < 0.8 * report.initial_error_mm, "{last:?} vs {}", report.initial_error_mm);
    assert!(result.weights.iter().flatten().all(|w| (0.0..=1.0).contains(w)));
    assert_eq!(result.blendshapes.len(), 55);

    // The evaluation protocol (alignment, free BVLS weights): EBFR beats its init.
    let ev_dt = Evaluator::new(&s.neutral, &dt, &setup).unwrap();
    let ev_ebfr = Evaluator::new(&s.neutral, &result.blendshapes, &setup).unwrap();
    let ev_truth = Evaluator::new(&s.neutral, &s.truth, &setup).unwrap();
    let (e_dt, e_ebfr, e_truth) = (mean_error(&ev_dt, &s.scans), mean_error(&ev_ebfr, &s.scans), mean_error(&ev_truth, &s.scans));
    eprintln!("FACS scans, eval protocol: dt {e_dt:.4} mm, ebfr {e_ebfr:.4} mm, truth {e_truth:.4} mm");
    assert!(e_ebfr < 0.8 * e_dt, "ebfr {e_ebfr} vs dt {e_dt}");
    assert!(e_truth < 0.05, "truth {e_truth}");

    // Held-out expressions (combinations no scan showed): reported, and not worse.
    let mut held_out = Vec::new();
    for k in 0..8 {
        held_out.push(vec![expressions[k][0], expressions[(k * 7 + 3) % expressions.len()][0], expressions[(k * 5 + 11) % expressions.len()][0]]);
    }
    let h = subject(t, 21, &held_out);
    let (p_dt, p_ebfr) = (mean_error(&ev_dt, &h.scans), mean_error(&ev_ebfr, &h.scans));
    eprintln!("held-out combinations: dt {p_dt:.4} mm, ebfr {p_ebfr:.4} mm");
    assert!(p_ebfr < p_dt, "held out: ebfr {p_ebfr} vs dt {p_dt}");
}
