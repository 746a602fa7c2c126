//! The networks of `scripts/facerig_train/model.py`, in candle, for inference. Layer
//! names are the PyTorch state-dict names; the layout comes from the config JSON that the
//! export stores in each safetensors file (`facerig_config`).
//!
//! The convolutions, instance norms and activations run on the project's own CPU
//! convolutions (`crate::conv`: implicit GEMM over pixel-major maps, transposed
//! convolutions as four 2×2 phase convolutions; [`UpsampleImpl::Phases`], the default);
//! `Native` runs every layer in candle (`conv2d`, `conv_transpose2d`, `GroupNorm`), the
//! reference the fast path is compared with. Linear layers and the generators' output
//! bookkeeping are candle's in both.

use crate::conv::{self, Act, Map};
use crate::NetsError;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;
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
    /// `crate::conv` (fast path): transposed convolutions as four 2×2 convolutions, one per
    /// output phase, every convolution an implicit GEMM.
    #[default]
    Phases,
    /// candle's own `conv2d`, `conv_transpose2d` and `GroupNorm`.
    Native,
}

fn values(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1()
}

fn to_maps(x: &Tensor) -> Result<Vec<Map>, NetsError> {
    Map::from_tensor(x)
}

pub(crate) struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
    fast: conv::Conv2d,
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
        let fast = conv::Conv2d::new(&values(&weight)?, &values(&bias)?, c_in, c_out, k, stride, padding)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        Ok(Conv {
            weight,
            bias,
            stride,
            padding,
            fast,
        })
    }
    /// candle's convolution (`UpsampleImpl::Native`).
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.conv2d(&self.weight, self.padding, self.stride, 1, 1)?
            .broadcast_add(&self.bias)
    }
    /// The fast path, with its activation.
    pub(crate) fn run(&self, x: &Map, act: Act) -> Result<Map, NetsError> {
        self.fast.forward(x, act)
    }
}

/// `ConvTranspose2d(c_in, c_out, 4, stride 2, padding 1)`.
pub(crate) struct ConvT {
    /// PyTorch layout `[c_in, c_out, 4, 4]`.
    weight: Tensor,
    bias: Tensor,
    fast: conv::ConvT2d,
}

impl ConvT {
    pub(crate) fn load(vb: VarBuilder, c_in: usize, c_out: usize) -> candle_core::Result<ConvT> {
        let weight = vb.get((c_in, c_out, 4, 4), "weight")?;
        let bias = vb.get(c_out, "bias")?.reshape((1, c_out, 1, 1))?;
        let fast = conv::ConvT2d::new(&values(&weight)?, &values(&bias)?, c_in, c_out)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        Ok(ConvT { weight, bias, fast })
    }

    /// candle's `conv_transpose2d` (`UpsampleImpl::Native`).
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.conv_transpose2d(&self.weight, 1, 0, 2, 1)?
            .broadcast_add(&self.bias)
    }

    /// The fast path (four phase convolutions), with its activation.
    pub(crate) fn run(&self, x: &Map, act: Act) -> Result<Map, NetsError> {
        self.fast.forward(x, act)
    }
}

pub(crate) struct ResBlock {
    conv1: Conv,
    norm1: candle_nn::GroupNorm,
    fast_norm1: conv::InstanceNorm,
    conv2: Conv,
    norm2: candle_nn::GroupNorm,
    fast_norm2: conv::InstanceNorm,
}

fn instance_norm(vb: VarBuilder, ch: usize) -> candle_core::Result<(candle_nn::GroupNorm, conv::InstanceNorm)> {
    let (g, b) = (vb.get(ch, "weight")?, vb.get(ch, "bias")?);
    let fast = conv::InstanceNorm::new(&values(&g)?, &values(&b)?, NORM_EPS).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    Ok((candle_nn::GroupNorm::new(g, b, ch, ch, NORM_EPS)?, fast))
}

impl ResBlock {
    pub(crate) fn load(vb: VarBuilder, ch: usize) -> candle_core::Result<ResBlock> {
        let (norm1, fast_norm1) = instance_norm(vb.pp("norm1"), ch)?;
        let (norm2, fast_norm2) = instance_norm(vb.pp("norm2"), ch)?;
        Ok(ResBlock {
            conv1: Conv::load(vb.pp("conv1"), ch, ch, 3, 1, 1)?,
            norm1,
            fast_norm1,
            conv2: Conv::load(vb.pp("conv2"), ch, ch, 3, 1, 1)?,
            norm2,
            fast_norm2,
        })
    }
    /// candle's layers (`UpsampleImpl::Native`).
    pub(crate) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.norm1.forward(&self.conv1.forward(x)?)?.relu()?;
        x + self.norm2.forward(&self.conv2.forward(&h)?)?
    }
    /// The fast path: each norm from its convolution's sums, the ReLU and the skip fused in.
    pub(crate) fn run(&self, x: &Map) -> Result<Map, NetsError> {
        let (mut h, s) = self.conv1.fast.forward_stats(x, Act::Identity)?;
        self.fast_norm1.apply(&mut h, &s, Act::Relu, None)?;
        let (mut y, s) = self.conv2.fast.forward_stats(&h, Act::Identity)?;
        self.fast_norm2.apply(&mut y, &s, Act::Identity, Some(x))?;
        Ok(y)
    }
}

