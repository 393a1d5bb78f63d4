//! A simulation built from its scene: the first grid, the first particles, and over several
//! processes the tiles shared out among the ranks.

use super::ring_for_reach;
use super::Simulation;
use crate::grid::Domain;
use crate::grid::Field;
use crate::grid::Halo;
use crate::levelset;
use crate::particles::Particles;
use crate::particles::ResampleStats;
use crate::pressure::ProjectionStats;
use crate::ranks::Counted;
use crate::ranks::Decomposition;
use crate::sim::params::Flow;
use crate::sim::params::Method;
use crate::sim::plan::MethodPlan;
use crate::sim::stages;
use crate::sim::stages::share;
use crate::sim::state::FluidGrid;
use crate::sim::stats::Timings;
use crate::sim::BuildError;
use crate::sim::Scene;
use crate::solids::Solids;
use crate::sources;
use crate::transfer;

impl Simulation {
    /// Builds the initial state of a scene: the liquid's tiles, its level set and velocity, and
    /// the particles of a particle method.
    pub fn new(scene: Scene) -> Result<Simulation, BuildError> {
        Self::build(scene, None)
    }

    /// The initial state of `scene` as one rank of a distributed run over `comm`: each rank
    /// builds only its own tiles and their ghosts (the whole run's tile list is coordinates only),
    /// and the first reinitialisation and topology update run across the ranks: the state of
    /// [`Simulation::new`], shared out, without the whole grid on any rank. Collective.
    pub fn new_distributed(scene: Scene, comm: Counted) -> Result<Simulation, BuildError> {
        Self::build(scene, Some(comm))
    }

    pub(super) fn build(scene: Scene, comm: Option<Counted>) -> Result<Simulation, BuildError> {
        let plan = MethodPlan::new(scene.solver.method);
        if comm.is_some() {
            distributable(&scene)?;
        }
        let domain = scene.domain.clone();
        let solids = Solids::new(scene.obstacles.clone(), domain.h());
        let band_cells = scene
            .solver
            .band_cells(plan.particle_band(scene.particles.band));
        let band = (band_cells as f64 * domain.h()) as f32;
        let (mut grid, mut dist) = initial_grid(&scene, &domain, &solids, band, comm);
        let mut particles = plan.has_particles().then(|| {
            let carry = crate::particles::Attributes {
                heat: plan.has_transition(),
                ids: scene.output.particles,
            };
            Particles::new(&grid.topology, carry, scene.particles.per_cell)
        });
        let mut t = Timings::default();
        let redistance = levelset::Interface::Redistance;
        let halo: &dyn Halo = share(dist.as_ref());
        let solver = &scene.solver;
        stages::reinitialize(&mut grid, &domain, solver, 0, redistance, halo, &mut t);
        let life = scene.particles.ballistic_lifetime;
        let p = particles.as_mut();
        let d = dist.as_mut();
        stages::update_topology(&mut grid, p, &domain, &solids, solver, life, d, &[], &mut t);
        let halo: &dyn Halo = share(dist.as_ref());
        let (theta, last_resample) = match &mut particles {
            Some(p) => first_seeds(p, &mut grid, &scene, &domain, plan, halo),
            None => (None, ResampleStats::default()),
        };
        let shape_tiles = |s: &crate::shapes::Shape| sources::shape_tiles(s, &domain, band);
        let flow_tiles = (
            scene
                .sources
                .iter()
                .map(|s| shape_tiles(&s.shape))
                .collect(),
            scene.drains.iter().map(|d| shape_tiles(&d.shape)).collect(),
        );
        let (n_sources, n_drains) = (scene.sources.len(), scene.drains.len());
        let mut sim = Simulation {
            initial_volume: 0.0,
            scene,
            domain,
            solids,
            grid,
            particles,
            time: 0.0,
            steps: 0,
            frame: 0,
            last_projection: ProjectionStats::default(),
            last_resample,
            volume_error_integral: 0.0,
            flowed_volume: 0.0,
            flow_tiles,
            last_flows: None,
            theta,
            plan,
            fault: None,
            step_rule: None,
            flows_started: (vec![false; n_sources], vec![false; n_drains]),
            carried_rates: (0.0, 0.0),
            sources_ahead: vec![0.0; n_sources],
            dist,
        };
        sim.initial_volume = sim.liquid_volume();
        if !sim.scene.liquids.is_empty() && sim.initial_volume <= 0.0 {
            return Err(BuildError(format!(
                "the liquid resolves to nothing at this resolution (cell size {} m): it is \
                 thinner than a cell or lies inside obstacles; raise `domain.resolution` or \
                 thicken the liquid",
                sim.domain.h()
            )));
        }
        Ok(sim)
    }
}

