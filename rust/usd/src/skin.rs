//! The dynamic (wrinkle) skin network, as plain data, and its MaterialX document.
//!
//! docs/design.md#runtime-blend: `T = T_N + Σ_i α_i [Ic_i (T_C − T_N) + Is_i (T_S − T_N)]`
//! for albedo, specular and displacement. [`skin_network`] turns a [`DynamicSkin`] into one
//! list of MaterialX nodes; the USD writer (inline `ND_*` Shader prims under the Skin
//! Material) and [`mtlx_document`] (`skin.mtlx`) both print that list, so the two cannot
//! drift apart.
//!
//! The sum is factored (docs/dynamic-material.md): the weights never touch the maps
//! directly. Per packed influence texture `k` (R, G = compress, stretch of shape `a`;
//! B, A = those of shape `b`):
//!
//! ```text
//! acc = Σ_k infl_k ⊙ (α_a, α_a, α_b, α_b)          (vector4)
//! c   = acc · (1, 0, 1, 0)   s = acc · (0, 1, 0, 1)  (compress and stretch weight per texel)
//! T   = T_N + c (T_C − T_N) + s (T_S − T_N)          (per map)
//! ```
//!
//! which is the formula exactly (`Σ_i α_i Ic_i = c`). Each weight enters through one
//! `convert` node (`α → (α, α)`, named `weight_<shape>`), its only consumer, so shader
//! generators make exactly one uniform per weight, `weight_<shape>_in` (a weight read by two
//! node inputs becomes two uniforms). That is 1 node per shape and 4 per influence texture
//! (3.6 per shape with two shapes per texture) plus 29 (see [`node_count`]), where writing
//! the blend term by term costs 8 per shape.

use facerig_core::rig::{DynamicMap, DynamicSkin, InfluenceTexture, Material, Rig, SkinMap};
use std::collections::BTreeSet;
use std::fmt::Write as _;

/// The node graph holding the blend; its interface inputs are the weights.
pub const GRAPH: &str = "NG_skin_dynamic";
/// The standard_surface fed by the graph.
pub const SURFACE: &str = "SR_skin";
/// The displacement shader fed by the graph.
pub const DISPLACEMENT: &str = "DS_skin";
/// Prefix of the weight inputs: `bs_<blendshape name>`.
pub const WEIGHT_PREFIX: &str = "bs_";
/// Displacement maps are in millimetres, the stage in centimetres (docs/design.md#units).
pub const DISPLACEMENT_SCALE: f32 = 0.1;
/// The MaterialX version the document declares (the pip wheel and Blender's are 1.39.x).
pub const MTLX_VERSION: &str = "1.39";

/// The MaterialX types the network uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MxType {
    Float,
    Color3,
    Vector2,
    Vector4,
    Integer,
    Filename,
    SurfaceShader,
    DisplacementShader,
    Material,
}

impl MxType {
    pub fn mtlx(self) -> &'static str {
        match self {
            MxType::Float => "float",
            MxType::Color3 => "color3",
            MxType::Vector2 => "vector2",
            MxType::Vector4 => "vector4",
            MxType::Integer => "integer",
            MxType::Filename => "filename",
            MxType::SurfaceShader => "surfaceshader",
            MxType::DisplacementShader => "displacementshader",
            MxType::Material => "material",
        }
    }

    /// The Sdf value type usdMtlx uses for it (shader outputs are tokens).
    pub fn usd(self) -> &'static str {
        match self {
            MxType::Float => "float",
            MxType::Color3 => "color3f",
            MxType::Vector2 => "float2",
            MxType::Vector4 => "float4",
            MxType::Integer => "int",
            MxType::Filename => "asset",
            MxType::SurfaceShader | MxType::DisplacementShader | MxType::Material => "token",
        }
    }
}

/// A constant input value.
#[derive(Clone, Debug, PartialEq)]
pub enum MxValue {
    Float(f32),
    Vector2([f32; 2]),
    Vector4([f32; 4]),
    Integer(i32),
    /// A texture file relative to the rig folder, and the colour space of its values:
    /// `srgb_texture` for albedo, `lin_rec709` (the document's working space, so no
    /// transform: raw data) for the others.
    File { path: String, colorspace: &'static str },
}

/// Where an input gets its value.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    Value(MxValue),
    /// The `out` output of a node of the same graph.
    Node(String),
    /// An interface input of the graph (a weight, `bs_<shape>`).
    Interface(String),
    /// An output of the graph (for the shaders outside it).
    GraphOutput(String),
}

