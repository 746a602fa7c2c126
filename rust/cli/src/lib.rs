//! The `facerig-usd` commands as a library: the binary (`main.rs`) parses arguments and
//! calls them. `generate` and `batch` are thin fronts over the pipeline library
//! (`rust/pipeline`), which the Python bindings call directly, so a rig generated from
//! Python is the CLI's rig byte for byte. Modules the commands reach as `crate::…` live
//! here, not in `main.rs`.

pub mod commands;
pub mod progress;
