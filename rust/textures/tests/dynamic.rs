//! Dynamic textures: influence maps, the softmax extraction, packing, the run-time blend
//! and the set files, on the real template.

use facerig_core::rig::SkinMap;
use facerig_core::template::{CachePolicy, LoadOptions, Template};
use facerig_core::Silent;
use facerig_textures::dynamic::pack::{pack_pairs, unpack_pair};
use facerig_textures::dynamic::{self, extract, BakeOptions, BlendMap, Blender, ExpressionInput, FaceRegion, InfluenceFiles, MapStorage, ShapeInfluence, Units};
use facerig_textures::dynamic::set::{write_map, DynamicSet};
use facerig_textures::Texture;
use glam::Vec3;
use std::collections::BTreeMap;
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        let cache = std::env::temp_dir().join(format!("facerig-dynamic-cache-{}", std::process::id()));
        let t = Template::load(&LoadOptions { cache: CachePolicy::Use, cache_dir: Some(cache.clone()), ..Default::default() }, &Silent).unwrap();
        std::fs::remove_dir_all(&cache).ok();
        t
    })
}

fn region(resolution: usize) -> FaceRegion {
    FaceRegion::new(template(), resolution)
}

/// A small deterministic generator (no external RNG needed for test data).
fn lcg(seed: &mut u64) -> f32 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32) / (1u64 << 24) as f32
}

fn scaled(points: &[Vec3], s: f32) -> Vec<Vec3> {
    let c = points.iter().copied().sum::<Vec3>() / points.len() as f32;
    points.iter().map(|&p| c + (p - c) * s).collect()
}

#[test]
fn influence_is_zero_for_the_neutral_and_one_sided_for_uniform_scaling() {
    let r = region(128);
    let neutral = &template().neutral.positions;
    let lengths = r.rings.mean_lengths(neutral);
    let covered = r.rasterizer().covered();
    assert!(covered.iter().filter(|&&c| c).count() > 128 * 128 / 4, "the face covers the tile");
    for units in [Units::Relative, Units::Centimetres] {
        let same = r.influence(&lengths, neutral, units);
        assert!(same.data.iter().all(|&v| v == 0.0), "{units:?}: the neutral has no influence");

        let shrunk = r.influence(&lengths, &scaled(neutral, 0.9), units);
        let grown = r.influence(&lengths, &scaled(neutral, 1.1), units);
        let (mut rc, mut gs) = (0usize, 0usize);
        for (j, &c) in covered.iter().enumerate() {
            assert_eq!(shrunk.data[2 * j + 1], 0.0, "shrinking stretches nothing");
            assert_eq!(grown.data[2 * j], 0.0, "growing compresses nothing");
            if c {
                if units == Units::Relative {
                    assert!((shrunk.data[2 * j] - 0.1).abs() < 1e-3, "relative compression of a 0.9 scale is 0.1, got {}", shrunk.data[2 * j]);
                    assert!((grown.data[2 * j + 1] - 0.1).abs() < 1e-3);
                }
                rc += (shrunk.data[2 * j] > 0.0) as usize;
                gs += (grown.data[2 * j + 1] > 0.0) as usize;
            }
        }
        let n = covered.iter().filter(|&&c| c).count();
        assert_eq!((rc, gs), (n, n), "{units:?}: every covered texel is compressed / stretched");
    }
}

