//! Batch generation: a manifest (JSON Lines, one subject a line) in, `DIR/<id>/` rig
//! folders and `DIR/summary.json` + `summary.csv` out (docs/batch.md).
//!
//! - Each line is `{"id": …, "scan": …, …}`: the id and any [`GenerateSpec`] key, read
//!   into the same spec `generate` runs. Relative paths are relative to the manifest's
//!   folder (a cast folder can move, and farm tasks need not share a working directory).
//! - The whole manifest is checked before any work: bad JSON, unknown keys, bad values,
//!   missing files, duplicate or unsafe ids are errors naming the line.
//! - Each subject is written as one transaction; one subject's failure is a row of the
//!   summary, never the end of the batch.
//! - A subject whose inputs' digest (spec + every input file's contents + template +
//!   version) matches its finished output's `batch.json` is skipped.
//! - `shard K/N` runs the K-th of N contiguous slices and writes
//!   `summary.shard-K-of-N.json`; [`merge`] joins them.
//!
//! The CLI (`facerig-usd batch`) and Python (`python -m facerig.batch`, locally or on a
//! Dask cluster, one task per subject) call [`read_manifest`], [`run_entry`] and
//! [`write_summary`]: the same checks, rigs and summary.

use crate::output::REPORT;
use crate::spec::GenerateSpec;
use crate::util::{hex, GENERATOR, VERSION};
use anyhow::{bail, Context, Result};
use facerig_core::{Silent, Template};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// The batch's record inside each subject's folder (written in the same transaction).
pub const RECORD: &str = "batch.json";
pub const SUMMARY_JSON: &str = "summary.json";
pub const SUMMARY_CSV: &str = "summary.csv";

/// One manifest line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Entry {
    /// 1-based line number in the manifest.
    pub line: usize,
    pub id: String,
    /// With paths resolved against the manifest's folder.
    pub spec: GenerateSpec,
}

/// A checked manifest.
#[derive(Clone, Debug)]
pub struct Manifest {
    pub path: PathBuf,
    pub sha256: String,
    pub entries: Vec<Entry>,
}

/// Reads and checks a manifest; every error names the file and line.
pub fn read_manifest(path: &Path) -> Result<Manifest> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read the manifest", path.display()))?;
    let text = std::str::from_utf8(&bytes).map_err(|e| anyhow::anyhow!("{}: not UTF-8 text: {e}", path.display()))?;
    // Paths relative to the manifest's folder ("" for a manifest in the working directory:
    // its paths stay as written).
    let base = path.parent().unwrap_or(Path::new("")).to_owned();
    let mut entries = Vec::new();
    let mut seen: HashMap<String, (usize, String)> = HashMap::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let at = || format!("{}: line {line}", path.display());
        let entry = parse_line(raw, line, &base).with_context(at)?;
        if let Some((first, other)) = seen.get(&entry.id.to_lowercase()) {
            if *other == entry.id {
                bail!("{}: duplicate id '{}' (first on line {first})", at(), entry.id);
            }
            bail!("{}: ids '{}' (line {first}) and '{}' differ only in case: one folder on a case-insensitive file system", at(), other, entry.id);
        }
        seen.insert(entry.id.to_lowercase(), (line, entry.id.clone()));
        entries.push(entry);
    }
    if entries.is_empty() {
        bail!("{}: the manifest has no subjects (one JSON object a line)", path.display());
    }
    Ok(Manifest { path: path.to_owned(), sha256: hex(&Sha256::digest(&bytes)), entries })
}

fn parse_line(raw: &str, line: usize, base: &Path) -> Result<Entry> {
    let value: serde_json::Value = serde_json::from_str(raw).map_err(|e| anyhow::anyhow!("not valid JSON: {e}"))?;
    let serde_json::Value::Object(mut map) = value else { bail!("expected a JSON object {{\"id\": …, \"scan\": …}}") };
    let id = match map.remove("id") {
        Some(serde_json::Value::String(s)) => s,
        Some(other) => bail!("'id' must be a string, not {other}"),
        None => bail!("no 'id' (each subject needs one: its folder's name)"),
    };
    check_id(&id)?;
    for key in map.keys() {
        if !GenerateSpec::KEYS.contains(&key.as_str()) {
            let hint = match key.as_str() {
                "out" | "force" => " (the batch writes each subject to DIR/<id>/)".to_owned(),
                _ => format!(" (known keys: id, {})", GenerateSpec::KEYS.join(", ")),
            };
            bail!("unknown key '{key}'{hint}");
        }
    }
    let mut spec: GenerateSpec = serde_json::from_value(serde_json::Value::Object(map)).map_err(|e| anyhow::anyhow!("{e}"))?;
    for p in spec.paths_mut() {
        if p.is_relative() {
            *p = base.join(&*p);
        }
    }
    spec.check()?;
    check_files(&spec)?;
    Ok(Entry { line, id, spec })
}

