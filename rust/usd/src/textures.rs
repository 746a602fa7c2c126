//! The skin albedo tiles a rig references: `textures/albedo.1001.png` (Face, UV tile
//! 1001) and `textures/albedo.1002.png` (head, neck, mouth and eye sockets, tile 1002).
//! Each is its own file (the UsdUVTexture wraps with `repeat`), so USD, Blender, usdz
//! packaging and UDIM-less renderers all read them.
//!
//! `--albedo` takes a PNG for the face tile, or a `<UDIM>` pattern naming both tiles
//! (`skin.<UDIM>.png` → `skin.1001.png`, `skin.1002.png`). Given PNGs are copied byte
//! for byte after a full decode (so a damaged file is an error now, not in a DCC); a
//! tile nobody gave is a small solid PNG: the face tile's mean colour, else neutral grey.

use crate::WriteError;
use std::path::{Path, PathBuf};

pub use facerig_core::rig::SKIN_ALBEDO_TILES;

/// The template's skin diffuse (Kd 0.6, linear) in sRGB.
pub const NEUTRAL_GREY_SRGB: [u8; 3] = [203, 203, 203];
/// Side of a solid fill tile, in pixels.
pub const SOLID_TILE_SIZE: u32 = 16;
pub const UDIM_TOKEN: &str = "<UDIM>";

/// What one written tile came from.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct TileRecord {
    /// Relative to the rig folder.
    pub file: String,
    /// `copied` (from `source`), `mean` (the face tile's mean colour) or `grey`.
    pub origin: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<PathBuf>,
    pub width: u32,
    pub height: u32,
}

/// A decoded PNG's size and mean sRGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PngSummary {
    pub width: u32,
    pub height: u32,
    pub mean_srgb: [u8; 3],
}

/// The source file of each tile (1001, 1002) that `--albedo` names.
pub fn albedo_sources(albedo: &Path) -> [Option<PathBuf>; 2] {
    let s = albedo.to_string_lossy();
    if s.contains(UDIM_TOKEN) {
        let tile = |t: &str| PathBuf::from(s.replace(UDIM_TOKEN, t));
        [Some(tile("1001")), Some(tile("1002")).filter(|p| p.exists())]
    } else {
        [Some(albedo.to_owned()), None]
    }
}

/// Decodes a whole PNG, to check it and take its mean colour.
pub fn summarize_png(path: &Path) -> Result<PngSummary, WriteError> {
    let err = |message: String| WriteError::Texture { path: path.to_owned(), message };
    let file = std::fs::File::open(path).map_err(|e| err(format!("cannot read the albedo: {e}")))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| err(format!("not a readable PNG: {e}")))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buf).map_err(|e| err(format!("damaged PNG: {e}")))?;
    let channels = frame.color_type.samples();
    let data = &buf[..frame.buffer_size()];
    if frame.width == 0 || frame.height == 0 {
        return Err(err("empty image".into()));
    }
    // The same rule as `facerig_textures::io::read_albedo` (register's reader), so
    // `generate --albedo` refuses a grayscale image before any work, as `register` does.
    if channels < 3 {
        let plural = if channels == 1 { "" } else { "s" };
        return Err(err(format!("a grayscale image ({channels} channel{plural}): an albedo must be RGB or RGBA")));
    }
    let mut sum = [0u64; 3];
    let mut n = 0u64;
    for row in data.chunks_exact(frame.line_size) {
        for px in row[..frame.width as usize * channels].chunks_exact(channels) {
            let rgb = if channels >= 3 { [px[0], px[1], px[2]] } else { [px[0]; 3] };
            for c in 0..3 {
                sum[c] += rgb[c] as u64;
            }
            n += 1;
        }
    }
    let mean = sum.map(|s| ((s + n / 2) / n) as u8);
    Ok(PngSummary { width: frame.width, height: frame.height, mean_srgb: mean })
}

/// A solid-colour RGB PNG (deterministic bytes).
pub fn encode_solid_png(rgb: [u8; 3], size: u32) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, size, size);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        let mut w = enc.write_header().expect("in-memory PNG header");
        let data: Vec<u8> = (0..size * size).flat_map(|_| rgb).collect();
        w.write_image_data(&data).expect("in-memory PNG data");
    }
    out
}

