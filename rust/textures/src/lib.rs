//! facerig-textures: skin texture maps as data, and their files.
//!
//! - [`io`]: the [`Texture`] image type (row 0 = top = v 1, like geometry images) and
//!   PNG (8/16-bit, sRGB or linear) and OpenEXR (half/float; `Y`, RGB) reading and
//!   writing with exact round trips.
//!
//! - [`dynamic`]: dynamic textures — influence maps, the compress/stretch extraction and
//!   the run-time blend, and the files of a baked set and of a rig's set.

pub mod dynamic;
pub mod io;

pub use io::{Texture, TextureError};
