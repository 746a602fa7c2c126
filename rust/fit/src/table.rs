//! The reconstruction benchmark (docs/design.md#evaluation; the paper's Table 2): for each
//! method, every subject's FACS and performance scans are aligned, their weights solved
//! in [0, 1] with that method's blendshapes, and the mean per-vertex error (mm, face
//! region) is averaged per split, with per-region errors.

use crate::ebfr::{self, EbfrParams};
use crate::eval::{EvalSetup, Evaluator};
use crate::{FitError, Transfer};
use facerig_core::dataset::{Dataset, Split, SubjectMeta};
use facerig_core::template::Template;
use facerig_core::Progress;
use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// What a method sees of a subject: the neutral scan and, for methods that fit them
/// (EBFR), the FACS scans with their labels. Never `truth/`.
pub struct SubjectData<'a> {
    pub meta: &'a SubjectMeta,
    pub neutral: Vec<Vec3>,
    pub facs: Vec<(String, Vec<Vec3>)>,
    pub labels: Vec<Vec<f32>>,
}

/// A method's blendshapes for one subject: the neutral it reconstructs from and the
/// 55 dense deltas.
pub struct MethodShapes {
    pub neutral: Vec<Vec3>,
    pub deltas: Vec<Vec<Vec3>>,
}

/// A way of making a subject's blendshapes.
pub trait Method: Sync {
    fn name(&self) -> &str;
    fn shapes(&self, template: &Template, subject: &SubjectData) -> Result<MethodShapes, String>;
}

/// The template's deltas on the subject's neutral.
pub struct TemplateMethod;
/// Deformation transfer of the template's shapes to the subject's neutral.
pub struct DtMethod;
/// Example-based facial rigging on the subject's FACS scans (labels as initial weights).
pub struct EbfrMethod(pub EbfrParams);

impl Method for TemplateMethod {
    fn name(&self) -> &str {
        "template"
    }
    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let v = template.vertex_count();
        Ok(MethodShapes { neutral: s.neutral.clone(), deltas: template.blendshapes.iter().map(|b| b.dense(v)).collect() })
    }
}

impl Method for DtMethod {
    fn name(&self) -> &str {
        "dt"
    }
    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let t = Transfer::for_template(template, &s.neutral).map_err(|e| e.to_string())?;
        Ok(MethodShapes { neutral: s.neutral.clone(), deltas: t.transfer_shapes(&template.blendshapes) })
    }
}

