//! Geometry images: exactness on linear data, and the measured round-trip bounds of
//! docs/foundation.md on the template.

use facerig_core::geometry_image::{bilinear, round_trip_error, UvLayout};
use facerig_core::identity::sample_identity;
use facerig_core::template::CachePolicy;
use facerig_core::{LoadOptions, Silent, Template};
use glam::{Vec2, Vec3};
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        let cache = std::env::temp_dir().join(format!("facerig-gi-cache-{}", std::process::id()));
        let t = Template::load(&LoadOptions { cache: CachePolicy::Use, cache_dir: Some(cache.clone()), ..Default::default() }, &Silent).unwrap();
        std::fs::remove_dir_all(&cache).ok();
        t
    })
}

/// A value that is an affine function of UV is reproduced at every vertex — the chart
/// boundaries included, thanks to the extrapolated margin.
#[test]
fn affine_attributes_round_trip_exactly() {
    let t = template();
    let layout = UvLayout::face_region(t);
    let mut values = vec![Vec3::ZERO; t.vertex_count()];
    let f = |uv: Vec2| Vec3::new(3.0 * uv.x - 1.0, 2.0 * uv.y + 0.5 * uv.x, 7.0);
    for face in t.part("Face").unwrap().faces.clone() {
        for c in t.neutral.faces.corners(face as usize) {
            let v = t.neutral.faces.vertices[c] as usize;
            values[v] = f(t.neutral.uvs[t.neutral.faces.uvs[c] as usize]);
        }
    }
    // The face's two UV charts meet at identical coordinates: no vertex has two UVs,
    // so "affine in UV" is well defined per vertex.
    assert!(layout.seam_vertices().is_empty());
    for r in [64, 256] {
        let (_, worst) = round_trip_error(&layout, &values, r);
        assert!(worst < 1e-4, "R={r}: max error {worst}");
    }
}

#[test]
fn the_face_region_is_the_face_part() {
    let t = template();
    let layout = UvLayout::face_region(t);
    assert_eq!(layout.vertices().len(), 9409);
    assert_eq!(layout.vertices().first(), Some(&0));
    assert_eq!(layout.vertices().last(), Some(&9408));
    let image = layout.rasterize(&t.neutral.positions, 128);
    assert_eq!(image.data.len(), 128 * 128 * 3);
    let covered = image.coverage.iter().filter(|&&c| c == 1).count();
    assert!(covered > 128 * 128 * 9 / 10, "face tile covers {covered} texels");
    // Sampling at a texel centre returns that texel.
    let uv = Vec2::new((10.0 + 0.5) / 128.0, 1.0 - (20.0 + 0.5) / 128.0);
    assert_eq!(bilinear(&image, uv).to_array(), image.texel(10, 20));
}

/// The bounds measured in docs/foundation.md (mm), with a little headroom.
#[test]
fn round_trip_bounds() {
    let t = template();
    let layout = UvLayout::face_region(t);
    let jaw = t.blendshape("jawOpen").unwrap().dense(t.vertex_count());
    let (_, subject) = sample_identity(t, 7, 1.0);
    let offset: Vec<Vec3> = subject.positions.iter().zip(&t.neutral.positions).map(|(a, b)| *a - *b).collect();
    let mm = |(mean, max): (f32, f32)| (mean * 10.0, max * 10.0);
    let (jaw_mean, jaw_max) = mm(round_trip_error(&layout, &jaw, 256));
    assert!(jaw_mean < 0.05 && jaw_max < 1.5, "jawOpen at 256: {jaw_mean} / {jaw_max} mm");
    let (id_mean, _) = mm(round_trip_error(&layout, &offset, 256));
    assert!(id_mean < 0.05, "identity offset at 256: {id_mean} mm");
    // Raw positions are limited by the lid and lip rims' 20× compressed UVs.
    let (n128, _) = mm(round_trip_error(&layout, &t.neutral.positions, 128));
    let (n256, _) = mm(round_trip_error(&layout, &t.neutral.positions, 256));
    let (n512, _) = mm(round_trip_error(&layout, &t.neutral.positions, 512));
    assert!(n256 < 0.25 && n512 < 0.11, "neutral: {n256} / {n512} mm");
    assert!(n128 > n256 && n256 > n512, "error must fall with resolution");
}

/// A texel map resamples any per-vertex attribute exactly as `rasterize` does, for any
/// channel count, and per-triangle values stay constant per triangle.
#[test]
fn texel_map_matches_rasterize() {
    use facerig_core::geometry_image::TexelMap;
    let t = template();
    let layout = UvLayout::face_region(t);
    let map = layout.texel_map(96);
    let image = layout.rasterize(&t.neutral.positions, 96);
    let flat: Vec<f32> = t.neutral.positions.iter().flat_map(|p| p.to_array()).collect();
    assert_eq!(map.interpolate(&layout, &flat, 3, 0.0), image.data);
    assert_eq!(map.coverage, image.coverage);
    let ids: Vec<f32> = (0..layout.triangle_count()).map(|k| k as f32).collect();
    let per = map.per_triangle(&ids, 1, -1.0);
    for (i, &tri) in map.triangle.iter().enumerate() {
        assert_eq!(per[i], if tri == TexelMap::EMPTY { -1.0 } else { tri as f32 });
    }
    // Every texel a chart covers has barycentric weights summing to one.
    assert!(map.weights.iter().zip(&map.coverage).filter(|(_, &c)| c > 0).all(|(w, _)| (w[0] + w[1] + w[2] - 1.0).abs() < 1e-4));
    // Layout triangles know their face: the Face part's faces.
    let faces = t.part("Face").unwrap().faces.clone();
    assert!((0..layout.triangle_count()).all(|k| faces.contains(&layout.triangle_face(k))));
}
