//! Generated eye and lash textures, laid out on the ICT-FaceKit template's UVs (measured
//! on its neutral; docs/assembly.md "Eyes in a renderer"):
//!
//! - **Eyeball sclera** (`M_Sclera*`, UV tile 1001 of the eyeball): the front of the eye
//!   is the centre of a disc at (0.5, 0.5); the radius `ρ` from it grows with the angle from
//!   the eye's axis: the cornea's bulge is `ρ < 0.10` (lateral distance from the axis
//!   < 5.5 mm), the equator `ρ ≈ 0.38`. The sclera texture is RGBA: clear (alpha 0) over the
//!   cornea, so the iris behind it shows, opaque from the limbus out.
//! - **Iris** (`M_Iris*`, an inner shell): the front is again a disc about (0.5, 0.5): the
//!   pupil's rim at `ρ` 0.05–0.10 (1.3–2.0 mm from the axis; the mesh has a hole inside
//!   it, through which the shell's back, also Iris, is seen), the iris out to `ρ ≈ 0.35`
//!   (5.6 mm), where the shell goes behind the sclera; the rest of the UV square (the
//!   shell's sides and back) is what the pupil shows: black.
//! - **Lashes** (u 6–7, tile 1007): six cards per eye, stacked in v — three lower-lid
//!   cards (v 0.014–0.154, 0.180–0.320, 0.346–0.486) and three upper-lid cards (0.516–0.656,
//!   0.682–0.822, 0.848–0.988); u runs along the lid, over 6.01–6.49 for the right eye and
//!   6.51–6.99 for the left (growing with x on both); in each card the root (on the lid) is
//!   at the top v edge and the tip at the bottom. The mask draws
//!   tapered, curved strands from root to tip (single channel, the opacity).
//! - **Eye occlusion** (tile 1001): a strip over the eyeball along the opening; v = 0 is
//!   on the lower lid, v ≈ 0.36 1 mm inside it, v 0.52–0.60 the middle of the opening
//!   (2.5 mm from the lids), v ≈ 0.75 1.3 mm below the upper lid, v = 1 on the upper lid.
//!   The mask (single channel, the opacity of a black film) is the soft shadow of the lids
//!   on the eyeball: strongest at the lids, none in the middle.
//!
//! Every texture is computed from fixed formulas (no randomness but a fixed hash), so the
//! bytes are the same on every run.

use glam::Vec3;

/// Relative to the rig file.
pub const IRIS_TEXTURE: &str = "textures/iris.png";
pub const SCLERA_TEXTURE: &str = "textures/sclera.png";
pub const LASHES_TEXTURE: &str = "textures/lashes_opacity.png";
pub const OCCLUSION_TEXTURE: &str = "textures/eye_occlusion_opacity.png";

/// The lashes' alpha test: a texel is lash where the mask exceeds this.
pub const LASHES_OPACITY_THRESHOLD: f32 = 0.3;

/// A texture the rig carries in memory and the writer writes beside the rig: 8-bit
/// samples, `channels` per pixel (1 grey, 3 RGB, 4 RGBA), rows top to bottom (row 0 is
/// v = 1, as image files and USD's `st` agree). Colour channels are sRGB, a single
/// channel or alpha is linear data.
#[derive(Clone, PartialEq, Eq)]
pub struct RigTexture {
    /// Relative to the rig file.
    pub file: String,
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: Vec<u8>,
}

impl std::fmt::Debug for RigTexture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RigTexture({}, {}×{}×{})", self.file, self.width, self.height, self.channels)
    }
}

impl RigTexture {
    fn render(file: &str, size: u32, channels: u8, mut texel: impl FnMut(f32, f32) -> [f32; 4]) -> RigTexture {
        let mut data = Vec::with_capacity((size * size) as usize * channels as usize);
        for row in 0..size {
            let v = 1.0 - (row as f32 + 0.5) / size as f32;
            for col in 0..size {
                let u = (col as f32 + 0.5) / size as f32;
                let t = texel(u, v);
                for c in 0..channels as usize {
                    data.push((t[c].clamp(0.0, 1.0) * 255.0).round() as u8);
                }
            }
        }
        RigTexture { file: file.to_owned(), width: size, height: size, channels, data }
    }

