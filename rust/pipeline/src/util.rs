//! Names and small helpers every stage uses.

/// The rig layer's generator name (and report.json's).
pub const GENERATOR: &str = "facerig-usd";
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Lower-case hex of bytes (SHA-256 digests).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
