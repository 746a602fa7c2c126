//! OpenEXR files: scan lines, half or float, `Y`, `Y`+`A`, RGB or RGBA.
//!
//! EXR's first scan line is the top of the image, like [`Texture`]'s row 0. Channels are
//! stored in EXR's alphabetical order and read back by name, so `R, G, B(, A)` and
//! `Y(, A)` come back in texture order. A file with one channel of another name (`Z`,
//! `disp`, …) reads as a single-channel texture.

use super::{write_file_atomically, Texture, TextureError};
use ::exr::prelude::*;
use std::path::Path;

/// Bits per stored value. Half (≈ 3 significant digits, up to 65,504) suits specular
/// intensity and displacement in mm; float keeps every `f32` bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    Half,
    Float,
}

/// Lossless compressions only, so a round trip is exact at the chosen precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ExrCompression {
    None,
    /// ZIP over blocks of 16 scan lines (what most tools write).
    #[default]
    Zip,
    /// Wavelet + Huffman; smaller on noisy images, slower.
    Piz,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExrOptions {
    pub precision: ExrPrecision,
    pub compression: ExrCompression,
}

impl ExrOptions {
    pub const HALF: ExrOptions = ExrOptions { precision: ExrPrecision::Half, compression: ExrCompression::Zip };
    pub const FLOAT: ExrOptions = ExrOptions { precision: ExrPrecision::Float, compression: ExrCompression::Zip };
}

pub use ::exr::prelude::f16;

/// The values an EXR write then read returns (half: each value rounded to the nearest
/// half; float: unchanged).
pub fn quantize_exr(texture: &Texture, options: ExrOptions) -> Texture {
    match options.precision {
        ExrPrecision::Float => texture.clone(),
        ExrPrecision::Half => Texture { data: texture.data.iter().map(|&v| f16::from_f32(v).to_f32()).collect(), ..texture.clone() },
    }
}

/// The channel names of a texture with `channels` channels, in texture order.
pub fn channel_names(channels: usize) -> Option<&'static [&'static str]> {
    match channels {
        1 => Some(&["Y"]),
        2 => Some(&["Y", "A"]),
        3 => Some(&["R", "G", "B"]),
        4 => Some(&["R", "G", "B", "A"]),
        _ => None,
    }
}

/// Encodes a texture as EXR bytes (deterministic, single-threaded).
pub fn encode_exr(texture: &Texture, options: ExrOptions) -> std::result::Result<Vec<u8>, String> {
    let names = channel_names(texture.channels).ok_or_else(|| format!("{} channels: write 1 (Y), 2 (YA), 3 (RGB) or 4 (RGBA)", texture.channels))?;
    if texture.width == 0 || texture.height == 0 {
        return Err(format!("cannot write a {}×{} EXR", texture.width, texture.height));
    }
    let c = texture.channels;
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let values = texture.data.iter().skip(k).step_by(c).copied();
            let samples = match options.precision {
                ExrPrecision::Half => FlatSamples::F16(values.map(f16::from_f32).collect()),
                ExrPrecision::Float => FlatSamples::F32(values.collect()),
            };
            AnyChannel::new(*name, samples)
        })
        .collect();
    let encoding = Encoding {
        compression: match options.compression {
            ExrCompression::None => Compression::Uncompressed,
            ExrCompression::Zip => Compression::ZIP16,
            ExrCompression::Piz => Compression::PIZ,
        },
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new((texture.width, texture.height), LayerAttributes::default(), encoding, AnyChannels::sort(list));
    let image = Image::from_layer(layer);
    let mut out = std::io::Cursor::new(Vec::new());
    image.write().non_parallel().to_buffered(&mut out).map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

/// Writes a texture as an EXR file (through a temporary sibling).
pub fn write_exr(path: &Path, texture: &Texture, options: ExrOptions) -> std::result::Result<(), TextureError> {
    let bytes = encode_exr(texture, options).map_err(|message| TextureError::Invalid { path: path.to_owned(), message })?;
    write_file_atomically(path, &bytes)
}

/// Decodes EXR bytes (the first valid layer, its largest level); `path` names the source
/// in errors.
pub fn decode_exr(bytes: &[u8], path: &Path) -> std::result::Result<Texture, TextureError> {
    let err = |message: String| TextureError::Decode { path: path.to_owned(), message };
    // The header's layer size is a claim: check it against the file's size before the
    // decoder allocates for it (a damaged header once asked for 9.6 GB). ZIP/PIZ pack a
    // flat image at most ~1000:1; 2^28 samples (1 GiB as f32) is the absolute cap.
    let meta = ::exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
        .map_err(|e| err(format!("not a readable EXR: {e}")))?;
    for h in meta.headers.iter() {
        let samples = (h.layer_size.0 as u128) * (h.layer_size.1 as u128) * (h.channels.list.len().max(1) as u128);
        let bound = (bytes.len() as u128 * 2048 + (1 << 22)).min(1 << 28);
        if samples > bound {
            return Err(err(format!(
                "the header claims {}×{} texels × {} channels ({samples} samples), more than a {}-byte file can hold",
                h.layer_size.0,
                h.layer_size.1,
                h.channels.list.len(),
                bytes.len()
            )));
        }
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| err(format!("not a readable EXR: {e}")))?;
    let layer = image.layer_data;
    let (width, height) = (layer.size.0, layer.size.1);
    let channels = &layer.channel_data.list;
    let find = |n: &str| channels.iter().position(|ch| ch.name.eq(n));
    let order: Vec<usize> = if let (Some(r), Some(g), Some(b)) = (find("R"), find("G"), find("B")) {
        let mut o = vec![r, g, b];
        o.extend(find("A"));
        o
    } else if let Some(y) = find("Y") {
        let mut o = vec![y];
        o.extend(find("A"));
        o
    } else if channels.len() == 1 {
        vec![0]
    } else {
        let names: Vec<String> = channels.iter().map(|ch| ch.name.to_string()).collect();
        return Err(TextureError::Unsupported {
            path: path.to_owned(),
            message: format!("channels {} (expected Y, YA, RGB or RGBA)", names.join(", ")),
        });
    };
    let n = width * height;
    let mut data = vec![0.0f32; n * order.len()];
    for (k, &ch) in order.iter().enumerate() {
        let samples = &channels[ch].sample_data;
        if samples.len() != n {
            return Err(err(format!("channel {} has {} samples for {width}×{height}", channels[ch].name, samples.len())));
        }
        for (i, v) in samples.values_as_f32().enumerate() {
            if !v.is_finite() {
                // Never a texel: a NaN would turn black (or poison a blend) silently.
                return Err(TextureError::Invalid {
                    path: path.to_owned(),
                    message: format!("texel ({}, {}) of channel {} is {v}: every texel must be finite", i % width.max(1), i / width.max(1), channels[ch].name),
                });
            }
            data[i * order.len() + k] = v;
        }
    }
    Ok(Texture { width, height, channels: order.len(), data })
}

/// Reads an EXR file.
pub fn read_exr(path: &Path) -> std::result::Result<Texture, TextureError> {
    let bytes = std::fs::read(path).map_err(|e| TextureError::io(path, e))?;
    decode_exr(&bytes, path)
}
