//! The networks of `scripts/facerig_train/model.py`, in candle, for inference. Layer
//! names are the PyTorch state-dict names; the layout comes from the config JSON that the
//! export stores in each safetensors file (`facerig_config`).
//!
//! Transposed 4×4 stride-2 convolutions run as four 2×2 convolutions (one per output
//! phase) interleaved into the output, which uses candle's im2col + matrix-multiply
//! convolution instead of its direct transposed-convolution loop
//! ([`UpsampleImpl::Phases`]; `Native` keeps candle's `conv_transpose2d`, for comparison).

use crate::NetsError;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use std::path::Path;

pub const NORM_EPS: f64 = 1e-5;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeneratorConfig {
    pub kind: String,
    pub resolution: usize,
    pub shapes: usize,
    pub branches: Vec<Vec<usize>>,
    pub active: Vec<bool>,
    pub residual: bool,
    /// Outputs multiplied by a stored `[N, R, R]` support mask (`mask`).
    #[serde(default)]
    pub masked: bool,
    pub in_scale: f64,
    pub out_scale: f64,
    pub enc_channels: Vec<usize>,
    pub enc_res_blocks: usize,
    pub code: usize,
    pub dec_channels: Vec<usize>,
    pub dec_res_blocks: usize,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WeightPredictorConfig {
    pub kind: String,
    pub resolution: usize,
    pub shapes: usize,
    pub in_scale: f64,
    pub enc_channels: Vec<usize>,
    pub hidden: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum UpsampleImpl {
    /// Four 2×2 convolutions, one per output phase (fast path).
    #[default]
    Phases,
    /// candle's `conv_transpose2d`.
    Native,
}

pub(crate) struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
}

impl Conv {
    pub(crate) fn load(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
    ) -> candle_core::Result<Conv> {
        let weight = vb.get((c_out, c_in, k, k), "weight")?;
        let bias = vb.get(c_out, "bias")?.reshape((1, c_out, 1, 1))?;
        Ok(Conv {
            weight,
            bias,
            stride,
            padding,
        })
    }
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?
            .broadcast_add(&self.bias)
    }
}

/// `ConvTranspose2d(c_in, c_out, 4, stride 2, padding 1)`.
pub(crate) struct ConvT {
    /// PyTorch layout `[c_in, c_out, 4, 4]`.
    weight: Tensor,
    /// Per output phase (py, px): a `[c_out, c_in, 2, 2]` convolution kernel.
    phases: [Tensor; 4],
    bias: Tensor,
    imp: UpsampleImpl,
}

impl ConvT {
    pub(crate) fn load(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        imp: UpsampleImpl,
    ) -> candle_core::Result<ConvT> {
        let weight = vb.get((c_in, c_out, 4, 4), "weight")?;
        let bias = vb.get(c_out, "bias")?.reshape((1, c_out, 1, 1))?;
        // Output row 2m + py reads input rows (m − 1, m) with kernel rows (3, 1) for py = 0,
        // and (m, m + 1) with kernel rows (2, 0) for py = 1; likewise for columns.
        let taps = |p: usize| -> [usize; 2] {
            if p == 0 {
                [3, 1]
            } else {
                [2, 0]
            }
        };
        let wt = weight.transpose(0, 1)?.contiguous()?; // [c_out, c_in, 4, 4]
        let mut phases = Vec::with_capacity(4);
        for py in 0..2 {
            for px in 0..2 {
                let [a0, a1] = taps(py);
                let [b0, b1] = taps(px);
                let rows: Vec<Tensor> = [a0, a1]
                    .iter()
                    .map(|&ky| {
                        let cols: Vec<Tensor> = [b0, b1]
                            .iter()
                            .map(|&kx| wt.narrow(2, ky, 1)?.narrow(3, kx, 1))
                            .collect::<candle_core::Result<_>>()?;
                        Tensor::cat(&cols, 3)
                    })
                    .collect::<candle_core::Result<_>>()?;
                phases.push(Tensor::cat(&rows, 2)?.contiguous()?);
            }
        }
        let phases: [Tensor; 4] = phases.try_into().expect("four phases");
        Ok(ConvT {
            weight,
            phases,
            bias,
            imp,
        })
    }

    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self.imp {
            UpsampleImpl::Native => x
                .conv_transpose2d(&self.weight, 1, 0, 2, 1)?
                .broadcast_add(&self.bias),
            UpsampleImpl::Phases => {
                let (b, _, h, w) = x.dims4()?;
                // Pad once on every side; phase (py, px) reads the window starting at (py, px).
                let xp = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?;
                let mut rows = Vec::with_capacity(2);
                for py in 0..2 {
                    let mut cols = Vec::with_capacity(2);
                    for px in 0..2 {
                        let win = xp.narrow(2, py, h + 1)?.narrow(3, px, w + 1)?;
                        cols.push(win.conv2d(&self.phases[2 * py + px], 0, 1, 1, 1)?);
                    }
                    rows.push(Tensor::stack(&cols, 4)?); // [b, c, h, w, 2 (px)]
                }
                let y = Tensor::stack(&rows, 3)?; // [b, c, h, 2 (py), w, 2 (px)]
                let c = y.dim(1)?;
                y.reshape((b, c, 2 * h, 2 * w))?.broadcast_add(&self.bias)
            }
        }
    }
}

