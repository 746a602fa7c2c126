//! Signed distance to a patch of the rig's surface (lips, lids), for the penetration
//! and attachment checks: the closest point on the patch's triangles (found through a
//! uniform grid, searched ring by ring), signed by the interpolated vertex normal there
//! (positive on the side the normals point to: out of the flesh). A closest point on
//! the patch's own boundary has no meaningful sign (the query lies beside the patch,
//! not in front or behind it), so it is flagged and the penetration checks skip it.

use facerig_core::triangle::closest_on_triangle;
use glam::Vec3;
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::Mutex;

/// A set of template triangles, oriented so their normals point out of the flesh.
#[derive(Clone, Debug)]
pub struct Patch {
    /// Template vertex ids of the local vertices.
    pub vertices: Vec<u32>,
    /// Triangles over local vertex indices.
    pub triangles: Vec<[u32; 3]>,
    boundary_edges: std::collections::HashSet<(u32, u32)>,
    boundary_vertex: Vec<bool>,
}

/// A patch at one pose, ready for queries (from any thread: each search keeps its
/// bookkeeping in a [`Scratch`]).
pub struct PatchAt<'a> {
    patch: &'a Patch,
    normals: Vec<Vec3>,
    origin: Vec3,
    cell: f32,
    dims: [i32; 3],
    starts: Vec<u32>,
    items: Vec<u32>,
    /// Per entry of `items`: its triangle's bounding sphere (centre, radius), so a query
    /// skips a triangle that cannot be nearer than the best so far without computing its
    /// closest point (most of a query's triangles: [`PatchAt::closest`]), reading a
    /// cell's spheres in a row.
    item_spheres: Vec<(Vec3, f32)>,
    /// Per triangle: its corners, its bounding sphere, and the grid cells it is listed in
    /// (lowest and highest, inclusive).
    corners: Vec<[Vec3; 3]>,
    spheres: Vec<(Vec3, f32)>,
    ranges: Vec<([i32; 3], [i32; 3])>,
    /// The bookkeeping of [`PatchAt::closest`] (one query at a time; [`PatchAt::closest_all`]
    /// gives each of its threads its own).
    scratch: Mutex<Scratch>,
    /// The radius the grid was padded for.
    radius: f32,
    /// The cells a query reads ([`near_cells`] for the gridded radius).
    near: NearCells,
}

/// What a sequence of searches on one [`PatchAt`] remembers: only how fast they go, never
/// what they answer, so any split of the queries over several gives the same answers.
struct Scratch {
    /// Per triangle: the query that last computed its closest point (one that spans
    /// several cells is computed once per query), and the current query's number.
    stamp: Vec<u32>,
    id: u32,
    /// Per grid cell, for the gridded radius: [`UNSEEN`], [`SEEN`] (one query so far),
    /// [`MAY_REACH`] or [`OUT_OF_REACH`] (no triangle within the radius of any point of
    /// the cell: its queries are answered `None` at once). Most teeth are farther than
    /// the radius from the lips, many per cell (docs/performance.md, fourth round).
    reach: Vec<u8>,
}

impl Scratch {
    /// Fresh bookkeeping for a sequence of searches over `triangles` and `cells`.
    fn new(triangles: usize, cells: usize) -> Self {
        Scratch { stamp: vec![0; triangles], id: 0, reach: vec![UNSEEN; cells] }
    }
}

/// The flat index of a cell of a `dims` grid (x fastest, then y, then z): the layout of
/// both grids here.
fn cell_index(dims: [i32; 3], cell: [i32; 3]) -> usize {
    ((cell[2] * dims[1] + cell[1]) * dims[0] + cell[0]) as usize
}

const UNSEEN: u8 = 0;
const SEEN: u8 = 1;
const MAY_REACH: u8 = 2;
const OUT_OF_REACH: u8 = 3;

/// The cells around a query's home cell that can hold a triangle within its radius: the
/// offsets from the home cell with their least possible distance squared from a point
/// of the home cell, nearest first (so a search stops at the first out of reach).
struct NearCells {
    rings: i32,
    offsets: Vec<([i32; 3], f32)>,
}

/// [`NearCells`] within `rings` rings of the home cell, for cells of size `cell`.
fn near_cells(rings: i32, cell: f32) -> NearCells {
    let mut offsets = Vec::new();
    for dz in -rings..=rings {
        for dy in -rings..=rings {
            for dx in -rings..=rings {
                // A point of the home cell is at least (|d| − 1) cells from a cell `d` away
                // along each axis.
                let gap2: f32 = [dx, dy, dz].iter().map(|&d| ((d.abs() - 1).max(0) as f32 * cell).powi(2)).sum();
                offsets.push(([dx, dy, dz], gap2));
            }
        }
    }
    offsets.sort_by(|a, b| a.1.total_cmp(&b.1));
    NearCells { rings, offsets }
}

/// The fewest points one thread of [`PatchAt::closest_all`] searches in a row (with
/// bookkeeping of its own to fill, a few µs).
const SEARCH_RUN: usize = 1024;

/// Added to each triangle's bounding-sphere radius (cm): far more than the rounding of
/// the distances compared (µm of µm at face scale), so a skipped triangle is one whose
/// computed distance could not have been the smallest.
const SPHERE_SLACK_CM: f32 = 1e-4;

/// The closest point on a patch: its distance, signed by the surface normal.
#[derive(Clone, Copy, Debug)]
pub struct Closest {
    pub signed: f32,
    pub distance: f32,
    /// The closest point lies on the patch's boundary.
    pub on_boundary: bool,
    /// The closest point itself.
    pub point: Vec3,
    /// The triangle it lies on (template vertex ids) and its barycentric coordinates
    /// there, to carry per-vertex quantities (the lip's motion) to the point.
    pub triangle: [u32; 3],
    pub bary: [f32; 3],
    /// The triangle's index in the patch.
    pub(crate) local: u32,
    /// Another triangle of the patch is exactly as near (a shared vertex or edge): which
    /// one is the answer then depends on the order the search meets them in, i.e. on the
    /// grid ([`PatchAt::closest_all`] keeps only untied answers across grids).
    pub(crate) tied: bool,
}

