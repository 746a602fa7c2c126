//! What every subject's skin maps share: the template's UV tiles rasterized at the
//! texture resolution, and per texel the template neutral's position, region masks
//! (lips, nose, cheeks, forehead, brows, beard, thin periorbital and perioral skin) and
//! the nearest static fold (nasolabial, marionette, mentolabial).
//!
//! Regions are soft masks in [0, 1] defined on the template neutral (cm, +Y up, face
//! toward +Z) from its 68 landmarks, in the frontal (x, y) projection with a depth test;
//! they are material regions, so every subject has them at the same texels.

use facerig_core::geometry_image::{TexelMap, UvLayout};
use facerig_core::template::Template;
use glam::{Vec2, Vec3};

/// Soft region masks at one texel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Regions {
    pub lips: f32,
    pub nose: f32,
    pub cheeks: f32,
    pub forehead: f32,
    pub brows: f32,
    /// Where stubble grows on a bearded subject.
    pub beard: f32,
    /// Thin skin around the eyes: fine wrinkles.
    pub periorbital: f32,
    /// Skin around the lips: fine wrinkles.
    pub perioral: f32,
    pub chin: f32,
    /// Between the brows (frown lines).
    pub glabella: f32,
    /// Lateral to the eyes' outer corners (crow's feet).
    pub crows_feet: f32,
    /// Thick skin over the cheeks and the sides of the face (away from the eyes): it takes
    /// more compression before it wrinkles.
    pub thick: f32,
}

/// The static fold nearest a texel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FoldTexel {
    /// Index into [`FOLDS`], `u8::MAX` when no fold is within [`FOLD_REACH_CM`].
    pub fold: u8,
    /// Distance to the fold's curve in the frontal projection (cm).
    pub distance: f32,
    /// 0 at the curve's ends, 1 in its middle.
    pub taper: f32,
    /// The direction across the fold, as a UV vector (unit).
    pub normal: Vec2,
}

/// A fold: name, frontal polyline (cm; mirrored for `_L`), static depth at age 0 and 1
/// (mm), how strongly compression across it deepens it.
pub struct Fold {
    pub name: &'static str,
    pub points: &'static [(f32, f32)],
    pub depth: (f32, f32),
    pub dynamic: f32,
    /// Groove half-width (Gaussian σ, cm).
    pub width: f32,
}

/// Points are for the subject's right side (x < 0); the left side mirrors them.
pub const FOLDS: [Fold; 3] = [
    Fold { name: "nasolabial", points: &[(-1.75, -0.75), (-2.25, -1.75), (-2.85, -2.95), (-3.1, -4.0)], depth: (0.10, 0.70), dynamic: 1.6, width: 0.16 },
    Fold { name: "marionette", points: &[(-2.75, -3.95), (-2.85, -4.8), (-2.95, -5.7)], depth: (0.0, 0.45), dynamic: 0.6, width: 0.14 },
    Fold { name: "mentolabial", points: &[(-1.4, -5.45), (-0.7, -5.25), (0.0, -5.2), (0.7, -5.25), (1.4, -5.45)], depth: (0.05, 0.35), dynamic: 1.0, width: 0.16 },
];
/// Beyond this distance (cm) a fold does not reach.
pub const FOLD_REACH_CM: f32 = 0.6;

/// What a texel is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TexelKind {
    Empty,
    Skin,
    /// Covered by a non-skin island of the tile (mouth or eye sockets): neutral values.
    Other,
}

/// One UV tile at one resolution.
pub struct TileAtlas {
    /// 1001 (face) or 1002 (head, neck and sockets).
    pub tile: u32,
    pub resolution: usize,
    pub layout: UvLayout,
    pub map: TexelMap,
    pub kind: Vec<TexelKind>,
    /// Template neutral position per texel (cm).
    pub position: Vec<Vec3>,
    pub regions: Vec<Regions>,
    /// Hair direction of the brows, in pixel space (unit).
    pub brow_direction: Vec<Vec2>,
    pub folds: Vec<FoldTexel>,
}