    /// The sample of channel `c` nearest to `(u, v)` in [0, 1] (u, v wrap), as 0–1.
    pub fn sample(&self, u: f32, v: f32, c: usize) -> f32 {
        let x = ((u.rem_euclid(1.0) * self.width as f32) as u32).min(self.width - 1);
        let y = (((1.0 - v.rem_euclid(1.0)) * self.height as f32) as u32).min(self.height - 1);
        self.data[((y * self.width + x) as usize) * self.channels as usize + c] as f32 / 255.0
    }
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// A fixed integer hash in [0, 1).
fn hash(mut x: u32) -> f32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    (x >> 8) as f32 / (1u32 << 24) as f32
}

/// UV radius of the pupil's edge, the iris's outer edge (limbus) and the cornea's edge on
/// the sclera (see the module doc).
pub const PUPIL_RHO: f32 = 0.095;
pub const IRIS_RHO: f32 = 0.35;
pub const CORNEA_RHO: f32 = 0.10;

/// The iris: radial fibres of `colour` (linear RGB) with a lighter collarette, a dark
/// limbal ring, a black pupil and black elsewhere. 512², RGB.
pub fn iris_texture(colour: Vec3) -> RigTexture {
    let tau = std::f32::consts::TAU;
    // Fibres: a sum of angular waves with fixed phases, varying slowly with the radius.
    let waves: Vec<(f32, f32, f32)> = (0..24).map(|k| (7.0 + 9.0 * k as f32, tau * hash(k as u32 + 11), 0.5 + hash(k as u32 + 97))).collect();
    RigTexture::render(IRIS_TEXTURE, 512, 3, |u, v| {
        let (du, dv) = (u - 0.5, v - 0.5);
        let rho = (du * du + dv * dv).sqrt();
        let theta = dv.atan2(du);
        if rho >= IRIS_RHO + 0.02 {
            return [0.0; 4];
        }
        let t = ((rho - PUPIL_RHO) / (IRIS_RHO - PUPIL_RHO)).clamp(0.0, 1.0);
        let mut fib = 0.0;
        for &(n, phase, amp) in &waves {
            fib += amp * (n * theta + phase + 9.0 * t * amp).sin();
        }
        let fib = fib / 24.0f32.sqrt() / 1.2; // about unit variance → ±1
        let collarette = 0.35 * (-((t - 0.28) / 0.08).powi(2)).exp();
        let shade = (1.0 + 0.28 * fib + collarette) * (1.0 - 0.45 * smoothstep(0.75, 1.0, t));
        let iris = colour * shade.max(0.05);
        // Pupil (black) inside, limbal ring and black beyond outside.
        let inside = smoothstep(PUPIL_RHO - 0.006, PUPIL_RHO + 0.006, rho);
        let outside = 1.0 - smoothstep(IRIS_RHO - 0.01, IRIS_RHO + 0.02, rho);
        let c = iris * inside * outside;
        [linear_to_srgb(c.x), linear_to_srgb(c.y), linear_to_srgb(c.z), 1.0]
    })
}

/// The sclera: off-white, a little warmer towards the back; alpha 0 (clear) over the
/// cornea, opaque from the limbus out. 512², RGBA.
pub fn sclera_texture() -> RigTexture {
    let white = Vec3::new(0.80, 0.78, 0.75);
    let warm = Vec3::new(0.72, 0.55, 0.52);
    RigTexture::render(SCLERA_TEXTURE, 512, 4, |u, v| {
        let (du, dv) = (u - 0.5, v - 0.5);
        let rho = (du * du + dv * dv).sqrt();
        let c = white.lerp(warm, 0.35 * smoothstep(0.15, 0.4, rho));
        let alpha = smoothstep(CORNEA_RHO - 0.01, CORNEA_RHO + 0.015, rho);
        [linear_to_srgb(c.x), linear_to_srgb(c.y), linear_to_srgb(c.z), alpha]
    })
}

