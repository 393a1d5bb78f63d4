//! Advection on the grid: semi-Lagrangian back-traces (RK2) for the level set, MacCormack with the
//! Selle et al. 2008 clamp for the MAC velocity. Every pass runs per tile in parallel and writes only
//! its own tile, so results do not depend on the thread count.

use crate::grid::Domain;
use crate::grid::{
    index_position, local_coord, tile_origin, voxel_coord, Field, Halo, Padded, Sampler, Topology,
    TILE_VOXELS,
};
use rayon::prelude::*;

/// Velocity (m/s) at cell-centred index positions, read from the MAC components around a home tile.
#[derive(Clone, Copy)]
pub struct VelocitySampler<'a> {
    s: [Sampler<'a>; 3],
}

impl<'a> VelocitySampler<'a> {
    /// A sampler whose fast path covers the tiles around `slot`.
    pub fn new(vel: &'a [Field<f32>; 3], topology: &'a Topology, slot: usize) -> Self {
        VelocitySampler {
            s: [
                Sampler::new(&vel[0], topology, slot),
                Sampler::new(&vel[1], topology, slot),
                Sampler::new(&vel[2], topology, slot),
            ],
        }
    }

    /// Velocity at cell-centred index position `p` (cell centres at integers; the face of
    /// component `a` stored at voxel v sits at `v − ½e_a`).
    #[inline]
    pub fn at(&self, p: [f32; 3]) -> [f32; 3] {
        [
            self.s[0].trilinear([p[0] + 0.5, p[1], p[2]]),
            self.s[1].trilinear([p[0], p[1] + 0.5, p[2]]),
            self.s[2].trilinear([p[0], p[1], p[2] + 0.5]),
        ]
    }

    /// This sampler reading through `pads`, filled here (see [`Sampler::through`]).
    pub fn through(self, pads: &'a mut [Padded; 3]) -> Self {
        let [a, b, c] = self.s;
        let [pa, pb, pc] = pads;
        VelocitySampler {
            s: [a.through(pa), b.through(pb), c.through(pc)],
        }
    }

    /// The sampler of one component.
    pub fn component(&self, a: usize) -> &Sampler<'a> {
        &self.s[a]
    }
}

/// Limits of cell-centred positions: walls clamp to the first and last cell centres (a Neumann
/// condition for sampled fields), open faces allow a cell beyond.
#[derive(Clone, Copy, Debug)]
pub struct PositionClamp {
    lo: [f32; 3],
    hi: [f32; 3],
    node_hi: [f32; 3],
}

impl PositionClamp {
    /// The limits of `domain`.
    pub fn new(domain: &Domain) -> Self {
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        let mut node_hi = [f32::INFINITY; 3];
        for a in 0..3 {
            lo[a] = if domain.is_open(a, 0) { -1.0 } else { 0.0 };
            let n = domain.cells[a] as f32;
            hi[a] = if domain.is_open(a, 1) { n } else { n - 1.0 };
            if !domain.is_open(a, 1) {
                node_hi[a] = n - 1.0;
            }
        }
        PositionClamp { lo, hi, node_hi }
    }

    /// A position in node index space (where the obstacles' node distances are sampled) held
    /// below the node plane on a closed high wall: that plane lies in a tile beyond the domain,
    /// never active, whose background reads as no solid (an obstacle meeting the wall then let
    /// particles through its last half cell).
    #[inline(always)]
    pub fn solid_nodes(&self, q: [f32; 3]) -> [f32; 3] {
        [
            q[0].min(self.node_hi[0]),
            q[1].min(self.node_hi[1]),
            q[2].min(self.node_hi[2]),
        ]
    }

    /// `p` moved inside the limits.
    #[inline(always)]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        [
            p[0].clamp(self.lo[0], self.hi[0]),
            p[1].clamp(self.lo[1], self.hi[1]),
            p[2].clamp(self.lo[2], self.hi[2]),
        ]
    }
}