#[test]
fn softmax_weights_sum_to_one_per_texel() {
    // With every expression's map = 1, T_C = Σ Î = 1 wherever the softmax is defined.
    let (w, k) = (64usize, 7usize);
    let mut seed = 3;
    let infl: Vec<Texture> = (0..k).map(|_| Texture::from_data(w, w, 2, (0..w * w * 2).map(|_| 0.3 * lcg(&mut seed)).collect())).collect();
    let covered = vec![true; w * w];
    for temperature in [1.0, 0.02, 0.001] {
        let out = extract(k, temperature, 0.0, &covered, |i| Ok::<_, ()>(infl[i].clone()), |_| Ok(vec![Texture::filled(w, w, 1, 1.0)])).unwrap();
        let (tc, ts) = &out.maps[0];
        for v in tc.data.iter().chain(&ts.data) {
            assert!((v - 1.0).abs() < 1e-5, "τ {temperature}: weights sum to {v}");
        }
        // The reference is a convex combination of the influences.
        for j in 0..w * w * 2 {
            let hi = infl.iter().map(|t| t.data[j]).fold(0.0f32, f32::max);
            assert!(out.reference.data[j] <= hi + 1e-6);
        }
    }
    // A plain softmax of small numbers is nearly uniform; a small temperature is not.
    let flat = extract(k, 1.0, 0.0, &covered, |i| Ok::<_, ()>(infl[i].clone()), |_| Ok(vec![Texture::filled(w, w, 1, 1.0)])).unwrap();
    let sharp = extract(k, 0.005, 0.0, &covered, |i| Ok::<_, ()>(infl[i].clone()), |_| Ok(vec![Texture::filled(w, w, 1, 1.0)])).unwrap();
    assert!(flat.stats.mean_normalized_entropy[0] > 0.99, "{:?}", flat.stats);
    assert!(sharp.stats.mean_max_weight[0] > 0.8, "{:?}", sharp.stats);
}

/// A blender's inputs: maps (albedo-like RGB in `f32`, and a 1-channel map of half floats,
/// which the blender holds as halves) and localized influence (a box each, zero elsewhere).
fn random_inputs(w: usize, shapes: usize, seed: &mut u64) -> (Vec<BlendMap>, Vec<ShapeInfluence>) {
    let mut tex = |ch: usize, half: bool| {
        Texture::from_data(w, w, ch, (0..w * w * ch).map(|_| if half { (lcg(seed) * 2048.0).floor() / 2048.0 - 0.25 } else { lcg(seed) }).collect())
    };
    let maps = vec![BlendMap::new(tex(3, false), &tex(3, false), &tex(3, false)), BlendMap::new(tex(1, true), &tex(1, true), &tex(1, true))];
    let mut infl = Vec::new();
    for i in 0..shapes {
        let mut t = tex(2, false);
        let (y0, y1) = ((i * 7) % w, ((i * 7) % w + w / 3).min(w));
        let (x0, x1) = ((i * 5) % w, ((i * 5) % w + w / 2).min(w));
        for y in 0..w {
            for x in 0..w {
                if y < y0 || y >= y1 || x < x0 || x >= x1 {
                    t.data[2 * (y * w + x)..2 * (y * w + x) + 2].fill(0.0);
                }
            }
        }
        infl.push(ShapeInfluence::new(&format!("s{i}"), &t));
    }
    (maps, infl)
}

fn random_blender(w: usize, shapes: usize, seed: &mut u64) -> Blender {
    let (maps, infl) = random_inputs(w, shapes, seed);
    Blender::new(maps, infl)
}

#[test]
fn blend_with_zero_weights_is_the_neutral_and_matches_the_equation() {
    let mut seed = 11;
    let (w, n) = (48usize, 9usize);
    let (maps, shapes) = random_inputs(w, n, &mut seed);
    let b = Blender::new(maps.clone(), shapes.clone());
    let zero = b.blend(&vec![0.0; n]);
    for (m, t) in maps.iter().zip(&zero) {
        assert_eq!(t, &m.neutral, "all weights zero give the neutral bit for bit");
    }
    let weights: Vec<f32> = (0..n).map(|i| if i % 3 == 1 { 0.0 } else { lcg(&mut seed) }).collect();
    let out = b.blend(&weights);
    for (m, t) in maps.iter().zip(&out) {
        let ch = t.channels;
        for y in 0..w {
            for x in 0..w {
                let p = y * w + x;
                for q in 0..ch {
                    let mut v = m.neutral.data[p * ch + q];
                    for (s, &a) in shapes.iter().zip(&weights) {
                        let [ic, is] = s.at(x, y);
                        v += a * (ic * m.compress.data[p * ch + q] + is * m.stretch.data[p * ch + q]);
                    }
                    assert!((t.data[p * ch + q] - v).abs() < 1e-4, "texel ({x},{y}) channel {q}: {} vs {v}", t.data[p * ch + q]);
                }
            }
        }
    }
}

