//! `facerig-usd eval`: the reconstruction benchmark (the paper's Table 2 analog) on a
//! capture database, written as eval.json, eval.md and per-method error heatmaps.

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::dataset::{Dataset, Split};
use facerig_core::geometry_image::UvLayout;
use facerig_core::template::Template;
use facerig_fit::ebfr::EbfrParams;
use facerig_fit::table::{evaluate, DtMethod, EbfrMethod, Heatmap, Method, MethodShapes, SubjectData, Table, TableOptions, TemplateMethod};
use glam::Vec3;
use std::path::{Path, PathBuf};

/// The paper's Table 2 (mean error, mm, train / test).
const PAPER: [(&str, f64, f64); 3] = [("template", 1.661, 1.638), ("ebfr", 1.389, 1.483), ("learned", 1.341, 1.372)];

#[derive(Args)]
pub struct EvalArgs {
    /// The capture database (facerig-usd synth, or real scans in the same layout).
    #[arg(long, value_name = "DATASET")]
    dataset: PathBuf,
    /// Comma-separated methods: template, dt, ebfr, truth and bound (synthetic databases
    /// only; bound: the population's mean shapes given the true identity, the ceiling of
    /// neutral-only methods), learned (Estimation + Tuning networks), learned-estimation, learned-single-branch,
    /// learned-compact (identity coefficients → linear offsets).
    #[arg(long, default_value = "template,dt,ebfr,truth", value_delimiter = ',')]
    methods: Vec<String>,
    /// Folder of the blendshape networks [default: $FACERIG_MODELS, then models/ of the repository].
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Comma-separated splits.
    #[arg(long, default_value = "train,test", value_delimiter = ',')]
    split: Vec<Split>,
    /// At most this many subjects per split (default: all).
    #[arg(long)]
    subjects: Option<usize>,
    /// Output folder for eval.json, eval.md and heatmaps/ (default: print only).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Subject of the error heatmaps [default: the first subject of the first split].
    #[arg(long)]
    heatmap_subject: Option<String>,
    /// FACS or performance scan of the heatmaps [default: the subject's E19_AU27+mouthClose, else its first].
    #[arg(long)]
    heatmap_scan: Option<String>,
}

/// The generator's ground truth: the floor no method can beat.
struct TruthMethod {
    truth: facerig_synth::truth::Truth,
}

impl Method for TruthMethod {
    fn name(&self) -> &str {
        "truth"
    }
    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let t = self.truth.subject(&s.meta.id).map_err(|e| e.to_string())?;
        let v = template.vertex_count();
        Ok(MethodShapes { neutral: t.neutral, deltas: t.blendshapes.iter().map(|b| b.dense(v)).collect() })
    }
}

/// The ceiling of every method that sees only the neutral: `E[B | neutral]` under the
/// population model, i.e. the mean blendshapes of the subject's true identity over the
/// idiosyncratic part no neutral reveals (`facerig_synth::subject::conditional_mean_blendshapes`).
/// Reconstructed on the observed neutral, like every neutral-only method, so the gap
/// between it and them is the shapes' alone.
struct BoundMethod {
    truth: facerig_synth::truth::Truth,
    population: facerig_synth::Population,
}

impl Method for BoundMethod {
    fn name(&self) -> &str {
        "bound"
    }
    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let t = self.truth.subject(&s.meta.id).map_err(|e| e.to_string())?;
        if t.meta.population_version != facerig_synth::population::POPULATION_VERSION {
            return Err(format!(
                "the database is population version {}, this build's model is version {}: its conditional mean would be another population's",
                t.meta.population_version,
                facerig_synth::population::POPULATION_VERSION
            ));
        }
        // The Monte Carlo stream is the subject's own, so a row does not depend on which
        // subjects ran beside it.
        let seed = s.meta.id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
        let shapes = facerig_synth::subject::conditional_mean_blendshapes(
            &self.population,
            template,
            &t.meta.identity,
            facerig_synth::subject::CONDITIONAL_MEAN_PAIRS,
            seed,
        );
        let v = template.vertex_count();
        Ok(MethodShapes { neutral: s.neutral.clone(), deltas: shapes.iter().map(|b| b.dense(v)).collect() })
    }
}