/// Second-order (midpoint) trace of `p` through `u` over `scale = Δt/h` (negative to trace
/// forward in time).
#[inline]
pub fn trace_rk2(u: &VelocitySampler, clamp: &PositionClamp, p: [f32; 3], scale: f32) -> [f32; 3] {
    trace_rk2_from(u, clamp, p, u.at(p), scale)
}

/// [`trace_rk2`] with the velocity at `p` already sampled (`v0`).
#[inline]
pub fn trace_rk2_from(
    u: &VelocitySampler,
    clamp: &PositionClamp,
    p: [f32; 3],
    v0: [f32; 3],
    scale: f32,
) -> [f32; 3] {
    let mid = clamp.apply([
        p[0] - 0.5 * scale * v0[0],
        p[1] - 0.5 * scale * v0[1],
        p[2] - 0.5 * scale * v0[2],
    ]);
    let v1 = u.at(mid);
    clamp.apply([
        p[0] - scale * v1[0],
        p[1] - scale * v1[1],
        p[2] - scale * v1[2],
    ])
}

/// How a field is carried along the flow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scheme {
    /// One back-traced trilinear lookup: stable, first-order diffusive.
    #[serde(rename = "semi-lagrangian")]
    SemiLagrangian,
    /// MacCormack (a forward and a backward semi-Lagrangian step, half the error corrected) with
    /// the Selle et al. 2008 clamp: second order where smooth, never outside the local range.
    MacCormack,
}

/// Where the samples of a field sit: cell centres, or the faces of one axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Staggering {
    /// At cell centres (the level set).
    Centre,
    /// On the faces normal to this axis (a MAC velocity component).
    Face(usize),
}

impl Staggering {
    /// The velocity at the sample of the voxel at local coordinate `l` of the samplers' home
    /// tile: at a cell centre each component is the mean of its
    /// two faces; at a face of axis a, component a is stored there and each other component is
    /// the mean of the four faces around it. The same value trilinear sampling gives, from 2 or 4
    /// reads instead of 8.
    #[inline(always)]
    fn velocity_at(self, u: &VelocitySampler, l: [i32; 3]) -> [f32; 3] {
        #[inline(always)]
        fn mean(lo: f32, hi: f32) -> f32 {
            lo + (hi - lo) * 0.5
        }
        #[inline(always)]
        fn shifted(l: [i32; 3], axis: usize, k: i32) -> [i32; 3] {
            let mut q = l;
            q[axis] += k;
            q
        }
        let s = |b: usize| u.component(b);
        match self {
            Staggering::Centre => [
                mean(s(0).local(l), s(0).local(shifted(l, 0, 1))),
                mean(s(1).local(l), s(1).local(shifted(l, 1, 1))),
                mean(s(2).local(l), s(2).local(shifted(l, 2, 1))),
            ],
            Staggering::Face(a) => {
                // Component b at the face: its four faces at v, v + e_b, v − e_a, v − e_a + e_b.
                let back = shifted(l, a, -1);
                let mut w = [0.0; 3];
                for (b, wb) in w.iter_mut().enumerate() {
                    let c = s(b);
                    *wb = if b == a {
                        c.local(l)
                    } else {
                        let here = mean(c.local(l), c.local(shifted(l, b, 1)));
                        let behind = mean(c.local(back), c.local(shifted(back, b, 1)));
                        mean(behind, here)
                    };
                }
                w
            }
        }
    }

    /// Cell-centred index position of the sample at offset `n` of a tile with origin `o`.
    #[inline]
    fn position(self, o: [i32; 3], n: usize) -> [f32; 3] {
        let mut p = index_position(voxel_coord(o, n));
        if let Staggering::Face(a) = self {
            p[a] -= 0.5;
        }
        p
    }

    /// A cell-centred position in the index space of the field's own samples.
    #[inline]
    fn own(self, p: [f32; 3]) -> [f32; 3] {
        let mut q = p;
        if let Staggering::Face(a) = self {
            q[a] += 0.5;
        }
        q
    }
}

/// Per tile, which samples to advect (`None`: none; the tile keeps its values).
pub type Selection<'a> = &'a (dyn Fn(usize) -> Option<[bool; TILE_VOXELS]> + Sync);

