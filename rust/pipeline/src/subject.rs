//! Stages 2–4 and 6: the neutral (scan or sampled identity), the blendshapes (the method
//! registry), assembly, and the rig in memory. A [`Subject`] carries what they computed,
//! so later stages (the dynamic textures) take the rig's geometry from it instead of
//! rebuilding it.

use crate::register::read_neutral;
use crate::spec::{GenerateSpec, Method};
use anyhow::{bail, Context, Result};
use facerig_core::identity::sample_identity;
use facerig_core::rig::Rig;
use facerig_core::template::{Blendshape, Template, DELTA_THRESHOLD_CM};
use facerig_core::Progress;
use facerig_fit::{sparse_shapes, Transfer};
use glam::Vec3;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;
use std::time::Instant;

/// The subject's rig, built in memory, and what it was made from.
pub struct Subject {
    pub rig: Rig,
    /// report.json["assembly"]: the secondary parts' fit, drive and checks.
    pub assembly: serde_json::Value,
    /// Layer `inputs` (strings) and the report's view of them.
    pub inputs: BTreeMap<String, String>,
    pub inputs_json: serde_json::Value,
    pub timings: BTreeMap<&'static str, f64>,
    /// The rig's neutral and blendshapes in template vertex order, made once from the
    /// rig's meshes (see [`Subject::geometry`]).
    geometry: OnceLock<(Vec<Vec3>, Vec<Blendshape>)>,
    /// The template's vertex count (the length of the geometry's neutral).
    vertex_count: usize,
}

impl Subject {
    /// The rig's neutral (template vertex order) and blendshapes (sparse over template
    /// ids), from each mesh's own points: what the rig evaluates, assembly included. It is
    /// taken from the rig, not from assembly's output, because the rig is what the USD
    /// file holds (the dynamic textures' influence must be the file's shapes'); computed
    /// on first use and kept.
    pub fn geometry(&self) -> &(Vec<Vec3>, Vec<Blendshape>) {
        self.geometry.get_or_init(|| rig_geometry(&self.rig, self.vertex_count))
    }
}

/// See [`Subject::geometry`].
fn rig_geometry(rig: &Rig, vertex_count: usize) -> (Vec<Vec3>, Vec<Blendshape>) {
    let mut neutral = vec![Vec3::ZERO; vertex_count];
    let mut shapes: Vec<Blendshape> =
        rig.blendshape_names.iter().map(|n| Blendshape { name: n.clone(), indices: Vec::new(), deltas: Vec::new() }).collect();
    for m in &rig.meshes {
        for k in 0..m.own_points {
            neutral[m.template_vertices[k] as usize] = m.points[k];
        }
        for s in &m.shapes {
            let b = &mut shapes[s.blendshape];
            for (&p, &d) in s.point_indices.iter().zip(&s.offsets) {
                if (p as usize) < m.own_points {
                    b.indices.push(m.template_vertices[p as usize]);
                    b.deltas.push(d);
                }
            }
        }
    }
    (neutral, shapes)
}

/// The neutral (scan or sample), checked, its blendshapes by the spec's method, assembly,
/// the rig, and the iris colour.
pub fn build_subject(template: &Template, spec: &GenerateSpec, progress: &dyn Progress) -> Result<Subject> {
    spec.check()?;
    let mut timings = BTreeMap::new();
    let t0 = Instant::now();
    let (neutral, inputs, subject_json) = match &spec.scan {
        Some(path) => {
            let n = read_neutral(template, path, spec.register, spec.landmarks.as_deref(), &spec.registration(), progress)?;
            (n.positions, n.inputs, n.report)
        }
        None => {
            let (seed, sigma) = spec.seed_sigma();
            let (_, mesh) = sample_identity(template, seed, sigma);
            let inputs = BTreeMap::from([("scan".to_owned(), format!("sampled identity (seed {seed}, sigma {sigma})"))]);
            (mesh.positions, inputs, serde_json::json!({ "sampled_identity": { "seed": seed, "sigma": sigma } }))
        }
    };
    timings.insert("neutral_s", t0.elapsed().as_secs_f64());

    let what = match &spec.scan {
        Some(p) => p.display().to_string(),
        None => "the sampled identity".into(),
    };
    // Assembly's template-side preparation needs no shapes: it runs beside the networks
    // (on a second core), and `finish_subject`'s assembly starts from it.
    let t0 = Instant::now();
    let (shapes, prepared) = rayon::join(
        || {
            let shapes = blendshapes(template, spec.blendshapes, &neutral, spec.models.as_deref(), &what);
            (shapes, t0.elapsed().as_secs_f64())
        },
        || facerig_assembly::prepare(template),
    );
    let ((shapes, identity), blendshapes_s) = (shapes.0?, shapes.1);
    prepared.with_context(|| what.clone())?;
    timings.insert("blendshapes_s", blendshapes_s);
    let mut subject = finish_subject(template, &neutral, &shapes, spec.blendshapes.name(), &what, inputs, subject_json, timings)?;
    if let Some(identity) = identity {
        subject.inputs_json["identity"] = identity;
    }
    facerig_assembly::iris::set_iris(&mut subject.rig, spec.iris).map_err(anyhow::Error::msg)?;
    subject.assembly["iris"] = spec.iris.name().into();
    Ok(subject)
}

