//! Relaxing an extracted mesh: Taubin's λ|μ smoothing of the vertices over their mesh
//! neighbours, held within a quarter cell of the level set's zero crossing.
//!
//! The zero crossing of a level set sampled once a cell is aliased wherever the liquid is only a
//! cell or two thick: along a crown's rim or a wave's crest the cross-section repeats with the
//! cells, and marching tetrahedra draw it as a row of regular facets, with the one diagonal of
//! its tetrahedra showing as a sawtooth. Pulling each vertex towards its neighbours' mean removes
//! that cell-scale pattern, and Taubin's alternating negative step gives back the shrinking plain
//! Laplacian smoothing would cause (a thin rim would thin away). The pull back onto the level
//! set keeps every vertex within `HOLD` cells of the simulated surface, so no smoothing moves the
//! liquid a renderer sees further than that from the one the simulation holds. Vertices on a wall
//! plane (the caps that close the liquid there, and the seam where the free surface meets them)
//! stay where they are, and the free surface is smoothed over its own vertices only: the crease
//! at a wall is a feature, and smoothing across it folded the triangles along the seam.

use super::{on_wall, Walls};
use crate::grid::{Field, Topology};
use crate::vec3::dot;
use rayon::prelude::*;

/// Taubin's smoothing step and its inflating counter-step. The counter-step is barely larger
/// than the step (pass band k = 1/λ + 1/μ ≈ 0.02): Taubin's usual −0.53 grew a cell-thick rim's
/// volume by 1.4 % in six rounds, this by 0.7 %, taking the same facets off.
const LAMBDA: f32 = 0.5;
const MU: f32 = -0.505;

/// How far a relaxed vertex may lie from the zero crossing, in cells of φ.
const HOLD: f32 = 0.25;

/// Moves `vertices` by `pairs` λ|μ rounds over the mesh's edges, each followed by a pull back to
/// within `HOLD` cells of φ's zero crossing (φ closed on the `walls`, as the mesh was drawn).
/// Jacobi updates from the previous round's positions, so the result is the same on any number
/// of threads.
pub(super) fn relax(
    topo: &Topology,
    phi: &Field<f32>,
    walls: &Walls,
    vertices: &mut [[f32; 3]],
    triangles: &[[u32; 3]],
    pairs: u32,
) {
    if pairs == 0 || vertices.is_empty() {
        return;
    }
    let ring = Neighbors::of(vertices.len(), triangles);
    let hi = walls.hi;
    let mut before = vertices.to_vec();
    for _ in 0..pairs {
        for factor in [LAMBDA, MU] {
            before.copy_from_slice(vertices);
            vertices.par_iter_mut().enumerate().for_each(|(i, v)| {
                let p = before[i];
                if on_wall(p, hi) != [0.0; 3] {
                    return;
                }
                let (mut mean, mut n) = ([0.0f32; 3], 0.0f32);
                for &j in ring.of_vertex(i) {
                    let q = before[j as usize];
                    if on_wall(q, hi) == [0.0; 3] {
                        for a in 0..3 {
                            mean[a] += q[a];
                        }
                        n += 1.0;
                    }
                }
                if n == 0.0 {
                    return;
                }
                let q = std::array::from_fn(|a| {
                    (p[a] + factor * (mean[a] / n - p[a])).clamp(-0.5, hi[a] + 0.5)
                });
                *v = hold_near_surface(topo, phi, walls, q);
            });
        }
    }
}

/// `p` moved along φ's gradient (Newton steps) until it is within `HOLD` cells of the zero
/// crossing.
fn hold_near_surface(
    topo: &Topology,
    phi: &Field<f32>,
    walls: &Walls,
    mut p: [f32; 3],
) -> [f32; 3] {
    let hold = HOLD * walls.h;
    // The Newton steps move p half a cell at most: the sampler of its first tile reads them all.
    let sm = walls.sampler(topo, phi, p);
    for _ in 0..3 {
        let v = walls.closed(&sm, p);
        if v.abs() <= hold {
            break;
        }
        let g = walls.gradient(&sm, p);
        let g2 = dot(g, g);
        if g2 < 1e-12 * walls.h * walls.h {
            break;
        }
        // To the nearer edge of the held shell, not to its middle: no further than needed.
        let target = hold.copysign(v);
        let k = ((v - target) / g2).clamp(-0.5 / g2.sqrt(), 0.5 / g2.sqrt());
        for a in 0..3 {
            p[a] = (p[a] - k * g[a]).clamp(-0.5, walls.hi[a] + 0.5);
        }
    }
    p
}

/// Each vertex's neighbours over the triangles' edges (compressed rows, each sorted).
struct Neighbors {
    start: Vec<u32>,
    list: Vec<u32>,
}

impl Neighbors {
    fn of(vertices: usize, triangles: &[[u32; 3]]) -> Self {
        let mut edges: Vec<(u32, u32)> = triangles
            .par_iter()
            .flat_map_iter(|t| {
                (0..3).flat_map(move |k| {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    [(a, b), (b, a)]
                })
            })
            .collect();
        edges.par_sort_unstable();
        edges.dedup();
        let mut start = vec![0u32; vertices + 1];
        for &(a, _) in &edges {
            start[a as usize + 1] += 1;
        }
        for i in 0..vertices {
            start[i + 1] += start[i];
        }
        Neighbors {
            start,
            list: edges.into_iter().map(|e| e.1).collect(),
        }
    }

    fn of_vertex(&self, i: usize) -> &[u32] {
        &self.list[self.start[i] as usize..self.start[i + 1] as usize]
    }
}