/// Samples traced together. One trace is a chain of dependent loads and arithmetic; a batch
/// runs each stage for all its samples before the next, so independent samples overlap in the
/// pipeline instead of waiting on each other.
const BATCH: usize = 8;

/// The back-traced positions (in the field's own index space) of the selected samples `idx` of
/// the home tile with origin `o`, over `scale = Δt/h` (negative: forward in time).
#[inline(always)]
fn trace_batch(
    u: &VelocitySampler,
    clamp: &PositionClamp,
    stagger: Staggering,
    o: [i32; 3],
    idx: &[u16],
    scale: f32,
) -> [[f32; 3]; BATCH] {
    let mut p = [[0.0f32; 3]; BATCH];
    let mut v = [[0.0f32; 3]; BATCH];
    for (k, &n) in idx.iter().enumerate() {
        p[k] = stagger.position(o, n as usize);
        v[k] = stagger.velocity_at(u, local_coord(n as usize));
    }
    let mut mid = [[0.0f32; 3]; BATCH];
    for k in 0..idx.len() {
        mid[k] = clamp.apply([
            p[k][0] - 0.5 * scale * v[k][0],
            p[k][1] - 0.5 * scale * v[k][1],
            p[k][2] - 0.5 * scale * v[k][2],
        ]);
    }
    for k in 0..idx.len() {
        v[k] = u.at(mid[k]);
    }
    let mut out = [[0.0f32; 3]; BATCH];
    for k in 0..idx.len() {
        out[k] = stagger.own(clamp.apply([
            p[k][0] - scale * v[k][0],
            p[k][1] - scale * v[k][1],
            p[k][2] - scale * v[k][2],
        ]));
    }
    out
}

/// The offsets of a tile's selected samples, in order, and how many there are.
#[inline]
fn selected(sel: &[bool; TILE_VOXELS]) -> ([u16; TILE_VOXELS], usize) {
    let mut idx = [0u16; TILE_VOXELS];
    let mut len = 0;
    for (n, &on) in sel.iter().enumerate() {
        idx[len] = n as u16;
        len += on as usize;
    }
    (idx, len)
}

/// Advects `src` by `vel` over `dt` with `scheme`; samples not selected keep their values. With
/// MacCormack, samples where `first_order` is 1 or more keep the forward semi-Lagrangian value.
/// The result's ghost tiles are fresh (and MacCormack's forward result is refreshed before its
/// backward pass reads it), so a back-trace may reach as far as the ghost ring is wide.
#[allow(clippy::too_many_arguments)]
pub fn advect_field(
    topology: &Topology,
    domain: &Domain,
    src: &Field<f32>,
    stagger: Staggering,
    vel: &[Field<f32>; 3],
    dt: f64,
    scheme: Scheme,
    select: Selection,
    first_order: Option<&Field<f32>>,
    halo: &dyn Halo,
) -> Field<f32> {
    let traces = Traces {
        topology,
        vel,
        clamp: PositionClamp::new(domain),
        stagger,
        scale: (dt / domain.h()) as f32,
        select,
        halo,
    };
    let maccormack = scheme == Scheme::MacCormack;
    let (hat, range) = traces.forward(src, maccormack);
    match range {
        None => hat,
        Some((lo, hi)) => traces.backward(src, &hat, (&lo, &hi), first_order),
    }
}

/// The least and the most of the values each forward sample was interpolated from.
type Range = (Field<f32>, Field<f32>);

/// What the passes of [`advect_field`] trace through.
struct Traces<'a> {
    topology: &'a Topology,
    vel: &'a [Field<f32>; 3],
    clamp: PositionClamp,
    stagger: Staggering,
    /// Cells per (m/s) over the step.
    scale: f32,
    select: Selection<'a>,
    halo: &'a dyn Halo,
}

/// Padded copies of the three velocity components and of the field a pass reads, around one
/// tile.
#[derive(Default)]
struct Pads {
    velocity: [Padded; 3],
    field: Padded,
}