/// The per-texel equation in the blend's factored form and order (`a = Σ_i (α_i / 65535)
/// code_i` per channel, then `T_N + (a_c ΔT_C + a_s ΔT_S)`, `T_N` where `a = 0`) on the
/// given maps and codes.
fn per_texel_equation(maps: &[BlendMap], shapes: &[ShapeInfluence], weights: &[f32]) -> Vec<Texture> {
    let w = maps[0].neutral.width;
    let scale = 1.0f32 / 65535.0;
    maps.iter()
        .map(|m| {
            let ch = m.neutral.channels;
            Texture::from_fn(w, m.neutral.height, ch, |x, y, out| {
                let (mut ac, mut asx) = (0.0f32, 0.0f32);
                for (s, &a) in shapes.iter().zip(weights) {
                    if a != 0.0 && y >= s.row0 && y < s.row0 + s.rows && x >= s.col0 && x < s.col0 + s.cols {
                        let i = 2 * ((y - s.row0) * s.cols + x - s.col0);
                        ac += a * scale * s.data[i] as f32;
                        asx += a * scale * s.data[i + 1] as f32;
                    }
                }
                let p = (y * w + x) * ch;
                for (q, o) in out.iter_mut().enumerate() {
                    let n = m.neutral.data[p + q];
                    *o = if ac == 0.0 && asx == 0.0 { n } else { n + (ac * m.compress.data[p + q] + asx * m.stretch.data[p + q]) };
                }
            })
        })
        .collect()
}

fn same_bits(a: &[Texture], b: &[Texture]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(t, u)| t.data.len() == u.data.len() && t.data.iter().zip(&u.data).all(|(x, y)| x.to_bits() == y.to_bits()))
}

/// The blend against the per-texel equation: equal bit for bit, at a size that is no
/// multiple of the tiling (`blend::TILE` columns), with influence that has holes inside its boxes
/// (whole zero tiles, gaps longer than a run's and shorter ones, texels where only one
/// channel is strained), negative and zero weights, and a map held as half floats.
#[test]
fn tiled_blend_equals_the_per_texel_equation_bit_for_bit() {
    let mut seed = 23;
    // Two tile columns, the last a partial one.
    let (w, n) = (dynamic::blend::TILE + 76, 12usize);
    let (maps, mut shapes) = random_inputs(w, n, &mut seed);
    for (k, s) in shapes.iter_mut().enumerate() {
        for y in 0..s.rows {
            for x in 0..s.cols {
                let i = 2 * (y * s.cols + x);
                if (y / (17 + k)) % 2 == 1 || (x / (40 + 3 * k)) % 3 == 2 {
                    s.data[i..i + 2].fill(0);
                } else if (x + y) % 7 < 3 {
                    s.data[i] = 0;
                } else if (x / 5 + k) % 4 == 0 {
                    s.data[i + 1] = 0;
                }
            }
        }
    }
    let b = Blender::new(maps.clone(), shapes.clone());
    assert_eq!(b.map_storage(), [MapStorage::F32, MapStorage::F16], "the half-float map is held as halves");
    let weights: Vec<f32> = (0..n).map(|i| if i % 4 == 1 { 0.0 } else { 2.0 * lcg(&mut seed) - 1.0 }).collect();
    let out = b.blend(&weights);
    assert!(same_bits(&out, &per_texel_equation(&maps, &shapes, &weights)), "the blend differs from the per-texel equation");
    let layout = b.layout();
    let nonzero: usize = shapes.iter().map(|s| s.data.iter().filter(|&&v| v != 0).count()).sum();
    assert_eq!(layout.nonzero_codes, nonzero, "every non-zero code is in a run");
    assert!(layout.patch_codes < nonzero + nonzero / 2, "runs split at long gaps: {} codes read, {nonzero} not zero", layout.patch_codes);
}

