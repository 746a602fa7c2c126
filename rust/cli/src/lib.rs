//! The `facerig-usd` commands as a library: the binary (`main.rs`) parses arguments and
//! calls them; the Python bindings (`rust/python`) call the same functions
//! (`generate::build_subject`, `generate::write_output`, …), so a rig generated from
//! Python is the CLI's rig byte for byte. Modules the commands reach as `crate::…` live
//! here, not in `main.rs`.

pub mod commands;
pub mod progress;
