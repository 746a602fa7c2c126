//! Stage 7, the output: rig, textures and report written into a temporary sibling of the
//! destination and swapped into place as one transaction, so a reader (or a batch
//! re-run) sees either the earlier output or the whole new one, never part of one.
//!
//! The transaction is the project's one routine, `facerig_core::fsutil::OutputDir`;
//! [`Output`] adds `generate`'s policy of what may be replaced.

use crate::subject::Subject;
use crate::util::{hex, GENERATOR, VERSION};
use anyhow::{bail, Context, Result};
use facerig_core::fsutil::OutputDir;
use facerig_usd_writer::{textures, write_rig_timed, Format, LayerInfo, ShapeNames, WriteOptions};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const REPORT: &str = "report.json";

/// The checked albedo tiles (1001, 1002), as `textures::check_albedo` returns them.
pub type Albedo = [Option<(PathBuf, textures::PngSummary)>; 2];

/// The layer `inputs`: the subject's inputs, the albedo tiles' SHA-256 and the digest of
/// them all (what the rig file's `customLayerData.inputs` holds).
pub fn layer_inputs(subject_inputs: &BTreeMap<String, String>, albedo: &Albedo) -> Result<(BTreeMap<String, String>, Vec<serde_json::Value>)> {
    let mut inputs = subject_inputs.clone();
    let mut albedo_json = Vec::new();
    for (tile, c) in ["1001", "1002"].iter().zip(albedo) {
        if let Some((path, _)) = c {
            let sha = hex(&Sha256::digest(std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?));
            inputs.insert(format!("albedo{tile}Sha256"), sha.clone());
            albedo_json.push(serde_json::json!({ "tile": tile, "file": path, "sha256": sha }));
        }
    }
    let digest = inputs_digest(&inputs);
    inputs.insert("digest".into(), digest);
    Ok((inputs, albedo_json))
}

/// What `write_output` wrote.
pub struct Written {
    /// The rig file.
    pub rig: PathBuf,
    /// report.json's bytes.
    pub report: Vec<u8>,
}

/// Writes rig, textures, report (and `extra` files, e.g. the batch's record) into the
/// prepared output and moves it into place.
pub fn write_output(
    subject: &mut Subject,
    albedo: &Albedo,
    out: Output,
    format: Format,
    shape_names: ShapeNames,
    started: Instant,
    extra: &[(&str, Vec<u8>)],
) -> Result<Written> {
    let (inputs, albedo_json) = layer_inputs(&subject.inputs, albedo)?;
    let digest = inputs["digest"].clone();

    let t0 = Instant::now();
    let tiles = textures::write_skin_albedo(albedo, out.path())?;
    subject.timings.insert("textures_s", t0.elapsed().as_secs_f64());

    let rig_name = format!("rig.{}", format.extension());
    let t0 = Instant::now();
    let info = LayerInfo { generator: GENERATOR.into(), version: VERSION.into(), inputs };
    let options = WriteOptions { shape_names, ..WriteOptions::default() };
    let steps = write_rig_timed(&subject.rig, &info, &out.path().join(&rig_name), &options)?;
    // The writer's own steps too: its author + save is what scripts/bench_usd.py sets
    // against usd-core's (docs/usd.md).
    subject.timings.insert("usd_author_s", steps.author_s);
    subject.timings.insert("usd_textures_s", steps.textures_s);
    subject.timings.insert("usd_save_s", steps.save_s);
    // The dynamic skin's network as MaterialX too (skin.mtlx; nothing without a dynamic skin).
    facerig_usd_writer::write_skin_mtlx_with(&subject.rig, out.path(), &options)?;
    subject.timings.insert("usd_s", t0.elapsed().as_secs_f64());
    subject.timings.insert("total_s", started.elapsed().as_secs_f64());

    let mut files = BTreeMap::new();
    list_files(out.path(), out.path(), &mut files);
    let mut inputs_json = std::mem::take(&mut subject.inputs_json);
    inputs_json["digest"] = digest.into();
    inputs_json["albedo"] = albedo_json.into();
    let report = serde_json::json!({
        "generator": GENERATOR,
        "version": VERSION,
        "rig": rig_name,
        "format": format.extension(),
        "shape_names": shape_names.name(),
        "inputs": inputs_json,
        "counts": subject.rig.counts(),
        "textures": tiles,
        "files_bytes": files,
        "timings": subject.timings,
        "assembly": subject.assembly,
    });
    let report_bytes = (serde_json::to_string_pretty(&report)? + "\n").into_bytes();
    let report_path = out.path().join(REPORT);
    std::fs::write(&report_path, &report_bytes).with_context(|| format!("{}: cannot write", report_path.display()))?;
    for (name, bytes) in extra {
        let p = out.path().join(name);
        std::fs::write(&p, bytes).with_context(|| format!("{}: cannot write", p.display()))?;
    }

    let dir = out.commit()?;
    Ok(Written { rig: dir.join(&rig_name), report: report_bytes })
}

/// The output folder: the policy (what may be replaced) here, the transaction itself is
/// `facerig_core::fsutil::OutputDir` (built beside the destination, swapped in whole,
/// removed on an error or a signal; stale temporaries of dead processes cleaned when the
/// next one starts in that folder).
pub struct Output {
    dir: OutputDir,
    /// What is moved into place, for the commit's error ("the finished rig").
    what: &'static str,
}

