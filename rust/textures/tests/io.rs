//! Texture I/O: exact write → read round trips for PNG (8/16-bit, sRGB and linear) and
//! EXR (half and float; Y, RGB), colour-space tagging, orientation, and errors.

use facerig_textures::io::*;
use std::path::Path;

/// A deterministic texture with a gradient, a ramp over every channel and a few spikes.
fn pattern(width: usize, height: usize, channels: usize, scale: f32, offset: f32) -> Texture {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    Texture::from_fn(width, height, channels, |x, y, px| {
        for (c, v) in px.iter_mut().enumerate() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state >> 40) as f32 / (1u64 << 24) as f32;
            *v = offset + scale * (0.5 * noise + 0.3 * x as f32 / width as f32 + 0.2 * (y + c) as f32 / (height + channels) as f32);
        }
    })
}

fn all_png_options() -> Vec<PngOptions> {
    let mut v = Vec::new();
    for depth in [BitDepth::Eight, BitDepth::Sixteen] {
        for space in [ColorSpace::Srgb, ColorSpace::Linear] {
            v.push(PngOptions { depth, space, compression: PngCompression::Fast });
        }
    }
    v
}

#[test]
fn png_round_trips_are_exact_for_quantized_values() {
    let dir = tempfile::tempdir().unwrap();
    for channels in 1..=4 {
        for options in all_png_options() {
            let t = quantize_png(&pattern(37, 23, channels, 1.0, 0.0), options);
            let p = dir.path().join(format!("t{channels}.png"));
            write_png(&p, &t, options).unwrap();
            let (back, info) = read_png(&p).unwrap();
            assert_eq!(info, PngInfo { depth: options.depth, space: options.space });
            assert_eq!((back.width, back.height, back.channels), (37, 23, channels));
            assert!(back.data == t.data, "{channels} channels, {options:?}: values differ");
            // Writing what was read gives the same bytes.
            let p2 = dir.path().join("again.png");
            write_png(&p2, &back, options).unwrap();
            assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&p2).unwrap());
        }
    }
}

#[test]
fn every_png_code_survives_decode_encode() {
    for (depth, n) in [(BitDepth::Eight, 256u32), (BitDepth::Sixteen, 65536)] {
        for space in [ColorSpace::Srgb, ColorSpace::Linear] {
            let options = PngOptions { depth, space, compression: PngCompression::Fast };
            let max = depth.max_code();
            // One texel per code, at (about) its decoded value.
            let values: Vec<f32> = (0..n)
                .map(|k| if space == ColorSpace::Srgb { png::srgb_to_linear(k as f64 / max) as f32 } else { (k as f64 / max) as f32 })
                .collect();
            let q = quantize_png(&Texture::from_data(n as usize, 1, 1, values), options);
            let distinct: std::collections::BTreeSet<u32> = q.data.iter().map(|v| v.to_bits()).collect();
            assert_eq!(distinct.len(), n as usize, "{depth:?} {space:?}: every code is its own value");
            assert!(quantize_png(&q, options).data == q.data, "{depth:?} {space:?}: decode → encode is the identity");
        }
    }
}

#[test]
fn png_values_come_back_within_half_a_code() {
    let dir = tempfile::tempdir().unwrap();
    for options in all_png_options() {
        let t = pattern(64, 16, 3, 1.0, 0.0);
        let p = dir.path().join("a.png");
        write_png(&p, &t, options).unwrap();
        let (back, _) = read_png(&p).unwrap();
        let step = 1.0 / options.depth.max_code() as f32;
        for (a, b) in t.data.iter().zip(&back.data) {
            // Compare in the encoded domain, where codes are uniform.
            let enc = |v: f32| if options.space == ColorSpace::Srgb { png::linear_to_srgb(v as f64) as f32 } else { v };
            assert!((enc(*a) - enc(*b)).abs() <= 0.5 * step + 1e-6, "{options:?}: {a} → {b}");
        }
    }
    // Out-of-range values are clamped, NaN writes as 0.
    let t = Texture::from_data(3, 1, 1, vec![-0.5, 2.0, f32::NAN]);
    let p = dir.path().join("clamp.png");
    write_png(&p, &t, PngOptions::LINEAR16).unwrap();
    assert_eq!(read_png(&p).unwrap().0.data, vec![0.0, 1.0, 0.0]);
}

