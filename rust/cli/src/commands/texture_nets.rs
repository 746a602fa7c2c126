//! `facerig-usd texture-nets data|eval`: the texture networks' training pack and their
//! evaluation on a synthetic database (docs/texture-nets.md).

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use facerig_core::dataset::{Dataset, Split, SubjectMeta, TextureKey};
use facerig_core::rig::SkinMap;
use facerig_core::Template;
use facerig_fit::eval::{rigid_align, EvalSetup};
use facerig_nets::pack::Tensors;
use facerig_nets::resample::box_downsample;
use facerig_nets::texture::{generate_maps, TextureNetworks, TextureSpace};
use facerig_textures::dynamic::set::read_map;
use facerig_textures::io::Texture;
use glam::Vec3;
use super::textures_eval::{expression_masks, map_path};
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Subcommand)]
pub enum TextureNetsCommand {
    /// Export the training pack of the texture networks: per subject its neutral maps and
    /// geometry image, per FACS scan its aligned offset geometry image and true maps, all
    /// channel-first at --res (box-filtered from the database's maps). subjects/ only.
    Data(DataArgs),
    /// Measure the networks on a synthetic database: generated expression maps and the
    /// neutral maps against the true expression maps (PSNR, SSIM, RMSE) in the face,
    /// compressed and stretched regions.
    Eval(EvalArgs),
    /// Upper bound of what any predictor of the expression maps from a neutral albedo and
    /// geometry can gain over the neutral maps on a synthetic database: the conditional
    /// mean over redraws of the skin's hidden wrinkle and pore patterns.
    Bound(super::texture_nets_bound::BoundArgs),
}

