//! The face rig as plain data, ready for a writer: one mesh per template part, sparse
//! per-part blendshapes, a skeleton with eye joints, a "FACS tour" animation and
//! generic materials. [`Rig::build`] makes it from a neutral in template topology and
//! a set of personalized blendshapes; [`Rig::evaluate`] computes deformed points from
//! it (what UsdSkel's blendshape evaluation computes from the written rig).
//!
//! Seams: faces belong to the part of their highest vertex index, so a part's faces
//! also use vertices of lower parts (the Face boundary used by HeadNeck, …). Each mesh
//! holds its own vertex range, in order, followed by copies of those foreign vertices
//! (sorted by template id), and the copies carry the same blendshape offsets as their
//! originals, so the seams stay closed in every pose. `RigMesh::template_vertices`
//! maps every point back to its template vertex.

pub use crate::eyes::RigTexture;
use crate::template::{Blendshape, Template};
use glam::{Mat4, Quat, Vec2, Vec3};
use std::collections::BTreeMap;

/// Time codes per second of the animation.
pub const TIME_CODES_PER_SECOND: f64 = 24.0;
/// Frames from one shape's start to the next one's in the FACS tour: the shape ramps
/// 0 → 1 over the first half and back to 0 over the second.
pub const FRAMES_PER_SHAPE: u32 = 10;
/// Skin albedo tiles, relative to the rig file: tile 1001 (Face) and 1002 (head, neck,
/// mouth and eye sockets).
pub const SKIN_ALBEDO_TILES: [&str; 2] = ["textures/albedo.1001.png", "textures/albedo.1002.png"];
/// The skeleton's joints (UsdSkel paths). The head joint sits at the template origin.
pub const JOINTS: [&str; 4] = ["Root", "Root/Head", "Root/Head/Eye_L", "Root/Head/Eye_R"];
pub const HEAD_JOINT: usize = 1;
pub const EYE_JOINTS: [usize; 2] = [2, 3];
/// Gaze range driven by the `eyeLook*` weights, in degrees (an ARKit-like range).
pub const GAZE_YAW_DEG: f32 = 30.0;
pub const GAZE_PITCH_DEG: f32 = 25.0;

#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("the neutral has {got} vertices, the template has {want}")]
    VertexCount { got: usize, want: usize },
    #[error("neutral vertex {vertex} is not finite: {value}")]
    NonFinite { vertex: usize, value: Vec3 },
    #[error("{got} blendshapes where the template has {want}")]
    ShapeCount { got: usize, want: usize },
    #[error("blendshape {index} is {got}, expected {want} (blendshapes must follow the template order)")]
    ShapeName { index: usize, got: String, want: String },
    #[error("blendshape {name}: {problem}")]
    BadShape { name: String, problem: String },
    #[error("{0}")]
    Template(String),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// [`Template::id`] of the template the rig was built on.
    pub template_id: String,
    /// How the blendshapes were made (`template`, `dt`, `learned`).
    pub blendshape_method: String,
    /// All blendshape names, project order.
    pub blendshape_names: Vec<String>,
    pub meshes: Vec<RigMesh>,
    pub skeleton: Skeleton,
    pub animation: Animation,
    pub materials: Vec<Material>,
    /// Generated textures the materials read (eyes, lashes: [`crate::eyes`]); the writer
    /// writes them beside the rig file.
    pub textures: Vec<RigTexture>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct RigMesh {
    /// The template part's name, a USD identifier.
    pub name: String,
    /// Template vertex id of each point: the part's own vertices in order, then the
    /// seam copies of other parts' vertices (sorted by template id).
    pub template_vertices: Vec<u32>,
    /// How many leading points are the part's own vertices (the rest are seam copies).
    pub own_points: usize,
    /// Rest points (cm).
    pub points: Vec<Vec3>,
    pub face_vertex_counts: Vec<u32>,
    /// Corners, as indices into `points`.
    pub face_vertex_indices: Vec<u32>,
    /// The texture coordinates the faces use, and one index into them per corner.
    pub uvs: Vec<Vec2>,
    pub uv_indices: Vec<u32>,
    /// Material bound to the whole mesh, when its faces share one.
    pub material: Option<String>,
    /// Material subsets, when faces use several (a partition of the faces).
    pub subsets: Vec<FaceSubset>,
    /// The joint the mesh is rigidly bound to (index into [`Skeleton::joints`]).
    pub joint: usize,
    /// The blendshapes that move this mesh, in project order, never empty.
    pub shapes: Vec<MeshShape>,
    /// Thin cards (lashes) render from both sides.
    pub double_sided: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct FaceSubset {
    pub name: String,
    pub material: String,
    pub faces: Vec<u32>,
}

/// One blendshape restricted to one mesh: the points it moves there.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshShape {
    /// Index into [`Rig::blendshape_names`].
    pub blendshape: usize,
    pub point_indices: Vec<u32>,
    pub offsets: Vec<Vec3>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// UsdSkel joint path, e.g. `Root/Head/Eye_L`.
    pub path: String,
    /// Rest transform relative to the parent joint.
    pub rest_local: Mat4,
    /// Bind transform in rig space.
    pub bind_world: Mat4,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
}