/// The sRGB chunk (with the fallback gAMA and cHRM) on sRGB files, gAMA 1.0 on linear
/// ones: what OpenImageIO and Blender read as the colour space.
#[test]
fn png_colour_space_chunks() {
    let chunks = |bytes: &[u8]| -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        let mut i = 8;
        while i + 8 <= bytes.len() {
            let len = u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
            let name = String::from_utf8_lossy(&bytes[i + 4..i + 8]).to_string();
            out.push((name, bytes[i + 8..i + 8 + len].to_vec()));
            i += 12 + len;
        }
        out
    };
    let t = pattern(8, 8, 3, 1.0, 0.0);
    let srgb = chunks(&png::encode_png(&t, PngOptions::SRGB8).unwrap());
    let names: Vec<&str> = srgb.iter().map(|(n, _)| n.as_str()).collect();
    assert!(names.contains(&"sRGB") && names.contains(&"gAMA") && names.contains(&"cHRM"), "{names:?}");
    let gama = &srgb.iter().find(|(n, _)| n == "gAMA").unwrap().1;
    assert_eq!(u32::from_be_bytes(gama[..4].try_into().unwrap()), 45455);
    assert!(!names.contains(&"tIME") && !names.contains(&"tEXt"), "no time or text: deterministic bytes");
    let linear = chunks(&png::encode_png(&t, PngOptions::LINEAR16).unwrap());
    let names: Vec<&str> = linear.iter().map(|(n, _)| n.as_str()).collect();
    assert!(!names.contains(&"sRGB"), "{names:?}");
    let gama = &linear.iter().find(|(n, _)| n == "gAMA").unwrap().1;
    assert_eq!(u32::from_be_bytes(gama[..4].try_into().unwrap()), 100_000);
    // A mid-grey linear value is stored as its sRGB code in an sRGB file.
    let grey = Texture::filled(1, 1, 1, 0.214_041_14);
    let (back, _) = png::decode_png(&png::encode_png(&grey, PngOptions::SRGB8).unwrap(), Path::new("grey.png")).unwrap();
    let code = (png::linear_to_srgb(back.data[0] as f64) * 255.0).round();
    assert_eq!(code, 128.0);
}

#[test]
fn exr_float_round_trips_every_bit() {
    let dir = tempfile::tempdir().unwrap();
    for channels in 1..=4 {
        for compression in [ExrCompression::None, ExrCompression::Zip, ExrCompression::Piz] {
            let mut t = pattern(33, 17, channels, 40.0, -20.0);
            // Awkward values: signed zero, tiny, huge, subnormal.
            t.data[0] = -0.0;
            t.data[1] = 1e-30;
            t.data[2] = 3.4e38;
            t.data[3] = f32::from_bits(1);
            let p = dir.path().join(format!("f{channels}.exr"));
            write_exr(&p, &t, ExrOptions { precision: ExrPrecision::Float, compression }).unwrap();
            let back = read_exr(&p).unwrap();
            assert_eq!((back.width, back.height, back.channels), (33, 17, channels));
            let bits = |t: &Texture| t.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&back), bits(&t), "{channels} channels, {compression:?}");
        }
    }
}