pub(crate) struct ResBlock {
    conv1: Conv,
    norm1: candle_nn::GroupNorm,
    conv2: Conv,
    norm2: candle_nn::GroupNorm,
}

impl ResBlock {
    pub(crate) fn load(vb: VarBuilder, ch: usize) -> candle_core::Result<ResBlock> {
        Ok(ResBlock {
            conv1: Conv::load(vb.pp("conv1"), ch, ch, 3, 1, 1)?,
            norm1: candle_nn::group_norm(ch, ch, NORM_EPS, vb.pp("norm1"))?,
            conv2: Conv::load(vb.pp("conv2"), ch, ch, 3, 1, 1)?,
            norm2: candle_nn::group_norm(ch, ch, NORM_EPS, vb.pp("norm2"))?,
        })
    }
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.norm1.forward(&self.conv1.forward(x)?)?.relu()?;
        x + self.norm2.forward(&self.conv2.forward(&h)?)?
    }
}

struct Encoder {
    down: Vec<Conv>,
    res: Vec<ResBlock>,
    fc: candle_nn::Linear,
}

impl Encoder {
    fn load(
        vb: VarBuilder,
        c_in: usize,
        channels: &[usize],
        res_blocks: usize,
        code: usize,
    ) -> candle_core::Result<Encoder> {
        let mut down = Vec::new();
        let mut prev = c_in;
        for (k, &ch) in channels.iter().enumerate() {
            down.push(Conv::load(vb.pp("down").pp(k), prev, ch, 4, 2, 1)?);
            prev = ch;
        }
        let res = (0..res_blocks)
            .map(|k| ResBlock::load(vb.pp("res").pp(k), prev))
            .collect::<candle_core::Result<_>>()?;
        let fc = candle_nn::linear(prev * 16, code, vb.pp("fc"))?;
        Ok(Encoder { down, res, fc })
    }
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = x.clone();
        for conv in &self.down {
            x = conv.forward(&x)?.relu()?;
        }
        for block in &self.res {
            x = block.forward(&x)?;
        }
        self.fc.forward(&x.flatten_from(1)?)?.relu()
    }
}

struct Decoder {
    fc: candle_nn::Linear,
    start: usize,
    res: Vec<ResBlock>,
    up: Vec<ConvT>,
}

impl Decoder {
    fn load(
        vb: VarBuilder,
        code: usize,
        channels: &[usize],
        res_blocks: usize,
        out: usize,
        imp: UpsampleImpl,
    ) -> candle_core::Result<Decoder> {
        let fc = candle_nn::linear(code, channels[0] * 16, vb.pp("fc"))?;
        let res = (0..res_blocks)
            .map(|k| ResBlock::load(vb.pp("res").pp(k), channels[0]))
            .collect::<candle_core::Result<_>>()?;
        let mut outs = channels[1..].to_vec();
        outs.push(out);
        let up = channels
            .iter()
            .zip(&outs)
            .enumerate()
            .map(|(k, (&a, &b))| ConvT::load(vb.pp("up").pp(k), a, b, imp))
            .collect::<candle_core::Result<_>>()?;
        Ok(Decoder {
            fc,
            start: channels[0],
            res,
            up,
        })
    }
    fn forward(&self, z: &Tensor) -> candle_core::Result<Tensor> {
        let b = z.dim(0)?;
        let mut x = self.fc.forward(z)?.relu()?.reshape((b, self.start, 4, 4))?;
        for block in &self.res {
            x = block.forward(&x)?;
        }
        let last = self.up.len() - 1;
        for (k, conv) in self.up.iter().enumerate() {
            x = conv.forward(&x)?;
            if k < last {
                x = x.relu()?;
            }
        }
        Ok(x)
    }
}

