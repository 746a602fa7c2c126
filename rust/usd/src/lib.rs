//! facerig-usd-writer: writes a [`Rig`] as OpenUSD (usda, usdc or usdz) with the
//! `openusd` crate, in the layout of docs/design.md#usd-stage:
//!
//! ```text
//! /FaceRig                    SkelRoot, kind component, apiSchemas [FaceRigAPI]
//!   /FaceRig/Skel             Skeleton (SkelBindingAPI: skel:animationSource)
//!     /FaceRig/Skel/Anim      SkelAnimation: blendShapes, blendShapeWeights, eye rotations
//!   /FaceRig/Looks            Scope of Materials (UsdPreviewSurface networks; the dynamic
//!                             skin adds `outputs:mtlx:*` and `inputs:bs_*`, see [`skin`])
//!   /FaceRig/<Part>           Mesh per template part (SkelBindingAPI, MaterialBindingAPI)
//!     /FaceRig/<Part>/<shape> BlendShape: only the points the shape moves in the part
//!     /FaceRig/<Part>/<Mat>   GeomSubset (materialBind) where a part has several materials
//! ```
//!
//! `openusd`'s `define_prim` authors missing ancestors as `over`, which pxr's
//! `Traverse()` skips, so every prim is defined top-down here.

pub mod skin;
pub mod textures;

use facerig_core::rig::{Diffuse, DynamicSkin, Material, Rig, RigMesh, SkinMap};
use glam::{Mat4, Quat, Vec3};
use openusd::usd::{self, SchemaBase};
use openusd::{gf, sdf, sdf::Value};
use openusd_schemas::geom::{self, BoundableSchema, GprimSchema, Interpolation, MeshSchema, PointBasedSchema, SubsetSchema};
use openusd_schemas::shade::{self, Connectable, ConnectionTarget};
use openusd_schemas::skel::{self, AnimationSchema, BlendShapeSchema, SkeletonSchema};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The root prim and default prim of every rig.
pub const ROOT: &str = "/FaceRig";
pub const SKELETON: &str = "/FaceRig/Skel";
pub const ANIMATION: &str = "/FaceRig/Skel/Anim";
pub const LOOKS: &str = "/FaceRig/Looks";
/// The codeless applied API schema in `usd_schema/`.
pub const FACE_RIG_API: &str = "FaceRigAPI";

type BoxError = Box<dyn std::error::Error>;

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{}: unsupported USD format (expected .usda, .usdc or .usdz)", path.display())]
    UnknownFormat { path: PathBuf },
    #[error("authoring {what}: {message}")]
    Author { what: String, message: String },
    #[error("{}: cannot write: {message}", path.display())]
    Write { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Texture { path: PathBuf, message: String },
}

/// The three layer formats openusd writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Usda,
    Usdc,
    Usdz,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Usda => "usda",
            Format::Usdc => "usdc",
            Format::Usdz => "usdz",
        }
    }

    pub fn from_path(path: &Path) -> Result<Format, WriteError> {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("usda") => Ok(Format::Usda),
            Some("usdc") | Some("usd") => Ok(Format::Usdc),
            Some("usdz") => Ok(Format::Usdz),
            _ => Err(WriteError::UnknownFormat { path: path.to_owned() }),
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Format, String> {
        match s {
            "usda" => Ok(Format::Usda),
            "usdc" => Ok(Format::Usdc),
            "usdz" => Ok(Format::Usdz),
            _ => Err(format!("unknown USD format {s:?} (expected usda, usdc or usdz)")),
        }
    }
}

/// Layer metadata: `customLayerData = {generator, version, inputs}`.
#[derive(Clone, Debug, Default)]
pub struct LayerInfo {
    pub generator: String,
    pub version: String,
    /// What the rig was made from (digests, seeds, method), written as strings.
    pub inputs: BTreeMap<String, String>,
}

/// Which names the rig's blendshapes get in the file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ShapeNames {
    /// The template's (ICT-FaceKit's) 55 names, as the rig has them.
    #[default]
    Ict,
    /// Apple ARKit's names (`facerig_core::arkit::rename_rig`: 49 renamed, two pairs merged
    /// into `browInnerUp` and `cheekPuff`, the pupils kept; docs/arkit.md).
    Arkit,
}

impl ShapeNames {
    /// The spelling `--shape-names` and a spec's `shape_names` use (what `from_str` reads).
    pub fn name(self) -> &'static str {
        match self {
            ShapeNames::Ict => "ict",
            ShapeNames::Arkit => "arkit",
        }
    }
}

