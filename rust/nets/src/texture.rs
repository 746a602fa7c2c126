//! The texture networks (docs/design.md#texture-networks; docs/texture-nets.md), in candle
//! for inference; trained by `scripts/facerig_train/texture.py`, whose state-dict names and
//! config (`facerig_config` in each file) these load.
//!
//! - Network 1 (`albedo`): neutral albedo, neutral geometry image and the expression's
//!   offset geometry image (face tile 1001, channel-first), and with `strain_features` the
//!   offset's strain (`crate::strain`) → albedo offset; the expression albedo is the
//!   neutral plus it.
//! - Network 2 (`detail`): network 1's nine image channels plus its albedo (and, with
//!   `strain_features`, the strain) → specular intensity and low- and high-frequency
//!   displacement (summed).
//! - `super_res`: a 2× up-scaler of maps (compared with Lanczos-3, docs/texture-nets.md).
//!
//! Every network is a pix2pixHD-style encoder–decoder: a 3×3 head convolution, 4×4
//! stride-2 convolutions down, instance-norm residual blocks, transposed 4×4 stride-2
//! convolutions up, the head's features added back (a long skip), and a 3×3 output
//! convolution. `UpsampleImpl::Phases` (the default) runs them on `crate::conv`, `Native`
//! on candle's own layers.

use crate::conv::{Act, Map};
use crate::model::{with_path, Conv, ConvT, NetworkFile, ResBlock, UpsampleImpl};
use crate::NetsError;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facerig_core::geometry_image::{TexelMap, UvLayout};
use facerig_core::Template;
use glam::Vec3;
use std::path::{Path, PathBuf};

/// Shipped file names under `models/` (scripts/facerig_train/texture.py, `FILES`).
pub const ALBEDO_FILE: &str = "texture_albedo.safetensors";
pub const DETAIL_FILE: &str = "texture_detail.safetensors";
pub const SUPER_RES_FILE: &str = "texture_sr.safetensors";

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TextureNetConfig {
    /// `texture_net` or `super_res`.
    pub kind: String,
    /// `albedo`, `detail` or `super_res`.
    pub role: String,
    pub in_channels: usize,
    pub out_channels: usize,
    /// Channels of the head and after each downsampling.
    pub channels: Vec<usize>,
    pub res_blocks: usize,
    /// Input scales: geometry image (cm), offset geometry image (cm).
    #[serde(default = "one")]
    pub geometry_scale: f64,
    #[serde(default = "one")]
    pub offset_scale: f64,
    /// The output is the last convolution times this.
    pub out_scale: f64,
    /// Texels per side of the face tile the network was trained at (its texel density).
    pub resolution: usize,
    /// The network's input ends with the offset's strain (`crate::strain`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub strain_features: bool,
}

fn one() -> f64 {
    1.0
}

/// One encoder–decoder network.
pub struct TextureNet {
    pub config: TextureNetConfig,
    head: Conv,
    down: Vec<Conv>,
    res: Vec<ResBlock>,
    up: Vec<ConvT>,
    out: Conv,
    imp: UpsampleImpl,
}

impl TextureNet {
    pub fn load(vb: VarBuilder, config: TextureNetConfig, imp: UpsampleImpl) -> Result<TextureNet, NetsError> {
        let c = &config.channels;
        if c.is_empty() {
            return Err(NetsError::Invalid("texture net config: no channels".into()));
        }
        let head = Conv::load(vb.pp("head"), config.in_channels, c[0], 3, 1, 1)?;
        let down = (1..c.len())
            .map(|k| Conv::load(vb.pp("down").pp(k - 1), c[k - 1], c[k], 4, 2, 1))
            .collect::<candle_core::Result<_>>()?;
        let last = *c.last().expect("channels");
        let res = (0..config.res_blocks)
            .map(|k| ResBlock::load(vb.pp("res").pp(k), last))
            .collect::<candle_core::Result<_>>()?;
        // up.0 undoes the last downsampling.
        let up = (1..c.len())
            .rev()
            .enumerate()
            .map(|(i, k)| ConvT::load(vb.pp("up").pp(i), c[k], c[k - 1]))
            .collect::<candle_core::Result<_>>()?;
        let out = Conv::load(vb.pp("out"), c[0], config.out_channels, 3, 1, 1)?;
        Ok(TextureNet { config, head, down, res, up, out, imp })
    }

