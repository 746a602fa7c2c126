//! `facerig-usd textures eval`: dynamic against static textures on a synthetic database.
//!
//! For every subject of the split: bake its set from its FACS scans and maps (what a user
//! has), build the run-time blender from its *true* personalized blendshapes, and for
//! every FACS expression blend the maps at the scan's *true* weights. Errors against the
//! expression's true maps, for the blend ("dynamic") and the neutral maps ("static"),
//! pooled over texels and channels:
//! - `face`: every texel a face chart covers;
//! - `compress` / `stretch`: covered texels the true (noiseless) expression compresses /
//!   stretches by at least `--region-threshold` (relative edge-length change).
//!
//! PSNR peaks: 1 for albedo (linear) and specular, 1 mm for displacement.

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::dataset::{Dataset, Split, SubjectMeta, TextureKey};
use facerig_core::rig::SkinMap;
use facerig_core::Silent;
use facerig_synth::truth::Truth;
use facerig_textures::dynamic::set::{read_map, TILE};
use facerig_textures::dynamic::{bake_maps, ExpressionInput, blendshape_influence, vertex_influence, BakeOptions, BlendMap, Blender, FaceRegion, ShapeInfluence, Units};
use serde::Serialize;
use std::collections::BTreeMap;
use glam::Vec3;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub selection: EvalSelection,
    /// Variants to compare, as UNITS:TEMPERATURE[:FLOOR] (e.g. relative:0.02,
    /// centimetres:1); default: the bake defaults.
    #[arg(long, value_delimiter = ',')]
    pub variants: Vec<String>,
    /// Write eval.json and eval.md here (else the table goes to stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A subject's neutral maps and FACS expressions (scans and maps) from a database.
pub fn subject_inputs(ds: &Dataset, subject: &SubjectMeta) -> Result<(BTreeMap<SkinMap, PathBuf>, Vec<ExpressionInput>)> {
    let meta = ds.textures().with_context(|| format!("{}: the database has no textures (synth --textures)", ds.display_root()))?;
    if !meta.expression_tiles.contains(&TILE) {
        bail!("{}: the database has no expression maps for tile {TILE}", ds.display_root());
    }
    let maps = |key: TextureKey| -> Result<BTreeMap<SkinMap, PathBuf>> {
        SkinMap::ALL.iter().map(|&k| Ok((k, ds.texture_path(subject, key, k.name(), TILE)?))).collect()
    };
    let neutral_maps = maps(TextureKey::Neutral)?;
    let mut expressions = Vec::new();
    for e in ds.facs_expressions(subject) {
        expressions.push(ExpressionInput { name: e.name.clone(), positions: ds.facs_scan(subject, &e.name)?, maps: maps(TextureKey::Facs(&e.name))? });
    }
    Ok((neutral_maps, expressions))
}

const REGIONS: [&str; 3] = ["face", "compress", "stretch"];

/// What a texture evaluation measures: the subjects of one split of a synthetic database
/// (with textures and truth/) and the strain that makes a texel compressed or stretched.
/// Shared by `textures eval` and `texture-nets eval`.
#[derive(Args)]
pub struct EvalSelection {
    /// Synthetic database with textures and truth/.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split to measure.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Measure only the first N subjects of the split.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Strain (relative edge-length change of the true expression) from which a texel is
    /// in an expression's compressed or stretched region.
    #[arg(long, default_value_t = 0.05)]
    pub region_threshold: f32,
}

/// The opened selection: the database, its truth, the subjects to measure (at least one)
/// and the maps' resolution.
pub struct Selected {
    pub ds: Dataset,
    pub truth: Truth,
    pub subjects: Vec<SubjectMeta>,
    pub resolution: usize,
}

impl EvalSelection {
    pub fn open(&self) -> Result<Selected> {
        let ds = Dataset::open(&self.dataset)?;
        let split: Split = self.split.parse().map_err(|e: String| anyhow::anyhow!("--split: {e}"))?;
        let truth = Truth::open(&self.dataset)?;
        let resolution = ds.textures().with_context(|| format!("{}: no textures", ds.display_root()))?.resolution;
        let mut subjects: Vec<_> = ds.subjects_in(split).cloned().collect();
        if let Some(n) = self.limit {
            subjects.truncate(n);
        }
        if subjects.is_empty() {
            bail!("{}: no subjects in the {} split", ds.display_root(), self.split);
        }
        Ok(Selected { ds, truth, subjects, resolution })
    }
}