/// The Table 2 methods named `names` (template, dt, ebfr, truth, learned…), for
/// `dataset_root` (truth reads its `truth/`); the CLI and the Python API share it.
pub fn methods_by_name(template: &Template, dataset_root: &Path, names: &[String], models: Option<&Path>) -> Result<Vec<Box<dyn Method>>> {
    let mut owned: Vec<Box<dyn Method>> = Vec::new();
    let mut predictor: Option<std::sync::Arc<facerig_nets::Predictor>> = None;
    for m in names {
        if m.starts_with("learned") {
            if predictor.is_none() {
                let dir = facerig_nets::models_dir(models)?;
                predictor = Some(std::sync::Arc::new(facerig_nets::Predictor::load(template, &dir)?));
            }
            let p = predictor.clone().expect("loaded");
            match facerig_nets::eval::LearnedMethod::named(p.clone(), m) {
                Some(l) if p.has(l.stage) => owned.push(Box::new(l)),
                Some(_) => bail!("method '{m}': its network is not in {}", p.dir.display()),
                None => bail!("unknown method '{m}' (learned, learned-estimation, learned-single-branch, learned-compact)"),
            }
            continue;
        }
        owned.push(match m.as_str() {
            "template" => Box::new(TemplateMethod),
            "dt" => Box::new(DtMethod),
            "ebfr" => Box::new(EbfrMethod(EbfrParams::default())),
            "truth" => Box::new(TruthMethod { truth: facerig_synth::truth::Truth::open(dataset_root)? }),
            "bound" => Box::new(BoundMethod { truth: facerig_synth::truth::Truth::open(dataset_root)?, population: facerig_synth::Population::new(template) }),
            other => bail!("unknown method '{other}' (template, dt, ebfr, truth, bound, learned, learned-estimation, learned-single-branch, learned-compact)"),
        });
    }
    Ok(owned)
}

pub fn run(a: EvalArgs, t: &TemplateArgs) -> Result<()> {
    let template = t.load()?;
    let dataset = Dataset::open(&a.dataset)?;
    let owned = methods_by_name(&template, &a.dataset, &a.methods, a.models.as_deref())?;
    let methods: Vec<&dyn Method> = owned.iter().map(|m| m.as_ref()).collect();
    let first = a.split.first().and_then(|s| dataset.subjects_in(*s).next()).map(|s| s.id.clone());
    let heat_subject = a.heatmap_subject.clone().or(first);
    let heat_scan = heat_subject.as_ref().and_then(|id| dataset.subject(id)).map(|s| {
        a.heatmap_scan.clone().unwrap_or_else(|| {
            let names: Vec<String> = dataset.facs_expressions(s).iter().map(|e| e.name.clone()).collect();
            names.iter().find(|n| n.starts_with("E19_")).or(names.first()).cloned().unwrap_or_default()
        })
    });
    let options = TableOptions {
        splits: a.split.clone(),
        max_subjects: a.subjects,
        heatmap: heat_subject.zip(heat_scan),
    };
    let table = evaluate(&template, &dataset, &methods, &options, &crate::progress::Bar::default())?;
    let md = markdown(&table, &a);
    print!("{md}");
    if let Some(out) = &a.out {
        write_outputs(out, &table, &md, &template)?;
        eprintln!("{}", out.join("eval.json").display());
    }
    Ok(())
}

