//! Automatic face landmarks on a raw scan (docs/registration.md, "Automatic landmarks").
//!
//! The scan is ray-cast orthographically (a [`Bvh`] ray query) from directions covering the
//! whole sphere, each with a few in-plane rolls, and MediaPipe's face mesh (the legacy
//! "solutions" models inside the mediapipe 0.10.14 wheel, `python/detect_landmarks.py`,
//! one Python process for all views) finds its 478 points on every view. Each 2D point is
//! lifted to the scan by a ray through it. A similarity from the template to the lifted
//! points, by a table of MediaPipe point → ICT template vertex that was derived the same
//! way on the template (`data/mediapipe_to_ict.json`, `examples/derive_mediapipe_map.rs`),
//! says which view saw the face most frontally and where the face is; a second round of
//! close-up views around that frontal one is detected and lifted, and each point is the
//! medoid of its reliable lifts. The result: template vertex ↔ scan point pairs, the 68
//! Multi-PIE landmarks (where the table has them), and the face's orientation.
//!
//! Without a detector ([`Detector::find`] gives `None`) callers fall back to geometry.

use crate::albedo::bilinear_wrap;
use crate::bvh::Bvh;
use crate::rigid::{umeyama, Similarity};
use crate::scan::area_weighted_normals;
use crate::RegisterError;
use facerig_textures::Texture;
use glam::{DVec3, Quat, Vec2, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

/// MediaPipe's face mesh with irises (`refine_landmarks=True`).
pub const MEDIAPIPE_POINTS: usize = 478;
/// The detector, written to a temporary file when a [`Session`] starts.
pub const DETECTOR_SCRIPT: &str = include_str!("../python/detect_landmarks.py");
/// The MediaPipe → ICT template table shipped with the crate.
pub const EMBEDDED_MAP: &str = include_str!("../data/mediapipe_to_ict.json");
/// A Python executable with mediapipe 0.10.14 (overrides the `.venv-landmarks` search).
pub const PYTHON_ENV: &str = "FACERIG_LANDMARK_PYTHON";
/// The environment `scripts/landmarks-env.sh` creates at the repository root.
pub const VENV_DIR: &str = ".venv-landmarks";
/// What to tell a user when [`Detector::find`] finds nothing.
pub const MISSING_DETECTOR: &str = "no landmark detector (mediapipe): run scripts/landmarks-env.sh (creates .venv-landmarks) or set FACERIG_LANDMARK_PYTHON to a Python with mediapipe 0.10.14; registering from geometry only";

// ---------------------------------------------------------------------------------------
// The detector process

/// A Python interpreter that can run [`DETECTOR_SCRIPT`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Detector {
    pub python: PathBuf,
}

impl Detector {
    /// `$FACERIG_LANDMARK_PYTHON` if set (even if it does not exist: starting it then fails
    /// with its name, rather than silently falling back); else `.venv-landmarks/bin/python`
    /// in the current folder or one above it, or in a folder above the running executable.
    pub fn find() -> Option<Detector> {
        if let Some(p) = std::env::var_os(PYTHON_ENV).filter(|p| !p.is_empty()) {
            return Some(Detector { python: PathBuf::from(p) });
        }
        let mut roots: Vec<PathBuf> = Vec::new();
        if let Ok(d) = std::env::current_dir() {
            roots.extend(d.ancestors().map(Path::to_path_buf));
        }
        if let Ok(exe) = std::env::current_exe() {
            let exe = exe.canonicalize().unwrap_or(exe);
            roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
        }
        roots.into_iter().map(|r| r.join(VENV_DIR).join("bin").join("python")).find(|p| p.is_file()).map(|python| Detector { python })
    }

    /// Starts the detector (imports mediapipe, loads the models).
    pub fn start(&self) -> Result<Session, RegisterError> {
        Session::start(&self.python, false)
    }

    /// [`Detector::start`], with dlib's shape predictor in a second process started beside
    /// it (for [`Session::detect_with`]'s iBUG points): its imports, model load and
    /// detections run on another core while MediaPipe's do.
    pub fn start_with_ibug68(&self) -> Result<Session, RegisterError> {
        Session::start(&self.python, true)
    }
}

