//! One subject's skin maps: neutral albedo, specular intensity and displacement on both
//! skin tiles, and per expression the face tile's maps, driven by the texel strain
//! (docs/textures-synth.md has the equations).

use super::atlas::{Regions, SkinAtlas, TexelKind, TileAtlas, FOLDS};
use super::chromophores::{ChromophoreLut, CH_RANGE, CM_RANGE};
use super::noise::{self, band_pass, cell_point, fbm, hash, lic, lic_rms, unit, Field};
use super::params::SkinParams;
use super::strain::{principal, vertex_metrics, Strain};
use facerig_core::geometry_image::TexelMap;
use facerig_textures::Texture;
use glam::{Vec2, Vec3};

/// Wrinkle wavelengths (mm) of thick (forehead, cheeks) and thin (eyelids, lip skin) skin.
pub const WAVELENGTH_COARSE_MM: f32 = 9.0;
pub const WAVELENGTH_FINE_MM: f32 = 3.6;
/// Share of the compression beyond the threshold that buckling takes up (the rest
/// thickens the dermis): amplitude `A = p_w (ℓ/π) √(BUCKLING_SHARE (ε − ε_c))`.
pub const BUCKLING_SHARE: f32 = 0.15;
/// Extra compression thick skin takes before it wrinkles: cheeks and the sides of the
/// face, chin, lips.
pub const THRESHOLD_THICK: f32 = 0.12;
pub const THRESHOLD_CHIN: f32 = 0.06;
pub const THRESHOLD_LIPS: f32 = 0.03;
/// UV anisotropy (ratio of the neutral metric's principal scales) beyond which the texel
/// grid cannot draw a wrinkle (the lid and lip rims' thin strips): wrinkles fade out
/// between these two ratios.
pub const ANISOTROPY_FADE: (f32, f32) = (3.0, 6.0);
/// Compression beyond which nothing more wrinkles (the lid and lip rims' extreme UVs).
pub const MAX_COMPRESSION: f32 = 0.6;
/// Static expression lines: `STATIC_LINES · a^1.5 · fold_depth` of the subject's own brow
/// raise, brow lowering and smile wrinkles.
pub const STATIC_LINES: f32 = 0.3;
/// Albedo and specular lost at full fold occlusion; the depth (mm) of full occlusion.
pub const FOLD_DARKENING: f32 = 0.35;
pub const FOLD_SPECULAR_LOSS: f32 = 0.45;
pub const OCCLUSION_DEPTH_MM: f32 = 0.5;
/// Area ratios beyond these count as these for flush, blanch and specular.
pub const STRAIN_RESPONSE_RANGE: (f32, f32) = (0.7, 1.4);
/// Specular intensity ∝ J^κ_s under strain.
pub const SPECULAR_STRAIN_EXPONENT: f32 = 0.8;
/// Pores: axis scale λ^κ_p of the opening along each principal direction (a hole in a
/// stretched sheet opens more than the sheet strains), depth ∝ J^−1.
pub const PORE_STRAIN_EXPONENT: f32 = 2.0;
/// Limits of a pore opening's axis scale.
pub const PORE_AXIS_RANGE: (f32, f32) = (0.4, 2.5);
/// Pore spacing (mm), radius (mm), depth (mm) at pore_size 1.
pub const PORE_SPACING_MM: f32 = 1.0;
pub const PORE_RADIUS_MM: f32 = 0.12;
pub const PORE_DEPTH_MM: f32 = 0.08;
/// Smallest rendered pore radius (texels): smaller pores are widened and made shallower
/// with their volume kept.
pub const PORE_MIN_RADIUS_TEXELS: f32 = 0.7;
/// Microrelief (fine lines) wavelength (mm) and depth at age 0 and 1 (mm).
pub const MICRORELIEF_MM: f32 = 2.2;
pub const MICRORELIEF_DEPTH_MM: (f32, f32) = (0.008, 0.05);

/// The three maps of one tile.
#[derive(Clone, Debug, PartialEq)]
pub struct Maps {
    /// Linear reflectance, 3 channels.
    pub albedo: Texture,
    /// Specular intensity in [0, 1].
    pub specular: Texture,
    /// Displacement along the normal (mm, outward positive).
    pub displacement: Texture,
}