impl Skeleton {
    /// The short name of each joint (`Eye_L`).
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.path.rsplit('/').next().unwrap_or(&j.path)).collect()
    }
}

/// Time samples of the SkelAnimation. Values between samples interpolate linearly
/// (weights) and spherically (rotations), as UsdSkel and DCCs do.
#[derive(Clone, Debug, PartialEq)]
pub struct Animation {
    pub time_codes_per_second: f64,
    pub start: f64,
    pub end: f64,
    pub times: Vec<f64>,
    /// Per sample, one weight per blendshape (project order).
    pub weights: Vec<Vec<f32>>,
    /// Per sample, one local rotation per joint.
    pub rotations: Vec<Vec<Quat>>,
    /// Local translation per joint (constant: the rest pose).
    pub translations: Vec<Vec3>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Diffuse {
    Color(Vec3),
    /// An sRGB texture, relative to the rig file, read through the `st` primvar.
    Texture(String),
}

/// A UsdPreviewSurface material (linear colours).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    pub diffuse: Diffuse,
    pub roughness: f32,
    pub opacity: f32,
    pub clearcoat: f32,
    pub ior: f32,
    /// Opacity read from a texture (replaces `opacity`), with an optional alpha test.
    pub opacity_map: Option<OpacityMap>,
    /// The dynamic (wrinkle) skin set driven by the blendshape weights; only the face
    /// skin (`Skin`, UV tile 1001) has one, and only when `generate` made one.
    pub dynamic: Option<DynamicSkin>,
}

/// Opacity from one channel of a texture (UsdPreviewSurface `opacity` ← UsdUVTexture,
/// `opacityThreshold`).
#[derive(Clone, Debug, PartialEq)]
pub struct OpacityMap {
    /// Relative to the rig file; raw (linear) data unless it is the diffuse texture's alpha.
    pub file: String,
    /// `r` (a single-channel mask) or `a` (the alpha of an RGBA texture).
    pub channel: &'static str,
    /// 0: blended; > 0: a texel is opaque where the opacity exceeds it, else clear.
    pub threshold: f32,
}

/// docs/design.md#dynamic-textures: neutral, compress and stretch maps plus packed
/// per-blendshape influence maps, blended at run time as
/// `T = T_N + Σ_i α_i [Ic_i (T_C − T_N) + Is_i (T_S − T_N)]`.
/// Every file is relative to the rig file and covers UV tile 1001 (the `Face` part).
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicSkin {
    /// Albedo, specular and displacement, in that order.
    pub maps: Vec<DynamicMap>,
    /// Influence textures, RGBA, linear: R, G = compress, stretch influence of
    /// `shapes[0]`; B, A = those of `shapes[1]` (`None`: the channels are zero).
    pub influence: Vec<InfluenceTexture>,
}

/// Which skin map a [`DynamicMap`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SkinMap {
    /// Diffuse reflectance, RGB, 16-bit sRGB PNG.
    Albedo,
    /// Specular intensity in [0, 1], one channel, linear half EXR (`Y`).
    Specular,
    /// Displacement along the normal in millimetres (outward +), half EXR (`Y`).
    Displacement,
}

impl SkinMap {
    pub const ALL: [SkinMap; 3] = [SkinMap::Albedo, SkinMap::Specular, SkinMap::Displacement];

