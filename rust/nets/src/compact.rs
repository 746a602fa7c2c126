//! The compact variant (scripts/facerig_train/compact.py): identity coefficients of the
//! neutral → a shared identity code `g(c)` → per shape a reduced-rank map to its offsets on
//! the template shape's face-region support, `ΔS_i = b_i + Σ_k (A_i g(c) + a_i)_k U_ik`, with
//! `g(c) = P c` (`activation: linear`) or `tanh(P c + p)` (`activation: tanh`, a hidden layer:
//! the population's personalization is a tanh perceptron of the identity, docs/synth.md).

use crate::face::face_deltas;
use crate::NetsError;
use facerig_core::Template;
use glam::Vec3;
use std::path::Path;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CompactConfig {
    pub kind: String,
    pub shapes: usize,
    pub rank: usize,
    pub bottleneck: usize,
    /// `linear` (files written before issue 24 have no such key) or `tanh`.
    #[serde(default = "linear")]
    pub activation: String,
    pub identity: usize,
    pub face_vertices: [u32; 2],
    pub active: Vec<bool>,
}

fn linear() -> String {
    "linear".to_owned()
}

pub struct Compact {
    pub config: CompactConfig,
    p_mat: Vec<f32>,
    /// The hidden layer's bias (`tanh` only).
    p_bias: Option<Vec<f32>>,
    a_mat: Vec<f32>,
    a_vec: Vec<f32>,
    u: Vec<f32>,
    b: Vec<f32>,
    /// (shape, face vertex) of each support entry, shape-major, vertices ascending.
    entries: Vec<(usize, usize)>,
}

fn tensor_f32(
    st: &safetensors::SafeTensors,
    name: &str,
    shape: &[usize],
    path: &Path,
) -> Result<Vec<f32>, NetsError> {
    let bad = |message: String| NetsError::Model {
        path: path.to_owned(),
        message,
    };
    let t = st.tensor(name).map_err(|e| bad(format!("{name}: {e}")))?;
    if t.shape() != shape {
        return Err(bad(format!(
            "{name}: shape {:?}, expected {shape:?}",
            t.shape()
        )));
    }
    let d = t.data();
    Ok(match t.dtype() {
        safetensors::Dtype::F32 => d
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        safetensors::Dtype::F16 => d
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        other => return Err(bad(format!("{name}: dtype {other:?}"))),
    })
}

impl Compact {
    pub fn load(path: &Path, template: &Template) -> Result<Compact, NetsError> {
        let bytes = std::fs::read(path).map_err(|source| NetsError::Io {
            path: path.to_owned(),
            source,
        })?;
        let file = crate::model::NetworkFile::from_bytes(bytes.clone(), path)?;
        let bad = |message: String| NetsError::Model {
            path: path.to_owned(),
            message,
        };
        let config: CompactConfig = serde_json::from_value(file.config.clone())
            .map_err(|e| bad(format!("compact config: {e}")))?;
        if config.kind != "compact" {
            return Err(bad(format!(
                "a {} network, not the compact variant",
                config.kind
            )));
        }
        let face = config.face_vertices[0]..config.face_vertices[1];
        let deltas = face_deltas(template, &face);
        if deltas.len() != config.shapes || template.identity_count != config.identity {
            return Err(bad(format!(
                "{} shapes and {} identity modes; the template has {} and {}",
                config.shapes,
                config.identity,
                deltas.len(),
                template.identity_count
            )));
        }
        let entries: Vec<(usize, usize)> = deltas
            .iter()
            .enumerate()
            .flat_map(|(i, d)| {
                d.iter()
                    .enumerate()
                    .filter(|(_, v)| **v != Vec3::ZERO)
                    .map(move |(x, _)| (i, x))
            })
            .collect();
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        Compact::from_tensors(&st, config, entries, path)
    }

    /// The network from its tensors (`P`, `A`, `a`, `U`, `b`, and `p` for `tanh`), with the
    /// (shape, face vertex) of each support entry, shape-major, vertices ascending (what
    /// [`Compact::load`] rebuilds from the template; the parity test gives its own).
    pub fn from_tensors(
        st: &safetensors::SafeTensors,
        config: CompactConfig,
        entries: Vec<(usize, usize)>,
        path: &Path,
    ) -> Result<Compact, NetsError> {
        let bad = |message: String| NetsError::Model {
            path: path.to_owned(),
            message,
        };
        let v = config.face_vertices[1].saturating_sub(config.face_vertices[0]) as usize;
        if let Some(&(i, x)) = entries
            .iter()
            .find(|&&(i, x)| i >= config.shapes || x >= v)
        {
            return Err(bad(format!(
                "support entry (shape {i}, vertex {x}) outside {} shapes × {v} face vertices",
                config.shapes
            )));
        }
        if config.active.len() != config.shapes {
            return Err(bad(format!(
                "{} active flags for {} shapes",
                config.active.len(),
                config.shapes
            )));
        }
        let (n, k, d, q, nnz) = (
            config.shapes,
            config.rank,
            config.identity,
            config.bottleneck,
            entries.len(),
        );
        let p_bias = match config.activation.as_str() {
            "linear" => None,
            "tanh" => Some(tensor_f32(st, "p", &[q], path)?),
            other => return Err(bad(format!("activation {other:?}: expected linear or tanh"))),
        };
        Ok(Compact {
            p_mat: tensor_f32(st, "P", &[q, d], path)?,
            p_bias,
            a_mat: tensor_f32(st, "A", &[n, k, q], path)?,
            a_vec: tensor_f32(st, "a", &[n, k], path)?,
            u: tensor_f32(st, "U", &[k, 3, nnz], path)?,
            b: tensor_f32(st, "b", &[3, nnz], path)?,
            config,
            entries,
        })
    }

    /// Face-region offsets `[N][V]` (cm) for the identity coefficients `c` (the
    /// predictor's [`crate::face::IdentityInput`]).
    pub fn offsets(&self, c: &[f32]) -> Result<Vec<Vec<Vec3>>, NetsError> {
        if c.len() != self.config.identity {
            return Err(NetsError::Invalid(format!("{} identity coefficients, the compact variant takes {}", c.len(), self.config.identity)));
        }
        let (n, k, d, q) = (
            self.config.shapes,
            self.config.rank,
            self.config.identity,
            self.config.bottleneck,
        );
        let pc: Vec<f32> = (0..q)
            .map(|r| {
                let g = (0..d).map(|j| self.p_mat[r * d + j] * c[j]).sum::<f32>();
                match &self.p_bias {
                    Some(p) => (g + p[r]).tanh(),
                    None => g,
                }
            })
            .collect();
        let h: Vec<f32> = (0..n * k)
            .map(|r| self.a_vec[r] + (0..q).map(|j| self.a_mat[r * q + j] * pc[j]).sum::<f32>())
            .collect();
        let v = (self.config.face_vertices[1] - self.config.face_vertices[0]) as usize;
        let mut out = vec![vec![Vec3::ZERO; v]; n];
        let nnz = self.entries.len();
        for (e, &(i, x)) in self.entries.iter().enumerate() {
            if !self.config.active[i] {
                continue;
            }
            let mut p = [0.0f32; 3];
            for (c, pc) in p.iter_mut().enumerate() {
                let mut s = self.b[c * nnz + e];
                for q in 0..k {
                    s += h[i * k + q] * self.u[(q * 3 + c) * nnz + e];
                }
                *pc = s;
            }
            out[i][x] = Vec3::from_array(p);
        }
        Ok(out)
    }
}