    /// Multiple the spatial size must be of (padded with zeros otherwise).
    pub fn multiple(&self) -> usize {
        1 << self.down.len()
    }

    /// `x` `[B, in_channels, H, W]` (already scaled) → `[B, out_channels, H, W]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, NetsError> {
        let (_, _, h, w) = x.dims4()?;
        let m = self.multiple();
        let (hp, wp) = (h.div_ceil(m) * m, w.div_ceil(m) * m);
        let x = if (hp, wp) != (h, w) { x.pad_with_zeros(2, 0, hp - h)?.pad_with_zeros(3, 0, wp - w)? } else { x.clone() };
        let y = match self.imp {
            UpsampleImpl::Native => {
                let head = self.head.forward(&x)?.relu()?;
                let mut y = head.clone();
                for conv in &self.down {
                    y = conv.forward(&y)?.relu()?;
                }
                for block in &self.res {
                    y = block.forward(&y)?;
                }
                for conv in &self.up {
                    y = conv.forward(&y)?.relu()?;
                }
                let y = if self.up.is_empty() { y } else { (y + head)? };
                self.out.forward(&y)?
            }
            UpsampleImpl::Phases => {
                let maps = Map::from_tensor(&x)?
                    .iter()
                    .map(|m| self.run(m))
                    .collect::<Result<Vec<_>, NetsError>>()?;
                Map::to_tensor(&maps, x.device())?
            }
        };
        let y = (y * self.config.out_scale)?;
        Ok(if (hp, wp) != (h, w) { y.narrow(2, 0, h)?.narrow(3, 0, w)? } else { y })
    }

    /// The fast path on one padded image, up to the output convolution (before `out_scale`).
    fn run(&self, x: &Map) -> Result<Map, NetsError> {
        let head = self.head.run(x, Act::Relu)?;
        let mut y = None::<Map>;
        for conv in &self.down {
            y = Some(conv.run(y.as_ref().unwrap_or(&head), Act::Relu)?);
        }
        for block in &self.res {
            y = Some(block.run(y.as_ref().unwrap_or(&head))?);
        }
        for conv in &self.up {
            y = Some(conv.run(y.as_ref().unwrap_or(&head), Act::Relu)?);
        }
        let y = match y {
            Some(mut y) if !self.up.is_empty() => {
                y.add_assign(&head);
                y
            }
            Some(y) => y,
            None => head,
        };
        self.out.run(&y, Act::Identity)
    }
}

/// The 2× super-resolution network: `x` up by nearest neighbour plus a learned residual
/// (a head convolution, residual blocks at the input size, one transposed convolution).
pub struct SuperRes {
    pub config: TextureNetConfig,
    head: Conv,
    res: Vec<ResBlock>,
    up: ConvT,
    out: Conv,
    imp: UpsampleImpl,
}

impl SuperRes {
    pub fn load(vb: VarBuilder, config: TextureNetConfig, imp: UpsampleImpl) -> Result<SuperRes, NetsError> {
        let c = *config.channels.first().ok_or_else(|| NetsError::Invalid("super_res config: no channels".into()))?;
        let head = Conv::load(vb.pp("head"), config.in_channels, c, 3, 1, 1)?;
        let res = (0..config.res_blocks).map(|k| ResBlock::load(vb.pp("res").pp(k), c)).collect::<candle_core::Result<_>>()?;
        let up = ConvT::load(vb.pp("up"), c, c)?;
        let out = Conv::load(vb.pp("out"), c, config.out_channels, 3, 1, 1)?;
        Ok(SuperRes { config, head, res, up, out, imp })
    }

