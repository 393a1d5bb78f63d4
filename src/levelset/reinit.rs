//! Reinitialisation: φ becomes the signed distance to its own zero set without moving it.
//!
//! Cells next to a sign change keep their value where |∇φ| is within 20 % of one and no axis crosses
//! the surface on both sides (so a distance function is left exactly as it is and a resting surface
//! never drifts); elsewhere (sheets a cell or two thick, distorted profiles) they get the distance to the plane through their axis
//! crossings, which leaves each linear zero crossing where it was. They are held fixed while the eikonal equation |∇φ| = 1 is solved outwards by fast sweeping
//! (Zhao 2005): Gauss–Seidel inside each tile in one of the eight sweep orders, Jacobi between tiles,
//! so each pass is parallel over tiles and independent of the thread count.

use crate::grid::Domain;
use crate::grid::{local_coord, tile_origin, Field, Halo, Topology, NO_SLOT, TILE_VOXELS};
use crate::vec3::{add, dot};
use rayon::prelude::*;

/// Interface cells whose |∇φ| is within this of 1 keep their value.
const GRADIENT_TOLERANCE: f32 = 0.2;

/// What reinitialisation may do to the cells next to the surface.
#[derive(Clone, Copy)]
pub enum Interface<'a> {
    /// Re-estimate their distances where φ is not distance-like (the level-set method).
    Redistance,
    /// Keep them exactly: the surface is defined elsewhere (by particles), and only the rest of
    /// the band becomes a distance to it.
    Keep,
    /// Keep them where the field is positive (EXNB-FLIP's θ), re-estimate elsewhere.
    KeepWhere(&'a Field<f32>),
}

/// What a reinitialisation did.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct ReinitStats {
    /// Sweeps run.
    pub sweeps: u32,
    /// Tiles reinitialised.
    pub tiles: usize,
    /// Largest change in the last sweep (m).
    pub last_change: f32,
}

/// The tiles whose values can change: any tile holding a value inside the band, and its neighbours.
/// Each process decides for the tiles it owns; ghost tiles take their owners' decision.
fn tiles_in_band(topology: &Topology, phi: &Field<f32>, band: f32, halo: &dyn Halo) -> Vec<usize> {
    let inside: Vec<bool> = phi
        .tiles()
        .par_iter()
        .map(|t| t.iter().any(|v| v.abs() < band))
        .collect();
    let mut member: Vec<f32> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let near = halo.owns(s)
                && topology
                    .neighbors(s)
                    .iter()
                    .any(|&n| n != NO_SLOT && inside[n as usize]);
            near as u8 as f32
        })
        .collect();
    halo.refresh_slice(&mut member, 1);
    (0..topology.len()).filter(|&s| member[s] > 0.0).collect()
}

/// Reinitialises φ on the band tiles (or only on `work`, reading the other tiles as fixed: used for
/// tiles just added to the band). `band` is the clamp in metres; at most `max_sweeps` sweeps.
/// Ghost tiles are refreshed after every pass, and the sweeps stop when no process has a tile left
/// to sweep.
#[allow(clippy::too_many_arguments)]
pub fn reinitialize(
    topology: &Topology,
    domain: &Domain,
    phi: &mut Field<f32>,
    band: f32,
    work: Option<&[usize]>,
    max_sweeps: u32,
    interface: Interface,
    halo: &dyn Halo,
) -> ReinitStats {
    let work: Vec<usize> = match work {
        Some(w) => w.to_vec(),
        None => tiles_in_band(topology, phi, band, halo),
    };
    if !halo.any(!work.is_empty()) {
        return ReinitStats::default();
    }
    let fixed = fix_interface(topology, domain, phi, &work, interface, band, halo);
    halo.refresh(phi);
    let owned_work = work.iter().filter(|&&s| halo.owns(s)).count();
    let tiles = halo.total(owned_work as u64) as usize;
    let (sweeps, last_change) =
        sweep_until_settled(topology, domain, phi, &work, &fixed, band, max_sweeps, halo);
    ReinitStats {
        tiles,
        sweeps,
        last_change,
    }
}