impl Method for EbfrMethod {
    fn name(&self) -> &str {
        "ebfr"
    }
    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let scans: Vec<Vec<Vec3>> = s.facs.iter().map(|(_, p)| p.clone()).collect();
        let r = ebfr::fit(template, &s.neutral, &scans, &s.labels, &self.0).map_err(|e| e.to_string())?;
        Ok(MethodShapes { neutral: s.neutral.clone(), deltas: r.blendshapes })
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct MethodRow {
    /// Mean over FACS scans of the per-scan mean error (mm).
    pub facs_mm: f64,
    /// The same over the performance expressions (which no method fitted).
    pub performance_mm: f64,
    /// Per region, mean over all scans (FACS and performance).
    pub regions: BTreeMap<String, f64>,
    pub regions_facs: BTreeMap<String, f64>,
    pub regions_performance: BTreeMap<String, f64>,
    pub subjects: usize,
    pub facs_scans: usize,
    pub performance_scans: usize,
    /// Mean seconds per subject to make the blendshapes.
    pub seconds_per_subject: f64,
    /// Share of the template-to-bound gap this method closes, `(template − method) /
    /// (template − bound)`, on the FACS scans and the performances: present when the
    /// table has both the `template` and the `bound` row (see [`gap_closed`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gap_closed_facs: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gap_closed_performance: Option<f64>,
}

/// Method names of the two ends of the gap: the template's own shapes, and the ceiling
/// of every method that sees only the neutral (the population's `E[B | neutral]`).
pub const GAP_FROM: &str = "template";
pub const GAP_TO: &str = "bound";

/// Fills every row's share of the template-to-bound gap closed, per split, when both
/// ends are in it (a gap of zero leaves it unset).
pub fn gap_closed(rows: &mut BTreeMap<String, MethodRow>) {
    let (Some(from), Some(to)) = (rows.get(GAP_FROM), rows.get(GAP_TO)) else {
        return;
    };
    let share = |t: f64, b: f64, m: f64| (t - b != 0.0).then(|| (t - m) / (t - b));
    let (tf, tp, bf, bp) = (from.facs_mm, from.performance_mm, to.facs_mm, to.performance_mm);
    for r in rows.values_mut() {
        r.gap_closed_facs = share(tf, bf, r.facs_mm);
        r.gap_closed_performance = share(tp, bp, r.performance_mm);
    }
}

/// Per-vertex errors of one scan, for a heatmap.
#[derive(Clone, Debug, Serialize)]
pub struct Heatmap {
    pub method: String,
    pub subject: String,
    pub scan: String,
    pub error_mm: f64,
    /// One value per face-region vertex.
    pub per_vertex_mm: Vec<f32>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Table {
    /// split → method → row.
    pub splits: BTreeMap<String, BTreeMap<String, MethodRow>>,
    #[serde(skip)]
    pub heatmaps: Vec<Heatmap>,
}

pub struct TableOptions {
    pub splits: Vec<Split>,
    /// At most this many subjects per split (all when `None`).
    pub max_subjects: Option<usize>,
    /// The subject and scan whose per-vertex errors are kept for heatmaps.
    pub heatmap: Option<(String, String)>,
}

#[derive(Default)]
struct Accumulator {
    facs: Vec<f64>,
    perf: Vec<f64>,
    regions_facs: BTreeMap<String, Vec<f64>>,
    regions_perf: BTreeMap<String, Vec<f64>>,
    seconds: f64,
    subjects: usize,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Runs every method on every selected subject (subjects in parallel).
pub fn evaluate(
    template: &Template,
    dataset: &Dataset,
    methods: &[&dyn Method],
    options: &TableOptions,
    progress: &dyn Progress,
) -> Result<Table, FitError> {
    let setup = EvalSetup::from_template(template);
    let mut jobs: Vec<(Split, &SubjectMeta)> = Vec::new();
    for &split in &options.splits {
        let subjects: Vec<&SubjectMeta> = dataset.subjects_in(split).collect();
        let n = options.max_subjects.unwrap_or(subjects.len()).min(subjects.len());
        jobs.extend(subjects.into_iter().take(n).map(|s| (split, s)));
    }
    progress.start("evaluating subjects", jobs.len() as u64);
    type SubjectResult = (Split, Vec<(String, Accumulator)>, Vec<Heatmap>);
    let results: Vec<Result<SubjectResult, FitError>> = jobs
        .par_iter()
        .map(|&(split, meta)| {
            let r = evaluate_subject(template, dataset, &setup, methods, meta, options.heatmap.as_ref()).map(|(a, h)| (split, a, h));
            progress.advance(1);
            r
        })
        .collect();
    progress.finish();
    let mut acc: BTreeMap<(String, String), Accumulator> = BTreeMap::new();
    let mut table = Table::default();
    for r in results {
        let (split, per_method, heatmaps) = r?;
        table.heatmaps.extend(heatmaps);
        for (method, a) in per_method {
            let e = acc.entry((split.to_string(), method)).or_default();
            e.facs.extend(a.facs);
            e.perf.extend(a.perf);
            for (k, v) in a.regions_facs {
                e.regions_facs.entry(k).or_default().extend(v);
            }
            for (k, v) in a.regions_perf {
                e.regions_perf.entry(k).or_default().extend(v);
            }
            e.seconds += a.seconds;
            e.subjects += a.subjects;
        }
    }
    for ((split, method), a) in acc {
        let avg = |m: &BTreeMap<String, Vec<f64>>| m.iter().map(|(k, v)| (k.clone(), mean(v))).collect::<BTreeMap<_, _>>();
        let mut all: BTreeMap<String, Vec<f64>> = a.regions_facs.clone();
        for (k, v) in &a.regions_perf {
            all.entry(k.clone()).or_default().extend(v);
        }
        let row = MethodRow {
            facs_mm: mean(&a.facs),
            performance_mm: mean(&a.perf),
            regions: avg(&all),
            regions_facs: avg(&a.regions_facs),
            regions_performance: avg(&a.regions_perf),
            subjects: a.subjects,
            facs_scans: a.facs.len(),
            performance_scans: a.perf.len(),
            seconds_per_subject: a.seconds / a.subjects.max(1) as f64,
            ..Default::default()
        };
        table.splits.entry(split).or_default().insert(method, row);
    }
    table.splits.values_mut().for_each(gap_closed);
    Ok(table)
}

fn evaluate_subject(
    template: &Template,
    dataset: &Dataset,
    setup: &EvalSetup,
    methods: &[&dyn Method],
    meta: &SubjectMeta,
    heatmap: Option<&(String, String)>,
) -> Result<(Vec<(String, Accumulator)>, Vec<Heatmap>), FitError> {
    let data_err = |e: facerig_core::dataset::DatasetError| FitError::Invalid(e.to_string());
    let neutral = dataset.neutral(meta).map_err(data_err)?;
    let mut facs = Vec::new();
    let mut labels = Vec::new();
    for e in dataset.facs_expressions(meta) {
        facs.push((e.name.clone(), dataset.facs_scan(meta, &e.name).map_err(data_err)?));
        labels.push(e.labels.iter().map(|&l| l as f32).collect());
    }
    let mut performance = Vec::new();
    for p in dataset.performance_names(meta) {
        performance.push((p.clone(), dataset.performance_scan(meta, &p).map_err(data_err)?));
    }
    let subject = SubjectData { meta, neutral, facs, labels };
    let mut out = Vec::new();
    let mut heatmaps = Vec::new();
    for m in methods {
        let t0 = Instant::now();
        let shapes = m.shapes(template, &subject).map_err(|e| FitError::Invalid(format!("{} on {}: {e}", m.name(), meta.id)))?;
        let seconds = t0.elapsed().as_secs_f64();
        let ev = Evaluator::new(&shapes.neutral, &shapes.deltas, setup)?;
        let mut a = Accumulator { seconds, subjects: 1, ..Default::default() };
        for (is_facs, scans) in [(true, &subject.facs), (false, &performance)] {
            for (name, scan) in scans {
                let r = ev.measure(scan)?;
                let regions = if is_facs { &mut a.regions_facs } else { &mut a.regions_perf };
                for g in &r.per_region {
                    if g.vertices > 0 {
                        regions.entry(g.name.to_string()).or_default().push(g.error_mm);
                    }
                }
                if is_facs { &mut a.facs } else { &mut a.perf }.push(r.error_mm);
                if heatmap.is_some_and(|(s, e)| *s == meta.id && e == name) {
                    heatmaps.push(Heatmap {
                        method: m.name().to_owned(),
                        subject: meta.id.clone(),
                        scan: name.clone(),
                        error_mm: r.error_mm,
                        per_vertex_mm: r.per_vertex_mm,
                    });
                }
            }
        }
        out.push((m.name().to_owned(), a));
    }
    Ok((out, heatmaps))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(facs: f64, perf: f64) -> MethodRow {
        MethodRow { facs_mm: facs, performance_mm: perf, ..Default::default() }
    }

    #[test]
    fn gap_closed_is_the_share_of_the_template_to_bound_distance() {
        let mut rows = BTreeMap::from([
            ("template".to_owned(), row(0.40, 0.30)),
            ("bound".to_owned(), row(0.20, 0.20)),
            ("learned-compact".to_owned(), row(0.30, 0.32)),
        ]);
        gap_closed(&mut rows);
        let r = &rows["learned-compact"];
        assert!((r.gap_closed_facs.unwrap() - 0.5).abs() < 1e-12);
        // Worse than the template: a negative share.
        assert!((r.gap_closed_performance.unwrap() + 0.2).abs() < 1e-12);
        assert_eq!((rows["template"].gap_closed_facs, rows["bound"].gap_closed_facs), (Some(0.0), Some(1.0)));
        // Without the bound row there is no gap to close.
        let mut rows = BTreeMap::from([("template".to_owned(), row(0.4, 0.3)), ("learned".to_owned(), row(0.3, 0.3))]);
        gap_closed(&mut rows);
        assert!(rows.values().all(|r| r.gap_closed_facs.is_none() && r.gap_closed_performance.is_none()));
        assert!(!serde_json::to_string(&rows["learned"]).unwrap().contains("gap_closed"));
    }
}
