//! The template side of assembly, cached on disk beside the template cache: the
//! reference measurements (the checks on the template's own rig), the template's tooth
//! depths in its lips and its lid clearances at every shape and FACS combination. They
//! depend only on the template and on this crate's code, yet cost seconds to measure,
//! which every `generate` process paid again (docs/performance.md).
//!
//! One safetensors file, `assembly-v<LAYOUT>-<key>.safetensors`, in the template cache's
//! folder. The key is an XXH3-64 of everything the values are computed from: the
//! template's source digest, its cleaned neutral, faces, parts and blendshapes, the
//! check poses, and the digest of this crate's sources taken at build time (build.rs),
//! so a change of any of them finds no file and measures afresh. The file also carries
//! a content digest (as the template cache does), checked on load: a file damaged or
//! edited in place is refused with a message naming it, and rebuilt.

use crate::checks::{Measures, PoseMeasure};
use crate::{LidClearances, ToothDepths};
use facerig_core::template::content_digest;
use facerig_core::Template;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::hash::Hasher;
use std::path::{Path, PathBuf};

/// Bump when the layout below changes (old files are then not found).
const LAYOUT: &str = "1";

/// The tensors, in the order the content digest hashes them.
const TENSORS: [&str; 7] = [
    "reference.poses_mm",
    "reference.poses_points",
    "reference.eyes_mm",
    "tooth_depths.shapes",
    "tooth_depths.combinations",
    "lid_clearances.lengths",
    "lid_clearances.values",
];

/// What the cache holds.
pub(crate) struct Prepared {
    pub reference: Measures,
    pub tooth_depths: ToothDepths,
    pub lid_clearances: LidClearances,
}

/// The key of a template's preparation: what the cached values are computed from.
pub(crate) fn key(template: &Template, poses: &[crate::checks::Pose]) -> String {
    let mut h = twox_hash::XxHash3_64::with_seed(0);
    let mut part = |b: &[u8]| {
        h.write(&(b.len() as u64).to_le_bytes());
        h.write(b);
    };
    part(LAYOUT.as_bytes());
    part(env!("FACERIG_ASSEMBLY_SOURCE_DIGEST").as_bytes());
    part(template.digest.as_bytes());
    let m = &template.neutral;
    part(bytemuck::cast_slice(&m.positions));
    part(bytemuck::cast_slice(&m.faces.offsets));
    part(bytemuck::cast_slice(&m.faces.vertices));
    for p in &template.parts {
        part(p.name.as_bytes());
        part(bytemuck::cast_slice(&[p.vertices.start, p.vertices.end, p.faces.start, p.faces.end]));
    }
    for b in &template.blendshapes {
        part(b.name.as_bytes());
        part(bytemuck::cast_slice(&b.indices));
        part(bytemuck::cast_slice(&b.deltas));
    }
    for p in poses {
        part(p.name.as_bytes());
        part(bytemuck::cast_slice(&p.weights));
    }
    format!("{:016x}", h.finish())
}

pub(crate) fn file(dir: &Path, key: &str) -> PathBuf {
    dir.join(format!("assembly-v{LAYOUT}-{key}.safetensors"))
}

