//! Obstacles: their signed distance sampled at cell corners on active tiles, and the open
//! fraction of each MAC face that the variational pressure solve (Batty, Bertails, Bridson 2007)
//! weights with. A scene without obstacles has no solid field at all: only the domain walls close
//! faces then. An obstacle may move ([`Motion`]): the solid is then a function of time, and the
//! tiles it passes are evaluated again every step.

mod fraction;
mod motion;
mod surface;

pub use fraction::{fraction_inside_quad, fraction_inside_segment};
pub use motion::{normal_speed, Interpolation, Key, Keyframes, Motion, Placement, Pose, Sequence};
pub use surface::surface_tiles;

use crate::grid::{
    local_coord, tile_origin, tile_voxels, Domain, Field, Halo, SubField, Topology, TILE_VOXELS,
};
use crate::shapes::Shape;
use crate::vec3::add;
use rayon::prelude::*;

/// A solid, still or moving.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Its shape (where keyframes start from; a sequence's first frame).
    pub shape: Shape,
    /// Solid outside the shape instead of inside (a container).
    pub invert: bool,
    /// How it moves; `None` for a static obstacle.
    pub motion: Option<Motion>,
}

/// Cells (of the grid's spacing) a moving obstacle's distance reaches before it is clamped: far
/// from it the solid field is then the same at every moment, so only the tiles near its path
/// need evaluating again. Four cells cover the particles' push-out, the obstacle images of the
/// particle surface and the blend's ramp near solids.
pub const MOVING_REACH_CELLS: f64 = 4.0;

/// The union of a scene's obstacles at one moment.
#[derive(Clone, Debug, Default)]
pub struct Solids {
    /// The obstacles, united.
    pub obstacles: Vec<Obstacle>,
    /// The moment the solid is evaluated at (s).
    pub time: f64,
    /// How far a moving obstacle's distance reaches (m), [`MOVING_REACH_CELLS`] cells.
    pub reach: f64,
}

/// The obstacles placed at one moment, for evaluating many points.
pub struct Snapshot<'a> {
    solids: &'a Solids,
    places: Vec<Option<Placement>>,
}

impl Snapshot<'_> {
    /// One obstacle's distance (a moving one's clamped to ±reach).
    fn distance(&self, i: usize, p: [f64; 3]) -> f64 {
        let o = &self.solids.obstacles[i];
        let d = match (&o.motion, &self.places[i]) {
            (Some(m), Some(at)) => m
                .sdf_placed(&o.shape, at, p)
                .clamp(-self.solids.reach, self.solids.reach),
            _ => o.shape.sdf(p),
        };
        if o.invert {
            -d
        } else {
            d
        }
    }

    /// Signed distance to the nearest obstacle, negative inside.
    pub fn sdf(&self, p: [f64; 3]) -> f64 {
        self.nearest(p).0
    }

    /// Obstacle `i`'s signed distance, a moving one's unclamped (its true geometry).
    pub fn exact_distance(&self, i: usize, p: [f64; 3]) -> f64 {
        let o = &self.solids.obstacles[i];
        let d = match (&o.motion, &self.places[i]) {
            (Some(m), Some(at)) => m.sdf_placed(&o.shape, at, p),
            _ => o.shape.sdf(p),
        };
        if o.invert {
            -d
        } else {
            d
        }
    }

    /// The signed distance to the nearest obstacle and which one it is.
    pub fn nearest(&self, p: [f64; 3]) -> (f64, Option<usize>) {
        let mut best = (f64::INFINITY, None);
        for i in 0..self.places.len() {
            let d = self.distance(i, p);
            if d < best.0 {
                best = (d, Some(i));
            }
        }
        best
    }

    /// The velocity at a world point of obstacle `i` (zero if it stands still) over a step of
    /// `dt` from `before` to this moment.
    pub fn velocity(&self, before: &Snapshot, i: usize, p: [f64; 3], dt: f64) -> [f64; 3] {
        let o = &self.solids.obstacles[i];
        match (&o.motion, &before.places[i], &self.places[i]) {
            (Some(m), Some(a), Some(b)) => m.velocity_placed(&o.shape, (a, b), p, dt),
            _ => [0.0; 3],
        }
    }
}

/// Where the solid changed over a step.
pub enum Changed {
    /// Nowhere: no obstacle moved.
    Nowhere,
    /// Within these world boxes.
    Within(Vec<([f64; 3], [f64; 3])>),
    /// Anywhere (an unbounded shape moved).
    Anywhere,
}

