//! The two-chromophore skin albedo: a thin epidermis whose melanin absorbs on the way in
//! and out, over a semi-infinite, scattering dermis whose blood absorbs (docs/textures-synth.md).
//!
//! Per wavelength λ (400–700 nm, 10 nm steps):
//! ```text
//! μ_epi(λ) = C_m [β μ_eu(λ) + (1 − β) μ_pheo(λ)] + (1 − C_m) μ_base(λ)
//! μ_der(λ) = C_h [γ μ_HbO2(λ) + (1 − γ) μ_Hb(λ)] + (1 − C_h) μ_base(λ)
//! R(λ)     = exp(−2 d_epi μ_epi(λ)) · R_d(a′),   a′ = μ′_s / (μ′_s + μ_der)
//! R_d(a′)  = (a′/2) (1 + exp(−(4/3) A √(3(1 − a′)))) exp(−√(3(1 − a′)))
//! ```
//! with `μ_eu = 6.6·10¹¹ λ^−3.33`, `μ_pheo = 2.9·10¹⁵ λ^−4.75`,
//! `μ_base = 0.0244 + 8.53 exp(−(λ − 154)/66.2)` (mm⁻¹, Donner & Jensen 2006), blood
//! `μ_Hb* = ln 10 · ε(λ) · 150 g/L / 64 500 g/mol` from Prahl's molar extinction
//! coefficients, dermal reduced scattering `μ′_s = 2·10⁴ λ^−1.5 + 2·10¹¹ λ^−4` mm⁻¹
//! (Jacques), `A = 3.25` (n = 1.4) and `d_epi` = [`EPIDERMIS_MM`]. The spectrum is
//! integrated against the CIE 1931 observer (Wyman–Sloan–Shirley fit) under a 6504 K
//! Planckian illuminant, converted to linear sRGB and white-balanced so that a perfect
//! reflector is (1, 1, 1).
//!
//! Per subject, a [`ChromophoreLut`] tabulates linear RGB over log-spaced `(C_m, C_h)`
//! for the subject's melanin type `β` and oxygenation `γ`; texels read it bilinearly.

/// Epidermis thickness (mm).
pub const EPIDERMIS_MM: f64 = 0.06;
/// Scale of Jacques' dermal reduced scattering (facial dermis scatters more than the
/// forearm data it was fitted to).
pub const DERMIS_SCATTERING: f64 = 1.6;
/// Shape of the gamma distribution of path lengths through the epidermis.
pub const PATH_SHAPE: f64 = 1.5;
/// Wavelengths: 400, 410, …, 700 nm.
pub const WAVELENGTHS: usize = 31;

/// Molar extinction (cm⁻¹/M) of oxy- and deoxy-haemoglobin, 400–700 nm in 10 nm steps
/// (after Prahl's compilation).
const HB: [(f64, f64); WAVELENGTHS] = [
    (266_232.0, 223_296.0),
    (466_840.0, 303_956.0),
    (480_360.0, 407_560.0),
    (187_880.0, 528_600.0),
    (103_292.0, 413_280.0),
    (62_816.0, 103_292.0),
    (44_480.0, 23_388.8),
    (33_209.2, 16_156.4),
    (26_629.2, 14_550.0),
    (23_684.4, 16_684.0),
    (20_932.8, 20_862.0),
    (20_035.2, 25_773.6),
    (24_202.4, 31_589.6),
    (39_956.8, 39_036.4),
    (53_236.0, 46_592.0),
    (43_016.0, 53_412.0),
    (32_613.2, 53_788.0),
    (44_496.0, 45_072.0),
    (50_104.0, 37_020.0),
    (14_400.8, 28_324.4),
    (3_200.0, 14_677.2),
    (1_506.0, 9_443.6),
    (942.0, 6_509.6),
    (610.0, 5_148.8),
    (442.0, 4_345.2),
    (368.0, 3_750.1),
    (319.6, 3_226.6),
    (294.0, 2_795.1),
    (277.6, 2_407.9),
    (276.0, 2_052.0),
    (290.0, 1_794.3),
];