    pub fn name(self) -> &'static str {
        match self {
            SkinMap::Albedo => "albedo",
            SkinMap::Specular => "specular",
            SkinMap::Displacement => "displacement",
        }
    }

    /// Channels of the map's files (3 for albedo, 1 otherwise).
    pub fn channels(self) -> usize {
        match self {
            SkinMap::Albedo => 3,
            _ => 1,
        }
    }
}

/// One map's neutral, compress and stretch files.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicMap {
    pub kind: SkinMap,
    pub neutral: String,
    pub compress: String,
    pub stretch: String,
}

/// One packed influence texture (see [`DynamicSkin::influence`]).
#[derive(Clone, Debug, PartialEq)]
pub struct InfluenceTexture {
    pub file: String,
    /// Blendshape names (as in `Rig::blendshape_names`) of the RG and BA channel pairs.
    pub shapes: [Option<String>; 2],
}

impl Rig {
    /// Builds the rig of a subject: `neutral` in template vertex order, `shapes` the
    /// subject's sparse blendshapes over template vertex ids, in project order.
    /// `method` names how the shapes were made.
    pub fn build(template: &Template, neutral: &[Vec3], shapes: &[Blendshape], method: &str) -> Result<Rig, RigError> {
        let v = template.vertex_count();
        if neutral.len() != v {
            return Err(RigError::VertexCount { got: neutral.len(), want: v });
        }
        if let Some((vertex, &value)) = neutral.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(RigError::NonFinite { vertex, value });
        }
        if shapes.len() != template.blendshapes.len() {
            return Err(RigError::ShapeCount { got: shapes.len(), want: template.blendshapes.len() });
        }
        for (index, (s, t)) in shapes.iter().zip(&template.blendshapes).enumerate() {
            if s.name != t.name {
                return Err(RigError::ShapeName { index, got: s.name.clone(), want: t.name.clone() });
            }
            let bad = |problem: String| RigError::BadShape { name: s.name.clone(), problem };
            if s.indices.len() != s.deltas.len() {
                return Err(bad(format!("{} indices but {} deltas", s.indices.len(), s.deltas.len())));
            }
            if let Some(i) = s.indices.iter().find(|&&i| i as usize >= v) {
                return Err(bad(format!("vertex {i} is out of range")));
            }
            if s.indices.windows(2).any(|w| w[0] >= w[1]) {
                return Err(bad("indices are not strictly increasing".into()));
            }
            if let Some(d) = s.deltas.iter().find(|d| !d.is_finite()) {
                return Err(bad(format!("non-finite delta {d}")));
            }
        }
        let mesh = &template.neutral;
        if mesh.faces.uvs.is_empty() {
            return Err(RigError::Template("the template neutral has no texture coordinates".into()));
        }
        let skeleton = skeleton(template, neutral)?;

        // Dense lookup: for each shape, template vertex → position in its sparse list.
        let lookup: Vec<Vec<u32>> = shapes
            .iter()
            .map(|s| {
                let mut l = vec![u32::MAX; v];
                for (k, &i) in s.indices.iter().enumerate() {
                    l[i as usize] = k as u32;
                }
                l
            })
            .collect();