/// A sequence of blends into one kept output (which writes only what the active shapes
/// reach and restores the neutral over what the last blend wrote) equals a fresh blend at
/// each step, bit for bit: sparse weights that move between shapes, all weights zero,
/// dense weights, and an output last written by another blender.
#[test]
fn blending_into_a_kept_output_equals_a_fresh_blend_bit_for_bit() {
    let mut seed = 31;
    let (w, n) = (dynamic::blend::TILE + 76, 12usize);
    let b = random_blender(w, n, &mut seed);
    let other = random_blender(w, n, &mut seed);
    let sparse = |on: &[usize], seed: &mut u64| -> Vec<f32> { (0..n).map(|i| if on.contains(&i) { 2.0 * lcg(seed) - 1.0 } else { 0.0 }).collect() };
    let frames = [
        sparse(&[0, 5], &mut seed),
        sparse(&[7], &mut seed),
        vec![0.0; n],
        sparse(&[1, 2, 11], &mut seed),
        (0..n).map(|_| lcg(&mut seed)).collect(),
        sparse(&[3], &mut seed),
    ];
    let mut kept = b.output();
    for (f, weights) in frames.iter().enumerate() {
        b.blend_into(weights, &mut kept);
        assert!(same_bits(kept.maps(), &b.blend(weights)), "frame {f}: the kept output differs from a fresh blend");
    }
    // Another blender's output: its neutral is not this one's, so all of it is rewritten.
    let mut foreign = other.output();
    other.blend_into(&frames[4], &mut foreign);
    b.blend_into(&frames[5], &mut foreign);
    assert!(same_bits(foreign.maps(), &b.blend(&frames[5])), "an output of another blender is rewritten in full");
}

#[test]
fn packing_round_trips() {
    let mut seed = 5;
    let maps: Vec<Texture> = (0..3).map(|_| Texture::from_data(16, 16, 2, (0..512).map(|_| lcg(&mut seed)).collect())).collect();
    let packed = pack_pairs(&maps.iter().collect::<Vec<_>>());
    assert_eq!(packed.len(), 2);
    let [a, b] = unpack_pair(&packed[0]);
    assert_eq!((&a, &b), (&maps[0], &maps[1]));
    let [c, d] = unpack_pair(&packed[1]);
    assert_eq!(&c, &maps[2]);
    assert!(d.data.iter().all(|&v| v == 0.0), "an odd last slot is empty");
}

/// Bake → rig set → blender through files, on the template's own shapes as
/// "expressions" with made-up textures: the blend at weight 0 returns the neutral files,
/// and the blender sees one influence per straining shape.
#[test]
fn bake_and_rig_set_through_files() {
    let t = template();
    let res = 64;
    let r = region(res);
    let dir = tempfile::tempdir().unwrap();
    let neutral = t.neutral.positions.clone();
    let mut seed = 9;
    let mut write = |path: &std::path::Path, kind: SkinMap, bias: f32| {
        let ch = kind.channels();
        let tex = Texture::from_data(res, res, ch, (0..res * res * ch).map(|_| (bias + 0.2 * lcg(&mut seed)).min(1.0)).collect());
        write_map(path, kind, &tex).unwrap();
    };
    let src = dir.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    let mut neutral_maps = BTreeMap::new();
    for kind in SkinMap::ALL {
        let p = src.join(dynamic::set::map_file(kind, None));
        write(&p, kind, 0.3);
        neutral_maps.insert(kind, p);
    }
    let mut expressions = Vec::new();
    for (i, name) in ["jawOpen", "browInnerUp_L", "mouthSmile_L"].iter().enumerate() {
        let shape = t.blendshapes.iter().find(|b| b.name == *name).unwrap();
        let mut p = neutral.clone();
        shape.add_to(&mut p, 1.0);
        let mut maps = BTreeMap::new();
        for kind in SkinMap::ALL {
            let path = src.join(format!("e{i}_{}", dynamic::set::map_file(kind, None)));
            write(&path, kind, 0.5);
            maps.insert(kind, path);
        }
        expressions.push(ExpressionInput { name: name.to_string(), positions: p, maps });
    }
    let bake_dir = dir.path().join("bake");
    std::fs::create_dir_all(&bake_dir).unwrap();
    let m = dynamic::bake(&r, &neutral, &neutral_maps, &expressions, BakeOptions::default(), &bake_dir, &Silent).unwrap();
    assert_eq!(m.expressions.len(), 3);
    let baked = DynamicSet::open(&bake_dir).unwrap();
    assert!(baked.blender().is_err(), "a baked set has no blendshape influence yet");

    let rig_dir = dir.path().join("rig");
    std::fs::create_dir_all(&rig_dir).unwrap();
    let rm = dynamic::rig_set(&r, &baked, &neutral, &t.blendshapes, &rig_dir).unwrap();
    let shapes: Vec<&str> = rm.blendshapes.iter().flat_map(|p| p.shapes.iter().flatten().map(|s| s.as_str())).collect();
    assert!(shapes.contains(&"jawOpen") && shapes.len() > 20 && shapes.len() <= 55, "{} shapes strain the face", shapes.len());
    assert_eq!(rm.blendshape_names.len(), 55);
    let set = DynamicSet::open(&rig_dir).unwrap();
    let blender = set.blender().unwrap();
    // The half EXR maps are held as halves, exactly; the albedo (decoded sRGB) as f32.
    assert_eq!(blender.map_storage(), [MapStorage::F32, MapStorage::F16, MapStorage::F16]);
    let out = blender.blend(&vec![0.0; blender.names().len()]);
    for (kind, o) in SkinMap::ALL.iter().zip(&out) {
        let [n, _, _] = set.read_maps(*kind).unwrap();
        assert_eq!(o, &n, "{kind:?}: weight 0 is the neutral file");
    }
    let jaw = blender.names().iter().position(|s| s == "jawOpen").unwrap();
    let mut w = vec![0.0; blender.names().len()];
    w[jaw] = 1.0;
    let other = (jaw + 3) % w.len();
    w[other] = -0.4;
    let moved = blender.blend(&w);
    assert_ne!(moved[0], out[0], "jawOpen changes the albedo somewhere");
    // What the rig's files hold, through the per-texel equation, bit for bit.
    let maps: Vec<BlendMap> = SkinMap::ALL.iter().map(|&k| {
        let [n, c, s] = set.read_maps(k).unwrap();
        BlendMap::new(n, &c, &s)
    }).collect();
    let mut shapes = Vec::new();
    for p in &set.manifest.blendshapes {
        shapes.extend(dynamic::pack::unpack_shapes(&facerig_textures::io::read_texture(&set.path(&p.file)).unwrap(), &p.shapes));
    }
    assert!(same_bits(&moved, &per_texel_equation(&maps, &shapes, &w)), "the blend of the rig's files differs from the per-texel equation");
    // Bad input: a manifest of another format is refused with its path.
    std::fs::write(rig_dir.join("dynamic.json"), "{\"format\": \"x\"}").unwrap();
    let err = DynamicSet::open(&rig_dir).unwrap_err().to_string();
    assert!(err.contains("dynamic.json"), "{err}");
}

