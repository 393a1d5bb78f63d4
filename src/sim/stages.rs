//! The stages of a step as functions over explicit data: each signature says what the stage reads
//! (shared references, parameters) and writes (`&mut`, return values). The step in
//! `simulation.rs` calls them in the paper's order; a per-step value one stage makes and another
//! uses (the splats, the heat γ*) is returned by the first and passed to the second.

use super::kinematic;
use super::params::{KinematicParams, SolverParams};
use super::plan::MethodPlan;
use super::state::FluidGrid;
use super::stats::Timings;
use crate::advect::{self, PositionClamp};
use crate::grid::{Coord, Domain, Field, Halo, SubField, WholeGrid};
use crate::levelset;
use crate::particles::{self, ParticleParams, Particles, ResampleStats, SeedBand};
use crate::pressure::{self, PressureParams, ProjectionStats};
use crate::ranks::{Carried, Decomposition, Relocation};
use crate::solids::{face_weights, Solids};
use crate::transfer;
use crate::transition::{self, ExnbParams};
use crate::velocity;
use std::time::Instant;

/// The halo of a rank's share of a distributed run, or the whole grid on one process.
pub fn share(dist: Option<&Decomposition>) -> &dyn Halo {
    match dist {
        Some(d) => d,
        None => &WholeGrid,
    }
}

/// Sets the velocity to the prescribed flow at time `t`.
pub fn prescribe_flow(grid: &mut FluidGrid, k: &KinematicParams, domain: &Domain, t: f64) {
    kinematic::fill_faces(k, domain, &grid.topology, &mut grid.vel, t);
}

/// Particles along the grid velocity (RK2 substeps of at most `particles.substep_cells`), spray
/// along parabolas, then into their buckets. Returns the most substeps a particle took.
#[allow(clippy::too_many_arguments)]
pub fn advect_particles(
    p: &mut Particles,
    grid: &FluidGrid,
    domain: &Domain,
    gravity: [f64; 3],
    params: &ParticleParams,
    dt: f64,
    halo: &dyn Halo,
    t: &mut Timings,
) -> u32 {
    let life = params.ballistic_lifetime as f32;
    t.time("advect", || {
        let substeps = particles::advect_liquid(
            &grid.topology,
            domain,
            p,
            &grid.vel,
            grid.solid.as_ref(),
            dt,
            params.substep_cells as f32,
            halo,
        );
        particles::advect_spray(&mut p.spray, domain, gravity, dt);
        particles::leave_through_open_faces(p, domain, halo);
        p.migrate(&grid.topology, life, halo);
        halo.max(substeps as f64) as u32
    })
}

/// The liquid volume (m³) the step's velocity carries out through the box's open faces (0 in a
/// closed box). Collective.
pub fn open_face_outflow(grid: &FluidGrid, domain: &Domain, dt: f64, halo: &dyn Halo) -> f64 {
    if !domain.any_open() {
        return 0.0;
    }
    let g = grid;
    let parts = velocity::open_face_outflow_parts(&g.topology, domain, &g.phi, &g.vel, dt, halo);
    halo.sum(&g.topology, &parts)
}

/// Position correction (section 3.2.2).
pub fn correct_positions(
    p: &mut Particles,
    grid: &FluidGrid,
    domain: &Domain,
    params: &ParticleParams,
    halo: &dyn Halo,
    t: &mut Timings,
) {
    if !params.position_correction {
        return;
    }
    let life = params.ballistic_lifetime as f32;
    t.time("position_correct", || {
        particles::correct_positions(
            &grid.topology,
            domain,
            p,
            &grid.phi,
            grid.solid.as_ref(),
            halo,
        );
        p.migrate(&grid.topology, life, halo);
    });
}

