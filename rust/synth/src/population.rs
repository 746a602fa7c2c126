//! The simulated population (docs/synth.md): fixed, versioned functions from a subject's
//! identity coefficients to the parameters of its blendshape personalization, plus the
//! population-level bases (surface-shift operators, localized bumps, registration-noise
//! fields, combination correctives). Everything here is drawn from [`POPULATION_SEED`],
//! never from the user's `--seed`, so every database is a sample of one population.

use facerig_core::template::Template;
use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Bump when anything below changes the generated data.
/// 2: the surface shift is limited per vertex and the bumps' peak by the shape's largest
/// delta (docs/synth.md, "Population version 2").
pub const POPULATION_VERSION: u32 = 2;
const POPULATION_SEED: u64 = 0xFACE_2020_0001;

/// Personalization parameters per blendshape: amplitude, 2 direction tilts, 2 surface
/// shifts, 3 localized corrections, asymmetry.
pub const PARAMS_PER_SHAPE: usize = 9;
/// Share of each parameter's variance that the identity explains.
pub const PREDICTABLE_SHARE: f32 = 0.70;
const HIDDEN: usize = 64;

/// Relative sizes (fraction of the shape's RMS per unit parameter) of the components.
pub const AMPLITUDE_SD: f32 = 0.12;
pub const TILT_SD_RAD: f32 = 0.08;
pub const SHIFT_REL: f32 = 0.10;
pub const SHIFT_MAX_CM: f32 = 0.4;
/// The shift term may change a vertex's delta by at most this share of its own length:
/// a vertex the shape barely moves (the upper lip at a mouth corner in `jawOpen`) is not
/// given its neighbour's motion by a gradient taken across the corner.
pub const SHIFT_LOCAL_MAX: f32 = 0.5;
pub const LOCAL_REL: f32 = 0.10;
/// A bump's peak per unit parameter is at most this share of the shape's largest delta.
/// Sized by RMS alone, three 1 cm bumps on a shape whose support is most of the head
/// (`jawOpen`: 18k vertices) came out at 3 cm per unit, most of the jaw's own motion.
pub const LOCAL_PEAK_REL: f32 = 0.15;
pub const ASYMMETRY_SD: f32 = 0.10;
/// Lateral distance (cm) over which the asymmetry goes from one side to the other.
pub const ASYMMETRY_WIDTH_CM: f32 = 2.0;
pub const BUMPS: usize = 3;
pub const BUMP_RADIUS_CM: f32 = 1.0;

/// Registration noise: smooth fields, RMS 0.01 cm (0.1 mm).
pub const NOISE_RMS_CM: f32 = 0.01;
const NOISE_FIELDS: usize = 24;
const NOISE_CENTRES: usize = 6;
const NOISE_RADIUS_CM: f32 = 3.0;

/// Range of the per-shape expected size of the personalization, relative to the
/// shape's own RMS over its moving vertices (the issue asks for 15–40 %).
pub const TARGET_RELATIVE_RMS: (f32, f32) = (0.18, 0.32);

/// Vertices with skin-like personalization (shift, bumps): Face and HeadNeck.
pub const SKIN_VERTICES: u32 = 11248;

/// A fixed two-layer perceptron `c → tanh(W1 c + b1) → W2 h + b2`, outputs
/// standardized to zero mean and unit variance over the identity distribution.
pub(crate) struct Mlp {
    inputs: usize,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
    mean: Vec<f32>,
    sd: Vec<f32>,
}