impl Solids {
    /// The obstacles of a scene with cells of `h`, at time 0.
    pub fn new(obstacles: Vec<Obstacle>, h: f64) -> Solids {
        Solids {
            obstacles,
            time: 0.0,
            reach: MOVING_REACH_CELLS * h,
        }
    }

    /// Whether there is anything solid besides the domain walls.
    pub fn is_empty(&self) -> bool {
        self.obstacles.is_empty()
    }

    /// Whether some obstacle moves.
    pub fn any_moving(&self) -> bool {
        self.obstacles.iter().any(|o| o.motion.is_some())
    }

    /// Where every obstacle is at `time`.
    pub fn at(&self, time: f64) -> Snapshot<'_> {
        Snapshot {
            solids: self,
            places: self
                .obstacles
                .iter()
                .map(|o| o.motion.as_ref().map(|m| m.place(time)))
                .collect(),
        }
    }

    /// Signed distance to the nearest obstacle at a world point now, negative inside (moving
    /// obstacles' distances clamped to ±`reach`).
    pub fn sdf(&self, p: [f64; 3]) -> f64 {
        self.at(self.time).sdf(p)
    }

    /// The fastest any obstacle's surface moves between `t0` and `t1` (m/s).
    pub fn max_speed(&self, t0: f64, t1: f64, domain: &Domain) -> f64 {
        let size = domain.size();
        let o = domain.transform.origin;
        let bounds = (o, std::array::from_fn(|a| o[a] + size[a]));
        self.obstacles
            .iter()
            .filter_map(|ob| ob.motion.as_ref().map(|m| (m, &ob.shape)))
            .filter(|(m, _)| m.moves_between(t0, t1))
            .map(|(m, shape)| m.max_speed(shape, t0, t1, bounds))
            .fold(0.0, f64::max)
    }

    /// Where the solid field differs between `t0` and `t1`: the moving obstacles' surfaces at
    /// both times, widened by their reach.
    pub fn changed(&self, t0: f64, t1: f64) -> Changed {
        let mut boxes = Vec::new();
        for o in &self.obstacles {
            let Some(m) = &o.motion else { continue };
            if !m.moves_between(t0, t1) {
                continue;
            }
            match m.swept_bounds(&o.shape, t0, t1) {
                Some((lo, hi)) => {
                    boxes.push((lo.map(|v| v - self.reach), hi.map(|v| v + self.reach)))
                }
                None => return Changed::Anywhere,
            }
        }
        if boxes.is_empty() {
            Changed::Nowhere
        } else {
            Changed::Within(boxes)
        }
    }

    /// The node signed distances of one tile: voxel (i,j,k) holds the value at the cell's lowest
    /// corner, world `origin + (i,j,k)·h`.
    pub fn node_tile(&self, domain: &Domain, tile: [i32; 3]) -> [f32; TILE_VOXELS] {
        let now = self.at(self.time);
        let o = tile_origin(tile);
        let h = domain.h();
        let w = domain.transform.origin;
        let mut out = [0.0f32; TILE_VOXELS];
        for ((_, c), v) in tile_voxels(o).zip(out.iter_mut()) {
            let p = [
                w[0] + c[0] as f64 * h,
                w[1] + c[1] as f64 * h,
                w[2] + c[2] as f64 * h,
            ];
            *v = now.sdf(p) as f32;
        }
        out
    }

    /// A node-distance field on every tile of `topology`.
    pub fn node_field(&self, domain: &Domain, topology: &Topology) -> Field<f32> {
        let mut f = Field::new(topology, f32::MAX);
        f.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| *t = self.node_tile(domain, topology.coord(s)));
        f
    }
}

/// Whether tile `tile`'s cells and nodes (and the faces between) meet the region `changed`.
pub fn tile_changed(domain: &Domain, changed: &Changed, tile: [i32; 3]) -> bool {
    match changed {
        Changed::Nowhere => false,
        Changed::Anywhere => true,
        Changed::Within(boxes) => {
            let h = domain.h();
            let o = domain.transform.origin;
            let t0 = tile_origin(tile);
            let lo: [f64; 3] = std::array::from_fn(|a| o[a] + t0[a] as f64 * h);
            let hi: [f64; 3] = std::array::from_fn(|a| lo[a] + 8.0 * h);
            boxes
                .iter()
                .any(|(bl, bh)| (0..3).all(|a| lo[a] <= bh[a] && hi[a] >= bl[a]))
        }
    }
}