impl std::str::FromStr for ShapeNames {
    type Err = String;
    fn from_str(s: &str) -> Result<ShapeNames, String> {
        [ShapeNames::Ict, ShapeNames::Arkit]
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| format!("unknown shape names {s:?} (expected ict or arkit)"))
    }
}

/// Choices beyond the rig itself.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    /// The blendshapes' names in the file (default: the template's).
    pub shape_names: ShapeNames,
    /// Also time-sample the dynamic skin's `inputs:bs_*` from the SkelAnimation's weights,
    /// so a MaterialX renderer plays the wrinkles without a driver. Off by default: it is a
    /// copy of `blendShapeWeights` (one sample per weight and key), and an engine binds the
    /// weights from the animation itself.
    pub animate_material_weights: bool,
}

/// Builds the rig's stage in memory.
pub fn build_stage(rig: &Rig, info: &LayerInfo, identifier: &str) -> Result<usd::Stage, WriteError> {
    build_stage_with(rig, info, identifier, &WriteOptions::default())
}

/// [`build_stage`] with options.
pub fn build_stage_with(rig: &Rig, info: &LayerInfo, identifier: &str, options: &WriteOptions) -> Result<usd::Stage, WriteError> {
    let renamed;
    let rig = match options.shape_names {
        ShapeNames::Ict => rig,
        ShapeNames::Arkit => {
            renamed = facerig_core::arkit::rename_rig(rig);
            &renamed
        }
    };
    let net = skin::rig_skin_network(rig).map_err(|message| WriteError::Author { what: "the dynamic skin".into(), message })?;
    author(rig, info, identifier, net.as_ref(), options)
        .map_err(|e| WriteError::Author { what: "the rig stage".into(), message: e.to_string() })
}

/// File name of the MaterialX document beside the rig.
pub const SKIN_MTLX: &str = "skin.mtlx";

/// Writes `dir/skin.mtlx`, the dynamic skin network as MaterialX, when the rig has a
/// dynamic skin; returns its path (`None`, and nothing written, otherwise).
pub fn write_skin_mtlx(rig: &Rig, dir: &Path) -> Result<Option<PathBuf>, WriteError> {
    write_skin_mtlx_with(rig, dir, &WriteOptions::default())
}

/// [`write_skin_mtlx`] with the rig file's options (the shape names of its `bs_*` weights).
pub fn write_skin_mtlx_with(rig: &Rig, dir: &Path, options: &WriteOptions) -> Result<Option<PathBuf>, WriteError> {
    let renamed;
    let rig = match options.shape_names {
        ShapeNames::Ict => rig,
        ShapeNames::Arkit => {
            renamed = facerig_core::arkit::rename_rig(rig);
            &renamed
        }
    };
    let Some(net) = skin::rig_skin_network(rig).map_err(|message| WriteError::Author { what: "the dynamic skin".into(), message })?
    else {
        return Ok(None);
    };
    let path = dir.join(SKIN_MTLX);
    let werr = |e: std::io::Error| WriteError::Write { path: path.clone(), message: e.to_string() };
    // Through a temporary sibling, so a failed write leaves no partial document (plain
    // `fs::write`, not `tempfile`, so the file gets the usual permissions, not 0600).
    let tmp = dir.join(format!(".{SKIN_MTLX}.tmp"));
    let result = std::fs::write(&tmp, skin::mtlx_document(&net)).and_then(|()| std::fs::rename(&tmp, &path));
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(werr(e));
    }
    Ok(Some(path))
}

/// Writes the rig to `path` (format from its extension). Texture paths in the rig are
/// relative to `path`'s folder, which must hold them already for a usdz (they are
/// packed into it). The file is written beside `path` and renamed into place.
pub fn write_rig(rig: &Rig, info: &LayerInfo, path: &Path) -> Result<(), WriteError> {
    write_rig_with(rig, info, path, &WriteOptions::default())
}

/// [`write_rig`] with options.
pub fn write_rig_with(rig: &Rig, info: &LayerInfo, path: &Path, options: &WriteOptions) -> Result<(), WriteError> {
    write_rig_timed(rig, info, path, options).map(|_| ())
}

/// Seconds each step of [`write_rig_timed`] took (`report.json`'s `usd_author_s`,
/// `usd_textures_s`, `usd_save_s`): the stage's authoring and its save are what
/// scripts/bench_usd.py sets against usd-core's, the textures' PNG encoding has no
/// counterpart there.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WriteTimings {
    /// The rig as an openusd stage in memory ([`build_stage_with`]).
    pub author_s: f64,
    /// The generated textures after the authoring: what is left of their PNG encoding
    /// (which runs beside the authoring) and their files.
    pub textures_s: f64,
    /// The layer to its file (a usdz: the crate layer, then the package).
    pub save_s: f64,
}