impl Mlp {
    pub(crate) fn new(rng: &mut ChaCha8Rng, inputs: usize, outputs: usize) -> Mlp {
        let mut normal = |n: usize, scale: f32| -> Vec<f32> {
            (0..n).map(|_| scale * <StandardNormal as Distribution<f32>>::sample(&StandardNormal, rng)).collect()
        };
        let w1 = normal(HIDDEN * inputs, 1.5 / (inputs as f32).sqrt());
        let b1 = normal(HIDDEN, 0.5);
        let w2 = normal(outputs * HIDDEN, 1.0 / (HIDDEN as f32).sqrt());
        let b2 = vec![0.0; outputs];
        let mut mlp = Mlp { inputs, w1, b1, w2, b2, mean: vec![0.0; outputs], sd: vec![1.0; outputs] };
        // Standardize on identities drawn like the subjects' (c ~ N(0, 1)).
        let samples = 4096;
        let mut sum = vec![0.0f64; outputs];
        let mut sq = vec![0.0f64; outputs];
        for _ in 0..samples {
            let c = normal(inputs, 1.0);
            for (k, y) in mlp.raw(&c).into_iter().enumerate() {
                sum[k] += y as f64;
                sq[k] += (y as f64) * (y as f64);
            }
        }
        for k in 0..outputs {
            let m = sum[k] / samples as f64;
            mlp.mean[k] = m as f32;
            mlp.sd[k] = ((sq[k] / samples as f64 - m * m).max(1e-12)).sqrt() as f32;
        }
        mlp
    }

    fn raw(&self, c: &[f32]) -> Vec<f32> {
        let h: Vec<f32> = (0..HIDDEN)
            .map(|j| {
                let row = &self.w1[j * self.inputs..(j + 1) * self.inputs];
                (row.iter().zip(c).map(|(w, x)| w * x).sum::<f32>() + self.b1[j]).tanh()
            })
            .collect();
        (0..self.b2.len())
            .map(|k| self.w2[k * HIDDEN..(k + 1) * HIDDEN].iter().zip(&h).map(|(w, x)| w * x).sum::<f32>() + self.b2[k])
            .collect()
    }

    pub(crate) fn eval(&self, c: &[f32]) -> Vec<f32> {
        self.raw(c).iter().enumerate().map(|(k, y)| (y - self.mean[k]) / self.sd[k]).collect()
    }
}

/// Per-blendshape population data, on the shape's own support (its moving vertices).
pub struct ShapeModel {
    /// Two unit axes perpendicular to the shape's mean motion direction: tilting about
    /// them changes the direction of motion.
    pub tilt_axes: [Vec3; 2],
    /// Directional derivatives of the delta field along world x and y (cm per cm),
    /// zero off the skin: `S(x − s) ≈ S − s_x ∂S/∂x − s_y ∂S/∂y`.
    pub d_dx: Vec<Vec3>,
    pub d_dy: Vec<Vec3>,
    /// Per support vertex, the component-wise least and greatest delta over the vertex
    /// and its one-ring: the shifted delta stays inside it (see [`limit_shift`]).
    pub shift_range: Vec<(Vec3, Vec3)>,
    /// Shift length (cm) per unit parameter.
    pub shift_cm: f32,
    /// Localized corrections: per bump, a value per support vertex and a direction.
    pub bumps: Vec<(Vec<f32>, Vec3)>,
    /// Correction size (cm) per unit parameter.
    pub local_cm: f32,
    /// RMS of the template delta over its support (cm).
    pub rms: f32,
    /// Scales the whole personalization so its expected size is this shape's target.
    pub gain: f32,
}

/// Which facial region a shape belongs to (for combination correctives).
pub fn shape_region(name: &str) -> &'static str {
    if name.starts_with("brow") {
        "brow"
    } else if name.starts_with("eye") || name.starts_with("cheekSquint") {
        "eye"
    } else if name.starts_with("cheekPuff") {
        "cheek"
    } else if name.starts_with("nose") {
        "nose"
    } else if name.starts_with("mouth") {
        "mouth"
    } else if name.starts_with("jaw") {
        "jaw"
    } else {
        "pupil"
    }
}

pub struct Population {
    mlp: Mlp,
    pub shapes: Vec<ShapeModel>,
    /// `NOISE_FIELDS × V` smooth fields of unit RMS over the face.
    noise_fields: Vec<Vec3>,
    /// Per ordered pair (a < b) in one region: the corrective's size and rotation.
    correctives: std::collections::HashMap<(usize, usize), (f32, Quat)>,
    pub vertex_count: usize,
    pub lateral: Vec<f32>,
}