    /// `x` `[B, C, H, W]` → `[B, C, 2H, 2W]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, NetsError> {
        let (_, _, h, w) = x.dims4()?;
        let residual = match self.imp {
            UpsampleImpl::Native => {
                let mut y = self.head.forward(x)?.relu()?;
                for block in &self.res {
                    y = block.forward(&y)?;
                }
                let y = self.up.forward(&y)?.relu()?;
                self.out.forward(&y)?
            }
            UpsampleImpl::Phases => {
                let maps = Map::from_tensor(x)?
                    .iter()
                    .map(|m| {
                        let mut y = self.head.run(m, Act::Relu)?;
                        for block in &self.res {
                            y = block.run(&y)?;
                        }
                        self.out.run(&self.up.run(&y, Act::Relu)?, Act::Identity)
                    })
                    .collect::<Result<Vec<_>, NetsError>>()?;
                Map::to_tensor(&maps, x.device())?
            }
        };
        let residual = (residual * self.config.out_scale)?;
        Ok((x.upsample_nearest2d(2 * h, 2 * w)? + residual)?)
    }
}

fn config_of(file: &NetworkFile, path: &Path, kind: &str) -> Result<TextureNetConfig, NetsError> {
    let config: TextureNetConfig = serde_json::from_value(file.config.clone())
        .map_err(|e| NetsError::Model { path: path.to_owned(), message: format!("texture network config: {e}") })?;
    if config.kind != kind {
        return Err(NetsError::Model { path: path.to_owned(), message: format!("a {} network, not a {kind}", config.kind) });
    }
    Ok(config)
}

impl NetworkFile {
    pub fn texture_net(&self, path: &Path, device: &Device, imp: UpsampleImpl) -> Result<TextureNet, NetsError> {
        let config = config_of(self, path, "texture_net")?;
        TextureNet::load(self.var_builder(device)?, config, imp).map_err(|e| with_path(e, path))
    }
    pub fn super_res(&self, path: &Path, device: &Device, imp: UpsampleImpl) -> Result<SuperRes, NetsError> {
        let config = config_of(self, path, "super_res")?;
        SuperRes::load(self.var_builder(device)?, config, imp).map_err(|e| with_path(e, path))
    }
}

/// What the networks see of a subject and an expression, in the face tile's UV layout:
/// channel-first images of `R × R` texels (row 0 at v = 1, the maps' convention).
pub struct TextureSpace {
    pub resolution: usize,
    layout: UvLayout,
    map: TexelMap,
    face: std::ops::Range<u32>,
}

impl TextureSpace {
    pub fn new(template: &Template, resolution: usize) -> TextureSpace {
        let layout = UvLayout::face_region(template);
        let map = layout.texel_map(resolution);
        let face = template.part("Face").expect("template has a Face part").vertices.clone();
        TextureSpace { resolution, layout, map, face }
    }

    /// Texels a chart covers (1), extrapolated margin (2), empty (0).
    pub fn coverage(&self) -> &[u8] {
        &self.map.coverage
    }

    fn chw(&self, values: &[Vec3]) -> Vec<f32> {
        let flat: Vec<f32> = values.iter().flat_map(|p| p.to_array()).collect();
        let hwc = self.map.interpolate(&self.layout, &flat, 3, 0.0);
        let n = self.resolution * self.resolution;
        let mut out = vec![0.0f32; 3 * n];
        for t in 0..n {
            for c in 0..3 {
                out[c * n + t] = hwc[3 * t + c];
            }
        }
        out
    }

    /// The neutral geometry image: positions minus the face region's centroid (cm).
    pub fn neutral_image(&self, neutral: &[Vec3]) -> Vec<f32> {
        let face = &neutral[self.face.start as usize..self.face.end as usize];
        let centroid = face.iter().copied().sum::<Vec3>() / face.len().max(1) as f32;
        self.chw(&neutral.iter().map(|p| *p - centroid).collect::<Vec<_>>())
    }

    /// The expression's offset geometry image: `expression − neutral` (cm), both in the
    /// neutral's frame (a scan is rigidly aligned first).
    pub fn offset_image(&self, neutral: &[Vec3], expression: &[Vec3]) -> Vec<f32> {
        self.chw(&expression.iter().zip(neutral).map(|(e, n)| *e - *n).collect::<Vec<_>>())
    }
}