/// The lash cards' opacity: tapered strands from each card's root edge to its tip, on
/// both eyes' cards (the right eye's at u 0.01–0.49 of the tile, the left eye's at
/// 0.51–0.99; on both u grows with x, so "outwards" is −u on the right, +u on the left).
/// 1024², one channel.
pub fn lashes_texture() -> RigTexture {
    const SIZE: usize = 1024;
    // (v of the tip edge, v of the root edge, strands, length share, upper lid).
    let cards = [
        (0.014f32, 0.154f32, 12u32, 0.50f32, false),
        (0.180, 0.320, 12, 0.60, false),
        (0.346, 0.486, 12, 0.70, false),
        (0.516, 0.656, 36, 0.80, true),
        (0.682, 0.822, 36, 0.90, true),
        (0.848, 0.988, 36, 1.00, true),
    ];
    // (u range of the cards, the direction of the eye's outer corner in u).
    let halves = [((0.015f32, 0.485f32), -1.0f32), ((0.515, 0.985), 1.0)];
    let mut img = vec![0f32; SIZE * SIZE];
    let mut splat = |u: f32, v: f32, radius_px: f32| {
        let cx = u * SIZE as f32;
        let cy = (1.0 - v) * SIZE as f32;
        let r = radius_px.max(0.5);
        let (x0, x1) = ((cx - r - 1.0).floor() as i64, (cx + r + 1.0).ceil() as i64);
        let (y0, y1) = ((cy - r - 1.0).floor() as i64, (cy + r + 1.0).ceil() as i64);
        for y in y0.max(0)..y1.min(SIZE as i64) {
            for x in x0.max(0)..x1.min(SIZE as i64) {
                let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
                let cover = (r + 0.5 - d).clamp(0.0, 1.0);
                let p = &mut img[y as usize * SIZE + x as usize];
                *p = p.max(cover);
            }
        }
    };
    let mut seed = 1u32;
    for (side, &((u0, u1), outwards)) in halves.iter().enumerate() {
        for (k, &(tip, root, n, share, upper)) in cards.iter().enumerate() {
            let height = root - tip;
            for i in 0..n {
                seed += 1;
                let h = |j: u32| hash(seed * 31 + j + 1000 * k as u32 + 7000 * side as u32);
                // Roots spread along the lid, jittered; shorter towards the corners.
                let t = (i as f32 + 0.2 + 0.6 * h(0)) / n as f32;
                let ur = u0 + (u1 - u0) * t;
                let corner = (std::f32::consts::PI * t).sin().powf(0.6);
                let len = height * share * (0.55 + 0.45 * corner) * (0.8 + 0.2 * h(1));
                // A gentle curve towards the outer corner.
                let bend = outwards * (0.010 + 0.012 * h(2)) * if upper { 1.0 } else { 0.7 };
                let width = if upper { 1.9 } else { 1.4 } * (0.85 + 0.3 * h(3));
                let steps = (len * SIZE as f32 * 2.0) as u32 + 2;
                for s in 0..=steps {
                    let a = s as f32 / steps as f32;
                    let u = ur + bend * a * a + 0.004 * (h(4) - 0.5) * a;
                    let v = root - 0.004 - len * a;
                    splat(u, v, width * (1.0 - 0.75 * a));
                }
            }
        }
    }
    let data = img.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    RigTexture { file: LASHES_TEXTURE.to_owned(), width: SIZE as u32, height: SIZE as u32, channels: 1, data }
}