fn markdown(table: &Table, a: &EvalArgs) -> String {
    let mut s = format!("# Reconstruction error (mm, face region)\n\ndataset: {}\n\n", a.dataset.display());
    for (split, rows) in &table.splits {
        let regions: Vec<String> = rows.values().next().map(|r| r.regions.keys().cloned().collect()).unwrap_or_default();
        // The share of the template-to-bound gap closed, when the table has both rows.
        let gap = rows.values().any(|r| r.gap_closed_facs.is_some());
        let pct = |v: Option<f64>| v.map_or("–".to_owned(), |v| format!("{:.0} %", 100.0 * v));
        s += &format!(
            "## {split}\n\n| method | FACS | performance | {}{} | subjects | scans | s/subject |\n|---|---|---|{}{}---|---|---|\n",
            if gap { "gap closed (FACS, perf.) | " } else { "" },
            regions.join(" | "),
            if gap { "---|" } else { "" },
            "---|".repeat(regions.len())
        );
        for (name, r) in rows {
            let reg: Vec<String> = regions.iter().map(|k| format!("{:.3}", r.regions.get(k).copied().unwrap_or(0.0))).collect();
            let g = if gap { format!("{}, {} | ", pct(r.gap_closed_facs), pct(r.gap_closed_performance)) } else { String::new() };
            s += &format!(
                "| {name} | {:.3} | {:.3} | {g}{} | {} | {} + {} | {:.2} |\n",
                r.facs_mm,
                r.performance_mm,
                reg.join(" | "),
                r.subjects,
                r.facs_scans,
                r.performance_scans,
                r.seconds_per_subject
            );
        }
        s += "\n";
    }
    s += "Paper (Table 2, train / test): ";
    s += &PAPER.iter().map(|(m, tr, te)| format!("{m} {tr:.3} / {te:.3}")).collect::<Vec<_>>().join(", ");
    s += ".\n";
    s
}

fn write_outputs(out: &Path, table: &Table, md: &str, template: &Template) -> Result<()> {
    std::fs::create_dir_all(out.join("heatmaps")).with_context(|| format!("{}: cannot create", out.display()))?;
    let json = serde_json::to_string_pretty(&table.splits)? + "\n";
    std::fs::write(out.join("eval.json"), json).with_context(|| format!("{}: cannot write eval.json", out.display()))?;
    std::fs::write(out.join("eval.md"), md).with_context(|| format!("{}: cannot write eval.md", out.display()))?;
    let layout = UvLayout::face_region(template);
    for h in &table.heatmaps {
        let path = out.join("heatmaps").join(format!("{}_{}_{}.png", h.subject, h.scan, h.method));
        write_heatmap(&path, h, &layout, template)?;
    }
    Ok(())
}

/// Error → colour: black (0) through blue, green, yellow to red at `MAX_MM` and above.
const MAX_MM: f32 = 3.0;

fn colour(mm: f32) -> Vec3 {
    let t = (mm / MAX_MM).clamp(0.0, 1.0);
    let stops = [Vec3::new(0.05, 0.05, 0.2), Vec3::new(0.1, 0.3, 0.9), Vec3::new(0.1, 0.8, 0.3), Vec3::new(0.95, 0.9, 0.1), Vec3::new(0.9, 0.1, 0.1)];
    let x = t * (stops.len() - 1) as f32;
    let k = (x.floor() as usize).min(stops.len() - 2);
    stops[k].lerp(stops[k + 1], x - k as f32)
}

/// The per-vertex error on the face's UV layout (512², tile 1001), white outside it.
fn write_heatmap(path: &Path, h: &Heatmap, layout: &UvLayout, template: &Template) -> Result<()> {
    const RES: usize = 512;
    let mut values = vec![Vec3::ZERO; template.vertex_count()];
    for (&v, &e) in layout.vertices().iter().zip(&h.per_vertex_mm) {
        values[v as usize] = colour(e);
    }
    let image = layout.rasterize(&values, RES);
    let mut rgb = Vec::with_capacity(RES * RES * 3);
    for (i, &cov) in image.coverage.iter().enumerate() {
        let c = if cov == 1 { Vec3::from_slice(&image.data[i * 3..i * 3 + 3]) } else { Vec3::ONE };
        rgb.extend(c.to_array().map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8));
    }
    let file = std::fs::File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), RES as u32, RES as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().with_context(|| format!("{}: cannot write", path.display()))?;
    w.write_image_data(&rgb).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}