/// One subject's expression maps, channel-first at the networks' resolution: albedo (3,
/// linear), specular (1), displacement (1, mm).
#[derive(Clone, Debug)]
pub struct TextureMaps {
    pub resolution: usize,
    pub albedo: Vec<f32>,
    pub specular: Vec<f32>,
    pub displacement: Vec<f32>,
}

/// The two cascaded networks and the optional up-scaler, from `models/`.
pub struct TextureNetworks {
    pub dir: PathBuf,
    pub albedo: TextureNet,
    pub detail: TextureNet,
    pub super_res: Option<SuperRes>,
    /// `models/texture_nets.json`'s choice: whether the up-scaler is the super-resolution
    /// network (else Lanczos-3).
    pub use_super_res: bool,
    device: Device,
}

/// The shipped manifest of the texture networks.
pub const MANIFEST_FILE: &str = "texture_nets.json";

impl TextureNetworks {
    pub fn has(dir: &Path) -> bool {
        dir.join(ALBEDO_FILE).is_file() && dir.join(DETAIL_FILE).is_file()
    }

    pub fn load(dir: &Path) -> Result<TextureNetworks, NetsError> {
        let device = Device::Cpu;
        let imp = UpsampleImpl::Phases;
        let open = |f: &str| -> Result<(PathBuf, NetworkFile), NetsError> {
            let p = dir.join(f);
            Ok((p.clone(), NetworkFile::read(&p)?))
        };
        let (pa, fa) = open(ALBEDO_FILE)?;
        let (pd, fd) = open(DETAIL_FILE)?;
        let albedo = fa.texture_net(&pa, &device, imp)?;
        let detail = fd.texture_net(&pd, &device, imp)?;
        if albedo.config.resolution != detail.config.resolution {
            return Err(NetsError::Model { path: pd, message: format!("trained at {}, network 1 at {}", detail.config.resolution, albedo.config.resolution) });
        }
        let super_res = if dir.join(SUPER_RES_FILE).is_file() {
            let (ps, fs) = open(SUPER_RES_FILE)?;
            Some(fs.super_res(&ps, &device, imp)?)
        } else {
            None
        };
        let use_super_res = std::fs::read(dir.join(MANIFEST_FILE))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v["upscaler"].as_str().map(|s| s == "super_res"))
            .unwrap_or(false)
            && super_res.is_some();
        Ok(TextureNetworks { dir: dir.to_owned(), albedo, detail, super_res, use_super_res, device })
    }

    /// Two networks already loaded, on the CPU, with Lanczos-3 up-scaling (what the golden
    /// fixture's cascade test runs).
    pub fn from_networks(albedo: TextureNet, detail: TextureNet) -> TextureNetworks {
        TextureNetworks { dir: PathBuf::new(), albedo, detail, super_res: None, use_super_res: false, device: Device::Cpu }
    }

    /// The networks' resolution (face-tile texels per side).
    pub fn resolution(&self) -> usize {
        self.albedo.config.resolution
    }

    fn tensor(&self, data: &[f32], c: usize, r: usize) -> Result<Tensor, NetsError> {
        Ok(Tensor::from_slice(data, (1, c, r, r), &self.device)?)
    }

    /// Runs both networks: `albedo` `[3, R, R]` (linear), `geometry` and `offset` `[3, R, R]`
    /// (cm) at `r` texels per side → the expression's maps (albedo clamped to [0, 1],
    /// specular to [0, 1]; displacement = low + high frequency, mm).
    pub fn predict(&self, albedo: &[f32], geometry: &[f32], offset: &[f32], r: usize) -> Result<TextureMaps, NetsError> {
        let a = self.tensor(albedo, 3, r)?;
        let g = (self.tensor(geometry, 3, r)? * self.albedo.config.geometry_scale)?;
        let o = (self.tensor(offset, 3, r)? * self.albedo.config.offset_scale)?;
        // The strain is a fixed function of the geometry: computed once for both networks.
        let strain = if self.albedo.config.strain_features || self.detail.config.strain_features {
            Some(self.tensor(&crate::strain::strain_features(geometry, offset, r, r), crate::strain::STRAIN_CHANNELS, r)?)
        } else {
            None
        };
        let with_strain = |mut xs: Vec<Tensor>, config: &TextureNetConfig| -> Result<Tensor, NetsError> {
            if let (true, Some(s)) = (config.strain_features, &strain) {
                xs.push(s.clone());
            }
            Ok(Tensor::cat(&xs, 1)?)
        };
        let x1 = with_strain(vec![a.clone(), g, o], &self.albedo.config)?;
        let albedo_out = (&a + self.albedo.forward(&x1)?)?.clamp(0f32, 1f32)?;
        let g2 = (self.tensor(geometry, 3, r)? * self.detail.config.geometry_scale)?;
        let o2 = (self.tensor(offset, 3, r)? * self.detail.config.offset_scale)?;
        let x2 = with_strain(vec![a, g2, o2, albedo_out.clone()], &self.detail.config)?;
        let d = self.detail.forward(&x2)?;
        let specular = d.narrow(1, 0, 1)?.clamp(0f32, 1f32)?;
        let displacement = (d.narrow(1, 1, 1)? + d.narrow(1, 2, 1)?)?;
        let vec = |t: &Tensor| -> Result<Vec<f32>, NetsError> { Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?) };
        Ok(TextureMaps { resolution: r, albedo: vec(&albedo_out)?, specular: vec(&specular)?, displacement: vec(&displacement)? })
    }

    /// Up-scales `[C, R, R]` maps 2× with the shipped choice (the network or Lanczos-3).
    pub fn upscale2(&self, chw: &[f32], c: usize, r: usize) -> Result<Vec<f32>, NetsError> {
        match (&self.super_res, self.use_super_res) {
            (Some(sr), true) => Ok(sr.forward(&self.tensor(chw, c, r)?)?.flatten_all()?.to_vec1()?),
            _ => Ok(crate::resample::lanczos_resize(chw, c, r, 2 * r)),
        }
    }
}