/// An expression's face-tile maps and what made them.
#[derive(Clone, Debug)]
pub struct ExpressionMaps {
    pub maps: Maps,
    pub strain: Vec<Strain>,
    /// The wrinkle component of the displacement (mm): buckling wrinkles plus the dynamic
    /// deepening of the static folds. Zero where no direction is compressed past the
    /// subject's threshold.
    pub wrinkle: Vec<f32>,
}

/// Random keys of one subject's noise fields.
#[derive(Clone, Copy, Debug)]
pub struct Keys {
    pub coarse: u64,
    pub fine: u64,
    pub micro: u64,
    pub pores: u64,
    pub freckles: u64,
    pub blotch_m: u64,
    pub blotch_h: u64,
    pub hair: u64,
    pub specular: u64,
}

impl Keys {
    pub fn draw(rng: &mut impl rand::Rng) -> Keys {
        Keys {
            coarse: rng.random(),
            fine: rng.random(),
            micro: rng.random(),
            pores: rng.random(),
            freckles: rng.random(),
            blotch_m: rng.random(),
            blotch_h: rng.random(),
            hair: rng.random(),
            specular: rng.random(),
        }
    }

    /// The same keys with the noise that decides *where* expressions change the maps
    /// redrawn: the wrinkle patterns (coarse and fine band-pass fields) and the pore
    /// layout. Nothing a neutral albedo and geometry show fixes these outside the static
    /// lines, so the mean over redraws is the best any predictor of an expression's change
    /// from those inputs can do (`texture-nets bound`).
    pub fn with_hidden_patterns_redrawn(self, rng: &mut impl rand::Rng) -> Keys {
        Keys { coarse: rng.random(), fine: rng.random(), pores: rng.random(), ..self }
    }
}

/// Per-texel neutral quantities of one tile.
struct TileFields {
    cm: Vec<f32>,
    ch: Vec<f32>,
    hair: Vec<f32>,
    spec: Vec<f32>,
    /// Static folds and lines (mm), which also darken.
    folds: Vec<f32>,
    /// Microrelief (mm).
    micro: Vec<f32>,
}

/// A subject's skin on the atlas, ready to make neutral and expression maps.
pub struct SubjectSkin<'a> {
    pub atlas: &'a SkinAtlas,
    pub params: SkinParams,
    keys: Keys,
    lut: ChromophoreLut,
    hair_rgb: [f32; 3],
    coarse: Field,
    fine: Field,
    coarse_norm: f32,
    fine_norm: f32,
    face: TileFields,
    head: TileFields,
    /// Neutral per-vertex metric and its per-texel interpolation on the face tile.
    neutral_metric: Vec<f32>,
    neutral_metric_texels: Vec<f32>,
    /// Per face texel, 1 where the UV grid is isotropic enough to draw wrinkles, fading
    /// to 0 on the rims' strips ([`ANISOTROPY_FADE`]).
    drawable: Vec<f32>,
}

