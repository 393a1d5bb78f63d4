//! A multigrid V-cycle as the preconditioner of conjugate gradients (McAdams, Sifakis, Teran 2010),
//! on a hierarchy of sparse tile grids.
//!
//! - Coarsening is 2:1 per axis: coarse cell C covers fine cells 2C + {0,1}³, so coarse tile T covers
//!   fine tiles 2T + {0,1}³ and the coarse topology is the set of fine tiles halved.
//! - The coarse operator is half the Galerkin product of piecewise-constant aggregation: coarse face
//!   weights sum the four fine faces they cover, the diagonal keeps every ghost-fluid and solid term
//!   of the children. The factor ½ makes it the rediscretised operator at spacing 2h, and because it
//!   is built from the fine operator it sees every boundary the fine one sees.
//! - Transfers are trilinear (weights 27/64, 9/64, 3/64, 1/64), with the weight of any coarse cell
//!   that is not an unknown given to the fine cell's parent, so constants are kept near walls and
//!   surfaces; restriction is the transpose. (Pᵀ A P then matches the rediscretised coarse
//!   operator for smooth errors: a factor ½ there halves the coarse correction and costs a third
//!   more iterations at 128³.)
//! - The smoother is red-black Gauss–Seidel, in place, with extra sweeps on the tiles that touch a
//!   boundary; post-smoothing runs the colours in reverse, so the cycle is symmetric.
//! - The coarsest level is solved exactly with faer's sparse Cholesky.
//! - Over several processes each level has its own owners and ghost tiles: a coarse tile belongs
//!   to the owner of its first child that is in the system, and a rank holds the coarse tiles it
//!   owns, two rings around them and one around the parents of its own fine tiles. Owners build
//!   their coarse tiles' operators (every child is within a tile of the first) and refresh the
//!   ghosts; the smoother refreshes after each colour, the restriction reads a refreshed residual,
//!   and the coarsest level is gathered on every rank and solved there as one process would.

use super::direct::Direct;
use super::operator::Poisson;
use super::pcg::Preconditioner;
use crate::grid::{
    local_coord, Coord, Field, Halo, Owners, SubField, Topology, WholeGrid, NO_SLOT, TILE_VOXELS,
};
use crate::vec3::add;
use hashbrown::HashMap;
use rayon::prelude::*;
use std::sync::Mutex;

/// Shape of the V-cycle.
#[derive(Clone, Copy, Debug)]
pub struct MultigridParams {
    /// Red-black sweeps before and after the coarse correction on the finest level; level l
    /// sweeps `smooth · 2^min(l, 3)` times. Coarse levels are small (an eighth each), and the
    /// extra sweeps keep the cycle's convergence from degrading with resolution: at
    /// 1024×512×256 they cut the dam break's CG iterations from 7 to 4.5 per step.
    pub smooth: u32,
    /// Extra sweeps on boundary tiles.
    pub boundary_smooth: u32,
    /// Stop coarsening when a level has at most this many unknowns.
    pub coarsest_unknowns: usize,
    /// At most this many levels.
    pub max_levels: usize,
}

impl Default for MultigridParams {
    fn default() -> Self {
        MultigridParams {
            smooth: 2,
            boundary_smooth: 2,
            coarsest_unknowns: 3000,
            max_levels: 12,
        }
    }
}

/// One coarse level: its topology, operator and the links to the level above it.
struct Coarse {
    topology: Topology,
    op: Poisson,
    /// Per slot of the finer level, the slot of this level holding its parent tile.
    parent: Vec<u32>,
    /// Per slot of this level, the finer level's slots in the 4³ block of tiles 2T − 1 ..= 2T + 2
    /// (index (dx+1)·16 + (dy+1)·4 + (dz+1)), the cells its restriction reads.
    children: Vec<[u32; 64]>,
    /// This level's share among the processes.
    halo: Box<dyn Halo>,
}

/// Vectors of one level, reused by every application of the preconditioner.
struct Scratch {
    x: Field<f32>,
    b: Field<f32>,
    /// The residual the restriction reads, over several processes (one process fuses it into
    /// the restriction).
    r: Option<Field<f32>>,
    /// Per tile of this level, the box its residual restricts into.
    boxes: Vec<[f32; BOX_CELLS]>,
}

/// The exact solve of the coarsest level.
enum Coarsest {
    /// This process holds the whole level.
    Local(Direct),
    /// The level gathered from every rank: its tiles in the run's order, the factor, and per
    /// local slot of the level its slot there.
    Gathered {
        topology: Topology,
        direct: Direct,
        global_slot: Vec<u32>,
    },
}

/// The hierarchy over a fine operator.
pub struct Multigrid<'a> {
    fine_topology: &'a Topology,
    fine: &'a Poisson,
    fine_halo: &'a dyn Halo,
    coarse: Vec<Coarse>,
    direct: Option<Coarsest>,
    boundary: Vec<Vec<usize>>,
    params: MultigridParams,
    scratch: Mutex<Vec<Scratch>>,
}

impl<'a> Multigrid<'a> {
    /// Builds the hierarchy.
    pub fn new(topology: &'a Topology, fine: &'a Poisson, params: MultigridParams) -> Self {
        Self::new_on(topology, fine, params, &WholeGrid)
    }