struct Encoder {
    down: Vec<Conv>,
    res: Vec<ResBlock>,
    fc: candle_nn::Linear,
    imp: UpsampleImpl,
}

impl Encoder {
    fn load(
        vb: VarBuilder,
        c_in: usize,
        channels: &[usize],
        res_blocks: usize,
        code: usize,
        imp: UpsampleImpl,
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
        Ok(Encoder { down, res, fc, imp })
    }
    fn forward(&self, x: &Tensor) -> Result<Tensor, NetsError> {
        let x = match self.imp {
            UpsampleImpl::Native => {
                let mut x = x.clone();
                for conv in &self.down {
                    x = conv.forward(&x)?.relu()?;
                }
                for block in &self.res {
                    x = block.forward(&x)?;
                }
                x
            }
            UpsampleImpl::Phases => return self.run(to_maps(x)?, x.device()),
        };
        Ok(self.fc.forward(&x.flatten_from(1)?)?.relu()?)
    }
    /// The fast path: one map per image → codes `[B, code]`.
    fn run(&self, mut maps: Vec<Map>, device: &Device) -> Result<Tensor, NetsError> {
        for m in maps.iter_mut() {
            for conv in &self.down {
                *m = conv.run(m, Act::Relu)?;
            }
            for block in &self.res {
                *m = block.run(m)?;
            }
        }
        let x = Map::to_tensor(&maps, device)?;
        Ok(self.fc.forward(&x.flatten_from(1)?)?.relu()?)
    }
}

