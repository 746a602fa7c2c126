//! PNG files: 8 or 16 bits, 1–4 channels, sRGB or linear.

use super::{write_file_atomically, Texture, TextureError};
use std::path::Path;

/// How texel values map to file codes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ColorSpace {
    /// Values are linear; the file stores the sRGB encoding and says so (`sRGB`, `gAMA`
    /// 1/2.2 and `cHRM` chunks). Alpha (channel 2 of grey + alpha, 4 of RGBA) stays linear.
    Srgb,
    /// Values are stored as they are (`code = round(value × max)`), tagged `gAMA` = 1.0.
    Linear,
    /// Read only: a file whose `gAMA` is neither, decoded as `value = code^(1/gamma)`.
    Gamma(f32),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BitDepth {
    Eight,
    Sixteen,
}

impl BitDepth {
    pub fn max_code(self) -> f64 {
        match self {
            BitDepth::Eight => 255.0,
            BitDepth::Sixteen => 65535.0,
        }
    }
}

/// Deflate effort: `Fast` is several times quicker and ~10 % larger on noisy maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PngCompression {
    Fast,
    #[default]
    Default,
    Best,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PngOptions {
    pub depth: BitDepth,
    pub space: ColorSpace,
    pub compression: PngCompression,
}

impl PngOptions {
    /// 8-bit sRGB: colour maps (albedo).
    pub const SRGB8: PngOptions = PngOptions { depth: BitDepth::Eight, space: ColorSpace::Srgb, compression: PngCompression::Default };
    /// 16-bit linear: data maps that must stay linear.
    pub const LINEAR16: PngOptions = PngOptions { depth: BitDepth::Sixteen, space: ColorSpace::Linear, compression: PngCompression::Default };

    pub fn with_compression(self, compression: PngCompression) -> PngOptions {
        PngOptions { compression, ..self }
    }
}

/// What a read PNG was.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PngInfo {
    pub depth: BitDepth,
    pub space: ColorSpace,
}