/// Algorithm 2, steps 1–2: the grid heat γ from the high-passed velocity and level set one cell
/// below the surface, propagated into the particle band (γ*), on the current topology. Exact on
/// `halo`'s owned tiles when φ and the velocity are fresh on every ghost two tiles out (see
/// [`share_for_heat`]).
pub fn grid_heat(
    grid: &FluidGrid,
    domain: &Domain,
    e: &ExnbParams,
    band: u32,
    halo: &dyn Halo,
) -> SubField<f32> {
    let h = domain.h() as f32;
    let iterations = if e.propagation_iterations == 0 {
        band + 1
    } else {
        e.propagation_iterations
    };
    let gamma = transition::heat(&grid.topology, domain, &grid.phi, &grid.vel, e);
    transition::propagate(
        &grid.topology,
        domain,
        &grid.phi,
        gamma,
        // One cell past the band's depth: the deepest cells it reaches are partly inside.
        (band + 1) as f32 * h,
        e.propagation_dtau as f32,
        iterations,
        halo,
    )
}

/// Refreshes every ghost of φ and the velocity: the heat's blurs read two tiles out (their taps
/// a tile, the cell velocities one face further).
pub fn share_for_heat(grid: &mut FluidGrid, halo: &dyn Halo) {
    if !halo.is_distributed() {
        return;
    }
    let [u, v, w] = &mut grid.vel;
    halo.refresh_fields(&mut [&mut grid.phi, u, v, w], true);
}

/// Grid advection: φ semi-Lagrangian (or MacCormack), velocity MacCormack, the latter only near
/// the liquid (the rest is extrapolated after the projection). `cold`: EXNB-FLIP's θ and the
/// scheme for φ where θ < 1 (`[exnb] cold_advection`). `phase` names it in the timings.
#[allow(clippy::too_many_arguments)]
pub fn advect_grid(
    grid: &mut FluidGrid,
    domain: &Domain,
    solver: &SolverParams,
    cold: Option<(&Field<f32>, advect::Scheme)>,
    dt: f64,
    phase: &'static str,
    halo: &dyn Halo,
    t: &mut Timings,
) {
    let topo = &grid.topology;
    let near = 2.0 * domain.h() as f32;
    // Semi-Lagrangian only where θ = 1: where the particles alone make the surface, the union
    // min(φ_g + Δx, φ_p) needs the grid's own surface to fade (semi-Lagrangian diffusion), or it
    // ratchets outwards. Wherever θ < 1 the grid's φ enters the blend with weight 1 − θ and
    // stays MacCormack: semi-Lagrangian there too wore the rims of the hot region, and exnb's
    // Enright error did not fall with resolution (0.122 / 0.138 / 0.116 at 32 / 64 / 96
    // instead of 0.124 / 0.099 / 0.093).
    let (scheme, first_order) = match cold {
        Some((theta, advect::Scheme::MacCormack))
            if solver.levelset_advection == advect::Scheme::SemiLagrangian =>
        {
            (advect::Scheme::MacCormack, Some(theta))
        }
        _ => (solver.levelset_advection, None),
    };
    let (phi, vel) = t.time(phase, || {
        let phi = advect::advect_level_set(
            topo,
            domain,
            &grid.phi,
            &grid.vel,
            dt,
            scheme,
            first_order,
            halo,
        );
        let vel = advect::advect_velocity(
            topo,
            domain,
            &grid.vel,
            dt,
            solver.velocity_advection,
            &phi,
            near,
            halo,
        );
        (phi, vel)
    });
    grid.phi = phi;
    grid.vel = vel;
}

/// APIC particle-to-grid splats of the three velocity components. The ghost buckets are
/// refreshed first: the splats and the surface update after them read the neighbours' particles.
pub fn particles_to_grid(
    p: &mut Particles,
    grid: &FluidGrid,
    per_cell: u32,
    halo: &dyn Halo,
    t: &mut Timings,
) -> [transfer::Splat; 3] {
    let topo = &grid.topology;
    let mass = 1.0 / per_cell as f32;
    t.time("grid_transfer", || {
        p.refresh_ghosts(topo, halo);
        transfer::particles_to_grid(topo, p, mass)
    })
}

