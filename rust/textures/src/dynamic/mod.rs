//! Dynamic (wrinkle) textures, docs/design.md#dynamic-textures: static neutral maps plus
//! compress and stretch maps, blended at run time by the blendshape weights through
//! per-blendshape influence maps. Deterministic code: it works on any set of expression
//! textures (scans, the synthetic database, the texture networks).
//!
//! - [`edges`]: mean one-ring edge lengths;
//! - [`influence`]: per-vertex compress/stretch influence and its rasterization;
//! - [`extract`]: the softmax extraction of compress and stretch maps;
//! - [`blend`]: normalized blendshape influence and the run-time blend;
//! - [`pack`]: two shapes per RGBA influence texture;
//! - [`bake`]: making a baked set and a rig's set;
//! - [`set`]: the files of a baked set and of a rig's dynamic textures.

pub mod bake;
pub mod blend;
pub mod edges;
pub mod extract;
pub mod influence;
pub mod pack;
pub mod set;

pub use blend::{f16_exact, f16_to_f32, influence_code, normalized_influence, BlendLayout, BlendMap, Blended, Blender, MapStorage, ShapeInfluence};
pub use edges::EdgeRings;
pub use extract::{extract, Extracted, SoftmaxStats};
pub use influence::{vertex_influence, Rasterizer, Units};
pub use bake::{bake, bake_maps, bake_maps_with, bake_with, blendshape_influence, rig_set, Baked, BakeOptions, ExpressionInput, ExpressionScan, FaceRegion, InfluenceFiles};