/// The closest points of a set of query points on a patch at one pose
/// ([`PatchAt::closest_all`]), with the pose's grid origin, triangles and normals, which
/// the next pose's answers are compared with.
#[derive(Clone)]
pub struct Answers {
    origin: Vec3,
    cell: f32,
    radius: f32,
    corners: Vec<[Vec3; 3]>,
    normals: Vec<Vec3>,
    points: Vec<Vec3>,
    /// Per query point, in order: [`PatchAt::closest`].
    pub closest: Vec<Option<Closest>>,
    /// How many of the points were searched (the others kept their earlier answer): what
    /// the tests check the carrying-over by.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) searched: usize,
}

/// A point's bits: "unchanged" means the same floats, not close ones.
fn bits(p: Vec3) -> [u32; 3] {
    p.to_array().map(f32::to_bits)
}

impl Patch {
    /// From triangles over template vertex ids.
    pub fn new(template_triangles: &[[u32; 3]]) -> Patch {
        let mut local: HashMap<u32, u32> = HashMap::new();
        let mut vertices = Vec::new();
        let triangles: Vec<[u32; 3]> = template_triangles
            .iter()
            .map(|t| {
                t.map(|v| {
                    *local.entry(v).or_insert_with(|| {
                        vertices.push(v);
                        vertices.len() as u32 - 1
                    })
                })
            })
            .collect();
        let mut count: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *count.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let boundary_edges: std::collections::HashSet<(u32, u32)> = count.into_iter().filter(|(_, n)| *n == 1).map(|(e, _)| e).collect();
        let mut boundary_vertex = vec![false; vertices.len()];
        for &(a, b) in &boundary_edges {
            boundary_vertex[a as usize] = true;
            boundary_vertex[b as usize] = true;
        }
        Patch { vertices, triangles, boundary_edges, boundary_vertex }
    }

    /// The patch at a pose (`points` indexed by template vertex id), gridded for
    /// queries up to `radius` away.
    pub fn at(&self, points: &[Vec3], cell: f32, radius: f32) -> PatchAt<'_> {
        let pts: Vec<Vec3> = self.vertices.iter().map(|&v| points[v as usize]).collect();
        let mut normals = vec![Vec3::ZERO; pts.len()];
        let mut lo = Vec3::INFINITY;
        let mut hi = Vec3::NEG_INFINITY;
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| pts[i as usize]);
            let n = (b - a).cross(c - a); // area-weighted
            for &i in t {
                normals[i as usize] += n;
            }
        }
        for p in &pts {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        for n in &mut normals {
            *n = n.normalize_or_zero();
        }
        let origin = lo - Vec3::splat(radius + cell);
        let size = hi - lo + Vec3::splat(2.0 * (radius + cell));
        let dims = [0, 1, 2].map(|k| ((size[k] / cell).ceil() as i32).max(1));
        let n_cells = (dims[0] * dims[1] * dims[2]) as usize;
        let key = |p: Vec3| -> [i32; 3] { [0, 1, 2].map(|k| (((p[k] - origin[k]) / cell).floor() as i32).clamp(0, dims[k] - 1)) };
        // Two passes: count, then fill (a CSR layout).
        let mut counts = vec![0u32; n_cells + 1];
        let ranges: Vec<([i32; 3], [i32; 3])> = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| pts[i as usize]);
                (key(a.min(b).min(c)), key(a.max(b).max(c)))
            })
            .collect();
        for (l, h) in &ranges {
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        counts[cell_index(dims, [x, y, z]) + 1] += 1;
                    }
                }
            }
        }
        for k in 1..counts.len() {
            counts[k] += counts[k - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; *counts.last().unwrap() as usize];
        for (t, (l, h)) in ranges.iter().enumerate() {
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        let c = cell_index(dims, [x, y, z]);
                        items[fill[c] as usize] = t as u32;
                        fill[c] += 1;
                    }
                }
            }
        }
        let corners: Vec<[Vec3; 3]> = self.triangles.iter().map(|t| t.map(|i| pts[i as usize])).collect();
        let spheres: Vec<(Vec3, f32)> = corners
            .iter()
            .map(|t| {
                let centre = (t[0] + t[1] + t[2]) / 3.0;
                (centre, t.iter().map(|p| p.distance(centre)).fold(0.0, f32::max) + SPHERE_SLACK_CM)
            })
            .collect();
        let item_spheres = items.iter().map(|&t| spheres[t as usize]).collect();
        let near = near_cells((radius / cell).floor() as i32 + 1, cell);
        let scratch = Mutex::new(Scratch::new(corners.len(), counts.len() - 1));
        PatchAt { patch: self, corners, spheres, ranges, item_spheres, normals, origin, cell, dims, starts: counts, items, scratch, near, radius }
    }
}

/// Calls `visit` with the flat index (x fastest, then y, then z) and the coordinates of
/// every cell of a `dims` grid on the shell at Chebyshev distance `r` from cell `home`,
/// in the order of (dz, dy, dx) from `home`, z outermost: the ring order both grid
/// searches of this crate (closest triangle here, k-nearest skin vertices in assemble.rs)
/// visit cells in, so their answers, ties included, do not depend on who walks the rings
/// ([`walk_rank`] gives a cell's place in it). `home` may lie outside the grid.
pub(crate) fn for_each_cell_on_ring(home: [i32; 3], r: i32, dims: [i32; 3], mut visit: impl FnMut(usize, [i32; 3])) {
    for dz in -r..=r {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx.abs().max(dy.abs()).max(dz.abs()) != r {
                    continue;
                }
                let c = [home[0] + dx, home[1] + dy, home[2] + dz];
                if (0..3).any(|k| c[k] < 0 || c[k] >= dims[k]) {
                    continue;
                }
                visit(cell_index(dims, c), c);
            }
        }
    }
}