#[derive(Clone, Copy, Default, Serialize)]
struct Sums {
    static_se: f64,
    dynamic_se: f64,
    count: u64,
    /// Expressions measured in this region, and how many of them the blend beats the
    /// neutral on.
    expressions: u32,
    dynamic_better: u32,
}

#[derive(Serialize)]
struct Row {
    map: &'static str,
    region: &'static str,
    texels: u64,
    rmse_static: f64,
    rmse_dynamic: f64,
    psnr_static: f64,
    psnr_dynamic: f64,
    gain_db: f64,
    dynamic_better_share: f64,
}

#[derive(Serialize)]
struct VariantReport {
    variant: String,
    units: Units,
    temperature: f32,
    reference_floor: f32,
    exponent: f32,
    softmax_mean_max_weight: [f32; 2],
    softmax_mean_normalized_entropy: [f32; 2],
    rows: Vec<Row>,
}

fn parse_variant(s: &str) -> Result<BakeOptions> {
    let parts: Vec<&str> = s.split(':').collect();
    let units = match parts.first().copied() {
        Some("relative") => Units::Relative,
        Some("centimetres") | Some("cm") => Units::Centimetres,
        _ => bail!("--variants {s:?}: expected UNITS:TEMPERATURE[:FLOOR[:EXPONENT]] with UNITS relative or centimetres"),
    };
    let num = |i: usize| -> Result<Option<f32>> {
        parts.get(i).map(|p| p.parse::<f32>().with_context(|| format!("--variants {s:?}: {p:?} is not a number"))).transpose()
    };
    let d = BakeOptions::default();
    let temperature = num(1)?.context(format!("--variants {s:?}: no temperature"))?;
    // The floor and the statistics' threshold follow the units: 2 % strain, or 0.01 cm.
    let (floor, threshold) = match units {
        Units::Relative => (d.reference_floor, d.strained_threshold),
        Units::Centimetres => (0.01, 0.01),
    };
    Ok(BakeOptions { units, temperature, reference_floor: num(2)?.unwrap_or(floor), strained_threshold: threshold, exponent: num(3)?.unwrap_or(1.0) })
}

/// PSNR (dB) of an RMSE at peak 1: albedo and specular in [0, 1], displacement per 1 mm
/// (`psnr_peak` in eval.json). Every texture evaluation reports against this peak.
pub(super) fn psnr_db(rmse: f64) -> f64 {
    20.0 * (1.0 / rmse.max(1e-12)).log10()
}

/// Gain (dB) of `rmse` over `reference_rmse`: the PSNR difference at any peak.
pub(super) fn gain_db(reference_rmse: f64, rmse: f64) -> f64 {
    20.0 * (reference_rmse / rmse.max(1e-12)).log10()
}

/// The regions of one expression: every covered texel, and the covered texels its true
/// strain (`strain`: R compress, G stretch, relative) reaches `threshold` in.
pub fn region_masks(covered: &[bool], strain: &facerig_textures::io::Texture, threshold: f32) -> [Vec<bool>; 3] {
    let n = covered.len();
    [
        covered.to_vec(),
        (0..n).map(|j| covered[j] && strain.data[2 * j] >= threshold).collect(),
        (0..n).map(|j| covered[j] && strain.data[2 * j + 1] >= threshold).collect(),
    ]
}

