//! Deformation transfer (Sumner & Popović 2004) between meshes in correspondence.
//!
//! Source: the template neutral `S_0` and a template expression `S_i`. For every
//! triangle (quads split) the source deformation gradient is `Q_t = Ṽ_t V_t⁻¹`, with
//! `V = [v1 − v0, v2 − v0, n/√|n|]`, `n = (v1 − v0) × (v2 − v0)` (the fourth vertex
//! along the normal) on `S_0`, and `Ṽ` the same on `S_i`.
//!
//! Target: the subject neutral `T_0`. The transferred shape `x` minimises
//! `E(x) = Σ_t a_t ‖E_t(x) W_t⁺ − Q_t‖²_F`, with `W_t` the two edges of triangle `t` on
//! `T_0`, `W⁺ = (WᵀW)⁻¹Wᵀ`, `E_t(x)` the same edges on `x` and `a_t` the triangle's area
//! on `T_0` (the vertex-only form of the energy: the target's fourth vertex is
//! eliminated, so the unknowns are the vertices). The normal equations
//! `K x = Σ_t a_t G_tᵀ Q_t` share one matrix `K = Σ_t a_t G_tᵀ G_t` (a cotangent
//! Laplacian) for the three coordinates and every shape.
//!
//! Anchoring: `K` is singular (translations); the anchor vertices are fixed (hard
//! constraints, eliminated), and the free block `K_FF` is factored once per subject by
//! faer's sparse Cholesky (AMD ordering) and reused for all 55 shapes (all 165 right-hand
//! sides in one solve). [`DtSetup::from_template`] anchors the vertices of the solved
//! region that no template shape moves (back of the head and neck), at the subject
//! neutral plus the template delta there, which is zero: the result cannot drift.
//!
//! Parts outside the solved region (eyeballs, teeth, gums and tongue, lacrimal fluid,
//! eye blend and occlusion, lashes) get the template delta unchanged (delta transfer),
//! until the assembly stage drives them from the face (docs/design.md#assembly).

use crate::triangles::{area, d, frame, frame_of};
use crate::FitError;
use facerig_core::template::Blendshape;
use facerig_core::Template;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use faer::Side;
use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;

/// The template parts deformation transfer solves; the others get the template delta.
pub const DT_PARTS: [&str; 5] = ["Face", "HeadNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight"];

/// Triangles below this area (cm²) on either neutral are left out of the energy.
const MIN_AREA: f64 = 1e-12;

/// What deformation transfer solves: the triangles (vertex indices into the full mesh)
/// and the anchored vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct DtSetup {
    pub triangles: Vec<[u32; 3]>,
    pub anchors: Vec<u32>,
}

