//! Round trip of what the networks regress through a face geometry image, per resolution:
//! the identity offset of sampled identities and the template deltas (mean over shapes),
//! in mm over the face region, and the rasterize + sample time.
use facerig_core::identity::sample_identity;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_nets::face::{face_deltas, FaceSpace};
use glam::Vec3;
fn main() {
    let t = Template::load(&LoadOptions::default(), &Silent).unwrap();
    let face = t.part("Face").unwrap().vertices.clone();
    let deltas = face_deltas(&t, &face);
    for r in [32usize, 64, 96, 128, 256] {
        let s = FaceSpace::new(&t, r);
        let err = |full: &[Vec3], k: &[Vec3]| -> (f64, f32) {
            let img = s.rasterize_chw(full);
            let back = s.sample_chw(&img, 0);
            let e: Vec<f32> = back
                .iter()
                .zip(k)
                .map(|(a, b)| 10.0 * (*a - *b).length())
                .collect();
            (
                e.iter().map(|&x| x as f64).sum::<f64>() / e.len() as f64,
                e.iter().copied().fold(0.0, f32::max),
            )
        };
        let mut id = (0.0, 0.0f32);
        let t0 = std::time::Instant::now();
        for seed in 0..4 {
            let (_, m) = sample_identity(&t, seed, 1.0);
            let off: Vec<Vec3> = m
                .positions
                .iter()
                .zip(&t.neutral.positions)
                .map(|(a, b)| *a - *b)
                .collect();
            let (mean, max) = err(&off, &off[..face.len()]);
            id.0 += mean / 4.0;
            id.1 = id.1.max(max);
        }
        let ms = t0.elapsed().as_secs_f64() * 1000.0 / 4.0;
        let mut sh = (0.0, 0.0f32);
        let mut sh_rel = 0.0;
        let mut full = vec![Vec3::ZERO; t.vertex_count()];
        for d in &deltas {
            full[..face.len()].copy_from_slice(d);
            let (mean, max) = err(&full, d);
            sh.0 += mean / deltas.len() as f64;
            sh.1 = sh.1.max(max);
            let mag = d.iter().map(|v| 10.0 * v.length() as f64).sum::<f64>() / d.len() as f64;
            if mag > 0.0 {
                sh_rel += mean / mag / 53.0;
            }
        }
        println!("R {r:4}: identity offset mean {:.4} max {:.3} mm | template deltas mean {:.4} max {:.3} mm ({:.1}% of mean |S_i|) | {ms:.1} ms/image | sampled {} of {} (max uvs {})",
            id.0, id.1, sh.0, sh.1, 100.0 * sh_rel, s.sampled_vertices(), s.vertex_count(), s.max_uvs());
    }
}