#[derive(Clone, Debug, PartialEq)]
pub struct NodeInput {
    pub name: &'static str,
    pub ty: MxType,
    pub source: Source,
}

/// One MaterialX node: `category` (`image`, `add`, …), its nodedef and its single `out`.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub name: String,
    pub category: &'static str,
    pub nodedef: String,
    pub ty: MxType,
    pub inputs: Vec<NodeInput>,
}

/// A graph output: the `out` of `node`.
#[derive(Clone, Debug, PartialEq)]
pub struct GraphOutput {
    pub name: &'static str,
    pub ty: MxType,
    pub node: String,
}

/// The whole dynamic skin network.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinNetwork {
    /// The material (`Skin`).
    pub material: String,
    /// Blendshape names with a weight input, in influence-texture order.
    pub weights: Vec<String>,
    /// The blend, inside [`GRAPH`], in dependency order.
    pub nodes: Vec<Node>,
    /// `albedo` (color3), `specular` and `displacement` (float, mm).
    pub outputs: Vec<GraphOutput>,
    /// [`SURFACE`] and [`DISPLACEMENT`], outside the graph, fed by its outputs.
    pub shaders: Vec<Node>,
}

impl SkinNetwork {
    /// The weight input of a blendshape.
    pub fn weight_input(shape: &str) -> String {
        format!("{WEIGHT_PREFIX}{shape}")
    }

    /// Number of image nodes (texture samplers): 9 maps + the influence textures.
    pub fn sampler_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.category == "image").count()
    }
}