/// Samples a tile traces from, at and beyond which its samplers read padded copies (the copies
/// cost about what this many traces save).
const PADDED_TRACES: usize = 64;

impl<'a> Traces<'a> {
    /// The velocity and the field's samplers around tile `s`, which traces `traces` samples:
    /// reading through `pads` (filled here) when they are many.
    fn samplers<'b>(
        &self,
        field: &'b Field<f32>,
        s: usize,
        traces: usize,
        pads: &'b mut Pads,
    ) -> (VelocitySampler<'b>, Sampler<'b>)
    where
        'a: 'b,
    {
        let u = VelocitySampler::new(self.vel, self.topology, s);
        let from = Sampler::new(field, self.topology, s);
        if traces < PADDED_TRACES {
            return (u, from);
        }
        (u.through(&mut pads.velocity), from.through(&mut pads.field))
    }
    /// The forward semi-Lagrangian step, with (when `keep_range`) the range of the values each
    /// sample was interpolated from; ghost tiles refreshed.
    fn forward(&self, src: &Field<f32>, keep_range: bool) -> (Field<f32>, Option<Range>) {
        let (topology, halo) = (self.topology, self.halo);
        let mut hat = src.clone();
        let mut range =
            keep_range.then(|| (Field::new(topology, 0.0f32), Field::new(topology, 0.0f32)));
        let forward =
            |pads: &mut Pads,
             s: usize,
             dst: &mut [f32; TILE_VOXELS],
             lo: Option<(&mut [f32; TILE_VOXELS], &mut [f32; TILE_VOXELS])>| {
                // Ghost tiles are refreshed from their owners afterwards.
                if !halo.owns(s) {
                    return;
                }
                let Some(sel) = (self.select)(s) else {
                    return;
                };
                let (idx, len) = selected(&sel);
                let (u, from) = self.samplers(src, s, len, pads);
                let o = tile_origin(topology.coord(s));
                let mut lo = lo;
                for batch in idx[..len].chunks(BATCH) {
                    let b = trace_batch(&u, &self.clamp, self.stagger, o, batch, self.scale);
                    for (k, &n) in batch.iter().enumerate() {
                        let (v, l, h) = from.trilinear_with_range(b[k]);
                        dst[n as usize] = v;
                        if let Some((lt, ht)) = lo.as_mut() {
                            lt[n as usize] = l;
                            ht[n as usize] = h;
                        }
                    }
                }
            };
        match &mut range {
            Some((lo, hi)) => hat
                .tiles_mut()
                .par_iter_mut()
                .zip(
                    lo.tiles_mut()
                        .par_iter_mut()
                        .zip(hi.tiles_mut().par_iter_mut()),
                )
                .enumerate()
                .for_each_init(Pads::default, |pads, (s, (d, (l, h)))| {
                    forward(pads, s, d, Some((l, h)))
                }),
            None => hat
                .tiles_mut()
                .par_iter_mut()
                .enumerate()
                .for_each_init(Pads::default, |pads, (s, d)| forward(pads, s, d, None)),
        }
        halo.refresh(&mut hat);
        (hat, range)
    }

    /// MacCormack's backward step from the forward result `hat`: half the error back, clamped
    /// to the forward step's `range`; ghost tiles refreshed.
    fn backward(
        &self,
        src: &Field<f32>,
        hat: &Field<f32>,
        (lo, hi): (&Field<f32>, &Field<f32>),
        first_order: Option<&Field<f32>>,
    ) -> Field<f32> {
        let topology = self.topology;
        let mut out = src.clone();
        out.tiles_mut().par_iter_mut().enumerate().for_each_init(
            Pads::default,
            |pads, (s, dst)| {
                // Ghost tiles are refreshed from their owners afterwards.
                if !self.halo.owns(s) {
                    return;
                }
                let Some(mut sel) = (self.select)(s) else {
                    return;
                };
                let traces = sel.iter().filter(|&&v| v).count();
                let (u, back) = self.samplers(hat, s, traces, pads);
                let o = tile_origin(topology.coord(s));
                let (old, fwd) = (src.tile(s), hat.tile(s));
                let (lo_t, hi_t) = (lo.tile(s), hi.tile(s));
                // First-order samples take the forward value and need no backward trace.
                if let Some(keep) = first_order.map(|f| f.tile(s)) {
                    for n in 0..TILE_VOXELS {
                        if sel[n] && keep[n] >= 1.0 {
                            dst[n] = fwd[n];
                            sel[n] = false;
                        }
                    }
                }
                let (idx, len) = selected(&sel);
                for batch in idx[..len].chunks(BATCH) {
                    let ahead = trace_batch(&u, &self.clamp, self.stagger, o, batch, -self.scale);
                    for (k, &n) in batch.iter().enumerate() {
                        let n = n as usize;
                        let again = back.trilinear(ahead[k]);
                        let corrected = fwd[n] + 0.5 * (old[n] - again);
                        dst[n] = if corrected >= lo_t[n] && corrected <= hi_t[n] {
                            corrected
                        } else {
                            fwd[n]
                        };
                    }
                }
            },
        );
        self.halo.refresh(&mut out);
        out
    }
}

