//! The sources and drains stage: what each acting source fills and each drain opens at the start
//! of a step, what they book, and what the rate flows ask of the projection. It reads and writes
//! only what it is given (the grid, the particles, the scene's flows and their state between
//! steps); [`super::Simulation`] keeps the books.

use super::state::FluidGrid;
use super::stats::FlowStats;
use crate::grid::{Coord, Domain, Halo, Topology};
use crate::particles::Particles;
use crate::sim::Scene;
use crate::sources::{self, Way};

/// Per source and per drain of the scene, the tiles its shape covers.
pub(super) type FlowTiles = (Vec<Vec<Coord>>, Vec<Vec<Coord>>);

/// Which flows act in this step and what they remember of the last.
pub(super) struct Acting<'a> {
    /// The indices of the sources acting now.
    pub sources: &'a [usize],
    /// Per source and per drain, whether it acted in the last step.
    pub started: &'a (Vec<bool>, Vec<bool>),
    /// Steps taken so far (the seeds of a source's particles).
    pub steps: u64,
    /// The step's start (s): which drains act.
    pub time: f64,
}

/// What the sources and drains did in a step.
pub(super) struct Applied {
    /// Added and removed in the step (`net` is the caller's).
    pub stats: FlowStats,
    /// The divergence (1/s) each rate flow asks of its liquid cells.
    pub divergence: Vec<(Flowing, f32)>,
    /// What the rate sources and drains ask of the projection (added, taken; m³).
    pub rates: (f64, f64),
}

/// Applies the acting sources, then the acting drains ([`act_source`], [`act_drain`]), and
/// refreshes the ghosts of what they changed. `ahead`: per source, what its fills are ahead of
/// its rate, updated. Collective.
pub(super) fn apply(
    site: &FlowSite,
    grid: &mut FluidGrid,
    mut particles: Option<&mut Particles>,
    scene: &Scene,
    tiles: &FlowTiles,
    acts: &Acting,
    ahead: &mut [f64],
) -> Applied {
    let mut out = Applied {
        stats: FlowStats::default(),
        divergence: Vec::new(),
        rates: (0.0, 0.0),
    };
    for &i in acts.sources {
        let past = SourcePast {
            started: acts.started.0[i],
            ahead: ahead[i],
        };
        let seeds = (&scene.particles, acts.steps);
        let p = particles.as_deref_mut();
        let e = act_source(site, grid, p, &scene.sources[i], &tiles.0[i], past, seeds);
        ahead[i] = e.ahead;
        out.stats.added += e.booked;
        out.rates.0 += e.rate;
        out.divergence
            .extend(e.divergence.map(|d| (Flowing::Source(i), d)));
    }
    let mut opened = false;
    for (j, d) in scene.drains.iter().enumerate() {
        if !sources::acts(d.start, d.end, acts.time) {
            continue;
        }
        let p = particles.as_deref_mut();
        let e = act_drain(site, grid, p, d, &tiles.1[j], acts.started.1[j]);
        out.stats.removed += e.booked;
        out.rates.1 += e.rate;
        out.divergence
            .extend(e.divergence.map(|d| (Flowing::Drain(j), d)));
        opened |= d.rate.is_none();
    }
    let filled = !acts.sources.is_empty();
    if filled {
        let [u, v, w] = &mut grid.vel;
        site.halo
            .refresh_fields(&mut [&mut grid.phi, u, v, w], false);
    } else if opened {
        site.halo.refresh(&mut grid.phi);
    }
    out
}

/// Where a step's sources and drains act, and for how long.
pub(super) struct FlowSite<'a> {
    pub domain: &'a Domain,
    pub halo: &'a dyn Halo,
    pub dt: f64,
}

/// What one source or drain did in a step.
struct FlowEffect {
    /// The volume booked now (added by a source, taken by a drain; m³).
    booked: f64,
    /// What it asks of the projection, booked once the projection applied it (m³).
    rate: f64,
    /// A rate source's emission ahead of its rate after the step (m³; see
    /// `Simulation::sources_ahead`).
    ahead: f64,
    /// The divergence (1/s) it asks of the liquid cells in its shape.
    divergence: Option<f32>,
}

