//! A stable (no nightly, no sanitizer runtime) mutation fuzzer for facerig-usd's readers.
//!
//! Each [`Target`] is a reader on bytes with a seed corpus made in code (small valid
//! files of every variant the reader takes) plus the files in `corpus/<target>/` (the
//! regressions: every input that ever crashed a reader). Input `i` of a run is a pure
//! function of `(seed, i)`: a corpus entry picked and 1–8 mutations applied (bit flips,
//! interesting bytes and integers, truncation, deletion, duplication, splices with other
//! entries, numbers in text replaced by NaN / inf / 1e30 / −0 / huge counts, dictionary
//! tokens inserted). So a crash found at exec `i` is replayed by re-deriving input `i`,
//! and the supervisor (src/main.rs) can find the input of an abort (out of memory, stack
//! overflow) or a hang by re-running from its last checkpoint. The fuzzer is blind (no
//! coverage feedback): the dictionaries and number replacement stand in for it.
//!
//! A crash is a panic (caught per input), an abort, or an input running over the hang
//! limit. A reader returning `Err` is the expected outcome for most inputs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// The largest input the mutator makes.
pub const MAX_INPUT: usize = 1 << 20;

pub struct Target {
    pub name: &'static str,
    /// Runs the reader; `true` when it accepted the input.
    pub run: fn(&[u8]) -> bool,
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Tokens worth inserting.
    pub dictionary: &'static [&'static str],
}

const NUMBERS: &[&str] = &[
    "NaN", "nan", "inf", "-inf", "1e30", "-1e30", "1e300", "-0", "0", "-1", "4294967295", "4000000000",
    "18446744073709551615", "2147483648", "999999999999", "1e-45", "3.4e38", "65536", "1", "2", "3",
];

const OBJ_DICT: &[&str] = &["v ", "vt ", "vn ", "f ", "/", "//", "\n", "#", "usemtl ", "mtllib ", "g ", "o ", "s 1", " -1", " 0", "\r\n", "\0"];
const PLY_DICT: &[&str] = &[
    "ply\n", "format ascii 1.0\n", "format binary_little_endian 1.0\n", "format binary_big_endian 1.0\n",
    "element vertex 4000000000\n", "element face 4294967295\n", "property float x\n", "property double y\n",
    "property list uchar int vertex_indices\n", "property list uint uint vertex_indices\n", "property uchar red\n", "property float green\n", "property ushort blue\n",
    "end_header\n", "comment x\n", "\n", " ",
];
const JSON_DICT: &[&str] = &["[", "]", "{", "}", ",", ":", "null", "true", "\"", "[0,0,0]", "\"points\":", "\"vertices\":", "\"landmarks\":", "\"groups\":", "1e999", "n_points:", "version: 1\n", "'shape': (", "'descr': '>f4'", "True", " nan nan nan\n", ";"];
const BIN_DICT: &[&str] = &["\0\0\0\0", "\u{ff}\u{ff}\u{ff}\u{ff}", "IHDR", "IDAT", "IEND", "PLTE", "tRNS", "gAMA", "\x76\x2f\x31\x01", "channels", "compression", "dataWindow", "displayWindow", "lineOrder", "half", "float"];
const TAR_DICT: &[&str] = &["ustar", "ustar  \0", "00000000000", "77777777777", "FaceXModel/", ".obj", "vertex_indices.json", "././@LongLink", "\0"];

fn obj_seeds() -> Vec<Vec<u8>> {
    vec![
        b"# cube\nmtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\ng cube\nusemtl skin\nf 1/1 2/2 3/3 4/4\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 6/3 5/4\nf -1/-1 -2/-2 -3/-3\n".to_vec(),
        b"v 0 0 0 1\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n".to_vec(),
        b"v 0.5 -2.25e-3 1E2\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\no part\ns off\nl 1 2\n".to_vec(),
        b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n".to_vec(),
        b"v 0 0 0 1 0.5 0\nv 1 0 0 0 1 0.25\nv 0 1 0 0.2 0.2 1\nf 1 2 3\n".to_vec(),
    ]
}

fn ply_seeds() -> Vec<Vec<u8>> {
    use facerig_core::mesh::ply::{write, Encoding, PlyOptions};
    let mesh = facerig_core::mesh::obj::parse(&obj_seeds()[0], Path::new("seed.obj")).expect("seed parses");
    let mut out = vec![
        b"ply\nformat ascii 1.0\ncomment seed\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n0 0 0 0 0 1 255\n1 0 0 0 0 1 0\n0 1 0 0 0 1 9\n3 0 1 2\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty ushort blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255 0 65535\n1 0 0 9 99 999\n0 1 0 0 0 0\n3 0 1 2\n".to_vec(),
    ];
    for encoding in [Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian, Encoding::Ascii] {
        for faces in [true, false] {
            let mut b = Vec::new();
            write(&mesh, &mut b, PlyOptions { encoding, faces }).expect("in memory");
            out.push(b);
        }
    }
    out
}