/// The eye occlusion's opacity: the lids' soft shadow on the eyeball (upper lid darker),
/// deeper in the corners, clear in the middle of the opening. 256², one channel.
pub fn occlusion_texture() -> RigTexture {
    RigTexture::render(OCCLUSION_TEXTURE, 256, 1, |u, v| {
        let lower = 0.45 * (1.0 - smoothstep(0.0, 0.34, v)).powi(2);
        let upper = 0.65 * smoothstep(0.76, 1.0, v).powi(2);
        let corner = 0.25 * (1.0 - smoothstep(0.0, 0.12, u.min(1.0 - u))).powi(2);
        [(lower.max(upper) + corner).min(0.8); 4]
    })
}

/// Every generated eye texture with the default (brown) iris.
pub fn default_textures(iris_colour: Vec3) -> Vec<RigTexture> {
    // Four independent renders, side by side where a core is free.
    let ((iris, sclera), (lashes, occlusion)) =
        rayon::join(|| rayon::join(|| iris_texture(iris_colour), sclera_texture), || rayon::join(lashes_texture, occlusion_texture));
    vec![iris, sclera, lashes, occlusion]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sclera_is_clear_over_the_cornea_and_opaque_beyond() {
        let s = sclera_texture();
        assert_eq!(s.sample(0.5, 0.5, 3), 0.0);
        assert_eq!(s.sample(0.5 + 0.08, 0.5, 3), 0.0);
        assert_eq!(s.sample(0.5, 0.5 + 0.13, 3), 1.0);
        assert!(s.sample(0.5, 0.5 + 0.3, 0) > 0.85);
    }

    #[test]
    fn iris_has_a_black_pupil_a_coloured_iris_and_black_beyond() {
        let brown = Vec3::new(0.125, 0.042, 0.016);
        let t = iris_texture(brown);
        assert!(t.sample(0.5 + 0.06, 0.5, 0) < 0.02);
        let mid: f32 = (0..32).map(|k| t.sample(0.5 + 0.2 * (k as f32 * 0.2).cos(), 0.5 + 0.2 * (k as f32 * 0.2).sin(), 0)).sum::<f32>() / 32.0;
        assert!(mid > 0.25, "iris red channel {mid}");
        assert!(t.sample(0.03, 0.97, 0) < 0.01);
        assert!(t.sample(0.5, 0.5 + 0.45, 0) < 0.01);
        assert_ne!(t, iris_texture(Vec3::new(0.07, 0.16, 0.3)));
    }

    #[test]
    fn lashes_are_strands_not_a_band() {
        let t = lashes_texture();
        let upper_root_v = 0.988 - 0.01;
        // Along a line just under an upper card's root edge, on both eyes' cards: several
        // separate strands.
        for u0 in [0.02, 0.52] {
            let row: Vec<bool> = (0..400).map(|k| t.sample(u0 + 0.46 * k as f32 / 400.0, upper_root_v, 0) > LASHES_OPACITY_THRESHOLD).collect();
            let strands = row.windows(2).filter(|w| !w[0] && w[1]).count();
            let cover = row.iter().filter(|&&b| b).count() as f32 / row.len() as f32;
            assert!(strands >= 15, "{strands} strands");
            assert!(cover > 0.1 && cover < 0.7, "covered {cover}");
        }
        // Nothing between the eyes' cards (u 0.49–0.51), between cards, or at the tips' far end.
        assert_eq!(t.sample(0.5, 0.7, 0), 0.0);
        assert_eq!(t.sample(0.75, 0.5, 0), 0.0);
        assert_eq!(t.sample(0.25, 0.5, 0), 0.0);
        assert_eq!(lashes_texture(), t);
    }

    #[test]
    fn occlusion_is_dark_at_the_lids_and_clear_in_the_middle() {
        let t = occlusion_texture();
        assert!(t.sample(0.5, 0.995, 0) > 0.5);
        assert!(t.sample(0.5, 0.01, 0) > 0.35);
        assert_eq!(t.sample(0.5, 0.55, 0), 0.0);
    }
}
