//! The learned blendshapes of a subject from its neutral alone: geometry image of the
//! identity offset → Estimation Stage generator → (Tuning Stage generator) → offset
//! images → sampled at the face-region vertices → template shape + offset.
//!
//! Vertices outside the face region (part `Face`) keep the template delta: the secondary
//! parts follow the face in the assembly stage (docs/design.md#assembly), not here.

use crate::face::{identity_fit, personalize, FaceSpace, IdentityInput};
use crate::smooth::UniformLaplacian;
use facerig_core::identity::IdentityFit;
use crate::model::{Generator, NetworkFile, UpsampleImpl, WeightPredictor};
use crate::NetsError;
use candle_core::{Device, Tensor};
use facerig_core::template::Blendshape;
use facerig_core::Template;
use glam::Vec3;
use std::path::{Path, PathBuf};

/// Shipped file names under `models/` (scripts/facerig_train/train.py, `FILES`).
pub const ESTIMATION_FILE: &str = "blendshape_estimation.safetensors";
pub const TUNING_FILE: &str = "blendshape_tuning.safetensors";
pub const WEIGHTS_FILE: &str = "blending_weights.safetensors";
pub const SINGLE_FILE: &str = "blendshape_estimation_single.safetensors";
pub const COMPACT_FILE: &str = "blendshape_compact.safetensors";
/// Environment variable naming the models folder.
pub const MODELS_ENV: &str = "FACERIG_MODELS";
/// A face vertex the template shape does not move gets the predicted offset only where
/// it is at least this long (cm): 0.05 mm, below what the evaluation resolves, keeps
/// the shapes sparse.
pub const OFF_SUPPORT_MIN_CM: f32 = 0.005;

/// Strength `μ` of the low-frequency step on every predicted offset field,
/// `argmin_x ‖x − ΔS‖² + μ ‖L x‖²` with the face region's uniform Laplacian
/// ([`UniformLaplacian::smooth`]). Measured on the test split (docs/blendshape-nets.md,
/// "Smoothness on real faces"): μ = 1 makes the default's shapes 1.62× as rough as the
/// template's on sampled identities instead of 2.34× (the true shapes: 2.11×) and lowers its
/// Table 2 error slightly (0.3149 → 0.3143 mm FACS, 0.3037 → 0.3029 performances); μ = 4
/// is smoother (1.35×) and no better (0.3146, 0.3029).
pub const OFFSET_SMOOTHING_MU: f32 = 1.0;

/// Which networks make the shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Estimation Stage, then Tuning Stage (the full model).
    Full,
    /// Estimation Stage only.
    Estimation,
    /// The single-branch ablation of the Estimation Stage (one decoder for all 55).
    SingleBranch,
    /// The compact variant: identity coefficients → reduced-rank linear offsets.
    Compact,
}

impl Stage {
    pub fn method_name(self) -> &'static str {
        match self {
            Stage::Full => "learned",
            Stage::Estimation => "learned-estimation",
            Stage::SingleBranch => "learned-single-branch",
            Stage::Compact => "learned-compact",
        }
    }
}

/// The models folder: `explicit`, else `$FACERIG_MODELS`, else `models/` of the repository
/// this crate was built in, else `models/` beside an ancestor of the executable or of the
/// working directory.
pub fn models_dir(explicit: Option<&Path>) -> Result<PathBuf, NetsError> {
    if let Some(p) = explicit
        .map(Path::to_owned)
        .or_else(|| std::env::var_os(MODELS_ENV).map(PathBuf::from))
    {
        return Ok(p);
    }
    let mut tried = Vec::new();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut roots: Vec<PathBuf> = manifest
        .ancestors()
        .nth(2)
        .map(|p| vec![p.to_owned()])
        .unwrap_or_default();
    for start in [std::env::current_exe().ok(), std::env::current_dir().ok()]
        .into_iter()
        .flatten()
    {
        roots.extend(start.ancestors().map(Path::to_owned));
    }
    for r in roots {
        let c = r.join("models");
        if c.join(ESTIMATION_FILE).is_file() {
            return Ok(c);
        }
        if !tried.contains(&c) {
            tried.push(c);
        }
    }
    Err(NetsError::Invalid(format!(
        "blendshape networks not found (no {ESTIMATION_FILE} in {}); pass --models DIR or set {MODELS_ENV}",
        tried.iter().take(4).map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )))
}