        let face_material = face_materials(template);
        let mut meshes = Vec::with_capacity(template.parts.len());
        for part in &template.parts {
            let own = part.vertices.clone();
            let mut foreign: Vec<u32> = part
                .faces
                .clone()
                .flat_map(|f| mesh.faces.face(f as usize).iter().copied())
                .filter(|i| !own.contains(i))
                .collect();
            foreign.sort_unstable();
            foreign.dedup();
            let template_vertices: Vec<u32> = own.clone().chain(foreign.iter().copied()).collect();
            let local = |i: u32| -> u32 {
                if own.contains(&i) {
                    i - own.start
                } else {
                    own.len() as u32 + foreign.binary_search(&i).expect("foreign vertex listed") as u32
                }
            };
            let points = template_vertices.iter().map(|&i| neutral[i as usize]).collect();

            let mut face_vertex_counts = Vec::with_capacity(part.faces.len());
            let mut face_vertex_indices = Vec::new();
            let mut uv_map = BTreeMap::new();
            let mut corner_uvs = Vec::new();
            for f in part.faces.clone() {
                let f = f as usize;
                face_vertex_counts.push(mesh.faces.face(f).len() as u32);
                face_vertex_indices.extend(mesh.faces.face(f).iter().map(|&i| local(i)));
                corner_uvs.extend_from_slice(mesh.faces.face_uvs(f));
            }
            for &t in &corner_uvs {
                uv_map.insert(t, 0u32);
            }
            for (k, slot) in uv_map.values_mut().enumerate() {
                *slot = k as u32;
            }
            let uvs = uv_map.keys().map(|&t| mesh.uvs[t as usize]).collect();
            let uv_indices = corner_uvs.iter().map(|t| uv_map[t]).collect();

            // Materials: one binding, or a partition of the faces.
            let mut by_material: BTreeMap<&str, Vec<u32>> = BTreeMap::new();
            for (k, f) in part.faces.clone().enumerate() {
                by_material.entry(face_material[f as usize]).or_default().push(k as u32);
            }
            let (material, subsets) = if by_material.len() == 1 {
                (by_material.keys().next().map(|m| m.to_string()), Vec::new())
            } else {
                let subsets = by_material
                    .into_iter()
                    .map(|(m, faces)| FaceSubset { name: m.to_string(), material: m.to_string(), faces })
                    .collect();
                (None, subsets)
            };

            let shapes: Vec<MeshShape> = shapes
                .iter()
                .enumerate()
                .filter_map(|(s, shape)| {
                    let mut point_indices = Vec::new();
                    let mut offsets = Vec::new();
                    for (p, &t) in template_vertices.iter().enumerate() {
                        let k = lookup[s][t as usize];
                        if k != u32::MAX {
                            point_indices.push(p as u32);
                            offsets.push(shape.deltas[k as usize]);
                        }
                    }
                    (!point_indices.is_empty()).then_some(MeshShape { blendshape: s, point_indices, offsets })
                })
                .collect();

            let joint = match part.name {
                "EyeballLeft" => EYE_JOINTS[0],
                "EyeballRight" => EYE_JOINTS[1],
                _ => HEAD_JOINT,
            };
            meshes.push(RigMesh {
                name: part.name.to_owned(),
                own_points: own.len(),
                template_vertices,
                points,
                face_vertex_counts,
                face_vertex_indices,
                uvs,
                uv_indices,
                material,
                subsets,
                joint,
                shapes,
                double_sided: part.name.starts_with("Eyelashes"),
            });
        }

        let names: Vec<String> = shapes.iter().map(|s| s.name.clone()).collect();
        let animation = facs_tour(&names, &skeleton);
        Ok(Rig {
            template_id: template.id(),
            blendshape_method: method.to_owned(),
            blendshape_names: names,
            meshes,
            skeleton,
            animation,
            materials: materials(),
            textures: crate::eyes::default_textures(DEFAULT_IRIS),
        })
    }

    /// Deformed rest points of every mesh for one weight per blendshape:
    /// `points + Σ_s w_s offsets_s` (before skinning), in mesh order.
    pub fn evaluate(&self, weights: &[f32]) -> Vec<Vec<Vec3>> {
        self.meshes
            .iter()
            .map(|m| {
                let mut p = m.points.clone();
                for s in &m.shapes {
                    let w = weights.get(s.blendshape).copied().unwrap_or(0.0);
                    if w == 0.0 {
                        continue;
                    }
                    for (&i, &d) in s.point_indices.iter().zip(&s.offsets) {
                        p[i as usize] += w * d;
                    }
                }
                p
            })
            .collect()
    }

    pub fn mesh(&self, name: &str) -> Option<&RigMesh> {
        self.meshes.iter().find(|m| m.name == name)
    }

    pub fn counts(&self) -> RigCounts {
        RigCounts {
            meshes: self.meshes.len(),
            points: self.meshes.iter().map(|m| m.points.len()).sum(),
            seam_copies: self.meshes.iter().map(|m| m.points.len() - m.own_points).sum(),
            faces: self.meshes.iter().map(|m| m.face_vertex_counts.len()).sum(),
            blendshapes: self.blendshape_names.len(),
            blendshape_prims: self.meshes.iter().map(|m| m.shapes.len()).sum(),
            offsets: self.meshes.iter().flat_map(|m| &m.shapes).map(|s| s.offsets.len()).sum(),
            joints: self.skeleton.joints.len(),
            materials: self.materials.len(),
            animation_samples: self.animation.times.len(),
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RigCounts {
    pub meshes: usize,
    pub points: usize,
    pub seam_copies: usize,
    pub faces: usize,
    pub blendshapes: usize,
    pub blendshape_prims: usize,
    pub offsets: usize,
    pub joints: usize,
    pub materials: usize,
    pub animation_samples: usize,
}

/// The rig's material for each template face, from the template's OBJ materials.
fn face_materials(template: &Template) -> Vec<&'static str> {
    let mesh = &template.neutral;
    let mut out = vec!["Skin"; mesh.face_count()];
    let runs = &mesh.materials;
    for (k, run) in runs.iter().enumerate() {
        let end = runs.get(k + 1).map_or(mesh.face_count(), |r| r.first_face as usize);
        let name = material_for(&run.name);
        for slot in &mut out[run.first_face as usize..end] {
            *slot = name;
        }
    }
    // Without OBJ materials, fall back to the part.
    if runs.is_empty() {
        for part in &template.parts {
            let name = material_for_part(part.name);
            for f in part.faces.clone() {
                out[f as usize] = name;
            }
        }
    }
    out
}

fn material_for(obj_material: &str) -> &'static str {
    match obj_material {
        "M_Face" => "Skin",
        "M_BackHead" => "SkinHead",
        "M_GumsTongue" => "GumsTongue",
        "M_Teeth" => "Teeth",
        "M_ScleraLeft" | "M_ScleraRight" => "Sclera",
        "M_IrisLeft" | "M_IrisRight" => "Iris",
        "M_LacrimalFluid" => "LacrimalFluid",
        "M_EyeBlend" => "EyeBlend",
        "M_EyeOcclusion" => "EyeOcclusion",
        "M_EyeLashes" => "Lashes",
        _ => "Skin",
    }
}