impl DtSetup {
    /// The faces of [`DT_PARTS`] (contiguous: faces 0–14033, vertices 0–14061), fan
    /// triangulated; anchors are their vertices that none of the 55 cleaned template
    /// shapes moves (763 vertices of the head and neck, 3 of the eye sockets).
    pub fn from_template(template: &Template) -> DtSetup {
        let (mut first, mut end) = (usize::MAX, 0);
        for name in DT_PARTS {
            let p = template.part(name).expect("template part");
            first = first.min(p.faces.start as usize);
            end = end.max(p.faces.end as usize);
        }
        let triangles = crate::triangulate(&template.neutral.faces, first..end);
        let v = template.vertex_count();
        let mut moved = vec![false; v];
        for b in &template.blendshapes {
            b.indices.iter().for_each(|&i| moved[i as usize] = true);
        }
        let mut in_region = vec![false; v];
        triangles.iter().flatten().for_each(|&i| in_region[i as usize] = true);
        let anchors = (0..v as u32).filter(|&i| in_region[i as usize] && !moved[i as usize]).collect();
        DtSetup { triangles, anchors }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Slot {
    Outside,
    Free(u32),
    Anchor(u32),
}

/// Deformation transfer from the template onto one subject, factored once.
pub struct Transfer {
    vertex_count: usize,
    triangles: Vec<[u32; 3]>,
    /// `V_t⁻¹` on the template neutral (source reference).
    template_inverse: Vec<DMat3>,
    /// `V_t⁻¹` on the subject neutral (for gradients of subject meshes).
    subject_inverse: Vec<DMat3>,
    /// Rows of `G_t` (one per triangle corner): `∇x_c ≈ Σ_j x_{j,c} ops[t][j]`.
    ops: Vec<[DVec3; 3]>,
    areas: Vec<f64>,
    template_neutral: Vec<Vec3>,
    subject_neutral: Vec<DVec3>,
    slots: Vec<Slot>,
    free: Vec<u32>,
    anchors: Vec<u32>,
    /// Entries of `K_FC`: (free row, anchor column, value).
    coupling: Vec<(u32, u32, f64)>,
    llt: Llt<usize, f64>,
}

impl Transfer {
    /// The template's setup ([`DtSetup::from_template`]) onto `subject_neutral`.
    pub fn for_template(template: &Template, subject_neutral: &[Vec3]) -> Result<Transfer, FitError> {
        Transfer::new(&template.neutral.positions, subject_neutral, &DtSetup::from_template(template))
    }

    /// Builds and factors the system for one subject.
    pub fn new(template_neutral: &[Vec3], subject_neutral: &[Vec3], setup: &DtSetup) -> Result<Transfer, FitError> {
        let v = template_neutral.len();
        if subject_neutral.len() != v {
            return Err(FitError::Dimension(format!(
                "subject neutral has {} vertices, the template {v}",
                subject_neutral.len()
            )));
        }
        if template_neutral.iter().chain(subject_neutral).any(|p| !p.is_finite()) {
            return Err(FitError::NotFinite("a neutral mesh"));
        }
        if let Some(&bad) = setup.triangles.iter().flatten().chain(&setup.anchors).find(|&&i| i as usize >= v) {
            return Err(FitError::Dimension(format!("setup names vertex {bad}, the meshes have {v}")));
        }
        let subject: Vec<DVec3> = subject_neutral.iter().map(|&p| d(p)).collect();

        // Per-triangle operators; degenerate triangles are left out.
        let mut triangles = Vec::with_capacity(setup.triangles.len());
        let mut template_inverse = Vec::with_capacity(setup.triangles.len());
        let mut subject_inverse = Vec::with_capacity(setup.triangles.len());
        let mut ops = Vec::with_capacity(setup.triangles.len());
        let mut areas = Vec::with_capacity(setup.triangles.len());
        for &t in &setup.triangles {
            let [p0, p1, p2] = t.map(|i| subject[i as usize]);
            let a = area(p0, p1, p2);
            let s = t.map(|i| d(template_neutral[i as usize]));
            if a <= MIN_AREA || area(s[0], s[1], s[2]) <= MIN_AREA {
                continue;
            }
            let (e1, e2) = (p1 - p0, p2 - p0);
            let (g11, g12, g22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
            let det = g11 * g22 - g12 * g12;
            let r1 = (g22 * e1 - g12 * e2) / det;
            let r2 = (g11 * e2 - g12 * e1) / det;
            triangles.push(t);
            ops.push([-(r1 + r2), r1, r2]);
            areas.push(a);
            template_inverse.push(frame(s[0], s[1], s[2]).inverse());
            subject_inverse.push(frame(p0, p1, p2).inverse());
        }

        // Free and anchored vertices.
        let mut slots = vec![Slot::Outside; v];
        let mut anchors = Vec::new();
        for &a in &setup.anchors {
            if slots[a as usize] == Slot::Outside {
                slots[a as usize] = Slot::Anchor(anchors.len() as u32);
                anchors.push(a);
            }
        }
        let mut free = Vec::new();
        for &i in triangles.iter().flatten() {
            if slots[i as usize] == Slot::Outside {
                slots[i as usize] = Slot::Free(0);
            }
        }
        for (i, s) in slots.iter_mut().enumerate() {
            if *s == Slot::Free(0) {
                *s = Slot::Free(free.len() as u32);
                free.push(i as u32);
            }
        }
        check_anchored(&triangles, &slots, v)?;

        // K = Σ a_t G_tᵀ G_t, split into K_FF (lower triangle) and K_FC.
        let mut kff = Vec::with_capacity(triangles.len() * 6);
        let mut coupling = Vec::new();
        for (k, t) in triangles.iter().enumerate() {
            for (j, &vj) in t.iter().enumerate() {
                for (l, &vl) in t.iter().enumerate() {
                    let val = areas[k] * ops[k][j].dot(ops[k][l]);
                    match (slots[vj as usize], slots[vl as usize]) {
                        (Slot::Free(r), Slot::Free(c)) if r >= c => kff.push(Triplet::new(r as usize, c as usize, val)),
                        (Slot::Free(r), Slot::Anchor(c)) => coupling.push((r, c, val)),
                        _ => {}
                    }
                }
            }
        }
        coupling.sort_unstable_by_key(|&(r, c, _)| (r, c));
        coupling.dedup_by(|b, a| {
            if a.0 == b.0 && a.1 == b.1 {
                a.2 += b.2;
                true
            } else {
                false
            }
        });
        let n = free.len();
        let k = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &kff)
            .map_err(|e| FitError::Invalid(format!("deformation transfer matrix: {e:?}")))?;
        let llt = k
            .sp_cholesky(Side::Lower)
            .map_err(|e| FitError::NotPositiveDefinite(format!("deformation transfer matrix ({n} free vertices): {e:?}")))?;

        Ok(Transfer {
            vertex_count: v,
            triangles,
            template_inverse,
            subject_inverse,
            ops,
            areas,
            template_neutral: template_neutral.to_vec(),
            subject_neutral: subject,
            slots,
            free,
            anchors,
            coupling,
            llt,
        })
    }

    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    /// The triangles in the energy (degenerate ones left out).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The anchored vertices, in the order `transfer_anchored` takes their positions.
    pub fn anchors(&self) -> &[u32] {
        &self.anchors
    }

    /// Vertices solved (not anchored).
    pub fn free_vertices(&self) -> &[u32] {
        &self.free
    }

    /// Whether a vertex is in the solved region (free or anchored).
    pub fn in_region(&self, vertex: u32) -> bool {
        self.slots[vertex as usize] != Slot::Outside
    }

    /// Triangle areas on the subject neutral (the energy's weights).
    pub fn areas(&self) -> &[f64] {
        &self.areas
    }

    pub fn subject_neutral(&self) -> Vec<Vec3> {
        self.subject_neutral.iter().map(|p| p.as_vec3()).collect()
    }

    /// Deformation gradients `Ṽ_t V_t⁻¹` of `positions` relative to the template neutral,
    /// one per triangle of [`Transfer::triangles`].
    pub fn template_gradients(&self, positions: &[Vec3]) -> Vec<DMat3> {
        self.triangles.iter().zip(&self.template_inverse).map(|(&t, inv)| frame_of(positions, t) * *inv).collect()
    }

    /// Deformation gradients of `positions` relative to the subject neutral.
    pub fn subject_gradients(&self, positions: &[Vec3]) -> Vec<DMat3> {
        self.triangles.iter().zip(&self.subject_inverse).map(|(&t, inv)| frame_of(positions, t) * *inv).collect()
    }

    /// The template gradient of one triangle for a template delta (dense).
    pub(crate) fn template_gradient_of_delta(&self, delta: &[Vec3], tri: usize) -> DMat3 {
        let p = self.triangles[tri].map(|i| d(self.template_neutral[i as usize] + delta[i as usize]));
        frame(p[0], p[1], p[2]) * self.template_inverse[tri]
    }

    pub(crate) fn subject_gradient_at(&self, positions: &[Vec3], tri: usize) -> DMat3 {
        frame_of(positions, self.triangles[tri]) * self.subject_inverse[tri]
    }

    /// Transfers a template expression (full positions, the template's topology) to the
    /// subject: the subject's expression, full positions. Anchors are placed at the
    /// subject neutral plus the template delta; vertices outside the region get the
    /// template delta.
    pub fn transfer(&self, template_expression: &[Vec3]) -> Vec<Vec3> {
        let delta: Vec<Vec3> = template_expression.iter().zip(&self.template_neutral).map(|(e, n)| *e - *n).collect();
        let out = self.transfer_delta(&delta);
        out.iter().zip(&self.subject_neutral).map(|(d, p)| (p + d.as_dvec3()).as_vec3()).collect()
    }

    /// As [`Transfer::transfer`], with the anchors placed at `anchor_positions` (in the
    /// order of [`Transfer::anchors`]) instead.
    pub fn transfer_anchored(&self, template_expression: &[Vec3], anchor_positions: &[Vec3]) -> Result<Vec<Vec3>, FitError> {
        if anchor_positions.len() != self.anchors.len() || template_expression.len() != self.vertex_count {
            return Err(FitError::Dimension(format!(
                "{} anchor positions for {} anchors, {} expression vertices for {}",
                anchor_positions.len(),
                self.anchors.len(),
                template_expression.len(),
                self.vertex_count
            )));
        }
        let q = self.template_gradients(template_expression);
        let delta = self.solve(
            1,
            |_, t| q[t],
            |_, a| d(anchor_positions[a]),
            |_, i| template_expression[i] - self.template_neutral[i],
        );
        Ok(delta[0].iter().zip(&self.subject_neutral).map(|(d, p)| (p + d.as_dvec3()).as_vec3()).collect())
    }

    /// Transfers a template delta (dense, one per vertex) to a subject delta.
    pub fn transfer_delta(&self, template_delta: &[Vec3]) -> Vec<Vec3> {
        self.transfer_deltas(&[template_delta]).pop().unwrap()
    }

    /// Transfers many dense template deltas at once (one factorization, one solve).
    pub fn transfer_deltas(&self, template_deltas: &[&[Vec3]]) -> Vec<Vec<Vec3>> {
        self.solve(
            template_deltas.len(),
            |s, t| self.template_gradient_of_delta(template_deltas[s], t),
            |s, a| self.subject_neutral[self.anchors[a] as usize] + d(template_deltas[s][self.anchors[a] as usize]),
            |s, i| template_deltas[s][i],
        )
    }

    /// Transfers the template's sparse blendshapes: dense subject deltas, one per shape.
    pub fn transfer_shapes(&self, shapes: &[Blendshape]) -> Vec<Vec<Vec3>> {
        let dense: Vec<Vec<Vec3>> = shapes.par_iter().map(|b| b.dense(self.vertex_count)).collect();
        let refs: Vec<&[Vec3]> = dense.iter().map(Vec::as_slice).collect();
        self.transfer_deltas(&refs)
    }

    /// The general solve: `count` shapes, each given by its target gradient per triangle,
    /// its anchor positions and the delta of the vertices outside the region. Returns
    /// dense deltas from the subject neutral.
    pub fn solve(
        &self,
        count: usize,
        gradient: impl Fn(usize, usize) -> DMat3 + Sync,
        anchor: impl Fn(usize, usize) -> DVec3 + Sync,
        outside: impl Fn(usize, usize) -> Vec3 + Sync,
    ) -> Vec<Vec<Vec3>> {
        let n = self.free.len();
        let mut rhs = vec![0.0f64; n * 3 * count];
        rhs.par_chunks_mut(3 * n).enumerate().for_each(|(s, b)| {
            let (bx, rest) = b.split_at_mut(n);
            let (by, bz) = rest.split_at_mut(n);
            for (t, tri) in self.triangles.iter().enumerate() {
                let q = gradient(s, t);
                let rows = [q.row(0), q.row(1), q.row(2)];
                for (j, &v) in tri.iter().enumerate() {
                    if let Slot::Free(r) = self.slots[v as usize] {
                        let o = self.areas[t] * self.ops[t][j];
                        bx[r as usize] += o.dot(rows[0]);
                        by[r as usize] += o.dot(rows[1]);
                        bz[r as usize] += o.dot(rows[2]);
                    }
                }
            }
            let anchor_pos: Vec<DVec3> = (0..self.anchors.len()).map(|a| anchor(s, a)).collect();
            for &(r, c, val) in &self.coupling {
                let p = anchor_pos[c as usize];
                bx[r as usize] -= val * p.x;
                by[r as usize] -= val * p.y;
                bz[r as usize] -= val * p.z;
            }
        });
        if n > 0 && count > 0 {
            use faer::prelude::Solve;
            let mat = faer::MatMut::from_column_major_slice_mut(&mut rhs, n, 3 * count);
            self.llt.solve_in_place(mat);
        }
        (0..count)
            .into_par_iter()
            .map(|s| {
                let b = &rhs[s * 3 * n..(s + 1) * 3 * n];
                (0..self.vertex_count)
                    .map(|i| match self.slots[i] {
                        Slot::Outside => outside(s, i),
                        Slot::Free(r) => {
                            let r = r as usize;
                            (DVec3::new(b[r], b[n + r], b[2 * n + r]) - self.subject_neutral[i]).as_vec3()
                        }
                        Slot::Anchor(a) => (anchor(s, a as usize) - self.subject_neutral[i]).as_vec3(),
                    })
                    .collect()
            })
            .collect()
    }
}

/// Every connected component of the solved triangles needs an anchor, otherwise `K_FF`
/// is singular (the component could translate freely).
fn check_anchored(triangles: &[[u32; 3]], slots: &[Slot], v: usize) -> Result<(), FitError> {
    let mut parent: Vec<u32> = (0..v as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for t in triangles {
        for k in 1..3 {
            let (a, b) = (find(&mut parent, t[0]), find(&mut parent, t[k]));
            parent[a as usize] = b;
        }
    }
    let mut anchored = vec![false; v];
    for (i, s) in slots.iter().enumerate() {
        if matches!(s, Slot::Anchor(_)) {
            let r = find(&mut parent, i as u32);
            anchored[r as usize] = true;
        }
    }
    for (i, s) in slots.iter().enumerate() {
        if let Slot::Free(_) = s {
            let r = find(&mut parent, i as u32);
            if !anchored[r as usize] {
                return Err(FitError::Invalid(format!(
                    "deformation transfer: the connected part of the region holding vertex {i} has no anchor"
                )));
            }
        }
    }
    Ok(())
}