/// [`write_rig_with`], returning how long its steps took.
pub fn write_rig_timed(rig: &Rig, info: &LayerInfo, path: &Path, options: &WriteOptions) -> Result<WriteTimings, WriteError> {
    let format = Format::from_path(path)?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("rig.usdc");
    let write_err = |message: String| WriteError::Write { path: path.to_owned(), message };
    // The stage first (a rig that cannot be written writes nothing), then the generated
    // textures it references (a usdz packs them), then the layer.
    // The textures' PNGs are encoded on another thread while the stage is authored (they
    // need nothing of it), and written only once the stage is.
    let (stage, author_s, pngs) = std::thread::scope(|s| {
        let pngs = s.spawn(|| rig.textures.iter().map(textures::encode_texture_png).collect::<Vec<_>>());
        let t0 = std::time::Instant::now();
        let stage = build_stage_with(rig, info, name, options);
        (stage, t0.elapsed().as_secs_f64(), pngs.join())
    });
    let t1 = std::time::Instant::now();
    let stage = stage?;
    let pngs = pngs.map_err(|_| write_err("encoding the textures panicked".into()))?;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    write_textures(rig, dir, pngs)?;
    let t2 = std::time::Instant::now();
    match format {
        Format::Usda | Format::Usdc => {
            let target = path.to_str().ok_or_else(|| write_err("the path is not valid UTF-8".into()))?;
            stage.root_layer().export(target).map_err(|e| write_err(e.to_string()))?;
        }
        Format::Usdz => {
            // Package a crate layer written beside the textures, then drop it.
            let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            let tmp = tempfile::Builder::new()
                .prefix(".facerig-package-")
                .suffix(".usdc")
                .tempfile_in(dir)
                .map_err(|e| write_err(e.to_string()))?
                .into_temp_path();
            let tmp_str = tmp.to_str().ok_or_else(|| write_err("the path is not valid UTF-8".into()))?.to_owned();
            stage.root_layer().export(&tmp_str).map_err(|e| write_err(e.to_string()))?;
            let layer_name = Path::new(name).with_extension("usdc");
            let layer_name = layer_name.to_str().unwrap_or("rig.usdc");
            let opened = usd::Stage::open(&tmp_str).map_err(|e| write_err(e.to_string()))?;
            let skipped = openusd::usd_utils::create_new_usdz_package(&opened, &tmp_str, path, Some(layer_name))
                .map_err(|e| write_err(format!("packaging: {e}")))?;
            if !skipped.is_empty() {
                let _ = std::fs::remove_file(path);
                return Err(write_err(format!("unresolved dependencies: {}", skipped.join(", "))));
            }
            drop(opened);
            tmp.close().map_err(|e| write_err(e.to_string()))?;
        }
    }
    Ok(WriteTimings {
        author_s,
        textures_s: (t2 - t1).as_secs_f64(),
        save_s: t2.elapsed().as_secs_f64(),
    })
}

/// Writes the rig's generated textures ([`Rig::textures`]: eyes, lashes) as PNGs under
/// `dir` (the rig file's folder); returns their paths.
pub fn write_rig_textures(rig: &Rig, dir: &Path) -> Result<Vec<PathBuf>, WriteError> {
    write_textures(rig, dir, rig.textures.iter().map(textures::encode_texture_png).collect())
}

/// Writes `pngs`, the encoded [`Rig::textures`] in order, under `dir`; returns their paths.
fn write_textures(rig: &Rig, dir: &Path, pngs: Vec<Vec<u8>>) -> Result<Vec<PathBuf>, WriteError> {
    let mut out = Vec::new();
    for (t, png) in rig.textures.iter().zip(pngs) {
        let path = dir.join(&t.file);
        let werr = |e: std::io::Error| WriteError::Write { path: path.clone(), message: e.to_string() };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(werr)?;
        }
        std::fs::write(&path, png).map_err(werr)?;
        out.push(path);
    }
    Ok(out)
}

