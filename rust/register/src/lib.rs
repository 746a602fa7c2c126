//! facerig-register: a raw neutral scan (any topology, units and orientation, with holes,
//! a neck cut and its own UV layout) into the ICT-FaceKit template's topology, and its
//! albedo into the template's UV layout. The method and its measured accuracy are in
//! docs/registration.md.

pub mod albedo;
pub mod bvh;
pub mod detect;
mod features;
mod error;
pub mod init;
pub mod landmarks;
pub mod quality;
pub mod register;
pub mod rigid;
pub mod scan;
pub mod solve;
pub mod synthetic;

pub use error::RegisterError;
pub use register::{register, Options, Registration, ScaleReport};
pub use scan::{Axis, Scan, Units};
