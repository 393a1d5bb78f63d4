//! Triangle meshes of a level set's zero crossing, by marching tetrahedra over the active tiles.
//!
//! Every cube of the sampling lattice is split into the six tetrahedra around its main diagonal
//! (the same split in every cube), so neighbouring cubes share their faces' triangulation and the
//! mesh has no cracks. Vertices on the same lattice edge are welded by a sort of their edge keys, so
//! a closed liquid gives a closed (watertight) mesh. The lattice's last layer at a wall lies on
//! the wall plane and holds φ of the cell inside lifted above zero, which closes the mesh on the
//! plane with no vertex outside the box. Specks the grid cannot hold are left out ([`pieces`]) and
//! the vertices relaxed off the lattice's pattern, within a quarter cell of the surface
//! ([`relax`]).

mod pieces;
mod relax;

use crate::grid::Domain;
use crate::grid::{tile_of, tile_origin, Coord, Field, Sampler, Topology};
use crate::vec3::{cross, dot, norm, sub};
use rayon::prelude::*;

/// A mesh in index space (cell centres at integers).
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Unit normals (the level set's gradient, bent towards the faces' where they disagree).
    pub normals: Vec<[f32; 3]>,
    /// Velocity per vertex (m/s) where the caller filled it; empty from [`extract`].
    pub velocities: Vec<[f32; 3]>,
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

/// How a mesh is drawn from a level set.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    /// Lattice nodes per cell along each axis (1 or 2).
    pub samples: u32,
    /// Rounds of λ|μ smoothing of the vertices (0: left on the lattice's edges).
    pub relax: u32,
    /// Closed pieces enclosing less than this (cells³) are left out.
    pub min_piece: f32,
}

/// The zero crossing of `phi`, drawn as `settings` say.
pub fn extract(topo: &Topology, domain: &Domain, phi: &Field<f32>, settings: Settings) -> Mesh {
    let s = settings.samples.max(1) as i32;
    let hi = [
        (domain.cells[0] - 1) as f32,
        (domain.cells[1] - 1) as f32,
        (domain.cells[2] - 1) as f32,
    ];
    // Per tile: triangle corners as (edge key, position).
    let h = domain.h() as f32;
    let walls = Walls {
        hi,
        lift: WALL_LIFT * h,
        h,
    };
    let parts: Vec<Vec<[Corner; 3]>> = (0..topo.len())
        .into_par_iter()
        .map(|slot| tile_triangles(topo, phi, &walls, s, slot))
        .collect();
    let (mut vertices, triangles) = weld(&parts);
    walls.clip(&mut vertices);
    let (mut vertices, triangles) =
        pieces::drop_small_pieces(vertices, triangles, settings.min_piece);
    relax::relax(topo, phi, &walls, &mut vertices, &triangles, settings.relax);
    let faces = face_normals(&vertices, &triangles);
    let normals = normals(topo, phi, &walls, &vertices, &faces);
    Mesh {
        vertices,
        normals,
        velocities: Vec::new(),
        triangles,
    }
}