/// Builds the network of a dynamic skin material, checking what it names: all three maps
/// once each, at least one influence texture, known blendshapes named once, names that
/// are valid USD and MaterialX identifiers.
pub fn skin_network(blendshapes: &[String], material: &Material, dynamic: &DynamicSkin) -> Result<SkinNetwork, String> {
    check_identifier(&material.name)?;
    let kinds: Vec<SkinMap> = dynamic.maps.iter().map(|m| m.kind).collect();
    if kinds != SkinMap::ALL {
        return Err(format!("the dynamic maps must be albedo, specular, displacement in that order, not {kinds:?}"));
    }
    if dynamic.influence.is_empty() {
        return Err("the dynamic skin has no influence texture".into());
    }
    let known: BTreeSet<&str> = blendshapes.iter().map(String::as_str).collect();
    let mut weights = Vec::new();
    for tex in &dynamic.influence {
        check_file(&tex.file)?;
        if tex.shapes.iter().all(Option::is_none) {
            return Err(format!("influence texture {} names no blendshape", tex.file));
        }
        for s in tex.shapes.iter().flatten() {
            if !known.contains(s.as_str()) {
                return Err(format!("influence texture {} names {s:?}, which is not a blendshape of the rig", tex.file));
            }
            // A shape may drive more than one channel pair (an ARKit-named rig's merged
            // shape drives the influence of both its ICT halves): one weight all the same.
            if weights.contains(s) {
                continue;
            }
            check_identifier(&SkinNetwork::weight_input(s))?;
            weights.push(s.clone());
        }
    }
    for m in &dynamic.maps {
        for f in [&m.neutral, &m.compress, &m.stretch] {
            check_file(f)?;
        }
    }

    let mut nodes = Vec::new();
    let node = |name: String, category: &'static str, nodedef: String, ty: MxType, inputs: Vec<NodeInput>| Node {
        name,
        category,
        nodedef,
        ty,
        inputs,
    };
    let input = |name: &'static str, ty: MxType, source: Source| NodeInput { name, ty, source };
    let from = |n: &str| Source::Node(n.to_owned());
    use MxType::*;

    // One explicit texture coordinate for every image: MaterialX's UV0, which USD renderers
    // map to the primary UV set (`st`, usdMtlx's default primary UV name).
    nodes.push(node("texcoord".into(), "texcoord", "ND_texcoord_vector2".into(), Vector2, vec![input(
        "index",
        Integer,
        Source::Value(MxValue::Integer(0)),
    )]));
    let image = |name: String, ty: MxType, file: &str, colorspace: &'static str| {
        let nodedef = format!("ND_image_{}", ty.mtlx());
        node(name, "image", nodedef, ty, vec![
            input("file", Filename, Source::Value(MxValue::File { path: file.to_owned(), colorspace })),
            input("texcoord", Vector2, from("texcoord")),
        ])
    };

    // acc = Σ_k infl_k ⊙ (α_a, α_a, α_b, α_b)
    let mut acc: Option<String> = None;
    let mut weight_nodes = BTreeSet::new();
    for (k, tex) in dynamic.influence.iter().enumerate() {
        let infl = format!("influence_{k:02}");
        nodes.push(image(infl.clone(), Vector4, &tex.file, RAW));
        let mut pair = |slot: usize| match &tex.shapes[slot] {
            Some(s) => {
                let name = weight_node(s);
                if weight_nodes.insert(name.clone()) {
                    nodes.push(node(name.clone(), "convert", "ND_convert_float_vector2".into(), Vector2, vec![input(
                        "in",
                        Float,
                        Source::Interface(SkinNetwork::weight_input(s)),
                    )]));
                }
                Source::Node(name)
            }
            None => Source::Value(MxValue::Vector2([0.0, 0.0])),
        };
        let (rg, ba) = (pair(0), pair(1));
        let w = format!("weights_{k:02}");
        nodes.push(node(w.clone(), "combine2", "ND_combine2_vector4VV".into(), Vector4, vec![
            input("in1", Vector2, rg),
            input("in2", Vector2, ba),
        ]));
        let weighted = format!("weighted_{k:02}");
        nodes.push(node(weighted.clone(), "multiply", "ND_multiply_vector4".into(), Vector4, vec![
            input("in1", Vector4, from(&infl)),
            input("in2", Vector4, from(&w)),
        ]));
        acc = Some(match acc {
            None => weighted,
            Some(prev) => {
                let sum = format!("acc_{k:02}");
                nodes.push(node(sum.clone(), "add", "ND_add_vector4".into(), Vector4, vec![
                    input("in1", Vector4, from(&prev)),
                    input("in2", Vector4, from(&weighted)),
                ]));
                sum
            }
        });
    }
    let acc = acc.expect("at least one influence texture");
    for (name, mask) in [("compress_weight", [1.0, 0.0, 1.0, 0.0]), ("stretch_weight", [0.0, 1.0, 0.0, 1.0])] {
        nodes.push(node(name.into(), "dotproduct", "ND_dotproduct_vector4".into(), Float, vec![
            input("in1", Vector4, from(&acc)),
            input("in2", Vector4, Source::Value(MxValue::Vector4(mask))),
        ]));
    }

    // T = T_N + c (T_C − T_N) + s (T_S − T_N), per map.
    let mut outputs = Vec::new();
    for m in &dynamic.maps {
        let (ty, colorspace, scale_def, output) = match m.kind {
            SkinMap::Albedo => (Color3, SRGB, "ND_multiply_color3FA", "albedo"),
            SkinMap::Specular => (Float, RAW, "ND_multiply_float", "specular"),
            SkinMap::Displacement => (Float, RAW, "ND_multiply_float", "displacement"),
        };
        let t = ty.mtlx();
        let n = m.kind.name();
        let [tn, tc, ts] = ["neutral", "compress", "stretch"].map(|r| format!("{n}_{r}"));
        nodes.push(image(tn.clone(), ty, &m.neutral, colorspace));
        nodes.push(image(tc.clone(), ty, &m.compress, colorspace));
        nodes.push(image(ts.clone(), ty, &m.stretch, colorspace));
        let mut term = |which: &str, tx: &str, weight: &str| -> String {
            let delta = format!("{n}_{which}_delta");
            nodes.push(node(delta.clone(), "subtract", format!("ND_subtract_{t}"), ty, vec![
                input("in1", ty, from(tx)),
                input("in2", ty, from(&tn)),
            ]));
            let scaled = format!("{n}_{which}_term");
            nodes.push(node(scaled.clone(), "multiply", scale_def.into(), ty, vec![
                input("in1", ty, from(&delta)),
                input("in2", Float, from(weight)),
            ]));
            scaled
        };
        let c = term("compress", &tc, "compress_weight");
        let s = term("stretch", &ts, "stretch_weight");
        let partial = format!("{n}_partial");
        nodes.push(node(partial.clone(), "add", format!("ND_add_{t}"), ty, vec![
            input("in1", ty, from(&tn)),
            input("in2", ty, from(&c)),
        ]));
        let out = format!("{n}_dynamic");
        nodes.push(node(out.clone(), "add", format!("ND_add_{t}"), ty, vec![
            input("in1", ty, from(&partial)),
            input("in2", ty, from(&s)),
        ]));
        outputs.push(GraphOutput { name: output, ty, node: out });
    }

    let graph = |o: &str| Source::GraphOutput(o.to_owned());
    let value = |v: f32| Source::Value(MxValue::Float(v));
    let mut surface = vec![
        input("base", Float, value(1.0)),
        input("base_color", Color3, graph("albedo")),
        // The map is the specular intensity the paper's captures measure: standard_surface's
        // specular weight (its F0 stays the one of specular_IOR).
        input("specular", Float, graph("specular")),
        input("specular_roughness", Float, value(material.roughness)),
        input("specular_IOR", Float, value(material.ior)),
    ];
    if material.clearcoat > 0.0 {
        surface.push(input("coat", Float, value(material.clearcoat)));
    }
    if material.opacity < 1.0 {
        return Err(format!("material {}: a dynamic skin must be opaque", material.name));
    }
    let shaders = vec![
        node(SURFACE.into(), "standard_surface", "ND_standard_surface_surfaceshader".into(), SurfaceShader, surface),
        node(DISPLACEMENT.into(), "displacement", "ND_displacement_float".into(), DisplacementShader, vec![
            input("displacement", Float, graph("displacement")),
            input("scale", Float, value(DISPLACEMENT_SCALE)),
        ]),
    ];
    Ok(SkinNetwork { material: material.name.clone(), weights, nodes, outputs, shaders })
}