const STL_DICT: &[&str] = &["solid ", "facet normal 0 0 1\n", "outer loop\n", "vertex ", "endloop\n", "endfacet\n", "endsolid\n", "\n", " ", "\0\0\0\0", "\u{ff}\u{ff}\u{ff}\u{ff}"];

fn stl_seeds() -> Vec<Vec<u8>> {
    let mesh = facerig_core::mesh::obj::parse(&obj_seeds()[0], Path::new("seed.obj")).expect("seed parses");
    let mut binary = Vec::new();
    facerig_core::mesh::stl::write(&mesh, &mut binary).expect("in memory");
    let mut solid_header = binary.clone();
    solid_header[..6].copy_from_slice(b"solid ");
    vec![
        binary,
        solid_header,
        b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nfacet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n".to_vec(),
    ]
}

fn texture(w: usize, h: usize, c: usize) -> facerig_textures::Texture {
    facerig_textures::Texture::from_fn(w, h, c, |x, y, t| {
        for (k, v) in t.iter_mut().enumerate() {
            *v = ((x * 7 + y * 3 + k) % 11) as f32 / 10.0;
        }
    })
}

fn png_seeds() -> Vec<Vec<u8>> {
    use facerig_textures::io::png::{encode_png, PngOptions};
    let mut out = Vec::new();
    for (w, h, c) in [(4, 3, 3), (2, 2, 4), (3, 5, 1), (1, 1, 2)] {
        for o in [PngOptions::SRGB8, PngOptions::LINEAR16] {
            out.push(encode_png(&texture(w, h, c), o).expect("encodes"));
        }
    }
    out
}

fn exr_seeds() -> Vec<Vec<u8>> {
    use facerig_textures::io::exr::{encode_exr, ExrCompression, ExrOptions, ExrPrecision};
    let mut out = Vec::new();
    for (w, h, c) in [(4, 3, 3), (2, 2, 4), (3, 2, 1)] {
        for precision in [ExrPrecision::Half, ExrPrecision::Float] {
            for compression in [ExrCompression::None, ExrCompression::Zip, ExrCompression::Piz] {
                out.push(encode_exr(&texture(w, h, c), ExrOptions { precision, compression }).expect("encodes"));
            }
        }
    }
    out
}

fn landmark_seeds() -> Vec<Vec<u8>> {
    let points: Vec<[f64; 3]> = (0..68).map(|i| [i as f64 * 0.5, -(i as f64) * 0.25, 10.0 + i as f64]).collect();
    let ids: Vec<serde_json::Value> = (0..68).map(|i| if i % 9 == 0 { serde_json::Value::Null } else { (i * 31).into() }).collect();
    vec![
        serde_json::to_vec(&points).unwrap(),
        serde_json::to_vec(&serde_json::json!({ "points": points[17..].to_vec() })).unwrap(),
        serde_json::to_vec(&serde_json::json!({ "vertices": ids })).unwrap(),
        include_bytes!("../../../tests/data/real/james/james.ljson").to_vec(),
        // The other formats: iBUG .pts, a CSV table with a header, a .npy of 51 points.
        format!("version: 1\nn_points: 68\n{{\n{}}}\n", points.iter().map(|p| format!("{} {} {}\n", p[0], p[1], p[2])).collect::<String>()).into_bytes(),
        format!("x,y,z\n{}", points.iter().map(|p| format!("{},{},{}\n", p[0], p[1], p[2])).collect::<String>()).into_bytes(),
        {
            let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (51, 3), }";
            let mut b = b"\x93NUMPY\x01\x00".to_vec();
            let padded = format!("{header:<117}\n");
            b.extend((padded.len() as u16).to_le_bytes());
            b.extend(padded.as_bytes());
            b.extend(points[17..].iter().flatten().flat_map(|v| v.to_le_bytes()));
            b
        },
    ]
}

fn weight_names() -> Vec<String> {
    ["jawOpen", "eyeBlink_L", "eyeBlink_R", "mouthSmile_L"].iter().map(|s| s.to_string()).collect()
}

fn weight_seeds() -> Vec<Vec<u8>> {
    vec![
        b"[[0, 0.5, 1, -0.25]]".to_vec(),
        b"[{\"jawOpen\": 1.0, \"eyeBlink_L\": 0.3}, {\"mouthSmile_L\": -2}]".to_vec(),
        b"[[2, -2, 0, 0], {}, [1e-3, 0.999, 1, 1]]".to_vec(),
    ]
}

