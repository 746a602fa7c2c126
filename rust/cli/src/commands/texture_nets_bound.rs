//! `facerig-usd texture-nets bound`: how close to the true expression maps *any* predictor
//! of an expression's change from a neutral albedo and geometry can come on a synthetic
//! database (docs/texture-nets.md, "What the inputs allow").
//!
//! The synthetic skin (docs/textures-synth.md) places wrinkle furrows by a per-subject
//! band-pass pattern and pores by a per-subject jittered grid. Outside the static lines
//! (forehead, glabella, crow's feet, whose wrinkles the neutral already shows) nothing in
//! the networks' inputs fixes those patterns. This command rebuilds each subject's skin
//! from the database's seed, redraws only those patterns `--draws` times (everything else
//! the same: the subject's parameters, the true noiseless expression), and predicts each
//! expression's maps as the true neutral plus the *mean* change over the redraws: the
//! conditional mean, the least-squares optimum of a predictor that knows every skin
//! parameter and the exact strain, but not the hidden patterns. Its gain over the neutral
//! maps, in the evaluation's own regions, is an upper bound on what the texture networks
//! can gain there from their inputs, up to what the static lines reveal (reported apart).

use super::textures_eval::{expression_masks, map_path};
use facerig_textures::io::Texture;
use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::dataset::TextureKey;
use facerig_core::rig::SkinMap;
use facerig_core::Template;
use facerig_synth::skin::{self, SkinAtlas, SkinPopulation, SubjectSkin};
use facerig_textures::dynamic::set::read_map;
use facerig_textures::dynamic::FaceRegion;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct BoundArgs {
    #[command(flatten)]
    pub selection: super::textures_eval::EvalSelection,
    /// Redraws of the hidden patterns per subject (the conditional mean's sample size).
    #[arg(long, default_value_t = 8)]
    pub draws: u64,
    /// Write bound.json and bound.md here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The regions reported: the evaluation's three, and the compressed and stretched
/// texels away from the static lines (where the neutral shows no wrinkle pattern).
const REGIONS: [&str; 5] = ["face", "compress", "stretch", "compress, no static lines", "stretch, no static lines"];

/// Predictors measured against the neutral maps.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Predictor {
    /// Neutral plus the mean change over the redraws.
    MeanChange,
    /// Neutral times the mean ratio expression / neutral (specular only: a change that
    /// scales with the neutral's own pores and occlusion).
    MeanRatio,
}

#[derive(Default, Clone, Copy)]
struct Sums {
    se_neutral: f64,
    se_predicted: f64,
    /// Summed sampling variance of the K-draw means (removed from `se_predicted`).
    sampling: f64,
    count: u64,
}

/// Mean and unbiased variance (0 for a single draw) of `x(d)` over the `draws` at one
/// texel, without collecting them (this runs per texel, channel and expression).
fn mean_and_variance(draws: usize, x: impl Fn(usize) -> f32) -> (f32, f32) {
    let k = draws as f32;
    let mean = (0..draws).map(&x).sum::<f32>() / k;
    let variance = if draws > 1 { (0..draws).map(|d| (x(d) - mean).powi(2)).sum::<f32>() / (k - 1.0) } else { 0.0 };
    (mean, variance)
}

/// A texel is on a static line's region when the forehead, glabella or crow's-feet
/// mask reaches this weight there.
const STATIC_LINE_WEIGHT: f32 = 0.05;

