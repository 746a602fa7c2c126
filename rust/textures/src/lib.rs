//! facerig-textures: skin texture maps as data, and their files.
//!
//! - [`io`]: the [`Texture`] image type (row 0 = top = v 1, like geometry images) and
//!   PNG (8/16-bit, sRGB or linear) and OpenEXR (half/float; `Y`, RGB) reading and
//!   writing with exact round trips.
//!
//! The dynamic-texture stages (influence maps, compress/stretch extraction, the run-time
//! blend, the material) will live beside `io` as their own modules.

pub mod io;

pub use io::{Texture, TextureError};