/// The interface cells' distances (fixed for the sweeps), ±band elsewhere, written into `phi` on
/// the `work` tiles; returns which cells are fixed, per work tile. Ghost tiles keep their values
/// (refreshed from their owners, never swept here).
fn fix_interface(
    topology: &Topology,
    domain: &Domain,
    phi: &mut Field<f32>,
    work: &[usize],
    interface: Interface,
    band: f32,
    halo: &dyn Halo,
) -> Vec<[bool; TILE_VOXELS]> {
    let h = domain.h() as f32;
    // Which interface cells are already distance-like (a first pass, so that both cells of a
    // crossing can be asked).
    let mut like = Field::new(topology, 0u8);
    let flags: Vec<[u8; TILE_VOXELS]> = work
        .par_iter()
        .map(|&s| interface_pass(topology, domain, phi, None, interface, s, band, h).2)
        .collect();
    for (&s, f) in work.iter().zip(flags) {
        *like.tile_mut(s) = f;
    }
    // Initial values: distances at the interface (fixed), ±band elsewhere.
    let init: Vec<([f32; TILE_VOXELS], [bool; TILE_VOXELS])> = work
        .par_iter()
        .map(|&s| {
            if !halo.owns(s) {
                // Refreshed from its owner, and never swept here.
                return (*phi.tile(s), [true; TILE_VOXELS]);
            }
            let (v, f, _) =
                interface_pass(topology, domain, phi, Some(&like), interface, s, band, h);
            (v, f)
        })
        .collect();
    let mut fixed = Vec::with_capacity(work.len());
    for (&s, (vals, fix)) in work.iter().zip(init) {
        *phi.tile_mut(s) = vals;
        fixed.push(fix);
    }
    fixed
}

/// Fast sweeping over the owned `work` tiles, in the eight sweep orders in turn, until no tile
/// changes by more than 1e-5 h or `max_sweeps` is reached; only tiles that may still change (those
/// that changed last time, and their neighbours) sweep again. Returns the sweeps taken and the
/// last sweep's largest change. Collective.
#[allow(clippy::too_many_arguments)]
fn sweep_until_settled(
    topology: &Topology,
    domain: &Domain,
    phi: &mut Field<f32>,
    work: &[usize],
    fixed: &[[bool; TILE_VOXELS]],
    band: f32,
    max_sweeps: u32,
    halo: &dyn Halo,
) -> (u32, f32) {
    let h = domain.h() as f32;
    let mut done = (0, 0.0);
    let tol = 1e-5 * h;
    // Sweep only tiles that may still change: those that changed last time and their neighbours.
    let mut in_work = vec![false; topology.len()];
    for &s in work {
        in_work[s] = true;
    }
    let index_of: Vec<u32> = {
        let mut v = vec![u32::MAX; topology.len()];
        for (i, &s) in work.iter().enumerate() {
            v[s] = i as u32;
        }
        v
    };
    // Each process sweeps the tiles it owns.
    let mut live: Vec<usize> = (0..work.len()).filter(|&i| halo.owns(work[i])).collect();
    for sweep in 0..max_sweeps {
        let dir = [
            if sweep & 1 == 0 { 1 } else { -1 },
            if sweep & 2 == 0 { 1 } else { -1 },
            if sweep & 4 == 0 { 1 } else { -1 },
        ];
        let updated: Vec<([f32; TILE_VOXELS], f32)> = live
            .par_iter()
            .map(|&i| sweep_tile(topology, domain, phi, work[i], &fixed[i], dir, band, h))
            .collect();
        let mut change = 0.0f32;
        // Tiles that changed (or that run before every sweep order has run once), whose
        // neighbours sweep again; ghost tiles take their owners' marks.
        let mut marks = vec![0.0f32; topology.len()];
        for (&i, (vals, c)) in live.iter().zip(updated) {
            let s = work[i];
            *phi.tile_mut(s) = vals;
            if halo.owns(s) {
                change = change.max(c);
            }
            if c > tol || sweep < 7 {
                marks[s] = 1.0;
            }
        }
        // The next sweep's upwind stencil reads one cell along each axis: the facing layers.
        halo.refresh_faces(phi);
        halo.refresh_slice(&mut marks, 1);
        let mut next = vec![false; work.len()];
        for (s, _) in marks.iter().enumerate().filter(|(_, &m)| m > 0.0) {
            for &n in topology.neighbors(s) {
                if n != NO_SLOT && in_work[n as usize] {
                    next[index_of[n as usize] as usize] = true;
                }
            }
        }
        done = (sweep + 1, halo.max(change as f64) as f32);
        live = (0..work.len())
            .filter(|&i| next[i] && halo.owns(work[i]))
            .collect();
        if !halo.any(!live.is_empty()) {
            break;
        }
    }
    // What reads φ after reaches further: the near ghosts whole again.
    halo.refresh(phi);
    done
}

/// Side of a tile with a one-cell halo: the passes' working copies.
const PADDED: usize = 10;
/// Cells in a padded working copy.
const PADDED_CELLS: usize = PADDED * PADDED * PADDED;
/// Index steps along x, y and z in a padded working copy.
const STRIDE: [usize; 3] = [PADDED * PADDED, PADDED, 1];

/// Index in a padded working copy of the cell at tile-local (x, y, z), each in -1..=8.
#[inline(always)]
fn padded_index(x: i32, y: i32, z: i32) -> usize {
    ((x + 1) as usize * PADDED + (y + 1) as usize) * PADDED + (z + 1) as usize
}