/// A temporary folder removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> std::io::Result<TempDir> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
        let name = format!("facerig-detect-{}-{nanos}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed));
        let dir = std::env::temp_dir().join(name);
        std::fs::create_dir_all(&dir)?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One face in one image.
#[derive(Clone, Debug, Deserialize)]
pub struct Face2d {
    /// The face detector's confidence (0 when only the mesh found the face).
    pub score: f64,
    /// [`MEDIAPIPE_POINTS`] points in pixels (x right, y down, pixel centres at +0.5).
    pub points: Vec<[f32; 2]>,
    /// dlib's 68 iBUG points on the same image (its shape predictor trained on iBUG
    /// 300-W: the annotators' own convention), where dlib is installed and its face
    /// detector found the face; only the brows (17–26) are used.
    #[serde(default)]
    pub ibug68: Option<Vec<[f32; 2]>>,
}

/// MediaPipe's eyebrow contours (the face mesh's FACEMESH_*_EYEBROW chains; outer to inner
/// on the subject's right, inner to outer on the left, as iBUG orders 17–21 and 22–26):
/// (iBUG index, upper-chain point, lower-chain point).
pub const MEDIAPIPE_BROWS: [(usize, usize, usize); 10] = [
    (17, 70, 46),
    (18, 63, 53),
    (19, 105, 52),
    (20, 66, 65),
    (21, 107, 55),
    (22, 336, 285),
    (23, 296, 295),
    (24, 334, 282),
    (25, 293, 283),
    (26, 300, 276),
];

#[derive(Deserialize)]
struct Ready {
    mediapipe: String,
    face_oval: Vec<u16>,
}

#[derive(Deserialize)]
struct IbugReady {
    dlib: Option<String>,
}

#[derive(Deserialize)]
struct Batch<T> {
    results: Vec<Option<T>>,
}

fn failed(message: String) -> RegisterError {
    RegisterError::Failed(format!("landmark detection: {message}"))
}

const DETECTOR_NAME: &str = "detect_landmarks.py";
/// The script's argument for its dlib-only server.
const IBUG_SERVER: &str = "--ibug68-server";

/// One Python process running [`DETECTOR_SCRIPT`]: a JSON request a line on its stdin, a
/// JSON line back for each; its stderr goes to a file quoted when it fails.
struct Process {
    child: Child,
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    log: PathBuf,
    name: String,
}

impl Process {
    fn spawn(python: &Path, dir: &TempDir, args: &[&str], log: &str) -> Result<Process, RegisterError> {
        let script = dir.0.join(DETECTOR_NAME);
        let log = dir.0.join(log);
        let stderr = std::fs::File::create(&log).map_err(|e| failed(format!("{}: {e}", log.display())))?;
        let mut child = Command::new(python)
            .arg(&script)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| failed(format!("cannot run {} ({PYTHON_ENV} or {VENV_DIR}): {e}", python.display())))?;
        let stdin = child.stdin.take();
        let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let name = std::iter::once(DETECTOR_NAME).chain(args.iter().copied()).collect::<Vec<_>>().join(" ");
        Ok(Process { child, stdin, stdout, log, name })
    }

    fn stderr_tail(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        let lines: Vec<&str> = s.lines().filter(|l| !l.trim().is_empty()).collect();
        lines[lines.len().saturating_sub(8)..].join("\n")
    }

    fn died(&mut self, what: &str) -> RegisterError {
        let _ = self.child.kill();
        let _ = self.child.wait();
        failed(format!("{what}; {} said:\n{}", self.name, self.stderr_tail()))
    }

    fn read_line(&mut self) -> Result<String, RegisterError> {
        let mut line = String::new();
        match self.stdout.read_line(&mut line) {
            Ok(0) => Err(self.died("the detector exited")),
            Ok(_) => Ok(line),
            Err(e) => Err(self.died(&format!("reading the detector's output: {e}"))),
        }
    }

    fn read<T: serde::de::DeserializeOwned>(&mut self, what: &str) -> Result<T, RegisterError> {
        let line = self.read_line()?;
        serde_json::from_str(&line).map_err(|e| self.died(&format!("bad {what} from the detector ({e}): {line:.200}")))
    }

    fn send(&mut self, request: &str) -> Result<(), RegisterError> {
        let sent = self.stdin.as_mut().map(|s| writeln!(s, "{request}").and_then(|_| s.flush()));
        if !matches!(sent, Some(Ok(()))) {
            return Err(self.died("cannot write to the detector"));
        }
        Ok(())
    }

    /// The results of one request of `count` images.
    fn results<T: serde::de::DeserializeOwned>(&mut self, count: usize) -> Result<Vec<Option<T>>, RegisterError> {
        let batch: Batch<T> = self.read("output")?;
        if batch.results.len() != count {
            return Err(self.died(&format!("{} results for {count} images", batch.results.len())));
        }
        Ok(batch.results)
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        drop(self.stdin.take()); // EOF: the script's loop ends
        for _ in 0..50 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The dlib server: spawned with the MediaPipe one, its ready line read when first asked.
enum IbugServer {
    Starting(Process),
    Ready(Process),
    /// dlib or its model package is not installed where the server runs.
    Missing,
}

/// A running detector: one MediaPipe process for every batch of views, and, when started
/// with [`Detector::start_with_ibug68`], a dlib process beside it.
pub struct Session {
    mediapipe: Process,
    ibug: Option<IbugServer>,
    images: usize,
    /// mediapipe's version as the process reports it.
    pub mediapipe_version: String,
    /// MediaPipe's face-contour points (`FACEMESH_FACE_OVAL`).
    pub face_oval: Vec<u16>,
    /// Seconds from spawn to ready (Python start, imports, model load).
    pub startup_seconds: f64,
    // Last: the processes end (dropped above) before their folder goes.
    dir: TempDir,
}

impl Session {
    fn start(python: &Path, ibug68: bool) -> Result<Session, RegisterError> {
        let t0 = Instant::now();
        let dir = TempDir::new().map_err(|e| failed(format!("temporary folder: {e}")))?;
        let script = dir.0.join(DETECTOR_NAME);
        std::fs::write(&script, DETECTOR_SCRIPT).map_err(|e| failed(format!("{}: {e}", script.display())))?;
        let mut mediapipe = Process::spawn(python, &dir, &[], "stderr.txt")?;
        let ibug = if ibug68 { Some(IbugServer::Starting(Process::spawn(python, &dir, &[IBUG_SERVER], "stderr-dlib.txt")?)) } else { None };
        let ready: Ready = mediapipe.read("first line")?;
        Ok(Session {
            mediapipe,
            ibug,
            images: 0,
            mediapipe_version: ready.mediapipe,
            face_oval: ready.face_oval,
            startup_seconds: t0.elapsed().as_secs_f64(),
            dir,
        })
    }

    /// Detects on every image (RGB, `size × size`, row 0 at the top): MediaPipe only.
    pub fn detect(&mut self, images: &[Image]) -> Result<Vec<Option<Face2d>>, RegisterError> {
        self.detect_with(images, false)
    }

    /// [`Session::detect`], with dlib's iBUG points too when `ibug68` (the close-ups only:
    /// on the search round's 128 views it would triple the detection time) on the faces
    /// MediaPipe found: from the dlib process where the session has one (both processes
    /// work at once), else from the MediaPipe process (which then loads dlib itself).
    pub fn detect_with(&mut self, images: &[Image], ibug68: bool) -> Result<Vec<Option<Face2d>>, RegisterError> {
        let mut paths = Vec::with_capacity(images.len());
        for img in images {
            let p = self.dir.0.join(format!("view{:04}.ppm", self.images));
            self.images += 1;
            img.write_ppm(&p).map_err(|e| failed(format!("{}: {e}", p.display())))?;
            paths.push(p.to_string_lossy().into_owned());
        }
        let list = serde_json::json!(paths).to_string();
        let separate = ibug68 && self.ibug.is_some();
        let request = if ibug68 && !separate { serde_json::json!({ "paths": paths, "ibug68": true }).to_string() } else { list.clone() };
        self.mediapipe.send(&request)?;
        if separate {
            self.ibug_send(&list)?;
        }
        let mut faces: Vec<Option<Face2d>> = self.mediapipe.results(images.len())?;
        for f in faces.iter().flatten() {
            if f.points.len() != MEDIAPIPE_POINTS {
                return Err(self.mediapipe.died(&format!("a face with {} points, not {MEDIAPIPE_POINTS}", f.points.len())));
            }
        }
        if separate {
            let points = self.ibug_results(images.len())?;
            for (face, p) in faces.iter_mut().zip(points) {
                if let Some(face) = face {
                    face.ibug68 = p;
                }
            }
        }
        for p in &paths {
            let _ = std::fs::remove_file(p);
        }
        Ok(faces)
    }

    /// Sends a list of paths to the dlib process, first reading its ready line.
    fn ibug_send(&mut self, list: &str) -> Result<(), RegisterError> {
        if let Some(IbugServer::Starting(mut p)) = self.ibug.take() {
            let ready: IbugReady = p.read("first line")?;
            self.ibug = Some(if ready.dlib.is_some() { IbugServer::Ready(p) } else { IbugServer::Missing });
        }
        match &mut self.ibug {
            Some(IbugServer::Ready(p)) => p.send(list),
            _ => Ok(()),
        }
    }

    fn ibug_results(&mut self, count: usize) -> Result<Vec<Option<Vec<[f32; 2]>>>, RegisterError> {
        match &mut self.ibug {
            Some(IbugServer::Ready(p)) => p.results(count),
            _ => Ok(vec![None; count]),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Rendering

/// An orthographic camera: rays along `dir`, the image plane spanned by `right` and `up`
/// (`right = dir × up`, so the image is not mirrored), `2 half` wide around `center`.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub dir: Vec3,
    pub up: Vec3,
    pub right: Vec3,
    pub center: Vec3,
    pub half: f32,
    pub size: usize,
    /// Rays start this far before `center` (along −dir) and run twice as far.
    pub depth: f32,
}

impl Camera {
    /// `up_hint` is made perpendicular to `dir`.
    pub fn new(dir: Vec3, up_hint: Vec3, center: Vec3, half: f32, size: usize, depth: f32) -> Camera {
        let dir = dir.normalize();
        let mut up = up_hint - dir * dir.dot(up_hint);
        if up.length_squared() < 1e-8 {
            up = dir.any_orthonormal_vector();
        }
        let up = up.normalize();
        Camera { dir, up, right: dir.cross(up), center, half, size, depth }
    }

    /// The size of one pixel in scene units.
    pub fn pixel(&self) -> f32 {
        2.0 * self.half / self.size as f32
    }

    /// The ray through the continuous pixel position (x right, y down).
    pub fn ray(&self, x: f32, y: f32) -> Vec3 {
        let s = self.pixel();
        self.center + self.right * (x * s - self.half) + self.up * (self.half - y * s) - self.dir * self.depth
    }

    /// Where a point falls in the image (continuous pixels).
    pub fn project(&self, p: Vec3) -> Vec2 {
        let d = p - self.center;
        let s = self.pixel();
        Vec2::new((d.dot(self.right) + self.half) / s, (self.half - d.dot(self.up)) / s)
    }
}

/// An RGB image, 8 bits a channel, row 0 at the top.
#[derive(Clone, Debug)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn write_ppm(&self, path: &Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        write!(f, "P6\n{} {}\n255\n", self.width, self.height)?;
        f.write_all(&self.rgb)?;
        f.flush()
    }

    /// Marks points (debug overlays): a 3×3 square of `colour` at each.
    pub fn mark(&mut self, points: &[[f32; 2]], colour: [u8; 3]) {
        for p in points {
            let (cx, cy) = (p[0].floor() as i64, p[1].floor() as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (x, y) = (cx + dx, cy + dy);
                    if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
                        let i = 3 * (y as usize * self.width + x as usize);
                        self.rgb[i..i + 3].copy_from_slice(&colour);
                    }
                }
            }
        }
    }
}