/// The solid's velocity on the faces of the tiles where it changed over the step `t0`..`t1`
/// (face `a` of voxel v at its centre), zero on faces the domain's walls close and on faces
/// more than a cell from the solid (no weight there reads it). Blocks only where some face
/// moves.
pub fn face_velocities(
    domain: &Domain,
    topology: &Topology,
    solids: &Solids,
    t0: f64,
    t1: f64,
) -> [SubField<f32>; 3] {
    let changed = solids.changed(t0, t1);
    let h = domain.h();
    std::array::from_fn(|axis| {
        SubField::from_blocks(topology, 0.0f32, 0.0, |s, out| {
            let tile = topology.coord(s);
            if !tile_changed(domain, &changed, tile) {
                return;
            }
            let (before, after) = (solids.at(t0), solids.at(t1));
            for ((_, c), v) in tile_voxels(tile_origin(tile)).zip(out.iter_mut()) {
                if face_open_in_domain(domain, c, axis) == 0.0 {
                    continue;
                }
                let mut p = domain.transform.voxel_center(c);
                p[axis] -= 0.5 * h;
                // The nearest obstacle's, if the face lies within a cell of the solid.
                match after.nearest(p) {
                    (d, Some(i)) if d <= h => {
                        *v = after.velocity(&before, i, p, t1 - t0)[axis] as f32;
                    }
                    _ => {}
                }
            }
        })
    })
}

/// Per slot, 1 for a cell whose centre lies outside the solid both at `t0` and at `t1` (its
/// level set came through the step intact), 0 for one inside at either: covered by a moving
/// solid, or uncovered by it (advected from inside the solid). Only tiles where the solid
/// changed can hold zeros.
pub fn intact_cells(
    domain: &Domain,
    topology: &Topology,
    solids: &Solids,
    t0: f64,
    t1: f64,
) -> Field<u8> {
    let changed = solids.changed(t0, t1);
    let mut f = Field::new(topology, 1u8);
    f.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, out)| {
            let tile = topology.coord(s);
            if !tile_changed(domain, &changed, tile) {
                return;
            }
            let (before, after) = (solids.at(t0), solids.at(t1));
            for ((_, c), v) in tile_voxels(tile_origin(tile)).zip(out.iter_mut()) {
                let p = domain.transform.voxel_center(c);
                if before.sdf(p) < 0.0 || after.sdf(p) < 0.0 {
                    *v = 0;
                }
            }
        });
    f
}

/// Per axis, 1 on the faces obstacles close (weight 0 inside the domain): barriers that the
/// velocity's extrapolation does not cross. The domain's walls are not marked: nothing lies
/// beyond them.
pub fn barriers(
    domain: &Domain,
    topology: &Topology,
    weights: &[SubField<f32>; 3],
) -> [SubField<u8>; 3] {
    std::array::from_fn(|axis| {
        let w = &weights[axis];
        SubField::from_blocks(topology, 0u8, 0, |s, out| {
            if !w.has(s) {
                return;
            }
            let o = tile_origin(topology.coord(s));
            for (n, (b, &wn)) in out.iter_mut().zip(w.tile(s).iter()).enumerate() {
                if wn <= 0.0 && face_open_in_domain(domain, add(o, local_coord(n)), axis) > 0.0 {
                    *b = 1;
                }
            }
        })
    })
}

/// Open fractions below this count as closed.
pub const MIN_OPEN_FRACTION: f32 = 0.01;

/// Open fractions of the three faces stored at each voxel (face `a` of voxel v lies between cells
/// `v - e_a` and `v`), from the domain walls and, when present, the obstacles' node distances.
/// Held only on the tiles where some face is not fully open (walls, obstacles): every other
/// tile of the topology reads 1, and tiles beyond it 0 (closed).
pub fn face_weights(
    domain: &Domain,
    topology: &Topology,
    solid: Option<&Field<f32>>,
) -> [SubField<f32>; 3] {
    std::array::from_fn(|axis| {
        SubField::from_blocks(topology, 0.0f32, 1.0, |s, out| {
            tile_face_weights(domain, topology, solid, axis, s, out)
        })
    })
}