/// Where cell `c` comes in the ring walk from `home` ([`for_each_cell_on_ring`], rings
/// in increasing order): ordered like the walk, earlier first.
fn walk_rank(home: [i32; 3], c: [i32; 3]) -> (i32, i32, i32, i32) {
    let d = [c[0] - home[0], c[1] - home[1], c[2] - home[2]];
    (d[0].abs().max(d[1].abs()).max(d[2].abs()), d[2], d[1], d[0])
}

/// Points in a uniform grid (CSR cells): exact k-nearest queries (the residual carriers
/// in assemble.rs) and the points within a distance ([`PatchAt::closest_all`]).
pub(crate) struct PointGrid {
    origin: Vec3,
    cell: f32,
    dims: [i32; 3],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl PointGrid {
    pub(crate) fn new(pts: &[Vec3], cell: f32) -> PointGrid {
        let (lo, hi) = pts.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), p| (l.min(*p), h.max(*p)));
        let (lo, hi) = if pts.is_empty() { (Vec3::ZERO, Vec3::ZERO) } else { (lo, hi) };
        let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / cell).floor() as i32 + 1).max(1));
        let mut grid = PointGrid { origin: lo, cell, dims, starts: vec![0; (dims[0] * dims[1] * dims[2]) as usize + 1], items: vec![0; pts.len()] };
        let cells: Vec<usize> = pts.iter().map(|p| cell_index(grid.dims, grid.home(*p))).collect();
        for &c in &cells {
            grid.starts[c + 1] += 1;
        }
        for k in 1..grid.starts.len() {
            grid.starts[k] += grid.starts[k - 1];
        }
        let mut fill = grid.starts.clone();
        for (i, &c) in cells.iter().enumerate() {
            grid.items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        grid
    }

    fn home(&self, p: Vec3) -> [i32; 3] {
        [0, 1, 2].map(|k| (((p[k] - self.origin[k]) / self.cell).floor() as i32).clamp(0, self.dims[k] - 1))
    }

    /// The `k` points nearest `p` as (squared distance, index), nearest first, ties to
    /// the lower index: exactly what one pass over all points in order keeps (the same
    /// squared distances, compared the same way). Rings of cells around `p`'s cell are
    /// added until the k-th is nearer than any point of an unvisited ring can be; a
    /// point outside the grid is answered by the full pass.
    pub(crate) fn nearest(&self, pts: &[Vec3], p: Vec3, k: usize) -> Vec<(f32, u32)> {
        let rel = (p - self.origin) / self.cell;
        let inside = (0..3).all(|a| rel[a] >= 0.0 && rel[a] < self.dims[a] as f32);
        let mut found: Vec<(f32, u32)> = Vec::with_capacity(k + 1);
        let by_distance = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if !inside || k == 0 {
            found = pts.iter().enumerate().map(|(i, q)| (p.distance_squared(*q), i as u32)).collect();
            found.sort_by(by_distance);
            found.truncate(k);
            return found;
        }
        let home = self.home(p);
        let max_ring = self.dims.iter().copied().max().unwrap_or(1);
        for r in 0..=max_ring {
            for_each_cell_on_ring(home, r, self.dims, |f, _| {
                for &i in &self.items[self.starts[f] as usize..self.starts[f + 1] as usize] {
                    let cand = (p.distance_squared(pts[i as usize]), i);
                    if found.len() < k || by_distance(&cand, &found[k - 1]).is_lt() {
                        let at = found.partition_point(|b| by_distance(b, &cand).is_lt());
                        found.insert(at, cand);
                        found.truncate(k);
                    }
                }
            });
            // Unvisited points lie at least r cells away; the margin keeps a point at
            // exactly that distance (a tie the lower index may win) from being missed.
            let reach = r as f32 * self.cell;
            if found.len() == k && found[k - 1].0 < reach * reach * (1.0 - 1e-4) {
                break;
            }
        }
        found
    }

    /// Whether any point lies within `r` of `p` (squared distances compared, `≤`, as
    /// [`PointGrid::for_each_within`]): `p`'s own cell first, then the box around it.
    pub(crate) fn any_within(&self, pts: &[Vec3], p: Vec3, r: f32) -> bool {
        let within = |f: usize| self.items[self.starts[f] as usize..self.starts[f + 1] as usize].iter().any(|&i| p.distance_squared(pts[i as usize]) <= r * r);
        if within(cell_index(self.dims, self.home(p))) {
            return true;
        }
        let (lo, hi) = (self.home(p - Vec3::splat(r)), self.home(p + Vec3::splat(r)));
        (lo[2]..=hi[2]).any(|z| (lo[1]..=hi[1]).any(|y| (lo[0]..=hi[0]).any(|x| within(cell_index(self.dims, [x, y, z])))))
    }

    /// Calls `visit` with the index of every point within `r` of `p` (squared distances
    /// compared, `≤`), in no particular order.
    pub(crate) fn for_each_within(&self, pts: &[Vec3], p: Vec3, r: f32, mut visit: impl FnMut(usize)) {
        // The cells of the box around `p` (clamped: the points all lie in the grid).
        let (lo, hi) = (self.home(p - Vec3::splat(r)), self.home(p + Vec3::splat(r)));
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let f = cell_index(self.dims, [x, y, z]);
                    for &i in &self.items[self.starts[f] as usize..self.starts[f + 1] as usize] {
                        if p.distance_squared(pts[i as usize]) <= r * r {
                            visit(i as usize);
                        }
                    }
                }
            }
        }
    }
}