/// Where a ray met the surface.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHit {
    pub point: Vec3,
    /// Interpolated vertex normal (unit; its sign follows the mesh's winding).
    pub normal: Vec3,
    pub triangle: u32,
    /// Ray parameter from the camera's ray origin.
    pub t: f32,
}

/// A mesh ready to be rendered and ray-cast.
pub struct Surface<'a> {
    pub bvh: Bvh,
    triangles: &'a [[u32; 3]],
    normals: Vec<Vec3>,
    uvs: Option<&'a [[Vec2; 3]]>,
    albedo: Option<&'a Texture>,
    /// The bounding sphere of the used vertices (centre of the box).
    pub center: Vec3,
    pub radius: f32,
}

/// Linear albedo of the untextured render (a light skin tone, sRGB ≈ 224, 172, 150).
const SKIN: [f32; 3] = [0.75, 0.41, 0.30];

fn srgb_u8(linear: f32) -> u8 {
    let c = linear.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0 + 0.5) as u8
}

impl<'a> Surface<'a> {
    /// `uvs` (per triangle corner) and `albedo` (linear) colour the render when both are given.
    pub fn new(positions: &[Vec3], triangles: &'a [[u32; 3]], uvs: Option<&'a [[Vec2; 3]]>, albedo: Option<&'a Texture>) -> Surface<'a> {
        let bvh = Bvh::new(positions, triangles);
        let normals = area_weighted_normals(triangles, positions, positions.len());
        let (lo, hi) = triangles
            .iter()
            .flatten()
            .map(|&i| positions[i as usize])
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(a, b), p| (a.min(p), b.max(p)));
        let center = (lo + hi) * 0.5;
        let radius = triangles.iter().flatten().map(|&i| (positions[i as usize] - center).length()).fold(0.0f32, f32::max);
        let uvs = uvs.filter(|u| u.len() == triangles.len());
        Surface { bvh, triangles, normals, uvs, albedo: albedo.filter(|_| uvs.is_some()), center, radius }
    }