/// Step 6's surface: the erosion and union of NB-FLIP (blended with θ for EXNB-FLIP), from the
/// particles of the owned buckets and the ghosts [`particles_to_grid`] refreshed (emptied
/// after).
pub fn update_surface(
    grid: &mut FluidGrid,
    p: &mut Particles,
    theta: Option<&Field<f32>>,
    domain: &Domain,
    params: &ParticleParams,
    halo: &dyn Halo,
    t: &mut Timings,
) {
    let h = domain.h() as f32;
    t.time("surface_reconstruct", || {
        let phi_p = levelset::particle_level_set(
            &grid.topology,
            domain,
            p,
            &grid.phi,
            grid.solid.as_ref(),
            grid.band,
            params.surface,
        );
        levelset::unite_eroded(
            &grid.topology,
            &mut grid.phi,
            &phi_p,
            theta,
            grid.solid.as_ref(),
            h,
            grid.band,
        );
        halo.refresh(&mut grid.phi);
    });
    p.drop_ghosts(halo);
}

/// Reinitialisation of φ every `solver.reinit_every` steps (and at the start); returns the sweeps.
pub fn reinitialize(
    grid: &mut FluidGrid,
    domain: &Domain,
    solver: &SolverParams,
    steps: u64,
    interface: levelset::Interface,
    halo: &dyn Halo,
    t: &mut Timings,
) -> u32 {
    let every = solver.reinit_every as u64;
    if steps > 0 && (every == 0 || !steps.is_multiple_of(every)) {
        return 0;
    }
    let stats = t.time("reinit", || {
        levelset::reinitialize(
            &grid.topology,
            domain,
            &mut grid.phi,
            grid.band,
            None,
            solver.reinit_sweeps,
            interface,
            halo,
        )
    });
    stats.sweeps
}

/// Step 6's velocity: the mass-weighted overwrite with the particles' momentum.
pub fn overwrite_velocity(
    grid: &mut FluidGrid,
    splats: &[transfer::Splat; 3],
    halo: &dyn Halo,
    t: &mut Timings,
) {
    t.time("grid_transfer", || {
        for (a, s) in splats.iter().enumerate() {
            transfer::overwrite(&grid.topology, &grid.phi, &mut grid.vel[a], a, s);
        }
        let [u, v, w] = &mut grid.vel;
        halo.refresh_fields(&mut [u, v, w], false);
    });
}

/// What reseeding needs besides the particles and the grid.
pub struct Reseeding<'a> {
    /// The method's plan.
    pub plan: MethodPlan,
    /// `[particles]`.
    pub params: &'a ParticleParams,
    /// `[exnb]`.
    pub exnb: &'a ExnbParams,
    /// This step's propagated grid heat γ* (EXNB-FLIP).
    pub heat: Option<&'a SubField<f32>>,
    /// The transition function θ of this step's advected particles (EXNB-FLIP).
    pub theta: Option<&'a Field<f32>>,
    /// Steps taken so far (0 at the start).
    pub steps: u64,
    /// Whether this is the initial seeding, before the first step (thin liquid is seeded only
    /// then: see `SeedBand::thin`).
    pub start: bool,
}