    /// Builds the hierarchy over this process's share `halo` of the fine level (the operator's
    /// `unknowns` count every process's). Collective.
    pub fn new_on(
        topology: &'a Topology,
        fine: &'a Poisson,
        params: MultigridParams,
        halo: &'a dyn Halo,
    ) -> Self {
        let coarse = coarse_levels(topology, fine, &params, halo);
        let (last_t, last_op, last_h): (&Topology, &Poisson, &dyn Halo) = match coarse.last() {
            Some(c) => (&c.topology, &c.op, &*c.halo),
            None => (topology, fine, halo),
        };
        // A small shift keeps closed, all-Neumann regions definite; it only affects the
        // preconditioner, never the answer CG converges to.
        let direct = if last_op.unknowns > 0 && last_op.unknowns <= 4 * params.coarsest_unknowns {
            if halo.is_distributed() {
                gather_coarsest(last_t, last_op, last_h)
            } else {
                Direct::new(last_t, last_op, 1e-7).ok().map(Coarsest::Local)
            }
        } else {
            None
        };
        let mut boundary = vec![boundary_tiles(topology, fine)];
        for c in &coarse {
            boundary.push(boundary_tiles(&c.topology, &c.op));
        }
        let shared = halo.is_distributed();
        let residual = |t: &Topology| shared.then(|| Field::new(t, 0.0));
        let mut scratch = vec![Scratch {
            x: Field::new(topology, 0.0),
            b: Field::new(topology, 0.0),
            r: residual(topology),
            boxes: Vec::new(),
        }];
        for c in &coarse {
            scratch.push(Scratch {
                x: Field::new(&c.topology, 0.0),
                b: Field::new(&c.topology, 0.0),
                r: residual(&c.topology),
                boxes: Vec::new(),
            });
        }
        // The finest level's x and b are the caller's z and r.
        scratch[0].x = Field::new(&Topology::empty(), 0.0);
        scratch[0].b = Field::new(&Topology::empty(), 0.0);
        Multigrid {
            fine_topology: topology,
            fine,
            fine_halo: halo,
            coarse,
            direct,
            boundary,
            params,
            scratch: Mutex::new(scratch),
        }
    }

    /// Number of levels including the finest.
    pub fn levels(&self) -> usize {
        self.coarse.len() + 1
    }

    /// Unknowns per level, finest first.
    pub fn unknowns(&self) -> Vec<usize> {
        std::iter::once(self.fine.unknowns)
            .chain(self.coarse.iter().map(|c| c.op.unknowns))
            .collect()
    }

    /// Bytes held by the coarse levels and the scratch vectors.
    pub fn memory_bytes(&self) -> usize {
        let mut b = 0;
        for c in &self.coarse {
            b += c.topology.memory().total()
                + c.op.diag.memory().bytes
                + c.op.weights.iter().map(|w| w.memory_bytes()).sum::<usize>()
                + c.parent.len() * 4
                + c.children.len() * 256;
        }
        if let Ok(s) = self.scratch.lock() {
            for l in s.iter() {
                b += l.x.memory().bytes
                    + l.b.memory().bytes
                    + l.r.as_ref().map_or(0, |r| r.memory().bytes)
                    + l.boxes.capacity() * BOX_CELLS * 4;
            }
        }
        b
    }

    fn level(&self, l: usize) -> (&Topology, &Poisson, &dyn Halo) {
        if l == 0 {
            (self.fine_topology, self.fine, self.fine_halo)
        } else {
            let c = &self.coarse[l - 1];
            (&c.topology, &c.op, &*c.halo)
        }
    }

    /// One V-cycle from x = 0 on level `l`: x ≈ A⁻¹ b. `scratch[0]` belongs to level `l`,
    /// `scratch[1]` to the next coarser one, and so on.
    fn vcycle(&self, l: usize, b: &Field<f32>, x: &mut Field<f32>, scratch: &mut [Scratch]) {
        let (topo, op, halo) = self.level(l);
        x.fill(0.0);
        if l == self.coarse.len() {
            match &self.direct {
                Some(Coarsest::Local(d)) => d.solve(b, x),
                Some(Coarsest::Gathered {
                    topology,
                    direct,
                    global_slot,
                }) => solve_gathered(topo, halo, topology, direct, global_slot, b, x),
                None => {
                    for _ in 0..20 {
                        rbgs(topo, op, b, x, None, [0, 1], halo);
                    }
                }
            }
            return;
        }
        let p = &self.params;
        let bt = &self.boundary[l];
        let smooth = p.smooth << l.min(3);
        for _ in 0..smooth {
            rbgs(topo, op, b, x, None, [0, 1], halo);
        }
        for _ in 0..p.boundary_smooth {
            rbgs(topo, op, b, x, Some(bt), [0, 1], halo);
        }
        let (mine, below) = scratch.split_first_mut().expect("a scratch per level");
        let c = &self.coarse[l];
        let next = &mut below[0];
        let residual = match mine.r.as_mut() {
            Some(r) => {
                residual_into(topo, op, b, x, r, halo);
                Some(&*r)
            }
            None => None,
        };
        restrict(topo, op, b, x, residual, c, &mut mine.boxes, &mut next.b);
        let mut xc = std::mem::replace(&mut next.x, Field::new(&Topology::empty(), 0.0));
        let bc = std::mem::replace(&mut next.b, Field::new(&Topology::empty(), 0.0));
        self.vcycle(l + 1, &bc, &mut xc, below);
        // The parents of this rank's fine tiles may lie further than a tile from its own coarse
        // ones (or it may own none there).
        c.halo.refresh_all(&mut xc);
        prolong_add(topo, op, c, &xc, x);
        // What reads x next (the smoother, the residual) reaches one cell along each axis.
        halo.refresh_faces(x);
        let next = &mut below[0];
        next.x = xc;
        next.b = bc;
        for _ in 0..p.boundary_smooth {
            rbgs(topo, op, b, x, Some(bt), [1, 0], halo);
        }
        for _ in 0..smooth {
            rbgs(topo, op, b, x, None, [1, 0], halo);
        }
    }
}