/// An id is a folder name on every file system: letters, digits, `.`, `_`, `-`, starting
/// with a letter or digit (so never `.`, `..` or hidden), at most 128 characters, and not
/// one of the summary's names.
pub fn check_id(id: &str) -> Result<()> {
    let ok_chars = id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    let ok_start = id.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
    if id.is_empty() || id.len() > 128 || !ok_chars || !ok_start {
        bail!("id '{id}' is not a safe folder name (letters, digits, '.', '_', '-'; starting with a letter or digit; at most 128)");
    }
    if id.to_lowercase().starts_with("summary.") {
        bail!("id '{id}': names starting with 'summary.' are the batch's own files");
    }
    Ok(())
}

/// Every input the spec names exists (a missing file is the manifest's error, found
/// before any subject runs).
fn check_files(spec: &GenerateSpec) -> Result<()> {
    let file = |key: &str, p: &Path| -> Result<()> {
        if !p.is_file() {
            bail!("{key} {}: no such file", p.display());
        }
        Ok(())
    };
    let dir = |key: &str, p: &Path| -> Result<()> {
        if !p.is_dir() {
            bail!("{key} {}: no such folder", p.display());
        }
        Ok(())
    };
    if let Some(p) = &spec.scan {
        file("scan", p)?;
    }
    if let Some(p) = &spec.albedo {
        let [face, _] = facerig_usd_writer::textures::albedo_sources(p);
        file("albedo", face.as_deref().unwrap_or(p))?;
    }
    if let Some(p) = &spec.landmarks {
        file("landmarks", p)?;
    }
    if let Some(p) = &spec.dynamic_textures {
        dir("dynamic_textures", p)?;
    }
    if let Some(p) = &spec.models {
        dir("models", p)?;
    }
    Ok(())
}

// ---------------------------------------------------------------- the input digest

/// Directory digests, computed once per batch (the models folder is every learned
/// subject's input).
#[derive(Default)]
pub struct DigestCache {
    dirs: Mutex<HashMap<PathBuf, String>>,
}

/// SHA-256 of what a subject is made from: the generator and its version, the template,
/// the spec with each path replaced by its file's (or folder's) content digest — so a
/// moved cast folder still matches, a changed file does not.
pub fn input_digest(template: &Template, spec: &GenerateSpec, cache: &DigestCache) -> Result<String> {
    let mut spec = spec.clone();
    let mut contents = BTreeMap::new();
    let file = |p: &Path| -> Result<String> { Ok(hex(&Sha256::digest(std::fs::read(p).with_context(|| format!("{}: cannot read", p.display()))?))) };
    if let Some(p) = spec.scan.take() {
        contents.insert("scan", file(&p)?);
    }
    if let Some(p) = spec.albedo.take() {
        let tiles = facerig_usd_writer::textures::albedo_sources(&p);
        for (tile, t) in ["albedo1001", "albedo1002"].into_iter().zip(tiles) {
            if let Some(t) = t {
                contents.insert(tile, file(&t)?);
            }
        }
    }
    if let Some(p) = spec.landmarks.take() {
        contents.insert("landmarks", file(&p)?);
    }
    if let Some(p) = spec.dynamic_textures.take() {
        contents.insert("dynamic_textures", dir_digest(&p, cache)?);
    }
    // The networks are an input of the learned methods and of the texture networks.
    let uses_models = spec.blendshapes.stage().is_some() || spec.texture_networks;
    let models = spec.models.take();
    if uses_models {
        let dir = facerig_nets::models_dir(models.as_deref())?;
        contents.insert("models", dir_digest(&dir, cache)?);
    }
    let doc = serde_json::json!({
        "generator": GENERATOR,
        "version": VERSION,
        "template": template.digest,
        "spec": spec,
        "contents": contents,
    });
    Ok(hex(&Sha256::digest(serde_json::to_vec(&doc)?)))
}