/// Advects the level set over the domain's cells. Tiles deep inside (or far outside) the band,
/// uniform together with their neighbours, have nothing to move and are skipped. `first_order`:
/// see [`advect_field`].
#[allow(clippy::too_many_arguments)]
pub fn advect_level_set(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    dt: f64,
    scheme: Scheme,
    first_order: Option<&Field<f32>>,
    halo: &dyn Halo,
) -> Field<f32> {
    let select = |s: usize| -> Option<[bool; TILE_VOXELS]> {
        if is_uniform(phi.tile(s)) && neighbours_uniform(phi, topology, s) {
            return None;
        }
        let m = topology.active_mask(s);
        let mut sel = [false; TILE_VOXELS];
        for n in m.iter_ones() {
            sel[n] = true;
        }
        Some(sel)
    };
    advect_field(
        topology,
        domain,
        phi,
        Staggering::Centre,
        vel,
        dt,
        scheme,
        &select,
        first_order,
        halo,
    )
}

fn is_uniform(t: &[f32; TILE_VOXELS]) -> bool {
    let v = t[0];
    t.iter().all(|&x| x == v)
}

/// Whether the tile and all its existing neighbours hold one and the same value.
fn neighbours_uniform(field: &Field<f32>, topology: &Topology, s: usize) -> bool {
    let v = field.tile(s)[0];
    topology.neighbors(s).iter().all(|&n| {
        if n == crate::grid::NO_SLOT {
            field.background() == v
        } else {
            is_uniform(field.tile(n as usize)) && field.tile(n as usize)[0] == v
        }
    })
}

/// Advects the MAC velocity by itself: each component with `scheme`, on the faces next to a cell
/// whose level set (after advection) is below `near_below`; the rest keep their old values (the
/// projection's extrapolation overwrites them).
#[allow(clippy::too_many_arguments)]
pub fn advect_velocity(
    topology: &Topology,
    domain: &Domain,
    vel: &[Field<f32>; 3],
    dt: f64,
    scheme: Scheme,
    phi: &Field<f32>,
    near_below: f32,
    halo: &dyn Halo,
) -> [Field<f32>; 3] {
    let one = |a: usize| {
        let select = |s: usize| -> Option<[bool; TILE_VOXELS]> {
            let nb = phi.neighborhood(topology, s);
            let mut m = [false; TILE_VOXELS];
            let mut any = false;
            for (n, v) in m.iter_mut().enumerate() {
                let mut l = local_coord(n);
                let here = nb.home()[n];
                l[a] -= 1;
                *v = here < near_below || nb.at(l[0], l[1], l[2]) < near_below;
                any |= *v;
            }
            any.then_some(m)
        };
        advect_field(
            topology,
            domain,
            &vel[a],
            Staggering::Face(a),
            vel,
            dt,
            scheme,
            &select,
            None,
            halo,
        )
    };
    [one(0), one(1), one(2)]
}