fn author(
    rig: &Rig,
    info: &LayerInfo,
    identifier: &str,
    net: Option<&skin::SkinNetwork>,
    options: &WriteOptions,
) -> Result<usd::Stage, BoxError> {
    let stage = usd::Stage::builder().schema_registry(openusd_schemas::schema_registry()).in_memory(identifier)?;

    // Stage metadata.
    stage.set_default_prim("FaceRig")?;
    stage.set_start_time_code(rig.animation.start)?;
    stage.set_end_time_code(rig.animation.end)?;
    stage.set_time_codes_per_second(rig.animation.time_codes_per_second)?;
    stage.set_frames_per_second(rig.animation.time_codes_per_second)?;
    let id = stage.root_layer().identifier().to_owned();
    stage.batch_edit(&[id.as_str()], |l| {
        let mut r = l[0].pseudo_root_mut()?;
        r.set("upAxis", Value::token("Y"));
        r.set("metersPerUnit", Value::Double(0.01));
        Ok(())
    })?;
    let inputs: HashMap<String, Value> = info.inputs.iter().map(|(k, v)| (k.clone(), Value::String(v.clone()))).collect();
    stage.set_custom_layer_data(Value::Dictionary(HashMap::from([
        ("generator".to_owned(), Value::String(info.generator.clone())),
        ("version".to_owned(), Value::String(info.version.clone())),
        ("inputs".to_owned(), Value::Dictionary(inputs)),
    ])))?;

    // /FaceRig: SkelRoot, a component model, FaceRigAPI.
    let root = skel::Root::define(&stage, ROOT)?;
    let root_prim = root.prim().clone().set_kind("component")?.add_applied_schema(FACE_RIG_API)?;
    let string_attr = |name: &str, value: &str| -> Result<(), BoxError> {
        root_prim.attribute_builder(name, "string").custom(false).build()?.set(Value::String(value.to_owned()))?;
        Ok(())
    };
    string_attr("faceRig:templateId", &rig.template_id)?;
    string_attr("faceRig:generator", &info.generator)?;
    string_attr("faceRig:generatorVersion", &info.version)?;
    string_attr("faceRig:blendshapeMethod", &rig.blendshape_method)?;
    root_prim
        .attribute_builder("faceRig:blendShapeOrder", "token[]")
        .custom(false)
        .build()?
        .set(Value::token_vec(rig.blendshape_names.iter().map(String::as_str)))?;

    if let Some(net) = net {
        author_dynamic_assets(&root_prim, rig, net)?;
    }

    author_skeleton(&stage, rig)?;
    author_materials(&stage, rig, net, options)?;
    for mesh in &rig.meshes {
        author_mesh(&stage, rig, mesh)?;
    }
    Ok(stage)
}

fn author_skeleton(stage: &usd::Stage, rig: &Rig) -> Result<(), BoxError> {
    let sk = &rig.skeleton;
    let skeleton = skel::Skeleton::define(stage, SKELETON)?;
    let joints: Vec<&str> = sk.joints.iter().map(|j| j.path.as_str()).collect();
    skeleton.joints_attr_builder().set(Value::token_vec(joints.iter().copied())).build()?;
    skeleton.joint_names_attr_builder().set(Value::token_vec(sk.joint_names())).build()?;
    skeleton.bind_transforms_attr_builder().set(Value::Matrix4dVec(sk.joints.iter().map(|j| m4(j.bind_world)).collect())).build()?;
    skeleton.rest_transforms_attr_builder().set(Value::Matrix4dVec(sk.joints.iter().map(|j| m4(j.rest_local)).collect())).build()?;
    skel::BindingAPI::apply(skeleton.prim())?.animation_source_rel_builder().set_targets([ANIMATION]).build()?;

    let a = &rig.animation;
    let anim = skel::Animation::define(stage, ANIMATION)?;
    anim.joints_attr_builder().set(Value::token_vec(joints.iter().copied())).build()?;
    anim.translations_attr_builder().set(Value::Vec3fVec(a.translations.iter().map(|&t| v3(t)).collect())).build()?;
    let one = gf::f16::from_f32(1.0);
    anim.scales_attr_builder().set(Value::Vec3hVec(vec![gf::vec3h(one, one, one); sk.joints.len()])).build()?;
    anim.blend_shapes_attr_builder().set(Value::token_vec(rig.blendshape_names.iter().map(String::as_str))).build()?;
    let mut weights = anim.create_blend_shape_weights_attr()?;
    let mut rotations = anim.create_rotations_attr()?;
    for (k, &t) in a.times.iter().enumerate() {
        let time = usd::TimeCode::new(t);
        weights = weights.set_at(Value::FloatVec(a.weights[k].clone()), time)?;
        rotations = rotations.set_at(Value::QuatfVec(a.rotations[k].iter().map(|&q| quat(q)).collect()), time)?;
    }
    Ok(())
}

fn author_materials(stage: &usd::Stage, rig: &Rig, net: Option<&skin::SkinNetwork>, options: &WriteOptions) -> Result<(), BoxError> {
    geom::Scope::define(stage, LOOKS)?;
    for m in &rig.materials {
        let material = author_material(stage, m)?;
        if let (Some(net), Some(dynamic)) = (net.filter(|n| n.material == m.name), &m.dynamic) {
            author_neutral_displacement(stage, &material, dynamic)?;
            author_dynamic_network(stage, rig, &material, net, options)?;
        }
    }
    Ok(())
}