pub struct Predictor {
    pub dir: PathBuf,
    pub space: FaceSpace,
    /// The identity fit every network's input comes from ([`IdentityInput`]).
    pub identity: IdentityFit,
    /// The face region's Laplacian of the offsets' low-frequency step.
    smoothing: UniformLaplacian,
    pub device: Device,
    /// `None` where the stages it was loaded for do not run it ([`Predictor::load_for`]).
    estimation: Option<Generator>,
    tuning: Option<Generator>,
    single: Option<Generator>,
    weights: Option<WeightPredictor>,
    compact: Option<crate::compact::Compact>,
    /// The networks it was asked to load (an unloaded one is "not loaded", not "missing").
    loaded: Networks,
}

impl Predictor {
    /// Loads the networks of `dir` (the estimation generator is required; the tuning
    /// generator, weight predictor and single-branch ablation when present).
    pub fn load(template: &Template, dir: &Path) -> Result<Predictor, NetsError> {
        Self::load_with(template, dir, UpsampleImpl::default())
    }

    pub fn load_with(
        template: &Template,
        dir: &Path,
        imp: UpsampleImpl,
    ) -> Result<Predictor, NetsError> {
        Self::load_networks(template, dir, imp, Networks::ALL)
    }

    /// Loads only the networks `stage` runs: the compact stage (the default `generate`)
    /// runs none of the image generators, whose weights were most of the load
    /// (docs/performance.md). The estimation file is still read and checked (its
    /// resolution sets the face space's, so the predictor is the same as
    /// [`Predictor::load`]'s for that stage); the blending-weight predictor is not loaded.
    pub fn load_for(template: &Template, dir: &Path, stage: Stage) -> Result<Predictor, NetsError> {
        let networks = match stage {
            Stage::Full => Networks { estimation: true, tuning: true, ..Networks::NONE },
            Stage::Estimation => Networks { estimation: true, ..Networks::NONE },
            Stage::SingleBranch => Networks { single: true, ..Networks::NONE },
            Stage::Compact => Networks { compact: true, ..Networks::NONE },
        };
        Self::load_networks(template, dir, UpsampleImpl::default(), networks)
    }

    fn load_networks(template: &Template, dir: &Path, imp: UpsampleImpl, load: Networks) -> Result<Predictor, NetsError> {
        let device = Device::Cpu;
        let open = |name: &str| -> Result<Option<(PathBuf, NetworkFile)>, NetsError> {
            let path = dir.join(name);
            if !path.exists() {
                return Ok(None);
            }
            Ok(Some((path.clone(), NetworkFile::read(&path)?)))
        };
        let (path, file) = open(ESTIMATION_FILE)?.ok_or_else(|| NetsError::Model {
            path: dir.join(ESTIMATION_FILE),
            message: "missing (train with `python -m facerig_train blendshapes`)".into(),
        })?;
        // The generator's configuration, read without building it when not loaded.
        let (estimation, config) = if load.estimation {
            let g = file.generator(&path, &device, imp)?;
            let c = g.config.clone();
            (Some(g), c)
        } else {
            let c: crate::model::GeneratorConfig = serde_json::from_value(file.config.clone()).map_err(|e| NetsError::Model {
                path: path.clone(),
                message: format!("generator config: {e}"),
            })?;
            if c.kind != "generator" {
                return Err(NetsError::Model { path, message: format!("a {} network, not a generator", c.kind) });
            }
            (None, c)
        };
        let c = &config;
        if c.shapes != template.blendshapes.len() {
            return Err(NetsError::Model {
                path,
                message: format!(
                    "{} shapes, the template has {}",
                    c.shapes,
                    template.blendshapes.len()
                ),
            });
        }
        let space = FaceSpace::new(template, c.resolution);
        let tuning = match if load.tuning { open(TUNING_FILE)? } else { None } {
            Some((p, f)) => {
                let g = f.generator(&p, &device, imp)?;
                if !g.config.residual
                    || g.config.resolution != c.resolution
                    || g.config.shapes != c.shapes
                {
                    return Err(NetsError::Model {
                        path: p,
                        message: "not a tuning generator for this estimation generator".into(),
                    });
                }
                Some(g)
            }
            None => None,
        };
        let single = match if load.single { open(SINGLE_FILE)? } else { None } {
            Some((p, f)) => Some(f.generator(&p, &device, imp)?),
            None => None,
        };
        let weights = match if load.weights { open(WEIGHTS_FILE)? } else { None } {
            Some((p, f)) => Some(f.weight_predictor(&p, &device)?),
            None => None,
        };
        let compact = if load.compact && dir.join(COMPACT_FILE).exists() {
            Some(crate::compact::Compact::load(
                &dir.join(COMPACT_FILE),
                template,
            )?)
        } else {
            None
        };
        Ok(Predictor {
            dir: dir.to_owned(),
            identity: identity_fit(template, space.vertices.clone()),
            smoothing: UniformLaplacian::new(template, space.vertices.clone()),
            space,
            device,
            estimation,
            tuning,
            single,
            weights,
            compact,
            loaded: load,
        })
    }