/// The open fractions of the faces of one axis stored in tile `s`.
fn tile_face_weights(
    domain: &Domain,
    topology: &Topology,
    solid: Option<&Field<f32>>,
    axis: usize,
    s: usize,
    out: &mut [f32; TILE_VOXELS],
) {
    let o = tile_origin(topology.coord(s));
    let nb = solid.map(|f| f.neighborhood(topology, s));
    let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
    for (n, wv) in out.iter_mut().enumerate() {
        let l = local_coord(n);
        let g = add(o, l);
        let mut open = face_open_in_domain(domain, g, axis);
        if open > 0.0 {
            if let Some(nb) = &nb {
                // The face's four corners: nodes v, v+e_b, v+e_c, v+e_b+e_c (cyclic order). A
                // corner on a closed high wall lies in a tile beyond the domain, which is never
                // active (it would read as no solid, opening the last row of faces through any
                // obstacle that meets the wall): it takes the node a cell inside.
                let at = |db: i32, dc: i32| {
                    let mut q = l;
                    for (axis, d) in [(b, db), (c, dc)] {
                        let inside = d == 0 || g[axis] + 1 < domain.cells[axis];
                        if inside || domain.is_open(axis, 1) {
                            q[axis] += d;
                        }
                    }
                    nb.at(q[0], q[1], q[2])
                };
                let inside = fraction_inside_quad(at(0, 0), at(1, 0), at(1, 1), at(0, 1));
                open = 1.0 - inside;
                // A sliver of a face barely constrains the divergence, so the projection
                // leaves its velocity free to run away (60 m/s seen at w = 5e-4 beside the
                // obstacle course's posts): treat it as closed.
                if open < MIN_OPEN_FRACTION {
                    open = 0.0;
                }
            }
        }
        *wv = open;
    }
}

/// 1 for a face between two cells the liquid may occupy, 0 for a face on or beyond a wall.
#[inline]
fn face_open_in_domain(domain: &Domain, g: [i32; 3], axis: usize) -> f32 {
    for (a, &ga) in g.iter().enumerate() {
        let lo = if domain.is_open(a, 0) { -8 } else { 0 };
        let hi = if domain.is_open(a, 1) {
            domain.cells[a] + 8
        } else {
            domain.cells[a]
        };
        if a == axis {
            // Faces 0..=cells; the wall faces themselves are closed.
            let closed_lo = !domain.is_open(a, 0) && ga <= 0;
            let closed_hi = !domain.is_open(a, 1) && ga >= domain.cells[a];
            if closed_lo || closed_hi || ga < lo || ga > hi {
                return 0.0;
            }
        } else if ga < lo || ga >= hi {
            return 0.0;
        }
    }
    1.0
}

/// Missing tiles of the box evaluated together before [`capacity`] checks whether it has found
/// room enough.
const ROOM_CHUNK: u64 = 4096;

/// The volume the liquid can occupy (m³): the open part of the box's cells, from the obstacles'
/// node distances (`solid`) on the active tiles and from `solids` on the box's missing tiles
/// (those in air or inside an obstacle). `global` lists every active tile of the run (sorted).
/// The missing tiles are visited in chunks, in the box's order, until the room exceeds `enough`
/// by 1 % (a drop in a large domain finds that in the first chunk; an obstacle covering the
/// domain visits every tile): the result is the room, or a lower bound above `enough`. `None`
/// where a face is open (the room is unbounded). Collective.
pub fn capacity(
    domain: &Domain,
    topology: &Topology,
    solids: &Solids,
    solid: &Field<f32>,
    global: &[[i32; 3]],
    enough: f64,
    halo: &dyn Halo,
) -> Option<f64> {
    if domain.any_open() {
        return None;
    }
    let parts: Vec<f64> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            if !halo.owns(s) || domain.tile_beyond_box(topology.coord(s)) {
                return 0.0;
            }
            tile_room(domain, topology, solids, solid, s)
        })
        .collect();
    let room = halo.sum(topology, &parts);
    Some(with_missing_room(
        domain,
        solids,
        global,
        room,
        1.01 * enough,
    ))
}