fn material_for_part(part: &str) -> &'static str {
    match part {
        "Face" => "Skin",
        "HeadNeck" | "MouthSocket" | "EyeSocketLeft" | "EyeSocketRight" => "SkinHead",
        "GumsTongue" => "GumsTongue",
        "Teeth" => "Teeth",
        "EyeballLeft" | "EyeballRight" => "Sclera",
        p if p.starts_with("LacrimalFluid") => "LacrimalFluid",
        p if p.starts_with("EyeBlend") => "EyeBlend",
        p if p.starts_with("EyeOcclusion") => "EyeOcclusion",
        p if p.starts_with("Eyelashes") => "Lashes",
        _ => "Skin",
    }
}

/// The default iris colour (linear; brown, `generate --iris`'s default).
pub const DEFAULT_IRIS: Vec3 = Vec3::new(0.125, 0.042, 0.016);

/// Generic materials (linear colours; the template's MTL where it has a sensible value);
/// the eyes and lashes read the generated textures of [`crate::eyes`].
fn materials() -> Vec<Material> {
    use crate::eyes::{IRIS_TEXTURE, LASHES_OPACITY_THRESHOLD, LASHES_TEXTURE, OCCLUSION_TEXTURE, SCLERA_TEXTURE};
    let m = |name: &str, diffuse: Diffuse, roughness: f32, opacity: f32, clearcoat: f32| Material {
        name: name.to_owned(),
        diffuse,
        roughness,
        opacity,
        clearcoat,
        ior: 1.4,
        opacity_map: None,
        dynamic: None,
    };
    let map = |m: Material, file: &str, channel: &'static str, threshold: f32| Material {
        opacity_map: Some(OpacityMap { file: file.to_owned(), channel, threshold }),
        ..m
    };
    let c = |r, g, b| Diffuse::Color(Vec3::new(r, g, b));
    let t = |f: &str| Diffuse::Texture(f.to_owned());
    vec![
        m("Skin", t(SKIN_ALBEDO_TILES[0]), 0.5, 1.0, 0.0),
        m("SkinHead", t(SKIN_ALBEDO_TILES[1]), 0.5, 1.0, 0.0),
        m("GumsTongue", c(0.30, 0.03, 0.06), 0.35, 1.0, 0.0),
        m("Teeth", c(0.80, 0.80, 0.80), 0.3, 1.0, 0.0),
        // Clear over the cornea (the texture's alpha), so the iris behind it shows.
        map(m("Sclera", t(SCLERA_TEXTURE), 0.25, 1.0, 1.0), SCLERA_TEXTURE, "a", 0.0),
        // Brown, the default of `generate --iris` (facerig_assembly::Iris, which sets the others).
        m("Iris", t(IRIS_TEXTURE), 0.25, 1.0, 1.0),
        m("LacrimalFluid", c(0.50, 0.50, 0.50), 0.05, 0.1, 0.0),
        m("EyeBlend", c(0.50, 0.50, 0.50), 0.5, 0.2, 0.0),
        map(m("EyeOcclusion", c(0.0, 0.0, 0.0), 1.0, 1.0, 0.0), OCCLUSION_TEXTURE, "r", 0.0),
        map(m("Lashes", c(0.01, 0.01, 0.01), 0.6, 1.0, 0.0), LASHES_TEXTURE, "r", LASHES_OPACITY_THRESHOLD),
    ]
}