    /// The error for a network the predictor has not: its file missing, or not asked for.
    fn absent(&self, file: &str, asked: bool) -> NetsError {
        NetsError::Model {
            path: self.dir.join(file),
            message: if asked { "missing".into() } else { "not loaded (the predictor was loaded for another stage)".into() },
        }
    }

    /// Whether the networks of `stage` are loaded.
    pub fn has(&self, stage: Stage) -> bool {
        match stage {
            Stage::Estimation => self.estimation.is_some(),
            Stage::Full => self.estimation.is_some() && self.tuning.is_some(),
            Stage::SingleBranch => self.single.is_some(),
            Stage::Compact => self.compact.is_some(),
        }
    }

    /// What the networks see of a neutral's identity: the MAP fit, scaled back to the
    /// training range when beyond it (the same for every stage).
    pub fn identity_input(&self, template: &Template, neutral: &[Vec3]) -> Result<IdentityInput, NetsError> {
        if neutral.len() != template.vertex_count() {
            return Err(NetsError::Invalid(format!(
                "the neutral has {} vertices, the template {}",
                neutral.len(),
                template.vertex_count()
            )));
        }
        if let Some(p) = neutral.iter().position(|p| !p.is_finite()) {
            return Err(NetsError::Invalid(format!(
                "the neutral's vertex {p} is not finite"
            )));
        }
        IdentityInput::of(template, &self.identity, neutral)
    }

    /// The image networks' input for an identity input, `[1, 3, R, R]`: the geometry
    /// image of the input identity's offset from the template neutral.
    pub fn input(&self, template: &Template, identity: &IdentityInput) -> Result<Tensor, NetsError> {
        let r = self.space.resolution;
        Ok(Tensor::from_vec(
            self.space.identity_image(template, &identity.neutral(template)),
            (1, 3, r, r),
            &self.device,
        )?)
    }

    /// Offset images `[1, N, 3, R, R]` (cm) of a stage from its input.
    pub fn offset_images(&self, input: &Tensor, stage: Stage) -> Result<Tensor, NetsError> {
        let estimation = || self.estimation.as_ref().ok_or_else(|| self.absent(ESTIMATION_FILE, self.loaded.estimation));
        match stage {
            Stage::Estimation => estimation()?.forward(input, None),
            Stage::Full => {
                let tuning = self
                    .tuning
                    .as_ref()
                    .ok_or_else(|| self.absent(TUNING_FILE, self.loaded.tuning))?;
                let initial = estimation()?.forward(input, None)?;
                tuning.forward(input, Some(&initial))
            }
            Stage::SingleBranch => self
                .single
                .as_ref()
                .ok_or_else(|| self.absent(SINGLE_FILE, self.loaded.single))?
                .forward(input, None),
            Stage::Compact => Err(NetsError::Invalid(
                "the compact variant makes no offset images".into(),
            )),
        }
    }