    /// Whether [`Surface::new`] with these would render the albedo (a texture coordinate
    /// triple for every triangle, and an albedo), known before the surface is built.
    pub fn would_be_textured(triangles: &[[u32; 3]], uvs: Option<&[[Vec2; 3]]>, albedo: Option<&Texture>) -> bool {
        albedo.is_some() && uvs.is_some_and(|u| u.len() == triangles.len())
    }

    pub fn textured(&self) -> bool {
        self.albedo.is_some()
    }

    /// A camera seeing the whole surface along `dir`.
    pub fn camera(&self, dir: Vec3, up: Vec3, size: usize) -> Camera {
        Camera::new(dir, up, self.center, self.radius * 1.02, size, self.radius * 1.5)
    }

    /// The nearest hit of the camera ray through pixel position (x, y).
    pub fn cast(&self, cam: &Camera, x: f32, y: f32) -> Option<SurfaceHit> {
        let o = cam.ray(x, y);
        let far = 2.0 * cam.depth + 2.0 * self.radius;
        let hit = self.bvh.ray_cast(o, cam.dir, far)?;
        let c = self.bvh.triangle(hit.triangle);
        let b = hit.bary;
        let point = c[0] * b[0] + c[1] * b[1] + c[2] * b[2];
        let tri = self.triangles[hit.triangle as usize];
        let n = self.normals[tri[0] as usize] * b[0] + self.normals[tri[1] as usize] * b[1] + self.normals[tri[2] as usize] * b[2];
        let normal = n.try_normalize().unwrap_or_else(|| (c[1] - c[0]).cross(c[2] - c[0]).normalize_or_zero());
        Some(SurfaceHit { point, normal, triangle: hit.triangle, t: hit.t })
    }

    fn colour(&self, cam: &Camera, hit: &SurfaceHit) -> [u8; 3] {
        let facing = hit.normal.dot(cam.dir).abs();
        match (self.uvs, self.albedo) {
            (Some(uvs), Some(tex)) => {
                let c = self.bvh.triangle(hit.triangle);
                let b = barycentric(c, hit.point);
                let uv = uvs[hit.triangle as usize];
                let at = uv[0] * b[0] + uv[1] * b[1] + uv[2] * b[2];
                let rgb = if tex.channels >= 3 {
                    bilinear_wrap(tex, at)
                } else {
                    let g = single_channel(tex, at);
                    [g; 3]
                };
                let shade = 0.45 + 0.55 * facing;
                rgb.map(|v| srgb_u8(v * shade))
            }
            _ => {
                let shade = 0.08 + 0.92 * facing;
                SKIN.map(|v| srgb_u8(v * shade))
            }
        }
    }

    /// Renders the surface (black background).
    pub fn render(&self, cam: &Camera) -> Image {
        let n = cam.size;
        let mut rgb = vec![0u8; 3 * n * n];
        rgb.par_chunks_mut(3 * n).enumerate().for_each(|(y, row)| {
            for x in 0..n {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                if let Some(hit) = self.cast(cam, px, py) {
                    row[3 * x..3 * x + 3].copy_from_slice(&self.colour(cam, &hit));
                }
            }
        });
        Image { width: n, height: n, rgb }
    }

    /// Lifts 2D points of a view to the surface. A lift is reliable when the surface faces
    /// the camera (|n·v| ≥ 0.3) and the rays 1.5 pixels around it hit the same sheet
    /// (depth within 6 pixels): silhouettes, folds and the background are rejected.
    pub fn lift(&self, cam: &Camera, points: &[[f32; 2]]) -> Vec<Option<Lift>> {
        let px = cam.pixel();
        points
            .par_iter()
            .map(|&[x, y]| {
                let hit = self.cast(cam, x, y)?;
                let facing = hit.normal.dot(cam.dir).abs();
                let mut sheet = true;
                for (dx, dy) in [(-1.5, 0.0), (1.5, 0.0), (0.0, -1.5), (0.0, 1.5)] {
                    match self.cast(cam, x + dx, y + dy) {
                        Some(h) if (h.t - hit.t).abs() <= 6.0 * px => {}
                        _ => sheet = false,
                    }
                }
                Some(Lift { point: hit.point, facing, reliable: sheet && facing >= 0.3 })
            })
            .collect()
    }
}