/// Both skin tiles and the texel scale.
pub struct SkinAtlas {
    pub resolution: usize,
    pub face: TileAtlas,
    pub head: TileAtlas,
    /// Median surface length of a texel edge on the face tile (mm).
    pub mm_per_texel: f32,
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Distance from `p` to a polyline, the curve parameter of the nearest point (0..1 by
/// arc length) and the polyline's unit normal there.
fn polyline(points: &[Vec2], p: Vec2) -> (f32, f32, Vec2) {
    let total: f32 = points.windows(2).map(|w| (w[1] - w[0]).length()).sum();
    let (mut best, mut best_t, mut best_n, mut run) = (f32::INFINITY, 0.0, Vec2::Y, 0.0);
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len = ab.length();
        let s = ((p - a).dot(ab) / (len * len).max(1e-12)).clamp(0.0, 1.0);
        let d = (a + ab * s - p).length();
        if d < best {
            best = d;
            best_t = (run + s * len) / total.max(1e-12);
            best_n = ab.perp().normalize_or(Vec2::Y);
        }
        run += len;
    }
    (best, best_t, best_n)
}

/// Signed distance to a closed polygon (negative inside).
fn polygon_sd(points: &[Vec2], p: Vec2) -> f32 {
    let mut d = f32::INFINITY;
    let mut inside = false;
    for i in 0..points.len() {
        let (a, b) = (points[i], points[(i + 1) % points.len()]);
        let ab = b - a;
        let s = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
        d = d.min((a + ab * s - p).length());
        if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * ab.x {
            inside = !inside;
        }
    }
    if inside {
        -d
    } else {
        d
    }
}

/// Landmark geometry the regions are built from.
struct Frame {
    lips: Vec<Vec2>,
    nose: Vec<Vec2>,
    brows: [Vec<Vec2>; 2],
    eyes: [Vec2; 2],
    /// Outer eye corners (landmarks 36, 45).
    canthi: [Vec2; 2],
    lip_z: f32,
    nose_z: f32,
}

impl Frame {
    fn new(t: &Template) -> Frame {
        let lm = |i: usize| t.neutral.positions[t.landmarks()[i] as usize];
        let xy = |i: usize| lm(i).truncate();
        let eye = |r: std::ops::Range<usize>| r.clone().map(xy).sum::<Vec2>() / r.len() as f32;
        let nose = vec![
            xy(27) + Vec2::new(-0.75, 0.3),
            xy(31) + Vec2::new(-0.55, 0.05),
            xy(33) + Vec2::new(0.0, -0.2),
            xy(35) + Vec2::new(0.55, 0.05),
            xy(27) + Vec2::new(0.75, 0.3),
        ];
        Frame {
            lips: (48..60).map(xy).collect(),
            nose,
            // The landmarks trace the brows' upper edge: the hair band lies below them.
            brows: [(17..22).map(|i| xy(i) - Vec2::new(0.0, 0.25)).collect(), (22..27).map(|i| xy(i) - Vec2::new(0.0, 0.25)).collect()],
            eyes: [eye(36..42), eye(42..48)],
            canthi: [xy(36), xy(45)],
            lip_z: lm(48).z,
            nose_z: lm(30).z,
        }
    }

    /// Lower edge of the beard region (y, cm) at lateral distance `ax = |x|`.
    fn beard_edge(ax: f32) -> f32 {
        const EDGE: [(f32, f32); 7] = [(0.0, -1.45), (1.5, -1.55), (2.6, -2.7), (3.6, -1.7), (4.8, -0.7), (6.4, 2.0), (7.6, 3.6)];
        for w in EDGE.windows(2) {
            if ax <= w[1].0 {
                let t = (ax - w[0].0) / (w[1].0 - w[0].0);
                return w[0].1 + t * (w[1].1 - w[0].1);
            }
        }
        EDGE[EDGE.len() - 1].1
    }

