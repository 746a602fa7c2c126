//! The face region helpers: regularizer weights on a tiny hand-made template, branches,
//! sampling taps against the core's bilinear sampler, personalized shapes.

use facerig_core::geometry_image::UvLayout;
use facerig_core::template::Blendshape;
use facerig_core::{LoadOptions, Silent, Template};
use facerig_nets::face::{
    active_shapes, branches, personalize, regularizer_weights, FaceSpace, BRANCH_A_SIZE,
    STATIC_WEIGHT,
};
use glam::Vec3;
use std::sync::OnceLock;

fn template() -> &'static Template {
    static T: OnceLock<Template> = OnceLock::new();
    T.get_or_init(|| {
        Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template")
    })
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-6 * b.abs().max(1.0)
}

#[test]
fn regularizer_weights_on_a_tiny_hand_made_template() {
    // Three shapes over four vertices (cm). Shape 0 moves v0 by 1 and v1 by 2 (total 3);
    // shape 1 moves v2 by 0.5 (total 0.5); shape 2 moves nothing here (a pupil dilation).
    let deltas = vec![
        vec![
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 2.0, 0.0),
            Vec3::ZERO,
            Vec3::ZERO,
        ],
        vec![Vec3::ZERO, Vec3::ZERO, Vec3::new(0.0, 0.3, 0.4), Vec3::ZERO],
        vec![Vec3::ZERO; 4],
    ];
    let (g, m) = regularizer_weights(&deltas);
    // g_i = λ_g / Σ_x |S_i(x)|, λ_g = the smallest total motion (0.5): max g = 1.
    assert!(close(g[0], 0.5 / 3.0), "g0 {}", g[0]);
    assert!(close(g[1], 1.0), "g1 {}", g[1]);
    assert_eq!(
        g[2], 0.0,
        "a shape that does not move the region is not regularized"
    );
    // m_i(x) = λ_i / |S_i(x)| on moving vertices (max 1), 4 on the others.
    assert!(close(m[0][0], 1.0) && close(m[0][1], 0.5), "{:?}", m[0]);
    assert_eq!(m[0][2], STATIC_WEIGHT);
    assert_eq!(m[0][3], STATIC_WEIGHT);
    assert_eq!(m[1], vec![STATIC_WEIGHT, STATIC_WEIGHT, 1.0, STATIC_WEIGHT]);
    assert_eq!(m[2], vec![0.0; 4]);
    assert_eq!(active_shapes(&deltas), vec![true, true, false]);
}

#[test]
fn branches_take_the_largest_total_motion() {
    let v = 3;
    // 20 shapes; shape k moves one vertex by (k * 7 % 20) cm.
    let deltas: Vec<Vec<Vec3>> = (0..20)
        .map(|k| {
            let mut d = vec![Vec3::ZERO; v];
            d[k % v] = Vec3::X * ((k * 7 % 20) as f32);
            d
        })
        .collect();
    let (a, b) = branches(&deltas);
    assert_eq!(a.len(), BRANCH_A_SIZE);
    assert_eq!(a.len() + b.len(), 20);
    let size = |k: usize| (k * 7 % 20) as f32;
    let smallest_a = a.iter().map(|&k| size(k)).fold(f32::MAX, f32::min);
    let largest_b = b.iter().map(|&k| size(k)).fold(0.0, f32::max);
    assert!(smallest_a > largest_b);
    assert!(
        a.windows(2).all(|w| w[0] < w[1]) && b.windows(2).all(|w| w[0] < w[1]),
        "ascending"
    );
}