fn xz(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = xz2::write::XzEncoder::new(Vec::new(), 1);
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "obj",
            run: |b| facerig_core::mesh::obj::parse(b, Path::new("fuzz.obj")).is_ok(),
            seeds: obj_seeds,
            dictionary: OBJ_DICT,
        },
        Target {
            name: "ply",
            run: |b| facerig_core::mesh::ply::parse(b, Path::new("fuzz.ply")).is_ok(),
            seeds: ply_seeds,
            dictionary: PLY_DICT,
        },
        Target {
            name: "stl",
            run: |b| facerig_core::mesh::stl::parse(b, Path::new("fuzz.stl")).is_ok(),
            seeds: stl_seeds,
            dictionary: STL_DICT,
        },
        Target {
            name: "png",
            run: |b| match facerig_textures::io::png::decode_png(b, Path::new("fuzz.png")) {
                Ok((t, _)) => facerig_textures::io::check_albedo_texture(&t, Path::new("fuzz.png")).is_ok(),
                Err(_) => false,
            },
            seeds: png_seeds,
            dictionary: BIN_DICT,
        },
        Target {
            name: "exr",
            run: |b| match facerig_textures::io::exr::decode_exr(b, Path::new("fuzz.exr")) {
                Ok(t) => facerig_textures::io::check_albedo_texture(&t, Path::new("fuzz.exr")).is_ok(),
                Err(_) => false,
            },
            seeds: exr_seeds,
            dictionary: BIN_DICT,
        },
        Target {
            name: "landmarks",
            run: |b| facerig_register::landmarks::parse(b, Path::new("fuzz.json")).is_ok(),
            seeds: landmark_seeds,
            dictionary: JSON_DICT,
        },
        Target {
            name: "weights",
            run: |b| {
                let names = weight_names();
                facerig_core::weights::parse_vectors(b, Path::new("w.json"), &names, facerig_core::weights::OutOfRange::Refuse, &facerig_core::weights::by_exact_name).is_ok()
            },
            seeds: weight_seeds,
            dictionary: JSON_DICT,
        },
        Target {
            name: "cache",
            run: |b| facerig_core::template::fuzzing::read_cache(b).unwrap_or(false),
            seeds: || vec![facerig_core::template::fuzzing::cache_seed()],
            dictionary: &["{", "}", "\"dtype\":\"F32\"", "\"shape\":[4,3]", "\"data_offsets\":[0,48]", "__metadata__", "content_digest", "\0\0\0\0\0\0\0\0"],
        },
        Target {
            name: "archive",
            run: |b| facerig_core::template::fuzzing::read_archive(b).is_ok(),
            seeds: || vec![facerig_core::template::fuzzing::archive_seed()],
            dictionary: TAR_DICT,
        },
        Target {
            name: "archive-xz",
            run: |b| facerig_core::template::fuzzing::read_archive_xz(b).is_ok(),
            seeds: || vec![xz(&facerig_core::template::fuzzing::archive_seed())],
            dictionary: BIN_DICT,
        },
    ]
}

pub fn target(name: &str) -> Option<Target> {
    targets().into_iter().find(|t| t.name == name)
}

/// The regressions kept for a target: `rust/fuzz/corpus/<target>/*`.
pub fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus").join(target)
}

/// Seeds made in code, then the corpus files.
pub fn corpus(t: &Target) -> Vec<Vec<u8>> {
    let mut c = (t.seeds)();
    if let Ok(rd) = std::fs::read_dir(corpus_dir(t.name)) {
        let mut files: Vec<PathBuf> = rd.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()).collect();
        files.sort();
        for f in files {
            if let Ok(b) = std::fs::read(&f) {
                c.push(b);
            }
        }
    }
    c
}

/// Input `i` of the run with `seed`.
pub fn input(t: &Target, corpus: &[Vec<u8>], seed: u64, i: u64) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut b = corpus[rng.random_range(0..corpus.len())].clone();
    let n = 1 + (rng.random::<u32>() % 8).min(rng.random::<u32>() % 8);
    for _ in 0..n {
        mutate(&mut b, &mut rng, corpus, t.dictionary);
    }
    b.truncate(MAX_INPUT);
    b
}

fn range(rng: &mut ChaCha8Rng, len: usize) -> (usize, usize) {
    if len == 0 {
        return (0, 0);
    }
    let a = rng.random_range(0..len);
    let max = (len - a).min(if rng.random_bool(0.8) { 16 } else { len });
    (a, a + rng.random_range(0..=max))
}