fn single_channel(t: &Texture, uv: Vec2) -> f32 {
    let x = ((uv.x.rem_euclid(1.0)) * t.width as f32) as usize;
    let y = (((1.0 - uv.y).rem_euclid(1.0)) * t.height as f32) as usize;
    t.texel(x.min(t.width - 1), y.min(t.height - 1))[0]
}

fn barycentric(c: &[Vec3; 3], p: Vec3) -> [f32; 3] {
    let (e0, e1, e2) = (c[1] - c[0], c[2] - c[0], p - c[0]);
    let (d00, d01, d11, d20, d21) = (e0.dot(e0), e0.dot(e1), e1.dot(e1), e2.dot(e0), e2.dot(e1));
    let den = d00 * d11 - d01 * d01;
    if den.abs() < 1e-20 {
        return [1.0, 0.0, 0.0];
    }
    let v = (d11 * d20 - d01 * d21) / den;
    let w = (d00 * d21 - d01 * d20) / den;
    [1.0 - v - w, v, w]
}

/// A 2D point lifted to the surface.
#[derive(Clone, Copy, Debug)]
pub struct Lift {
    pub point: Vec3,
    /// |n·v| at the hit.
    pub facing: f32,
    pub reliable: bool,
}

/// `n` unit directions spread evenly over the sphere (Fibonacci lattice).
pub fn sphere_directions(n: usize) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f32 + 1.0) / n as f32;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f32;
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// The point of `points` with the least summed distance to the others.
pub fn medoid(points: &[Vec3]) -> Option<Vec3> {
    points
        .iter()
        .map(|&p| (p, points.iter().map(|&q| (q - p).length()).sum::<f32>()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(p, _)| p)
}

// ---------------------------------------------------------------------------------------
// The MediaPipe → template table

/// One MediaPipe point the table keeps.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MapPoint {
    /// MediaPipe index (0–477).
    pub mp: u16,
    /// The nearest template vertex on the Face part.
    pub vertex: u32,
    /// The vertex's position in the template (cm).
    pub vertex_position: [f32; 3],
    /// Where the point was lifted to on the template (cm).
    pub lifted: [f32; 3],
    /// Median distance of the per-view lifts to their medoid (mm): the point's stability.
    pub spread_mm: f32,
}

/// How one of the 68 Multi-PIE landmarks is found from MediaPipe points.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MapLandmark {
    /// The MediaPipe point nearest the landmark vertex on the template.
    pub mp: u16,
    /// Landmark vertex − that point's template lift (cm, template frame).
    pub offset: [f32; 3],
    pub distance_mm: f32,
}

/// The table of MediaPipe points → ICT template vertices (`data/mediapipe_to_ict.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TemplateMap {
    /// How the table was made.
    pub generator: String,
    pub mediapipe: String,
    pub template: String,
    /// The template's face centre (cm) and half-size of the close-up views (cm).
    pub face_center: [f32; 3],
    pub face_half: f32,
    pub points: Vec<MapPoint>,
    /// 68 entries (Multi-PIE order); `null` for the jaw line (MediaPipe's face contour is a
    /// silhouette on a 3D scan) and the brows (hair: the template render has none).
    pub landmarks68: Vec<Option<MapLandmark>>,
    /// MediaPipe points left out, and why.
    pub skipped: std::collections::BTreeMap<String, Vec<u16>>,
}

impl TemplateMap {
    /// The table shipped with the crate.
    pub fn embedded() -> TemplateMap {
        serde_json::from_str(EMBEDDED_MAP).expect("data/mediapipe_to_ict.json parses")
    }
}

/// The template's axes: +Y up, +Z out of the face.
pub const TEMPLATE_UP: Vec3 = Vec3::Y;
pub const TEMPLATE_FORWARD: Vec3 = Vec3::Z;

// ---------------------------------------------------------------------------------------
// Detection on a scan

/// Views and sizes of [`detect_landmarks_with`].
#[derive(Clone, Debug)]
pub struct DetectOptions {
    /// Directions of the search round (Fibonacci sphere).
    pub directions: usize,
    /// In-plane rolls per direction (evenly spaced).
    pub rolls: usize,
    /// Pixels of a search view (the whole scan).
    pub search_size: usize,
    /// Pixels of a close-up view (the face).
    pub closeup_size: usize,
    /// Close-up views: (yaw, pitch) in degrees about the face's up and right axes.
    pub closeups: Vec<(f32, f32)>,
    /// Writes the close-ups with their points marked (green: reliable lift, red: not) and the
    /// best search view here, as PPM.
    pub debug_dir: Option<PathBuf>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            directions: 32,
            rolls: 4,
            search_size: 192,
            closeup_size: 320,
            closeups: vec![
                (0.0, 0.0),
                (-10.0, 6.0),
                (10.0, 6.0),
                (-10.0, -6.0),
                (10.0, -6.0),
                (-20.0, 0.0),
                (20.0, 0.0),
                (0.0, -12.0),
                (0.0, 12.0),
                (-30.0, 0.0),
                (30.0, 0.0),
            ],
            debug_dir: None,
        }
    }
}

/// Seconds per stage.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    /// The scan's BVH and normals (beside the detector's start).
    pub setup: f64,
    /// Spawn to the detector's ready line.
    pub detector_start: f64,
    /// The search round's renders (beside the detector's start).
    pub search_render: f64,
    /// Waiting for the detector to be ready after those.
    pub detector_wait: f64,
    pub search_detect: f64,
    pub closeup_render: f64,
    pub closeup_detect: f64,
    pub lift_and_fit: f64,
}