/// Root and head at the origin; each eye joint at the centre of its eyeball's sclera
/// (a least-squares sphere fit on the subject's neutral).
fn skeleton(template: &Template, neutral: &[Vec3]) -> Result<Skeleton, RigError> {
    let mut eyes = [Vec3::ZERO; 2];
    for (k, name) in ["EyeballLeft", "EyeballRight"].iter().enumerate() {
        let part = template.part(name).ok_or_else(|| RigError::Template(format!("no part {name}")))?;
        let sclera = sclera_vertices(template, part);
        let pts: Vec<Vec3> = sclera.iter().map(|&i| neutral[i as usize]).collect();
        eyes[k] = fit_sphere(&pts).ok_or_else(|| RigError::Template(format!("cannot fit a sphere to {name}")))?;
    }
    let t = Mat4::from_translation;
    Ok(Skeleton {
        joints: vec![
            Joint { path: JOINTS[0].into(), rest_local: Mat4::IDENTITY, bind_world: Mat4::IDENTITY },
            Joint { path: JOINTS[1].into(), rest_local: Mat4::IDENTITY, bind_world: Mat4::IDENTITY },
            Joint { path: JOINTS[2].into(), rest_local: t(eyes[0]), bind_world: t(eyes[0]) },
            Joint { path: JOINTS[3].into(), rest_local: t(eyes[1]), bind_world: t(eyes[1]) },
        ],
    })
}

/// The vertices of an eyeball's sclera faces (the whole eyeball without materials).
fn sclera_vertices(template: &Template, part: &crate::template::Part) -> Vec<u32> {
    let mats = face_materials(template);
    let mut out: Vec<u32> = part
        .faces
        .clone()
        .filter(|&f| mats[f as usize] == "Sclera")
        .flat_map(|f| template.neutral.faces.face(f as usize).iter().copied())
        .collect();
    out.sort_unstable();
    out.dedup();
    if out.len() < 4 {
        out = part.vertices.clone().collect();
    }
    out
}

/// Least-squares sphere centre: solves `|p|² = 2 c·p + k` (in f64, about the mean).
pub fn fit_sphere(points: &[Vec3]) -> Option<Vec3> {
    if points.len() < 4 {
        return None;
    }
    let mean = points.iter().fold(glam::DVec3::ZERO, |a, p| a + p.as_dvec3()) / points.len() as f64;
    let mut ata = [[0f64; 4]; 4];
    let mut atb = [0f64; 4];
    for p in points {
        let q = p.as_dvec3() - mean;
        let row = [2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0];
        let b = q.length_squared();
        for i in 0..4 {
            for j in 0..4 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * b;
        }
    }
    let x = solve4(ata, atb)?;
    let c = glam::DVec3::new(x[0], x[1], x[2]) + mean;
    c.is_finite().then(|| c.as_vec3())
}

fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for col in 0..4 {
        let pivot = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in 0..4 {
            if row != col {
                let f = a[row][col] / a[col][col];
                let pivot_row = a[col];
                for (x, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                    *x -= f * p;
                }
                b[row] -= f * b[col];
            }
        }
    }
    Some([b[0] / a[0][0], b[1] / a[1][1], b[2] / a[2][2], b[3] / a[3][3]])
}