/// Least-squares gradient weights per vertex over its one-ring on the template neutral:
/// `∂f/∂axis (v) ≈ Σ_n w[v][n] (f(n) − f(v))`.
fn gradient_weights(template: &Template, ring: &[Vec<u32>], axis: Vec3) -> Vec<Vec<(u32, f32)>> {
    let p = &template.neutral.positions;
    (0..p.len())
        .map(|i| {
            if i as u32 >= SKIN_VERTICES || ring[i].len() < 2 {
                return Vec::new();
            }
            // g = M⁺ Σ e_n (f_n − f_i), M = Σ e_n e_nᵀ + ε I (ε regularizes the normal).
            let mut m = glam::Mat3::ZERO;
            for &n in &ring[i] {
                let e = p[n as usize] - p[i];
                m += glam::Mat3::from_cols(e * e.x, e * e.y, e * e.z);
            }
            let scale = m.x_axis.x + m.y_axis.y + m.z_axis.z;
            let m = m + glam::Mat3::IDENTITY * (1e-3 * scale);
            let inv = m.inverse();
            let a = inv * axis; // axis · g = (M⁻¹ axis) · Σ e_n Δf_n
            ring[i].iter().map(|&n| (n, a.dot(p[n as usize] - p[i]))).collect()
        })
        .collect()
}

/// The component-wise range of `dense` over vertex `i` and its one-ring.
fn ring_range(dense: &[Vec3], ring: &[u32], i: u32) -> (Vec3, Vec3) {
    ring.iter().fold((dense[i as usize], dense[i as usize]), |(lo, hi), &n| (lo.min(dense[n as usize]), hi.max(dense[n as usize])))
}

/// The first-order shift term `t = s·∇S` at a vertex with delta `s`, limited so that
/// `s − t` is no farther from `s` than [`SHIFT_LOCAL_MAX`] of `|s|` and takes no value
/// outside its one-ring's `range` (a slope limiter: a shifted field has no new extrema).
/// Unlimited, the expansion is far larger than the shift it approximates wherever the
/// delta changes sharply between neighbours, as across the mouth corners in `jawOpen`,
/// where it moved lip vertices by up to 35 cm (population version 1, docs/synth.md).
pub fn limit_shift(s: Vec3, t: Vec3, range: (Vec3, Vec3)) -> Vec3 {
    let t = t.clamp_length_max(SHIFT_LOCAL_MAX * s.length());
    s - (s - t).clamp(range.0, range.1)
}

fn rms(v: &[Vec3]) -> f32 {
    (v.iter().map(|d| d.length_squared()).sum::<f32>() / v.len().max(1) as f32).sqrt()
}