/// The networks' maps for one expression at `out_r` texels per side:
/// `T_N + up(G(e) − G(0))` for specular and displacement (the neutral's own detail kept,
/// the networks' change added) and `A_N + up(A(e) − A_N)` for albedo.
pub struct Generated {
    pub albedo: Vec<f32>,
    pub specular: Vec<f32>,
    pub displacement: Vec<f32>,
}

/// Up-scales a `[C, R, R]` change to `d` (the shipped up-scaler for 2×, Lanczos-3 otherwise).
pub fn upscale(nets: &TextureNetworks, chw: &[f32], c: usize, r: usize, d: usize) -> Result<Vec<f32>, NetsError> {
    if d == r {
        return Ok(chw.to_vec());
    }
    if d == 2 * r && nets.use_super_res {
        return Ok(nets.upscale2(chw, c, r)?);
    }
    Ok(crate::resample::lanczos_resize(chw, c, r, d))
}

/// One expression from the networks: network maps at their resolution, changes up-scaled
/// and added to the full-resolution neutral maps (`neutral_hi`: albedo, specular,
/// displacement at `d`).
pub fn generate_maps(
    nets: &TextureNetworks,
    albedo_lo: &[f32],
    geometry: &[f32],
    offset: &[f32],
    base: &TextureMaps,
    neutral_hi: [&[f32]; 3],
    d: usize,
) -> Result<Generated, NetsError> {
    let r = nets.resolution();
    let p = nets.predict(albedo_lo, geometry, offset, r)?;
    let diff = |a: &[f32], b: &[f32]| -> Vec<f32> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
    let add = |n: &[f32], c: Vec<f32>, lo: f32, hi: f32| -> Vec<f32> { n.iter().zip(c).map(|(x, y)| (x + y).clamp(lo, hi)).collect() };
    let albedo = add(neutral_hi[0], upscale(nets, &diff(&p.albedo, albedo_lo), 3, r, d)?, 0.0, 1.0);
    let specular = add(neutral_hi[1], upscale(nets, &diff(&p.specular, &base.specular), 1, r, d)?, 0.0, 1.0);
    let displacement = add(neutral_hi[2], upscale(nets, &diff(&p.displacement, &base.displacement), 1, r, d)?, -10.0, 10.0);
    Ok(Generated { albedo, specular, displacement })
}