/// The open volume (m³) of active tile `s`'s cells, from the obstacles' node distances `solid`.
fn tile_room(
    domain: &Domain,
    topology: &Topology,
    solids: &Solids,
    solid: &Field<f32>,
    s: usize,
) -> f64 {
    let (h, cell) = (domain.h(), domain.h().powi(3));
    let open = |d: f64| (0.5 + d / h).clamp(0.0, 1.0);
    let t = topology.coord(s);
    // A cell whose upper corners lie in a missing tile (which reads as no solid) takes
    // the obstacles' distance at its centre, as the missing tiles do.
    let edge = (1..8).any(|c| {
        let n = [t[0] + (c >> 2 & 1), t[1] + (c >> 1 & 1), t[2] + (c & 1)];
        !domain.tile_beyond_box(n)
            && topology
                .neighbor(s, [n[0] - t[0], n[1] - t[1], n[2] - t[2]])
                .is_none()
    });
    if edge {
        let now = solids.at(solids.time);
        let mask = topology.active_mask(s);
        let cells = tile_voxels(tile_origin(t)).filter(|&(k, _)| mask.get(k));
        let sum: f64 = cells
            .map(|(_, c)| open(now.sdf(domain.transform.voxel_center(c))))
            .sum();
        return sum * cell;
    }
    let nodes = solid.neighborhood(topology, s);
    let o = tile_origin(t);
    // A corner on a closed high wall lies in a tile beyond the box, never active (it
    // would read as no solid): the cell takes the node a cell inside, as the faces do.
    let corner = |l: [i32; 3], a: usize, d: i32| {
        let last = o[a] + l[a] + 1 >= domain.cells[a] && !domain.is_open(a, 1);
        l[a] + if last { 0 } else { d }
    };
    let cells = topology.active_mask(s).iter_ones();
    let sum: f64 = cells
        .map(|k| {
            let l = local_coord(k);
            let mut d = 0.0f32;
            for c in 0..8 {
                let q = [(c >> 2) & 1, (c >> 1) & 1, c & 1];
                d += nodes.at(corner(l, 0, q[0]), corner(l, 1, q[1]), corner(l, 2, q[2]));
            }
            open(0.125 * d as f64)
        })
        .sum();
    sum * cell
}

/// `room` plus the open volume (m³) of the box's tiles that hold no state (`global`: every tile
/// that does, sorted), visited in chunks until the sum passes `wanted` (or the box ends).
fn with_missing_room(
    domain: &Domain,
    solids: &Solids,
    global: &[[i32; 3]],
    mut room: f64,
    wanted: f64,
) -> f64 {
    let dim = crate::grid::TILE_DIM;
    let n: [u64; 3] = std::array::from_fn(|a| ((domain.cells[a] + dim - 1) / dim) as u64);
    let box_tiles = n[0] * n[1] * n[2];
    let now = solids.at(solids.time);
    let mut first = 0;
    while first < box_tiles && room <= wanted {
        let last = (first + ROOM_CHUNK).min(box_tiles);
        // Summed in the box's order, so every thread count and rank gets the same bits.
        let parts: Vec<f64> = (first..last)
            .into_par_iter()
            .map(|i| {
                let t = [
                    (i / (n[1] * n[2])) as i32,
                    ((i / n[2]) % n[1]) as i32,
                    (i % n[2]) as i32,
                ];
                if global.binary_search(&t).is_ok() {
                    return 0.0;
                }
                missing_tile_room(domain, &now, t)
            })
            .collect();
        room += parts.iter().sum::<f64>();
        first = last;
    }
    room
}

/// The open volume of a tile that holds no state (m³), from the obstacles' signed distance, by
/// blocks of 4³ cells: the distance is 1-Lipschitz (a moving obstacle's clamp keeps that), so a
/// block whose centre lies farther from every surface than its cells reach is open or solid
/// whole, and only the blocks near a surface are evaluated cell by cell.
fn missing_tile_room(domain: &Domain, now: &Snapshot, t: [i32; 3]) -> f64 {
    let h = domain.h();
    let open = |d: f64| (0.5 + d / h).clamp(0.0, 1.0);
    let reach = 1.5 * 3f64.sqrt() * h + 0.5 * h;
    let o = tile_origin(t);
    let mut sum = 0.0;
    for b in 0..8 {
        let lo = [
            o[0] + 4 * (b >> 2 & 1),
            o[1] + 4 * (b >> 1 & 1),
            o[2] + 4 * (b & 1),
        ];
        let cells = || {
            (0..64)
                .map(move |k| [lo[0] + (k >> 4), lo[1] + (k >> 2 & 3), lo[2] + (k & 3)])
                .filter(|c| domain.contains(*c))
        };
        let c = domain.transform.voxel_center(lo);
        let d = now.sdf([c[0] + 1.5 * h, c[1] + 1.5 * h, c[2] + 1.5 * h]);
        sum += if d >= reach {
            cells().count() as f64
        } else if d <= -reach {
            0.0
        } else {
            cells()
                .map(|c| open(now.sdf(domain.transform.voxel_center(c))))
                .sum()
        };
    }
    sum * h.powi(3)
}
