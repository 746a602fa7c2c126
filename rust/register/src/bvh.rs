//! Closest points on a triangle soup: a bounding-volume hierarchy (binary, median split
//! on the longest centroid axis, 4 triangles per leaf) and an exact point–triangle
//! distance (Ericson, "Real-Time Collision Detection", 5.1.5) that also says which
//! feature (face, edge, vertex) the closest point lies on, so callers can reject matches
//! on a scan's boundary.
//!
//! Written here rather than taken from a crate: it is ~200 lines, it needs the feature
//! and barycentric coordinates that the common crates do not return, and it keeps the
//! dependency tree of the registration crate small.

use glam::Vec3;

pub use facerig_core::triangle::{closest_on_triangle, Feature};

/// The closest point of a query.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub triangle: u32,
    pub point: Vec3,
    /// Barycentric coordinates of `point` in the triangle (corner order).
    pub bary: [f32; 3],
    pub distance_squared: f32,
    pub feature: Feature,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    min: Vec3,
    max: Vec3,
    /// Leaf: first triangle in `order`; inner: index of the left child (right = left + 1).
    start: u32,
    /// Leaf: number of triangles; inner: 0.
    count: u32,
}

/// A BVH over triangles given by corner positions.
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
    corners: Vec<[Vec3; 3]>,
}

const LEAF: usize = 4;

impl Bvh {
    /// Builds the tree; `triangles` index `positions`.
    pub fn new(positions: &[Vec3], triangles: &[[u32; 3]]) -> Bvh {
        let corners: Vec<[Vec3; 3]> = triangles.iter().map(|t| t.map(|i| positions[i as usize])).collect();
        let centroids: Vec<Vec3> = corners.iter().map(|c| (c[0] + c[1] + c[2]) / 3.0).collect();
        let mut order: Vec<u32> = (0..corners.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * corners.len() / LEAF + 1);
        nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, start: 0, count: 0 });
        // Explicit stack: (node, range) — deep recursion on 2M triangles is avoided.
        let mut stack = vec![(0usize, 0usize, order.len())];
        while let Some((node, lo, hi)) = stack.pop() {
            let (mut bmin, mut bmax) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
            let (mut cmin, mut cmax) = (bmin, bmax);
            for &t in &order[lo..hi] {
                for p in corners[t as usize] {
                    bmin = bmin.min(p);
                    bmax = bmax.max(p);
                }
                cmin = cmin.min(centroids[t as usize]);
                cmax = cmax.max(centroids[t as usize]);
            }
            nodes[node].min = bmin;
            nodes[node].max = bmax;
            let extent = cmax - cmin;
            if hi - lo <= LEAF || extent.max_element() <= 0.0 {
                nodes[node].start = lo as u32;
                nodes[node].count = (hi - lo) as u32;
                continue;
            }
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = (lo + hi) / 2;
            order[lo..hi].select_nth_unstable_by(mid - lo, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
            let left = nodes.len();
            nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, start: 0, count: 0 });
            nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, start: 0, count: 0 });
            nodes[node].start = left as u32;
            nodes[node].count = 0;
            stack.push((left, lo, mid));
            stack.push((left + 1, mid, hi));
        }
        Bvh { nodes, order, corners }
    }

    pub fn triangle_count(&self) -> usize {
        self.corners.len()
    }

    /// The closest point on any triangle to `q`, if it is within `max_distance`.
    pub fn closest(&self, q: Vec3, max_distance: f32) -> Option<Hit> {
        if self.corners.is_empty() {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut best_d2 = max_distance * max_distance;
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if box_distance_squared(node, q) > best_d2 {
                continue;
            }
            if node.count > 0 {
                for &t in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    let (p, bary, feature) = closest_on_triangle(q, &self.corners[t as usize]);
                    let d2 = (p - q).length_squared();
                    if d2 <= best_d2 {
                        best_d2 = d2;
                        best = Some(Hit { triangle: t, point: p, bary, distance_squared: d2, feature });
                    }
                }
            } else {
                let (l, r) = (node.start, node.start + 1);
                let dl = box_distance_squared(&self.nodes[l as usize], q);
                let dr = box_distance_squared(&self.nodes[r as usize], q);
                // Nearer child last, so it is popped first and tightens the bound early.
                if dl < dr {
                    stack.push(r);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(r);
                }
            }
        }
        best
    }
}

fn box_distance_squared(node: &Node, q: Vec3) -> f32 {
    let d = (node.min - q).max(Vec3::ZERO).max(q - node.max);
    d.length_squared()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn bvh_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let positions: Vec<Vec3> = (0..600).map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) * 10.0).collect();
        let triangles: Vec<[u32; 3]> =
            (0..200).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
        let bvh = Bvh::new(&positions, &triangles);
        for _ in 0..500 {
            let q = Vec3::new(rng.random(), rng.random(), rng.random()) * 14.0 - Vec3::splat(2.0);
            let hit = bvh.closest(q, f32::INFINITY).unwrap();
            let brute = triangles
                .iter()
                .map(|t| {
                    let c = t.map(|i| positions[i as usize]);
                    (closest_on_triangle(q, &c).0 - q).length_squared()
                })
                .fold(f32::INFINITY, f32::min);
            assert!((hit.distance_squared - brute).abs() <= 1e-4 * brute.max(1.0), "{} vs {brute}", hit.distance_squared);
            let c = triangles[hit.triangle as usize].map(|i| positions[i as usize]);
            let p = c[0] * hit.bary[0] + c[1] * hit.bary[1] + c[2] * hit.bary[2];
            assert!((p - hit.point).length() < 1e-3);
        }
    }
}