#[derive(Args)]
pub struct DataArgs {
    /// Capture database with textures.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Texels per side of the pack's maps (the networks' resolution).
    #[arg(long = "res", default_value_t = 256)]
    pub resolution: usize,
    /// Only the first N training subjects.
    #[arg(long)]
    pub train_subjects: Option<usize>,
    /// Only the first N test subjects (the training's validation).
    #[arg(long)]
    pub test_subjects: Option<usize>,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub selection: super::textures_eval::EvalSelection,
    /// Folder of the texture networks [default: $FACERIG_MODELS, then models/].
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Write eval.json, eval.md (and example PNGs with --examples) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(cmd: TextureNetsCommand, t: &TemplateArgs) -> Result<()> {
    match cmd {
        TextureNetsCommand::Data(a) => data(a, t),
        TextureNetsCommand::Eval(a) => eval(a, t),
        TextureNetsCommand::Bound(a) => super::texture_nets_bound::run(a, t),
    }
}

/// A map file at `r` texels per side, channel-first (box-filtered down from the file's).
fn read_chw(path: &std::path::Path, kind: SkinMap, src: usize, r: usize) -> Result<Vec<f32>> {
    let t = read_map(path, kind, src)?;
    Ok(box_downsample(&Texture::to_chw(&t), kind.channels(), src, src / r))
}

/// The expression scans of a subject, rigidly aligned to its neutral (what training and
/// evaluation feed the networks).
fn aligned_scan(ds: &Dataset, s: &SubjectMeta, name: &str, neutral: &[Vec3], setup: &EvalSetup) -> Result<Vec<Vec3>> {
    let scan = ds.facs_scan(s, name)?;
    let rigid = rigid_align(&scan, neutral, &setup.rigid_vertices).map_err(|e| anyhow::anyhow!("{}: {name}: {e}", s.id))?;
    Ok(rigid.apply_all(&scan))
}


struct SubjectPack {
    split: u8,
    neutral: [Vec<f32>; 4], // albedo, specular, displacement, geometry
    expressions: Vec<[Vec<f32>; 4]>, // offset, albedo, specular, displacement
}

fn pack_subject(ds: &Dataset, s: &SubjectMeta, space: &TextureSpace, setup: &EvalSetup, src: usize) -> Result<SubjectPack> {
    let r = space.resolution;
    let neutral = ds.neutral(s)?;
    let nm = |k: SkinMap| read_chw(&map_path(ds, s, TextureKey::Neutral, k)?, k, src, r);
    let n = [nm(SkinMap::Albedo)?, nm(SkinMap::Specular)?, nm(SkinMap::Displacement)?, space.neutral_image(&neutral)];
    let mut expressions = Vec::new();
    for e in ds.facs_expressions(s) {
        let aligned = aligned_scan(ds, s, &e.name, &neutral, setup)?;
        let em = |k: SkinMap| read_chw(&map_path(ds, s, TextureKey::Facs(&e.name), k)?, k, src, r);
        expressions.push([space.offset_image(&neutral, &aligned), em(SkinMap::Albedo)?, em(SkinMap::Specular)?, em(SkinMap::Displacement)?]);
    }
    Ok(SubjectPack { split: (s.split == Split::Test) as u8, neutral: n, expressions })
}

fn data(a: DataArgs, t: &TemplateArgs) -> Result<()> {
    let started = Instant::now();
    let ds = Dataset::open(&a.dataset)?;
    let src = ds.textures().with_context(|| format!("{}: no textures (synth --textures)", ds.display_root()))?.resolution;
    let r = a.resolution;
    if r < 8 || src % r != 0 || !r.is_power_of_two() {
        bail!("--res {r}: must be a power of two ≥ 8 that divides the database's {src}");
    }
    let template = t.load()?;
    let space = TextureSpace::new(&template, r);
    let setup = EvalSetup::from_template(&template);
    let pick = |split: Split, n: Option<usize>| -> Vec<SubjectMeta> { ds.subjects_in(split).take(n.unwrap_or(usize::MAX)).cloned().collect() };
    let mut subjects = pick(Split::Train, a.train_subjects);
    subjects.extend(pick(Split::Test, a.test_subjects));
    let bar = crate::progress::Bar::default();
    use facerig_core::Progress;
    bar.start("texture pack", subjects.len() as u64);
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(4);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(usize, Result<SubjectPack>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= subjects.len() {
                            break out;
                        }
                        out.push((i, pack_subject(&ds, &subjects[i], &space, &setup, src)));
                        bar.advance(1);
                    }
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("pack thread")).collect()
    });
    bar.finish();
    let mut packs: Vec<Option<SubjectPack>> = (0..subjects.len()).map(|_| None).collect();
    for (i, p) in results {
        packs[i] = Some(p?);
    }
    let packs: Vec<SubjectPack> = packs.into_iter().map(|p| p.expect("every subject")).collect();
    let mut tensors = Tensors::default();
    let s = packs.len();
    let k: usize = packs.iter().map(|p| p.expressions.len()).sum();
    let names_n = ["neutral_albedo", "neutral_specular", "neutral_displacement", "neutral_geometry"];
    let ch_n = [3, 1, 1, 3];
    for (q, (name, c)) in names_n.iter().zip(ch_n).enumerate() {
        let v: Vec<f32> = packs.iter().flat_map(|p| p.neutral[q].iter().copied()).collect();
        tensors.f16(name, &[s, c, r, r], &v);
    }
    let names_e = ["expr_offset", "expr_albedo", "expr_specular", "expr_displacement"];
    let ch_e = [3, 3, 1, 1];
    for (q, (name, c)) in names_e.iter().zip(ch_e).enumerate() {
        let v: Vec<f32> = packs.iter().flat_map(|p| p.expressions.iter().flat_map(move |e| e[q].iter().copied())).collect();
        tensors.f16(name, &[k, c, r, r], &v);
    }
    let expr_subject: Vec<i64> = packs.iter().enumerate().flat_map(|(j, p)| std::iter::repeat_n(j as i64, p.expressions.len())).collect();
    tensors.i64("expr_subject", &[k], &expr_subject);
    tensors.u8("subject_split", &[s], &packs.iter().map(|p| p.split).collect::<Vec<_>>());
    tensors.u8("coverage", &[r, r], space.coverage());
    let meta = serde_json::json!({
        "version": 1,
        "resolution": r,
        "source_resolution": src,
        "dataset": ds.display_root(),
        "template_digest": template.digest,
        "subjects": subjects.iter().map(|s| s.id.clone()).collect::<Vec<_>>(),
        "expressions": subjects.iter().flat_map(|s| ds.facs_expressions(s).iter().map(|e| e.name.clone()).collect::<Vec<_>>()).collect::<Vec<_>>(),
    });
    tensors.write(&a.out, HashMap::from([("facerig_texture_pack".to_owned(), meta.to_string())]))?;
    eprintln!("{}: {s} subjects, {k} expressions at {r}×{r} in {:.1} s", a.out.display(), started.elapsed().as_secs_f64());
    Ok(())
}