/// Whether `scene` can run over several ranks, and if not, why (naming the key and the fix).
fn distributable(scene: &Scene) -> Result<(), BuildError> {
    let solver = scene.pressure.solver;
    if scene.kinematic.flow == Flow::Dynamic && !solver.spans_processes() {
        return Err(BuildError(format!(
            "`pressure.solver = \"{}\"` runs on one process only; use \"mgpcg\" or \
             \"jacobi\" over several MPI ranks, or run without mpirun",
            serde_json::to_value(solver)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default()
        )));
    }
    Ok(())
}

/// The run's `tiles` shared out among the ranks of `comm` by active voxels, with the ghost ring
/// `scene` needs.
pub(in crate::sim) fn decompose(
    comm: Counted,
    tiles: Vec<crate::grid::Coord>,
    scene: &Scene,
) -> Decomposition {
    let domain = &scene.domain;
    let weight = |t| domain.cell_mask(t).count() as u64;
    Decomposition::new(comm, tiles, weight, ghost_ring(scene))
}

/// [`decompose`] with the tiles shared out by `partition` (a resumed run's, as its parts hold
/// them).
pub(in crate::sim) fn decompose_as(
    comm: Counted,
    tiles: Vec<crate::grid::Coord>,
    partition: crate::ranks::Partition,
    scene: &Scene,
) -> Decomposition {
    let domain = &scene.domain;
    let weight = |t| domain.cell_mask(t).count() as u64;
    Decomposition::with_partition(comm, tiles, partition, weight, ghost_ring(scene))
}

/// A distributed run's ghost ring in tiles: the scene's CFL reach, and two tiles for the
/// projection's multigrid (which reads two tiles around a rank's own) and EXNB-FLIP's heat (whose
/// blurs do).
fn ghost_ring(scene: &Scene) -> i32 {
    let two = scene.kinematic.flow == Flow::Dynamic || scene.solver.method == Method::Exnb;
    let least = if two { 2 } else { 1 };
    ring_for_reach(scene.solver.cfl).max(least)
}

/// The grid of the first frame: the liquid's tiles (over several processes, this rank's share of
/// them), its level set and velocity, the prescribed flow of a kinematic scene.
fn initial_grid(
    scene: &Scene,
    domain: &Domain,
    solids: &Solids,
    band: f32,
    comm: Option<Counted>,
) -> (FluidGrid, Option<Decomposition>) {
    let mut grid = FluidGrid::new(band, !solids.is_empty());
    let tiles = levelset::initial_tiles(&scene.liquids, domain, band);
    let mut dist = None;
    match comm {
        None => {
            grid.set_tiles(tiles, domain, solids);
        }
        Some(comm) => {
            let mut d = decompose(comm, tiles, scene);
            grid.set_tiles(d.local_tiles(), domain, solids);
            d.plan(&grid.topology);
            dist = Some(d);
        }
    }
    let bodies = &scene.liquids;
    let phi_tiles: Vec<_> = (0..grid.topology.len())
        .map(|s| levelset::liquid_sdf_tile(bodies, domain, grid.topology.coord(s), band))
        .collect();
    for (s, t) in phi_tiles.into_iter().enumerate() {
        *grid.phi.tile_mut(s) = t;
    }
    levelset::initial_velocity(bodies, domain, &grid.topology, &mut grid.vel);
    if scene.kinematic.flow != Flow::Dynamic {
        stages::prescribe_flow(&mut grid, &scene.kinematic, domain, 0.0);
    }
    (grid, dist)
}

/// The first particles (seeded where the method wants them), their velocity from the grid and
/// their ids; θ from them (EXNB-FLIP). Returns θ and the seeding's statistics.
fn first_seeds(
    p: &mut Particles,
    grid: &mut FluidGrid,
    scene: &Scene,
    domain: &Domain,
    plan: MethodPlan,
    halo: &dyn Halo,
) -> (Option<Field<f32>>, ResampleStats) {
    let mut t = Timings::default();
    let heat = plan.has_transition().then(|| {
        stages::share_for_heat(grid, halo);
        stages::grid_heat(grid, domain, &scene.exnb, scene.particles.band, halo)
    });
    let r = stages::Reseeding {
        plan,
        params: &scene.particles,
        exnb: &scene.exnb,
        heat: heat.as_ref(),
        theta: None,
        steps: 0,
        start: true,
    };
    let resampled = stages::reseed(p, grid, domain, &r, 0.0, halo, &mut t);
    let theta = plan
        .has_transition()
        .then(|| stages::rasterize_theta(p, grid, halo, &mut t));
    transfer::grid_to_particles(&grid.topology, p, &grid.vel);
    p.assign_ids(&grid.topology, halo);
    (theta, resampled)
}