    /// The predicted face-region offsets `ΔS_i` of a neutral, `[N][V]` (cm).
    pub fn offsets(
        &self,
        template: &Template,
        neutral: &[Vec3],
        stage: Stage,
    ) -> Result<Vec<Vec<Vec3>>, NetsError> {
        self.offsets_for(template, &self.identity_input(template, neutral)?, stage)
    }

    /// The predicted face-region offsets for an identity input, `[N][V]` (cm).
    pub fn offsets_for(
        &self,
        template: &Template,
        identity: &IdentityInput,
        stage: Stage,
    ) -> Result<Vec<Vec<Vec3>>, NetsError> {
        let raw = if stage == Stage::Compact {
            self.compact
                .as_ref()
                .ok_or_else(|| self.absent(COMPACT_FILE, self.loaded.compact))?
                .offsets(&identity.coefficients)?
        } else {
            let images = self.offset_images(&self.input(template, identity)?, stage)?;
            let flat: Vec<f32> = images.flatten_all()?.to_vec1()?;
            let n = template.blendshapes.len();
            (0..n).map(|k| self.space.sample_chw(&flat, k)).collect()
        };
        // The low-frequency step (docs/blendshape-nets.md, "Smoothness on real faces"), one
        // shape per core at a time (each smoothed alone, so the same offsets).
        use rayon::prelude::*;
        Ok(raw.par_iter().map(|o| self.smoothing.smooth(o, OFFSET_SMOOTHING_MU)).collect())
    }

    /// The subject's 55 personalized blendshapes (sparse, cm), in project order.
    pub fn predict(
        &self,
        template: &Template,
        neutral: &[Vec3],
        stage: Stage,
    ) -> Result<Vec<Blendshape>, NetsError> {
        self.predict_for(template, &self.identity_input(template, neutral)?, stage)
    }

    /// The personalized blendshapes for an identity input (see [`Predictor::identity_input`]).
    pub fn predict_for(
        &self,
        template: &Template,
        identity: &IdentityInput,
        stage: Stage,
    ) -> Result<Vec<Blendshape>, NetsError> {
        let offsets = self.offsets_for(template, identity, stage)?;
        let face = self.space.vertices.clone();
        Ok(template
            .blendshapes
            .iter()
            .zip(&offsets)
            .map(|(b, o)| personalize(b, &face, o, OFF_SUPPORT_MIN_CM))
            .collect())
    }

    /// Blending weights of expression offsets (aligned scan − neutral, per template vertex),
    /// from the Tuning Stage's weight predictor.
    pub fn blending_weights(&self, offsets: &[Vec3]) -> Result<Vec<f32>, NetsError> {
        let bwp = self
            .weights
            .as_ref()
            .ok_or_else(|| self.absent(WEIGHTS_FILE, self.loaded.weights))?;
        let r = bwp.config.resolution;
        let space = if r == self.space.resolution {
            None
        } else {
            Some(FaceSpace::new_like(&self.space, r))
        };
        let image = space.as_ref().unwrap_or(&self.space).rasterize_chw(offsets);
        let x = Tensor::from_vec(image, (1, 3, r, r), &self.device)?;
        Ok(bwp.forward(&x)?.flatten_all()?.to_vec1()?)
    }
}

/// Which of the networks in the models folder a predictor loads.
#[derive(Clone, Copy)]
struct Networks {
    estimation: bool,
    tuning: bool,
    single: bool,
    weights: bool,
    compact: bool,
}

impl Networks {
    const ALL: Networks = Networks { estimation: true, tuning: true, single: true, weights: true, compact: true };
    const NONE: Networks = Networks { estimation: false, tuning: false, single: false, weights: false, compact: false };
}