#[derive(Default, Clone, Copy)]
struct Acc {
    se_static: f64,
    se_gen: f64,
    ssim_static: f64,
    ssim_gen: f64,
    count: u64,
    ssim_count: u64,
    better: u32,
    expressions: u32,
}

/// Per-texel SSIM map (Wang et al. 2004) of one channel, 7×7 box window, peak 1.
fn ssim_map(a: &[f32], b: &[f32], r: usize) -> Vec<f32> {
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let w = 3isize;
    let integral = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let mut s = vec![0.0f64; (r + 1) * (r + 1)];
        for y in 0..r {
            for x in 0..r {
                s[(y + 1) * (r + 1) + x + 1] = f(y * r + x) + s[y * (r + 1) + x + 1] + s[(y + 1) * (r + 1) + x] - s[y * (r + 1) + x];
            }
        }
        s
    };
    let ia = integral(&|i| a[i] as f64);
    let ib = integral(&|i| b[i] as f64);
    let iaa = integral(&|i| (a[i] as f64).powi(2));
    let ibb = integral(&|i| (b[i] as f64).powi(2));
    let iab = integral(&|i| a[i] as f64 * b[i] as f64);
    let mut out = vec![0.0f32; r * r];
    for y in 0..r {
        for x in 0..r {
            let (y0, y1) = ((y as isize - w).max(0) as usize, ((y as isize + w + 1) as usize).min(r));
            let (x0, x1) = ((x as isize - w).max(0) as usize, ((x as isize + w + 1) as usize).min(r));
            let n = ((y1 - y0) * (x1 - x0)) as f64;
            let sum = |s: &[f64]| (s[y1 * (r + 1) + x1] - s[y0 * (r + 1) + x1] - s[y1 * (r + 1) + x0] + s[y0 * (r + 1) + x0]) / n;
            let (ma, mb) = (sum(&ia), sum(&ib));
            let (va, vb, cab) = (sum(&iaa) - ma * ma, sum(&ibb) - mb * mb, sum(&iab) - ma * mb);
            out[y * r + x] = (((2.0 * ma * mb + c1) * (2.0 * cab + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2))) as f32;
        }
    }
    out
}