/// r = b − A x on this process's unknowns, then its ghosts refreshed.
fn residual_into(
    topo: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &Field<f32>,
    r: &mut Field<f32>,
    halo: &dyn Halo,
) {
    r.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, rt)| {
            *rt = [0.0; TILE_VOXELS];
            if !op.in_system[s] || !halo.owns(s) {
                return;
            }
            op.apply_tile(topo, x, s, rt);
            let bt = b.tile(s);
            for n in 0..TILE_VOXELS {
                rt[n] = bt[n] - rt[n];
            }
        });
    // The restriction of a coarse tile reads its children's neighbours, two tiles out.
    halo.refresh_all(r);
}

/// The coarsest level of every rank gathered: its operator on the run's tiles, factorised on
/// every rank alike.
fn gather_coarsest(topo: &Topology, op: &Poisson, halo: &dyn Halo) -> Option<Coarsest> {
    let mut mine = Vec::new();
    for s in (0..topo.len()).filter(|&s| halo.owns(s)) {
        for v in topo.coord(s) {
            mine.extend_from_slice(&v.to_le_bytes());
        }
        for block in [
            op.diag.tile(s),
            op.weights[0].tile(s),
            op.weights[1].tile(s),
            op.weights[2].tile(s),
        ] {
            for v in block {
                mine.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let per = 12 + 4 * 4 * TILE_VOXELS;
    let mut records: Vec<(Coord, &[u8])> = Vec::new();
    let all = halo.all_gather(&mine);
    for b in &all {
        for rec in b.chunks_exact(per) {
            let c = |i: usize| i32::from_le_bytes(rec[4 * i..4 * i + 4].try_into().unwrap());
            records.push(([c(0), c(1), c(2)], &rec[12..]));
        }
    }
    records.sort_unstable_by_key(|r| r.0);
    let topology = Topology::from_tiles(records.iter().map(|r| r.0));
    let read = |bytes: &[u8], k: usize, out: &mut [f32; TILE_VOXELS]| {
        let at = k * 4 * TILE_VOXELS;
        for (n, v) in out.iter_mut().enumerate() {
            *v = f32::from_le_bytes(bytes[at + 4 * n..at + 4 * n + 4].try_into().unwrap());
        }
    };
    let mut diag = Field::new(&topology, 0.0f32);
    let mut weights: [SubField<f32>; 3] =
        std::array::from_fn(|_| SubField::new(&topology, 0.0f32, |_| true));
    for (g, r) in records.iter().enumerate() {
        read(r.1, 0, diag.tile_mut(g));
        for (a, w) in weights.iter_mut().enumerate() {
            read(r.1, a + 1, &mut w.blocks_mut()[g]);
        }
    }
    let counts: Vec<usize> = diag
        .tiles()
        .iter()
        .map(|t| t.iter().filter(|&&v| v > 0.0).count())
        .collect();
    let global = Poisson {
        in_system: counts.iter().map(|&n| n > 0).collect(),
        unknowns: counts.iter().sum(),
        diag,
        weights,
        has_dirichlet: op.has_dirichlet,
    };
    let direct = Direct::new(&topology, &global, 1e-7).ok()?;
    let global_slot = topo
        .coords()
        .iter()
        .map(|&t| topology.slot(t).map_or(NO_SLOT, |g| g as u32))
        .collect();
    Some(Coarsest::Gathered {
        topology,
        direct,
        global_slot,
    })
}

/// The coarsest solve over several processes: every rank's owned right-hand side gathered, the
/// whole level solved on each, and each keeping its own tiles (ghosts included).
fn solve_gathered(
    topo: &Topology,
    halo: &dyn Halo,
    global: &Topology,
    direct: &Direct,
    global_slot: &[u32],
    b: &Field<f32>,
    x: &mut Field<f32>,
) {
    let mut mine = Vec::new();
    for s in (0..topo.len()).filter(|&s| halo.owns(s)) {
        mine.extend_from_slice(&global_slot[s].to_le_bytes());
        for v in b.tile(s) {
            mine.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut bg = Field::new(global, 0.0f32);
    for part in halo.all_gather(&mine) {
        for rec in part.chunks_exact(4 + 4 * TILE_VOXELS) {
            let g = u32::from_le_bytes(rec[..4].try_into().unwrap()) as usize;
            for (n, v) in bg.tile_mut(g).iter_mut().enumerate() {
                *v = f32::from_le_bytes(rec[4 + 4 * n..8 + 4 * n].try_into().unwrap());
            }
        }
    }
    let mut xg = Field::new(global, 0.0f32);
    direct.solve(&bg, &mut xg);
    for (s, &g) in global_slot.iter().enumerate() {
        if g != NO_SLOT {
            *x.tile_mut(s) = *xg.tile(g as usize);
        }
    }
}

impl Preconditioner for Multigrid<'_> {
    fn apply(&self, _topology: &Topology, r: &Field<f32>, z: &mut Field<f32>) {
        let mut scratch = self.scratch.lock().expect("multigrid scratch");
        self.vcycle(0, r, z, &mut scratch);
    }

    fn memory_bytes(&self) -> usize {
        Multigrid::memory_bytes(self)
    }
}

/// Tiles holding an unknown next to a cell that is not one (surface, walls, solids).
fn boundary_tiles(topology: &Topology, op: &Poisson) -> Vec<usize> {
    (0..topology.len())
        .into_par_iter()
        .filter(|&s| {
            if !op.in_system[s] {
                return false;
            }
            let d = op.diag.neighborhood(topology, s);
            (0..TILE_VOXELS).any(|n| {
                if d.home()[n] <= 0.0 {
                    return false;
                }
                let l = local_coord(n);
                (0..6).any(|k| {
                    let mut q = l;
                    q[k / 2] += if k % 2 == 0 { -1 } else { 1 };
                    d.at(q[0], q[1], q[2]) <= 0.0
                })
            })
        })
        .collect()
}

/// A field's tiles shared by the tasks of one red-black colour pass. Each task writes only cells
/// of the colour being updated in its own tile and reads only cells of the other colour, so no
/// cell is read and written concurrently.
struct ColourPass {
    base: *mut [f32; TILE_VOXELS],
}
unsafe impl Sync for ColourPass {}

// SAFETY (both reads): see `ColourPass`. The blocks live as long as the pass (x is borrowed
// mutably for its whole duration), every slot index comes from the pass's topology (`row`: a
// tile's neighbour row), and reads go through raw pointers, so no reference ever aliases a cell
// being written.
impl ColourPass {
    /// The row of cells along z at local (i, j) of the tile whose neighbour row is `row`.
    ///
    /// # Safety
    /// Within a colour pass (see `ColourPass`), `row` of a slot of the pass's topology.
    #[inline(always)]
    unsafe fn row(&self, row: &[u32; 27], i: i32, j: i32) -> *const f32 {
        let t = row[(((i >> 3) + 1) * 9 + ((j >> 3) + 1) * 3 + 1) as usize];
        let block: *const [f32; TILE_VOXELS] = if t == NO_SLOT {
            &ZEROS
        } else {
            unsafe { self.base.add(t as usize) }
        };
        unsafe { (block as *const f32).add((((i & 7) << 6) | ((j & 7) << 3)) as usize) }
    }

    /// The cell at local (i, j, k) of the tile whose neighbour row is `row` (0 if missing).
    ///
    /// # Safety
    /// As [`ColourPass::row`].
    #[inline(always)]
    unsafe fn at(&self, row: &[u32; 27], i: i32, j: i32, k: i32) -> f32 {
        let t = row[(((i >> 3) + 1) * 9 + ((j >> 3) + 1) * 3 + ((k >> 3) + 1)) as usize];
        let o = (((i & 7) << 6) | ((j & 7) << 3) | (k & 7)) as usize;
        if t == NO_SLOT {
            0.0
        } else {
            unsafe { (*self.base.add(t as usize))[o] }
        }
    }
}

/// A block of zeros standing in for missing neighbour tiles.
static ZEROS: [f32; TILE_VOXELS] = [0.0; TILE_VOXELS];

/// One red-black Gauss–Seidel sweep of A x = b, in place, over all tiles of the system or only
/// `only`; `order` gives the colours (0: even i+j+k) in the order they are updated.
fn rbgs(
    topo: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    only: Option<&[usize]>,
    order: [u32; 2],
    halo: &dyn Halo,
) {
    // Each process updates the tiles it owns; the colour's refresh brings the ghosts.
    let mine: Vec<usize> = match only {
        Some(t) => t.iter().copied().filter(|&s| halo.owns(s)).collect(),
        None => (0..topo.len())
            .filter(|&s| op.in_system[s] && halo.owns(s))
            .collect(),
    };
    let tiles = &mine[..];
    for colour in order {
        let shared = ColourPass {
            base: x.tiles_mut().as_mut_ptr(),
        };
        tiles
            .par_iter()
            // SAFETY: one task per tile of the pass, each writing only its own tile's cells of
            // `colour` (see `ColourPass`).
            .for_each(|&s| unsafe { relax_tile(&shared, topo, op, b, s, colour) });
        // The next colour's stencil reads one cell along each axis: the facing layers.
        halo.refresh_faces(x);
    }
}

/// Relaxes the cells of `colour` in tile `s` of the field `shared` points at (one task of
/// [`rbgs`]'s colour pass).
///
/// # Safety
/// Called by one task per tile of a colour pass over `shared` (see `ColourPass`).
unsafe fn relax_tile(
    shared: &ColourPass,
    topo: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    s: usize,
    colour: u32,
) {
    let row = topo.neighbors(s);
    let row_ptr = |i: i32, j: i32| unsafe { shared.row(row, i, j) };
    let at = |i: i32, j: i32, k: i32| unsafe { shared.at(row, i, j, k) };
    let home = unsafe { shared.base.add(s) as *mut f32 };
    let d = op.diag.tile(s);
    let bt = b.tile(s);
    let wx = op.weights[0].neighborhood(topo, s);
    let wy = op.weights[1].neighborhood(topo, s);
    let wz = op.weights[2].neighborhood(topo, s);
    let o = crate::grid::tile_origin(topo.coord(s));
    let parity = ((o[0] + o[1] + o[2]) & 1) as u32;
    for i in 0..8 {
        for j in 0..8 {
            let start = ((colour + parity + (i + j) as u32) & 1) as usize;
            let base = ((i << 6) | (j << 3)) as usize;
            let (xm, xp, ym, yp) = (
                row_ptr(i - 1, j),
                row_ptr(i + 1, j),
                row_ptr(i, j - 1),
                row_ptr(i, j + 1),
            );
            let (wxl, wxh, wyl, wyh, wzl) = (
                wx.row(i, j),
                wx.row(i + 1, j),
                wy.row(i, j),
                wy.row(i, j + 1),
                wz.row(i, j),
            );
            for k in (start..8).step_by(2) {
                let n = base + k;
                if d[n] <= 0.0 {
                    continue;
                }
                unsafe {
                    let zm = if k == 0 {
                        at(i, j, -1)
                    } else {
                        *home.add(n - 1)
                    };
                    let zp = if k == 7 {
                        at(i, j, 8)
                    } else {
                        *home.add(n + 1)
                    };
                    let wzh = if k == 7 { wz.at(i, j, 8) } else { wzl[k + 1] };
                    let sum = wxl[k] * *xm.add(k)
                        + wxh[k] * *xp.add(k)
                        + wyl[k] * *ym.add(k)
                        + wyh[k] * *yp.add(k)
                        + wzl[k] * zm
                        + wzh * zp;
                    *home.add(n) = (bt[n] + sum) / d[n];
                }
            }
        }
    }
}

/// Trilinear weight (in 64ths) along one axis: 3 for the parent, 1 for the neighbour beyond the
/// fine cell's side.
#[inline]
fn parent_and_side(f: i32) -> (i32, i32) {
    (f >> 1, if f & 1 == 0 { -1 } else { 1 })
}

/// The eight coarse cells a fine cell interpolates from, with weights (1/64ths) renormalised so
/// that coarse cells that are not unknowns give their weight to the parent.
#[inline]
fn stencil(f: Coord, coarse_unknown: impl Fn(Coord) -> bool) -> [(Coord, f32); 8] {
    let (px, sx) = parent_and_side(f[0]);
    let (py, sy) = parent_and_side(f[1]);
    let (pz, sz) = parent_and_side(f[2]);
    let mut out = [([0; 3], 0.0f32); 8];
    let mut spill = 0.0;
    for (k, o) in out.iter_mut().enumerate() {
        let (a, b, c) = ((k >> 2) & 1, (k >> 1) & 1, k & 1);
        let cc = [
            px + if a == 1 { sx } else { 0 },
            py + if b == 1 { sy } else { 0 },
            pz + if c == 1 { sz } else { 0 },
        ];
        let w = (if a == 1 { 1.0 } else { 3.0 })
            * (if b == 1 { 1.0 } else { 3.0 })
            * (if c == 1 { 1.0 } else { 3.0 })
            / 64.0;
        if k == 0 || coarse_unknown(cc) {
            *o = (cc, w);
        } else {
            spill += w;
            *o = (cc, 0.0);
        }
    }
    out[0].1 += spill;
    out
}

/// The operator of one coarse tile from the finer level: diagonal and low-side face weights
/// of its 8³ cells, from the 8 child tiles among `children` (its 4³ block of finer slots).
fn coarse_tile_operator(
    topo: &Topology,
    op: &Poisson,
    children: &[u32; 64],
) -> ([f32; TILE_VOXELS], [[f32; TILE_VOXELS]; 3]) {
    let mut d = [0.0f32; TILE_VOXELS];
    let mut w = [[0.0f32; TILE_VOXELS]; 3];
    for k in 0..8usize {
        let (dx, dy, dz) = ((k >> 2) & 1, (k >> 1) & 1, k & 1);
        let idx = (dx + 1) * 16 + (dy + 1) * 4 + (dz + 1);
        let s = children[idx];
        if s == NO_SLOT || !op.in_system[s as usize] {
            continue;
        }
        let s = s as usize;
        let fd = op.diag.neighborhood(topo, s);
        for n in 0..TILE_VOXELS {
            if fd.home()[n] <= 0.0 {
                continue;
            }
            let l = local_coord(n);
            // Fine cell's coordinate inside the coarse tile's 16³ block, then the coarse cell.
            let g = [
                l[0] + 8 * dx as i32,
                l[1] + 8 * dy as i32,
                l[2] + 8 * dz as i32,
            ];
            let cn = (((g[0] >> 1) << 6) | ((g[1] >> 1) << 3) | (g[2] >> 1)) as usize;
            d[cn] += fd.home()[n];
            for a in 0..3 {
                let mut q = l;
                q[a] -= 1;
                if fd.at(q[0], q[1], q[2]) <= 0.0 {
                    continue;
                }
                let wf = op.weights[a].tile(s)[n];
                if g[a] & 1 == 1 {
                    d[cn] -= 2.0 * wf; // internal face between two children
                } else {
                    w[a][cn] += wf; // face on the coarse cell's low side
                }
            }
        }
    }
    for v in d.iter_mut() {
        *v *= 0.5;
    }
    for wa in w.iter_mut() {
        for v in wa.iter_mut() {
            *v *= 0.5;
        }
    }
    (d, w)
}

/// Per finer slot the coarse slot of its parent, and per coarse slot the finer slots of its 4³
/// block (see [`Coarse`]).
fn links(topo: &Topology, ctopo: &Topology) -> (Vec<u32>, Vec<[u32; 64]>) {
    let parent: Vec<u32> = (0..topo.len())
        .map(|s| {
            let t = topo.coord(s);
            ctopo
                .slot([t[0] >> 1, t[1] >> 1, t[2] >> 1])
                .map_or(NO_SLOT, |c| c as u32)
        })
        .collect();
    let fine_slots: HashMap<Coord, u32> =
        (0..topo.len()).map(|s| (topo.coord(s), s as u32)).collect();
    let children: Vec<[u32; 64]> = (0..ctopo.len())
        .map(|c| {
            let t = ctopo.coord(c);
            let mut out = [NO_SLOT; 64];
            for (k, o) in out.iter_mut().enumerate() {
                let d = [
                    (k / 16) as i32 - 1,
                    ((k / 4) % 4) as i32 - 1,
                    (k % 4) as i32 - 1,
                ];
                let f = [2 * t[0] + d[0], 2 * t[1] + d[1], 2 * t[2] + d[2]];
                if let Some(&s) = fine_slots.get(&f) {
                    *o = s;
                }
            }
            out
        })
        .collect();
    (parent, children)
}
/// The coarse levels below `fine` (the system on `topology`): each the last one coarsened (over
/// several ranks, shared as [`coarsen_shared`] says), until the unknowns reach the coarsest
/// level's size, the level count its limit, or coarsening stops reducing them.
fn coarse_levels(
    topology: &Topology,
    fine: &Poisson,
    params: &MultigridParams,
    halo: &dyn Halo,
) -> Vec<Coarse> {
    let mut coarse: Vec<Coarse> = Vec::new();
    let mut owners: Option<HashMap<Coord, u32>> = None;
    loop {
        let (t, op, h): (&Topology, &Poisson, &dyn Halo) = match coarse.last() {
            Some(c) => (&c.topology, &c.op, &*c.halo),
            None => (topology, fine, halo),
        };
        if op.unknowns <= params.coarsest_unknowns || coarse.len() + 1 >= params.max_levels {
            break;
        }
        let next = if halo.is_distributed() {
            let owner = |c: Coord| match &owners {
                Some(m) => m[&c] as usize,
                None => halo.owner(c),
            };
            let (next, m) = coarsen_shared(t, op, h, &owner);
            owners = Some(m);
            next
        } else {
            coarsen(t, op)
        };
        if next.op.unknowns == 0 || next.op.unknowns >= op.unknowns {
            break;
        }
        coarse.push(next);
    }
    coarse
}

/// The next coarser level over several processes (see the module's notes): its tiles are the
/// halves of every rank's finer tiles in the system, each owned by the owner (`owner`) of its
/// first such child; returns it with the owner of each of its tiles. Collective.
fn coarsen_shared(
    topo: &Topology,
    op: &Poisson,
    halo: &dyn Halo,
    owner: Owners,
) -> (Coarse, HashMap<Coord, u32>) {
    let half = |t: Coord| [t[0] >> 1, t[1] >> 1, t[2] >> 1];
    let mine: Vec<Coord> = (0..topo.len())
        .filter(|&s| op.in_system[s] && halo.owns(s))
        .map(|s| topo.coord(s))
        .collect();
    let finer = halo.union(mine);
    let mut owners: HashMap<Coord, u32> = HashMap::new();
    for &t in &finer {
        owners.entry(half(t)).or_insert(owner(t) as u32);
    }
    let local = coarse_tiles_held(topo, op, halo, &owners);
    let ctopo = Topology::from_tiles(local);
    let (parent, children) = links(topo, &ctopo);
    let chalo = halo.level(&ctopo, &|c| owners[&c] as usize);
    let (diag, weights) = coarse_operator(topo, op, &ctopo, &children, chalo.as_ref());
    let counts: Vec<usize> = diag
        .tiles()
        .iter()
        .map(|t| t.iter().filter(|&&v| v > 0.0).count())
        .collect();
    let owned_unknowns = (0..ctopo.len())
        .filter(|&c| chalo.owns(c))
        .map(|c| counts[c] as u64)
        .sum();
    let cop = Poisson {
        in_system: counts.iter().map(|&n| n > 0).collect(),
        unknowns: chalo.total(owned_unknowns) as usize,
        diag,
        weights,
        has_dirichlet: op.has_dirichlet,
    };
    let coarse = Coarse {
        topology: ctopo,
        op: cop,
        parent,
        children,
        halo: chalo,
    };
    (coarse, owners)
}

/// The coarse tiles a rank holds (`owners`: every coarse tile's owner): those it owns and two
/// rings around them (the restriction's 4³ blocks and the stencils around their parents), and a
/// ring around the parents of its own finer tiles (prolongation).
fn coarse_tiles_held(
    topo: &Topology,
    op: &Poisson,
    halo: &dyn Halo,
    owners: &HashMap<Coord, u32>,
) -> Vec<Coord> {
    let me = halo.rank().0;
    let half = |t: Coord| [t[0] >> 1, t[1] >> 1, t[2] >> 1];
    let mut local: Vec<Coord> = Vec::new();
    let around = |c: Coord, r: i32, out: &mut Vec<Coord>| {
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    let n = add(c, [dx, dy, dz]);
                    if owners.contains_key(&n) {
                        out.push(n);
                    }
                }
            }
        }
    };
    let owned: Vec<Coord> = owners
        .iter()
        .filter(|(_, &o)| o as usize == me)
        .map(|(&c, _)| c)
        .collect();
    for c in owned {
        around(c, 2, &mut local);
    }
    for s in (0..topo.len()).filter(|&s| op.in_system[s] && halo.owns(s)) {
        around(half(topo.coord(s)), 1, &mut local);
    }
    local
}

/// The coarse operator's diagonal and face weights on `ctopo`, built by the owners of its tiles
/// from their children (`children`) and refreshed on every rank that holds them.
fn coarse_operator(
    topo: &Topology,
    op: &Poisson,
    ctopo: &Topology,
    children: &[[u32; 64]],
    chalo: &dyn Halo,
) -> (Field<f32>, [SubField<f32>; 3]) {
    let results: Vec<([f32; TILE_VOXELS], [[f32; TILE_VOXELS]; 3])> = (0..ctopo.len())
        .into_par_iter()
        .map(|c| {
            if chalo.owns(c) {
                coarse_tile_operator(topo, op, &children[c])
            } else {
                ([0.0; TILE_VOXELS], [[0.0; TILE_VOXELS]; 3])
            }
        })
        .collect();
    let mut diag = Field::new(ctopo, 0.0f32);
    let mut weights: [SubField<f32>; 3] =
        std::array::from_fn(|_| SubField::new(ctopo, 0.0f32, |_| true));
    for (c, (d, w)) in results.iter().enumerate() {
        *diag.tile_mut(c) = *d;
        for a in 0..3 {
            weights[a].blocks_mut()[c] = w[a];
        }
    }
    chalo.refresh_all(&mut diag);
    for w in &mut weights {
        chalo.refresh_slice_all(w.blocks_mut().as_flattened_mut(), TILE_VOXELS);
    }
    (diag, weights)
}

/// Builds the next coarser level of `(topo, op)`.
fn coarsen(topo: &Topology, op: &Poisson) -> Coarse {
    let mut tiles: Vec<Coord> = (0..topo.len())
        .filter(|&s| op.in_system[s])
        .map(|s| {
            let t = topo.coord(s);
            [t[0] >> 1, t[1] >> 1, t[2] >> 1]
        })
        .collect();
    tiles.sort_unstable();
    tiles.dedup();
    let ctopo = Topology::from_tiles(tiles);
    let (parent, children) = links(topo, &ctopo);
    // Operator: per coarse tile, gather from its 8 child tiles (indices dx, dy, dz ∈ {0, 1}).
    let mut diag = Field::new(&ctopo, 0.0f32);
    // Coarse faces sum several fine ones: no uniform value to leave out, a block per tile.
    let mut weights: [SubField<f32>; 3] =
        std::array::from_fn(|_| SubField::new(&ctopo, 0.0f32, |_| true));
    let results: Vec<([f32; TILE_VOXELS], [[f32; TILE_VOXELS]; 3])> = (0..ctopo.len())
        .into_par_iter()
        .map(|c| coarse_tile_operator(topo, op, &children[c]))
        .collect();
    let mut counts = vec![0usize; ctopo.len()];
    for (c, (d, _)) in results.iter().enumerate() {
        counts[c] = d.iter().filter(|&&v| v > 0.0).count();
        *diag.tile_mut(c) = *d;
    }
    for (a, wa) in weights.iter_mut().enumerate() {
        wa.par_tiles_mut().for_each(|(c, t)| *t = results[c].1[a]);
    }
    let cop = Poisson {
        in_system: counts.iter().map(|&n| n > 0).collect(),
        unknowns: counts.iter().sum(),
        diag,
        weights,
        has_dirichlet: op.has_dirichlet,
    };
    Coarse {
        topology: ctopo,
        op: cop,
        parent,
        children,
        halo: Box::new(WholeGrid),
    }
}

/// Edge of the box of coarse cells a fine tile's cells restrict into: its 4³ parents and a layer
/// around them.
const BOX: i32 = 6;
/// Cells in that box.
const BOX_CELLS: usize = (BOX * BOX * BOX) as usize;

/// b_c = Pᵀ (b − A x) in two deterministic passes: every fine tile computes its residual and
/// scatters it into a small box of its own, then every coarse tile sums the boxes that overlap
/// it in a fixed order. The residual never exists as a field.
#[allow(clippy::too_many_arguments)]
fn restrict(
    topo: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &Field<f32>,
    residual: Option<&Field<f32>>,
    c: &Coarse,
    boxes: &mut Vec<[f32; BOX_CELLS]>,
    bc: &mut Field<f32>,
) {
    boxes.resize(topo.len(), [0.0; BOX_CELLS]);
    boxes.par_iter_mut().enumerate().for_each(|(s, bx)| {
        scatter_residual(topo, op, (b, x, residual), c, s, bx);
    });
    let boxes = &*boxes;
    bc.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(cs, out)| gather_boxes(topo, op, c, boxes, cs, out));
}