/// The method registry's dispatch: the subject's blendshapes by `method`, and for the
/// learned methods what the networks saw of the identity (report.json's
/// `inputs.identity`: its MAP fit, Mahalanobis distance and whether it lies beyond the
/// training range, which is also a warning).
pub fn blendshapes<'t>(
    template: &'t Template,
    method: Method,
    neutral: &[Vec3],
    models: Option<&Path>,
    what: &str,
) -> Result<(Cow<'t, [Blendshape]>, Option<serde_json::Value>)> {
    Ok(match method {
        Method::Template => (Cow::Borrowed(&template.blendshapes[..]), None),
        Method::Dt => {
            let transfer = Transfer::for_template(template, neutral).with_context(|| what.to_owned())?;
            let names = template.blendshape_names();
            (Cow::Owned(sparse_shapes(&names, &transfer.transfer_shapes(&template.blendshapes), DELTA_THRESHOLD_CM)), None)
        }
        Method::Learned | Method::LearnedEstimation | Method::LearnedCompact => {
            let dir = facerig_nets::models_dir(models)?;
            let stage = method.stage().expect("a learned method");
            // Only the networks the stage runs (the default compact one reads no generator).
            let predictor = facerig_nets::Predictor::load_for(template, &dir, stage)?;
            if !predictor.has(stage) {
                bail!("--blendshapes {}: its network is not in {}", method.name(), dir.display());
            }
            let identity = predictor.identity_input(template, neutral).with_context(|| what.to_owned())?;
            if let Some(w) = identity.warning() {
                eprintln!("warning: {what}: {w}");
            }
            let shapes = predictor.predict_for(template, &identity, stage).with_context(|| what.to_owned())?;
            (Cow::Owned(shapes), Some(identity.report(&predictor.identity)))
        }
    })
}

/// Builds the rig from a neutral and its blendshapes, with what the report says of it
/// (`generate`, and `fit`'s example-based rig).
#[allow(clippy::too_many_arguments)]
pub fn finish_subject(
    template: &Template,
    neutral: &[Vec3],
    shapes: &[Blendshape],
    method: &str,
    what: &str,
    mut inputs: BTreeMap<String, String>,
    subject_json: serde_json::Value,
    mut timings: BTreeMap<&'static str, f64>,
) -> Result<Subject> {
    // Assembly: the secondary parts are recomputed from the neutral's skin (a scan's
    // own secondary parts may be anything) and driven by each shape's face motion,
    // replacing whatever the blendshape method put on them (docs/assembly.md).
    let t0 = Instant::now();
    let assembled = facerig_assembly::assemble_and_check(template, neutral, shapes).with_context(|| what.to_owned())?;
    timings.insert("assembly_s", t0.elapsed().as_secs_f64());
    for w in &assembled.warnings {
        eprintln!("warning: {what}: {w}");
    }
    let (neutral, shapes) = (&assembled.assembly.neutral.positions, &assembled.assembly.shapes);
    let t0 = Instant::now();
    let rig = Rig::build(template, neutral, shapes, method).with_context(|| what.to_owned())?;
    timings.insert("rig_s", t0.elapsed().as_secs_f64());
    inputs.insert("template".into(), rig.template_id.clone());
    inputs.insert("blendshapes".into(), method.into());
    let inputs_json = serde_json::json!({
        "subject": subject_json,
        "template": { "id": rig.template_id, "digest": template.digest },
        "blendshapes": method,
    });
    Ok(Subject { rig, assembly: assembled.report, inputs, inputs_json, timings, geometry: OnceLock::new(), vertex_count: template.vertex_count() })
}
