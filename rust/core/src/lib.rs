//! facerig-core: the plain data and stages the rest of facerig-usd builds on: mesh
//! I/O, the ICT-FaceKit template, identity sampling and geometry images.

pub mod arkit;
pub mod dataset;
pub mod eyes;
pub mod fsutil;
pub mod geometry_image;
pub mod identity;
pub mod linalg;
pub mod mesh;
pub mod progress;
pub mod rig;
pub mod template;
pub mod triangle;
pub mod weights;

pub use mesh::{Mesh, MeshError};
pub use progress::{Progress, Silent};
pub use template::{LoadOptions, Template, TemplateError};