struct Decoder {
    fc: candle_nn::Linear,
    start: usize,
    res: Vec<ResBlock>,
    up: Vec<ConvT>,
    imp: UpsampleImpl,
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
            .map(|(k, (&a, &b))| ConvT::load(vb.pp("up").pp(k), a, b))
            .collect::<candle_core::Result<_>>()?;
        Ok(Decoder {
            fc,
            start: channels[0],
            res,
            up,
            imp,
        })
    }
    fn forward(&self, z: &Tensor) -> Result<Tensor, NetsError> {
        let b = z.dim(0)?;
        let x = self.fc.forward(z)?.relu()?.reshape((b, self.start, 4, 4))?;
        let last = self.up.len() - 1;
        match self.imp {
            UpsampleImpl::Native => {
                let mut x = x;
                for block in &self.res {
                    x = block.forward(&x)?;
                }
                for (k, conv) in self.up.iter().enumerate() {
                    x = conv.forward(&x)?;
                    if k < last {
                        x = x.relu()?;
                    }
                }
                Ok(x)
            }
            UpsampleImpl::Phases => Map::to_tensor(&self.run(&x)?, x.device()),
        }
    }
    /// The fast path: `[B, start, 4, 4]` → one output map per image.
    fn run(&self, x: &Tensor) -> Result<Vec<Map>, NetsError> {
        let last = self.up.len() - 1;
        let mut maps = to_maps(x)?;
        for m in maps.iter_mut() {
            for block in &self.res {
                *m = block.run(m)?;
            }
            for (k, conv) in self.up.iter().enumerate() {
                *m = conv.run(m, if k < last { Act::Relu } else { Act::Identity })?;
            }
        }
        Ok(maps)
    }
    /// The fast path from codes `[B, code]`.
    fn run_code(&self, z: &Tensor) -> Result<Vec<Map>, NetsError> {
        let b = z.dim(0)?;
        self.run(&self.fc.forward(z)?.relu()?.reshape((b, self.start, 4, 4))?)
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
    /// The fast path's output bookkeeping: each shape's (branch, place in it), its
    /// activity scale and its `[R, R]` support mask.
    slots: Vec<(usize, usize)>,
    active_scale: Vec<f32>,
    mask_values: Option<Vec<f32>>,
    imp: UpsampleImpl,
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
            imp,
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
        let mut slots = vec![(0, 0); c.shapes];
        for (k, b) in c.branches.iter().enumerate() {
            for (j, &i) in b.iter().enumerate() {
                slots[i] = (k, j);
            }
        }
        let active_scale = values(&active)?;
        let mask_values = mask.as_ref().map(values).transpose()?;
        Ok(Generator {
            config,
            encoder,
            decoders,
            inverse,
            active,
            mask,
            slots,
            active_scale,
            mask_values,
            imp,
        })
    }

    /// `x` `[B, 3, R, R]` identity offsets (cm) → offsets `[B, N, 3, R, R]` (cm). The tuning
    /// generator also takes the Estimation Stage's offsets and returns them refined.
    pub fn forward(&self, x: &Tensor, initial: Option<&Tensor>) -> Result<Tensor, NetsError> {
        let c = &self.config;
        let (b, r) = (x.dim(0)?, c.resolution);
        if c.residual && initial.is_none() {
            return Err(NetsError::Invalid("the tuning generator needs the initial offsets".into()));
        }
        if self.imp == UpsampleImpl::Phases {
            return self.run(x, initial);
        }
        let mut h = (x * c.in_scale)?;
        if c.residual {
            let initial = initial.expect("checked");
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
            .map(|d| Ok(d.forward(&code)?.reshape((b, (), 3, r, r))?))
            .collect::<Result<_, NetsError>>()?;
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

    /// The fast path: the input maps, both networks and the output bookkeeping (branch
    /// order, activity, mask, the tuning stage's residual) as one pass each, outside candle.
    fn run(&self, x: &Tensor, initial: Option<&Tensor>) -> Result<Tensor, NetsError> {
        let c = &self.config;
        let (b, ch, h, w) = x.dims4()?;
        let (r, n) = (c.resolution, c.shapes);
        if (ch, h, w) != (3, r, r) {
            return Err(NetsError::Invalid(format!("generator input [{b}, {ch}, {h}, {w}], expected [B, 3, {r}, {r}]")));
        }
        let plane = r * r;
        let xv = values(x)?;
        let init = match (c.residual, initial) {
            (true, Some(i)) => {
                if i.elem_count() != b * n * 3 * plane {
                    return Err(NetsError::Invalid(format!("initial offsets {:?}, expected [{b}, {n}, 3, {r}, {r}]", i.dims())));
                }
                Some(values(i)?)
            }
            _ => None,
        };
        let cin = 3 + if c.residual { 3 * n } else { 0 };
        let maps = (0..b)
            .map(|k| {
                let mut chw = Vec::with_capacity(cin * plane);
                chw.extend(xv[k * 3 * plane..(k + 1) * 3 * plane].iter().map(|v| v * c.in_scale as f32));
                if let Some(i) = &init {
                    chw.extend(i[k * 3 * n * plane..(k + 1) * 3 * n * plane].iter().map(|v| v / c.out_scale as f32));
                }
                Map::from_chw(&chw, cin, r, r)
            })
            .collect();
        let code = self.encoder.run(maps, x.device())?;
        let parts: Vec<Vec<Map>> = self.decoders.iter().map(|d| d.run_code(&code)).collect::<Result<_, _>>()?;
        // Each branch's output channel-first, so that a shape's three planes are contiguous.
        let parts: Vec<Vec<Vec<f32>>> = parts
            .iter()
            .map(|maps| {
                maps.iter()
                    .map(|m| {
                        let mut v = Vec::new();
                        m.to_chw(&mut v);
                        v
                    })
                    .collect()
            })
            .collect();
        let mut out = vec![0.0f32; b * n * 3 * plane];
        out.par_chunks_mut(3 * plane).enumerate().for_each(|(bi, dst)| {
            let (k, i) = (bi / n, bi % n);
            let (br, j) = self.slots[i];
            let src = &parts[br][k][3 * j * plane..3 * (j + 1) * plane];
            let a = self.active_scale[i];
            for (d, s) in dst.iter_mut().zip(src) {
                *d = s * a;
            }
            if let Some(m) = &self.mask_values {
                let m = &m[i * plane..(i + 1) * plane];
                for plane_d in dst.chunks_exact_mut(plane) {
                    for (d, mv) in plane_d.iter_mut().zip(m) {
                        *d *= mv;
                    }
                }
            }
            if let Some(init) = &init {
                for (d, v) in dst.iter_mut().zip(&init[bi * 3 * plane..(bi + 1) * 3 * plane]) {
                    *d += v;
                }
            }
        });
        Ok(Tensor::from_vec(out, (b, n, 3, r, r), x.device())?)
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
        // The weight predictor has no transposed convolutions; it always runs the fast path.
        let encoder = Encoder::load(vb.pp("encoder"), 3, &config.enc_channels, 0, config.hidden, UpsampleImpl::Phases)?;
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
