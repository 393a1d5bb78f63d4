//! What a distributed run does across its ranks: the ghost ring widened to the step's reach,
//! the whole state gathered for outputs written on rank 0, and the ranks' traffic and balance.

use super::Simulation;
use crate::grid::Halo;
use crate::grid::Topology;
use crate::particles::Particles;
use crate::ranks::Decomposition;
use crate::sim::stages;
use crate::sim::stats::RankStats;

impl Simulation {
    /// Over several processes, widens the ghost ring to what the step's back-traces reach
    /// (`travel`: the fastest liquid's path in metres) and, where they reach past a tile,
    /// refreshes every ghost of φ and the velocity. Returns whether traces are that long.
    /// Collective.
    pub(super) fn reach_ghosts(&mut self, travel: f64) -> bool {
        let ring = ring_for_reach(travel / self.domain.h());
        let Simulation {
            scene,
            domain,
            solids,
            grid,
            particles,
            theta,
            dist,
            ..
        } = self;
        let Some(d) = dist else {
            return false;
        };
        if ring > d.ring() {
            let tiles = d.global_tiles().to_vec();
            let life = scene.particles.ballistic_lifetime as f32;
            let p = particles.as_mut();
            stages::relocate(grid, p, d, tiles, ring, domain, solids, life);
            // θ lives on the tiles: rasterised again from the same particles.
            if let (Some(th), Some(p)) = (theta.as_mut(), particles.as_ref()) {
                *th = crate::transition::rasterize(&grid.topology, p, &*d);
            }
        }
        let long_traces = ring > 1;
        if long_traces {
            let h: &dyn Halo = &*d;
            let [u, v, w] = &mut grid.vel;
            h.refresh_fields(&mut [&mut grid.phi, u, v, w], true);
        }
        long_traces
    }

    /// The whole run's state, for what reads all of it at once (meshes, particle files, a frame
    /// assembled without parts): this simulation itself on one process; on rank 0 of a
    /// distributed run, every rank's owned tiles gathered; `None` on the other ranks. Collective.
    pub fn gathered(&self) -> Option<std::borrow::Cow<'_, Simulation>> {
        let Some(d) = &self.dist else {
            return Some(std::borrow::Cow::Borrowed(self));
        };
        let particles = self.particles.as_ref().map(|p| {
            (
                gather_particles(d, &self.grid.topology, p),
                gather_spray(d, p),
            )
        });
        let gathered = self
            .grid
            .gather(d, &self.domain, &self.solids, self.theta.as_ref());
        let (grid, theta) = gathered?;
        let particles = particles.map(|(parts, spray)| {
            let p = self.particles.as_ref().expect("gathered from particles");
            let mut whole = Particles::new(
                &grid.topology,
                p.attributes(),
                self.scene.particles.per_cell,
            );
            whole.spray = spray.expect("rank 0 gathers");
            whole.next_id = p.next_id;
            for (t, b) in parts.expect("rank 0 gathers") {
                let s = grid
                    .topology
                    .slot(t)
                    .expect("an owned tile is one of the run's");
                whole.buckets[s] = b;
            }
            whole
        });
        Some(std::borrow::Cow::Owned(Simulation {
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            solids: self.solids.clone(),
            grid,
            particles,
            time: self.time,
            steps: self.steps,
            frame: self.frame,
            initial_volume: self.initial_volume,
            last_projection: self.last_projection,
            last_resample: self.last_resample,
            volume_error_integral: self.volume_error_integral,
            flowed_volume: self.flowed_volume,
            flow_tiles: self.flow_tiles.clone(),
            last_flows: self.last_flows.clone(),
            theta,
            plan: self.plan,
            fault: None,
            step_rule: None,
            flows_started: self.flows_started.clone(),
            carried_rates: self.carried_rates,
            sources_ahead: self.sources_ahead.clone(),
            dist: None,
        }))
    }

    /// Every rank's `mine` on rank 0, in rank order (`Some` of this process's own on one
    /// process); `None` on the other ranks. Collective.
    pub fn gather_to_root(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
        match &self.dist {
            None => Some(vec![mine.to_vec()]),
            Some(d) => d.comm().gather(mine),
        }
    }
}

/// Every rank's spray on rank 0, merged in key order (`None` on the others). Collective.
pub(crate) fn gather_spray(d: &Decomposition, p: &Particles) -> Option<crate::particles::Spray> {
    let mut mine = Vec::new();
    p.spray.encode_all(&mut mine);
    let parts = d.comm().gather(&mine)?;
    let sprays = parts
        .iter()
        .map(|b| {
            let mut s = crate::particles::Spray::default();
            s.decode_into(b, p.with_heat, p.with_ids);
            s
        })
        .collect();
    Some(crate::particles::Spray::merged(sprays))
}