/// Keeps the band populated: escapes, landings, removals, seeding; for EXNB-FLIP also the
/// particles' cooling and heating (Algorithm 2, steps 3–5).
pub fn reseed(
    p: &mut Particles,
    grid: &FluidGrid,
    domain: &Domain,
    r: &Reseeding,
    dt: f64,
    halo: &dyn Halo,
    t: &mut Timings,
) -> ResampleStats {
    let h = domain.h() as f32;
    let params = r.params;
    let band = SeedBand {
        depth: r.plan.seed_depth(params.band, h),
        per_cell: params.per_cell,
        seed: params.seed,
        step: r.steps,
        // After the start the surface layer (√3 cells, mantaflow's choice) is left to advected
        // particles.
        seed_below: if r.steps == 0 { 0.0 } else { 1.732 * h },
        walls: PositionClamp::new(domain),
        snap: if r.plan.has_transition() {
            (r.exnb.snap_distance * domain.h()) as f32
        } else {
            0.0
        },
        margin: params.surface.seed_margin() * h,
        // (A surface without a skin seeds up to the surface, thin liquid included.)
        thin: (r.start && params.surface.sheet_skin() > 0.0)
            .then(|| params.surface.sheet_skin() * h),
    };
    let (star, theta) = (r.heat, r.theta);
    // EXNB-FLIP seeds only where γ* > 0; a cell with no hot particle yet (θ = 0) is joining.
    let filter = |s: usize, n: usize| -> Option<(f32, bool)> {
        match star {
            None => Some((0.0, false)),
            Some(star) => {
                let g = star.tile(s)[n];
                (g > 0.0).then(|| (g, theta.is_none_or(|th| th.tile(s)[n] <= 0.0)))
            }
        }
    };
    let mut stats = t.time("reseed", || {
        particles::resample(
            &grid.topology,
            p,
            &grid.phi,
            &grid.vel,
            grid.solid.as_ref(),
            band,
            h,
            params.ballistic_lifetime as f32,
            &filter,
            halo,
        )
    });
    if let Some(star) = star {
        let cool = (r.exnb.cooling * dt) as f32;
        let back = (dt / domain.h()) as f32;
        let removed = t.time("transition", || {
            transition::cool_and_heat(&grid.topology, p, star, cool, back)
        });
        stats.removed += halo.total(removed as u64) as usize;
    }
    stats
}

/// Where the liquid may travel in the next step: the tiles it may reach past what the band
/// covers (around the surface of tiles whose fastest face would carry it further), and the
/// farthest any of it travels, in cells. The next step is taken as the CFL number's at the
/// fastest face now, within `next` = (the floor on the step, `time.max_dt`); each tile's reach is
/// its own fastest face's travel over it, plus a cell for what the projection may add.
pub fn reach(
    grid: &FluidGrid,
    domain: &Domain,
    solver: &SolverParams,
    next: (f64, f64),
    halo: &dyn Halo,
) -> (Vec<Coord>, f32) {
    let speeds = velocity::tile_max_speeds(&grid.vel, halo);
    let fastest = halo.max(speeds.iter().copied().fold(0.0f32, f32::max) as f64);
    let h = domain.h();
    let dt = if fastest > 0.0 {
        (solver.cfl * h / fastest).max(next.0).min(next.1)
    } else {
        next.1
    };
    let cells_per_speed = (dt / h) as f32;
    let reach: Vec<f32> = speeds.iter().map(|v| v * cells_per_speed + 1.0).collect();
    let farthest = (fastest * dt / h) as f32 + 1.0;
    let topo = &grid.topology;
    let tiles = levelset::reach_tiles(topo, domain, &grid.phi, grid.band, &reach, halo);
    (tiles, farthest)
}

/// The active tiles at a step's end: the band's, and those fast liquid may travel into in the
/// next step (see [`reach`]; `next`: the floor on the step and `time.max_dt`). Returns how far in
/// cells the fastest liquid may travel, for the projection's extrapolation.
#[allow(clippy::too_many_arguments)]
pub fn follow_the_band(
    grid: &mut FluidGrid,
    particles: Option<&mut Particles>,
    domain: &Domain,
    solids: &Solids,
    solver: &SolverParams,
    params: &ParticleParams,
    next: (f64, f64),
    dist: Option<&mut Decomposition>,
    t: &mut Timings,
) -> f32 {
    let (ahead, reach_cells) = t.time("topology", || {
        reach(grid, domain, solver, next, share(dist.as_deref()))
    });
    let life = params.ballistic_lifetime;
    update_topology(
        grid, particles, domain, solids, solver, life, dist, &ahead, t,
    );
    reach_cells
}