impl PatchAt<'_> {
    /// The closest point within `radius` (cm), or `None` when the patch is farther.
    pub fn closest(&self, x: Vec3, radius: f32) -> Option<Closest> {
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        self.closest_from(x, radius, None, &mut scratch)
    }

    /// Fresh bookkeeping for a sequence of searches.
    fn scratch(&self) -> Scratch {
        Scratch::new(self.corners.len(), self.starts.len() - 1)
    }

    /// The items (indices into `items` and `item_spheres`) of the cell `offset` from cell
    /// `home`, with that cell's coordinates; `None` outside the grid.
    fn cell_items(&self, home: [i32; 3], offset: [i32; 3]) -> Option<(Range<usize>, [i32; 3])> {
        let cell = [home[0] + offset[0], home[1] + offset[1], home[2] + offset[2]];
        if (0..3).any(|k| cell[k] < 0 || cell[k] >= self.dims[k]) {
            return None;
        }
        let f = cell_index(self.dims, cell);
        Some((self.starts[f] as usize..self.starts[f + 1] as usize, cell))
    }

    /// [`PatchAt::closest`], with the search started from triangle `seed` (a guess: the
    /// answer of a neighbouring point, or of this point at an earlier pose). The answer
    /// does not depend on the seed, only how soon the search can skip what is farther.
    ///
    /// The answer is the triangle nearest `x`, and of equally near ones the one the ring
    /// walk meets first (rings of cells around `x`'s cell in increasing order, each ring
    /// in [`for_each_cell_on_ring`]'s order, each cell's triangles in index order, a
    /// triangle met in its first cell), as visiting every triangle of the walked rings in
    /// that order and keeping the first strictly nearer gives. A tie is decided by that
    /// order, computed ([`walk_rank`]) only when two tie, so the other triangles may be
    /// met in any order, and what cannot be nearer than the best so far (or than the
    /// radius) is skipped: a cell whose box is farther (a triangle listed only in such
    /// cells lies in them), with every cell after it in [`NearCells`]' order once even
    /// the least possible distance is; a triangle whose bounding sphere is farther (by
    /// the spheres' slack, far above the rounding, so its computed distance could not
    /// have been smaller). A seed, computed first, only tightens that bound from the
    /// start; it is stamped, so not computed again.
    fn closest_from(&self, x: Vec3, radius: f32, seed: Option<u32>, scratch: &mut Scratch) -> Option<Closest> {
        let c = self.cell;
        let rel = (x - self.origin) / c;
        let home = [rel.x.floor() as i32, rel.y.floor() as i32, rel.z.floor() as i32];
        // A point within `radius` lies at most floor(radius / cell) + 1 rings away.
        let rings = (radius / c).floor() as i32 + 1;
        // Entirely outside the (padded) grid: farther than the radius.
        for k in 0..3 {
            if home[k] < -rings || home[k] >= self.dims[k] + rings {
                return None;
            }
        }
        // A cell every query of which has been answered `None`, or will be: decided on
        // its second query (a cell met once costs no more than before).
        if radius == self.radius && (0..3).all(|k| (0..self.dims[k]).contains(&home[k])) {
            let f = cell_index(self.dims, home);
            let reach = &mut scratch.reach;
            match reach[f] {
                UNSEEN => reach[f] = SEEN,
                SEEN => {
                    reach[f] = if self.cell_out_of_reach(home, radius) { OUT_OF_REACH } else { MAY_REACH };
                    if reach[f] == OUT_OF_REACH {
                        return None;
                    }
                }
                OUT_OF_REACH => return None,
                _ => {}
            }
        }
        let wider;
        let near = if rings <= self.near.rings {
            &self.near
        } else {
            wider = near_cells(rings, c);
            &wider
        };
        scratch.id = scratch.id.wrapping_add(1);
        if scratch.id == 0 {
            scratch.stamp.iter_mut().for_each(|s| *s = u32::MAX);
            scratch.id = 1;
        }
        let (id, stamp) = (scratch.id, &mut scratch.stamp);
        let mut best: Option<(f32, usize, [f32; 3], Vec3)> = None; // (d², triangle, bary, point)
        let mut bound = radius * radius;
        let mut reach = radius; // √bound
        let mut tied_at = f32::NAN; // the distance² two triangles last tied at
        let first_cell = |t: usize| {
            let (l, h) = self.ranges[t];
            let mut first = (i32::MAX, 0, 0, 0);
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        first = first.min(walk_rank(home, [x, y, z]));
                    }
                }
            }
            first
        };
        if let Some(t) = seed.map(|t| t as usize).filter(|&t| t < self.corners.len()) {
            stamp[t] = id;
            let (q, bary, _) = closest_on_triangle(x, &self.corners[t]);
            let d2 = x.distance_squared(q);
            best = Some((d2, t, bary, q));
            if d2 < bound {
                bound = d2;
                reach = d2.sqrt();
            }
        }
        for &(d, least) in &near.offsets {
            // Every cell from here on is at least this far: out of reach.
            let limit = reach + SPHERE_SLACK_CM;
            if least > limit * limit {
                break;
            }
            if d.iter().any(|&k| k.abs() > rings) {
                continue;
            }
            let Some((items, cell)) = self.cell_items(home, d) else { continue };
            if items.is_empty() {
                continue;
            }
            let lo = self.origin + Vec3::new(cell[0] as f32, cell[1] as f32, cell[2] as f32) * c;
            let gap = (lo - x).max(x - (lo + Vec3::splat(c))).max(Vec3::ZERO);
            if gap.length_squared() > limit * limit {
                continue;
            }
            for (&t, &(centre, r_t)) in self.items[items.clone()].iter().zip(&self.item_spheres[items]) {
                // Farther than r_t + √bound from the sphere's centre: out of reach.
                let limit = r_t + reach;
                if x.distance_squared(centre) > limit * limit {
                    continue;
                }
                // Met in an earlier cell (the bound only shrinks, so one out of reach
                // there is out of reach here: only those within are stamped).
                let t = t as usize;
                if std::mem::replace(&mut stamp[t], id) == id {
                    continue;
                }
                let (q, bary, _) = closest_on_triangle(x, &self.corners[t]);
                let d2 = x.distance_squared(q);
                let better = match best {
                    None => true,
                    Some((bd, bt, ..)) => {
                        if d2 == bd {
                            tied_at = d2;
                        }
                        d2 < bd || (d2 == bd && (first_cell(t), t) < (first_cell(bt), bt))
                    }
                };
                if better {
                    best = Some((d2, t, bary, q));
                    if d2 < bound {
                        bound = d2;
                        reach = d2.sqrt();
                    }
                }
            }
        }
        let (d2, t, bary, q) = best?;
        if d2 > radius * radius {
            return None;
        }
        let tri = self.patch.triangles[t];
        let n: Vec3 = tri.iter().zip(bary).map(|(&i, w)| w * self.normals[i as usize]).sum();
        let d = d2.sqrt();
        let s = (x - q).dot(n);
        Some(Closest {
            signed: if s < 0.0 { -d } else { d },
            distance: d,
            on_boundary: self.on_boundary(tri, bary),
            point: q,
            triangle: tri.map(|i| self.patch.vertices[i as usize]),
            bary,
            local: t as u32,
            tied: tied_at == d2,
        })
    }

    /// Whether no triangle comes within `radius` (plus the spheres' slack) of any point
    /// of cell `home` (inside the grid): every triangle listed in a cell that box can
    /// reach has its bounding sphere farther from the cell's box than that. A query in
    /// such a cell then skips every triangle by the sphere test ([`PatchAt::closest_from`]
    /// with the bound at the radius), so its answer is `None`.
    fn cell_out_of_reach(&self, home: [i32; 3], radius: f32) -> bool {
        let c = self.cell;
        let lo = self.origin + Vec3::new(home[0] as f32, home[1] as f32, home[2] as f32) * c;
        let hi = lo + Vec3::splat(c);
        let limit = radius + SPHERE_SLACK_CM;
        for &(d, least) in &self.near.offsets {
            if least > limit * limit {
                break;
            }
            let Some((items, _)) = self.cell_items(home, d) else { continue };
            for &(centre, r_t) in &self.item_spheres[items] {
                // The nearest a point of the box is to the centre, less the sphere's radius;
                // compared below the query's test (`|x − c|² > (r_t + radius)²`) by the slack.
                let gap = (lo - centre).max(centre - hi).max(Vec3::ZERO).length();
                if gap - r_t <= limit {
                    return false;
                }
            }
        }
        true
    }

    /// [`PatchAt::closest`] of each of `points`, bit for bit, kept with what a later pose
    /// of the same patch compares with. Given the answers at an earlier pose (`before`),
    /// only the points whose answer may have changed are searched again: a point that
    /// moved; one whose nearest triangle moved, or a normal at its corners turned; one
    /// that a moved triangle now comes as near as its answer (or the radius, where it
    /// had none). Every other point keeps its answer, which the search would give again:
    /// its triangles and their normals are as they were, every moved one is farther than
    /// the answer (by the bounding spheres' slack, far above the rounding), and a tie goes
    /// by the ring walk's order, which the grid decides: with the grid's origin and cell
    /// the same it is the same; where the origin moved (a push moved the lips' bounding
    /// box), a tied answer is searched again and an untied one, the only nearest, is what
    /// any order finds. A push pass moves the lips near a few contacts only (lips.rs), so
    /// most teeth keep theirs.
    pub fn closest_all(self, points: &[Vec3], radius: f32, before: Option<&Answers>) -> Answers {
        let before = before.filter(|b| {
            b.cell == self.cell && b.radius == radius && b.points.len() == points.len() && b.corners.len() == self.corners.len()
        });
        // With the grid moved (the lips' bounding box did), a tie may go another way, so
        // only an answer no other triangle was as near to is kept.
        let regridded = before.is_some_and(|b| b.origin != self.origin);
        let mut search = vec![true; points.len()];
        if let Some(b) = before {
            let moved: Vec<bool> = self.corners.iter().zip(&b.corners).map(|(n, o)| n.map(bits) != o.map(bits)).collect();
            let turned: Vec<bool> = self.normals.iter().zip(&b.normals).map(|(n, o)| bits(*n) != bits(*o)).collect();
            let moved_list: Vec<usize> = (0..moved.len()).filter(|&t| moved[t]).collect();
            // Where most triangles moved (another shape), searching every point is cheaper.
            if 2 * moved_list.len() < moved.len() {
                let mut reach = vec![radius; points.len()];
                for (i, (x, old)) in points.iter().zip(&b.points).enumerate() {
                    search[i] = bits(*x) != bits(*old)
                        || b.closest[i].is_some_and(|c| {
                            (regridded && c.tied) || moved[c.local as usize] || self.patch.triangles[c.local as usize].iter().any(|&k| turned[k as usize])
                        });
                    if let Some(c) = &b.closest[i] {
                        reach[i] = c.distance;
                    }
                }
                let grid = PointGrid::new(points, self.cell);
                for &t in &moved_list {
                    let (centre, r_t) = self.spheres[t];
                    grid.for_each_within(points, centre, r_t + radius, |i| {
                        if !search[i] && points[i].distance(centre) - r_t <= reach[i] {
                            search[i] = true;
                        }
                    });
                }
            }
        }
        // A point searched again starts from its earlier answer's triangle, else from the
        // last answer found (the teeth are numbered along the mesh, so the last point is
        // usually a neighbour): only how soon the search narrows depends on it. Runs of
        // points go to whichever core is free, each with its own bookkeeping (which only
        // decides how fast a search is): a shape's pass is often the last work of a stage.
        let closest = points
            .par_iter()
            .enumerate()
            .with_min_len(SEARCH_RUN)
            .fold(
                || (None::<Scratch>, None::<u32>, Vec::new()),
                |(mut scratch, mut last, mut out), (i, &x)| {
                    let c = match before {
                        Some(b) if !search[i] => b.closest[i],
                        _ => {
                            let scratch = scratch.get_or_insert_with(|| self.scratch());
                            self.closest_from(x, radius, before.and_then(|b| b.closest[i]).map(|c| c.local).or(last), scratch)
                        }
                    };
                    if let Some(c) = &c {
                        last = Some(c.local);
                    }
                    out.push(c);
                    (scratch, last, out)
                },
            )
            .map(|(_, _, out)| out)
            .collect::<Vec<_>>()
            .concat();
        let searched = if before.is_some() { search.iter().filter(|&&s| s).count() } else { points.len() };
        Answers { origin: self.origin, cell: self.cell, radius, corners: self.corners, normals: self.normals, points: points.to_vec(), closest, searched }
    }

    fn on_boundary(&self, tri: [u32; 3], bary: [f32; 3]) -> bool {
        const EPS: f32 = 1e-4;
        let zero: Vec<usize> = (0..3).filter(|&k| bary[k] <= EPS).collect();
        match zero.len() {
            0 => false,
            1 => {
                // On the edge opposite the zero coordinate.
                let (a, b) = (tri[(zero[0] + 1) % 3], tri[(zero[0] + 2) % 3]);
                self.patch.boundary_edges.contains(&(a.min(b), a.max(b)))
            }
            _ => {
                let v = (0..3).find(|k| !zero.contains(k)).map_or(tri[0], |k| tri[k]);
                self.patch.boundary_vertex[v as usize]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_distance_to_a_plane_patch() {
        // A 2×2 square in z = 0, normals +z.
        let pts = vec![Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 0.0), Vec3::new(-1.0, 1.0, 0.0)];
        let patch = Patch::new(&[[0, 1, 2], [0, 2, 3]]);
        let at = patch.at(&pts, 0.3, 0.6);
        let c = at.closest(Vec3::new(0.2, 0.1, 0.05), 0.5).unwrap();
        assert!((c.signed - 0.05).abs() < 1e-6 && !c.on_boundary);
        let c = at.closest(Vec3::new(0.2, 0.1, -0.07), 0.5).unwrap();
        assert!((c.signed + 0.07).abs() < 1e-6);
        assert!(at.closest(Vec3::new(0.0, 0.0, 0.8), 0.5).is_none());
        assert!(at.closest(Vec3::new(30.0, 0.0, 0.0), 0.5).is_none());
        // Beyond an edge the distance is to the edge, which is the patch's boundary.
        let c = at.closest(Vec3::new(1.3, 0.0, 0.4), 0.6).unwrap();
        assert!((c.distance - 0.5).abs() < 1e-6 && c.on_boundary);
        // The shared diagonal is not a boundary.
        let c = at.closest(Vec3::new(0.3, 0.3, -0.1), 0.6).unwrap();
        assert!(!c.on_boundary && c.signed < 0.0);
    }

    /// The skipped triangles never held the answer: on a bumpy grid of triangles, every
    /// query's distance is the smallest over all triangles, bit for bit, and `None`
    /// exactly where all are beyond the radius.
    #[test]
    fn skipping_far_triangles_keeps_the_nearest() {
        let (pts, tris) = bumpy_sheet(12);
        let patch = Patch::new(&tris);
        let (cell, radius) = (0.07, 0.12);
        let at = patch.at(&pts, cell, radius);
        let mut found = 0;
        for q in 0..2000u32 {
            let h = |k: u32| ((q.wrapping_mul(2654435761).wrapping_add(k * 40503)) % 10007) as f32 / 10007.0;
            let x = Vec3::new(1.4 * h(1) - 0.15, 1.4 * h(2) - 0.15, 0.5 * h(3) - 0.25);
            let brute = patch
                .triangles
                .iter()
                .map(|t| {
                    let (c, _, _) = closest_on_triangle(x, &t.map(|i| pts[patch.vertices[i as usize] as usize]));
                    x.distance_squared(c)
                })
                .fold(f32::INFINITY, f32::min);
            match at.closest(x, radius) {
                Some(c) => {
                    found += 1;
                    assert_eq!((c.distance * c.distance).to_bits(), (brute.sqrt() * brute.sqrt()).to_bits(), "query {x}");
                }
                None => assert!(brute > radius * radius, "query {x}: {brute} within the radius"),
            }
        }
        assert!(found > 500, "{found} queries near the patch");
        // Cells found out of reach answered some of the `None`s at once (checked above).
        let out = at.scratch.lock().unwrap().reach.iter().filter(|&&r| r == OUT_OF_REACH).count();
        assert!(out > 10, "{out} cells out of reach");
    }

    /// The search's answers are the plain ring walk's, field for field, ties included:
    /// every triangle of each ring visited in the walk's order (a triangle in the first
    /// cell it is met in), the first strictly nearer kept, the same stop after a ring.
    #[test]
    fn answers_are_the_plain_ring_walks_ties_included() {
        let (pts, tris) = bumpy_sheet(16);
        let patch = Patch::new(&tris);
        let (cell, radius) = (0.07, 0.12);
        let at = patch.at(&pts, cell, radius);
        let walk = |x: Vec3| -> Option<usize> {
            let rel = (x - at.origin) / cell;
            let home = [rel.x.floor() as i32, rel.y.floor() as i32, rel.z.floor() as i32];
            let rings = (radius / cell).floor() as i32 + 1;
            if (0..3).any(|k| home[k] < -rings || home[k] >= at.dims[k] + rings) {
                return None;
            }
            let mut seen = vec![false; patch.triangles.len()];
            let mut best: Option<(f32, usize)> = None;
            for r in 0..=rings {
                for_each_cell_on_ring(home, r, at.dims, |f, _| {
                    for &t in &at.items[at.starts[f] as usize..at.starts[f + 1] as usize] {
                        if !std::mem::replace(&mut seen[t as usize], true) {
                            let (q, _, _) = closest_on_triangle(x, &at.corners[t as usize]);
                            let d2 = x.distance_squared(q);
                            if best.is_none_or(|(bd, _)| d2 < bd) {
                                best = Some((d2, t as usize));
                            }
                        }
                    }
                });
                if best.is_some_and(|(d2, _)| d2 <= (r as f32 * cell).powi(2)) {
                    break;
                }
            }
            best.filter(|(d2, _)| *d2 <= radius * radius).map(|(_, t)| t)
        };
        let h = |q: u32, k: u32| ((q.wrapping_mul(2654435761).wrapping_add(k * 40503)) % 10007) as f32 / 10007.0;
        let mut queries: Vec<Vec3> = (0..1500u32).map(|q| Vec3::new(1.8 * h(q, 1) - 0.15, 1.8 * h(q, 2) - 0.15, 0.4 * h(q, 3) - 0.2)).collect();
        // Exact ties: right above vertices (the fan around one shares its closest point)
        // and above edge midpoints (two triangles share it).
        queries.extend(pts.iter().map(|p| *p + Vec3::new(0.0, 0.0, 0.04)));
        queries.extend(tris.iter().map(|t| (pts[t[0] as usize] + pts[t[1] as usize]) / 2.0 + Vec3::new(0.0, 0.0, 0.03)));
        let (mut found, mut ties) = (0, 0);
        for (i, &x) in queries.iter().enumerate() {
            let c = at.closest(x, radius);
            assert_eq!(c.map(|c| c.local as usize), walk(x), "query {i} at {x}");
            if let Some(c) = c {
                found += 1;
                let d2 = x.distance_squared(c.point);
                let tied = (0..tris.len()).any(|t| t != c.local as usize && x.distance_squared(closest_on_triangle(x, &at.corners[t]).0) == d2);
                assert_eq!(c.tied, tied, "query {i} at {x}: tied");
                ties += tied as usize;
            }
        }
        assert!(found > 1000 && ties > 200, "{found} answers, {ties} of them tied");
    }

    /// An n × n grid of vertices 1 mm apart, gently bumped, as two triangles per cell.
    fn bumpy_sheet(n: usize) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let pts = (0..n * n)
            .map(|k| {
                let (i, j) = ((k % n) as f32, (k / n) as f32);
                Vec3::new(0.1 * i, 0.1 * j, 0.03 * (1.7 * i).sin() * (1.3 * j).cos())
            })
            .collect();
        let mut tris = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let a = (j * n + i) as u32;
                tris.push([a, a + 1, a + n as u32 + 1]);
                tris.push([a, a + n as u32 + 1, a + n as u32]);
            }
        }
        (pts, tris)
    }

    fn same(a: &Option<Closest>, b: &Option<Closest>) -> bool {
        match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                (a.signed.to_bits(), a.distance.to_bits(), a.on_boundary, bits(a.point), a.triangle, a.bary.map(f32::to_bits), a.local)
                    == (b.signed.to_bits(), b.distance.to_bits(), b.on_boundary, bits(b.point), b.triangle, b.bary.map(f32::to_bits), b.local)
            }
            _ => false,
        }
    }

    /// Answers carried over from an earlier pose are the fresh search's, field for field:
    /// a bumpy sheet whose vertices near a few spots are pushed (as a lip pass does), and
    /// a few query points moved, over many rounds, each measured from the one before.
    #[test]
    fn answers_from_an_earlier_pose_are_a_fresh_search() {
        let (mut pts, tris) = bumpy_sheet(24);
        let patch = Patch::new(&tris);
        let (cell, radius) = (0.07, 0.12);
        let h = |q: u32, k: u32| ((q.wrapping_mul(2654435761).wrapping_add(k * 40503)) % 10007) as f32 / 10007.0;
        let mut queries: Vec<Vec3> = (0..1500u32).map(|q| Vec3::new(2.6 * h(q, 1) - 0.15, 2.6 * h(q, 2) - 0.15, 0.4 * h(q, 3) - 0.2)).collect();
        // Exact ties: queries right above vertices, whose fans share that closest point.
        queries.extend((0..pts.len()).step_by(7).map(|k| pts[k] + Vec3::new(0.0, 0.0, 0.05)));
        let mut answers = patch.at(&pts, cell, radius).closest_all(&queries, radius, None);
        let (mut kept_somewhere, mut searched_somewhere, mut fewer, mut regridded) = (false, false, 0, 0);
        for round in 0..12u32 {
            // Push the vertices within 0.25 of two spots; every other round the corner
            // vertex too, which moves the bounding box, so the grid's origin.
            let spots = [Vec3::new(2.3 * h(round, 4), 2.3 * h(round, 5), 0.0), Vec3::new(2.3 * h(round, 6), 2.3 * h(round, 7), 0.0)];
            for (k, p) in pts.iter_mut().enumerate().skip(1) {
                if spots.iter().any(|s| p.truncate().distance(s.truncate()) < 0.25) {
                    *p += Vec3::new(0.0, 0.0, 0.02 * (h(round, k as u32) - 0.3));
                }
            }
            if round % 2 == 1 {
                pts[0].x -= 0.004;
            }
            for q in queries.iter_mut().step_by(97) {
                *q += Vec3::new(0.01, -0.02, 0.005);
            }
            let fresh: Vec<Option<Closest>> = {
                let at = patch.at(&pts, cell, radius);
                queries.iter().map(|&x| at.closest(x, radius)).collect()
            };
            let next = patch.at(&pts, cell, radius).closest_all(&queries, radius, Some(&answers));
            regridded += (next.origin != answers.origin) as usize;
            for (i, (a, b)) in next.closest.iter().zip(&fresh).enumerate() {
                assert!(same(a, b), "round {round}, query {i} at {}: {a:?} against {b:?}", queries[i]);
                let was = &answers.closest[i];
                kept_somewhere |= same(a, was) && a.is_some();
                searched_somewhere |= !same(a, was);
            }
            fewer += (next.searched < queries.len() / 2) as usize;
            answers = next;
        }
        assert!(kept_somewhere && searched_somewhere, "the rounds must both keep answers and change some");
        assert!(fewer >= 10, "only {fewer} of 12 rounds searched fewer than half the points again");
        assert!(regridded >= 6, "{regridded} of 12 rounds on a moved grid");
    }
}