fn author_material(stage: &usd::Stage, m: &Material) -> Result<shade::Material, BoxError> {
    let path = format!("{LOOKS}/{}", m.name);
    let material = shade::Material::define(stage, path.as_str())?;
    let surface = shade::Shader::define(stage, format!("{path}/PreviewSurface").as_str())?;
    surface.create_id_attr()?.set(Value::token("UsdPreviewSurface"))?;
    let st = || -> Result<shade::Output, BoxError> {
        let reader_path = format!("{path}/TexCoordReader");
        if let Some(reader) = shade::Shader::get(stage, reader_path.as_str())? {
            return Ok(reader.output("result"));
        }
        let reader = shade::Shader::define(stage, reader_path.as_str())?;
        reader.create_id_attr()?.set(Value::token("UsdPrimvarReader_float2"))?;
        reader.create_input("varname", "string")?.into_attribute().set(Value::String("st".into()))?;
        Ok(reader.create_output("result", "float2")?)
    };
    let texture = |name: &str, file: &str, color_space: &str| -> Result<shade::Shader, BoxError> {
        let st = st()?;
        let tex = shade::Shader::define(stage, format!("{path}/{name}").as_str())?;
        tex.create_id_attr()?.set(Value::token("UsdUVTexture"))?;
        tex.create_input("file", "asset")?.into_attribute().set(Value::AssetPath(sdf::AssetPath::new(format!("./{file}"))))?;
        tex.create_input("st", "float2")?.connect_to(&st)?;
        tex.create_input("sourceColorSpace", "token")?.into_attribute().set(Value::token(color_space))?;
        // Each UV tile is its own file: repeat maps u in [k, k+1] onto it.
        tex.create_input("wrapS", "token")?.into_attribute().set(Value::token("repeat"))?;
        tex.create_input("wrapT", "token")?.into_attribute().set(Value::token("repeat"))?;
        Ok(tex)
    };
    let mut diffuse_texture = None;
    match &m.diffuse {
        Diffuse::Color(c) => {
            surface.create_input("diffuseColor", "color3f")?.into_attribute().set(Value::Vec3f(v3(*c)))?;
        }
        Diffuse::Texture(file) => {
            let tex = texture("Albedo", file, "sRGB")?;
            let rgb = tex.create_output("rgb", "float3")?;
            surface.create_input("diffuseColor", "color3f")?.connect_to(&rgb)?;
            diffuse_texture = Some(file);
        }
    }
    let float = |name: &str, v: f32| -> Result<(), BoxError> {
        surface.create_input(name, "float")?.into_attribute().set(Value::Float(v))?;
        Ok(())
    };
    float("roughness", m.roughness)?;
    float("metallic", 0.0)?;
    float("ior", m.ior)?;
    match &m.opacity_map {
        Some(map) => {
            // The diffuse texture's alpha, or a mask of its own (raw data).
            let tex = match &diffuse_texture {
                Some(file) if **file == map.file && map.channel == "a" => {
                    shade::Shader::get(stage, format!("{path}/Albedo").as_str())?.ok_or("no Albedo texture")?
                }
                _ => texture("Opacity", &map.file, "raw")?,
            };
            let out = tex.create_output(map.channel, "float")?;
            surface.create_input("opacity", "float")?.connect_to(&out)?;
            if map.threshold > 0.0 {
                float("opacityThreshold", map.threshold)?;
            }
        }
        None if m.opacity < 1.0 => float("opacity", m.opacity)?,
        None => {}
    }
    if m.clearcoat > 0.0 {
        float("clearcoat", m.clearcoat)?;
        float("clearcoatRoughness", 0.05)?;
    }
    let out = surface.create_output("surface", "token")?;
    material.create_surface_output()?.connect_to(&out)?;
    Ok(material)
}