impl Population {
    pub fn new(template: &Template) -> Population {
        let mut rng = ChaCha8Rng::seed_from_u64(POPULATION_SEED);
        let n_shapes = template.blendshapes.len();
        let mlp = Mlp::new(&mut rng, template.identity_count, n_shapes * PARAMS_PER_SHAPE);
        let rings = template.neutral.one_rings();
        let gx = gradient_weights(template, &rings, Vec3::X);
        let gy = gradient_weights(template, &rings, Vec3::Y);
        let pos = &template.neutral.positions;
        let v = template.vertex_count();
        let mut shapes = Vec::with_capacity(n_shapes);
        for b in &template.blendshapes {
            let dense = b.dense(v);
            let deriv = |g: &Vec<Vec<(u32, f32)>>| -> Vec<Vec3> {
                b.indices
                    .iter()
                    .map(|&i| g[i as usize].iter().map(|&(n, w)| w * (dense[n as usize] - dense[i as usize])).sum())
                    .collect()
            };
            let (d_dx, d_dy) = (deriv(&gx), deriv(&gy));
            let shift_range = b.indices.iter().map(|&i| ring_range(&dense, &rings[i as usize], i)).collect();
            let s_rms = rms(&b.deltas);
            let grad_rms = ((rms(&d_dx).powi(2) + rms(&d_dy).powi(2)) / 2.0).sqrt().max(1e-9);
            let shift_cm = (SHIFT_REL * s_rms / grad_rms).min(SHIFT_MAX_CM);
            let mean_dir = b.deltas.iter().copied().sum::<Vec3>().normalize_or(Vec3::Z);
            let t1 = mean_dir.any_orthonormal_vector();
            let tilt_axes = [t1, mean_dir.cross(t1)];
            // Bumps centred on moving skin vertices, drawn with probability ∝ |delta|.
            let max = b.max_delta().max(1e-9);
            let mask: Vec<f32> = b
                .indices
                .iter()
                .zip(&b.deltas)
                .map(|(&i, d)| if i < SKIN_VERTICES { (d.length() / max).sqrt() } else { 0.0 })
                .collect();
            let total: f32 = mask.iter().map(|m| m * m).sum();
            let mut bumps = Vec::with_capacity(BUMPS);
            for _ in 0..BUMPS {
                let centre = if total > 0.0 {
                    let mut pick = rng.random::<f32>() * total;
                    let mut k = 0;
                    while k + 1 < mask.len() && pick > mask[k] * mask[k] {
                        pick -= mask[k] * mask[k];
                        k += 1;
                    }
                    pos[b.indices[k] as usize]
                } else {
                    Vec3::ZERO
                };
                let values: Vec<f32> = b
                    .indices
                    .iter()
                    .zip(&mask)
                    .map(|(&i, m)| m * (-(pos[i as usize] - centre).length_squared() / (2.0 * BUMP_RADIUS_CM.powi(2))).exp())
                    .collect();
                let dir = Vec3::new(
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                )
                .normalize_or(Vec3::Z);
                bumps.push((values, dir));
            }
            let bump_rms = (b
                .indices
                .iter()
                .enumerate()
                .map(|(k, _)| bumps.iter().map(|(vals, _)| vals[k] * vals[k]).sum::<f32>())
                .sum::<f32>()
                / b.indices.len().max(1) as f32)
                .sqrt();
            let local_cm = if bump_rms > 1e-9 { (LOCAL_REL * s_rms / bump_rms).min(LOCAL_PEAK_REL * max) } else { 0.0 };
            shapes.push(ShapeModel { tilt_axes, d_dx, d_dy, shift_range, shift_cm, bumps, local_cm, rms: s_rms, gain: 1.0 });
        }

        // Registration-noise fields: sums of a few wide Gaussians around the face.
        let face = template.part("Face").expect("Face part").vertices.clone();
        let mut noise_fields = Vec::with_capacity(NOISE_FIELDS * v);
        for _ in 0..NOISE_FIELDS {
            let centres: Vec<(Vec3, Vec3)> = (0..NOISE_CENTRES)
                .map(|_| {
                    let c = pos[rng.random_range(face.clone()) as usize];
                    let g = Vec3::new(StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng));
                    (c, g)
                })
                .collect();
            let field: Vec<Vec3> = pos
                .iter()
                .map(|x| {
                    centres
                        .iter()
                        .map(|(c, g)| *g * (-(*x - *c).length_squared() / (2.0 * NOISE_RADIUS_CM.powi(2))).exp())
                        .sum()
                })
                .collect();
            let r = rms(&field[face.start as usize..face.end as usize]).max(1e-9);
            noise_fields.extend(field.into_iter().map(|f| f / r));
        }