#[test]
fn taps_reproduce_the_core_bilinear_sampler() {
    let t = template();
    let layout = UvLayout::face_region(t);
    for r in [64usize, 50] {
        let space = FaceSpace::new(t, r);
        assert_eq!(
            space.sampled_vertices(),
            space.vertex_count(),
            "every face vertex has a face-tile UV"
        );
        // A smooth per-vertex field, rasterized and sampled both ways.
        let values: Vec<Vec3> = t
            .neutral
            .positions
            .iter()
            .map(|p| Vec3::new(p.x.sin(), p.y * 0.1, (p.z * 0.3).cos()))
            .collect();
        let chw = space.rasterize_chw(&values);
        let ours = space.sample_chw(&chw, 0);
        let image = layout.rasterize(&values, r);
        let core = layout.sample(&image);
        assert_eq!(core.len(), ours.len());
        let worst = core
            .iter()
            .map(|(v, s)| {
                (ours[(*v - space.vertices.start) as usize] - *s)
                    .abs()
                    .max_element()
            })
            .fold(0.0, f32::max);
        assert!(worst < 1e-5, "R {r}: max difference {worst}");
        // Tensor form: weights sum to 1 per vertex.
        let (index, weight, width) = space.tap_tensors();
        assert_eq!(index.len(), space.vertex_count() * width);
        for v in 0..space.vertex_count() {
            let s: f32 = weight[v * width..(v + 1) * width].iter().sum();
            assert!((s - 1.0).abs() < 1e-5, "vertex {v}: weights sum to {s}");
        }
    }
}

#[test]
fn personalized_shapes_keep_the_template_support_and_only_large_offsets_elsewhere() {
    let face = 0u32..4;
    let template_shape = Blendshape {
        name: "s".into(),
        indices: vec![1, 2, 7],
        deltas: vec![Vec3::X, Vec3::Y, Vec3::Z],
    };
    let offset = vec![
        Vec3::splat(0.001),
        Vec3::new(0.5, 0.0, 0.0),
        Vec3::ZERO,
        Vec3::new(0.0, 0.0, 0.02),
    ];
    let p = personalize(&template_shape, &face, &offset, 0.005);
    assert_eq!(p.indices, vec![1, 2, 3, 7]);
    assert_eq!(
        p.deltas,
        vec![
            Vec3::new(1.5, 0.0, 0.0),
            Vec3::Y,
            Vec3::new(0.0, 0.0, 0.02),
            Vec3::Z
        ]
    );
}

#[test]
fn identity_coefficients_recover_a_sampled_identity() {
    let t = template();
    let face = t.part("Face").unwrap().vertices.clone();
    // Plain least squares and the networks' MAP fit both recover a sampled identity: on
    // a noiseless face the prior moves the weakest modes' coefficients by ~0.01 σ (0.014
    // here), far less than their spread.
    for (fit, tolerance) in [
        (facerig_core::identity::IdentityFit::new(t, face.clone(), 0.0), 1e-2),
        (facerig_nets::face::identity_fit(t, face.clone()), 2e-2),
    ] {
        let (c, mesh) = facerig_core::identity::sample_identity(t, 11, 1.0);
        let got = fit.fit(t, &mesh.positions).unwrap();
        let worst = c
            .iter()
            .zip(&got.coefficients)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < tolerance, "σ {}: max coefficient error {worst}", fit.residual_sd_cm());
        assert!(got.residual_rms_cm < 1e-3, "residual {}", got.residual_rms_cm);
    }
}