/// FaceRigAPI's dynamic-texture attributes on /FaceRig: the assets, the channel → shape
/// mapping of the influence textures, and the material that blends them, so a tool finds
/// the set without walking the shading network.
fn author_dynamic_assets(root: &usd::Prim, rig: &Rig, net: &skin::SkinNetwork) -> Result<(), BoxError> {
    let dynamic = rig
        .materials
        .iter()
        .find(|m| m.name == net.material)
        .and_then(|m| m.dynamic.as_ref())
        .ok_or("the dynamic skin material is missing")?;
    let assets = |files: Vec<&str>| Value::AssetPathVec(files.into_iter().map(|f| sdf::AssetPath::new(format!("./{f}"))).collect());
    let attr = |name: &str, type_name: &str, value: Value| -> Result<(), BoxError> {
        root.attribute_builder(name, type_name).custom(false).variability(sdf::Variability::Uniform).build()?.set(value)?;
        Ok(())
    };
    attr("faceRig:dynamicMaps", "token[]", Value::token_vec(dynamic.maps.iter().map(|m| m.kind.name())))?;
    attr("faceRig:neutralMaps", "asset[]", assets(dynamic.maps.iter().map(|m| m.neutral.as_str()).collect()))?;
    attr("faceRig:compressMaps", "asset[]", assets(dynamic.maps.iter().map(|m| m.compress.as_str()).collect()))?;
    attr("faceRig:stretchMaps", "asset[]", assets(dynamic.maps.iter().map(|m| m.stretch.as_str()).collect()))?;
    attr("faceRig:influenceMaps", "asset[]", assets(dynamic.influence.iter().map(|t| t.file.as_str()).collect()))?;
    let channels = dynamic.influence.iter().flat_map(|t| t.shapes.iter().map(|s| s.as_deref().unwrap_or("")));
    attr("faceRig:influenceShapes", "token[]", Value::token_vec(channels))?;
    root.relationship_builder("faceRig:dynamicMaterial")
        .custom(false)
        .set_targets([format!("{LOOKS}/{}", net.material)])
        .build()?;
    Ok(())
}

/// The neutral displacement on the UsdPreviewSurface terminal too, so a renderer without
/// MaterialX shows the same neutral surface as the MaterialX one at zero weights (the
/// specular intensity map has no UsdPreviewSurface counterpart: see docs/dynamic-material.md).
fn author_neutral_displacement(stage: &usd::Stage, material: &shade::Material, dynamic: &DynamicSkin) -> Result<(), BoxError> {
    let Some(map) = dynamic.maps.iter().find(|m| m.kind == SkinMap::Displacement) else { return Ok(()) };
    let path = material.prim().path().to_string();
    let reader_path = format!("{path}/TexCoordReader");
    let st = match shade::Shader::get(stage, reader_path.as_str())? {
        Some(reader) => reader.output("result"),
        None => {
            let reader = shade::Shader::define(stage, reader_path.as_str())?;
            reader.create_id_attr()?.set(Value::token("UsdPrimvarReader_float2"))?;
            reader.create_input("varname", "string")?.into_attribute().set(Value::String("st".into()))?;
            reader.create_output("result", "float2")?
        }
    };
    let tex = shade::Shader::define(stage, format!("{path}/Displacement").as_str())?;
    tex.create_id_attr()?.set(Value::token("UsdUVTexture"))?;
    tex.create_input("file", "asset")?.into_attribute().set(Value::AssetPath(sdf::AssetPath::new(format!("./{}", map.neutral))))?;
    tex.create_input("st", "float2")?.connect_to(&st)?;
    tex.create_input("sourceColorSpace", "token")?.into_attribute().set(Value::token("raw"))?;
    tex.create_input("wrapS", "token")?.into_attribute().set(Value::token("repeat"))?;
    tex.create_input("wrapT", "token")?.into_attribute().set(Value::token("repeat"))?;
    // Millimetres in the file, centimetres on the stage.
    let s = skin::DISPLACEMENT_SCALE;
    tex.create_input("scale", "float4")?.into_attribute().set(Value::Vec4f(gf::vec4f(s, s, s, s)))?;
    let r = tex.create_output("r", "float")?;
    let surface = shade::Shader::get(stage, format!("{path}/PreviewSurface").as_str())?.ok_or("no PreviewSurface")?;
    surface.create_input("displacement", "float")?.connect_to(&r)?;
    let out = surface.create_output("displacement", "token")?;
    material.create_displacement_output()?.connect_to(&out)?;
    Ok(())
}