#[test]
fn exr_half_round_trips_half_values_exactly() {
    let dir = tempfile::tempdir().unwrap();
    for channels in [1, 3] {
        let t = pattern(50, 20, channels, 10.0, -5.0);
        let halved = quantize_exr(&t, ExrOptions::HALF);
        let p = dir.path().join("h.exr");
        write_exr(&p, &t, ExrOptions::HALF).unwrap();
        let back = read_exr(&p).unwrap();
        assert_eq!(back.data, halved.data);
        for (a, b) in t.data.iter().zip(&back.data) {
            assert!((a - b).abs() <= a.abs() * 1e-3 + 1e-6, "{a} → {b}");
        }
        // And the half values themselves write back to the same bytes.
        let p2 = dir.path().join("h2.exr");
        write_exr(&p2, &back, ExrOptions::HALF).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&p2).unwrap());
    }
}

/// Row 0 is the top in both formats (EXR's first scan line, PNG's first row).
#[test]
fn orientation_and_channel_order() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = Texture::filled(4, 3, 3, 0.0);
    t.texel_mut(0, 0).copy_from_slice(&[1.0, 0.0, 0.0]); // top left: red
    t.texel_mut(3, 2).copy_from_slice(&[0.0, 0.0, 1.0]); // bottom right: blue
    assert_eq!(t.texel_uv(0, 0), [0.125, 1.0 - 1.0 / 6.0]);
    let p = dir.path().join("o.exr");
    write_exr(&p, &t, ExrOptions::FLOAT).unwrap();
    let back = read_texture(&p).unwrap();
    assert_eq!(back.texel(0, 0), &[1.0, 0.0, 0.0]);
    assert_eq!(back.texel(3, 2), &[0.0, 0.0, 1.0]);
    let p = dir.path().join("o.png");
    write_png(&p, &t, PngOptions::SRGB8).unwrap();
    let back = read_texture(&p).unwrap();
    assert_eq!(back.texel(0, 0), &[1.0, 0.0, 0.0]);
    assert_eq!(back.texel(3, 2), &[0.0, 0.0, 1.0]);
    assert_eq!(back.channel(2).data[11], 1.0);
}

#[test]
fn damaged_and_unsupported_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let t = pattern(16, 16, 1, 1.0, 0.0);
    let png_path = dir.path().join("cut.png");
    let bytes = png::encode_png(&t, PngOptions::SRGB8).unwrap();
    std::fs::write(&png_path, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_texture(&png_path).unwrap_err().to_string();
    assert!(e.contains("cut.png"), "{e}");
    let exr_path = dir.path().join("cut.exr");
    let bytes = exr::encode_exr(&t, ExrOptions::HALF).unwrap();
    std::fs::write(&exr_path, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_texture(&exr_path).unwrap_err().to_string();
    assert!(e.contains("cut.exr"), "{e}");
    let e = read_texture(&dir.path().join("missing.exr")).unwrap_err().to_string();
    assert!(e.contains("missing.exr"), "{e}");
    assert!(read_texture(&dir.path().join("x.tif")).unwrap_err().to_string().contains("not a .png or .exr"));
    assert!(write_png(&dir.path().join("five.png"), &Texture::filled(2, 2, 5, 0.0), PngOptions::SRGB8).is_err());
    assert!(!dir.path().join("five.png").exists(), "a failed write leaves nothing");

    // Finiteness: the EXR reader itself refuses a NaN texel, naming it.
    let mut bad = pattern(8, 8, 1, 1.0, 0.0);
    bad.data[5] = f32::NAN;
    let p = dir.path().join("nan.exr");
    write_exr(&p, &bad, ExrOptions::FLOAT).unwrap();
    let e = check_texture_file(&p, None).unwrap_err().to_string();
    assert!(e.contains("nan.exr") && e.contains("texel (5, 0) of channel Y is NaN"), "{e}");
    let p = dir.path().join("ok.exr");
    write_exr(&p, &pattern(8, 8, 1, 1.0, 0.0), ExrOptions::FLOAT).unwrap();
    assert!(check_texture_file(&p, Some((0.0, 1.0))).is_ok());
    assert!(check_texture_file(&p, Some((0.0, 0.1))).unwrap_err().to_string().contains("outside"));
}