    fn face_regions(&self, p: Vec3) -> (Regions, Vec2) {
        let q = p.truncate();
        let front = smoothstep(3.0, 6.0, p.z);
        let lip_sd = polygon_sd(&self.lips, q);
        let lips = smoothstep(0.12, -0.06, lip_sd) * smoothstep(self.lip_z - 2.5, self.lip_z - 1.5, p.z);
        let nose = smoothstep(0.3, -0.25, polygon_sd(&self.nose, q)) * smoothstep(self.nose_z - 4.5, self.nose_z - 3.5, p.z);
        let cheek = |c: Vec2| (-((q - c).length_squared()) / (2.0 * 1.5f32.powi(2))).exp();
        let cheeks = (cheek(Vec2::new(-3.7, -0.4)) + cheek(Vec2::new(3.7, -0.4))).min(1.0) * front * (1.0 - nose);
        // Brows: a band below the landmark line, wider medially; hair grows laterally.
        let (mut brows, mut brow_dir) = (0.0f32, Vec2::X);
        for (side, line) in self.brows.iter().enumerate() {
            let (d, t, n) = polyline(line, q);
            // t runs from lateral (17) to medial (21) on the right, medial (22) to lateral (26) on the left.
            let medial = if side == 0 { t } else { 1.0 - t };
            let half = 0.22 + 0.18 * medial;
            let m = smoothstep(half, half - 0.1, d) * front;
            if m > brows {
                brows = m;
                // Tangent toward lateral, tilted up medially; pixel y points down.
                let tangent = Vec2::new(n.y, -n.x) * if side == 0 { -1.0 } else { 1.0 };
                let tangent = (tangent + Vec2::new(0.0, 0.35 * medial)).normalize_or(Vec2::X);
                brow_dir = Vec2::new(tangent.x, -tangent.y);
            }
        }
        let brow_y = |x: f32| {
            let line = if x < 0.0 { &self.brows[0] } else { &self.brows[1] };
            let (lo, hi) = (line.iter().map(|p| p.x).fold(f32::INFINITY, f32::min), line.iter().map(|p| p.x).fold(f32::NEG_INFINITY, f32::max));
            let x = x.clamp(lo, hi);
            let mut y = line[0].y;
            for w in line.windows(2) {
                let (a, b) = if w[0].x <= w[1].x { (w[0], w[1]) } else { (w[1], w[0]) };
                if x >= a.x && x <= b.x {
                    y = a.y + (x - a.x) / (b.x - a.x).max(1e-6) * (b.y - a.y);
                }
            }
            y
        };
        let forehead = smoothstep(brow_y(q.x) + 0.5, brow_y(q.x) + 1.4, q.y) * smoothstep(7.2, 5.6, q.x.abs()) * front;
        let eye = |c: Vec2, s: f32| {
            let d = (q - c) * Vec2::new(1.0 / 2.9, 1.0 / 1.8);
            let d = Vec2::new(d.x - 0.1 * s, d.y);
            smoothstep(1.0, 0.6, d.length())
        };
        let periorbital = (eye(self.eyes[0], -1.0) + eye(self.eyes[1], 1.0)).min(1.0) * front;
        let perioral = smoothstep(1.3, 0.5, lip_sd.max(0.0)) * (1.0 - lips) * front;
        let beard_edge = Self::beard_edge(q.x.abs());
        let beard = smoothstep(beard_edge + 0.35, beard_edge - 0.45, q.y) * (1.0 - lips) * (1.0 - nose) * smoothstep(-1.0, 2.0, p.z);
        let chin = (-((q - Vec2::new(0.0, -6.6)).length_squared()) / (2.0 * 1.3f32.powi(2))).exp() * front;
        let gauss = |c: Vec2, s: Vec2| (-(((q - c) / s).length_squared()) / 2.0).exp();
        let glabella = gauss(Vec2::new(0.0, brow_y(0.0) + 0.35), Vec2::new(0.8, 0.75)) * front;
        let crows_feet = (gauss(self.canthi[0] + Vec2::new(-0.9, -0.1), Vec2::new(0.75, 1.0)) + gauss(self.canthi[1] + Vec2::new(0.9, -0.1), Vec2::new(0.75, 1.0))).min(1.0) * front;
        let side = |c: Vec2| (-((q - c) * Vec2::new(1.0 / 2.4, 1.0 / 2.6)).length_squared() / 2.0).exp();
        let thick = ((side(Vec2::new(-4.8, -1.6)) + side(Vec2::new(4.8, -1.6))).min(1.0) * (1.0 - periorbital) * (1.0 - crows_feet)).max(0.0);
        (Regions { lips, nose, cheeks, forehead, brows, beard, periorbital, perioral, chin, glabella, crows_feet, thick }, brow_dir)
    }

    fn head_regions(p: Vec3) -> Regions {
        // Stubble under the jaw and on the front and sides of the neck.
        let beard = smoothstep(-12.8, -11.2, p.y) * smoothstep(1.0, -2.5, p.y) * smoothstep(-3.0, 0.5, p.z);
        Regions { beard, ..Default::default() }
    }

