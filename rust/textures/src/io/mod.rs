//! Texture images and their files.
//!
//! [`Texture`] is the one image type of the project's texture code: `width × height`
//! texels of `channels` interleaved `f32` values, row-major, **row 0 at the top (v = 1)**,
//! texel `(x, y)` centred at `u = (x + ½)/width, v = 1 − (y + ½)/height` — the convention
//! of `facerig_core::geometry_image`, so a geometry image and a texture of the same UV
//! tile line up texel for texel.
//!
//! Values are what the map means, never file codes: albedo is *linear* reflectance in
//! [0, 1] (the PNG writer applies the sRGB transfer function and tags the file), specular
//! intensity is a linear [0, 1] scalar, displacement is in millimetres.
//!
//! Files:
//! - [`png`]: 8- and 16-bit PNG, grey, grey + alpha, RGB, RGBA. An [`ColorSpace::Srgb`]
//!   file gets the `sRGB` chunk plus the fallback `gAMA` (1/2.2) and `cHRM`, which is what
//!   OpenImageIO, Blender and browsers read as sRGB; a [`ColorSpace::Linear`] file gets
//!   `gAMA` = 1.0. Reading honours those chunks (no chunk: sRGB, PNG's default).
//! - [`exr`]: OpenEXR scan-line images, half or float, one channel (`Y`), `Y` + `A`, RGB or
//!   RGBA, with ZIP (default), PIZ or no compression. Written single-threaded (callers
//!   parallelize over files), so the bytes do not depend on the thread count.
//!
//! Round trips are exact: a float EXR returns every `f32` bit for bit, a half EXR every
//! half-representable value, and a PNG every value that is the decoding of a code of its
//! bit depth (see [`quantize_png`]); other values come back within half a code.
//! Writers go through a temporary sibling file and a rename, so a failed write leaves
//! nothing behind.

pub mod exr;
pub mod png;

pub use self::exr::{quantize_exr, read_exr, write_exr, ExrCompression, ExrOptions, ExrPrecision};
pub use self::png::{quantize_png, read_png, write_png, BitDepth, ColorSpace, PngCompression, PngInfo, PngOptions};

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum TextureError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, #[source] source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Unsupported { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

impl TextureError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        TextureError::Io { path: path.to_owned(), source }
    }
}

/// An image of `f32` texels (see the module docs for the layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// `width × height × channels` values, row-major from the top row, interleaved.
    pub data: Vec<f32>,
}

impl Texture {
    /// The values channel-first (`[C, H, W]`), as the texture networks take them.
    pub fn to_chw(&self) -> Vec<f32> {
        let n = self.width * self.height;
        let mut out = vec![0.0f32; n * self.channels];
        for i in 0..n {
            for c in 0..self.channels {
                out[c * n + i] = self.data[i * self.channels + c];
            }
        }
        out
    }

    /// A square `r × r` texture from channel-first values (the networks' output).
    pub fn from_chw(chw: &[f32], channels: usize, r: usize) -> Texture {
        let n = r * r;
        let mut data = vec![0.0f32; n * channels];
        for i in 0..n {
            for c in 0..channels {
                data[i * channels + c] = chw[c * n + i];
            }
        }
        Texture::from_data(r, r, channels, data)
    }

    /// A texture with every value `value`.
    pub fn filled(width: usize, height: usize, channels: usize, value: f32) -> Texture {
        Texture { width, height, channels, data: vec![value; width * height * channels] }
    }

    /// A texture from `data`; panics if the length is not `width × height × channels`.
    pub fn from_data(width: usize, height: usize, channels: usize, data: Vec<f32>) -> Texture {
        assert_eq!(data.len(), width * height * channels, "texture data length");
        Texture { width, height, channels, data }
    }

    /// A texture whose texel `(x, y)` is `f(x, y)` (`channels` values).
    pub fn from_fn(width: usize, height: usize, channels: usize, mut f: impl FnMut(usize, usize, &mut [f32])) -> Texture {
        let mut t = Texture::filled(width, height, channels, 0.0);
        for y in 0..height {
            for x in 0..width {
                let i = (y * width + x) * channels;
                f(x, y, &mut t.data[i..i + channels]);
            }
        }
        t
    }

    pub fn texel(&self, x: usize, y: usize) -> &[f32] {
        let i = (y * self.width + x) * self.channels;
        &self.data[i..i + self.channels]
    }

    pub fn texel_mut(&mut self, x: usize, y: usize) -> &mut [f32] {
        let i = (y * self.width + x) * self.channels;
        &mut self.data[i..i + self.channels]
    }