fn mutate(b: &mut Vec<u8>, rng: &mut ChaCha8Rng, corpus: &[Vec<u8>], dict: &[&str]) {
    let len = b.len();
    match rng.random_range(0..11) {
        0 if len > 0 => {
            let i = rng.random_range(0..len);
            b[i] ^= 1 << rng.random_range(0..8);
        }
        1 if len > 0 => {
            let i = rng.random_range(0..len);
            b[i] = [0u8, 0xff, 0x7f, 0x80, b'0', b'9', b'-', b'.', b' ', b'\n'][rng.random_range(0..10)];
        }
        2 => b.truncate(rng.random_range(0..=len)),
        3 => {
            let (x, y) = range(rng, len);
            b.drain(x..y);
        }
        4 => {
            let (x, y) = range(rng, len);
            let chunk = b[x..y].to_vec();
            let times = if rng.random_bool(0.9) { 1 } else { rng.random_range(2..64) };
            let at = rng.random_range(0..=len);
            for _ in 0..times {
                b.splice(at..at, chunk.iter().copied());
            }
        }
        5 => {
            let other = &corpus[rng.random_range(0..corpus.len())];
            let (x, y) = range(rng, other.len());
            let at = rng.random_range(0..=len);
            if rng.random_bool(0.5) {
                b.splice(at..at, other[x..y].iter().copied());
            } else {
                let end = (at + (y - x)).min(len);
                b.splice(at..end, other[x..y].iter().copied());
            }
        }
        6 if len > 0 => {
            let ints: [u64; 9] = [0, u64::MAX, u32::MAX as u64, 4_000_000_000, 0x8000_0000, 0x7fff_ffff, 1 << 16, 255, 1 << 40];
            let v = ints[rng.random_range(0..ints.len())];
            let width = [1usize, 2, 4, 8][rng.random_range(0..4)];
            let bytes = if rng.random_bool(0.5) { v.to_le_bytes() } else { v.to_be_bytes() };
            let bytes: Vec<u8> = if rng.random_bool(0.5) { bytes[..width].to_vec() } else { bytes[8 - width..].to_vec() };
            let at = rng.random_range(0..len);
            let end = (at + width).min(len);
            b.splice(at..end, bytes);
        }
        7 | 8 if len > 0 => {
            // Replace the number under a random position (or the next one) in text.
            let start = rng.random_range(0..len);
            let is_num = |c: u8| c.is_ascii_digit() || c == b'.' || c == b'-' || c == b'e' || c == b'E' || c == b'+';
            if let Some(off) = b[start..].iter().position(|&c| c.is_ascii_digit()) {
                let mut x = start + off;
                while x > 0 && is_num(b[x - 1]) {
                    x -= 1;
                }
                let mut y = start + off;
                while y < len && is_num(b[y]) {
                    y += 1;
                }
                let num = NUMBERS[rng.random_range(0..NUMBERS.len())];
                b.splice(x..y, num.bytes());
            }
        }
        _ => {
            let tok = if rng.random_bool(0.7) || dict.is_empty() { NUMBERS[rng.random_range(0..NUMBERS.len())] } else { dict[rng.random_range(0..dict.len())] };
            let at = rng.random_range(0..=len);
            b.splice(at..at, tok.bytes());
        }
    }
}

/// One exec: `Err(panic message)` on a panic.
pub fn exec(t: &Target, input: &[u8]) -> Result<bool, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (t.run)(input))).map_err(|p| {
        p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_else(|| "panic".into())
    })
}

/// Silences the default panic message (a run catches panics by the thousand).
pub fn quiet_panics() {
    std::panic::set_hook(Box::new(|_| {}));
}

#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub execs: u64,
    pub accepted: u64,
    pub crashes: Vec<(u64, String)>,
    pub seconds: f64,
}

/// Runs inputs `start..start + count` (stopping early at `deadline`), calling `progress`
/// every 4096 execs with the next index.
pub fn run(t: &Target, corpus: &[Vec<u8>], seed: u64, start: u64, count: u64, deadline: Option<std::time::Instant>, mut on_crash: impl FnMut(u64, &[u8], &str), mut progress: impl FnMut(u64)) -> Stats {
    let t0 = std::time::Instant::now();
    let mut s = Stats::default();
    for i in start..start.saturating_add(count) {
        let b = input(t, corpus, seed, i);
        match exec(t, &b) {
            Ok(true) => s.accepted += 1,
            Ok(false) => {}
            Err(msg) => {
                on_crash(i, &b, &msg);
                s.crashes.push((i, msg));
            }
        }
        s.execs += 1;
        if s.execs % 4096 == 0 {
            progress(i + 1);
            if deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                break;
            }
        }
    }
    s.seconds = t0.elapsed().as_secs_f64();
    s
}