/// A padded working copy of the tile at origin `o` and its one-cell halo: `read(q, beyond)` gives
/// each cell's value from tile-local `q`, the cell mirrored back inside at the box's faces (walls
/// and open faces alike), and whether it lay beyond one.
fn padded<T: Copy + Default>(
    domain: &Domain,
    o: [i32; 3],
    interior: bool,
    mut read: impl FnMut([i32; 3], bool) -> T,
) -> [T; PADDED_CELLS] {
    let mut out = [T::default(); PADDED_CELLS];
    for x in -1..9 {
        for y in -1..9 {
            for z in -1..9 {
                let (q, beyond) = if interior {
                    ([x, y, z], false)
                } else {
                    let g = add(o, [x, y, z]);
                    let m = domain.clamp_box(g);
                    ([m[0] - o[0], m[1] - o[1], m[2] - o[2]], m != g)
                };
                out[padded_index(x, y, z)] = read(q, beyond);
            }
        }
    }
    out
}

/// Distances of the cells next to a sign change (fixed) and ±band for the others of tile `s`,
/// and per cell whether it is an interface cell whose value is distance-like. With `like` (the
/// flags of a first pass), a value is kept only if every cell it shares a crossing with is
/// distance-like too, so the two cells of a crossing are kept or re-estimated together and the
/// crossing never moves.
#[allow(clippy::too_many_arguments)]
fn interface_pass(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    like: Option<&Field<u8>>,
    interface: Interface,
    s: usize,
    band: f32,
    h: f32,
) -> ([f32; TILE_VOXELS], [bool; TILE_VOXELS], [u8; TILE_VOXELS]) {
    let nb = phi.neighborhood(topology, s);
    let keep_tile = match interface {
        Interface::KeepWhere(f) => Some(f.tile(s)),
        _ => None,
    };
    let ln = like.map(|f| f.neighborhood(topology, s));
    let mut flags = [0u8; TILE_VOXELS];
    let o = tile_origin(topology.coord(s));
    let mask = topology.active_mask(s);
    let interior = domain.tile_is_interior(topology.coord(s));
    // φ and the first pass's flags on the tile and a one-cell halo, mirrored at closed walls
    // (a cell beyond one reads its mirror, the cell itself), so every read is a fixed offset.
    let cells = padded(domain, o, interior, |q, _| {
        let like = ln.as_ref().map_or(0, |ln| ln.at(q[0], q[1], q[2]));
        (nb.at(q[0], q[1], q[2]), like)
    });
    let mut vals = [band; TILE_VOXELS];
    let mut fix = [true; TILE_VOXELS];
    for n in 0..TILE_VOXELS {
        if !mask.get(n) {
            continue; // outside the domain: air, held fixed
        }
        let l = local_coord(n);
        let c = padded_index(l[0], l[1], l[2]);
        let p = cells[c].0;
        let inside = p < 0.0;
        let Crossings {
            partners_like,
            crossing,
            two_sided,
            grad_sq,
            inv_sq,
            on_surface,
        } = crossings(&cells, c, h, ln.is_some());
        let sign = if inside { -1.0 } else { 1.0 };
        if !crossing {
            vals[n] = sign * band;
            fix[n] = false;
            continue;
        }
        let grad = grad_sq.sqrt() / h;
        let keep = match interface {
            Interface::Redistance => false,
            Interface::Keep => true,
            Interface::KeepWhere(_) => keep_tile.is_some_and(|t| t[n] > 0.0),
        };
        let distance_like = keep || (!two_sided && (grad - 1.0).abs() <= GRADIENT_TOLERANCE);
        flags[n] = distance_like as u8;
        vals[n] = if keep || (distance_like && partners_like) {
            // Already distance-like: kept exactly, so reinitialisation never moves it.
            p
        } else if on_surface {
            0.0
        } else {
            // The distance to the plane through the axis crossings: every crossing stays where
            // linear interpolation put it (sheets keep their thickness).
            sign * (1.0 / inv_sq.sqrt()).min(band)
        };
    }
    (vals, fix, flags)
}

/// What a cell's six neighbours say about the surface near it.
struct Crossings {
    /// Every neighbour across a crossing is distance-like (the first pass's flags).
    partners_like: bool,
    /// The surface crosses at least one axis next to the cell.
    crossing: bool,
    /// Some axis has the surface on both sides of the cell (a sheet a cell thick).
    two_sided: bool,
    /// The squared central-difference gradient (in cells).
    grad_sq: f32,
    /// Σ 1/d² over the axes' nearer linear zero crossings (d > 0, metres).
    inv_sq: f32,
    /// A crossing lies on the cell's centre.
    on_surface: bool,
}

