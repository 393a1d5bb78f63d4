//! Triangle meshes of a level set's zero crossing, by marching tetrahedra over the active tiles.
//!
//! Every cube of the sampling lattice is split into the six tetrahedra around its main diagonal
//! (the same split in every cube), so neighbouring cubes share their faces' triangulation and the
//! mesh has no cracks. Vertices on the same lattice edge are welded by a sort of their edge keys, so
//! a closed liquid gives a closed (watertight) mesh. Outside a closed wall the lattice takes the
//! mirrored magnitude |φ| of the cell inside, which closes the mesh on the wall plane.

use crate::grid::Domain;
use crate::grid::{tile_of, tile_origin, Coord, Field, Sampler, Topology};
use crate::vec3::{dot, norm};
use rayon::prelude::*;

/// A mesh in index space (cell centres at integers).
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Unit normals (the level set's gradient).
    pub normals: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from outside the liquid.
    pub triangles: Vec<[u32; 3]>,
}

/// Lattice node identity: coordinates in units of 1/`sub` cell, packed.
fn node_key(n: [i32; 3]) -> u64 {
    let f = |v: i32| (v as i64 + (1 << 20)) as u64 & 0x1F_FFFF;
    (f(n[0]) << 42) | (f(n[1]) << 21) | f(n[2])
}

/// The six tetrahedra of a cube (corner c = x + 2y + 4z) around the diagonal 0–7.
const TETS: [[usize; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 1, 5, 7],
    [0, 2, 3, 7],
    [0, 2, 6, 7],
    [0, 4, 5, 7],
    [0, 4, 6, 7],
];

/// The zero crossing of `phi` sampled `sub` times per cell (1 or 2).
pub fn extract(topo: &Topology, domain: &Domain, phi: &Field<f32>, sub: u32) -> Mesh {
    let s = sub.max(1) as i32;
    let hi = [
        (domain.cells[0] - 1) as f32,
        (domain.cells[1] - 1) as f32,
        (domain.cells[2] - 1) as f32,
    ];
    // Per tile: triangle corners as (edge key, position).
    let parts: Vec<Vec<[Corner; 3]>> = (0..topo.len())
        .into_par_iter()
        .map(|slot| tile_triangles(topo, phi, hi, s, slot))
        .collect();
    let (vertices, triangles) = weld(&parts);
    let normals = normals(topo, phi, hi, domain.h() as f32, &vertices);
    Mesh {
        vertices,
        normals,
        triangles,
    }
}

/// The triangles of tile `slot`'s cubes, `s`³ per cell, with φ mirrored (as |φ|) past the domain's
/// last cells `hi` so that the surface closes on the walls.
fn tile_triangles(
    topo: &Topology,
    phi: &Field<f32>,
    hi: [f32; 3],
    s: i32,
    slot: usize,
) -> Vec<[Corner; 3]> {
    let mut tris = Vec::new();
    let Some(lat) = Lattice::sample(topo, phi, hi, s, slot) else {
        return tris;
    };
    let (o, start) = (lat.origin, lat.start);
    for x in start[0]..8 * s {
        for y in start[1]..8 * s {
            for z in start[2]..8 * s {
                let corner = |c: usize| {
                    [
                        x + (c & 1) as i32,
                        y + ((c >> 1) & 1) as i32,
                        z + ((c >> 2) & 1) as i32,
                    ]
                };
                let cv: [f32; 8] = std::array::from_fn(|c| lat.vals[lat.at(corner(c))]);
                if cv.iter().all(|&v| v < 0.0) || cv.iter().all(|&v| v >= 0.0) {
                    continue;
                }
                let node = |c: usize| {
                    let k = corner(c);
                    [o[0] * s + k[0], o[1] * s + k[1], o[2] * s + k[2]]
                };
                for tet in &TETS {
                    march_tet(
                        tet,
                        &cv,
                        &|c| lat.pos(corner(c)),
                        &|c| node_key(node(c)),
                        &mut tris,
                    );
                }
            }
        }
    }
    tris
}

/// φ at the nodes of one tile's lattice: origin + k/s for k in `start`..=8s (index k + s). The
/// cubes just below the tile are its own when no tile lies there (the wall-closing layer).
struct Lattice {
    vals: Vec<f32>,
    start: [i32; 3],
    origin: Coord,
    s: i32,
    /// Nodes along each axis of `vals`.
    m: usize,
}