    fn fold(&self, p: Vec3) -> FoldTexel {
        let q = p.truncate();
        let mut best = FoldTexel { fold: u8::MAX, distance: f32::INFINITY, ..Default::default() };
        if p.z < 6.0 {
            return best;
        }
        for (k, fold) in FOLDS.iter().enumerate() {
            for mirror in [1.0f32, -1.0] {
                let pts: Vec<Vec2> = fold.points.iter().map(|&(x, y)| Vec2::new(mirror * x, y)).collect();
                let (d, t, n) = polyline(&pts, q);
                if d < best.distance && d < FOLD_REACH_CM {
                    let taper = (std::f32::consts::PI * t).sin().max(0.0).powf(0.6);
                    best = FoldTexel { fold: k as u8, distance: d, taper, normal: n };
                }
            }
        }
        if best.fold == u8::MAX {
            best.distance = f32::INFINITY;
        }
        best
    }
}

impl TileAtlas {
    fn build(template: &Template, frame: &Frame, tile: u32, resolution: usize) -> TileAtlas {
        let (layout, skin_part) = if tile == 1001 {
            (UvLayout::face_region(template), "Face")
        } else {
            // Head and neck with the mouth and eye sockets: parts 1–4, faces contiguous.
            let first = template.part("HeadNeck").expect("HeadNeck part").faces.start;
            let last = template.part("EyeSocketRight").expect("EyeSocketRight part").faces.end;
            (UvLayout::from_part(&template.neutral, first..last, 1.0), "HeadNeck")
        };
        let map = layout.texel_map(resolution);
        let skin_faces = template.part(skin_part).expect("skin part").faces.clone();
        let kind = map
            .triangle
            .iter()
            .map(|&t| {
                if t == TexelMap::EMPTY {
                    TexelKind::Empty
                } else if skin_faces.contains(&layout.triangle_face(t as usize)) {
                    TexelKind::Skin
                } else {
                    TexelKind::Other
                }
            })
            .collect::<Vec<_>>();
        let flat: Vec<f32> = template.neutral.positions.iter().flat_map(|p| p.to_array()).collect();
        let pos = map.interpolate(&layout, &flat, 3, 0.0);
        let position: Vec<Vec3> = pos.chunks_exact(3).map(Vec3::from_slice).collect();
        let n = resolution * resolution;
        let mut regions = vec![Regions::default(); n];
        let mut brow_direction = vec![Vec2::X; n];
        let mut folds = vec![FoldTexel { fold: u8::MAX, distance: f32::INFINITY, ..Default::default() }; n];
        for i in 0..n {
            if kind[i] != TexelKind::Skin {
                continue;
            }
            if tile == 1001 {
                let (r, d) = frame.face_regions(position[i]);
                regions[i] = r;
                brow_direction[i] = d;
                folds[i] = frame.fold(position[i]);
            } else {
                regions[i] = Frame::head_regions(position[i]);
            }
        }
        TileAtlas { tile, resolution, layout, map, kind, position, regions, brow_direction, folds }
    }

    pub fn texel_count(&self) -> usize {
        self.resolution * self.resolution
    }
}

impl SkinAtlas {
    pub fn new(template: &Template, resolution: usize) -> SkinAtlas {
        let frame = Frame::new(template);
        let (face, head) = rayon::join(
            || TileAtlas::build(template, &frame, 1001, resolution),
            || TileAtlas::build(template, &frame, 1002, resolution),
        );
        // Texel size from the template's metric: (det G)^¼ is cm per UV unit.
        let g = crate::skin::strain::vertex_metrics(&face.layout, &template.neutral.positions);
        let gt = face.map.interpolate(&face.layout, &g, 3, 0.0);
        let mut scale: Vec<f32> = (0..face.texel_count())
            .filter(|&i| face.map.coverage[i] == 1)
            .map(|i| (gt[3 * i] * gt[3 * i + 2] - gt[3 * i + 1].powi(2)).max(0.0).powf(0.25))
            .collect();
        scale.sort_by(f32::total_cmp);
        let cm_per_uv = scale.get(scale.len() / 2).copied().unwrap_or(30.0);
        SkinAtlas { resolution, face, head, mm_per_texel: cm_per_uv * 10.0 / resolution as f32 }
    }
}