    /// The UV (in the unit tile) of texel `(x, y)`'s centre.
    pub fn texel_uv(&self, x: usize, y: usize) -> [f32; 2] {
        [(x as f32 + 0.5) / self.width as f32, 1.0 - (y as f32 + 0.5) / self.height as f32]
    }

    /// One channel as a single-channel texture.
    pub fn channel(&self, c: usize) -> Texture {
        assert!(c < self.channels);
        let data = self.data.iter().skip(c).step_by(self.channels).copied().collect();
        Texture { width: self.width, height: self.height, channels: 1, data }
    }

    /// Smallest and largest value, and whether every value is finite.
    pub fn summary(&self) -> (f32, f32, bool) {
        let finite = self.data.iter().all(|v| v.is_finite());
        let lo = self.data.iter().copied().filter(|v| v.is_finite()).fold(f32::INFINITY, f32::min);
        let hi = self.data.iter().copied().filter(|v| v.is_finite()).fold(f32::NEG_INFINITY, f32::max);
        (lo, hi, finite)
    }
}

/// What a decoded file holds (for checks and reports).
#[derive(Clone, Debug, PartialEq)]
pub struct FileSummary {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub min: f32,
    pub max: f32,
}

/// Reads a `.png` or `.exr` file by its extension.
pub fn read_texture(path: &Path) -> Result<Texture, TextureError> {
    match extension(path).as_deref() {
        Some("png") => read_png(path).map(|(t, _)| t),
        Some("exr") => read_exr(path),
        _ => Err(TextureError::Unsupported { path: path.to_owned(), message: "not a .png or .exr file".into() }),
    }
}

/// Reads a scan's colour texture (`register --albedo`, `generate --albedo`'s library
/// check): a `.png` or `.exr` of at least 1×1 texels with 3 or 4 channels (RGB/RGBA),
/// every texel finite. A grayscale (1- or 2-channel) image is refused here, before any
/// work, not after the registration.
pub fn read_albedo(path: &Path) -> Result<Texture, TextureError> {
    let t = read_texture(path)?;
    check_albedo_texture(&t, path)?;
    Ok(t)
}

/// The checks of [`read_albedo`] on a decoded texture.
pub fn check_albedo_texture(t: &Texture, path: &Path) -> Result<(), TextureError> {
    if t.width == 0 || t.height == 0 {
        return Err(TextureError::Invalid { path: path.to_owned(), message: "an empty image (0 texels)".into() });
    }
    if t.channels < 3 {
        return Err(TextureError::Unsupported {
            path: path.to_owned(),
            message: format!("a grayscale image ({} channel{}): an albedo must be RGB or RGBA", t.channels, if t.channels == 1 { "" } else { "s" }),
        });
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        let texel = i / t.channels;
        return Err(TextureError::Invalid {
            path: path.to_owned(),
            message: format!("texel ({}, {}) channel {} is {}: every texel must be finite", texel % t.width, texel / t.width, i % t.channels, t.data[i]),
        });
    }
    Ok(())
}

/// Decodes a texture file completely and checks that every value is finite and, when
/// `range` is given, inside it. What `dataset check` runs on every texture.
pub fn check_texture_file(path: &Path, range: Option<(f32, f32)>) -> Result<FileSummary, TextureError> {
    let t = read_texture(path)?;
    let (min, max, finite) = t.summary();
    let bad = |message: String| TextureError::Invalid { path: path.to_owned(), message };
    if t.data.is_empty() {
        return Err(bad("empty image".into()));
    }
    if !finite {
        let n = t.data.iter().filter(|v| !v.is_finite()).count();
        return Err(bad(format!("{n} non-finite values")));
    }
    if let Some((lo, hi)) = range {
        if min < lo || max > hi {
            return Err(bad(format!("values {min}…{max} outside {lo}…{hi}")));
        }
    }
    Ok(FileSummary { width: t.width, height: t.height, channels: t.channels, min, max })
}

fn extension(path: &Path) -> Option<String> {
    path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase())
}

/// Writes `bytes` to `path` through a temporary sibling and a rename (the project's one
/// routine: `facerig_core::fsutil::write_atomically`, the umask's mode).
pub(crate) fn write_file_atomically(path: &Path, bytes: &[u8]) -> Result<(), TextureError> {
    facerig_core::fsutil::write_atomically(path, |w| w.write_all(bytes)).map_err(|e| TextureError::io(path, e))
}