        let mut correctives = std::collections::HashMap::new();
        let names = template.blendshape_names();
        for a in 0..n_shapes {
            for b in a + 1..n_shapes {
                if shape_region(names[a]) == shape_region(names[b]) {
                    let kappa = rng.random_range(0.05..0.10);
                    let axis = Vec3::new(StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng))
                        .normalize_or(Vec3::Y);
                    correctives.insert((a, b), (kappa, Quat::from_axis_angle(axis, std::f32::consts::FRAC_PI_2)));
                }
            }
        }
        let lateral = pos.iter().map(|p| p.x).collect();
        let mut pop = Population { mlp, shapes, noise_fields, correctives, vertex_count: v, lateral };
        pop.calibrate_gains(template, &mut rng);
        pop
    }

    /// Shapes differ in how much the components can change them (a pupil dilation has
    /// no skin to shift): measure each shape's relative personalization RMS over a few
    /// unit-parameter draws and scale it to a per-shape target drawn in
    /// `TARGET_RELATIVE_RMS`.
    fn calibrate_gains(&mut self, template: &Template, rng: &mut ChaCha8Rng) {
        const DRAWS: usize = 16;
        for i in 0..self.shapes.len() {
            let s = &template.blendshapes[i];
            let mut rel = 0.0;
            for _ in 0..DRAWS {
                let z: Vec<f32> = (0..PARAMS_PER_SHAPE).map(|_| StandardNormal.sample(&mut *rng)).collect();
                let b = self.personalize_shape(template, i, &z);
                let p: Vec<Vec3> = b.iter().zip(&s.deltas).map(|(x, y)| *x - *y).collect();
                rel += rms(&p) / self.shapes[i].rms.max(1e-12) / DRAWS as f32;
            }
            let target = rng.random_range(TARGET_RELATIVE_RMS.0..TARGET_RELATIVE_RMS.1);
            self.shapes[i].gain = if rel > 1e-9 { target / rel } else { 1.0 };
        }
    }

    /// The identity-predictable part of the parameters, `f(c)` (unit variance each).
    pub fn predicted(&self, identity: &[f32]) -> Vec<f32> {
        self.mlp.eval(identity)
    }

    /// Parameters from the predictable part and an idiosyncratic draw `ε ~ N(0, 1)`.
    pub fn parameters(&self, predicted: &[f32], idiosyncratic: &[f32]) -> Vec<f32> {
        let (a, b) = (PREDICTABLE_SHARE.sqrt(), (1.0 - PREDICTABLE_SHARE).sqrt());
        predicted.iter().zip(idiosyncratic).map(|(f, e)| a * f + b * e).collect()
    }

    /// The personalized deltas of shape `i` for parameters `z` (its 9), on the template
    /// shape's support: `B = (1 + a)(1 + α tanh(x/w)) R S − s·∇S + Σ_r l_r φ_r u_r`.
    pub fn personalize_shape(&self, template: &Template, i: usize, z: &[f32]) -> Vec<Vec3> {
        let b = &template.blendshapes[i];
        let m = &self.shapes[i];
        let amplitude = 1.0 + AMPLITUDE_SD * z[0];
        let tilt = Quat::from_scaled_axis(TILT_SD_RAD * (z[1] * m.tilt_axes[0] + z[2] * m.tilt_axes[1]));
        let (sx, sy) = (m.shift_cm * z[3], m.shift_cm * z[4]);
        let asym = ASYMMETRY_SD * z[8];
        b.indices
            .iter()
            .enumerate()
            .map(|(k, &vtx)| {
                let s = b.deltas[k];
                let side = 1.0 + asym * (self.lateral[vtx as usize] / ASYMMETRY_WIDTH_CM).tanh();
                let mut d = amplitude * side * (tilt * s);
                d -= limit_shift(s, sx * m.d_dx[k] + sy * m.d_dy[k], m.shift_range[k]);
                for (r, (values, dir)) in m.bumps.iter().enumerate() {
                    d += (m.local_cm * z[5 + r] * values[k]) * *dir;
                }
                s + m.gain * (d - s)
            })
            .collect()
    }

    /// Combination corrective of an active pair in one region, if the pair has one.
    pub fn corrective(&self, a: usize, b: usize) -> Option<(f32, Quat)> {
        self.correctives.get(&(a.min(b), a.max(b))).copied()
    }

    /// A registration-noise field from `NOISE_FIELDS` standard-normal coefficients.
    pub fn noise(&self, coefficients: &[f32]) -> Vec<Vec3> {
        let v = self.vertex_count;
        let scale = NOISE_RMS_CM / (NOISE_FIELDS as f32).sqrt();
        let mut out = vec![Vec3::ZERO; v];
        for (f, &g) in coefficients.iter().enumerate().take(NOISE_FIELDS) {
            let field = &self.noise_fields[f * v..(f + 1) * v];
            for (o, x) in out.iter_mut().zip(field) {
                *o += (scale * g) * *x;
            }
        }
        out
    }

    pub fn noise_field_count(&self) -> usize {
        NOISE_FIELDS
    }
}