/// The texture networks' path: maps given in memory (here the very values their files read
/// back) bake to the same set, file for file, as the same maps read from their files; a
/// map of the wrong size is refused, naming the expression.
#[test]
fn a_bake_from_maps_in_memory_equals_the_bake_from_their_files() {
    let t = template();
    let res = 32;
    let r = region(res);
    let dir = tempfile::tempdir().unwrap();
    let neutral = t.neutral.positions.clone();
    let mut seed = 21;
    let mut made = |ch: usize, bias: f32| Texture::from_data(res, res, ch, (0..res * res * ch).map(|_| bias + 0.2 * lcg(&mut seed)).collect());
    let src = dir.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    let mut neutral_maps = BTreeMap::new();
    for kind in SkinMap::ALL {
        let p = src.join(dynamic::set::map_file(kind, None));
        write_map(&p, kind, &made(kind.channels(), 0.3)).unwrap();
        neutral_maps.insert(kind, p);
    }
    let mut expressions = Vec::new();
    let mut in_memory = Vec::new();
    for (i, name) in ["jawOpen", "mouthSmile_R"].iter().enumerate() {
        let mut p = neutral.clone();
        t.blendshapes.iter().find(|b| b.name == *name).unwrap().add_to(&mut p, 1.0);
        let mut maps = BTreeMap::new();
        let mut textures = Vec::new();
        for kind in SkinMap::ALL {
            // Values a file cannot hold exactly (sRGB 16-bit, half): the quantization matters.
            let tex = made(kind.channels(), 0.4 + 0.0001234 * i as f32);
            let path = src.join(format!("e{i}_{}", dynamic::set::map_file(kind, None)));
            write_map(&path, kind, &tex).unwrap();
            textures.push(dynamic::set::read_map(&path, kind, res).unwrap());
            maps.insert(kind, path);
        }
        expressions.push(ExpressionInput { name: name.to_string(), positions: p, maps });
        in_memory.push(textures);
    }
    let from_files = dir.path().join("files");
    let from_memory = dir.path().join("memory");
    for d in [&from_files, &from_memory] {
        std::fs::create_dir_all(d).unwrap();
    }
    dynamic::bake(&r, &neutral, &neutral_maps, &expressions, BakeOptions::default(), &from_files, &Silent).unwrap();
    let scans: Vec<_> = expressions.iter().map(ExpressionInput::scan).collect();
    let mut asked = Vec::new();
    dynamic::bake_with(&r, &neutral, &neutral_maps, &scans, |i| {
        asked.push(i);
        Ok(in_memory[i].clone())
    }, InfluenceFiles::PerExpression, BakeOptions::default(), &from_memory, &Silent)
    .unwrap();
    assert_eq!(asked, [0, 1], "each expression's maps are asked for once, in order");
    let mut files: Vec<_> = walk(&from_files);
    files.sort();
    assert!(files.len() >= 3 * 3 + 1 + 2, "{files:?}");
    for f in &files {
        let a = std::fs::read(from_files.join(f)).unwrap();
        let b = std::fs::read(from_memory.join(f)).unwrap_or_else(|e| panic!("{f:?} missing from the in-memory bake: {e}"));
        assert!(a == b, "{f:?} differs between the two bakes");
    }

    let small = dir.path().join("small");
    std::fs::create_dir_all(&small).unwrap();
    // Without the per-expression influence files: the same maps and reference, no
    // influence/ folder, no expressions in the manifest.
    let reference_only = dir.path().join("reference-only");
    std::fs::create_dir_all(&reference_only).unwrap();
    let m = dynamic::bake_with(&r, &neutral, &neutral_maps, &scans, |i| Ok(in_memory[i].clone()), InfluenceFiles::ReferenceOnly, BakeOptions::default(), &reference_only, &Silent).unwrap();
    assert!(m.expressions.is_empty() && !reference_only.join("influence").exists());
    for f in files.iter().filter(|f| !f.starts_with("influence") && !f.ends_with("dynamic.json")) {
        assert!(std::fs::read(from_files.join(f)).unwrap() == std::fs::read(reference_only.join(f)).unwrap(), "{f:?}");
    }

    let err = dynamic::bake_with(&r, &neutral, &neutral_maps, &scans, |_| Ok(vec![Texture::filled(res / 2, res / 2, 3, 0.5); 3]), InfluenceFiles::ReferenceOnly, BakeOptions::default(), &small, &Silent)
        .unwrap_err()
        .to_string();
    assert!(err.contains("jawOpen") && err.contains("albedo"), "{err}");
}