/// Nodes of the network for `shapes` weights in `textures` influence textures: a convert
/// per weight; per texture an image, a combine2 of the weights, a multiply and (from the
/// second on) an add; one texcoord, two dot products, and 9 per map (3 images, 2 subtract,
/// 2 multiply, 2 add).
pub fn node_count(shapes: usize, textures: usize) -> usize {
    shapes + 1 + 4 * textures - 1 + 2 + 9 * SkinMap::ALL.len()
}

/// The node that takes a blendshape's weight into the graph (see the module docs).
pub fn weight_node(shape: &str) -> String {
    format!("weight_{shape}")
}

/// The dynamic skin in the rig folder's file layout (docs/design.md#rig-output):
/// `textures/<map>.1001.<ext>`, `textures/<map>_compress.1001.<ext>`,
/// `textures/<map>_stretch.1001.<ext>` (albedo PNG, specular and displacement EXR) and
/// `textures/influence_NN.1001.png`, two of `shapes` per influence texture in order.
pub fn standard_dynamic_skin(shapes: &[String]) -> DynamicSkin {
    let maps = SkinMap::ALL
        .iter()
        .map(|&kind| {
            let ext = if kind == SkinMap::Albedo { "png" } else { "exr" };
            let file = |suffix: &str| format!("textures/{}{suffix}.1001.{ext}", kind.name());
            DynamicMap { kind, neutral: file(""), compress: file("_compress"), stretch: file("_stretch") }
        })
        .collect();
    let influence = shapes
        .chunks(2)
        .enumerate()
        .map(|(k, pair)| InfluenceTexture {
            file: format!("textures/influence_{k:02}.1001.png"),
            shapes: [pair.first().cloned(), pair.get(1).cloned()],
        })
        .collect();
    DynamicSkin { maps, influence }
}

/// Colour spaces of image files (MaterialX names).
pub const SRGB: &str = "srgb_texture";
pub const RAW: &str = "lin_rec709";