fn check_resolution(resolution: usize, stages: usize, what: &str) -> Result<(), NetsError> {
    if resolution < 8 || !resolution.is_power_of_two() || 4usize << stages != resolution {
        return Err(NetsError::Invalid(format!(
            "{what}: {stages} stages for resolution {resolution} (needs 4·2^stages)"
        )));
    }
    Ok(())
}

/// The Blendshape Generator (or, with `residual`, the Tuning Stage generator).
pub struct Generator {
    pub config: GeneratorConfig,
    encoder: Encoder,
    decoders: Vec<Decoder>,
    inverse: Tensor,
    active: Tensor,
    mask: Option<Tensor>,
}

impl Generator {
    pub fn load(
        vb: VarBuilder,
        config: GeneratorConfig,
        imp: UpsampleImpl,
    ) -> Result<Generator, NetsError> {
        let c = &config;
        check_resolution(c.resolution, c.enc_channels.len(), "generator encoder")?;
        check_resolution(c.resolution, c.dec_channels.len(), "generator decoder")?;
        let mut order: Vec<usize> = c.branches.iter().flatten().copied().collect();
        let flat = order.clone();
        order.sort_unstable();
        if order != (0..c.shapes).collect::<Vec<_>>() || c.active.len() != c.shapes {
            return Err(NetsError::Invalid(
                "generator config: branches must partition the shapes".into(),
            ));
        }
        let mut inverse = vec![0u32; c.shapes];
        for (pos, &i) in flat.iter().enumerate() {
            inverse[i] = pos as u32;
        }
        let device = vb.device().clone();
        let extra = if c.residual { 3 * c.shapes } else { 0 };
        let encoder = Encoder::load(
            vb.pp("encoder"),
            3 + extra,
            &c.enc_channels,
            c.enc_res_blocks,
            c.code,
        )?;
        let decoders = c
            .branches
            .iter()
            .enumerate()
            .map(|(k, b)| {
                Decoder::load(
                    vb.pp("decoders").pp(k),
                    c.code,
                    &c.dec_channels,
                    c.dec_res_blocks,
                    3 * b.len(),
                    imp,
                )
            })
            .collect::<candle_core::Result<_>>()?;
        let inverse = Tensor::new(inverse.as_slice(), &device)?;
        let mask: Vec<f32> = c
            .active
            .iter()
            .map(|&a| if a { c.out_scale as f32 } else { 0.0 })
            .collect();
        let active = Tensor::new(mask.as_slice(), &device)?.reshape((1, c.shapes, 1, 1, 1))?;
        let mask = if c.masked {
            Some(
                vb.get((c.shapes, c.resolution, c.resolution), "mask")?
                    .reshape((1, c.shapes, 1, c.resolution, c.resolution))?,
            )
        } else {
            None
        };
        Ok(Generator {
            config,
            encoder,
            decoders,
            inverse,
            active,
            mask,
        })
    }

    /// `x` `[B, 3, R, R]` identity offsets (cm) → offsets `[B, N, 3, R, R]` (cm). The tuning
    /// generator also takes the Estimation Stage's offsets and returns them refined.
    pub fn forward(&self, x: &Tensor, initial: Option<&Tensor>) -> Result<Tensor, NetsError> {
        let c = &self.config;
        let (b, r) = (x.dim(0)?, c.resolution);
        let mut h = (x * c.in_scale)?;
        if c.residual {
            let initial = initial.ok_or_else(|| {
                NetsError::Invalid("the tuning generator needs the initial offsets".into())
            })?;
            h = Tensor::cat(
                &[
                    h,
                    (initial.reshape((b, 3 * c.shapes, r, r))? / c.out_scale)?,
                ],
                1,
            )?;
        }
        let code = self.encoder.forward(&h)?;
        let parts: Vec<Tensor> = self
            .decoders
            .iter()
            .map(|d| d.forward(&code)?.reshape((b, (), 3, r, r)))
            .collect::<candle_core::Result<_>>()?;
        let mut out = Tensor::cat(&parts, 1)?
            .index_select(&self.inverse, 1)?
            .broadcast_mul(&self.active)?;
        if let Some(m) = &self.mask {
            out = out.broadcast_mul(m)?;
        }
        Ok(match (c.residual, initial) {
            (true, Some(i)) => (i + out)?,
            _ => out,
        })
    }
}