/// Landmarks found on a scan, in the frame of the positions given.
#[derive(Clone, Debug)]
pub struct Detected {
    /// Template vertex ↔ scan point, one per kept MediaPipe point seen reliably.
    pub correspondences: Vec<(u32, Vec3)>,
    /// The 68 Multi-PIE landmarks (template `landmarks()` order); `None` where the table
    /// has no entry (the jaw line 0–16) or the point was not seen reliably. The brows
    /// 17–26 (no table entry: the template render has no eyebrows) are dlib's iBUG points
    /// (medoid over the close-ups, within [`BROW_GATE_CM`] of MediaPipe's brow contours),
    /// on textured renders only; `None` without dlib or an albedo: 51 at most.
    pub landmarks68: Vec<Option<Vec3>>,
    /// Every MediaPipe point's lift (medoid over the close-ups), `None` where unreliable.
    pub mediapipe: Vec<Option<Vec3>>,
    /// Template → input similarity from the correspondences (trimmed Umeyama).
    pub template_to_input: Similarity,
    /// The direction a camera looks along to see the face frontally (= −forward).
    pub view_dir: Vec3,
    /// The face's up (template +Y) in the input frame.
    pub up: Vec3,
    /// The best search view's detector score.
    pub score: f64,
    /// Whether the views were rendered with the scan's albedo (else a plain skin tone on
    /// the shading alone).
    pub textured: bool,
    /// Median residual of the similarity over the correspondences (input units × 10: mm for cm input).
    pub residual_mm: f64,
    /// Images given to the detector.
    pub views_tried: usize,
    /// Search views with a face / close-up views with a face.
    pub faces_found: (usize, usize),
    pub seconds: f64,
    pub timings: Timings,
}

/// A close-up lift of a table point farther than this (cm, template scale) from where the
/// search view's pose puts it is not used.
const LIFT_GATE_CM: f32 = 1.2;
/// A final pair farther than max(4 × median residual, this) (cm) from the fitted pose is dropped.
const PAIR_GATE_CM: f32 = 0.8;
/// A close-up lift of a dlib brow point is used only this near (cm, template scale) to one
/// of MediaPipe's brow-contour points (a sanity gate: a brow's tail reaches about a
/// centimetre past MediaPipe's contour).
pub const BROW_GATE_CM: f32 = 1.5;

/// The search round's cameras: the whole scan from every direction of a Fibonacci sphere,
/// each at evenly spaced in-plane rolls.
fn search_cameras(surface: &Surface, options: &DetectOptions) -> Vec<Camera> {
    let rolls = options.rolls.max(1);
    let mut cams = Vec::with_capacity(options.directions * rolls);
    for d in sphere_directions(options.directions) {
        let up0 = d.any_orthonormal_vector();
        for r in 0..rolls {
            let q = Quat::from_axis_angle(d, r as f32 * std::f32::consts::TAU / rolls as f32);
            cams.push(surface.camera(d, q * up0, options.search_size));
        }
    }
    cams
}

/// A view's face fitted by the template map: pose and how well the lifted points agree.
struct ViewFit {
    pose: Similarity,
    residual: f64,
    inliers: usize,
}

/// Trimmed similarity from template points to lifted points: three rounds, keeping pairs
/// within max(2.5 × median residual, 2 mm).
fn fit_pose(pairs: &[(DVec3, DVec3)]) -> Option<ViewFit> {
    let mut keep: Vec<bool> = vec![true; pairs.len()];
    let mut fit = None;
    for _ in 0..3 {
        let (x, y): (Vec<DVec3>, Vec<DVec3>) = pairs.iter().zip(&keep).filter(|(_, &k)| k).map(|(p, _)| *p).unzip();
        if x.len() < 12 {
            return fit;
        }
        let w = vec![1.0; x.len()];
        let pose = umeyama(&x, &y, &w, true)?;
        let r: Vec<f64> = pairs.iter().map(|(a, b)| (pose.apply_d(*a) - *b).length()).collect();
        let mut sorted = r.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let limit = (2.5 * median).max(0.2);
        for (k, ri) in keep.iter_mut().zip(&r) {
            *k = *ri <= limit;
        }
        fit = Some(ViewFit { pose, residual: median, inliers: keep.iter().filter(|&&k| k).count() });
    }
    fit
}

/// Close-up cameras around a face pose.
pub fn closeup_cameras(pose: &Similarity, map: &TemplateMap, angles: &[(f32, f32)], size: usize, depth: f32) -> Vec<Camera> {
    let forward = pose.rotate(TEMPLATE_FORWARD).normalize();
    let up = pose.rotate(TEMPLATE_UP).normalize();
    let right = forward.cross(up).normalize();
    let center = pose.apply(Vec3::from(map.face_center));
    let half = map.face_half * pose.scale as f32;
    angles
        .iter()
        .map(|&(yaw, pitch)| {
            let q = Quat::from_axis_angle(up, yaw.to_radians()) * Quat::from_axis_angle(right, pitch.to_radians());
            Camera::new(q * -forward, q * up, center, half, size, depth)
        })
        .collect()
}

/// Per MediaPipe point, the medoid of its reliable lifts over `views` (with the spread:
/// median distance of the lifts to it) — `None` where no view lifted it reliably.
pub fn combine_lifts(views: &[Vec<Option<Lift>>]) -> Vec<Option<(Vec3, f32, usize)>> {
    combine_lifts_gated(views, |_, _| true)
}

/// [`combine_lifts`] over the lifts that `gate(point index, lift)` accepts.
pub fn combine_lifts_gated(views: &[Vec<Option<Lift>>], gate: impl Fn(usize, Vec3) -> bool) -> Vec<Option<(Vec3, f32, usize)>> {
    (0..MEDIAPIPE_POINTS)
        .map(|i| {
            let pts: Vec<Vec3> = views.iter().filter_map(|v| v[i]).filter(|l| l.reliable && gate(i, l.point)).map(|l| l.point).collect();
            let m = medoid(&pts)?;
            let mut d: Vec<f32> = pts.iter().map(|p| (*p - m).length()).collect();
            d.sort_by(f32::total_cmp);
            Some((m, d[d.len() / 2], pts.len()))
        })
        .collect()
}

