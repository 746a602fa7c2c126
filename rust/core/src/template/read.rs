//! Cold load: stream every file of the source, parse the OBJs in parallel while the
//! archive is still being decompressed, and check each against the neutral's topology.

use super::source::Source;
use super::{RawTemplate, TemplateError, VertexIndices, NEUTRAL_FILE, PUPIL_SHAPES};
use crate::mesh::{obj, Mesh};
use crate::progress::Progress;
use glam::Vec3;
use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::sync::Mutex;

/// Enough of a mesh's topology to tell whether two files share it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Topology {
    vertices: usize,
    uvs: usize,
    faces: usize,
    corners: usize,
    connectivity_hash: u64,
}

impl Topology {
    fn of(mesh: &Mesh) -> Topology {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        mesh.faces.offsets.hash(&mut h);
        mesh.faces.vertices.hash(&mut h);
        mesh.faces.uvs.hash(&mut h);
        Topology {
            vertices: mesh.vertex_count(),
            uvs: mesh.uvs.len(),
            faces: mesh.face_count(),
            corners: mesh.faces.vertices.len(),
            connectivity_hash: h.finish(),
        }
    }

    fn mismatch(&self, reference: &Topology) -> Option<String> {
        let counts = [
            ("vertices", self.vertices, reference.vertices),
            ("texture coordinates", self.uvs, reference.uvs),
            ("faces", self.faces, reference.faces),
            ("face corners", self.corners, reference.corners),
        ];
        for (what, here, there) in counts {
            if here != there {
                return Some(format!("{here} {what} where {NEUTRAL_FILE} has {there}"));
            }
        }
        (self.connectivity_hash != reference.connectivity_hash)
            .then(|| format!("same counts as {NEUTRAL_FILE} but different face connectivity"))
    }
}

struct ParsedObj {
    path: PathBuf,
    positions: Vec<Vec3>,
    topology: Topology,
}

#[derive(Default)]
struct Collected {
    neutral: Option<Mesh>,
    objs: HashMap<String, ParsedObj>,
    vertex_indices: Option<(PathBuf, Vec<u8>)>,
    error: Option<TemplateError>,
}

pub(crate) fn read_source(source: &Source, progress: &dyn Progress) -> Result<RawTemplate, TemplateError> {
    progress.start("reading ICT-FaceKit", source.file_count_hint());
    let collected = Mutex::new(Collected::default());
    rayon::scope(|scope| {
        let result = source.for_each_file(|name, path, bytes| {
            if collected.lock().unwrap().error.is_some() {
                return Ok(()); // a parse already failed; drain quickly
            }
            if name == "vertex_indices.json" {
                collected.lock().unwrap().vertex_indices = Some((path, bytes));
                progress.advance(1);
            } else if name.ends_with(".obj") {
                let collected = &collected;
                scope.spawn(move |_| {
                    let parsed = obj::parse(&bytes, &path);
                    drop(bytes);
                    let mut c = collected.lock().unwrap();
                    match parsed {
                        Err(e) => {
                            c.error.get_or_insert(e.into());
                        }
                        Ok(mesh) => {
                            let stem = name.trim_end_matches(".obj").to_owned();
                            let topology = Topology::of(&mesh);
                            if name == NEUTRAL_FILE {
                                c.neutral = Some(mesh.clone());
                            }
                            c.objs.insert(stem, ParsedObj { path, positions: mesh.positions, topology });
                        }
                    }
                    progress.advance(1);
                });
            } else {
                progress.advance(1);
            }
            Ok(())
        });
        if let Err(e) = result {
            collected.lock().unwrap().error.get_or_insert(e);
        }
    });
    progress.finish();
    let mut c = collected.into_inner().unwrap();
    if let Some(e) = c.error {
        return Err(e);
    }
    assemble(source, &mut c)
}

fn assemble(source: &Source, c: &mut Collected) -> Result<RawTemplate, TemplateError> {
    let missing = |file: &str, why: &'static str| TemplateError::Missing {
        source_path: source.path.clone(),
        file: file.to_owned(),
        why,
    };
    let neutral = c.neutral.take().ok_or_else(|| missing(NEUTRAL_FILE, "the neutral mesh"))?;
    let (vi_path, vi_bytes) = c.vertex_indices.take().ok_or_else(|| missing("vertex_indices.json", "the vertex sets"))?;
    let vertex_indices: VertexIndices = serde_json::from_slice(&vi_bytes)
        .map_err(|e| TemplateError::Invalid { path: vi_path.clone(), message: format!("bad JSON: {e}") })?;
    if vertex_indices.expressions.is_empty() {
        return Err(TemplateError::Invalid { path: vi_path, message: "`expressions` is empty".into() });
    }
    let reference = c.objs[NEUTRAL_FILE.trim_end_matches(".obj")].topology;
    let v = neutral.vertex_count();

    let objs = &mut c.objs;
    let mut take = |stem: &str, why: &'static str| -> Result<Option<Vec<Vec3>>, TemplateError> {
        let Some(parsed) = objs.remove(stem) else {
            return match why {
                "" => Ok(None), // optional: the end of the identity modes
                _ => Err(missing(&format!("{stem}.obj"), why)),
            };
        };
        if let Some(message) = parsed.topology.mismatch(&reference) {
            return Err(TemplateError::Invalid { path: parsed.path, message: format!("not in the template topology: {message}") });
        }
        Ok(Some(parsed.positions))
    };

    let mut expression_names = vertex_indices.expressions.clone();
    expression_names.extend(PUPIL_SHAPES.iter().map(|s| s.to_string()));
    let mut expression_deltas = Vec::with_capacity(expression_names.len() * v);
    for name in &expression_names {
        let shape = take(name, "a blendshape listed in vertex_indices.json")?.unwrap_or_default();
        expression_deltas.extend(shape.iter().zip(&neutral.positions).map(|(s, n)| *s - *n));
    }
    let mut identity_deltas = Vec::new();
    let mut identity_count = 0;
    while let Some(shape) = take(&format!("identity{identity_count:03}"), "")? {
        identity_deltas.extend(shape.iter().zip(&neutral.positions).map(|(s, n)| *s - *n));
        identity_count += 1;
    }
    if identity_count == 0 {
        return Err(missing("identity000.obj", "the first identity mode"));
    }
    Ok(RawTemplate { neutral, expression_names, expression_deltas, identity_count, identity_deltas, vertex_indices })
}
