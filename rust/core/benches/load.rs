//! Load-time benchmarks (docs/foundation.md): reading the template neutral OBJ, a
//! vertex-only binary PLY scan, and the whole template warm (cache) and cold (archive).
//!
//! cargo bench --ignore-rust-version -p facerig-core --bench load

use criterion::{criterion_group, criterion_main, Criterion};
use facerig_core::mesh::{obj, ply, read_mesh};
use facerig_core::template::{CachePolicy, Source};
use facerig_core::{LoadOptions, Silent, Template};
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let cache = tempfile::tempdir().unwrap();
    let archive = Source::locate_default().expect("ICT-FaceKit archive").path;
    let options = |policy| LoadOptions { template: Some(archive.clone()), cache: policy, cache_dir: Some(cache.path().to_owned()) };
    let t = Template::load(&options(CachePolicy::Use), &Silent).unwrap();

    // The neutral as published (an OBJ with UVs and material groups).
    let dir = tempfile::tempdir().unwrap();
    let neutral_obj = dir.path().join("generic_neutral_mesh.obj");
    let mut m = t.neutral.clone();
    m.material_library = Some("ICTFaceModelMaterial.mtl".into());
    facerig_core::mesh::write_mesh(&m, &neutral_obj).unwrap();
    let scan_ply = dir.path().join("scan.ply");
    let mut buf = Vec::new();
    ply::write(&t.neutral, &mut buf, ply::PlyOptions { faces: false, ..Default::default() }).unwrap();
    std::fs::write(&scan_ply, buf).unwrap();

    let mut g = c.benchmark_group("mesh");
    g.bench_function("read neutral OBJ (26,719 v)", |b| b.iter(|| read_mesh(&neutral_obj).unwrap()));
    g.bench_function("parse neutral OBJ from memory", |b| {
        let bytes = std::fs::read(&neutral_obj).unwrap();
        b.iter(|| obj::parse(&bytes, &neutral_obj).unwrap())
    });
    g.bench_function("read vertex-only binary PLY", |b| b.iter(|| read_mesh(&scan_ply).unwrap()));
    g.finish();

    let mut g = c.benchmark_group("template");
    g.bench_function("warm load (cache, 156 meshes)", |b| b.iter(|| Template::load(&options(CachePolicy::Use), &Silent).unwrap()));
    g.sample_size(10).measurement_time(Duration::from_secs(30));
    g.bench_function("cold load (archive, no cache)", |b| b.iter(|| Template::load(&options(CachePolicy::Off), &Silent).unwrap()));
    g.finish();
}

criterion_group!(load, benches);
criterion_main!(load);