impl Lattice {
    /// The lattice of tile `slot`, or `None` when the surface does not cross it.
    fn sample(
        topo: &Topology,
        phi: &Field<f32>,
        hi: [f32; 3],
        s: i32,
        slot: usize,
    ) -> Option<Self> {
        let sm = Sampler::new(phi, topo, slot);
        let c = topo.coord(slot);
        let start: [i32; 3] = std::array::from_fn(|a| {
            let mut t = c;
            t[a] -= 1;
            if topo.slot(t).is_some() {
                0
            } else {
                -s
            }
        });
        let m = (9 * s + 1) as usize;
        let mut lat = Lattice {
            vals: vec![0.0f32; m * m * m],
            start,
            origin: tile_origin(c),
            s,
            m,
        };
        let (mut any_in, mut any_out) = (false, false);
        for x in start[0]..=8 * s {
            for y in start[1]..=8 * s {
                for z in start[2]..=8 * s {
                    let v = mirrored(&sm, hi, lat.pos([x, y, z]));
                    any_in |= v < 0.0;
                    any_out |= v >= 0.0;
                    let n = lat.at([x, y, z]);
                    lat.vals[n] = v;
                }
            }
        }
        (any_in && any_out).then_some(lat)
    }

    /// Index of node `k` in `vals`.
    #[inline]
    fn at(&self, k: [i32; 3]) -> usize {
        let (s, m) = (self.s, self.m);
        (((k[0] + s) as usize * m + (k[1] + s) as usize) * m) + (k[2] + s) as usize
    }

    /// Position of node `k` (index space).
    #[inline]
    fn pos(&self, k: [i32; 3]) -> [f32; 3] {
        let (o, inv) = (self.origin, 1.0 / self.s as f32);
        [
            o[0] as f32 + k[0] as f32 * inv,
            o[1] as f32 + k[1] as f32 * inv,
            o[2] as f32 + k[2] as f32 * inv,
        ]
    }
}

/// φ at `p`, mirrored (as |φ|) past the domain's last cells `hi`.
fn mirrored(sm: &Sampler, hi: [f32; 3], p: [f32; 3]) -> f32 {
    let mut q = p;
    let mut outside = false;
    for a in 0..3 {
        if q[a] < 0.0 {
            q[a] = -1.0 - q[a];
            outside = true;
        } else if q[a] > hi[a] {
            q[a] = 2.0 * hi[a] + 1.0 - q[a];
            outside = true;
        }
        q[a] = q[a].clamp(0.0, hi[a]);
    }
    let v = sm.trilinear(q);
    if outside {
        v.abs()
    } else {
        v
    }
}

/// One vertex per lattice edge, in key order (deterministic), and the triangles indexing them
/// (degenerate ones dropped).
fn weld(parts: &[Vec<[Corner; 3]>]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut keyed: Vec<((u64, u64), [f32; 3])> =
        parts.iter().flatten().flatten().copied().collect();
    keyed.par_sort_by(|a, b| a.0.cmp(&b.0));
    keyed.dedup_by(|a, b| a.0 == b.0);
    let vertices: Vec<[f32; 3]> = keyed.iter().map(|k| k.1).collect();
    let index = |k: (u64, u64)| keyed.binary_search_by(|e| e.0.cmp(&k)).expect("welded") as u32;
    let triangles: Vec<[u32; 3]> = parts
        .par_iter()
        .flat_map_iter(|p| {
            p.iter()
                .map(|t| [index(t[0].0), index(t[1].0), index(t[2].0)])
        })
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .collect();
    (vertices, triangles)
}