/// Writes a view with its points marked (debugging; errors ignored).
pub fn write_debug(dir: &Path, name: &str, image: &Image, face: &Face2d, lifts: &[Option<Lift>]) {
    let _ = std::fs::create_dir_all(dir);
    let mut img = image.clone();
    let (good, bad): (Vec<[f32; 2]>, Vec<[f32; 2]>) = {
        let (g, b): (Vec<_>, Vec<_>) = face.points.iter().zip(lifts).partition(|(_, l)| l.is_some_and(|l| l.reliable));
        (g.into_iter().map(|p| *p.0).collect(), b.into_iter().map(|p| *p.0).collect())
    };
    img.mark(&bad, [255, 0, 0]);
    img.mark(&good, [0, 255, 0]);
    let _ = img.write_ppm(&dir.join(name));
}

/// Finds landmarks on a scan with the embedded table and default views. `positions_cm`:
/// the scan in cm (any orientation; centring helps nothing but costs nothing);
/// `uvs`/`albedo` colour the renders when both are given (linear albedo).
/// `Ok(None)`: no view showed a face the template table agrees with.
pub fn detect_landmarks(
    detector: &Detector,
    positions_cm: &[Vec3],
    triangles: &[[u32; 3]],
    uvs: Option<&[[Vec2; 3]]>,
    albedo: Option<&Texture>,
    map: &TemplateMap,
) -> Result<Option<Detected>, RegisterError> {
    detect_landmarks_with(detector, positions_cm, triangles, uvs, albedo, map, &DetectOptions::default())
}