/// The first pass of [`restrict`]: fine tile `s`'s residual (given, or b − A x) weighted into its
/// box of coarse cells.
fn scatter_residual(
    topo: &Topology,
    op: &Poisson,
    (b, x, residual): (&Field<f32>, &Field<f32>, Option<&Field<f32>>),
    c: &Coarse,
    s: usize,
    bx: &mut [f32; BOX_CELLS],
) {
    let ctopo = &c.topology;
    let cop = &c.op;
    *bx = [0.0; BOX_CELLS];
    if !op.in_system[s] || c.parent[s] == NO_SLOT {
        return;
    }
    let cs = c.parent[s] as usize;
    let ct = ctopo.coord(cs);
    let corigin = [ct[0] * 8, ct[1] * 8, ct[2] * 8];
    let cd = cop.diag.neighborhood(ctopo, cs);
    let coarse_unknown =
        |cc: Coord| cd.at(cc[0] - corigin[0], cc[1] - corigin[1], cc[2] - corigin[2]) > 0.0;
    let ft = topo.coord(s);
    let fo = crate::grid::tile_origin(ft);
    // The box's lowest coarse cell: the tile's first parent minus one.
    let bo = [4 * ft[0] - 1, 4 * ft[1] - 1, 4 * ft[2] - 1];
    let rt = match residual {
        Some(r) => *r.tile(s),
        None => {
            let mut rt = [0.0f32; TILE_VOXELS];
            op.apply_tile(topo, x, s, &mut rt);
            let bt = b.tile(s);
            for n in 0..TILE_VOXELS {
                rt[n] = bt[n] - rt[n];
            }
            rt
        }
    };
    let dt = op.diag.tile(s);
    for n in 0..TILE_VOXELS {
        if dt[n] <= 0.0 || rt[n] == 0.0 {
            continue;
        }
        let l = local_coord(n);
        let f = add(fo, l);
        for (cc, w) in stencil(f, coarse_unknown) {
            if w != 0.0 {
                let q = [cc[0] - bo[0], cc[1] - bo[1], cc[2] - bo[2]];
                bx[((q[0] * BOX + q[1]) * BOX + q[2]) as usize] += w * rt[n];
            }
        }
    }
}