fn eval(a: EvalArgs, t: &TemplateArgs) -> Result<()> {
    use facerig_textures::dynamic::FaceRegion;
    let started = Instant::now();
    let super::textures_eval::Selected { ds, truth, subjects, resolution: src } = a.selection.open()?;
    let dir = facerig_nets::models_dir(a.models.as_deref())?;
    let nets = TextureNetworks::load(&dir)?;
    let r = nets.resolution();
    if src % r != 0 {
        bail!("the networks run at {r}, the database's maps are {src}: not a multiple");
    }
    let template: Template = t.load()?;
    let pop = facerig_synth::Population::new(&template);
    let space = TextureSpace::new(&template, r);
    let setup = EvalSetup::from_template(&template);
    let region = FaceRegion::new(&template, src);
    let raster = region.rasterizer();
    let covered = raster.covered();
    let n = covered.len();
    const REGIONS: [&str; 3] = ["face", "compress", "stretch"];
    let mut acc: HashMap<(SkinMap, &str), Acc> = HashMap::new();
    let bar = crate::progress::Bar::default();
    use facerig_core::Progress;
    bar.start("texture networks eval", subjects.len() as u64);
    let mut example: Option<Example> = None;
    let mut net_seconds = 0.0f64;
    let mut net_calls = 0u64;
    for s in &subjects {
        let st = truth.subject(&s.id)?;
        let truth_subject = st.subject();
        let neutral = ds.neutral(s)?;
        let nm = |k: SkinMap| -> Result<Vec<f32>> { Ok(Texture::to_chw(&read_map(&map_path(&ds, s, TextureKey::Neutral, k)?, k, src)?)) };
        let neutral_hi = [nm(SkinMap::Albedo)?, nm(SkinMap::Specular)?, nm(SkinMap::Displacement)?];
        let albedo_lo = box_downsample(&neutral_hi[0], 3, src, src / r);
        let geometry = space.neutral_image(&neutral);
        let zero = vec![0.0f32; 3 * r * r];
        let t0 = Instant::now();
        let base = nets.predict(&albedo_lo, &geometry, &zero, r)?;
        net_seconds += t0.elapsed().as_secs_f64();
        net_calls += 1;
        let truth_lengths = region.rings.mean_lengths(&st.neutral);
        for e in ds.facs_expressions(s) {
            let weights = &st.meta.facs.get(&e.name).with_context(|| format!("truth of {} has no {}", s.id, e.name))?.weights;
            let geometry_true = facerig_synth::perform::expression(&pop, &truth_subject, weights);
            let masks = expression_masks(&region, &raster, &covered, &truth_lengths, &geometry_true, a.selection.region_threshold);
            let aligned = aligned_scan(&ds, s, &e.name, &neutral, &setup)?;
            let offset = space.offset_image(&neutral, &aligned);
            let t0 = Instant::now();
            let g = generate_maps(&nets, &albedo_lo, &geometry, &offset, &base, [&neutral_hi[0], &neutral_hi[1], &neutral_hi[2]], src)?;
            net_seconds += t0.elapsed().as_secs_f64();
            net_calls += 1;
            let compressed = masks[1].iter().filter(|&&m| m).count();
            if a.out.is_some() && std::ptr::eq(s, &subjects[0]) && compressed > example.as_ref().map_or(0, |e: &Example| e.compressed) {
                let truth_albedo = Texture::to_chw(&read_map(&map_path(&ds, s, TextureKey::Facs(&e.name), SkinMap::Albedo)?, SkinMap::Albedo, src)?);
                let truth_disp = Texture::to_chw(&read_map(&map_path(&ds, s, TextureKey::Facs(&e.name), SkinMap::Displacement)?, SkinMap::Displacement, src)?);
                example = Some(Example {
                    name: format!("{}_{}", s.id, e.name),
                    compressed,
                    mask: masks[1].clone(),
                    panels: vec![neutral_hi[0].clone(), truth_albedo, g.albedo.clone(), disp_panel(&truth_disp, &neutral_hi[2]), disp_panel(&g.displacement, &neutral_hi[2])],
                });
            }
            for (kind, gen, stat) in [(SkinMap::Albedo, &g.albedo, &neutral_hi[0]), (SkinMap::Specular, &g.specular, &neutral_hi[1]), (SkinMap::Displacement, &g.displacement, &neutral_hi[2])] {
                let truth_map = Texture::to_chw(&read_map(&map_path(&ds, s, TextureKey::Facs(&e.name), kind)?, kind, src)?);
                let ch = kind.channels();
                let ssim: Option<(Vec<Vec<f32>>, Vec<Vec<f32>>)> = (kind == SkinMap::Albedo).then(|| {
                    let per = |m: &[f32]| (0..ch).map(|c| ssim_map(&m[c * n..(c + 1) * n], &truth_map[c * n..(c + 1) * n], src)).collect::<Vec<_>>();
                    (per(stat), per(gen))
                });
                for (ri, name) in REGIONS.iter().enumerate() {
                    let mut x = Acc::default();
                    for j in (0..n).filter(|&j| masks[ri][j]) {
                        for c in 0..ch {
                            let i = c * n + j;
                            x.se_static += ((stat[i] - truth_map[i]) as f64).powi(2);
                            x.se_gen += ((gen[i] - truth_map[i]) as f64).powi(2);
                            x.count += 1;
                            if let Some((ss, sg)) = &ssim {
                                x.ssim_static += ss[c][j] as f64;
                                x.ssim_gen += sg[c][j] as f64;
                                x.ssim_count += 1;
                            }
                        }
                    }
                    if x.count == 0 {
                        continue;
                    }
                    let e = acc.entry((kind, name)).or_default();
                    e.se_static += x.se_static;
                    e.se_gen += x.se_gen;
                    e.ssim_static += x.ssim_static;
                    e.ssim_gen += x.ssim_gen;
                    e.count += x.count;
                    e.ssim_count += x.ssim_count;
                    e.expressions += 1;
                    e.better += (x.se_gen < x.se_static) as u32;
                }
            }
        }
        bar.advance(1);
    }
    bar.finish();
    let expressions: usize = subjects.iter().map(|s| ds.facs_expressions(s).len()).sum();
    let mut md = format!(
        "Texture networks vs neutral maps: {} subjects of the {} split, {expressions} FACS expressions, networks at {r}², maps at {src}², region threshold {} ({:.0} s; networks {:.0} ms per call)\n\n\
         | map | region | texel·channels | RMSE neutral | RMSE networks | PSNR neutral | PSNR networks | gain (dB) | SSIM neutral | SSIM networks | expressions improved |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        subjects.len(), a.selection.split, a.selection.region_threshold, started.elapsed().as_secs_f64(), 1e3 * net_seconds / net_calls.max(1) as f64
    );
    let mut rows = Vec::new();
    for kind in SkinMap::ALL {
        for name in REGIONS {
            let Some(x) = acc.get(&(kind, name)) else { continue };
            let (rs, rg) = ((x.se_static / x.count as f64).sqrt(), (x.se_gen / x.count as f64).sqrt());
            let (psnr, gain) = (super::textures_eval::psnr_db, super::textures_eval::gain_db(rs, rg));
            let ssim = |v: f64| if x.ssim_count > 0 { format!("{:.4}", v / x.ssim_count as f64) } else { "".into() };
            md += &format!(
                "| {} | {name} | {} | {rs:.5} | {rg:.5} | {:.2} | {:.2} | {:+.2} | {} | {} | {:.0} % |\n",
                kind.name(), x.count, psnr(rs), psnr(rg), gain, ssim(x.ssim_static), ssim(x.ssim_gen),
                100.0 * x.better as f64 / x.expressions.max(1) as f64
            );
            rows.push(serde_json::json!({
                "map": kind.name(), "region": name, "count": x.count, "rmse_neutral": rs, "rmse_networks": rg,
                "psnr_neutral": psnr(rs), "psnr_networks": psnr(rg), "gain_db": gain,
                "ssim_neutral": (x.ssim_count > 0).then(|| x.ssim_static / x.ssim_count as f64),
                "ssim_networks": (x.ssim_count > 0).then(|| x.ssim_gen / x.ssim_count as f64),
                "expressions_improved": x.better as f64 / x.expressions.max(1) as f64,
            }));
        }
    }
    let json = serde_json::json!({
        "dataset": ds.display_root(), "split": a.selection.split, "subjects": subjects.iter().map(|s| s.id.clone()).collect::<Vec<_>>(),
        "expressions": expressions, "network_resolution": r, "map_resolution": src, "region_threshold": a.selection.region_threshold,
        "upscaler": if nets.use_super_res { "super_res" } else { "lanczos3" }, "seconds": started.elapsed().as_secs_f64(),
        "network_ms_per_call": 1e3 * net_seconds / net_calls.max(1) as f64, "rows": rows,
    });
    match &a.out {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("{}: cannot create", d.display()))?;
            if let Some(e) = &example {
                let p = d.join(format!("example_{}.png", e.name));
                facerig_textures::io::write_png(&p, &e.strip(src, 160), facerig_textures::io::PngOptions::SRGB8)?;
                eprintln!("example: {}", p.display());
            }
            std::fs::write(d.join("eval.json"), serde_json::to_string_pretty(&json)? + "\n")?;
            std::fs::write(d.join("eval.md"), &md)?;
        }
        None => {}
    }
    print!("{md}");
    Ok(())
}

