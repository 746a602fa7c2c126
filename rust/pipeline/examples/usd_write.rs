//! Times the USD writer on the default rig (what `generate` with defaults builds), the
//! rig built once and written `--runs` times, for profiling and comparing the writer
//! without the rest of `generate` (docs/performance.md, "USD writer"):
//!
//! ```text
//! cargo run --release --ignore-rust-version -p facerig-pipeline --example usd_write -- \
//!     [--format usdc|usda] [--runs N] [--out DIR]
//! ```
//!
//! Prints, per run and as medians, the steps of `write_rig_timed` as `generate` calls it
//! (`report.json`'s `usd_author_s`, `usd_textures_s`, `usd_save_s`): the stage's authoring
//! (Rig → openusd stage), the generated textures' PNGs, the layer's save. The last run's
//! file is left in `--out` (default: a temporary folder, removed).

use facerig_core::{LoadOptions, Silent, Template};
use facerig_pipeline::{prepare, GenerateSpec};
use facerig_usd_writer::{write_rig_timed, Format, LayerInfo, WriteOptions};
use std::path::PathBuf;
use std::time::Instant;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    let mut format = Format::Usdc;
    let mut runs = 5usize;
    let mut out: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--format" => format = value()?.parse()?,
            "--runs" => runs = value()?.parse()?,
            "--out" => out = Some(value()?.into()),
            _ => return Err(format!("unknown argument {a:?} (expected --format, --runs, --out)").into()),
        }
    }
    if runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    let tmp = tempfile::tempdir()?;
    let dir = out.unwrap_or_else(|| tmp.path().to_owned());
    std::fs::create_dir_all(&dir)?;

    let t0 = Instant::now();
    let template = Template::load(&LoadOptions::default(), &Silent)?;
    let generated = prepare(&GenerateSpec::default(), None)?.run(&template, &Silent)?;
    eprintln!("default rig built in {:.2} s", t0.elapsed().as_secs_f64());
    let rig = &generated.rig;
    let info = LayerInfo { generator: "facerig-usd".into(), version: env!("CARGO_PKG_VERSION").into(), inputs: generated.inputs.clone() };
    let options = WriteOptions::default();
    let name = format!("rig.{}", format.extension());
    let path = dir.join(&name);

    let (mut author, mut textures, mut save, mut whole) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..runs {
        let t0 = Instant::now();
        let t = write_rig_timed(rig, &info, &path, &options)?;
        let w = t0.elapsed().as_secs_f64();
        println!(
            "run {k}: author {:.4} s, textures {:.4} s, save {:.4} s, author + save {:.4} s, whole call {w:.4} s",
            t.author_s,
            t.textures_s,
            t.save_s,
            t.author_s + t.save_s
        );
        author.push(t.author_s);
        textures.push(t.textures_s);
        save.push(t.save_s);
        whole.push(w);
    }
    let bytes = std::fs::metadata(&path)?.len();
    let both = author.iter().zip(&save).map(|(a, s)| a + s).collect();
    println!(
        "{} median of {runs}: author {:.4} s, textures {:.4} s, save {:.4} s, author + save {:.4} s, whole call {:.4} s; {bytes} bytes",
        format.extension(),
        median(author),
        median(textures),
        median(save),
        median(both),
        median(whole),
    );
    Ok(())
}