fn lambda(i: usize) -> f64 {
    400.0 + 10.0 * i as f64
}

fn lobe(l: f64, mu: f64, s1: f64, s2: f64) -> f64 {
    let s = if l < mu { s1 } else { s2 };
    (-0.5 * ((l - mu) / s).powi(2)).exp()
}

/// CIE 1931 2° colour matching functions (Wyman, Sloan & Shirley 2013, multi-lobe fit).
fn cmf(l: f64) -> [f64; 3] {
    let x = 1.056 * lobe(l, 599.8, 37.9, 31.0) + 0.362 * lobe(l, 442.0, 16.0, 26.7) - 0.065 * lobe(l, 501.1, 20.4, 26.2);
    let y = 0.821 * lobe(l, 568.8, 46.9, 40.5) + 0.286 * lobe(l, 530.9, 16.3, 31.1);
    let z = 1.217 * lobe(l, 437.0, 11.8, 36.0) + 0.681 * lobe(l, 459.0, 26.0, 13.8);
    [x, y, z]
}

/// Planck's law at 6504 K (relative).
fn illuminant(l: f64) -> f64 {
    let lm = l * 1e-9;
    let c2 = 1.438_776_9e-2;
    1.0 / (lm.powi(5) * ((c2 / (lm * 6504.0)).exp() - 1.0))
}

fn xyz_to_linear_srgb(xyz: [f64; 3]) -> [f64; 3] {
    let [x, y, z] = xyz;
    [3.2406 * x - 1.5372 * y - 0.4986 * z, -0.9689 * x + 1.8758 * y + 0.0415 * z, 0.0557 * x - 0.2040 * y + 1.0570 * z]
}

/// Spectrum → white-balanced linear sRGB.
fn to_rgb(spectrum: &[f64; WAVELENGTHS]) -> [f64; 3] {
    let integrate = |s: &dyn Fn(usize) -> f64| {
        let mut xyz = [0.0; 3];
        for i in 0..WAVELENGTHS {
            let c = cmf(lambda(i));
            let e = illuminant(lambda(i)) * s(i);
            for k in 0..3 {
                xyz[k] += c[k] * e;
            }
        }
        xyz_to_linear_srgb(xyz)
    };
    let white = integrate(&|_| 1.0);
    let rgb = integrate(&|i| spectrum[i]);
    [rgb[0] / white[0], rgb[1] / white[1], rgb[2] / white[2]]
}

/// Skin reflectance spectrum for melanin `cm`, blood `ch` (volume fractions), eumelanin
/// share `beta` and oxygenation `gamma`.
pub fn reflectance(cm: f64, ch: f64, beta: f64, gamma: f64) -> [f64; WAVELENGTHS] {
    let mut out = [0.0; WAVELENGTHS];
    for (i, o) in out.iter_mut().enumerate() {
        let l = lambda(i);
        let base = 0.0244 + 8.53 * (-(l - 154.0) / 66.2).exp();
        let eu = 6.6e11 * l.powf(-3.33);
        let pheo = 2.9e15 * l.powf(-4.75);
        let mu_epi = cm * (beta * eu + (1.0 - beta) * pheo) + (1.0 - cm) * base;
        // whole blood, mm⁻¹: ln10 · ε [cm⁻¹/M] · 150 g/L / 64500 g/mol / 10
        let blood = |eps: f64| std::f64::consts::LN_10 * eps * 150.0 / 64_500.0 / 10.0;
        let (oxy, deoxy) = HB[i];
        let mu_der = ch * (gamma * blood(oxy) + (1.0 - gamma) * blood(deoxy)) + (1.0 - ch) * base;
        let mus = DERMIS_SCATTERING * (2e4 * l.powf(-1.5) + 2e11 * l.powf(-4.0));
        let a = mus / (mus + mu_der);
        let s = (3.0 * (1.0 - a)).sqrt();
        let rd = 0.5 * a * (1.0 + (-(4.0 / 3.0) * 3.25 * s).exp()) * (-s).exp();
        // Diffuse light crosses the epidermis along gamma-distributed paths (shape k, mean
        // 2 d): T = E[exp(−μ L)] = (1 + 2 d μ / k)^−k.
        let t = (1.0 + 2.0 * EPIDERMIS_MM * mu_epi / PATH_SHAPE).powf(-PATH_SHAPE);
        *o = t * rd;
    }
    out
}