#[test]
fn an_identity_beyond_the_training_range_is_scaled_back_to_its_edge_and_said_so() {
    let t = template();
    let face = t.part("Face").unwrap().vertices.clone();
    let fit = facerig_nets::face::identity_fit(t, face);
    let (_, mesh) = facerig_core::identity::sample_identity(t, 11, 1.0);
    let inside = facerig_nets::face::IdentityInput::of(t, &fit, &mesh.positions).unwrap();
    assert_eq!(inside.shrink, 1.0);
    assert!(inside.warning().is_none());
    assert_eq!(inside.coefficients, inside.estimate.coefficients);
    // 99.9 % of N(0, I_100) draws lie within √χ²(100, 0.999) = 12.22.
    assert!((inside.training_max - 12.22).abs() < 0.02, "{}", inside.training_max);
    // The same face at σ = 2: about twice as far, beyond the range.
    let (_, far) = facerig_core::identity::sample_identity(t, 11, 2.0);
    let out = facerig_nets::face::IdentityInput::of(t, &fit, &far.positions).unwrap();
    assert!(out.estimate.mahalanobis > out.training_max, "{}", out.estimate.mahalanobis);
    let norm = out.coefficients.iter().map(|c| (*c as f64).powi(2)).sum::<f64>().sqrt();
    assert!((norm - out.training_max).abs() < 1e-3 * out.training_max, "{norm}");
    assert!(out.shrink < 0.7);
    let w = out.warning().expect("a warning");
    assert!(w.contains("beyond the networks' training range"), "{w}");
    assert_eq!(out.report(&fit)["beyond_training_range"], true);
    // A broken neutral is a named error.
    let mut bad = mesh.positions.clone();
    bad[5] = glam::Vec3::NAN;
    let e = facerig_nets::face::IdentityInput::of(t, &fit, &bad).unwrap_err().to_string();
    assert!(e.contains("vertex 5 is not finite"), "{e}");
}

#[test]
fn the_low_frequency_step_solves_its_system_and_lowers_the_roughness_of_a_noisy_field() {
    use facerig_nets::smooth::UniformLaplacian;
    let t = template();
    let face = t.part("Face").unwrap().vertices.clone();
    let lap = UniformLaplacian::new(t, face.clone());
    let v = t.vertex_count();
    // A shape's delta plus vertex-wise noise, on the face region.
    let shape = t.blendshapes.iter().find(|b| b.name == "jawOpen").unwrap().dense(v);
    let noisy: Vec<Vec3> = (face.start..face.end)
        .map(|i| shape[i as usize] + 0.02 * Vec3::new(((i * 7919) % 13) as f32 / 13.0 - 0.5, ((i * 104729) % 17) as f32 / 17.0 - 0.5, 0.0))
        .collect();
    assert_eq!(lap.smooth(&noisy, 0.0), noisy);
    let smooth = lap.smooth(&noisy, 1.0);
    let dense = |f: &[Vec3]| {
        let mut d = vec![Vec3::ZERO; v];
        d[face.start as usize..face.end as usize].copy_from_slice(f);
        d
    };
    let (before, after) = (lap.mean_norm(&dense(&noisy)), lap.mean_norm(&dense(&smooth)));
    assert!(after < 0.75 * before, "roughness {before} -> {after}");
    // The minimizer of ‖x − o‖² + μ‖Lx‖² has a lower energy than the input and than a
    // perturbation of itself.
    let mut moved = smooth.clone();
    moved[100] += Vec3::splat(0.01);
    let energy = |x: &[Vec3]| -> f64 {
        // ‖x − o‖² + ‖Lx‖² (μ = 1), with L from the umbrella over the mesh's edges.
        let d = dense(x);
        let mut e: f64 = x.iter().zip(&noisy).map(|(a, b)| (*a - *b).length_squared() as f64).sum();
        let mut ring: Vec<Vec<u32>> = vec![Vec::new(); face.len()];
        for f in 0..t.neutral.face_count() {
            let p = t.neutral.faces.face(f);
            for k in 0..p.len() {
                for (a, b) in [(p[k], p[(k + 1) % p.len()]), (p[(k + 1) % p.len()], p[k])] {
                    if face.contains(&a) && !ring[(a - face.start) as usize].contains(&b) {
                        ring[(a - face.start) as usize].push(b);
                    }
                }
            }
        }
        for (k, n) in ring.iter().enumerate() {
            if !n.is_empty() {
                let m = n.iter().map(|&j| d[j as usize]).sum::<Vec3>() / n.len() as f32;
                e += (d[face.start as usize + k] - m).length_squared() as f64;
            }
        }
        e
    };
    let (e_s, e_o, e_m) = (energy(&smooth), energy(&noisy), energy(&moved));
    assert!(e_s < e_o && e_s < e_m, "energy: smoothed {e_s}, input {e_o}, perturbed {e_m}");
}