/// The cache file's bytes.
pub(crate) fn serialize(p: &Prepared, key: &str) -> Result<Vec<u8>, String> {
    let r = &p.reference;
    let poses_mm: Vec<f32> =
        r.poses.iter().flat_map(|m| [m.teeth_lips_max_mm, m.eyeballs_lids_max_mm, m.lash_lid_max_mm, m.lash_lid_mean_mm]).collect();
    let poses_points: Vec<u64> = r.poses.iter().flat_map(|m| [m.teeth_lips_points as u64, m.eyeballs_lids_points as u64]).collect();
    let eyes_mm: Vec<f32> = r.lid_gap_mm.iter().chain(&r.lid_eyeball_mm).copied().collect();
    let rows = |v: &[Vec<f32>]| -> Result<(Vec<usize>, Vec<f32>), String> {
        let n = v.first().map_or(0, Vec::len);
        if v.iter().any(|x| x.len() != n) {
            return Err("tooth depths of unequal lengths".into());
        }
        Ok((vec![v.len(), n], v.concat()))
    };
    let (shapes_shape, shapes) = rows(&p.tooth_depths.shapes)?;
    let (comb_shape, combinations) = rows(&p.tooth_depths.combinations)?;
    let lengths: Vec<u64> = p.lid_clearances.shapes.iter().flat_map(|e| e.each_ref().map(|x| x.len() as u64)).collect();
    let values: Vec<f32> = p.lid_clearances.shapes.iter().flat_map(|e| e.iter().flatten().copied()).collect();
    let n = r.poses.len();
    let tensors: Vec<(&str, Dtype, Vec<usize>, &[u8])> = vec![
        (TENSORS[0], Dtype::F32, vec![n, 4], bytemuck::cast_slice(&poses_mm)),
        (TENSORS[1], Dtype::U64, vec![n, 2], bytemuck::cast_slice(&poses_points)),
        (TENSORS[2], Dtype::F32, vec![4], bytemuck::cast_slice(&eyes_mm)),
        (TENSORS[3], Dtype::F32, shapes_shape, bytemuck::cast_slice(&shapes)),
        (TENSORS[4], Dtype::F32, comb_shape, bytemuck::cast_slice(&combinations)),
        (TENSORS[5], Dtype::U64, vec![p.lid_clearances.shapes.len(), 2], bytemuck::cast_slice(&lengths)),
        (TENSORS[6], Dtype::F32, vec![values.len()], bytemuck::cast_slice(&values)),
    ];
    let data: Vec<&[u8]> = tensors.iter().map(|t| t.3).collect();
    let views = tensors
        .into_iter()
        .map(|(name, dt, shape, data)| TensorView::new(dt, shape, data).map(|t| (name, t)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let names: Vec<&str> = r.poses.iter().map(|m| m.name.as_str()).collect();
    let mut meta: HashMap<String, String> = [
        ("layout", LAYOUT.to_owned()),
        ("key", key.to_owned()),
        ("pose_names", serde_json::to_string(&names).map_err(|e| e.to_string())?),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    meta.insert("content_digest".to_owned(), content_digest(data, &meta));
    safetensors::serialize(views, &Some(meta)).map_err(|e| e.to_string())
}

/// A cache file's contents: `Ok(None)` when it was made for another key or layout,
/// `Err` (what is wrong) when it is damaged.
pub(crate) fn parse(bytes: &[u8], key: &str) -> Result<Option<Prepared>, String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("layout").map(String::as_str) != Some(LAYOUT) || meta.get("key").map(String::as_str) != Some(key) {
        return Ok(None);
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let tensor = |name: &str| st.tensor(name).map_err(|e| format!("{name}: {e}"));
    let views = TENSORS.iter().map(|n| tensor(n)).collect::<Result<Vec<_>, _>>()?;
    let Some(recorded) = meta.get("content_digest") else { return Err("no content digest".into()) };
    let actual = content_digest(views.iter().map(|v| v.data()), &meta);
    if *recorded != actual {
        return Err(format!("its contents changed since it was written (content digest {actual}, recorded {recorded})"));
    }
    let expect = |k: usize, dtype: Dtype, dims: usize| -> Result<(), String> {
        let v = &views[k];
        if v.dtype() != dtype || v.shape().len() != dims {
            return Err(format!("{}: {:?} {:?}, expected {dims} dimensions of {dtype:?}", TENSORS[k], v.dtype(), v.shape()));
        }
        Ok(())
    };
    for (k, dtype, dims) in [(0, Dtype::F32, 2), (1, Dtype::U64, 2), (2, Dtype::F32, 1), (3, Dtype::F32, 2), (4, Dtype::F32, 2), (5, Dtype::U64, 2), (6, Dtype::F32, 1)] {
        expect(k, dtype, dims)?;
    }
    let f32s = |k: usize| -> Vec<f32> { bytemuck::pod_collect_to_vec(views[k].data()) };
    let u64s = |k: usize| -> Vec<u64> { bytemuck::pod_collect_to_vec(views[k].data()) };
    let names: Vec<String> = serde_json::from_str(meta.get("pose_names").ok_or("metadata pose_names missing")?).map_err(|e| e.to_string())?;
    let (poses_mm, poses_points, eyes_mm) = (f32s(0), u64s(1), f32s(2));
    let n = names.len();
    if views[0].shape() != [n, 4] || views[1].shape() != [n, 2] || eyes_mm.len() != 4 {
        return Err(format!("{} pose names, reference tensors {:?} and {:?}", n, views[0].shape(), views[1].shape()));
    }
    let poses = names
        .into_iter()
        .enumerate()
        .map(|(i, name)| PoseMeasure {
            name,
            teeth_lips_max_mm: poses_mm[4 * i],
            teeth_lips_points: poses_points[2 * i] as usize,
            eyeballs_lids_max_mm: poses_mm[4 * i + 1],
            eyeballs_lids_points: poses_points[2 * i + 1] as usize,
            lash_lid_max_mm: poses_mm[4 * i + 2],
            lash_lid_mean_mm: poses_mm[4 * i + 3],
        })
        .collect();
    let reference = Measures { poses, lid_gap_mm: [eyes_mm[0], eyes_mm[1]], lid_eyeball_mm: [eyes_mm[2], eyes_mm[3]] };
    let rows = |k: usize| -> Vec<Vec<f32>> {
        let (n, width) = (views[k].shape()[0], views[k].shape()[1]);
        let v = f32s(k);
        (0..n).map(|i| v[i * width..(i + 1) * width].to_vec()).collect()
    };
    let tooth_depths = ToothDepths { shapes: rows(3), combinations: rows(4) };
    let (lengths, values) = (u64s(5), f32s(6));
    let total = lengths.iter().try_fold(0u64, |a, &b| a.checked_add(b));
    if total != Some(values.len() as u64) {
        return Err(format!("lid clearances: lengths sum to {total:?}, {} values", values.len()));
    }
    let mut at = 0usize;
    let mut take = |len: u64| {
        let v = values[at..at + len as usize].to_vec();
        at += len as usize;
        v
    };
    let shapes = lengths.chunks(2).map(|l| [take(l[0]), take(l[1])]).collect();
    Ok(Some(Prepared { reference, tooth_depths, lid_clearances: LidClearances { shapes } }))
}

/// Reads the cache file: `Ok(None)` when absent or made for another key; `Err` naming
/// the file when it is damaged.
pub(crate) fn read(path: &Path, key: &str) -> Result<Option<Prepared>, String> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: broken assembly cache: cannot read it: {e}", path.display())),
    };
    parse(&bytes, key).map_err(|e| format!("{}: broken assembly cache: {e}", path.display()))
}

/// Writes the cache file atomically (a reader sees the old file or the whole new one).
pub(crate) fn write(path: &Path, p: &Prepared, key: &str) -> Result<(), String> {
    let bytes = serialize(p, key).map_err(|e| format!("{}: {e}", path.display()))?;
    facerig_core::fsutil::write_atomically(path, |w| std::io::Write::write_all(w, &bytes)).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Prepared {
        let pose = |name: &str, x: f32| PoseMeasure {
            name: name.into(),
            teeth_lips_max_mm: x,
            teeth_lips_points: 3,
            eyeballs_lids_max_mm: 2.0 * x,
            eyeballs_lids_points: 7,
            lash_lid_max_mm: 0.25,
            lash_lid_mean_mm: f32::MIN_POSITIVE,
        };
        Prepared {
            reference: Measures { poses: vec![pose("jawOpen", 1.5), pose("smile", -0.0)], lid_gap_mm: [0.1, 0.2], lid_eyeball_mm: [-0.3, 0.4] },
            tooth_depths: ToothDepths { shapes: vec![vec![0.0, 0.5, 1e-9], vec![3.0, 0.0, 0.0]], combinations: vec![vec![0.1, 0.2, 0.3]] },
            lid_clearances: LidClearances { shapes: vec![[vec![0.5, -0.25], vec![1.0]], [Vec::new(), Vec::new()]] },
        }
    }

    fn bits(p: &Prepared) -> String {
        let r = &p.reference;
        format!(
            "{:?}",
            (
                r.poses.iter().map(|m| (&m.name, m.teeth_lips_max_mm.to_bits(), m.teeth_lips_points, m.eyeballs_lids_max_mm.to_bits(), m.eyeballs_lids_points, m.lash_lid_max_mm.to_bits(), m.lash_lid_mean_mm.to_bits())).collect::<Vec<_>>(),
                r.lid_gap_mm.map(f32::to_bits),
                r.lid_eyeball_mm.map(f32::to_bits),
                &p.tooth_depths.shapes.iter().map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()).collect::<Vec<_>>(),
                &p.tooth_depths.combinations.iter().map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()).collect::<Vec<_>>(),
                &p.lid_clearances.shapes.iter().map(|e| e.each_ref().map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())).collect::<Vec<_>>(),
            )
        )
    }

    #[test]
    fn the_cache_gives_back_every_value_bit_for_bit() {
        let p = sample();
        let bytes = serialize(&p, "k1").unwrap();
        assert_eq!(bits(&parse(&bytes, "k1").unwrap().unwrap()), bits(&p));
        // Another key (another template, or changed code): not this cache.
        assert!(parse(&bytes, "k2").unwrap().is_none());
    }

    #[test]
    fn a_damaged_cache_is_refused_saying_so_and_rewritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = file(dir.path(), "k1");
        assert!(read(&path, "k1").unwrap().is_none(), "absent: nothing to read, no error");
        write(&path, &sample(), "k1").unwrap();
        let good = std::fs::read(&path).unwrap();
        // One float changed in place, same size: the last lid clearance.
        let mut bad = good.clone();
        let n = bad.len();
        bad[n - 4..].copy_from_slice(&7.5f32.to_le_bytes());
        std::fs::write(&path, &bad).unwrap();
        let e = read(&path, "k1").err().expect("refused");
        assert!(e.starts_with(&format!("{}: broken assembly cache: its contents changed", path.display())), "{e}");
        for b in [&good[..good.len() / 2], &b"garbage"[..]] {
            std::fs::write(&path, b).unwrap();
            let e = read(&path, "k1").err().expect("refused");
            assert!(e.contains("broken assembly cache"), "{e}");
        }
        // Rewritten over the damaged one, it reads back.
        write(&path, &sample(), "k1").unwrap();
        assert_eq!(bits(&read(&path, "k1").unwrap().unwrap()), bits(&sample()));
    }
}