/// SHA-256 over a folder's files (relative path, size, content digest), sorted.
fn dir_digest(dir: &Path, cache: &DigestCache) -> Result<String> {
    if let Some(d) = cache.dirs.lock().unwrap().get(dir) {
        return Ok(d.clone());
    }
    let mut files = Vec::new();
    collect_files(dir, dir, &mut files).with_context(|| format!("{}: cannot read the folder", dir.display()))?;
    files.sort();
    let mut h = Sha256::new();
    for (rel, path) in &files {
        let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        h.update(rel.as_bytes());
        h.update([0]);
        h.update(Sha256::digest(&bytes));
    }
    let d = hex(&h.finalize());
    cache.dirs.lock().unwrap().insert(dir.to_owned(), d.clone());
    Ok(d)
}

fn collect_files(root: &Path, dir: &Path, out: &mut Vec<(String, PathBuf)>) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let p = e.path();
        if e.file_type()?.is_dir() {
            collect_files(root, &p, out)?;
        } else {
            let rel = p.strip_prefix(root).expect("below root").to_string_lossy().replace('\\', "/");
            out.push((rel, p));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- one subject

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Generated by this run.
    Ok,
    /// Its finished output already matched its inputs.
    Skipped,
    Failed,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Skipped => "skipped",
            Status::Failed => "failed",
        }
    }
}

/// One subject's line of the summary.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Row {
    pub id: String,
    pub line: usize,
    pub status: Status,
    /// Seconds this run spent on the subject (digest, check, generation, write).
    pub seconds: f64,
    /// The rig file, relative to the batch folder (ok and skipped).
    pub rig: Option<String>,
    pub rig_sha256: Option<String>,
    pub report_sha256: Option<String>,
    pub input_digest: Option<String>,
    /// report.json's stage timings of the run that made the rig.
    pub timings: Option<BTreeMap<String, f64>>,
    /// Why it failed (the error as the CLI prints it).
    pub error: Option<String>,
}

/// What `batch.json` records of a finished subject.
#[derive(Serialize, Deserialize)]
struct Record {
    id: String,
    input_digest: String,
    rig: String,
}

/// Generates one subject into `out/<id>/` (or finds it finished), never failing: an
/// error, or a panic, becomes the row's failure.
pub fn run_entry(template: &Template, entry: &Entry, out: &Path, cache: &DigestCache) -> Row {
    let started = Instant::now();
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_entry_inner(template, entry, out, cache)));
    let result = match result {
        Ok(r) => r,
        Err(panic) => {
            let what = panic.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| panic.downcast_ref::<String>().cloned()).unwrap_or_default();
            Err(anyhow::anyhow!("internal error (panic): {what}"))
        }
    };
    let mut row = match result {
        Ok(row) => row,
        Err(e) => Row {
            id: entry.id.clone(),
            line: entry.line,
            status: Status::Failed,
            seconds: 0.0,
            rig: None,
            rig_sha256: None,
            report_sha256: None,
            input_digest: None,
            timings: None,
            error: Some(format!("{e:#}")),
        },
    };
    row.seconds = started.elapsed().as_secs_f64();
    row
}