/// Example panels of one expression, for the docs: neutral, true and generated albedo, true
/// and generated displacement change (grey 0.5 = none, ±0.5 mm to black / white).
struct Example {
    name: String,
    compressed: usize,
    mask: Vec<bool>,
    panels: Vec<Vec<f32>>,
}

fn disp_panel(d: &[f32], neutral: &[f32]) -> Vec<f32> {
    let g: Vec<f32> = d.iter().zip(neutral).map(|(x, n)| (0.5 + (x - n)).clamp(0.0, 1.0)).collect();
    [g.clone(), g.clone(), g].concat()
}

impl Example {
    /// The panels side by side, `w × w` texels around the compressed region's centre.
    fn strip(&self, r: usize, w: usize) -> Texture {
        let (mut cx, mut cy, mut n) = (0usize, 0usize, 0usize);
        for (j, _) in self.mask.iter().enumerate().filter(|(_, &m)| m) {
            cx += j % r;
            cy += j / r;
            n += 1;
        }
        let n = n.max(1);
        let x0 = (cx / n).saturating_sub(w / 2).min(r - w);
        let y0 = (cy / n).saturating_sub(w / 2).min(r - w);
        let k = self.panels.len();
        let mut data = vec![0.0f32; w * k * w * 3];
        for (p, panel) in self.panels.iter().enumerate() {
            for y in 0..w {
                for x in 0..w {
                    for c in 0..3 {
                        data[(y * w * k + p * w + x) * 3 + c] = panel[c * r * r + (y0 + y) * r + x0 + x];
                    }
                }
            }
        }
        Texture::from_data(w * k, w, 3, data)
    }
}