pub fn run(a: BoundArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    if a.draws == 0 {
        bail!("--draws must be at least 1");
    }
    let super::textures_eval::Selected { ds, truth, subjects, resolution: src } = a.selection.open()?;
    let seed = ds.meta.seed.with_context(|| format!("{}: dataset.json has no seed; the skins cannot be rebuilt", ds.display_root()))?;
    let template: Template = t.load()?;
    let pop = facerig_synth::Population::new(&template);
    let atlas = SkinAtlas::new(&template, src);
    let skin_population = SkinPopulation::new(template.identity_count);
    let names: Vec<&str> = ds.meta.blendshape_names.iter().map(String::as_str).collect();
    let region = FaceRegion::new(&template, src);
    let raster = region.rasterizer();
    let covered = raster.covered();
    let n = covered.len();
    let away_from_static_lines: Vec<bool> = atlas.face.regions.iter().map(|r| r.forehead.max(r.glabella).max(r.crows_feet) < STATIC_LINE_WEIGHT).collect();
    let mut sums: BTreeMap<(SkinMap, Predictor, usize), Sums> = BTreeMap::new();
    let mut worst_rebuild = 0.0f32;
    let bar = crate::progress::Bar::default();
    use facerig_core::Progress;
    bar.start("texture bound", subjects.len() as u64);
    for s in &subjects {
        let index = ds.meta.subjects.iter().position(|m| m.id == s.id).with_context(|| format!("{} is not in dataset.json", s.id))?;
        let st = truth.subject(&s.id)?;
        let subject = st.subject();
        let (skin_true, _) = skin::subject_skin(&atlas, &skin_population, &pop, &names, &subject, &mut skin::texture_rng(seed, index));
        let read = |key: TextureKey, kind: SkinMap| -> Result<Vec<f32>> { Ok(Texture::to_chw(&read_map(&map_path(&ds, s, key, kind)?, kind, src)?)) };
        let neutral_files = [read(TextureKey::Neutral, SkinMap::Albedo)?, read(TextureKey::Neutral, SkinMap::Specular)?, read(TextureKey::Neutral, SkinMap::Displacement)?];
        // The rebuilt skin must be the database's: its neutral displacement equals the file
        // up to half-float rounding, or the bound would be about another subject.
        let rebuilt = Texture::to_chw(&skin_true.neutral_maps()[0].displacement);
        let err = rebuilt.iter().zip(&neutral_files[2]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        worst_rebuild = worst_rebuild.max(err);
        if err > 0.01 {
            bail!("{}: the rebuilt skin's neutral displacement differs from the database's by {err:.3} mm (another skin model version or seed?)", s.id);
        }
        let sources = skin::static_sources(&pop, &names, &subject);
        let redrawn: Vec<SubjectSkin> = (0..a.draws)
            .into_par_iter()
            .map(|k| {
                let keys = skin_true.keys().with_hidden_patterns_redrawn(&mut skin::redraw_rng(seed, index, k));
                SubjectSkin::new(&atlas, skin_true.params.clone(), keys, &subject.neutral, &sources)
            })
            .collect();
        let neutrals: Vec<[Vec<f32>; 3]> = redrawn.par_iter().map(|sk| chw_maps(&sk.neutral_maps()[0])).collect();
        let truth_lengths = region.rings.mean_lengths(&st.neutral);
        for e in ds.facs_expressions(s) {
            let weights = &st.meta.facs.get(&e.name).with_context(|| format!("truth of {} has no {}", s.id, e.name))?.weights;
            let geometry = facerig_synth::perform::expression(&pop, &subject, weights);
            let masks = expression_masks(&region, &raster, &covered, &truth_lengths, &geometry, a.selection.region_threshold);
            let masks: Vec<Vec<bool>> = masks
                .iter()
                .cloned()
                .chain((1..3).map(|m| (0..n).map(|j| masks[m][j] && away_from_static_lines[j]).collect()))
                .collect();
            let expressions: Vec<[Vec<f32>; 3]> = redrawn.par_iter().map(|sk| chw_maps(&sk.expression_maps(&geometry).maps)).collect();
            for (m, kind) in SkinMap::ALL.into_iter().enumerate() {
                let truth_map = read(TextureKey::Facs(&e.name), kind)?;
                let neutral = &neutral_files[m];
                let k = redrawn.len();
                let change = |i: usize| mean_and_variance(k, |d| expressions[d][m][i] - neutrals[d][m][i]);
                let mut predictions = vec![(Predictor::MeanChange, (0..neutral.len()).map(change).map(|(c, v)| (c, v, 1.0)).collect::<Vec<_>>())];
                if kind == SkinMap::Specular {
                    let ratio = |i: usize| mean_and_variance(k, |d| expressions[d][m][i] / neutrals[d][m][i].max(1e-3));
                    predictions.push((Predictor::MeanRatio, (0..neutral.len()).map(|i| { let (r, v) = ratio(i); (r, v, neutral[i]) }).collect()));
                }
                let channels = kind.channels();
                for (predictor, moments) in &predictions {
                    let predict = |i: usize| -> f64 {
                        let (mean, _, scale) = moments[i];
                        match predictor {
                            Predictor::MeanChange => (neutral[i] + mean) as f64,
                            Predictor::MeanRatio => (scale * mean).clamp(0.0, 1.0) as f64,
                        }
                    };
                    for (ri, mask) in masks.iter().enumerate() {
                        let x = sums.entry((kind, *predictor, ri)).or_default();
                        for j in (0..n).filter(|&j| mask[j]) {
                            for c in 0..channels {
                                let i = c * n + j;
                                let (_, variance, scale) = moments[i];
                                x.se_neutral += ((neutral[i] - truth_map[i]) as f64).powi(2);
                                x.se_predicted += (predict(i) - truth_map[i] as f64).powi(2);
                                // The K-draw mean misses the conditional mean by its own sampling
                                // error, independent of the truth's draw: E[(m̂ − x)²] =
                                // E[(m − x)²] + Var(m̂). Subtract Var(m̂) = s² / K.
                                x.sampling += (variance as f64) * (scale as f64).powi(2) / a.draws as f64;
                                x.count += 1;
                            }
                        }
                    }
                }
            }
        }
        bar.advance(1);
    }
    bar.finish();
    let expressions: usize = subjects.iter().map(|s| ds.facs_expressions(s).len()).sum();
    let mut md = format!(
        "Upper bound of the texture networks' gain: {} subjects of the {} split, {expressions} FACS expressions, maps at {src}², \
         {} redraws of the hidden patterns per subject, region threshold {} ({:.0} s; rebuilt skins match the files to {worst_rebuild:.4} mm)\n\n\
         | map | predictor | region | texel·channels | RMSE neutral | RMSE bound | PSNR neutral | PSNR bound | gain (dB) | gain, K-draw mean (dB) |\n|---|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
        subjects.len(), a.selection.split, a.draws, a.selection.region_threshold, started.elapsed().as_secs_f64()
    );
    let mut rows = Vec::new();
    for ((kind, predictor, ri), x) in &sums {
        if x.count == 0 {
            continue;
        }
        let rn = (x.se_neutral / x.count as f64).sqrt();
        let rp = ((x.se_predicted - x.sampling).max(0.0) / x.count as f64).sqrt();
        let raw = (x.se_predicted / x.count as f64).sqrt();
        let psnr = super::textures_eval::psnr_db;
        let gain = super::textures_eval::gain_db(rn, rp);
        let predictor_name = match predictor {
            Predictor::MeanChange => "neutral + mean change",
            Predictor::MeanRatio => "neutral × mean ratio",
        };
        md += &format!(
            "| {} | {predictor_name} | {} | {} | {rn:.5} | {rp:.5} | {:.2} | {:.2} | {gain:+.2} | {:+.2} |\n",
            kind.name(), REGIONS[*ri], x.count, psnr(rn), psnr(rp), super::textures_eval::gain_db(rn, raw)
        );
        rows.push(serde_json::json!({
            "map": kind.name(), "predictor": predictor_name, "region": REGIONS[*ri], "count": x.count,
            "rmse_neutral": rn, "rmse_bound": rp, "rmse_k_draw_mean": raw, "psnr_neutral": psnr(rn), "psnr_bound": psnr(rp), "gain_db": gain,
        }));
    }
    if let Some(d) = &a.out {
        std::fs::create_dir_all(d).with_context(|| format!("{}: cannot create", d.display()))?;
        let json = serde_json::json!({
            "dataset": ds.display_root(), "split": a.selection.split, "subjects": subjects.iter().map(|s| s.id.clone()).collect::<Vec<_>>(),
            "expressions": expressions, "map_resolution": src, "draws": a.draws, "region_threshold": a.selection.region_threshold,
            "rebuild_max_error_mm": worst_rebuild, "seconds": started.elapsed().as_secs_f64(), "rows": rows,
        });
        let json = serde_json::to_string_pretty(&json)? + "\n";
        for (name, body) in [("bound.json", json.as_str()), ("bound.md", md.as_str())] {
            let path = d.join(name);
            facerig_core::fsutil::write_atomically(&path, |w| w.write_all(body.as_bytes())).with_context(|| format!("{}: cannot write", path.display()))?;
        }
    }
    print!("{md}");
    Ok(())
}

fn chw_maps(m: &skin::Maps) -> [Vec<f32>; 3] {
    [Texture::to_chw(&m.albedo), Texture::to_chw(&m.specular), Texture::to_chw(&m.displacement)]
}