/// The dynamic blend as inline MaterialX Shader prims (`info:id = "ND_…"`) under the
/// Material, behind `outputs:mtlx:surface` and `outputs:mtlx:displacement`: the Material's
/// `inputs:bs_*` feed the NodeGraph's, which feed the nodes. Inline, not a reference to
/// `skin.mtlx`, because usd-core has no usdMtlx file format and would drop the terminal.
fn author_dynamic_network(
    stage: &usd::Stage,
    rig: &Rig,
    material: &shade::Material,
    net: &skin::SkinNetwork,
    options: &WriteOptions,
) -> Result<(), BoxError> {
    let path = material.prim().path().to_string();
    let graph_path = format!("{path}/{}", skin::GRAPH);
    let graph = shade::NodeGraph::define(stage, graph_path.as_str())?;
    let mut interface = HashMap::new();
    for w in &net.weights {
        let name = skin::SkinNetwork::weight_input(w);
        let mut input = material.create_input(&name, "float")?.set(Value::Float(0.0))?;
        if options.animate_material_weights {
            let index = rig.blendshape_names.iter().position(|n| n == w).ok_or("weight of an unknown blendshape")?;
            for (k, &t) in rig.animation.times.iter().enumerate() {
                input = input.set_at(Value::Float(rig.animation.weights[k][index]), usd::TimeCode::new(t))?;
            }
        }
        let inner = graph.create_input(&name, "float")?.connect_to(&input)?;
        interface.insert(name, inner);
    }

    let mut outputs: HashMap<String, shade::Output> = HashMap::new();
    let mut graph_outputs: HashMap<&str, shade::Output> = HashMap::new();
    for n in &net.nodes {
        author_mx_node(stage, &graph_path, n, &mut outputs, &interface, &graph_outputs)?;
    }
    for o in &net.outputs {
        let inner = outputs.get(&o.node).ok_or_else(|| format!("graph output {} of a missing node", o.name))?;
        graph_outputs.insert(o.name, graph.create_output(o.name, o.ty.usd())?.connect_to(inner)?);
    }
    let mut terminals = HashMap::new();
    for s in &net.shaders {
        terminals.insert(s.name.as_str(), author_mx_node(stage, &path, s, &mut outputs, &interface, &graph_outputs)?);
    }
    material.create_surface_output_for("mtlx")?.connect_to(&terminals[skin::SURFACE])?;
    material.create_displacement_output_for("mtlx")?.connect_to(&terminals[skin::DISPLACEMENT])?;
    Ok(())
}

/// One MaterialX node as a Shader prim under `parent`; its `out` goes into `outputs`.
fn author_mx_node(
    stage: &usd::Stage,
    parent: &str,
    n: &skin::Node,
    outputs: &mut HashMap<String, shade::Output>,
    interface: &HashMap<String, shade::Input>,
    graph_outputs: &HashMap<&str, shade::Output>,
) -> Result<shade::Output, BoxError> {
    use skin::{MxValue, Source};
    let shader = shade::Shader::define(stage, format!("{parent}/{}", n.name).as_str())?;
    shader.create_id_attr()?.set(Value::token(n.nodedef.as_str()))?;
    for i in &n.inputs {
        let input = shader.create_input(i.name, i.ty.usd())?;
        // Inside the graph a node reads earlier nodes' `out` or the graph's weight
        // inputs; outside it (the shaders) the graph's outputs.
        let source = match &i.source {
            Source::Value(MxValue::Float(v)) => {
                input.set(Value::Float(*v))?;
                continue;
            }
            Source::Value(MxValue::Integer(v)) => {
                input.set(Value::Int(*v))?;
                continue;
            }
            Source::Value(MxValue::Vector2(v)) => {
                input.set(Value::Vec2f(gf::vec2f(v[0], v[1])))?;
                continue;
            }
            Source::Value(MxValue::Vector4(v)) => {
                input.set(Value::Vec4f(gf::vec4f(v[0], v[1], v[2], v[3])))?;
                continue;
            }
            Source::Value(MxValue::File { path, colorspace }) => {
                let file = Value::AssetPath(sdf::AssetPath::new(format!("./{path}")));
                input.into_attribute().set(file)?.set_color_space(*colorspace)?;
                continue;
            }
            Source::Node(src) => outputs.get(src).map(|o| o.target_path().clone()),
            Source::Interface(w) => interface.get(w).map(|i| i.target_path().clone()),
            Source::GraphOutput(o) => graph_outputs.get(o.as_str()).map(|o| o.target_path().clone()),
        };
        let source = source.ok_or_else(|| format!("{}.{}: {:?} is not defined yet", n.name, i.name, i.source))?;
        input.set_connections([source])?;
    }
    let out = shader.create_output("out", n.ty.usd())?;
    outputs.insert(n.name.clone(), out.clone());
    Ok(out)
}