fn run_entry_inner(template: &Template, entry: &Entry, out: &Path, cache: &DigestCache) -> Result<Row> {
    let dir = out.join(&entry.id);
    let digest = input_digest(template, &entry.spec, cache)?;
    let rig_name = format!("rig.{}", entry.spec.format.extension());
    let finished = std::fs::read(dir.join(RECORD))
        .ok()
        .and_then(|b| serde_json::from_slice::<Record>(&b).ok())
        .is_some_and(|r| r.input_digest == digest && r.rig == rig_name && dir.join(&rig_name).is_file() && dir.join(REPORT).is_file());
    let status = if finished {
        Status::Skipped
    } else {
        let record = serde_json::to_vec_pretty(&Record { id: entry.id.clone(), input_digest: digest.clone(), rig: rig_name.clone() })?;
        // `force`: DIR/<id>/ is the batch's own folder, whatever an earlier run left there.
        let dest = crate::Destination { dir: &dir, force: true, cmd: "batch", extra: vec![(RECORD, record)] };
        let mut prepared = crate::prepare(&entry.spec, Some(dest))?;
        prepared.template_s = Some(0.0);
        prepared.run(template, &Silent)?;
        Status::Ok
    };
    let file_sha = |p: &Path| -> Result<String> { Ok(hex(&Sha256::digest(std::fs::read(p).with_context(|| format!("{}: cannot read", p.display()))?))) };
    let report = std::fs::read(dir.join(REPORT)).with_context(|| format!("{}: cannot read", dir.join(REPORT).display()))?;
    let timings = serde_json::from_slice::<serde_json::Value>(&report)
        .ok()
        .and_then(|v| serde_json::from_value::<BTreeMap<String, f64>>(v["timings"].clone()).ok());
    Ok(Row {
        id: entry.id.clone(),
        line: entry.line,
        status,
        seconds: 0.0,
        rig: Some(format!("{}/{rig_name}", entry.id)),
        rig_sha256: Some(file_sha(&dir.join(&rig_name))?),
        report_sha256: Some(hex(&Sha256::digest(&report))),
        input_digest: Some(digest),
        timings,
        error: None,
    })
}

// ---------------------------------------------------------------- the batch

/// `--shard K/N`: the K-th (1-based) of N contiguous slices of the manifest.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub fn parse(s: &str) -> Result<Shard, String> {
        let bad = || format!("--shard {s:?}: expected K/N with 1 ≤ K ≤ N (e.g. 3/10)");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (k.trim().parse::<usize>().map_err(|_| bad())?, n.trim().parse::<usize>().map_err(|_| bad())?);
        if index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// The entries of this slice: `[⌊(K−1)·n/N⌋, ⌊K·n/N⌋)`.
    pub fn range(self, n: usize) -> std::ops::Range<usize> {
        (self.index - 1) * n / self.count..self.index * n / self.count
    }

    pub fn summary_name(self) -> String {
        format!("summary.shard-{}-of-{}.json", self.index, self.count)
    }
}

/// The batch's summary (summary.json; summary.csv has one line per row).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub generator: String,
    pub version: String,
    pub manifest: PathBuf,
    pub manifest_sha256: String,
    /// The slice this summary covers (None: the whole manifest, run or merged).
    pub shard: Option<Shard>,
    /// Subjects run at once (None: merged or Dask).
    pub jobs: Option<usize>,
    /// Who ran it: "cli", "python", "dask", "merge".
    pub runner: String,
    pub ok: usize,
    pub skipped: usize,
    pub failed: usize,
    pub wall_seconds: f64,
    pub subjects: Vec<Row>,
}

impl Summary {
    pub fn new(manifest: &Manifest, shard: Option<Shard>, jobs: Option<usize>, runner: &str, mut rows: Vec<Row>, wall_seconds: f64) -> Summary {
        rows.sort_by_key(|r| r.line);
        let count = |s: Status| rows.iter().filter(|r| r.status == s).count();
        Summary {
            generator: GENERATOR.into(),
            version: VERSION.into(),
            manifest: manifest.path.clone(),
            manifest_sha256: manifest.sha256.clone(),
            shard,
            jobs,
            runner: runner.into(),
            ok: count(Status::Ok),
            skipped: count(Status::Skipped),
            failed: count(Status::Failed),
            wall_seconds,
            subjects: rows,
        }
    }
}

/// Runs the manifest's entries (or a shard's) into `out`, `jobs` subjects at a time over
/// one template; `on_done` sees each row as it finishes (progress, logs).
pub fn run(template: &Template, manifest: &Manifest, out: &Path, jobs: usize, shard: Option<Shard>, on_done: &(dyn Fn(&Row) + Sync)) -> Result<Summary> {
    let started = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create the batch folder", out.display()))?;
    let entries = match shard {
        Some(s) => &manifest.entries[s.range(manifest.entries.len())],
        None => &manifest.entries[..],
    };
    let cache = DigestCache::default();
    let next = AtomicUsize::new(0);
    let rows = Mutex::new(Vec::with_capacity(entries.len()));
    // Workers pull the next subject; the template is shared (one load, ~390 MB).
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(entries.len().max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(entry) = entries.get(i) else { break };
                let row = run_entry(template, entry, out, &cache);
                on_done(&row);
                rows.lock().unwrap().push(row);
            });
        }
    });
    let summary = Summary::new(manifest, shard, Some(jobs), "cli", rows.into_inner().unwrap(), started.elapsed().as_secs_f64());
    write_summary(out, &summary)?;
    Ok(summary)
}