impl Output {
    /// `--out DIR`: an existing DIR is replaced only if it is empty or an earlier output
    /// (or `force`). `cmd` names the temporary folder (`.facerig-<cmd>-<pid>-…`).
    pub fn prepare(dest: &Path, force: bool, cmd: &str) -> Result<Output> {
        check_folder(dest)?;
        if dest.exists() && !force && !replaceable(dest) {
            bail!(
                "{}: --out exists and is neither empty nor an earlier facerig-usd output; \
                 choose another folder, remove it, or pass --force",
                dest.display()
            );
        }
        let parent = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        if parent.exists() && !parent.is_dir() {
            bail!("{}: cannot create it: {} is not a folder", dest.display(), parent.display());
        }
        let dir = OutputDir::create(dest, cmd).with_context(|| format!("{}: cannot write in {}", dest.display(), parent.display()))?;
        Ok(Output { dir, what: "the finished rig" })
    }

    /// `register --out DIR`: an existing DIR is replaced only if it is empty or holds a
    /// report.json (an earlier registration's, whose generator is `facerig-usd <version>`,
    /// not a rig's), or `force`.
    pub fn prepare_registration(dest: &Path, force: bool) -> Result<Output> {
        check_folder(dest)?;
        if dest.exists() {
            let empty = std::fs::read_dir(dest).map(|mut d| d.next().is_none()).unwrap_or(false);
            if !empty && !force && !dest.join(REPORT).is_file() {
                bail!("{}: --out exists and is neither empty nor an earlier output; pass --force to replace it", dest.display());
            }
        }
        let dir = OutputDir::create(dest, "register").with_context(|| format!("{}: cannot prepare the output folder", dest.display()))?;
        Ok(Output { dir, what: "the output" })
    }

    /// The temporary folder being filled.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Moves the finished folder into place (replacing an earlier output).
    pub(crate) fn commit(self) -> Result<PathBuf> {
        let dest = self.dir.dest().to_owned();
        let what = self.what;
        self.dir.commit().with_context(|| format!("{}: cannot move {what} into place", dest.display()))
    }
}

/// An existing `--out` must be a folder.
fn check_folder(dest: &Path) -> Result<()> {
    if dest.exists() && !dest.is_dir() {
        bail!("{}: --out exists and is not a folder", dest.display());
    }
    Ok(())
}

/// An empty folder, or one holding an earlier facerig-usd report.
fn replaceable(dir: &Path) -> bool {
    let Ok(mut entries) = std::fs::read_dir(dir) else { return false };
    if entries.next().is_none() {
        return true;
    }
    std::fs::read(dir.join(REPORT))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v["generator"] == GENERATOR)
}

/// Every file below `dir` (relative, `/`-separated) with its size.
fn list_files(root: &Path, dir: &Path, files: &mut BTreeMap<String, u64>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            list_files(root, &p, files);
        } else if let Ok(rel) = p.strip_prefix(root) {
            let name = rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
            files.insert(name, e.metadata().map(|m| m.len()).unwrap_or(0));
        }
    }
}

/// The layer's `inputs` digest: SHA-256 over every `key\0value\0` in key order.
pub fn inputs_digest(inputs: &BTreeMap<String, String>) -> String {
    let mut h = Sha256::new();
    for (k, v) in inputs {
        h.update(k.as_bytes());
        h.update([0]);
        h.update(v.as_bytes());
        h.update([0]);
    }
    hex(&h.finalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two policies side by side: `generate` replaces only an earlier rig (its report's
    /// generator is exactly `facerig-usd`), `register` any folder with a report.json; both
    /// refuse a foreign folder (unless `force`) and a file, and leave the destination
    /// untouched until commit.
    #[test]
    fn what_an_output_may_replace() {
        let root = tempfile::tempdir().unwrap();
        let dir = |name: &str, files: &[(&str, &str)]| {
            let d = root.path().join(name);
            std::fs::create_dir(&d).unwrap();
            for (f, body) in files {
                std::fs::write(d.join(f), body).unwrap();
            }
            d
        };
        let foreign = dir("foreign", &[("notes.txt", "mine")]);
        let registration = dir("registration", &[(REPORT, r#"{"generator": "facerig-usd 0.1.0"}"#)]);
        let rig = dir("rig", &[(REPORT, r#"{"generator": "facerig-usd"}"#)]);
        let empty = dir("empty", &[]);
        let file = root.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let err = |r: Result<Output>| r.err().map(|e| format!("{e:#}")).unwrap_or_default();

        let e = err(Output::prepare_registration(&foreign, false));
        assert!(e.contains("--out exists and is neither empty nor an earlier output; pass --force"), "{e}");
        let e = err(Output::prepare(&foreign, false, "generate"));
        assert!(e.contains("neither empty nor an earlier facerig-usd output"), "{e}");
        assert!(err(Output::prepare(&registration, false, "generate")).contains("earlier facerig-usd output"));
        for e in [err(Output::prepare_registration(&file, true)), err(Output::prepare(&file, true, "generate"))] {
            assert!(e.contains("--out exists and is not a folder"), "{e}");
        }
        drop(Output::prepare(&rig, false, "generate").unwrap());
        for d in [&registration, &rig, &empty, &foreign] {
            let force = d == &foreign;
            let out = Output::prepare_registration(d, force).unwrap();
            std::fs::write(out.path().join(REPORT), "{}").unwrap();
            assert!(!d.join(REPORT).is_file() || std::fs::read_to_string(d.join(REPORT)).unwrap() != "{}", "written before the commit");
            assert_eq!(&out.commit().unwrap(), d);
            assert_eq!(std::fs::read_to_string(d.join(REPORT)).unwrap(), "{}");
            assert!(!d.join("notes.txt").exists(), "the earlier folder is replaced whole");
        }
    }
}