/// The crossings around padded cell `c` (φ and the first pass's flags, `cells`); `with_like`:
/// whether the flags were computed.
#[inline]
fn crossings(cells: &[(f32, u8)], c: usize, h: f32, with_like: bool) -> Crossings {
    let p = cells[c].0;
    let inside = p < 0.0;
    let mut partners_like = true;
    let mut crossing = false;
    let mut two_sided = false;
    let mut grad_sq = 0.0f32;
    let mut inv_sq = 0.0f32;
    let mut on_surface = false;
    for k in STRIDE {
        let (m, pl) = (c - k, c + k);
        let (qm, qp) = (cells[m].0, cells[pl].0);
        let (fwd, bwd) = (qp - p, p - qm);
        two_sided |= ((qm < 0.0) != inside) && ((qp < 0.0) != inside);
        grad_sq += 0.25 * (fwd + bwd) * (fwd + bwd);
        // Distance along this axis to the nearer linear zero crossing.
        let mut best = f32::INFINITY;
        for (q, at) in [(qm, m), (qp, pl)] {
            if (q < 0.0) != inside {
                best = best.min(p / (p - q) * h);
                if with_like {
                    partners_like &= cells[at].1 != 0;
                }
            }
        }
        if best.is_finite() {
            crossing = true;
            if best <= 0.0 {
                on_surface = true;
            } else {
                inv_sq += 1.0 / (best * best);
            }
        }
    }
    Crossings {
        partners_like,
        crossing,
        two_sided,
        grad_sq,
        inv_sq,
        on_surface,
    }
}

/// One Gauss–Seidel sweep over tile `s` in direction `dir`; returns the new block and its largest
/// change. The sweep runs on a padded copy of |φ| (the tile and its face neighbours' cells from
/// the last sweep, infinity beyond a closed wall: a cell mirrored onto itself brings no
/// information), so every read is a fixed offset.
#[allow(clippy::too_many_arguments)]
fn sweep_tile(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    s: usize,
    fix: &[bool; TILE_VOXELS],
    dir: [i32; 3],
    band: f32,
    h: f32,
) -> ([f32; TILE_VOXELS], f32) {
    let nb = phi.neighborhood(topology, s);
    let o = tile_origin(topology.coord(s));
    let interior = domain.tile_is_interior(topology.coord(s));
    let mut cur = *nb.home();
    let mut mag = padded(domain, o, interior, |q, beyond| {
        if beyond {
            f32::INFINITY
        } else {
            nb.at(q[0], q[1], q[2]).abs()
        }
    });
    let mut change = 0.0f32;
    let range = |d: i32| -> [usize; 8] {
        if d > 0 {
            [0, 1, 2, 3, 4, 5, 6, 7]
        } else {
            [7, 6, 5, 4, 3, 2, 1, 0]
        }
    };
    for x in range(dir[0]) {
        for y in range(dir[1]) {
            for z in range(dir[2]) {
                let n = (x << 6) | (y << 3) | z;
                if fix[n] {
                    continue;
                }
                let i = padded_index(x as i32, y as i32, z as i32);
                let a = STRIDE.map(|k| mag[i - k].min(mag[i + k]));
                let d = eikonal_update(a, h).min(band);
                let m = mag[i];
                if d < m {
                    change = change.max(m - d);
                    mag[i] = d;
                    cur[n] = if cur[n] < 0.0 { -d } else { d };
                }
            }
        }
    }
    (cur, change)
}

/// The Godunov upwind solution of |∇φ| = 1 at a cell whose smallest neighbour distance along each
/// axis is `a` (Zhao 2005).
#[inline]
fn eikonal_update(a: [f32; 3], h: f32) -> f32 {
    // Sorted ascending by a min/max network (no NaN reaches here).
    let (lo, hi) = (a[0].min(a[1]), a[0].max(a[1]));
    let a = [lo.min(a[2]), lo.max(a[2]).min(hi), hi.max(a[2])];
    let mut d = a[0] + h;
    if d > a[1] {
        let diff = a[0] - a[1];
        d = 0.5 * (a[0] + a[1] + (2.0 * h * h - diff * diff).max(0.0).sqrt());
        if d > a[2] {
            let s = a[0] + a[1] + a[2];
            let q = dot(a, a) - h * h;
            d = (s + (s * s - 3.0 * q).max(0.0).sqrt()) / 3.0;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eikonal_on_axis_and_diagonals() {
        let h = 1.0;
        assert!((eikonal_update([0.0, 9.0, 9.0], h) - 1.0).abs() < 1e-6);
        // Equidistant in two axes: (2a + sqrt(2 - 0))/2 = a + 1/sqrt(2).
        assert!((eikonal_update([1.0, 1.0, 9.0], h) - (1.0 + 0.5f32.sqrt())).abs() < 1e-6);
        assert!((eikonal_update([1.0, 1.0, 1.0], h) - (1.0 + 1.0 / 3f32.sqrt())).abs() < 1e-5);
    }
}