/// Writes the summary: `summary.json` + `summary.csv` for a whole manifest, or
/// `summary.shard-K-of-N.json` for a shard (each file replaced atomically).
pub fn write_summary(out: &Path, summary: &Summary) -> Result<()> {
    let json = serde_json::to_vec_pretty(summary)?;
    let write = |name: &str, bytes: &[u8]| -> Result<()> {
        let p = out.join(name);
        facerig_core::fsutil::write_atomically(&p, |w| w.write_all(bytes)).with_context(|| format!("{}: cannot write", p.display()))
    };
    match summary.shard {
        Some(s) => write(&s.summary_name(), &json),
        None => {
            write(SUMMARY_JSON, &json)?;
            write(SUMMARY_CSV, csv(summary).as_bytes())
        }
    }
}

/// summary.csv: one line per subject.
pub fn csv(summary: &Summary) -> String {
    let field = |s: &str| if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_owned() };
    let mut text = String::from("id,line,status,seconds,total_s,rig,rig_sha256,report_sha256,input_digest,error\n");
    for r in &summary.subjects {
        let total = r.timings.as_ref().and_then(|t| t.get("total_s")).map(|t| format!("{t:.3}")).unwrap_or_default();
        let cols = [
            field(&r.id),
            r.line.to_string(),
            r.status.name().to_owned(),
            format!("{:.3}", r.seconds),
            total,
            field(r.rig.as_deref().unwrap_or("")),
            r.rig_sha256.clone().unwrap_or_default(),
            r.report_sha256.clone().unwrap_or_default(),
            r.input_digest.clone().unwrap_or_default(),
            field(r.error.as_deref().unwrap_or("")),
        ];
        text += &cols.join(",");
        text.push('\n');
    }
    text
}