/// The sRGB transfer function (IEC 61966-2-1), linear → encoded, on [0, 1].
pub fn linear_to_srgb(x: f64) -> f64 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Its inverse, encoded → linear.
pub fn srgb_to_linear(x: f64) -> f64 {
    if x <= 0.040_45 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

fn is_alpha(channels: usize, c: usize) -> bool {
    (channels == 2 && c == 1) || (channels == 4 && c == 3)
}

fn encode_value(v: f32, space: ColorSpace, alpha: bool, max: f64) -> u16 {
    let v = if v.is_nan() { 0.0 } else { (v as f64).clamp(0.0, 1.0) };
    let e = match space {
        _ if alpha => v,
        ColorSpace::Srgb => linear_to_srgb(v),
        ColorSpace::Linear => v,
        ColorSpace::Gamma(g) => v.powf(g as f64),
    };
    (e * max).round().clamp(0.0, max) as u16
}

fn decode_value(code: u16, space: ColorSpace, alpha: bool, max: f64) -> f32 {
    let e = code as f64 / max;
    (match space {
        _ if alpha => e,
        ColorSpace::Srgb => srgb_to_linear(e),
        ColorSpace::Linear => e,
        ColorSpace::Gamma(g) => e.powf(1.0 / g as f64),
    }) as f32
}

/// The value a PNG write then read returns for `texture` (each value rounded to its
/// nearest code); a quantized texture round-trips bit for bit.
pub fn quantize_png(texture: &Texture, options: PngOptions) -> Texture {
    let max = options.depth.max_code();
    let c = texture.channels;
    let data = texture
        .data
        .iter()
        .enumerate()
        .map(|(i, &v)| decode_value(encode_value(v, options.space, is_alpha(c, i % c), max), options.space, is_alpha(c, i % c), max))
        .collect();
    Texture { data, ..texture.clone() }
}

/// Encodes a texture as PNG bytes (deterministic: no time or text chunks).
pub fn encode_png(texture: &Texture, options: PngOptions) -> Result<Vec<u8>, String> {
    let color = match texture.channels {
        1 => ::png::ColorType::Grayscale,
        2 => ::png::ColorType::GrayscaleAlpha,
        3 => ::png::ColorType::Rgb,
        4 => ::png::ColorType::Rgba,
        n => return Err(format!("{n} channels: PNG holds 1 to 4")),
    };
    if texture.width == 0 || texture.height == 0 || texture.width > u32::MAX as usize || texture.height > u32::MAX as usize {
        return Err(format!("cannot write a {}×{} PNG", texture.width, texture.height));
    }
    let max = options.depth.max_code();
    let c = texture.channels;
    let codes = texture.data.iter().enumerate().map(|(i, &v)| encode_value(v, options.space, is_alpha(c, i % c), max));
    let bytes: Vec<u8> = match options.depth {
        BitDepth::Eight => codes.map(|k| k as u8).collect(),
        BitDepth::Sixteen => codes.flat_map(|k| k.to_be_bytes()).collect(),
    };
    let mut out = Vec::with_capacity(bytes.len() / 2 + 1024);
    {
        let mut enc = ::png::Encoder::new(&mut out, texture.width as u32, texture.height as u32);
        enc.set_color(color);
        enc.set_depth(match options.depth {
            BitDepth::Eight => ::png::BitDepth::Eight,
            BitDepth::Sixteen => ::png::BitDepth::Sixteen,
        });
        match options.space {
            ColorSpace::Srgb => {
                // sRGB plus its fallback gAMA and cHRM (PNG 3, 11.3.2.5).
                enc.set_source_srgb(::png::SrgbRenderingIntent::Perceptual);
                enc.set_source_gamma(::png::ScaledFloat::from_scaled(45455));
                enc.set_source_chromaticities(::png::SourceChromaticities::new(
                    (0.3127, 0.3290),
                    (0.64, 0.33),
                    (0.30, 0.60),
                    (0.15, 0.06),
                ));
            }
            ColorSpace::Linear => enc.set_source_gamma(::png::ScaledFloat::new(1.0)),
            ColorSpace::Gamma(g) => enc.set_source_gamma(::png::ScaledFloat::new(g)),
        }
        enc.set_compression(match options.compression {
            PngCompression::Fast => ::png::Compression::Fast,
            PngCompression::Default => ::png::Compression::Default,
            PngCompression::Best => ::png::Compression::Best,
        });
        enc.set_filter(::png::FilterType::Paeth);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(&bytes).map_err(|e| e.to_string())?;
        w.finish().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// Writes a texture as a PNG file (through a temporary sibling).
pub fn write_png(path: &Path, texture: &Texture, options: PngOptions) -> Result<(), TextureError> {
    let bytes = encode_png(texture, options).map_err(|message| TextureError::Invalid { path: path.to_owned(), message })?;
    write_file_atomically(path, &bytes)
}

/// Decodes PNG bytes; `path` names the source in errors.
pub fn decode_png(bytes: &[u8], path: &Path) -> Result<(Texture, PngInfo), TextureError> {
    let err = |message: String| TextureError::Decode { path: path.to_owned(), message };
    let mut decoder = ::png::Decoder::new(std::io::Cursor::new(bytes));
    // Expand palettes and low bit depths to 8 bits; keep 16 bits.
    decoder.set_transformations(::png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| err(format!("not a readable PNG: {e}")))?;
    let space = {
        let info = reader.info();
        if info.srgb.is_some() {
            ColorSpace::Srgb
        } else {
            match info.source_gamma.map(|g| g.into_value()) {
                None => ColorSpace::Srgb,
                Some(g) if (g - 1.0).abs() < 1e-4 => ColorSpace::Linear,
                Some(g) if (g - 1.0 / 2.2).abs() < 1e-3 => ColorSpace::Srgb,
                Some(g) if g > 0.0 => ColorSpace::Gamma(g),
                Some(g) => return Err(err(format!("gAMA {g} is not positive"))),
            }
        }
    };
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buf).map_err(|e| err(format!("damaged PNG: {e}")))?;
    let (width, height) = (frame.width as usize, frame.height as usize);
    let channels = frame.color_type.samples();
    let (depth, bytes_per) = match frame.bit_depth {
        ::png::BitDepth::Sixteen => (BitDepth::Sixteen, 2),
        _ => (BitDepth::Eight, 1),
    };
    let max = depth.max_code();
    // Every code's value, computed once by `decode_value` (colour and alpha): a table read
    // per sample is the same number as the call, without a `powf` per sample (a 4K sRGB
    // albedo has 50M samples).
    let codes = max as usize + 1;
    let table: Vec<[f32; 2]> = (0..codes).map(|code| [false, true].map(|alpha| decode_value(code as u16, space, alpha, max))).collect();
    let mut data = Vec::with_capacity(width * height * channels);
    for row in buf[..frame.buffer_size()].chunks_exact(frame.line_size) {
        for (k, s) in row[..width * channels * bytes_per].chunks_exact(bytes_per).enumerate() {
            let code = if bytes_per == 2 { u16::from_be_bytes([s[0], s[1]]) } else { s[0] as u16 };
            data.push(table[code as usize][is_alpha(channels, k % channels) as usize]);
        }
    }
    if data.len() != width * height * channels {
        return Err(err("truncated image data".into()));
    }
    Ok((Texture { width, height, channels, data }, PngInfo { depth, space }))
}

/// Reads a PNG file: values decoded to linear (sRGB files) or as stored (linear files).
pub fn read_png(path: &Path) -> Result<(Texture, PngInfo), TextureError> {
    let bytes = std::fs::read(path).map_err(|e| TextureError::io(path, e))?;
    decode_png(&bytes, path)
}