fn walk(root: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![root.to_owned()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_owned());
            }
        }
    }
    out
}

/// Shapes whose influence lies far apart along the same rows (as both brows do), blended
/// into one kept output frame after frame: the blend applies only the active runs' spans
/// of each row and restores the neutral over the rest of what the last frame wrote; each
/// frame is the per-texel equation bit for bit.
#[test]
fn runs_far_apart_in_a_row_blend_into_a_kept_output_as_the_equation() {
    let mut seed = 41;
    let (w, n) = (dynamic::blend::TILE + 76, 4usize);
    let (maps, mut shapes) = random_inputs(w, n, &mut seed);
    // Shape k keeps its influence only in columns [k·250 + 20, k·250 + 120): gaps of 150
    // columns between the shapes' runs in every row they share.
    for (k, s) in shapes.iter_mut().enumerate() {
        for y in 0..s.rows {
            for x in 0..s.cols {
                let col = s.col0 + x;
                if !(k * 250 + 20..k * 250 + 120).contains(&col) {
                    let i = 2 * (y * s.cols + x);
                    s.data[i..i + 2].fill(0);
                }
            }
        }
    }
    let b = Blender::new(maps.clone(), shapes.clone());
    let frames: Vec<Vec<f32>> = [[1.0, 0.0, 0.7, 0.0], [0.0, 0.5, 0.0, -0.8], [0.3, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.9, 0.2, 0.4, 0.6]]
        .iter()
        .map(|f| f.to_vec())
        .collect();
    let mut kept = b.output();
    for (f, weights) in frames.iter().enumerate() {
        b.blend_into(weights, &mut kept);
        assert!(same_bits(kept.maps(), &per_texel_equation(&maps, &shapes, weights)), "frame {f} differs from the per-texel equation");
    }
}