/// The second pass of [`restrict`]: coarse tile `cs` sums the boxes of its children that overlap
/// it, in a fixed order.
fn gather_boxes(
    topo: &Topology,
    op: &Poisson,
    c: &Coarse,
    boxes: &[[f32; BOX_CELLS]],
    cs: usize,
    out: &mut [f32; TILE_VOXELS],
) {
    let ctopo = &c.topology;
    let cop = &c.op;
    *out = [0.0; TILE_VOXELS];
    if !cop.in_system[cs] {
        return;
    }
    let ct = ctopo.coord(cs);
    let corigin = [ct[0] * 8, ct[1] * 8, ct[2] * 8];
    for &fs in c.children[cs].iter() {
        if fs == NO_SLOT || !op.in_system[fs as usize] {
            continue;
        }
        let ft = topo.coord(fs as usize);
        let bo = [4 * ft[0] - 1, 4 * ft[1] - 1, 4 * ft[2] - 1];
        let bx = &boxes[fs as usize];
        // The overlap of the box with this coarse tile, in the tile's local coordinates.
        let lo = [
            (bo[0] - corigin[0]).max(0),
            (bo[1] - corigin[1]).max(0),
            (bo[2] - corigin[2]).max(0),
        ];
        let hi = [
            (bo[0] + BOX - corigin[0]).min(8),
            (bo[1] + BOX - corigin[1]).min(8),
            (bo[2] + BOX - corigin[2]).min(8),
        ];
        for x in lo[0]..hi[0] {
            for y in lo[1]..hi[1] {
                for z in lo[2]..hi[2] {
                    let q = [
                        x + corigin[0] - bo[0],
                        y + corigin[1] - bo[1],
                        z + corigin[2] - bo[2],
                    ];
                    out[((x << 6) | (y << 3) | z) as usize] +=
                        bx[((q[0] * BOX + q[1]) * BOX + q[2]) as usize];
                }
            }
        }
    }
    let d = cop.diag.tile(cs);
    for n in 0..TILE_VOXELS {
        if d[n] <= 0.0 {
            out[n] = 0.0;
        }
    }
}