/// Every rank's owned buckets (tile, particles) on rank 0, `None` on the others. Collective.
fn gather_particles(
    d: &Decomposition,
    local: &Topology,
    p: &Particles,
) -> Option<Vec<(crate::grid::Coord, crate::particles::Bucket)>> {
    let halo: &dyn Halo = d;
    let mut mine = Vec::new();
    for (s, b) in p.buckets.iter().enumerate() {
        if halo.owns(s) {
            for v in local.coord(s) {
                mine.extend_from_slice(&v.to_le_bytes());
            }
            let at = mine.len();
            mine.extend_from_slice(&[0; 8]);
            b.encode(p.attributes(), &mut mine);
            let n = (mine.len() - at - 8) as u64;
            mine[at..at + 8].copy_from_slice(&n.to_le_bytes());
        }
    }
    let parts = d.comm().gather(&mine)?;
    let mut out = Vec::new();
    for part in &parts {
        let mut at = 0;
        while at < part.len() {
            let v =
                |k: usize| i32::from_le_bytes(part[at + 4 * k..at + 4 * k + 4].try_into().unwrap());
            let t = [v(0), v(1), v(2)];
            let n = u64::from_le_bytes(part[at + 12..at + 20].try_into().unwrap()) as usize;
            let origin = crate::grid::tile_origin(t);
            let b = crate::particles::Bucket::decode(
                &part[at + 20..at + 20 + n],
                p.attributes(),
                origin,
            );
            out.push((t, b));
            at += 20 + n;
        }
    }
    Some(out)
}

/// Every rank's traffic so far, the balance and the ring (`owned`: this rank's owned active
/// voxels; `memory`: the bytes of its state). Collective.
pub(super) fn rank_stats(
    d: &Decomposition,
    local: &Topology,
    (owned, memory): (u64, u64),
    particles: Option<&Particles>,
    timings: &crate::sim::stats::Timings,
) -> RankStats {
    let mine = d.comm().traffic();
    let halo: &dyn Halo = d;
    let ghosts = (0..local.len()).filter(|&s| !halo.owns(s)).count() as u64;
    let mut b = Vec::with_capacity(80);
    b.extend_from_slice(&mine.bytes_sent.to_le_bytes());
    b.extend_from_slice(&mine.wait_s.to_le_bytes());
    b.extend_from_slice(&owned.to_le_bytes());
    b.extend_from_slice(&ghosts.to_le_bytes());
    b.extend_from_slice(&(d.peers() as u64).to_le_bytes());
    let (mut mine_p, mut sent) = (0u64, 0u64);
    if let Some(p) = particles {
        let owned = p.buckets.iter().enumerate().filter(|(s, _)| halo.owns(*s));
        mine_p = owned.map(|(_, b)| b.len() as u64).sum();
        sent = p.sent;
    }
    b.extend_from_slice(&mine_p.to_le_bytes());
    b.extend_from_slice(&sent.to_le_bytes());
    let (particle_ms, grid_ms) = timings.particle_and_grid_ms();
    b.extend_from_slice(&particle_ms.to_le_bytes());
    b.extend_from_slice(&grid_ms.to_le_bytes());
    b.extend_from_slice(&memory.to_le_bytes());
    let spray = particles.map_or(0, |p| p.spray.len() as u64);
    b.extend_from_slice(&spray.to_le_bytes());
    let all = d.comm().all_gather(&b);
    let word = |r: &Vec<u8>, i: usize| -> [u8; 8] { r[8 * i..8 * i + 8].try_into().unwrap() };
    RankStats {
        ranks: all.len(),
        ring: d.ring(),
        imbalance: d.imbalance(),
        rebalances: d.rebalances(),
        bytes_sent: all.iter().map(|r| u64::from_le_bytes(word(r, 0))).collect(),
        wait_s: all.iter().map(|r| f64::from_le_bytes(word(r, 1))).collect(),
        collectives: mine.calls,
        exchanges: mine.exchanges,
        peers: all.iter().map(|r| u64::from_le_bytes(word(r, 4))).collect(),
        gathered_bytes: mine.gathered_bytes,
        owned_voxels: all.iter().map(|r| u64::from_le_bytes(word(r, 2))).collect(),
        ghost_tiles: all.iter().map(|r| u64::from_le_bytes(word(r, 3))).collect(),
        owned_particles: all.iter().map(|r| u64::from_le_bytes(word(r, 5))).collect(),
        particles_sent: all.iter().map(|r| u64::from_le_bytes(word(r, 6))).collect(),
        memory_bytes: all.iter().map(|r| u64::from_le_bytes(word(r, 9))).collect(),
        owned_spray: all
            .iter()
            .map(|r| u64::from_le_bytes(word(r, 10)))
            .collect(),
        particle_weight: d.particle_weight(),
        measured_particle_weight: measured_weight(&all, word),
    }
}

/// A particle's cost over an active voxel's this step, from every rank's record (owned voxels
/// in word 2, particles in 5, particle and other phase milliseconds in 7 and 8); 0 without
/// particles or time.
fn measured_weight(all: &[Vec<u8>], word: impl Fn(&Vec<u8>, usize) -> [u8; 8]) -> f64 {
    let sum_u = |i: usize| {
        all.iter()
            .map(|r| u64::from_le_bytes(word(r, i)) as f64)
            .sum::<f64>()
    };
    let sum_f = |i: usize| {
        all.iter()
            .map(|r| f64::from_le_bytes(word(r, i)))
            .sum::<f64>()
    };
    let (voxels, particles) = (sum_u(2), sum_u(5));
    let (particle_ms, grid_ms) = (sum_f(7), sum_f(8));
    if particles == 0.0 || voxels == 0.0 || particle_ms <= 0.0 || grid_ms <= 0.0 {
        return 0.0;
    }
    (particle_ms / particles) / (grid_ms / voxels)
}

/// The ghost ring, in tiles, that holds back-traces of `reach` cells and the stencils around them.
pub(super) fn ring_for_reach(reach: f64) -> i32 {
    if !reach.is_finite() {
        return 1;
    }
    (((reach.ceil() as i64 + 3 + 7) / 8).clamp(1, 64)) as i32
}