/// The network of the rig's dynamic skin material, if it has one.
pub fn rig_skin_network(rig: &Rig) -> Result<Option<SkinNetwork>, String> {
    let mut found = None;
    for m in &rig.materials {
        if let Some(d) = &m.dynamic {
            if found.is_some() {
                return Err(format!("material {}: only one material may carry the dynamic skin", m.name));
            }
            found = Some(skin_network(&rig.blendshape_names, m, d).map_err(|e| format!("material {}: {e}", m.name))?);
        }
    }
    Ok(found)
}

fn check_identifier(name: &str) -> Result<(), String> {
    let mut chars = name.chars();
    let ok = chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_') && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
    if ok {
        Ok(())
    } else {
        Err(format!("{name:?} is not a valid USD/MaterialX name"))
    }
}

/// A relative path inside the rig folder, as the writer references it.
fn check_file(f: &str) -> Result<(), String> {
    let bad = f.is_empty()
        || f.starts_with('/')
        || f.contains('\\')
        || f.split('/').any(|c| c == ".." || c.is_empty())
        || f.contains(['"', '<', '>', '&', '@']);
    if bad {
        Err(format!("{f:?} is not a plain relative texture path"))
    } else {
        Ok(())
    }
}

fn fmt_float(v: f32) -> String {
    // Rust's shortest round-trip form, never in exponent notation for these values.
    let s = format!("{v}");
    if s.contains('.') || s.contains('e') {
        s
    } else {
        format!("{s}.0")
    }
}