/// Grows and shrinks the active tiles to cover the band, and the `extra` tiles (sorted: a
/// source's, before it fills them); new tiles get their distances from their neighbours, and
/// particle buckets follow their tiles. With `dist` (a rank of a
/// distributed run) the run's tiles are the union of every rank's proposal, and the rank moves
/// onto its share of them.
#[allow(clippy::too_many_arguments)]
pub fn update_topology(
    grid: &mut FluidGrid,
    mut particles: Option<&mut Particles>,
    domain: &Domain,
    solids: &Solids,
    solver: &SolverParams,
    ballistic_lifetime: f64,
    mut dist: Option<&mut Decomposition>,
    extra: &[Coord],
    t: &mut Timings,
) {
    let start = Instant::now();
    let life = ballistic_lifetime as f32;
    for _round in 0..4 {
        let halo: &dyn Halo = share(dist.as_deref());
        let mut tiles = levelset::band_tiles(&grid.topology, domain, &grid.phi, grid.band, halo);
        if !extra.is_empty() {
            tiles.extend_from_slice(extra);
            tiles.sort_unstable();
            tiles.dedup();
        }
        let now = match dist.as_deref() {
            Some(d) => d.global_tiles(),
            None => grid.topology.coords(),
        };
        if tiles.as_slice() == now {
            break;
        }
        let (remap, fresh) = match dist.as_deref_mut() {
            None => {
                let remap = grid.set_tiles(tiles, domain, solids);
                let fresh: Vec<usize> = remap.new_slots().collect();
                (remap, fresh)
            }
            Some(d) => {
                let ring = d.ring();
                let r = relocate(
                    grid,
                    particles.as_deref_mut(),
                    d,
                    tiles,
                    ring,
                    domain,
                    solids,
                    life,
                );
                (r.remap, r.fresh)
            }
        };
        if let (None, Some(p)) = (dist.as_deref(), particles.as_deref_mut()) {
            p.remap(&remap, life);
        }
        let halo: &dyn Halo = share(dist.as_deref());
        if !halo.any(!fresh.is_empty()) {
            break;
        }
        levelset::reinitialize(
            &grid.topology,
            domain,
            &mut grid.phi,
            grid.band,
            Some(&fresh),
            solver.reinit_sweeps,
            levelset::Interface::Redistance,
            halo,
        );
    }
    t.add("topology", start.elapsed().as_secs_f64() * 1e3);
}

/// Moves a rank onto new run tiles `tiles` and ghost ring `ring`, its particles with their tiles
/// (those of tiles leaving the run join the spray after `lifetime`). Collective.
#[allow(clippy::too_many_arguments)]
pub fn relocate(
    grid: &mut FluidGrid,
    particles: Option<&mut Particles>,
    d: &mut Decomposition,
    tiles: Vec<crate::grid::Coord>,
    ring: i32,
    domain: &Domain,
    solids: &Solids,
    lifetime: f32,
) -> Relocation {
    let Some(p) = particles else {
        return grid.relocate(d, tiles, ring, domain, solids, None);
    };
    let mut r = {
        let (buckets, carry) = (&p.buckets, p.attributes());
        let encode = |s: usize, out: &mut Vec<u8>| buckets[s].encode(carry, out);
        let count = |s: usize| buckets[s].len() as u64;
        let carried = Carried {
            records: &encode,
            count: &count,
        };
        grid.relocate(d, tiles, ring, domain, solids, Some(carried))
    };
    let records = std::mem::take(&mut r.records);
    p.relocate(
        &grid.topology,
        &r.remap,
        &r.released,
        records,
        lifetime,
        &*d,
    );
    r
}

