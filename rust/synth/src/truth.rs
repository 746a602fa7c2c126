//! `truth/`: what the generator knows and no method may see — identity, the
//! personalized blendshapes, and the true weights and rigid motion of every scan. Only
//! the generator, its tests and the `truth` evaluation method use this module; the
//! training reader (`facerig_core::dataset::Dataset`) cannot reach these files.

use crate::perform::ScanTruth;
use crate::subject::Subject;
use crate::SynthError;
use facerig_core::template::Blendshape;
use glam::Vec3;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectTruthMeta {
    pub id: String,
    pub population_version: u32,
    pub identity: Vec<f32>,
    pub idiosyncratic: Vec<f32>,
    pub parameters: Vec<f32>,
    pub facs: BTreeMap<String, ScanTruth>,
    pub performance: BTreeMap<String, ScanTruth>,
}

#[derive(Clone, Debug)]
pub struct SubjectTruth {
    pub meta: SubjectTruthMeta,
    /// The noiseless neutral.
    pub neutral: Vec<Vec3>,
    /// The personalized blendshapes (sparse, cm).
    pub blendshapes: Vec<Blendshape>,
}

impl SubjectTruth {
    /// The generator's subject as it was written: enough to rebuild its noiseless
    /// expressions with `perform::expression`.
    pub fn subject(&self) -> Subject {
        Subject {
            id: self.meta.id.clone(),
            identity: self.meta.identity.clone(),
            idiosyncratic: self.meta.idiosyncratic.clone(),
            parameters: self.meta.parameters.clone(),
            neutral: self.neutral.clone(),
            blendshapes: self.blendshapes.clone(),
        }
    }
}

/// Reader of a database's `truth/` folder.
pub struct Truth {
    root: PathBuf,
}

impl Truth {
    pub fn open(dataset_root: &Path) -> Result<Truth, SynthError> {
        let root = dataset_root.join("truth");
        if !root.is_dir() {
            return Err(SynthError::Invalid { path: root, message: "no truth/ folder (not a synthetic database?)".into() });
        }
        Ok(Truth { root })
    }

    pub fn subject(&self, id: &str) -> Result<SubjectTruth, SynthError> {
        let dir = self.root.join(id);
        let json_path = dir.join("truth.json");
        let text = std::fs::read_to_string(&json_path).map_err(|e| SynthError::io(&json_path, e))?;
        let meta: SubjectTruthMeta = serde_json::from_str(&text)
            .map_err(|e| SynthError::Invalid { path: json_path.clone(), message: format!("bad JSON: {e}") })?;
        let st_path = dir.join("blendshapes.safetensors");
        let bytes = std::fs::read(&st_path).map_err(|e| SynthError::io(&st_path, e))?;
        let bad = |message: String| SynthError::Invalid { path: st_path.clone(), message };
        let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let names: Vec<String> = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("blendshape_names"))
            .and_then(|s| serde_json::from_str(s).ok())
            .ok_or_else(|| bad("metadata blendshape_names missing".into()))?;
        let tensor = |name: &str| st.tensor(name).map(|t| t.data().to_vec()).map_err(|e| bad(format!("{name}: {e}")));
        let neutral = bytemuck::pod_collect_to_vec(&tensor("neutral")?);
        let mut blendshapes = Vec::with_capacity(names.len());
        for name in names {
            let indices = bytemuck::pod_collect_to_vec(&tensor(&format!("{name}.indices"))?);
            let deltas = bytemuck::pod_collect_to_vec(&tensor(&format!("{name}.deltas"))?);
            blendshapes.push(Blendshape { name, indices, deltas });
        }
        Ok(SubjectTruth { meta, neutral, blendshapes })
    }
}

pub(crate) fn write_subject(
    dir: &Path,
    subject: &Subject,
    facs: BTreeMap<String, ScanTruth>,
    performance: BTreeMap<String, ScanTruth>,
) -> Result<(), SynthError> {
    std::fs::create_dir_all(dir).map_err(|e| SynthError::io(dir, e))?;
    let meta = SubjectTruthMeta {
        id: subject.id.clone(),
        population_version: crate::population::POPULATION_VERSION,
        identity: subject.identity.clone(),
        idiosyncratic: subject.idiosyncratic.clone(),
        parameters: subject.parameters.clone(),
        facs,
        performance,
    };
    let json_path = dir.join("truth.json");
    std::fs::write(&json_path, serde_json::to_string(&meta).expect("serializable")).map_err(|e| SynthError::io(&json_path, e))?;

    let st_path = dir.join("blendshapes.safetensors");
    let bad = |e: safetensors::SafeTensorError| SynthError::Invalid { path: st_path.clone(), message: e.to_string() };
    let mut views: Vec<(String, TensorView)> = Vec::new();
    views.push(("neutral".into(), TensorView::new(Dtype::F32, vec![subject.neutral.len(), 3], bytemuck::cast_slice(&subject.neutral)).map_err(bad)?));
    for b in &subject.blendshapes {
        views.push((format!("{}.indices", b.name), TensorView::new(Dtype::U32, vec![b.indices.len()], bytemuck::cast_slice(&b.indices)).map_err(bad)?));
        views.push((format!("{}.deltas", b.name), TensorView::new(Dtype::F32, vec![b.deltas.len(), 3], bytemuck::cast_slice(&b.deltas)).map_err(bad)?));
    }
    let names: Vec<&str> = subject.blendshapes.iter().map(|b| b.name.as_str()).collect();
    let metadata = std::collections::HashMap::from([("blendshape_names".to_owned(), serde_json::to_string(&names).unwrap())]);
    let bytes = safetensors::serialize(views, &Some(metadata)).map_err(bad)?;
    std::fs::write(&st_path, bytes).map_err(|e| SynthError::io(&st_path, e))
}