/// The Blending Weight Predictor.
pub struct WeightPredictor {
    pub config: WeightPredictorConfig,
    encoder: Encoder,
    hidden: candle_nn::Linear,
    out: candle_nn::Linear,
}

impl WeightPredictor {
    pub fn load(
        vb: VarBuilder,
        config: WeightPredictorConfig,
    ) -> Result<WeightPredictor, NetsError> {
        check_resolution(
            config.resolution,
            config.enc_channels.len(),
            "weight predictor",
        )?;
        let encoder = Encoder::load(vb.pp("encoder"), 3, &config.enc_channels, 0, config.hidden)?;
        let hidden = candle_nn::linear(config.hidden, config.hidden, vb.pp("hidden"))?;
        let out = candle_nn::linear(config.hidden, config.shapes, vb.pp("out"))?;
        Ok(WeightPredictor {
            config,
            encoder,
            hidden,
            out,
        })
    }

    /// `x` `[B, 3, Rb, Rb]` expression offsets (cm) → weights `[B, N]` in (0, 1).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, NetsError> {
        let h = self.encoder.forward(&(x * self.config.in_scale)?)?;
        Ok(candle_nn::ops::sigmoid(
            &self.out.forward(&self.hidden.forward(&h)?.relu()?)?,
        )?)
    }
}

/// A network file as exported by `facerig_train.export.save`: the weights and the config.
pub struct NetworkFile {
    pub config: serde_json::Value,
    pub training: Option<serde_json::Value>,
    bytes: Vec<u8>,
}

impl NetworkFile {
    pub fn read(path: &Path) -> Result<NetworkFile, NetsError> {
        let bytes = std::fs::read(path).map_err(|source| NetsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(bytes, path)
    }

    pub fn from_bytes(bytes: Vec<u8>, path: &Path) -> Result<NetworkFile, NetsError> {
        let bad = |message: String| NetsError::Model {
            path: path.to_owned(),
            message,
        };
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let info = meta.metadata().clone().unwrap_or_default();
        let config = info
            .get("facerig_config")
            .ok_or_else(|| bad("no facerig_config metadata (not a facerig network)".into()))?;
        let config =
            serde_json::from_str(config).map_err(|e| bad(format!("bad facerig_config: {e}")))?;
        let training = info
            .get("facerig_training")
            .and_then(|t| serde_json::from_str(t).ok());
        Ok(NetworkFile {
            config,
            training,
            bytes,
        })
    }

    pub fn var_builder(&self, device: &Device) -> Result<VarBuilder<'static>, NetsError> {
        Ok(VarBuilder::from_buffered_safetensors(
            self.bytes.clone(),
            DType::F32,
            device,
        )?)
    }

    pub fn generator(
        &self,
        path: &Path,
        device: &Device,
        imp: UpsampleImpl,
    ) -> Result<Generator, NetsError> {
        let config: GeneratorConfig =
            serde_json::from_value(self.config.clone()).map_err(|e| NetsError::Model {
                path: path.to_owned(),
                message: format!("generator config: {e}"),
            })?;
        if config.kind != "generator" {
            return Err(NetsError::Model {
                path: path.to_owned(),
                message: format!("a {} network, not a generator", config.kind),
            });
        }
        Generator::load(self.var_builder(device)?, config, imp).map_err(|e| with_path(e, path))
    }

    pub fn weight_predictor(
        &self,
        path: &Path,
        device: &Device,
    ) -> Result<WeightPredictor, NetsError> {
        let config: WeightPredictorConfig =
            serde_json::from_value(self.config.clone()).map_err(|e| NetsError::Model {
                path: path.to_owned(),
                message: format!("weight predictor config: {e}"),
            })?;
        if config.kind != "weight_predictor" {
            return Err(NetsError::Model {
                path: path.to_owned(),
                message: format!("a {} network, not a weight predictor", config.kind),
            });
        }
        WeightPredictor::load(self.var_builder(device)?, config).map_err(|e| with_path(e, path))
    }
}

pub(crate) fn with_path(e: NetsError, path: &Path) -> NetsError {
    match e {
        NetsError::Candle(c) => NetsError::Model {
            path: path.to_owned(),
            message: c.to_string(),
        },
        NetsError::Invalid(m) => NetsError::Model {
            path: path.to_owned(),
            message: m,
        },
        other => other,
    }
}