/// The triangles of tile `slot`'s cubes, `s`³ per cell, closed on the `walls`.
fn tile_triangles(
    topo: &Topology,
    phi: &Field<f32>,
    walls: &Walls,
    s: i32,
    slot: usize,
) -> Vec<[Corner; 3]> {
    let mut tris = Vec::new();
    let Some(lat) = Lattice::sample(topo, phi, walls, s, slot) else {
        return tris;
    };
    let (o, start, end) = (lat.origin, lat.start, lat.end);
    for x in start[0]..end[0] {
        for y in start[1]..end[1] {
            for z in start[2]..end[2] {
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

/// φ at the nodes of one tile's lattice: origin + k/s for k in `start`..=`end` (index k + 2).
/// The cubes just below the tile are its own when no tile lies there, and at a wall the tile
/// takes the two layers that close the liquid there (see [`Walls`]).
struct Lattice {
    vals: Vec<f32>,
    start: [i32; 3],
    end: [i32; 3],
    origin: Coord,
    s: i32,
    /// Nodes along each axis of `vals`.
    m: usize,
    /// The domain's last cell centres.
    hi: [f32; 3],
}

impl Lattice {
    /// The lattice of tile `slot`, or `None` when the surface does not cross it.
    fn sample(
        topo: &Topology,
        phi: &Field<f32>,
        walls: &Walls,
        s: i32,
        slot: usize,
    ) -> Option<Self> {
        let sm = Sampler::new(phi, topo, slot);
        let c = topo.coord(slot);
        let o = tile_origin(c);
        let start: [i32; 3] = std::array::from_fn(|a| {
            let mut t = c;
            t[a] -= 1;
            if topo.slot(t).is_some() {
                0
            } else if c[a] == 0 {
                -2 // the wall's two layers
            } else {
                -s
            }
        });
        // At the far wall, one node more than the tile's own when its last node is the first
        // past the wall.
        let end: [i32; 3] = std::array::from_fn(|a| {
            let last = o[a] as f32 + 8.0;
            if last > walls.hi[a] && last <= walls.hi[a] + 1.0 / s as f32 + 1e-6 {
                8 * s + 1
            } else {
                8 * s
            }
        });
        let m = (8 * s + 4) as usize;
        let mut lat = Lattice {
            vals: vec![0.0f32; m * m * m],
            start,
            end,
            origin: o,
            s,
            m,
            hi: walls.hi,
        };
        let (mut any_in, mut any_out) = (false, false);
        for x in start[0]..=end[0] {
            for y in start[1]..=end[1] {
                for z in start[2]..=end[2] {
                    let v = walls.closed(&sm, lat.pos([x, y, z]));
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
        let m = self.m;
        (((k[0] + 2) as usize * m + (k[1] + 2) as usize) * m) + (k[2] + 2) as usize
    }

    /// Position of node `k` (index space). Past a wall the first node lies on its plane (index
    /// −½ or `hi` + ½) and the others a hair beyond it.
    #[inline]
    fn pos(&self, k: [i32; 3]) -> [f32; 3] {
        let (o, inv) = (self.origin, 1.0 / self.s as f32);
        std::array::from_fn(|a| {
            let x = o[a] as f32 + k[a] as f32 * inv;
            let (lo, hi) = (-0.5, self.hi[a] + 0.5);
            if x < 0.0 {
                if x >= -inv - 1e-6 {
                    lo
                } else {
                    lo - BEYOND
                }
            } else if x > self.hi[a] {
                if x <= self.hi[a] + inv + 1e-6 {
                    hi
                } else {
                    hi + BEYOND
                }
            } else {
                x
            }
        })
    }
}

/// How far past a wall plane the outer closing layer lies, in cells (its crossings are moved
/// onto the plane after).
const BEYOND: f32 = 1e-3;

/// How far above zero the outer closing layer lies, in cells.
const WALL_LIFT: f32 = 0.02;

/// The domain's walls as the mesh closes the liquid on them: two layers of nodes, one on the
/// wall plane holding φ of the cell inside (the liquid runs on to the wall level, and the free
/// surface meets it at a right angle), and one a hair beyond it, air (φ inside, but never below
/// `lift`): the cap between them lies on the plane, and no vertex outside the box once the
/// crossings a hair beyond are moved onto it.
struct Walls {
    /// The last cell centres.
    hi: [f32; 3],
    /// φ (m) of the outer layer where the liquid reaches the wall.
    lift: f32,
    /// The cell size (m).
    h: f32,
}

impl Walls {
    /// φ at `p`: of the nearest point within the cell centres, lifted to at least `lift` past a
    /// wall plane.
    fn closed(&self, sm: &Sampler, p: [f32; 3]) -> f32 {
        let q: [f32; 3] = std::array::from_fn(|a| p[a].clamp(0.0, self.hi[a]));
        let v = sm.trilinear(q);
        let beyond = (0..3).any(|a| p[a] < -0.5 || p[a] > self.hi[a] + 0.5);
        if beyond {
            v.max(self.lift)
        } else {
            v
        }
    }

    /// A sampler of φ from the tile holding `p` (clamped into the box).
    fn sampler<'a>(&self, topo: &'a Topology, phi: &'a Field<f32>, p: [f32; 3]) -> Sampler<'a> {
        let inside: [f32; 3] = std::array::from_fn(|a| p[a].clamp(0.0, self.hi[a]));
        let slot = topo
            .slot(tile_of(crate::particles::cell_of(inside)))
            .unwrap_or(0);
        Sampler::new(phi, topo, slot)
    }

    /// φ's gradient at `p` (m per cell): central differences half a cell each way, of φ closed
    /// on the walls, the stencil shortened at a wall plane.
    fn gradient(&self, sm: &Sampler, p: [f32; 3]) -> [f32; 3] {
        let d = 0.5f32;
        std::array::from_fn(|a| {
            let (mut lo, mut up) = (p, p);
            lo[a] = (lo[a] - d).max(-0.5);
            up[a] = (up[a] + d).min(self.hi[a] + 0.5);
            let span = up[a] - lo[a];
            if span > 0.0 {
                (self.closed(sm, up) - self.closed(sm, lo)) / span
            } else {
                0.0
            }
        })
    }

    /// Moves the vertices a hair past a wall plane onto it.
    fn clip(&self, vertices: &mut [[f32; 3]]) {
        for v in vertices {
            for (c, hi) in v.iter_mut().zip(self.hi) {
                *c = c.clamp(-0.5, hi + 0.5);
            }
        }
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

/// Unit normals: central differences at each vertex of φ closed on the `walls` (the field the
/// mesh is drawn from, so a film on a wall and the bevel where the free surface meets a wall read
/// the wall as the mesh does), bent towards the triangles' mean normal (`faces`) where they
/// disagree; caps on a wall plane take the wall's normal.
fn normals(
    topo: &Topology,
    phi: &Field<f32>,
    walls: &Walls,
    vertices: &[[f32; 3]],
    faces: &[[f32; 3]],
) -> Vec<[f32; 3]> {
    let hi = walls.hi;
    let unit = |g: [f32; 3]| {
        let len = norm(g).max(1e-20);
        [g[0] / len, g[1] / len, g[2] / len]
    };
    let inside = |p: [f32; 3]| -> [f32; 3] { std::array::from_fn(|a| p[a].clamp(0.0, hi[a])) };
    vertices
        .par_iter()
        .zip(faces)
        .map(|(&p, &f)| {
            let sm = walls.sampler(topo, phi, p);
            let g = unit(walls.gradient(&sm, p));
            let Some(wall) = cap_normal(p, hi) else {
                return agree_with_faces(g, f);
            };
            // The cap is flat up to the free surface, where it meets it at a right angle: the
            // seam's vertices (φ inside within a tenth of a cell of 0) take the mean of the two
            // (their faces are both, in any proportion).
            let n = if sm.trilinear(inside(p)) > -SEAM * walls.h {
                unit(std::array::from_fn(|a| g[a] + wall[a]))
            } else {
                wall
            };
            agree_with_faces(n, f)
        })
        .collect()
}

/// Vertices within this many cells of a wall plane lie on the cap there.
const ON_WALL: f32 = 0.05;
/// Depth below the free surface (cells of φ inside) above which a vertex on a wall plane is the
/// seam between cap and free surface.
const SEAM: f32 = 0.1;

/// The outward normal of the wall plane (index −½ or `hi` + ½) that vertex `p` lies on, within
/// `ON_WALL` (at an edge of the box, the mean of its two walls'): a cap is flat, and φ's
/// gradient there says nothing about it (it shaded as stripes).
fn cap_normal(p: [f32; 3], hi: [f32; 3]) -> Option<[f32; 3]> {
    let on = on_wall(p, hi);
    (on != [0.0; 3]).then(|| {
        let len = norm(on);
        on.map(|c| c / len)
    })
}

/// Per axis, −1 or 1 where `p` lies on the low or high wall plane (within `ON_WALL`), else 0.
fn on_wall(p: [f32; 3], hi: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|a| {
        if p[a] < -0.5 + ON_WALL {
            -1.0
        } else if p[a] > hi[a] + 0.5 - ON_WALL {
            1.0
        } else {
            0.0
        }
    })
}

/// Below this cosine between a vertex's normal (φ's gradient, or a wall's) and its faces' mean
/// normal the faces' mean is taken (60°), above `TRUST_GRADIENT` (53°) the normal, and a blend:
/// a normal is never more than 60° off its faces. On a sheet thinner than the gradient's
/// half-cell stencil, or a film on a wall the stencil is clamped at, the gradient reads the far
/// side or the wall.
const TRUST_FACES: f32 = 0.5;
const TRUST_GRADIENT: f32 = 0.6;

/// The gradient normal `g`, bent towards the faces' mean `f` where they disagree.
fn agree_with_faces(g: [f32; 3], f: [f32; 3]) -> [f32; 3] {
    if f == [0.0; 3] {
        return g;
    }
    let w = ((dot(g, f) - TRUST_FACES) / (TRUST_GRADIENT - TRUST_FACES)).clamp(0.0, 1.0);
    if w == 1.0 {
        return g;
    }
    let n: [f32; 3] = std::array::from_fn(|a| w * g[a] + (1.0 - w) * f[a]);
    let len = norm(n);
    if len > 0.0 {
        n.map(|c| c / len)
    } else {
        f
    }
}

/// The area-weighted mean of each vertex's triangles' normals (unit; zero where every triangle
/// is degenerate), summed in triangle order.
fn face_normals(vertices: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut sum = vec![[0.0f32; 3]; vertices.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        let n = cross(sub(b, a), sub(c, a));
        for &i in t {
            for k in 0..3 {
                sum[i as usize][k] += n[k];
            }
        }
    }
    sum.into_iter()
        .map(|n| {
            let len = norm(n);
            if len > 0.0 {
                n.map(|c| c / len)
            } else {
                n
            }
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
    // The corners inside (side 0) and outside (side 1), in the tetrahedron's order.
    let (mut sides, mut count) = ([[0usize; 4]; 2], [0usize; 2]);
    for &c in tet {
        let side = (cv[c] >= 0.0) as usize;
        sides[side][count[side]] = c;
        count[side] += 1;
    }
    if count[0] == 0 || count[1] == 0 {
        return;
    }
    let (inside, outside) = (&sides[0][..count[0]], &sides[1][..count[1]]);
    let crossing = |a: usize, b: usize| -> Corner {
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
    let (ci, co) = (centroid(inside), centroid(outside));
    let outward = [co[0] - ci[0], co[1] - ci[1], co[2] - ci[2]];
    let mut emit = |a: Corner, b: Corner, c: Corner| {
        let n = cross(sub(b.1, a.1), sub(c.1, a.1));
        if dot(n, outward) >= 0.0 {
            out.push([a, b, c]);
        } else {
            out.push([a, c, b]);
        }
    };
    match (inside.len(), outside.len()) {
        (1, 3) => emit(
            crossing(inside[0], outside[0]),
            crossing(inside[0], outside[1]),
            crossing(inside[0], outside[2]),
        ),
        (3, 1) => emit(
            crossing(inside[0], outside[0]),
            crossing(inside[1], outside[0]),
            crossing(inside[2], outside[0]),
        ),
        _ => {
            // Two and two: a quad, split along a fixed diagonal.
            let (i0, i1, o0, o1) = (inside[0], inside[1], outside[0], outside[1]);
            let (a, b, c, d) = (
                crossing(i0, o0),
                crossing(i0, o1),
                crossing(i1, o1),
                crossing(i1, o0),
            );
            emit(a, b, c);
            emit(a, c, d);
        }
    }
}
