//! The contact sheet: one PNG per subject for people to look at. Cells of three
//! thumbnails — albedo, specular intensity (grey, ×1.25), displacement (relief-shaded,
//! light from the upper left, heights ×3) — for the neutral and each expression, three
//! cells per row, each labelled with its short name (`N`, `E01` …).

use super::maps::Maps;
use facerig_textures::Texture;

/// Thumbnail side (pixels).
pub const THUMBNAIL: usize = 128;
const GAP: usize = 2;
const CELL_GAP: usize = 8;
const CELLS_PER_ROW: usize = 3;
const BACKGROUND: f32 = 0.02;

/// Area-averaged downscale of a texture to `size × size` (no upscaling beyond 1:1).
pub fn downscale(t: &Texture, size: usize) -> Texture {
    let size = size.min(t.width);
    let c = t.channels;
    let mut sum = vec![0.0f64; size * size * c];
    let mut count = vec![0u32; size * size];
    for y in 0..t.height {
        let ty = y * size / t.height;
        for x in 0..t.width {
            let tx = x * size / t.width;
            let k = ty * size + tx;
            count[k] += 1;
            for ch in 0..c {
                sum[k * c + ch] += t.data[(y * t.width + x) * c + ch] as f64;
            }
        }
    }
    let data = sum.iter().enumerate().map(|(i, s)| (s / count[i / c].max(1) as f64) as f32).collect();
    Texture::from_data(size, size, c, data)
}

/// Relief shading of a height map (mm) with texels `mm_per_texel` wide, as grey in [0, 1]
/// (0.5 = flat).
pub fn relief(height: &Texture, mm_per_texel: f32) -> Texture {
    let (w, h) = (height.width, height.height);
    let at = |x: isize, y: isize| height.data[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize];
    let light = glam::Vec3::new(-1.0, 1.0, 1.2).normalize();
    let exaggerate = 3.0;
    Texture::from_fn(w, h, 1, |x, y, px| {
        let (x, y) = (x as isize, y as isize);
        let dx = (at(x + 1, y) - at(x - 1, y)) * 0.5 * exaggerate;
        // Pixel y points down; surface v up.
        let dy = (at(x, y - 1) - at(x, y + 1)) * 0.5 * exaggerate;
        let n = glam::Vec3::new(-dx, -dy, mm_per_texel).normalize();
        px[0] = (0.5 * n.dot(light) / light.z).clamp(0.0, 1.0);
    })
}

const GLYPHS: &[(char, [u8; 5])] = &[
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 1, 1, 1]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('E', [7, 4, 7, 4, 7]),
    ('N', [5, 7, 7, 5, 5]),
];

fn draw_label(sheet: &mut Texture, x0: usize, y0: usize, text: &str) {
    let scale = 2;
    for (k, ch) in text.chars().enumerate() {
        let Some((_, rows)) = GLYPHS.iter().find(|(c, _)| *c == ch) else { continue };
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..3 {
                if bits & (4 >> rx) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let (x, y) = (x0 + (k * 4 + rx) * scale + sx, y0 + ry * scale + sy);
                        if x < sheet.width && y < sheet.height {
                            sheet.texel_mut(x, y).copy_from_slice(&[1.0, 1.0, 0.2]);
                        }
                    }
                }
            }
        }
    }
}

fn blit(sheet: &mut Texture, thumb: &Texture, x0: usize, y0: usize, gain: f32) {
    for y in 0..thumb.height {
        for x in 0..thumb.width {
            let v = thumb.texel(x, y);
            let rgb = if thumb.channels >= 3 { [v[0], v[1], v[2]] } else { [v[0]; 3] };
            sheet.texel_mut(x0 + x, y0 + y).copy_from_slice(&rgb.map(|c| (c * gain).clamp(0.0, 1.0)));
        }
    }
}

/// Contact-sheet thumbnails of a map set: albedo and specular downscaled, displacement
/// relief-shaded at full resolution (so fine relief survives) and then downscaled.
pub fn thumbnail_maps(maps: &Maps, mm_per_texel: f32) -> Maps {
    Maps {
        albedo: downscale(&maps.albedo, THUMBNAIL),
        specular: downscale(&maps.specular, THUMBNAIL),
        displacement: downscale(&relief(&maps.displacement, mm_per_texel), THUMBNAIL),
    }
}

/// The sheet (linear RGB, to be written as sRGB PNG) for `(label, full maps)`.
pub fn contact_sheet(entries: &[(String, &Maps)], mm_per_texel: f32) -> Texture {
    let thumbs: Vec<(String, Maps)> = entries.iter().map(|(l, m)| (l.clone(), thumbnail_maps(m, mm_per_texel))).collect();
    let refs: Vec<(String, &Maps)> = thumbs.iter().map(|(l, m)| (l.clone(), m)).collect();
    contact_sheet_prepared(&refs)
}

/// The sheet from thumbnails made by [`thumbnail_maps`].
pub fn contact_sheet_prepared(entries: &[(String, &Maps)]) -> Texture {
    let t = entries.first().map(|(_, m)| m.albedo.width).unwrap_or(THUMBNAIL);
    let cell_w = 3 * t + 2 * GAP;
    let rows = entries.len().div_ceil(CELLS_PER_ROW);
    let width = CELLS_PER_ROW * cell_w + (CELLS_PER_ROW + 1) * CELL_GAP;
    let height = rows * t + (rows + 1) * CELL_GAP;
    let mut sheet = Texture::filled(width, height, 3, BACKGROUND);
    for (k, (label, maps)) in entries.iter().enumerate() {
        let (cx, cy) = (k % CELLS_PER_ROW, k / CELLS_PER_ROW);
        let x0 = CELL_GAP + cx * (cell_w + CELL_GAP);
        let y0 = CELL_GAP + cy * (t + CELL_GAP);
        blit(&mut sheet, &maps.albedo, x0, y0, 1.0);
        blit(&mut sheet, &maps.specular, x0 + t + GAP, y0, 1.25);
        // The relief is grey in sRGB terms: undo the PNG's encoding so 0.5 shows mid-grey.
        let shaded = Texture { data: maps.displacement.data.iter().map(|&v| srgb_decode(v)).collect(), ..maps.displacement.clone() };
        blit(&mut sheet, &shaded, x0 + 2 * (t + GAP), y0, 1.0);
        draw_label(&mut sheet, x0 + 3, y0 + 3, label);
    }
    sheet
}

fn srgb_decode(v: f32) -> f32 {
    facerig_textures::io::png::srgb_to_linear(v.clamp(0.0, 1.0) as f64) as f32
}

/// `N` for the neutral, `E04` for `E04_AU6+AU12`.
pub fn short_label(name: &str) -> String {
    name.split('_').next().unwrap_or(name).chars().take(3).collect()
}
