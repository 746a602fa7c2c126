//! The digest of the sources whose results the assembly cache holds (src/report/cache.rs):
//! this crate's, and the core geometry it measures with. A changed source gives another
//! cache key, so a stale cache is never read.

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let mut list = Vec::new();
    files(&root.join("src"), &mut list);
    for f in ["../core/src/triangle.rs", "../core/src/rig.rs", "../synth/src/facs.rs"] {
        list.push(root.join(f));
    }
    list.sort();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for p in &list {
        println!("cargo:rerun-if-changed={}", p.display());
        p.strip_prefix(&root).unwrap_or(p).hash(&mut h);
        std::fs::read(p).unwrap_or_default().hash(&mut h);
    }
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rustc-env=FACERIG_ASSEMBLY_SOURCE_DIGEST={:016x}", h.finish());
}