/// MaterialX's text form of a value.
pub fn mtlx_value(v: &MxValue) -> String {
    match v {
        MxValue::Float(x) => fmt_float(*x),
        MxValue::Vector2(a) => a.iter().map(|&x| fmt_float(x)).collect::<Vec<_>>().join(", "),
        MxValue::Vector4(a) => a.iter().map(|&x| fmt_float(x)).collect::<Vec<_>>().join(", "),
        MxValue::Integer(i) => i.to_string(),
        MxValue::File { path, .. } => path.clone(),
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('"', "&quot;").replace('<', "&lt;").replace('>', "&gt;")
}

fn write_node(out: &mut String, n: &Node, indent: &str) {
    let _ = writeln!(
        out,
        "{indent}<{} name=\"{}\" type=\"{}\" nodedef=\"{}\">",
        n.category,
        n.name,
        n.ty.mtlx(),
        n.nodedef
    );
    for i in &n.inputs {
        let head = format!("{indent}  <input name=\"{}\" type=\"{}\"", i.name, i.ty.mtlx());
        let tail = match &i.source {
            Source::Value(v @ MxValue::File { colorspace, .. }) => {
                format!("value=\"{}\" colorspace=\"{colorspace}\"", xml_escape(&mtlx_value(v)))
            }
            Source::Value(v) => format!("value=\"{}\"", mtlx_value(v)),
            Source::Node(src) => format!("nodename=\"{src}\""),
            Source::Interface(w) => format!("interfacename=\"{w}\""),
            Source::GraphOutput(o) => format!("nodegraph=\"{GRAPH}\" output=\"{o}\""),
        };
        let _ = writeln!(out, "{head} {tail} />");
    }
    let _ = writeln!(out, "{indent}</{}>", n.category);
}

/// The network as a MaterialX 1.39 document: the graph (weights as interface inputs,
/// default 0), the two shaders and a `surfacematerial` named after the material. File
/// names are relative to the document, which sits in the rig folder.
pub fn mtlx_document(net: &SkinNetwork) -> String {
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n");
    let _ = writeln!(
        out,
        "<!-- facerig-usd: the dynamic skin blend T = T_N + sum_i bs_i [Ic_i (T_C - T_N) + Is_i (T_S - T_N)] \
         (docs/dynamic-material.md); the same network as {} in the rig's USD. -->",
        net.material
    );
    let _ = writeln!(out, "<materialx version=\"{MTLX_VERSION}\" colorspace=\"lin_rec709\">");
    let _ = writeln!(out, "  <nodegraph name=\"{GRAPH}\">");
    for w in &net.weights {
        let _ = writeln!(out, "    <input name=\"{}\" type=\"float\" value=\"0.0\" />", SkinNetwork::weight_input(w));
    }
    for n in &net.nodes {
        write_node(&mut out, n, "    ");
    }
    for o in &net.outputs {
        let _ = writeln!(out, "    <output name=\"{}\" type=\"{}\" nodename=\"{}\" />", o.name, o.ty.mtlx(), o.node);
    }
    out.push_str("  </nodegraph>\n");
    for s in &net.shaders {
        write_node(&mut out, s, "  ");
    }
    let _ = writeln!(out, "  <surfacematerial name=\"{}\" type=\"material\" nodedef=\"ND_surfacematerial\">", net.material);
    let _ = writeln!(out, "    <input name=\"surfaceshader\" type=\"surfaceshader\" nodename=\"{SURFACE}\" />");
    let _ = writeln!(out, "    <input name=\"displacementshader\" type=\"displacementshader\" nodename=\"{DISPLACEMENT}\" />");
    out.push_str("  </surfacematerial>\n");
    out.push_str("</materialx>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use facerig_core::rig::Diffuse;
    use std::collections::HashMap;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("shape{i}")).collect()
    }

    fn material(dynamic: DynamicSkin) -> Material {
        Material {
            name: "Skin".into(),
            diffuse: Diffuse::Texture("textures/albedo.1001.png".into()),
            roughness: 0.5,
            opacity: 1.0,
            opacity_map: None,
            clearcoat: 0.0,
            ior: 1.4,
            dynamic: Some(dynamic),
        }
    }

    fn network(shapes: usize) -> SkinNetwork {
        let all = names(shapes);
        let m = material(standard_dynamic_skin(&all));
        skin_network(&all, &m, m.dynamic.as_ref().unwrap()).unwrap()
    }

    #[test]
    fn node_and_sampler_counts() {
        for (shapes, textures) in [(1, 1), (2, 1), (3, 2), (55, 28)] {
            let net = network(shapes);
            assert_eq!(net.nodes.len(), node_count(shapes, textures), "{shapes} shapes");
            assert_eq!(net.weights.len(), shapes);
            assert_eq!(net.sampler_count(), 9 + textures);
            assert_eq!(net.shaders.len(), 2);
        }
        // 55 shapes: 196 nodes, ~3.6 per shape (the term-by-term blend would be 8 per shape).
        assert_eq!(node_count(55, 28), 196);
    }

    #[test]
    fn every_connection_resolves_with_its_type() {
        let net = network(5); // an odd count: the last texture has an empty BA pair
        let mut defined: HashMap<&str, MxType> = HashMap::new();
        let weights: Vec<String> = net.weights.iter().map(|w| SkinNetwork::weight_input(w)).collect();
        for n in &net.nodes {
            assert!(n.nodedef.starts_with(&format!("ND_{}_", n.category)), "{}", n.nodedef);
            for i in &n.inputs {
                match &i.source {
                    Source::Node(src) => assert_eq!(defined.get(src.as_str()), Some(&i.ty), "{}.{} ← {src}", n.name, i.name),
                    Source::Interface(w) => assert!(weights.contains(w) && i.ty == MxType::Float, "{w}"),
                    Source::GraphOutput(o) => panic!("graph output {o} used inside the graph"),
                    Source::Value(_) => {}
                }
            }
            assert!(defined.insert(&n.name, n.ty).is_none(), "{} defined twice", n.name);
        }
        let outputs: HashMap<&str, MxType> = net.outputs.iter().map(|o| (o.name, o.ty)).collect();
        for o in &net.outputs {
            assert_eq!(defined.get(o.node.as_str()), Some(&o.ty));
        }
        for s in &net.shaders {
            for i in &s.inputs {
                match &i.source {
                    Source::GraphOutput(o) => assert_eq!(outputs.get(o.as_str()), Some(&i.ty)),
                    Source::Value(_) => {}
                    other => panic!("{}: unexpected source {other:?}", s.name),
                }
            }
        }
        // Every weight is read exactly once (so one uniform per weight), and every node but
        // the graph's outputs feeds another node.
        let mut uses: HashMap<String, usize> = HashMap::new();
        for i in net.nodes.iter().flat_map(|n| &n.inputs) {
            match &i.source {
                Source::Node(s) | Source::Interface(s) => *uses.entry(s.clone()).or_default() += 1,
                _ => {}
            }
        }
        for w in &weights {
            assert_eq!(uses.get(w), Some(&1), "{w}");
        }
        for n in &net.nodes {
            assert!(uses.contains_key(&n.name) || net.outputs.iter().any(|o| o.node == n.name), "{} is unused", n.name);
        }
    }

    /// Texel value per file, channel count from the map kind.
    fn texel(file: &str, ty: MxType) -> Vec<f64> {
        let h = file.bytes().fold(17u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
        let n = match ty {
            MxType::Float => 1,
            MxType::Color3 => 3,
            _ => 4,
        };
        (0..n).map(|c| ((h >> (c * 7)) % 1000) as f64 / 1000.0).collect()
    }

    /// Evaluates the network on one texel the way MaterialX defines the nodes.
    fn evaluate(net: &SkinNetwork, alpha: &HashMap<String, f64>) -> HashMap<&'static str, Vec<f64>> {
        let mut v: HashMap<String, Vec<f64>> = HashMap::new();
        for n in &net.nodes {
            let get = |name: &str| -> Vec<f64> {
                let i = n.inputs.iter().find(|i| i.name == name).unwrap();
                match &i.source {
                    Source::Node(s) => v[s].clone(),
                    Source::Interface(w) => vec![alpha[w.strip_prefix(WEIGHT_PREFIX).unwrap()]],
                    Source::Value(MxValue::Float(x)) => vec![*x as f64],
                    Source::Value(MxValue::Vector2(x)) => x.iter().map(|&c| c as f64).collect(),
                    Source::Value(MxValue::Vector4(x)) => x.iter().map(|&c| c as f64).collect(),
                    Source::Value(MxValue::Integer(x)) => vec![*x as f64],
                    Source::Value(MxValue::File { path, .. }) => texel(path, n.ty),
                    Source::GraphOutput(_) => unreachable!(),
                }
            };
            let zip = |f: fn(f64, f64) -> f64| {
                let (a, b) = (get("in1"), get("in2"));
                let b = if b.len() == 1 { vec![b[0]; a.len()] } else { b };
                a.iter().zip(&b).map(|(x, y)| f(*x, *y)).collect::<Vec<f64>>()
            };
            let out = match n.category {
                "texcoord" => vec![0.5, 0.5],
                "image" => get("file"),
                "convert" => vec![get("in")[0]; 2], // float → vector2 replicates
                "combine2" => [get("in1"), get("in2")].concat(),
                "multiply" => zip(|a, b| a * b),
                "add" => zip(|a, b| a + b),
                "subtract" => zip(|a, b| a - b),
                "dotproduct" => vec![zip(|a, b| a * b).iter().sum()],
                c => panic!("no evaluator for {c}"),
            };
            v.insert(n.name.clone(), out);
        }
        net.outputs.iter().map(|o| (o.name, v[&o.node].clone())).collect()
    }

    #[test]
    fn the_graph_computes_the_runtime_blend() {
        let all = names(5);
        let m = material(standard_dynamic_skin(&all));
        let d = m.dynamic.as_ref().unwrap();
        let net = skin_network(&all, &m, d).unwrap();
        let alpha: HashMap<String, f64> = all.iter().enumerate().map(|(i, n)| (n.clone(), 0.1 + 0.17 * i as f64)).collect();
        let got = evaluate(&net, &alpha);
        for map in &d.maps {
            let ty = if map.kind == SkinMap::Albedo { MxType::Color3 } else { MxType::Float };
            let (tn, tc, ts) = (texel(&map.neutral, ty), texel(&map.compress, ty), texel(&map.stretch, ty));
            // T = T_N + Σ_i α_i [Ic_i (T_C − T_N) + Is_i (T_S − T_N)], term by term.
            let mut want = tn.clone();
            for tex in &d.influence {
                let infl = texel(&tex.file, MxType::Vector4);
                for (slot, shape) in tex.shapes.iter().enumerate() {
                    let Some(shape) = shape else { continue };
                    let (ic, is) = (infl[2 * slot], infl[2 * slot + 1]);
                    for c in 0..want.len() {
                        want[c] += alpha[shape] * (ic * (tc[c] - tn[c]) + is * (ts[c] - tn[c]));
                    }
                }
            }
            let out = &got[map.kind.name()];
            assert_eq!(out.len(), want.len());
            for (a, b) in out.iter().zip(&want) {
                assert!((a - b).abs() < 1e-12, "{:?}: {a} vs {b}", map.kind);
            }
            assert!(want.iter().zip(&tn).any(|(a, b)| (a - b).abs() > 1e-3), "the weights change the map");
        }
        // All weights zero: exactly the neutral.
        let zero: HashMap<String, f64> = all.iter().map(|n| (n.clone(), 0.0)).collect();
        let got = evaluate(&net, &zero);
        assert_eq!(got["specular"], texel(&d.maps[1].neutral, MxType::Float));
    }

    #[test]
    fn document_references_resolve_and_colour_spaces_are_right() {
        let net = network(4);
        let doc = mtlx_document(&net);
        assert_eq!(doc, mtlx_document(&net), "deterministic");
        let attr = |key: &str| -> Vec<String> {
            doc.split(&format!(" {key}=\"")).skip(1).map(|r| r[..r.find('"').unwrap()].to_owned()).collect()
        };
        let names: BTreeSet<String> = attr("name").into_iter().collect();
        for r in attr("nodename").into_iter().chain(attr("interfacename")) {
            assert!(names.contains(&r), "{r} is not defined");
        }
        assert_eq!(doc.matches("<image ").count(), net.sampler_count());
        for line in doc.lines().filter(|l| l.contains("type=\"filename\"")) {
            let srgb = line.contains("textures/albedo");
            assert_eq!(line.contains("colorspace=\"srgb_texture\""), srgb, "{line}");
            assert_eq!(line.contains("colorspace=\"lin_rec709\""), !srgb, "{line}");
        }
        assert_eq!(doc.matches("interfacename=\"bs_shape3\"").count(), 1);
        assert_eq!(doc.matches("nodename=\"weight_shape3\"").count(), 1);
        assert!(doc.contains("<input name=\"scale\" type=\"float\" value=\"0.1\" />"));
    }

    #[test]
    fn a_shape_in_two_channel_pairs_is_one_weight_read_once() {
        // An ARKit-named rig's merged shape (browInnerUp = browInnerUp_L + _R) drives the
        // influence channels of both halves.
        let all = names(4);
        let mut d = standard_dynamic_skin(&all);
        d.influence[1].shapes[0] = Some("shape0".into());
        let shapes: Vec<String> = all.iter().filter(|s| *s != "shape2").cloned().collect();
        let m = material(d);
        let net = skin_network(&shapes, &m, m.dynamic.as_ref().unwrap()).unwrap();
        assert_eq!(net.weights, ["shape0", "shape1", "shape3"]);
        assert_eq!(net.nodes.iter().filter(|n| n.name == "weight_shape0").count(), 1);
    }

    #[test]
    fn bad_dynamic_skins_are_errors() {
        let all = names(3);
        let check = |edit: &dyn Fn(&mut DynamicSkin), want: &str| {
            let mut d = standard_dynamic_skin(&all);
            edit(&mut d);
            let m = material(d);
            let e = skin_network(&all, &m, m.dynamic.as_ref().unwrap()).unwrap_err();
            assert!(e.contains(want), "{e}");
        };
        check(&|d| d.influence[0].shapes[0] = Some("nope".into()), "not a blendshape");
        check(&|d| d.influence.clear(), "no influence texture");
        check(&|d| d.influence[1].shapes = [None, None], "names no blendshape");
        check(&|d| d.maps.swap(0, 1), "in that order");
        check(&|d| d.maps[2].stretch = "../elsewhere.exr".into(), "relative texture path");
        check(&|d| d.influence[0].file = "/abs/influence.png".into(), "relative texture path");
        let odd = vec!["bad-name".to_string()];
        let m = material(standard_dynamic_skin(&odd));
        assert!(skin_network(&odd, &m, m.dynamic.as_ref().unwrap()).unwrap_err().contains("not a valid"));
    }
}
