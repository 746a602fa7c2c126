//! The facerig-usd pipeline, one code path under every front: the CLI's `generate` and
//! `batch`, and the Python package's `facerig.generate` and `facerig.batch`.
//!
//! A [`GenerateSpec`] (plain serde data) goes through the stages in order —
//! scan → register ([`register`]) → identity and blendshapes ([`subject`], the method
//! registry [`spec::METHODS`]) → textures ([`textures`]) → assembly and the rig
//! ([`subject::finish_subject`]) → USD ([`output`]) — and [`Prepared::run`] writes the rig
//! folder as one transaction. [`batch`] runs many specs (a manifest) over one loaded
//! template.
//!
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! use facerig_pipeline::{prepare, Destination, GenerateSpec};
//! let spec = GenerateSpec { seed: Some(3), ..GenerateSpec::default() };
//! let prepared = prepare(&spec, Some(Destination::new("out/rig".as_ref())))?; // cheap checks, nothing loaded
//! let template = facerig_core::Template::load(&Default::default(), &facerig_core::Silent)?;
//! let generated = prepared.run(&template, &facerig_core::Silent)?;
//! println!("{}", generated.written.unwrap().rig.display());
//! # Ok(()) }
//! ```

pub mod batch;
pub mod output;
pub mod register;
pub mod spec;
pub mod subject;
pub mod textures;
pub mod util;

pub use output::{Albedo, Output, Written};
pub use spec::{GenerateSpec, Method, Textures, METHODS};
pub use subject::Subject;
pub use util::{hex, GENERATOR, VERSION};

use anyhow::{Context, Result};
use facerig_core::rig::Rig;
use facerig_core::{Progress, Template};
use facerig_textures::dynamic::set::DynamicSet;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Where a rig folder goes.
pub struct Destination<'a> {
    pub dir: &'a Path,
    /// Replace a folder that is not an earlier output.
    pub force: bool,
    /// Names the temporary folder (`.facerig-<cmd>-<pid>-…`): the command writing it.
    pub cmd: &'a str,
    /// More files written inside the transaction (the batch's record).
    pub extra: Vec<(&'a str, Vec<u8>)>,
}

impl<'a> Destination<'a> {
    pub fn new(dir: &'a Path) -> Destination<'a> {
        Destination { dir, force: false, cmd: "generate", extra: Vec::new() }
    }
}

/// A spec whose cheap checks passed: its albedo tiles and dynamic set opened, the
/// networks found, the output folder prepared. Nothing has been loaded or computed.
pub struct Prepared<'a> {
    spec: GenerateSpec,
    albedo: Albedo,
    dynamic: Option<DynamicSet>,
    texture_models: Option<PathBuf>,
    out: Option<(Output, Vec<(&'a str, Vec<u8>)>)>,
    started: Instant,
    /// Seconds the caller spent loading the template (report.json's `template_s`).
    pub template_s: Option<f64>,
}

/// What a run made.
pub struct Generated {
    /// The rig in memory, as written.
    pub rig: Rig,
    /// The rig layer's `customLayerData.inputs`.
    pub inputs: BTreeMap<String, String>,
    /// report.json["assembly"].
    pub assembly: serde_json::Value,
    /// The files, when a destination was given.
    pub written: Option<Written>,
}

/// The cheap checks first: nothing is loaded or written before they pass. The dynamic
/// textures (a set or the networks) are written into the output, so they need `out`.
pub fn prepare<'a>(spec: &GenerateSpec, out: Option<Destination<'a>>) -> Result<Prepared<'a>> {
    let started = Instant::now();
    spec.check()?;
    let mut albedo = facerig_usd_writer::textures::check_albedo(spec.albedo.as_deref())?;
    let dynamic = match &spec.dynamic_textures {
        Some(dir) => Some(textures::open_set(dir, &mut albedo)?),
        None => None,
    };
    let texture_models = match spec.texture_networks {
        true => Some(textures::check_networks(&albedo, spec.models.as_deref())?),
        false => None,
    };
    let out = match out {
        Some(d) => {
            Some((Output::prepare(d.dir, d.force, d.cmd)?, d.extra))
        }
        None => None,
    };
    if out.is_none() && spec.textures() != Textures::Static {
        anyhow::bail!("the dynamic textures are written into the rig's folder: they need an output folder");
    }
    Ok(Prepared { spec: spec.clone(), albedo, dynamic, texture_models, out, started, template_s: None })
}

impl Prepared<'_> {
    /// Runs the stages and, with a destination, writes the rig folder.
    pub fn run(mut self, template: &Template, progress: &dyn Progress) -> Result<Generated> {
        let mut subject = subject::build_subject(template, &self.spec, progress)?;
        if let Some(s) = self.template_s {
            subject.timings.insert("template_s", s);
        }
        // The networks' maps live in `_work` until the rig is written.
        let mut _work = None;
        if let Some((out, _)) = &self.out {
            if let Some(set) = &self.dynamic {
                let t0 = Instant::now();
                textures::add_to_rig(template, set, &mut subject, out.path())?;
                subject.timings.insert("dynamic_textures_s", t0.elapsed().as_secs_f64());
            }
            if let Some(models) = &self.texture_models {
                let t0 = Instant::now();
                let work = facerig_core::fsutil::Scratch::new("texture-nets").context("cannot make a temporary folder")?;
                let (set, report) = textures::network_set(template, &subject, &mut self.albedo, models, self.spec.texture_res, work.path())?;
                textures::add_to_rig(template, &set, &mut subject, out.path())?;
                subject.inputs_json["texture_networks"] = report;
                subject.timings.insert("texture_networks_s", t0.elapsed().as_secs_f64());
                _work = Some(work);
            }
        }
        let (inputs, _) = output::layer_inputs(&subject.inputs, &self.albedo)?;
        let assembly = subject.assembly.clone();
        match self.out {
            Some((out, extra)) => {
                let written = output::write_output(&mut subject, &self.albedo, out, self.spec.format, self.spec.shape_names, self.started, &extra)?;
                Ok(Generated { rig: subject.rig, inputs, assembly, written: Some(written) })
            }
            None => Ok(Generated { rig: subject.rig, inputs, assembly, written: None }),
        }
    }
}