/// Algorithm 2, step 6: θ = min(1, hottest particle per cell).
pub fn rasterize_theta(
    p: &Particles,
    grid: &FluidGrid,
    halo: &dyn Halo,
    t: &mut Timings,
) -> Field<f32> {
    t.time("transition", || {
        transition::rasterize(&grid.topology, p, halo)
    })
}

/// What the projection needs besides the grid.
pub struct Projection<'a> {
    /// The box.
    pub domain: &'a Domain,
    /// Gravitational acceleration (m/s²).
    pub gravity: [f64; 3],
    /// Liquid density (kg/m³).
    pub density: f64,
    /// `[pressure]`.
    pub params: &'a PressureParams,
    /// The uniform divergence the volume controller asks for (1/s).
    pub divergence: f64,
    /// What sources add to it per cell of a slot.
    pub local: Option<pressure::LocalDivergence<'a>>,
    /// Where obstacles move, the solid's velocity on the faces near them.
    pub solid_velocity: Option<&'a [SubField<f32>; 3]>,
    /// Whether particles will read the velocity afterwards.
    pub particles: bool,
    /// How far (cells) the fastest liquid may travel in the next step: the velocity is
    /// extrapolated at least that far into the air.
    pub reach_cells: f32,
}

/// Gravity, pressure projection, extrapolation and solid conditions. Returns the projection's
/// statistics and, with particles, the velocity they are to read: the grid's with its first air
/// layer continued linearly (see `velocity::continue_linearly`).
pub fn project(
    grid: &mut FluidGrid,
    pr: &Projection,
    dt: f64,
    halo: &dyn Halo,
    t: &mut Timings,
) -> (ProjectionStats, Option<[Field<f32>; 3]>) {
    let domain = pr.domain;
    let g = grid;
    // The coarse levels' operators read the level set two tiles out.
    halo.refresh_all(&mut g.phi);
    let topo = &g.topology;
    let weights = t.time("projection", || {
        velocity::add_gravity(&mut g.vel, pr.gravity, dt);
        face_weights(domain, topo, g.solid.as_ref())
    });
    let mut proj = t.time("projection", || {
        pressure::project(
            topo,
            &g.phi,
            &mut g.vel,
            &mut g.pressure,
            weights,
            dt,
            pr.density,
            domain.h(),
            pr.divergence,
            pr.local,
            pr.solid_velocity,
            pr.params,
            halo,
        )
    });
    let band_layers = (g.band / domain.h() as f32).ceil() as u32 + 1;
    // Never further than the tiles `levelset::reach_tiles` can add.
    let most = band_layers + (levelset::MAX_REACH_RINGS * crate::grid::TILE_DIM) as u32;
    let layers = band_layers.max(pr.reach_cells.ceil().min(most as f32) as u32);
    let particle_vel = t.time("extrapolate", || {
        let w = &proj.op.weights;
        let barriers = g
            .solid
            .is_some()
            .then(|| crate::solids::barriers(domain, topo, w));
        let b = barriers.as_ref();
        velocity::extrapolate(topo, &mut g.vel, &mut proj.valid, b, layers, halo);
        velocity::enforce_solid(&mut g.vel, &proj.op.weights, pr.solid_velocity);
        pr.particles.then(|| {
            let mut v = velocity::continue_linearly(topo, &g.vel, &proj.valid, &proj.op.weights);
            let [a, b, c] = &mut v;
            halo.refresh_fields(&mut [a, b, c], false);
            v
        })
    });
    (proj.stats, particle_vel)
}

/// Step 9: the particles take the projected velocity and its gradient (APIC), from `vel` if
/// given (the projection's linearly continued copy), else from the grid's.
pub fn grid_to_particles(
    p: &mut Particles,
    grid: &FluidGrid,
    vel: Option<&[Field<f32>; 3]>,
    t: &mut Timings,
) {
    let vel = vel.unwrap_or(&grid.vel);
    t.time("grid_transfer", || {
        transfer::grid_to_particles(&grid.topology, p, vel)
    });
}