fn author_mesh(stage: &usd::Stage, rig: &Rig, m: &RigMesh) -> Result<(), BoxError> {
    let path = format!("{ROOT}/{}", m.name);
    let mesh = geom::Mesh::define(stage, path.as_str())?;
    let (lo, hi) = bounds(&m.points);
    mesh.points_attr_builder().set(Value::Vec3fVec(vec3fs(&m.points))).build()?;
    mesh.extent_attr_builder().set(Value::Vec3fVec(vec![v3(lo), v3(hi)])).build()?;
    mesh.face_vertex_counts_attr_builder().set(Value::IntVec(ints(&m.face_vertex_counts))).build()?;
    mesh.face_vertex_indices_attr_builder().set(Value::IntVec(ints(&m.face_vertex_indices))).build()?;
    // Deforming skin: no authored normals (they would go stale under blendshapes);
    // renderers compute smooth normals from the deformed points.
    mesh.subdivision_scheme_attr_builder().set(Value::token("none")).build()?;
    if m.double_sided {
        mesh.double_sided_attr_builder().set(Value::Bool(true)).build()?;
    }
    let primvars = geom::PrimvarsAPI::from_prim_unchecked(mesh.prim().clone());
    primvars
        .primvar_builder("st", "texCoord2f[]")
        .interpolation(Interpolation::FaceVarying)
        .set(Value::Vec2fVec(bytemuck::cast_slice(&m.uvs).to_vec()))
        .indices(ints(&m.uv_indices))
        .build()?;

    // Rigid binding to one joint, plus the mesh's blendshapes.
    let binding = skel::BindingAPI::apply(mesh.prim())?;
    binding.skeleton_rel_builder().set_targets([SKELETON]).build()?;
    primvars
        .primvar_builder("skel:jointIndices", "int[]")
        .interpolation(Interpolation::Constant)
        .element_size(1)
        .set(Value::IntVec(vec![m.joint as i32]))
        .build()?;
    primvars
        .primvar_builder("skel:jointWeights", "float[]")
        .interpolation(Interpolation::Constant)
        .element_size(1)
        .set(Value::FloatVec(vec![1.0]))
        .build()?;
    binding.geom_bind_transform_attr_builder().set(Value::Matrix4d(gf::Matrix4d::IDENTITY)).build()?;
    if !m.shapes.is_empty() {
        let names: Vec<&str> = m.shapes.iter().map(|s| rig.blendshape_names[s.blendshape].as_str()).collect();
        binding.blend_shapes_attr_builder().set(Value::token_vec(names.iter().copied())).build()?;
        let targets: Vec<String> = names.iter().map(|n| format!("{path}/{n}")).collect();
        binding.blend_shape_targets_rel_builder().set_targets(targets.iter().map(String::as_str)).build()?;
    }

    // Materials: a direct binding, or materialBind subsets.
    if let Some(material) = &m.material {
        shade::MaterialBindingAPI::apply(mesh.prim())?.bind(format!("{LOOKS}/{material}").as_str())?;
    }
    if !m.subsets.is_empty() {
        mesh.prim()
            .attribute_builder("subsetFamily:materialBind:familyType", "token")
            .custom(false)
            .variability(sdf::Variability::Uniform)
            .build()?
            .set(Value::token("nonOverlapping"))?;
    }

    for s in &m.shapes {
        let name = &rig.blendshape_names[s.blendshape];
        let shape = skel::BlendShape::define(stage, format!("{path}/{name}").as_str())?;
        shape.offsets_attr_builder().set(Value::Vec3fVec(vec3fs(&s.offsets))).build()?;
        shape.point_indices_attr_builder().set(Value::IntVec(ints(&s.point_indices))).build()?;
    }
    for sub in &m.subsets {
        let subset = geom::Subset::define(stage, format!("{path}/{}", sub.name).as_str())?;
        subset.element_type_attr_builder().set(Value::token("face")).build()?;
        subset.family_name_attr_builder().set(Value::token("materialBind")).build()?;
        subset.indices_attr_builder().set(Value::IntVec(ints(&sub.faces))).build()?;
        shade::MaterialBindingAPI::apply(subset.prim())?.bind(format!("{LOOKS}/{}", sub.material).as_str())?;
    }
    Ok(())
}

/// The same bits as `i as i32` for each, copied in bulk.
fn ints(v: &[u32]) -> Vec<i32> {
    bytemuck::cast_slice(v).to_vec()
}

/// glam's `Vec3` and `gf::Vec3f` are both three `f32`s (`repr(C)`): one copy of the
/// bytes rather than a conversion per point (the rig's blendshapes alone have 592,926).
fn vec3fs(v: &[Vec3]) -> Vec<gf::Vec3f> {
    bytemuck::cast_slice(v).to_vec()
}

fn v3(v: Vec3) -> gf::Vec3f {
    gf::vec3f(v.x, v.y, v.z)
}

fn quat(q: Quat) -> gf::Quatf {
    gf::quatf(q.w, q.x, q.y, q.z)
}

/// glam is column-major with column vectors, USD row-major with row vectors: the
/// same 16 numbers in the same order.
fn m4(m: Mat4) -> gf::Matrix4d {
    gf::Matrix4d(m.to_cols_array().map(|x| x as f64))
}

fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), &p| (lo.min(p), hi.max(p)))
}