pub fn run(a: EvalArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let Selected { ds, truth, subjects, resolution } = a.selection.open()?;
    let variants: Vec<(String, BakeOptions)> = if a.variants.is_empty() {
        let d = BakeOptions::default();
        vec![(format!("relative:{}", d.temperature), d)]
    } else {
        a.variants.iter().map(|s| Ok((s.clone(), parse_variant(s)?))).collect::<Result<_>>()?
    };
    let template = t.load()?;
    let pop = facerig_synth::Population::new(&template);
    let region = FaceRegion::new(&template, resolution);
    let raster = region.rasterizer();
    let covered = raster.covered();
    let n = covered.len();

    let mut sums = vec![BTreeMap::<(SkinMap, &str), Sums>::new(); variants.len()];
    let mut softmax = vec![([0.0f32; 2], [0.0f32; 2]); variants.len()];
    let bar = crate::progress::Bar::default();
    use facerig_core::Progress;
    bar.start("dynamic textures eval", (subjects.len() * variants.len()) as u64);
    for subject in &subjects {
        let st = truth.subject(&subject.id)?;
        let truth_subject = st.subject();
        let (neutral_maps, expressions) = subject_inputs(&ds, subject)?;
        let scan_neutral = ds.neutral(subject)?;
        let neutral: Vec<_> = SkinMap::ALL.iter().map(|&k| read_map(&neutral_maps[&k], k, resolution)).collect::<Result<_, _>>()?;
        let truth_lengths = region.rings.mean_lengths(&st.neutral);
        // Per expression: its true maps and regions (independent of the variant).
        let mut cases = Vec::new();
        for e in &expressions {
            let weights = &st.meta.facs.get(&e.name).with_context(|| format!("truth of {} has no {}", subject.id, e.name))?.weights;
            let geometry = facerig_synth::perform::expression(&pop, &truth_subject, weights);
            let strain = raster.rasterize(&vertex_influence(&truth_lengths, &region.rings.mean_lengths(&geometry), Units::Relative));
            let masks = region_masks(&covered, &strain, a.selection.region_threshold);
            let maps: Vec<_> = SkinMap::ALL.iter().map(|&k| read_map(&e.maps[&k], k, resolution)).collect::<Result<_, _>>()?;
            cases.push((weights.clone(), masks, maps));
        }
        for (vi, (_, options)) in variants.iter().enumerate() {
            let baked = bake_maps(&region, &scan_neutral, &expressions, *options, &Silent)?;
            let s = &baked.extracted.stats;
            for c in 0..2 {
                softmax[vi].0[c] += s.mean_max_weight[c] / subjects.len() as f32;
                softmax[vi].1[c] += s.mean_normalized_entropy[c] / subjects.len() as f32;
            }
            let maps: Vec<BlendMap> =
                neutral.iter().zip(&baked.extracted.maps).map(|(nm, (tc, ts))| BlendMap::new(nm.clone(), tc, ts)).collect();
            let influence = blendshape_influence(&region, options.units, options.reference_floor, options.exponent, &baked.extracted.reference, &st.neutral, &st.blendshapes);
            let shapes: Vec<ShapeInfluence> = st.blendshapes.iter().zip(&influence).map(|(b, m)| ShapeInfluence::new(&b.name, m)).collect();
            let blender = Blender::new(maps, shapes);
            for (weights, masks, truth_maps) in &cases {
                let blended = blender.blend(weights);
                for (ki, kind) in SkinMap::ALL.iter().enumerate() {
                    let ch = kind.channels();
                    let (tm, bm, nm) = (&truth_maps[ki].data, &blended[ki].data, &neutral[ki].data);
                    for (ri, region_name) in REGIONS.iter().enumerate() {
                        let (mut ss, mut sd, mut cnt) = (0.0f64, 0.0f64, 0u64);
                        for j in (0..n).filter(|&j| masks[ri][j]) {
                            for q in 0..ch {
                                let i = j * ch + q;
                                ss += ((nm[i] - tm[i]) as f64).powi(2);
                                sd += ((bm[i] - tm[i]) as f64).powi(2);
                            }
                            cnt += ch as u64;
                        }
                        if cnt == 0 {
                            continue;
                        }
                        let e = sums[vi].entry((*kind, region_name)).or_default();
                        e.static_se += ss;
                        e.dynamic_se += sd;
                        e.count += cnt;
                        e.expressions += 1;
                        e.dynamic_better += (sd < ss) as u32;
                    }
                }
            }
            bar.advance(1);
        }
    }
    bar.finish();

    let reports: Vec<VariantReport> = variants
        .iter()
        .zip(&sums)
        .zip(&softmax)
        .map(|(((name, o), sums), sm)| {
            let mut rows = Vec::new();
            for kind in SkinMap::ALL {
                for r in REGIONS {
                    let Some(s) = sums.get(&(kind, r)) else { continue };
                    let rs = (s.static_se / s.count as f64).sqrt();
                    let rd = (s.dynamic_se / s.count as f64).sqrt();
                    rows.push(Row {
                        map: kind.name(),
                        region: r,
                        texels: s.count / kind.channels() as u64,
                        rmse_static: rs,
                        rmse_dynamic: rd,
                        psnr_static: psnr_db(rs),
                        psnr_dynamic: psnr_db(rd),
                        gain_db: gain_db(rs, rd),
                        dynamic_better_share: s.dynamic_better as f64 / s.expressions.max(1) as f64,
                    });
                }
            }
            VariantReport {
                variant: name.clone(),
                units: o.units,
                temperature: o.temperature,
                reference_floor: o.reference_floor,
                exponent: o.exponent,
                softmax_mean_max_weight: sm.0,
                softmax_mean_normalized_entropy: sm.1,
                rows,
            }
        })
        .collect();

    let mut md = format!(
        "Dynamic vs static textures: {} subjects of the {} split, {} FACS expression scans, {r}×{r}, region threshold {} ({:.0} s)\n\n",
        subjects.len(),
        a.selection.split,
        subjects.iter().map(|s| ds.facs_expressions(s).len()).sum::<usize>(),
        a.selection.region_threshold,
        started.elapsed().as_secs_f64(),
        r = resolution
    );
    for v in &reports {
        md += &format!(
            "### {} (floor {}, exponent {})\nsoftmax mean max weight: compress {:.3}, stretch {:.3}; normalized entropy: {:.3}, {:.3}\n\n",
            v.variant, v.reference_floor, v.exponent, v.softmax_mean_max_weight[0], v.softmax_mean_max_weight[1], v.softmax_mean_normalized_entropy[0], v.softmax_mean_normalized_entropy[1]
        );
        md += "| map | region | texels | RMSE static | RMSE dynamic | PSNR static | PSNR dynamic | gain (dB) | expressions improved |\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n";
        for r in &v.rows {
            md += &format!(
                "| {} | {} | {} | {:.5} | {:.5} | {:.2} | {:.2} | {:+.2} | {:.0} % |\n",
                r.map, r.region, r.texels, r.rmse_static, r.rmse_dynamic, r.psnr_static, r.psnr_dynamic, r.gain_db, 100.0 * r.dynamic_better_share
            );
        }
        md += "\n";
    }
    let json = serde_json::json!({
        "dataset": ds.display_root(),
        "split": a.selection.split,
        "subjects": subjects.iter().map(|s| s.id.clone()).collect::<Vec<_>>(),
        "resolution": resolution,
        "region_threshold": a.selection.region_threshold,
        "psnr_peak": {"albedo": 1.0, "specular": 1.0, "displacement_mm": 1.0},
        "seconds": started.elapsed().as_secs_f64(),
        "variants": reports,
    });
    match &a.out {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
            std::fs::write(dir.join("eval.json"), serde_json::to_string_pretty(&json)? + "\n")?;
            std::fs::write(dir.join("eval.md"), &md)?;
            print!("{md}");
        }
        None => print!("{md}"),
    }
    Ok(())
}

/// A database map file of a subject.
pub fn map_path(ds: &Dataset, s: &SubjectMeta, key: TextureKey, kind: SkinMap) -> Result<PathBuf> {
    Ok(ds.texture_path(s, key, kind.name(), TILE)?)
}

/// The evaluation's regions of one expression (face, compressed, stretched), from the
/// relative edge-length change of its true noiseless geometry.
pub fn expression_masks(
    region: &facerig_textures::dynamic::FaceRegion,
    raster: &facerig_textures::dynamic::Rasterizer,
    covered: &[bool],
    truth_lengths: &[f32],
    geometry_true: &[Vec3],
    threshold: f32,
) -> [Vec<bool>; 3] {
    use facerig_textures::dynamic::{vertex_influence, Units};
    let strain = raster.rasterize(&vertex_influence(truth_lengths, &region.rings.mean_lengths(geometry_true), Units::Relative));
    region_masks(covered, &strain, threshold)
}