/// Local eye-joint rotations for a weight vector: yaw from `eyeLookOut/In`, pitch from
/// `eyeLookUp/Down` (the face looks along +Z, +Y is up). `out` points away from the
/// face's midline, on the side of that eye.
pub fn gaze_rotations(names: &[String], weights: &[f32], eye_centres: [Vec3; 2]) -> [Quat; 2] {
    let w = |name: &str| names.iter().position(|n| n == name).and_then(|k| weights.get(k)).copied().unwrap_or(0.0);
    let mut out = [Quat::IDENTITY; 2];
    for (k, side) in ["L", "R"].iter().enumerate() {
        let outward = if eye_centres[k].x >= 0.0 { 1.0 } else { -1.0 };
        let yaw = outward * (w(&format!("eyeLookOut_{side}")) - w(&format!("eyeLookIn_{side}"))) * GAZE_YAW_DEG;
        // A positive rotation about +X turns +Z towards −Y: looking up is negative.
        let pitch = -(w(&format!("eyeLookUp_{side}")) - w(&format!("eyeLookDown_{side}"))) * GAZE_PITCH_DEG;
        out[k] = Quat::from_rotation_y(yaw.to_radians()) * Quat::from_rotation_x(pitch.to_radians());
    }
    out
}

/// The FACS tour: shape `i` is 0 at frame `10 i`, 1 at `10 i + 5` and 0 at `10 (i + 1)`;
/// samples sit at those keys, the rest interpolates linearly.
pub(crate) fn facs_tour(names: &[String], skeleton: &Skeleton) -> Animation {
    let n = names.len();
    let half = FRAMES_PER_SHAPE / 2;
    let eye_centres = [
        skeleton.joints[EYE_JOINTS[0]].rest_local.w_axis.truncate(),
        skeleton.joints[EYE_JOINTS[1]].rest_local.w_axis.truncate(),
    ];
    let mut times = Vec::with_capacity(2 * n + 1);
    let mut weights = Vec::with_capacity(2 * n + 1);
    for i in 0..n {
        times.push((i as u32 * FRAMES_PER_SHAPE) as f64);
        weights.push(vec![0.0; n]);
        times.push((i as u32 * FRAMES_PER_SHAPE + half) as f64);
        let mut w = vec![0.0; n];
        w[i] = 1.0;
        weights.push(w);
    }
    times.push((n as u32 * FRAMES_PER_SHAPE) as f64);
    weights.push(vec![0.0; n]);
    let rotations = weights
        .iter()
        .map(|w| {
            let [l, r] = gaze_rotations(names, w, eye_centres);
            let mut q = vec![Quat::IDENTITY; skeleton.joints.len()];
            q[EYE_JOINTS[0]] = l;
            q[EYE_JOINTS[1]] = r;
            q
        })
        .collect();
    let translations = skeleton.joints.iter().map(|j| j.rest_local.w_axis.truncate()).collect();
    Animation {
        time_codes_per_second: TIME_CODES_PER_SECOND,
        start: 0.0,
        end: *times.last().unwrap_or(&0.0),
        times,
        weights,
        rotations,
        translations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_fit_recovers_centre() {
        let c = Vec3::new(3.0, -2.0, 5.0);
        let pts: Vec<Vec3> = (0..200)
            .map(|k| {
                let a = k as f32 * 0.37;
                let b = k as f32 * 0.11;
                c + 1.2 * Vec3::new(a.cos() * b.sin(), a.sin() * b.sin(), b.cos())
            })
            .collect();
        assert!((fit_sphere(&pts).unwrap() - c).length() < 1e-4);
        assert!(fit_sphere(&pts[..3]).is_none());
    }

    #[test]
    fn gaze_turns_the_left_eye_outwards() {
        let names: Vec<String> = ["eyeLookOut_L", "eyeLookUp_R"].iter().map(|s| s.to_string()).collect();
        let [l, r] = gaze_rotations(&names, &[1.0, 1.0], [Vec3::new(3.0, 0.0, 0.0), Vec3::new(-3.0, 0.0, 0.0)]);
        let dl = l * Vec3::Z;
        assert!(dl.x > 0.4 && dl.y.abs() < 1e-6, "{dl}");
        let dr = r * Vec3::Z;
        assert!(dr.y > 0.4 && dr.x.abs() < 1e-6, "{dr}");
    }
}