/// [`detect_landmarks`] with chosen views.
pub fn detect_landmarks_with(
    detector: &Detector,
    positions_cm: &[Vec3],
    triangles: &[[u32; 3]],
    uvs: Option<&[[Vec2; 3]]>,
    albedo: Option<&Texture>,
    map: &TemplateMap,
    options: &DetectOptions,
) -> Result<Option<Detected>, RegisterError> {
    let t_all = Instant::now();
    let mut timings = Timings::default();
    let mut clock = Instant::now();
    let mut lap = |slot: &mut f64| {
        *slot += clock.elapsed().as_secs_f64();
        clock = Instant::now();
    };
    // Start Python first: its start (interpreter, imports, MediaPipe's models: about 2 s)
    // needs nothing from here, so the BVH build and the whole search round's renders run
    // beside it, and the search round is sent the moment the detector is ready.
    // dlib runs on textured renders only (brows are hair): then in its own process beside
    // MediaPipe's, on the other core.
    let textured = Surface::would_be_textured(triangles, uvs, albedo);
    let (session, surface, cams, images) = std::thread::scope(|s| {
        let starting = s.spawn(|| if textured { detector.start_with_ibug68() } else { detector.start() });
        let surface = Surface::new(positions_cm, triangles, uvs, albedo);
        lap(&mut timings.setup);
        let cams = search_cameras(&surface, options);
        let images: Vec<Image> = cams.iter().map(|c| surface.render(c)).collect();
        lap(&mut timings.search_render);
        let session = starting.join().expect("detector start thread");
        lap(&mut timings.detector_wait);
        (session, surface, cams, images)
    });
    let mut session = session?;
    timings.detector_start = session.startup_seconds;
    let faces = session.detect(&images)?;
    lap(&mut timings.search_detect);
    let found_search = faces.iter().flatten().count();

    let template_pairs = |lifts: &[Option<Lift>]| -> Vec<(DVec3, DVec3)> {
        map.points
            .iter()
            .filter_map(|m| lifts[m.mp as usize].filter(|l| l.reliable).map(|l| (Vec3::from(m.lifted).as_dvec3(), l.point.as_dvec3())))
            .collect()
    };
    // Each face's pose; the best view is the most frontal one among those whose lifted
    // points the template explains (median residual ≤ 6 mm, half the points inliers).
    let mut best: Option<(f64, usize, ViewFit)> = None;
    for (k, (cam, face)) in cams.iter().zip(&faces).enumerate() {
        let Some(face) = face else { continue };
        let lifts = surface.lift(cam, &face.points);
        let pairs = template_pairs(&lifts);
        let Some(fit) = fit_pose(&pairs) else { continue };
        if fit.residual > 0.6 || fit.inliers * 2 < map.points.len() {
            continue;
        }
        let frontal = (-fit.pose.rotate(TEMPLATE_FORWARD).normalize()).dot(cam.dir) as f64;
        let rank = frontal * (0.5 + 0.5 * face.score) * (fit.inliers as f64 / map.points.len() as f64);
        if best.as_ref().is_none_or(|b| rank > b.0) {
            best = Some((rank, k, fit));
        }
    }
    let Some((_, best_view, search_fit)) = best else {
        return Ok(None);
    };
    let score = faces[best_view].as_ref().map(|f| f.score).unwrap_or(0.0);
    if let (Some(dir), Some(face)) = (&options.debug_dir, &faces[best_view]) {
        write_debug(dir, "search_best.ppm", &images[best_view], face, &surface.lift(&cams[best_view], &face.points));
    }
    lap(&mut timings.lift_and_fit);

    // Close-ups around the face, detected and lifted.
    let depth = surface.radius * 2.0 + surface.center.distance(search_fit.pose.apply(Vec3::from(map.face_center)));
    let cams = closeup_cameras(&search_fit.pose, map, &options.closeups, options.closeup_size, depth);
    let images: Vec<Image> = cams.iter().map(|c| surface.render(c)).collect();
    lap(&mut timings.closeup_render);
    let faces = session.detect_with(&images, surface.textured())?;
    lap(&mut timings.closeup_detect);
    let found_closeup = faces.iter().flatten().count();
    let views_tried = options.directions * options.rolls.max(1) + cams.len();
    let mut lifted = Vec::new();
    let mut ibug_lifted: Vec<Vec<Option<Lift>>> = Vec::new();
    for (k, (cam, face)) in cams.iter().zip(&faces).enumerate() {
        let Some(face) = face else { continue };
        let lifts = surface.lift(cam, &face.points);
        if let Some(dir) = &options.debug_dir {
            write_debug(dir, &format!("closeup{k}.ppm"), &images[k], face, &lifts);
        }
        // A close-up whose face disagrees with the search pose (a wrong detection) is dropped.
        match fit_pose(&template_pairs(&lifts)) {
            Some(fit) if fit.residual <= 0.6 => {
                // Brows are hair: only a textured render shows them (dlib ran only then).
                if let Some(points) = face.ibug68.as_ref().filter(|p| p.len() == 68) {
                    ibug_lifted.push(surface.lift(cam, points));
                }
                lifted.push(lifts)
            }
            _ => {}
        }
    }
    if lifted.is_empty() {
        return Ok(None);
    }
    // A table point's lift must fall near where the search pose puts it: a ray through an
    // eyelid's edge into an open eye, or a lip into the mouth, lands centimetres away.
    let mut predicted: Vec<Option<Vec3>> = vec![None; MEDIAPIPE_POINTS];
    for m in &map.points {
        predicted[m.mp as usize] = Some(search_fit.pose.apply(Vec3::from(m.lifted)));
    }
    let gate = LIFT_GATE_CM * search_fit.pose.scale as f32;
    let combined = combine_lifts_gated(&lifted, |i, p| predicted[i].is_none_or(|q| q.distance(p) <= gate));
    let mediapipe: Vec<Option<Vec3>> = combined.iter().map(|c| c.map(|c| c.0)).collect();

    // Pose from the combined points, then each pair corrected for the table's offset from
    // the lifted template point to its vertex, and put back on the surface.
    let pairs: Vec<(DVec3, DVec3)> =
        map.points.iter().filter_map(|m| mediapipe[m.mp as usize].map(|p| (Vec3::from(m.lifted).as_dvec3(), p.as_dvec3()))).collect();
    let Some(fit) = fit_pose(&pairs) else {
        return Ok(None);
    };
    let pose = fit.pose;
    // Pairs the final pose does not explain are dropped (and not used for the 68).
    let limit = (4.0 * fit.residual).max(PAIR_GATE_CM as f64 * pose.scale);
    let mut mediapipe = mediapipe;
    for m in &map.points {
        if let Some(p) = mediapipe[m.mp as usize] {
            if (pose.apply_d(Vec3::from(m.lifted).as_dvec3()) - p.as_dvec3()).length() > limit {
                mediapipe[m.mp as usize] = None;
            }
        }
    }
    let snap = |p: Vec3| surface.bvh.closest(p, f32::INFINITY).map(|h| h.point).unwrap_or(p);
    let correspondences: Vec<(u32, Vec3)> = map
        .points
        .iter()
        .filter_map(|m| {
            let p = mediapipe[m.mp as usize]?;
            let offset = Vec3::from(m.vertex_position) - Vec3::from(m.lifted);
            Some((m.vertex, snap(p + pose.rotate(offset) * pose.scale as f32)))
        })
        .collect();
    let mut landmarks68: Vec<Option<Vec3>> = map
        .landmarks68
        .iter()
        .map(|e| {
            let e = e.as_ref()?;
            let p = mediapipe[e.mp as usize]?;
            Some(snap(p + pose.rotate(Vec3::from(e.offset)) * pose.scale as f32))
        })
        .collect();
    // The brows: dlib's iBUG points, medoid of the close-ups' lifts near MediaPipe's brows.
    let contour: Vec<Vec3> = MEDIAPIPE_BROWS.iter().flat_map(|&(_, u, l)| [mediapipe[u], mediapipe[l]]).flatten().collect();
    let brow_gate = BROW_GATE_CM * pose.scale as f32;
    for &(k, _, _) in &MEDIAPIPE_BROWS {
        let pts: Vec<Vec3> = ibug_lifted
            .iter()
            .filter_map(|v| v[k])
            .filter(|l| l.reliable && contour.iter().any(|q| q.distance(l.point) <= brow_gate))
            .map(|l| l.point)
            .collect();
        if let (Some(p), Some(slot)) = (medoid(&pts), landmarks68.get_mut(k)) {
            *slot = Some(snap(p));
        }
    }
    lap(&mut timings.lift_and_fit);
    if std::env::var_os("FACERIG_REGISTER_PROFILE").is_some() {
        eprintln!("detection: {:.2} s, {timings:?}", t_all.elapsed().as_secs_f64());
    }
    let forward = pose.rotate(TEMPLATE_FORWARD).normalize();
    Ok(Some(Detected {
        correspondences,
        landmarks68,
        mediapipe,
        template_to_input: pose,
        view_dir: -forward,
        up: pose.rotate(TEMPLATE_UP).normalize(),
        score,
        textured: surface.textured(),
        residual_mm: fit.residual * 10.0,
        views_tried,
        faces_found: (found_search, found_closeup),
        seconds: t_all.elapsed().as_secs_f64(),
        timings,
    }))
}