fn smooth(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Pixel-space direction of a UV vector (row 0 at v = 1).
#[inline]
fn pixel_dir(uv: Vec2) -> Vec2 {
    Vec2::new(uv.x, -uv.y).normalize_or(Vec2::X)
}

/// The wrinkle cross-section: sharp furrows where the pattern is positive, low broad
/// ridges between them.
#[inline]
pub fn wrinkle_profile(s: f32) -> f32 {
    if s > 0.0 {
        -s.min(2.0).powf(1.3)
    } else {
        0.3 * (-s).min(2.0)
    }
}

/// Regional wrinkle threshold: the subject's `ε_c` plus what thick skin adds.
#[inline]
pub fn local_threshold(subject: f32, r: &Regions) -> f32 {
    subject + THRESHOLD_THICK * r.thick.max(r.cheeks) + THRESHOLD_CHIN * r.chin + THRESHOLD_LIPS * r.lips
}

impl<'a> SubjectSkin<'a> {
    /// `static_sources`: the subject's noiseless positions in the expressions whose
    /// wrinkles become its static lines (brow raise, brow lowering, smile).
    pub fn new(atlas: &'a SkinAtlas, params: SkinParams, keys: Keys, neutral: &[Vec3], static_sources: &[Vec<Vec3>]) -> SubjectSkin<'a> {
        let mm = atlas.mm_per_texel;
        let n = atlas.resolution;
        let lc = WAVELENGTH_COARSE_MM * params.wrinkle_wavelength / mm;
        let lf = (WAVELENGTH_FINE_MM * params.wrinkle_wavelength / mm).max(3.0);
        let (coarse, fine) = rayon::join(|| band_pass(keys.coarse, n, lc), || band_pass(keys.fine, n, lf));
        let coarse_norm = lic_rms(&coarse, lc, (lc / 8.0).max(1.0), keys.coarse);
        let fine_norm = lic_rms(&fine, lf, (lf / 8.0).max(1.0), keys.fine);
        let lut = ChromophoreLut::new(params.eumelanin, params.oxygenation);
        let d = params.hair_darkness;
        let hair_rgb = [0.16 - 0.15 * d, 0.095 - 0.087 * d, 0.05 - 0.043 * d];
        let face_layout = &atlas.face.layout;
        let neutral_metric = vertex_metrics(face_layout, neutral);
        let neutral_metric_texels = atlas.face.map.interpolate(face_layout, &neutral_metric, 3, 0.0);
        let drawable = neutral_metric_texels
            .chunks_exact(3)
            .map(|g| {
                let (tr, det) = (g[0] + g[2], g[0] * g[2] - g[1] * g[1]);
                let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
                let ratio = ((tr / 2.0 + disc) / (tr / 2.0 - disc).max(1e-12)).sqrt();
                1.0 - smooth(ANISOTROPY_FADE.0, ANISOTROPY_FADE.1, ratio)
            })
            .collect();
        let mut skin = SubjectSkin {
            atlas,
            params,
            keys,
            lut,
            hair_rgb,
            coarse,
            fine,
            coarse_norm,
            fine_norm,
            face: TileFields { cm: vec![], ch: vec![], hair: vec![], spec: vec![], folds: vec![], micro: vec![] },
            head: TileFields { cm: vec![], ch: vec![], hair: vec![], spec: vec![], folds: vec![], micro: vec![] },
            neutral_metric,
            neutral_metric_texels,
            drawable,
        };
        skin.face = skin.tile_fields(&atlas.face);
        skin.head = skin.tile_fields(&atlas.head);
        // Static lines: the subject's own wrinkles of a few expressions, age-scaled, each
        // kept in its region (forehead, glabella, crow's feet).
        let s = STATIC_LINES * skin.params.age.powf(1.5) * skin.params.fold_depth;
        if s > 1e-4 {
            let masks: [fn(&Regions) -> f32; 3] = [|r| r.forehead, |r| r.glabella, |r| r.crows_feet];
            for (positions, mask) in static_sources.iter().zip(masks) {
                let strain = skin.strain(positions);
                let w = skin.buckling(&strain);
                for ((f, w), r) in skin.face.folds.iter_mut().zip(&w).zip(&atlas.face.regions) {
                    *f += s * mask(r) * w;
                }
            }
        }
        skin
    }

    fn tile_fields(&self, tile: &TileAtlas) -> TileFields {
        let p = &self.params;
        let k = &self.keys;
        let mm = self.atlas.mm_per_texel;
        let n = tile.resolution;
        let count = n * n;
        let tile_key = tile.tile as u64;
        let mut f = TileFields {
            cm: vec![p.melanin; count],
            ch: vec![p.blood; count],
            hair: vec![0.0; count],
            spec: vec![p.specular; count],
            folds: vec![0.0; count],
            micro: vec![0.0; count],
        };
        let micro = band_pass(k.micro ^ tile_key, n, (MICRORELIEF_MM / mm).max(2.5));
        let micro_depth = MICRORELIEF_DEPTH_MM.0 + (MICRORELIEF_DEPTH_MM.1 - MICRORELIEF_DEPTH_MM.0) * p.age;
        // Brow hair strokes: white noise smeared along the hair direction.
        let strokes = noise::white(k.hair ^ tile_key ^ 0xB0, n);
        let stroke_sigma = (1.6 / mm).max(1.0);
        let freckle_cell = 4.5 / mm;
        for i in 0..count {
            if tile.kind[i] != TexelKind::Skin {
                continue;
            }
            let (x, y) = (i % n, i / n);
            let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            // Blotches on a physical scale, keyed per tile.
            let pm = q * mm;
            let r = tile.regions[i];
            let blotch_m = 1.0 + 0.15 * p.blotchiness * fbm(k.blotch_m ^ tile_key, pm, 30.0);
            let blotch_h = 1.0 + 0.25 * p.blotchiness * fbm(k.blotch_h ^ tile_key, pm, 18.0);
            // Freckles: melanin spots on a jittered grid, mostly on cheeks and nose.
            let mut freckle = 0.0f32;
            if p.freckles > 0.01 {
                let density = p.freckles * (0.08 + 0.92 * (r.cheeks + r.nose).min(1.0)) * (1.0 - r.lips);
                let c = (q / freckle_cell).floor();
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (cx, cy) = (c.x as i64 + dx, c.y as i64 + dy);
                        let (centre, a, b) = cell_point(k.freckles ^ tile_key, cx, cy, freckle_cell);
                        if a < density {
                            let radius = (0.8 + 1.2 * b) / mm;
                            let d = (q - centre).length() / radius.max(1.0);
                            if d < 1.0 {
                                let strength = 0.3 + 0.6 * a / density.max(1e-6);
                                freckle = freckle.max((1.0 - d * d).powi(2) * strength);
                            }
                        }
                    }
                }
            }
            f.cm[i] = p.melanin * blotch_m * (1.0 - 0.55 * r.lips) * (1.0 + 0.12 * r.periorbital) * (1.0 + freckle);
            f.ch[i] = p.blood * blotch_h * (1.0 + 0.6 * r.cheeks + 0.3 * r.nose + 0.2 * r.chin) * (1.0 + (p.lip_redness - 1.0) * r.lips) * (1.0 - 0.15 * r.periorbital);
            // Hair: stubble (speckled) and brows (strokes).
            let speckle = unit(hash(k.hair ^ tile_key, x as i64, y as i64));
            let stubble = p.beard * r.beard * (0.45 + 0.55 * speckle) * 0.6;
            let brow = if r.brows > 0.0 {
                let s = lic(&strokes, q, tile.brow_direction[i], stroke_sigma * 2.0, 1.0) * (stroke_sigma * 2.0).sqrt() * 0.9;
                r.brows * (0.35 + 0.5 * (0.6 + 0.4 * p.hair_darkness) * (0.5 + 0.5 * s.clamp(-1.0, 1.0)))
            } else {
                0.0
            };
            f.hair[i] = (stubble + brow).min(0.95);
            f.spec[i] = p.specular
                * (1.0 + 0.3 * r.forehead + 0.45 * r.nose + 0.25 * r.lips - 0.12 * r.cheeks)
                * (1.0 - 0.5 * f.hair[i])
                * (1.0 + 0.08 * fbm(k.specular ^ tile_key, pm, 12.0));
            // Microrelief: a network of furrows along the zero-crossings of band-pass noise.
            let m = micro.at(x, y);
            f.micro[i] = micro_depth * (0.25 - (-(m / 0.35).powi(2)).exp()) * (1.0 - 0.7 * r.lips);
            // Static folds.
            let fold = tile.folds[i];
            if fold.fold != u8::MAX {
                let def = &FOLDS[fold.fold as usize];
                let depth = p.fold_depth * (def.depth.0 + (def.depth.1 - def.depth.0) * p.age);
                f.folds[i] = -depth * fold.taper * (-(fold.distance / def.width).powi(2) / 2.0).exp();
            }
        }
        f
    }

    /// Per-texel strain of the subject's face tile in `positions` (noiseless, aligned).
    pub fn strain(&self, positions: &[Vec3]) -> Vec<Strain> {
        let tile = &self.atlas.face;
        let ge = vertex_metrics(&tile.layout, positions);
        let gt = tile.map.interpolate(&tile.layout, &ge, 3, 0.0);
        let gn = &self.neutral_metric_texels;
        (0..tile.texel_count())
            .map(|i| {
                if tile.map.triangle[i] == TexelMap::EMPTY {
                    Strain::NONE
                } else {
                    principal([gn[3 * i], gn[3 * i + 1], gn[3 * i + 2]], [gt[3 * i], gt[3 * i + 1], gt[3 * i + 2]])
                }
            })
            .collect()
    }

    /// The buckling wrinkles (mm) of a strain field: for each principal direction
    /// compressed past the threshold, a furrow pattern whose crests run along the other
    /// direction (line-integral convolution of band-pass noise), of amplitude
    /// `p_w (ℓ/π) √(BUCKLING_SHARE (ε − ε_c))`, thin-skin wavelength around eyes and lips.
    pub fn buckling(&self, strain: &[Strain]) -> Vec<f32> {
        let tile = &self.atlas.face;
        let n = tile.resolution;
        let p = &self.params;
        let mm = self.atlas.mm_per_texel;
        let (lc, lf) = (WAVELENGTH_COARSE_MM * p.wrinkle_wavelength, WAVELENGTH_FINE_MM * p.wrinkle_wavelength);
        let (lc_px, lf_px) = (lc / mm, (lf / mm).max(3.0));
        let mut out = vec![0.0f32; n * n];
        for i in 0..n * n {
            if tile.kind[i] != TexelKind::Skin {
                continue;
            }
            let s = &strain[i];
            let r = tile.regions[i];
            let threshold = local_threshold(p.wrinkle_threshold, &r);
            let fade = self.drawable[i];
            let mut h = 0.0;
            for k in 0..2 {
                let eps = (1.0 - s.stretch[k]).min(MAX_COMPRESSION);
                if eps <= threshold || fade <= 0.0 {
                    continue;
                }
                let wf = (r.periorbital + r.perioral).min(1.0);
                let crest = pixel_dir(s.direction[1 - k]);
                let q = Vec2::new((i % n) as f32 + 0.5, (i / n) as f32 + 0.5);
                let mut pattern = 0.0;
                if wf < 1.0 {
                    pattern += (1.0 - wf) * lic(&self.coarse, q, crest, lc_px, (lc_px / 8.0).max(1.0)) / self.coarse_norm;
                }
                if wf > 0.0 {
                    pattern += wf * lic(&self.fine, q, crest, lf_px, (lf_px / 8.0).max(1.0)) / self.fine_norm;
                }
                let pattern = pattern / (wf * wf + (1.0 - wf) * (1.0 - wf)).sqrt();
                let wavelength = wf * lf + (1.0 - wf) * lc;
                let amplitude = fade * p.wrinkle_propensity * wavelength / std::f32::consts::PI * (BUCKLING_SHARE * (eps - threshold)).sqrt();
                h += amplitude * wrinkle_profile(pattern);
            }
            out[i] = h;
        }
        out
    }

    /// Dynamic deepening of the static folds: compression across a fold past the
    /// threshold deepens its groove like a wrinkle of the coarse wavelength.
    fn fold_deepening(&self, strain: &[Strain], ge_texels: &[f32]) -> Vec<f32> {
        let tile = &self.atlas.face;
        let p = &self.params;
        let gn = &self.neutral_metric_texels;
        let lc = WAVELENGTH_COARSE_MM * p.wrinkle_wavelength;
        let mut out = vec![0.0f32; tile.texel_count()];
        for i in 0..tile.texel_count() {
            let fold = tile.folds[i];
            let threshold = local_threshold(p.wrinkle_threshold, &tile.regions[i]);
            if fold.fold == u8::MAX || tile.kind[i] != TexelKind::Skin || strain[i].compression() <= threshold {
                continue;
            }
            let def = &FOLDS[fold.fold as usize];
            let v = fold.normal;
            let quad = |g: &[f32]| v.x * v.x * g[3 * i] + 2.0 * v.x * v.y * g[3 * i + 1] + v.y * v.y * g[3 * i + 2];
            let stretch = (quad(ge_texels) / quad(gn).max(1e-12)).max(0.0).sqrt();
            let eps = (1.0 - stretch).min(MAX_COMPRESSION);
            if eps <= threshold {
                continue;
            }
            let depth = def.dynamic * p.wrinkle_propensity * lc / std::f32::consts::PI * (BUCKLING_SHARE * (eps - threshold)).sqrt();
            out[i] = -depth * fold.taper * (-(fold.distance / def.width).powi(2) / 2.0).exp();
        }
        out
    }

    /// Pore displacement (mm, ≤ 0) at texel `i`, with the pore openings deformed by
    /// `strain` (None: neutral) and the specular loss factor in the pores.
    fn pores(&self, tile: &TileAtlas, i: usize, strain: Option<&Strain>) -> f32 {
        let p = &self.params;
        let mm = self.atlas.mm_per_texel;
        let n = tile.resolution;
        let r = tile.regions[i];
        let q = Vec2::new((i % n) as f32 + 0.5, (i / n) as f32 + 0.5);
        let cell = PORE_SPACING_MM * p.pore_size.sqrt() / mm;
        let density = (0.35 + 0.65 * (r.nose + r.cheeks + 0.6 * r.forehead + 0.5 * r.chin).min(1.0)) * (1.0 - r.lips) * (1.0 - 0.7 * r.brows);
        let size = p.pore_size * (1.0 + 0.6 * r.nose + 0.3 * r.cheeks) * (1.0 - 0.3 * r.periorbital);
        let radius = PORE_RADIUS_MM * size / mm;
        let r_eff = radius.max(PORE_MIN_RADIUS_TEXELS);
        let mut depth = PORE_DEPTH_MM * size.sqrt() * (radius / r_eff).powi(2);
        // Shape: pixel-space inverse axes of the (strained) opening.
        let (a1, a2, l1, l2) = match strain {
            Some(s) => {
                let d1 = pixel_dir(s.direction[0]);
                depth /= s.area().clamp(0.5, 2.0);
                let axis = |l: f32| l.powf(PORE_STRAIN_EXPONENT).clamp(PORE_AXIS_RANGE.0, PORE_AXIS_RANGE.1);
                (d1, d1.perp(), axis(s.stretch[0]), axis(s.stretch[1]))
            }
            None => (Vec2::X, Vec2::Y, 1.0, 1.0),
        };
        let reach = (r_eff * l1.max(l2) / cell).ceil().max(1.0) as i64;
        let c = (q / cell).floor();
        let mut h = 0.0f32;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (centre, a, b) = cell_point(self.keys.pores ^ tile.tile as u64, c.x as i64 + dx, c.y as i64 + dy, cell);
                if a >= density {
                    continue;
                }
                let d = q - centre;
                let e = Vec2::new(d.dot(a1) / l1, d.dot(a2) / l2) / (r_eff * (0.7 + 0.6 * b));
                let e2 = e.length_squared();
                if e2 < 1.0 {
                    h -= depth * (1.0 - e2) * (1.0 - e2);
                }
            }
        }
        h
    }

    fn albedo_at(&self, cm: f32, ch: f32, hair: f32, occlusion: f32) -> [f32; 3] {
        let skin = self.lut.rgb(cm.clamp(CM_RANGE.0, CM_RANGE.1), ch.clamp(CH_RANGE.0, CH_RANGE.1));
        let dark = 1.0 - FOLD_DARKENING * occlusion;
        [0, 1, 2].map(|c| ((skin[c] * (1.0 - hair) + self.hair_rgb[c] * hair) * dark).clamp(0.0, 1.0))
    }

    /// The subject's base skin colour, for texels outside the skin islands.
    pub fn base_albedo(&self) -> [f32; 3] {
        self.lut.rgb(self.params.melanin, self.params.blood)
    }

    fn neutral_tile(&self, tile: &TileAtlas, fields: &TileFields) -> Maps {
        let n = tile.resolution;
        let base = self.base_albedo();
        let mut albedo = Texture::filled(n, n, 3, 0.0);
        let mut specular = Texture::filled(n, n, 1, self.params.specular);
        let mut displacement = Texture::filled(n, n, 1, 0.0);
        for i in 0..n * n {
            if tile.kind[i] != TexelKind::Skin {
                albedo.data[3 * i..3 * i + 3].copy_from_slice(&base);
                continue;
            }
            let pore = self.pores(tile, i, None);
            let occlusion = (-fields.folds[i] / OCCLUSION_DEPTH_MM).clamp(0.0, 1.0);
            albedo.data[3 * i..3 * i + 3].copy_from_slice(&self.albedo_at(fields.cm[i], fields.ch[i], fields.hair[i], occlusion));
            let pore_spec = 1.0 - 0.6 * (-pore / PORE_DEPTH_MM).min(1.0);
            specular.data[i] = (fields.spec[i] * pore_spec * (1.0 - FOLD_SPECULAR_LOSS * occlusion)).clamp(0.0, 1.0);
            displacement.data[i] = fields.folds[i] + fields.micro[i] + pore;
        }
        Maps { albedo, specular, displacement }
    }

    /// Neutral maps of the face (1001) and head (1002) tiles.
    pub fn neutral_maps(&self) -> [Maps; 2] {
        let (a, b) = rayon::join(|| self.neutral_tile(&self.atlas.face, &self.face), || self.neutral_tile(&self.atlas.head, &self.head));
        [a, b]
    }

    /// Face-tile maps of the subject in `positions` (its noiseless expression).
    pub fn expression_maps(&self, positions: &[Vec3]) -> ExpressionMaps {
        let tile = &self.atlas.face;
        let fields = &self.face;
        let p = &self.params;
        let n = tile.resolution;
        let ge = vertex_metrics(&tile.layout, positions);
        let ge_texels = tile.map.interpolate(&tile.layout, &ge, 3, 0.0);
        let gn = &self.neutral_metric_texels;
        let strain: Vec<Strain> = (0..n * n)
            .map(|i| {
                if tile.map.triangle[i] == TexelMap::EMPTY {
                    Strain::NONE
                } else {
                    principal([gn[3 * i], gn[3 * i + 1], gn[3 * i + 2]], [ge_texels[3 * i], ge_texels[3 * i + 1], ge_texels[3 * i + 2]])
                }
            })
            .collect();
        let mut wrinkle = self.buckling(&strain);
        for (w, f) in wrinkle.iter_mut().zip(self.fold_deepening(&strain, &ge_texels)) {
            *w += f;
        }
        let base = self.base_albedo();
        let mut albedo = Texture::filled(n, n, 3, 0.0);
        let mut specular = Texture::filled(n, n, 1, p.specular);
        let mut displacement = Texture::filled(n, n, 1, 0.0);
        for i in 0..n * n {
            if tile.kind[i] != TexelKind::Skin {
                albedo.data[3 * i..3 * i + 3].copy_from_slice(&base);
                continue;
            }
            let s = &strain[i];
            // The blood and specular responses saturate: rim strips stretch several-fold.
            let j = s.area().clamp(STRAIN_RESPONSE_RANGE.0, STRAIN_RESPONSE_RANGE.1);
            let pore = self.pores(tile, i, Some(s));
            let folds = fields.folds[i] + wrinkle[i];
            let occlusion = (-folds / OCCLUSION_DEPTH_MM).clamp(0.0, 1.0);
            // Flush under compression, blanch under stretch: C_h J^−β_h.
            let ch = fields.ch[i] * j.powf(-p.blood_response);
            albedo.data[3 * i..3 * i + 3].copy_from_slice(&self.albedo_at(fields.cm[i], ch, fields.hair[i], occlusion));
            let pore_spec = 1.0 - 0.6 * (-pore / PORE_DEPTH_MM).min(1.0);
            specular.data[i] = (fields.spec[i] * j.powf(SPECULAR_STRAIN_EXPONENT) * pore_spec * (1.0 - FOLD_SPECULAR_LOSS * occlusion)).clamp(0.0, 1.0);
            displacement.data[i] = folds + fields.micro[i] + pore;
        }
        ExpressionMaps { maps: Maps { albedo, specular, displacement }, strain, wrinkle }
    }

    /// The subject's noise keys.
    pub fn keys(&self) -> Keys {
        self.keys
    }

    /// Per face texel, the compression past which wrinkles form (the subject's threshold
    /// plus the regional one), and where the UV grid can draw them (1 = fully).
    pub fn wrinkle_gate(&self) -> (Vec<f32>, &[f32]) {
        let t = self.atlas.face.regions.iter().map(|r| local_threshold(self.params.wrinkle_threshold, r)).collect();
        (t, &self.drawable)
    }

    /// Blood fraction per face texel in the neutral (for tests and figures).
    pub fn neutral_blood(&self) -> &[f32] {
        &self.face.ch
    }

    /// The per-vertex neutral metric (for the head tile's strain figures).
    pub fn neutral_metric(&self) -> &[f32] {
        &self.neutral_metric
    }
}