/// Linear sRGB albedo of skin (clamped to [0, 1]).
pub fn albedo(cm: f64, ch: f64, beta: f64, gamma: f64) -> [f32; 3] {
    to_rgb(&reflectance(cm, ch, beta, gamma)).map(|v| v.clamp(0.0, 1.0) as f32)
}

/// Range of the tables (volume fractions).
pub const CM_RANGE: (f32, f32) = (0.001, 0.5);
pub const CH_RANGE: (f32, f32) = (0.001, 0.4);
const LUT_N: usize = 48;

/// Linear RGB over log-spaced melanin × blood for one `(β, γ)`.
#[derive(Clone, Debug)]
pub struct ChromophoreLut {
    rgb: Vec<[f32; 3]>,
}

impl ChromophoreLut {
    pub fn new(beta: f32, gamma: f32) -> ChromophoreLut {
        let mut rgb = Vec::with_capacity(LUT_N * LUT_N);
        for j in 0..LUT_N {
            let ch = Self::axis(CH_RANGE, j);
            for i in 0..LUT_N {
                let cm = Self::axis(CM_RANGE, i);
                rgb.push(albedo(cm as f64, ch as f64, beta as f64, gamma as f64));
            }
        }
        ChromophoreLut { rgb }
    }

    fn axis(range: (f32, f32), i: usize) -> f32 {
        (range.0.ln() + (range.1.ln() - range.0.ln()) * i as f32 / (LUT_N - 1) as f32).exp()
    }

    fn coord(range: (f32, f32), v: f32) -> f32 {
        let t = (v.clamp(range.0, range.1).ln() - range.0.ln()) / (range.1.ln() - range.0.ln());
        t * (LUT_N - 1) as f32
    }

    /// Linear RGB for melanin `cm` and blood `ch` (clamped to the table's range).
    #[inline]
    pub fn rgb(&self, cm: f32, ch: f32) -> [f32; 3] {
        let (x, y) = (Self::coord(CM_RANGE, cm), Self::coord(CH_RANGE, ch));
        let (x0, y0) = ((x as usize).min(LUT_N - 2), (y as usize).min(LUT_N - 2));
        let (tx, ty) = (x - x0 as f32, y - y0 as f32);
        let at = |i: usize, j: usize| self.rgb[j * LUT_N + i];
        let (a, b, c, d) = (at(x0, y0), at(x0 + 1, y0), at(x0, y0 + 1), at(x0 + 1, y0 + 1));
        let mut out = [0.0; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * tx;
            let bottom = c[k] + (d[k] - c[k]) * tx;
            out[k] = top + (bottom - top) * ty;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_balance_and_chromophore_signs() {
        // A flat unit spectrum is white.
        let w = to_rgb(&[1.0; WAVELENGTHS]);
        assert!(w.iter().all(|v| (v - 1.0).abs() < 1e-9), "{w:?}");
        let fair = albedo(0.01, 0.02, 0.7, 0.75);
        let dark = albedo(0.3, 0.02, 0.7, 0.75);
        assert!(fair[0] > fair[1] && fair[1] > fair[2] * 0.9, "skin is red-dominant: {fair:?}");
        assert!(dark.iter().zip(&fair).all(|(d, f)| d < f), "melanin darkens every channel");
        // More blood: redder (green falls more than red).
        let flushed = albedo(0.01, 0.06, 0.7, 0.75);
        assert!(flushed[0] / flushed[1] > fair[0] / fair[1]);
        // The table agrees with the model at its nodes and between them.
        let lut = ChromophoreLut::new(0.7, 0.75);
        let direct = albedo(0.02, 0.03, 0.7, 0.75);
        let t = lut.rgb(0.02, 0.03);
        assert!(t.iter().zip(&direct).all(|(a, b)| (a - b).abs() < 0.01), "{t:?} vs {direct:?}");
    }
}