/// What a source brings from its last step.
#[derive(Clone, Copy)]
struct SourcePast {
    /// It acted in the last step.
    started: bool,
    /// Its fills ahead of its rate (m³).
    ahead: f64,
}

/// A source acting over a step on the tiles `tiles` of its shape: it fills its shape (a rate
/// source only while its shape is less than half full and its fills are not ahead of its rate,
/// asking the projection for the rest of its volume as a divergence of its liquid cells), sets
/// its particles' velocity and seeds it (`seeds`: the particle parameters and the step).
fn act_source(
    site: &FlowSite,
    grid: &mut FluidGrid,
    particles: Option<&mut Particles>,
    s: &sources::Source,
    tiles: &[Coord],
    past: SourcePast,
    seeds: (&crate::particles::ParticleParams, u64),
) -> FlowEffect {
    let FlowSite { domain, halo, dt } = *site;
    let topo = &grid.topology;
    let flags = sources::slot_flags(topo, tiles, |n| halo.owns(n));
    let solid = grid.solid.as_ref();
    let stamp = match s.rate {
        None => Some(0.0),
        Some(q) => {
            let (inside, room) = sources::measure(topo, domain, &grid.phi, solid, &s.shape, &flags);
            let low = halo.sum(topo, &inside) < 0.5 * halo.sum(topo, &room);
            let budget = q * dt - past.ahead;
            (low && budget > 0.0).then(|| {
                let volume = |c: f32| {
                    let v = sources::stamp_volume(
                        topo, domain, &grid.phi, solid, &s.shape, &flags, grid.band, c,
                    );
                    halo.sum(topo, &v)
                };
                shrink_to(volume, budget, domain.h() as f32)
            })
        }
    };
    let fields = (&mut grid.phi, &mut grid.vel);
    let f = sources::fill(topo, domain, fields, solid, s, &flags, grid.band, stamp);
    let added = halo.sum(topo, &f.added);
    let mut e = FlowEffect {
        booked: added,
        rate: 0.0,
        ahead: 0.0,
        divergence: None,
    };
    match s.rate {
        // What leaves its shape, out less in (liquid going round a full tank leaves and comes
        // back) or what its fill replaced, whichever is more (the net flux misses what a coarse
        // jet's refill brings: a particle skin flowing back in at its sides reads as inflow),
        // and in the step it starts, what its first fill puts in the shape.
        None => {
            let fields = (&grid.phi, &grid.vel);
            let out = sources::crossing(topo, domain, fields, &s.shape, &flags, dt, Way::Out);
            let back = sources::crossing(topo, domain, fields, &s.shape, &flags, dt, Way::In);
            let flux = halo.sum(topo, &out) - halo.sum(topo, &back);
            e.booked = if past.started {
                flux.max(added)
            } else {
                flux + added
            };
        }
        // The fill is part of the rate: a shape emptied every step (by an open drain, by a fast
        // fall) would otherwise emit its volume each step. What the fill put in beyond the step's
        // share is paid back before the source fills or pushes again.
        Some(q) => {
            let due = q * dt - past.ahead - added;
            let held = halo.sum(topo, &f.inside);
            if held > 0.0 {
                e.divergence = Some((due / (dt * held)).max(0.0) as f32);
                e.rate = due.max(0.0);
            }
            e.ahead = if e.rate > 0.0 {
                0.0
            } else {
                (-due).max(-q * dt)
            };
        }
    }
    if let Some(p) = particles {
        source_particles(p, grid, domain, s, &flags, seeds);
    }
    e
}

/// A source's particles: its velocity set inside its shape, and its cells seeded (a rate
/// source's only where its liquid is after the fill).
fn source_particles(
    p: &mut Particles,
    grid: &FluidGrid,
    domain: &Domain,
    s: &sources::Source,
    flags: &[bool],
    (pp, step): (&crate::particles::ParticleParams, u64),
) {
    sources::set_particle_velocity(p, domain, &s.shape, s.velocity, flags);
    let liquid = s.rate.is_some().then_some(&grid.phi);
    let seeding = (pp.per_cell, pp.seed, step);
    sources::seed_particles(p, &grid.topology, domain, s, flags, seeding, liquid);
}