/// `batch --merge DIR`: joins `summary.shard-K-of-N.json` (every K of one N, one
/// manifest) into summary.json and summary.csv.
pub fn merge(out: &Path) -> Result<Summary> {
    let mut shards: Vec<(PathBuf, Summary)> = Vec::new();
    let entries = std::fs::read_dir(out).with_context(|| format!("{}: cannot read the batch folder", out.display()))?;
    for e in entries {
        let p = e?.path();
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.starts_with("summary.shard-") && name.ends_with(".json") {
            let text = std::fs::read(&p).with_context(|| format!("{}: cannot read", p.display()))?;
            let s: Summary = serde_json::from_slice(&text).with_context(|| format!("{}: not a shard summary", p.display()))?;
            shards.push((p, s));
        }
    }
    let Some((first_path, first)) = shards.first().cloned() else { bail!("{}: no shard summaries (summary.shard-K-of-N.json) to merge", out.display()) };
    let Some(n) = first.shard.map(|s| s.count) else { bail!("{}: not a shard's summary", first_path.display()) };
    for (p, s) in &shards {
        if s.manifest_sha256 != first.manifest_sha256 {
            bail!("{} and {}: shards of different manifests", first_path.display(), p.display());
        }
        if s.shard.map(|s| s.count) != Some(n) {
            bail!("{} and {}: shards of different counts", first_path.display(), p.display());
        }
    }
    let missing: Vec<String> = (1..=n).filter(|k| !shards.iter().any(|(_, s)| s.shard.map(|s| s.index) == Some(*k))).map(|k| format!("{k}/{n}")).collect();
    if !missing.is_empty() {
        bail!("{}: shard(s) {} have no summary yet (run them, then merge)", out.display(), missing.join(", "));
    }
    let rows: Vec<Row> = shards.iter().flat_map(|(_, s)| s.subjects.clone()).collect();
    let wall = shards.iter().map(|(_, s)| s.wall_seconds).fold(0.0, f64::max);
    let manifest = Manifest { path: first.manifest.clone(), sha256: first.manifest_sha256.clone(), entries: Vec::new() };
    let summary = Summary::new(&manifest, None, None, "merge", rows, wall);
    write_summary(out, &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(dir: &Path, text: &str) -> Result<Manifest> {
        let p = dir.join("cast.jsonl");
        std::fs::write(&p, text).unwrap();
        read_manifest(&p)
    }

    fn error(dir: &Path, text: &str) -> String {
        format!("{:#}", manifest(dir, text).unwrap_err())
    }

    #[test]
    fn lines_become_specs_with_paths_from_the_manifests_folder() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("s.obj"), "").unwrap();
        let m = manifest(dir.path(), "{\"id\": \"s1\", \"scan\": \"s.obj\", \"blendshapes\": \"dt\"}\n\n{\"id\": \"s2\", \"seed\": 4}\n").unwrap();
        assert_eq!(m.entries.len(), 2);
        assert_eq!((m.entries[0].line, m.entries[1].line), (1, 3));
        assert_eq!(m.entries[0].spec.scan.as_deref(), Some(dir.path().join("s.obj").as_path()));
        assert_eq!(m.entries[0].spec.blendshapes, crate::Method::Dt);
        assert_eq!(m.entries[1].spec.seed_sigma(), (4, 1.0));
        assert_eq!(m.sha256.len(), 64);
    }

    #[test]
    fn bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let at = |n: usize| format!("{}: line {n}: ", d.join("cast.jsonl").display());
        assert!(error(d, "{\"id\": \"a\"}\n{\"id\": \"b\",}\n").starts_with(&(at(2) + "not valid JSON")));
        assert!(error(d, "{\"id\": \"a\", \"sead\": 1}\n").starts_with(&(at(1) + "unknown key 'sead' (known keys: id, scan,")));
        assert!(error(d, "{\"id\": \"a\"}\n{\"id\": \"a\"}\n").starts_with(&(at(2) + "duplicate id 'a' (first on line 1)")));
        assert!(error(d, "[1, 2]\n").starts_with(&(at(1) + "expected a JSON object")));
        assert!(error(d, "{\"id\": 3}\n").starts_with(&(at(1) + "'id' must be a string")));
        assert!(error(d, "{\"id\": \"a\", \"seed\": \"x\"}\n").contains("invalid type: string \"x\", expected u64"));
        assert!(error(d, "{\"id\": \"a\", \"albedo\": \"no.png\"}\n").ends_with(&format!("albedo {}: no such file", d.join("no.png").display())));
        assert!(error(d, "\n\n").ends_with("the manifest has no subjects (one JSON object a line)"));
    }

    #[test]
    fn ids_are_safe_folder_names() {
        for ok in ["S001", "a.b", "x_y-z", "7"] {
            check_id(ok).unwrap();
        }
        for bad in ["", ".", "..", "../x", "a/b", "a\\b", ".hidden", "-x", "a b", "é", "summary.json", &"x".repeat(129)] {
            assert!(check_id(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn shards_cover_the_manifest_once() {
        for n in [0, 1, 2, 3, 7, 100] {
            for count in [1, 2, 3, 8] {
                let covered: Vec<usize> = (1..=count).flat_map(|k| Shard { index: k, count }.range(n)).collect();
                assert_eq!(covered, (0..n).collect::<Vec<_>>(), "{n} entries in {count} shards");
            }
        }
        assert_eq!(Shard::parse("2/3"), Ok(Shard { index: 2, count: 3 }));
        for bad in ["0/3", "4/3", "3", "a/b", "1/0"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn csv_quotes_what_needs_it() {
        let row = Row {
            id: "a".into(),
            line: 2,
            status: Status::Failed,
            seconds: 0.5,
            rig: None,
            rig_sha256: None,
            report_sha256: None,
            input_digest: None,
            timings: None,
            error: Some("x.obj: line 4: bad, \"quoted\"".into()),
        };
        let m = Manifest { path: "m.jsonl".into(), sha256: String::new(), entries: Vec::new() };
        let text = csv(&Summary::new(&m, None, Some(1), "cli", vec![row], 1.0));
        assert_eq!(text.lines().nth(1).unwrap(), "a,2,failed,0.500,,,,,,\"x.obj: line 4: bad, \"\"quoted\"\"\"");
    }
}