/// Unit normals: φ's central differences at each vertex (read within the domain's last cells
/// `hi`, one-sided at a wall), except on the caps that close the liquid on the wall planes
/// (index −½ and `hi` + ½), which take the wall's outward normal: a cap is flat, and φ's
/// gradient there says nothing about it (it shaded as stripes). A cap's vertices lie past the
/// last cell centres (on the plane, or off it on the lattice's diagonals near the free
/// surface). The wall normal gives way to
/// the gradient over the cell next to the free surface (where φ inside rises to 0 from −h), so
/// the seam between cap and free surface shades smoothly.
fn normals(
    topo: &Topology,
    phi: &Field<f32>,
    hi: [f32; 3],
    h: f32,
    vertices: &[[f32; 3]],
) -> Vec<[f32; 3]> {
    let unit = |g: [f32; 3]| {
        let len = norm(g).max(1e-20);
        [g[0] / len, g[1] / len, g[2] / len]
    };
    let inside = |p: [f32; 3]| -> [f32; 3] { std::array::from_fn(|a| p[a].clamp(0.0, hi[a])) };
    vertices
        .par_iter()
        .map(|&p| {
            let slot = topo
                .slot(tile_of(crate::particles::cell_of(inside(p))))
                .unwrap_or(0);
            let sm = Sampler::new(phi, topo, slot);
            let d = 0.5f32;
            let gradient = unit(std::array::from_fn(|a| {
                let (mut lo, mut up) = (p, p);
                lo[a] -= d;
                up[a] += d;
                let (lo, up) = (inside(lo), inside(up));
                let span = up[a] - lo[a];
                if span > 0.0 {
                    (sm.trilinear(up) - sm.trilinear(lo)) / span
                } else {
                    0.0
                }
            }));
            // Past the last cell centre lies only the closing layer: a cap.
            let wall: [f32; 3] = std::array::from_fn(|a| {
                if p[a] < 0.0 {
                    -1.0
                } else if p[a] > hi[a] {
                    1.0
                } else {
                    0.0
                }
            });
            if wall == [0.0; 3] {
                return gradient;
            }
            let w = (-sm.trilinear(inside(p)) / h).clamp(0.0, 1.0);
            let wall = unit(wall);
            unit(std::array::from_fn(|a| {
                w * wall[a] + (1.0 - w) * gradient[a]
            }))
        })
        .collect()
}

/// A triangle corner: the lattice edge it lies on (its two node keys) and its position.
type Corner = ((u64, u64), [f32; 3]);

/// The triangles of one tetrahedron's crossing, oriented with φ increasing along their normal.
fn march_tet(
    tet: &[usize; 4],
    cv: &[f32; 8],
    pos: &dyn Fn(usize) -> [f32; 3],
    key: &dyn Fn(usize) -> u64,
    out: &mut Vec<[Corner; 3]>,
) {
    let inside: Vec<usize> = tet.iter().copied().filter(|&c| cv[c] < 0.0).collect();
    let outside: Vec<usize> = tet.iter().copied().filter(|&c| cv[c] >= 0.0).collect();
    if inside.is_empty() || outside.is_empty() {
        return;
    }
    let cross = |a: usize, b: usize| -> Corner {
        let (ka, kb) = (key(a), key(b));
        // The same edge gives the same vertex whichever tile or tetrahedron computes it.
        let (a, b, ka, kb) = if ka < kb {
            (a, b, ka, kb)
        } else {
            (b, a, kb, ka)
        };
        let t = cv[a] / (cv[a] - cv[b]);
        let (pa, pb) = (pos(a), pos(b));
        (
            (ka, kb),
            std::array::from_fn(|i| pa[i] + t * (pb[i] - pa[i])),
        )
    };
    let centroid = |cs: &[usize]| -> [f32; 3] {
        let mut c = [0.0f32; 3];
        for &k in cs {
            let p = pos(k);
            for i in 0..3 {
                c[i] += p[i] / cs.len() as f32;
            }
        }
        c
    };
    let (ci, co) = (centroid(&inside), centroid(&outside));
    let outward = [co[0] - ci[0], co[1] - ci[1], co[2] - ci[2]];
    let mut emit = |a: Corner, b: Corner, c: Corner| {
        let u = [b.1[0] - a.1[0], b.1[1] - a.1[1], b.1[2] - a.1[2]];
        let v = [c.1[0] - a.1[0], c.1[1] - a.1[1], c.1[2] - a.1[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        if dot(n, outward) >= 0.0 {
            out.push([a, b, c]);
        } else {
            out.push([a, c, b]);
        }
    };
    match (inside.len(), outside.len()) {
        (1, 3) => emit(
            cross(inside[0], outside[0]),
            cross(inside[0], outside[1]),
            cross(inside[0], outside[2]),
        ),
        (3, 1) => emit(
            cross(inside[0], outside[0]),
            cross(inside[1], outside[0]),
            cross(inside[2], outside[0]),
        ),
        _ => {
            // Two and two: a quad, split along a fixed diagonal.
            let (i0, i1, o0, o1) = (inside[0], inside[1], outside[0], outside[1]);
            let (a, b, c, d) = (cross(i0, o0), cross(i0, o1), cross(i1, o1), cross(i1, o0));
            emit(a, b, c);
            emit(a, c, d);
        }
    }
}