/// The smallest offset c ≥ 0 (metres, to within a ten-thousandth of `h`) whose stamp adds at
/// most `budget` m³, given `volume(c)`, what the stamp shrunk by c adds (non-increasing in c): a
/// rate source fills only what its rate allows in the step. The whole shape (c = 0) when that is
/// within the budget; doubling from `h`, then bisection.
fn shrink_to(volume: impl Fn(f32) -> f64, budget: f64, h: f32) -> f32 {
    if volume(0.0) <= budget {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f32, h);
    while volume(hi) > budget {
        lo = hi;
        hi *= 2.0;
        if hi > 1e6 * h {
            return hi;
        }
    }
    // Forty halvings reach 1e-4 h from any bracket the doubling found (and end where f32 no
    // longer resolves the bracket).
    for _ in 0..40 {
        if hi - lo <= 1e-4 * h {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if volume(mid) > budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// A drain acting over a step on the tiles `tiles` of its shape: a rate drain is a sink in the
/// projection, never taking more than half of what it holds in one step; an open drain opens its
/// shape and deletes its particles. `started`: it acted in the last step.
fn act_drain(
    site: &FlowSite,
    grid: &mut FluidGrid,
    particles: Option<&mut Particles>,
    d: &sources::Drain,
    tiles: &[Coord],
    started: bool,
) -> FlowEffect {
    let FlowSite { domain, halo, dt } = *site;
    let topo = &grid.topology;
    let flags = sources::slot_flags(topo, tiles, |n| halo.owns(n));
    let solid = grid.solid.as_ref();
    let held = || {
        let (held, _) = sources::measure(topo, domain, &grid.phi, solid, &d.shape, &flags);
        halo.sum(topo, &held)
    };
    if let Some(q) = d.rate {
        let held = held();
        let take = if held > 0.0 {
            (q * dt).min(0.5 * held)
        } else {
            0.0
        };
        return FlowEffect {
            booked: 0.0,
            rate: take,
            ahead: 0.0,
            divergence: (held > 0.0).then(|| (-take / (dt * held)) as f32),
        };
    }
    // What flows into its shape over the step, and in the step it opens, the liquid standing
    // in it. Afterwards the opening deletes what flowed in, and a particle surface's skin
    // regrown into the opening (deleted again every step) is not taken.
    let fields = (&grid.phi, &grid.vel);
    let f = sources::crossing(topo, domain, fields, &d.shape, &flags, dt, Way::In);
    let mut booked = halo.sum(topo, &f);
    if !started {
        booked += held();
    }
    sources::open(topo, domain, &mut grid.phi, d, &flags, grid.band);
    if let Some(p) = particles {
        sources::delete_particles(p, topo, domain, &d.shape, &flags);
    }
    FlowEffect {
        booked,
        rate: 0.0,
        ahead: 0.0,
        divergence: None,
    }
}

/// A source or drain of the scene, by its index.
#[derive(Clone, Copy, Debug)]
pub(super) enum Flowing {
    Source(usize),
    Drain(usize),
}

/// The rate sources' and drains' divergence (1/s) the projection applies, each with its shape
/// and per slot of `topo` the origin of the tiles its shape covers (owned tiles only).
#[allow(clippy::type_complexity)]
pub(super) fn rated_flows<'a>(
    scene: &'a Scene,
    flow_tiles: &FlowTiles,
    last_flows: &Option<(FlowStats, Vec<(Flowing, f32)>)>,
    topo: &Topology,
    halo: &dyn Halo,
) -> Vec<(Vec<Option<Coord>>, &'a crate::shapes::Shape, f32)> {
    last_flows
        .iter()
        .flat_map(|f| f.1.iter())
        .map(|&(what, div)| {
            let (tiles, shape) = match what {
                Flowing::Source(i) => (&flow_tiles.0[i], &scene.sources[i].shape),
                Flowing::Drain(j) => (&flow_tiles.1[j], &scene.drains[j].shape),
            };
            let flags = sources::slot_flags(topo, tiles, |n| halo.owns(n));
            let origins = (0..topo.len())
                .map(|s| flags[s].then(|| crate::grid::tile_origin(topo.coord(s))))
                .collect();
            (origins, shape, div)
        })
        .collect()
}