/// x += P x_c on the fine unknowns.
fn prolong_add(topo: &Topology, op: &Poisson, c: &Coarse, xc: &Field<f32>, x: &mut Field<f32>) {
    let ctopo = &c.topology;
    let cop = &c.op;
    x.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, xt)| {
            if !op.in_system[s] {
                return;
            }
            let cs = c.parent[s];
            if cs == NO_SLOT {
                return;
            }
            let cs = cs as usize;
            let ct = ctopo.coord(cs);
            let corigin = [ct[0] * 8, ct[1] * 8, ct[2] * 8];
            let cd = cop.diag.neighborhood(ctopo, cs);
            let cx = xc.neighborhood(ctopo, cs);
            let coarse_unknown =
                |cc: Coord| cd.at(cc[0] - corigin[0], cc[1] - corigin[1], cc[2] - corigin[2]) > 0.0;
            let fo = crate::grid::tile_origin(topo.coord(s));
            let d = op.diag.tile(s);
            for n in 0..TILE_VOXELS {
                if d[n] <= 0.0 {
                    continue;
                }
                let l = local_coord(n);
                let f = add(fo, l);
                let mut v = 0.0;
                for (cc, w) in stencil(f, coarse_unknown) {
                    if w != 0.0 {
                        v += w * cx.at(cc[0] - corigin[0], cc[1] - corigin[1], cc[2] - corigin[2]);
                    }
                }
                xt[n] += v;
            }
        });
}