/// A generated rig texture as PNG (deterministic bytes): grey, RGB or RGBA, 8-bit; colour
/// channels are tagged sRGB, a single channel (a data mask) is not.
pub fn encode_texture_png(t: &facerig_core::rig::RigTexture) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, t.width, t.height);
        enc.set_color(match t.channels {
            1 => png::ColorType::Grayscale,
            2 => png::ColorType::GrayscaleAlpha,
            3 => png::ColorType::Rgb,
            _ => png::ColorType::Rgba,
        });
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        if t.channels >= 3 {
            enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        }
        let mut w = enc.write_header().expect("in-memory PNG header");
        w.write_image_data(&t.data).expect("in-memory PNG data");
    }
    out
}

/// Checks the albedo inputs without writing anything (so errors come before any work).
pub fn check_albedo(albedo: Option<&Path>) -> Result<[Option<(PathBuf, PngSummary)>; 2], WriteError> {
    let Some(albedo) = albedo else { return Ok([None, None]) };
    let [a, b] = albedo_sources(albedo);
    let check = |p: Option<PathBuf>| -> Result<Option<(PathBuf, PngSummary)>, WriteError> {
        match p {
            None => Ok(None),
            Some(p) => {
                if !p.is_file() {
                    return Err(WriteError::Texture { path: p, message: "albedo file not found".into() });
                }
                let s = summarize_png(&p)?;
                Ok(Some((p, s)))
            }
        }
    };
    Ok([check(a)?, check(b)?])
}

/// Writes both skin tiles under `rig_dir` (which must exist).
pub fn write_skin_albedo(
    checked: &[Option<(PathBuf, PngSummary)>; 2],
    rig_dir: &Path,
) -> Result<Vec<TileRecord>, WriteError> {
    let dir = rig_dir.join("textures");
    std::fs::create_dir_all(&dir).map_err(|e| WriteError::Write { path: dir.clone(), message: e.to_string() })?;
    let fill = checked[0].as_ref().map(|(_, s)| (s.mean_srgb, "mean")).unwrap_or((NEUTRAL_GREY_SRGB, "grey"));
    let mut records = Vec::new();
    for (k, file) in SKIN_ALBEDO_TILES.iter().enumerate() {
        let dest = rig_dir.join(file);
        let werr = |e: std::io::Error| WriteError::Write { path: dest.clone(), message: e.to_string() };
        let record = match &checked[k] {
            Some((src, s)) => {
                std::fs::copy(src, &dest).map_err(werr)?;
                TileRecord { file: file.to_string(), origin: "copied".into(), source: Some(src.clone()), width: s.width, height: s.height }
            }
            None => {
                std::fs::write(&dest, encode_solid_png(fill.0, SOLID_TILE_SIZE)).map_err(werr)?;
                TileRecord {
                    file: file.to_string(),
                    origin: fill.1.into(),
                    source: None,
                    width: SOLID_TILE_SIZE,
                    height: SOLID_TILE_SIZE,
                }
            }
        };
        records.push(record);
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solid_png_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        std::fs::write(&p, encode_solid_png([10, 20, 30], 4)).unwrap();
        let s = summarize_png(&p).unwrap();
        assert_eq!(s, PngSummary { width: 4, height: 4, mean_srgb: [10, 20, 30] });
        assert_eq!(encode_solid_png([1, 2, 3], 4), encode_solid_png([1, 2, 3], 4));
    }

    #[test]
    fn damaged_and_missing_albedo_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.png");
        std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        assert!(check_albedo(Some(&p)).unwrap_err().to_string().contains("bad.png"));
        let missing = dir.path().join("missing.png");
        assert!(check_albedo(Some(&missing)).unwrap_err().to_string().contains("not found"));
    }

    #[test]
    fn grayscale_albedo_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("grey.png");
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, 2, 2);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(&[1, 2, 3, 4]).unwrap();
        }
        std::fs::write(&p, bytes).unwrap();
        let e = check_albedo(Some(&p)).unwrap_err().to_string();
        assert!(e.contains("grey.png") && e.contains("grayscale"), "{e}");
    }

    #[test]
    fn udim_pattern_names_both_tiles() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("s.1001.png"), encode_solid_png([9, 9, 9], 2)).unwrap();
        let pattern = dir.path().join("s.<UDIM>.png");
        let [a, b] = albedo_sources(&pattern);
        assert!(a.unwrap().ends_with("s.1001.png"));
        assert!(b.is_none()); // 1002 absent: filled with the face tile's mean
        let checked = check_albedo(Some(&pattern)).unwrap();
        let out = tempfile::tempdir().unwrap();
        let rec = write_skin_albedo(&checked, out.path()).unwrap();
        assert_eq!(rec[0].origin, "copied");
        assert_eq!(rec[1].origin, "mean");
        assert_eq!(summarize_png(&out.path().join(SKIN_ALBEDO_TILES[1])).unwrap().mean_srgb, [9, 9, 9]);
    }
}