/// Skin seen from the front (+Z, where the face looks): the forward-facing triangles of a
/// patch at one pose, gridded in x, y. [`Front::behind`] finds the skin straight behind
/// a point: a point with skin behind it along the view direction is in front of that
/// skin, i.e. pokes out through it.
pub struct Front {
    tris: Vec<[Vec3; 3]>,
    origin: glam::Vec2,
    cell: f32,
    dims: [i32; 2],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl Front {
    pub fn new(patch: &Patch, points: &[Vec3], cell: f32) -> Front {
        let tris: Vec<[Vec3; 3]> = patch
            .triangles
            .iter()
            .map(|t| t.map(|i| points[patch.vertices[i as usize] as usize]))
            .filter(|[a, b, c]| (*b - *a).cross(*c - *a).z > 0.0)
            .collect();
        let mut lo = glam::Vec2::splat(f32::INFINITY);
        let mut hi = glam::Vec2::splat(f32::NEG_INFINITY);
        for t in &tris {
            for p in t {
                lo = lo.min(p.truncate());
                hi = hi.max(p.truncate());
            }
        }
        if tris.is_empty() {
            lo = glam::Vec2::ZERO;
            hi = glam::Vec2::ZERO;
        }
        let dims = [((hi.x - lo.x) / cell).floor() as i32 + 1, ((hi.y - lo.y) / cell).floor() as i32 + 1];
        let key = |p: glam::Vec2| [(((p.x - lo.x) / cell) as i32).clamp(0, dims[0] - 1), (((p.y - lo.y) / cell) as i32).clamp(0, dims[1] - 1)];
        let mut counts = vec![0u32; (dims[0] * dims[1]) as usize + 1];
        let ranges: Vec<([i32; 2], [i32; 2])> = tris
            .iter()
            .map(|[a, b, c]| (key(a.min(*b).min(*c).truncate()), key(a.max(*b).max(*c).truncate())))
            .collect();
        for (l, h) in &ranges {
            for y in l[1]..=h[1] {
                for x in l[0]..=h[0] {
                    counts[(y * dims[0] + x) as usize + 1] += 1;
                }
            }
        }
        for k in 1..counts.len() {
            counts[k] += counts[k - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; *counts.last().unwrap() as usize];
        for (t, (l, h)) in ranges.iter().enumerate() {
            for y in l[1]..=h[1] {
                for x in l[0]..=h[0] {
                    let c = (y * dims[0] + x) as usize;
                    items[fill[c] as usize] = t as u32;
                    fill[c] += 1;
                }
            }
        }
        Front { tris, origin: lo, cell, dims, starts: counts, items }
    }

    /// How far `x` is in front of the nearest skin straight behind it (cm), looking
    /// along −Z from `x`, up to `max_depth`; `None` when no skin is behind it.
    pub fn behind(&self, x: Vec3, max_depth: f32) -> Option<f32> {
        let g = [((x.x - self.origin.x) / self.cell).floor() as i32, ((x.y - self.origin.y) / self.cell).floor() as i32];
        if g[0] < 0 || g[1] < 0 || g[0] >= self.dims[0] || g[1] >= self.dims[1] {
            return None;
        }
        let c = (g[1] * self.dims[0] + g[0]) as usize;
        let mut best: Option<f32> = None;
        for &t in &self.items[self.starts[c] as usize..self.starts[c + 1] as usize] {
            let [a, b, cc] = self.tris[t as usize];
            // Barycentrics of (x, y) in the projected triangle.
            let (v0, v1, v2) = ((b - a).truncate(), (cc - a).truncate(), (x - a).truncate());
            let den = v0.perp_dot(v1);
            if den.abs() < 1e-12 {
                continue;
            }
            let v = v2.perp_dot(v1) / den;
            let w = v0.perp_dot(v2) / den;
            if v < 0.0 || w < 0.0 || v + w > 1.0 {
                continue;
            }
            let z = a.z + v * (b.z - a.z) + w * (cc.z - a.z);
            let depth = x.z - z;
            if depth >= 0.0 && depth <= max_depth && best.is_none_or(|d| depth < d) {
                best = Some(depth);
            }
        }
        best
    }
}

#[cfg(test)]
mod front_tests {
    use super::*;

    #[test]
    fn skin_behind_a_point() {
        let pts = vec![Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 0.0), Vec3::new(-1.0, 1.0, 0.0)];
        let patch = Patch::new(&[[0, 1, 2], [0, 2, 3]]);
        let front = Front::new(&patch, &pts, 0.25);
        assert!((front.behind(Vec3::new(0.3, 0.2, 0.1), 1.0).unwrap() - 0.1).abs() < 1e-6);
        assert!(front.behind(Vec3::new(0.3, 0.2, -0.1), 1.0).is_none());
        assert!(front.behind(Vec3::new(1.5, 0.2, 0.1), 1.0).is_none());
        // Backward-facing triangles are not skin seen from the front.
        let back = Patch::new(&[[0, 2, 1], [0, 3, 2]]);
        assert!(Front::new(&back, &pts, 0.25).behind(Vec3::new(0.3, 0.2, 0.1), 1.0).is_none());
    }
}
