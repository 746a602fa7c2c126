//! `facerig-usd train-data` (the training pack for the PyTorch training package) and
//! `facerig-usd train` (a front for `python -m facerig_train`).

use super::TemplateArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use facerig_core::dataset::Dataset;
use facerig_nets::pack::{write_pack, PackOptions};
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainDataArgs {
    /// Capture database (its subjects/ only are read: neutrals, FACS scans, labels).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Geometry-image resolution of the generator.
    #[arg(long = "res", default_value_t = facerig_nets::DEFAULT_RESOLUTION)]
    pub resolution: usize,
    /// Geometry-image resolution of the blending weight predictor's input.
    #[arg(long = "bwp-res", default_value_t = facerig_nets::DEFAULT_BWP_RESOLUTION)]
    pub bwp_resolution: usize,
    /// Only the first N subjects.
    #[arg(long)]
    pub subjects: Option<usize>,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run_data(a: TrainDataArgs, t: &TemplateArgs) -> Result<()> {
    for (what, r) in [("--res", a.resolution), ("--bwp-res", a.bwp_resolution)] {
        if r < 8 || !r.is_power_of_two() {
            bail!("{what} {r}: must be a power of two ≥ 8 (the networks halve it down to 4×4)");
        }
    }
    let template = t.load()?;
    let dataset = Dataset::open(&a.dataset)?;
    let options = PackOptions { resolution: a.resolution, bwp_resolution: a.bwp_resolution, max_subjects: a.subjects };
    let t0 = std::time::Instant::now();
    let meta = write_pack(&template, &dataset, &options, &a.out, &crate::progress::Bar::default())
        .with_context(|| format!("{}: cannot write the training pack", a.out.display()))?;
    eprintln!(
        "{}: {} subjects, R {}, in {:.1} s",
        a.out.display(),
        meta.subjects.len(),
        meta.resolution,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

#[derive(Args)]
pub struct TrainArgs {
    /// What to train (only `blendshapes` for now).
    pub what: String,
    /// Arguments passed on to `python -m facerig_train <what>` (e.g. --dataset D --out models/).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

/// Runs the training package with `$FACERIG_TRAIN_PYTHON`, else `.venv-train/bin/python`
/// beside the repository, else `python3`.
pub fn run_train(a: TrainArgs) -> Result<()> {
    let repo = std::env::current_exe().ok().and_then(|e| e.ancestors().find(|p| p.join("scripts/facerig_train").is_dir()).map(PathBuf::from));
    let python = std::env::var_os("FACERIG_TRAIN_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        repo.as_ref().map(|r| r.join(".venv-train/bin/python")).filter(|p| p.exists()).unwrap_or_else(|| "python3".into())
    });
    let mut cmd = std::process::Command::new(&python);
    cmd.arg("-m").arg("facerig_train").arg(&a.what).args(&a.args);
    if let Some(r) = &repo {
        let mut path = std::ffi::OsString::from(r.join("scripts"));
        if let Some(old) = std::env::var_os("PYTHONPATH") {
            path.push(":");
            path.push(old);
        }
        cmd.env("PYTHONPATH", path);
    }
    if let Ok(exe) = std::env::current_exe() {
        cmd.env("FACERIG_USD", exe);
    }
    let status = cmd.status().with_context(|| format!("cannot run {} (create it with scripts/train-env.sh)", python.display()))?;
    if !status.success() {
        bail!("python -m facerig_train {} failed ({status})", a.what);
    }
    Ok(())
}
