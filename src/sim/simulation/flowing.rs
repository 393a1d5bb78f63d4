//! The sources and drains in the step's books: which act, their tiles admitted, the stage
//! applied ([`crate::sim::flows`]) and what it moved booked for the volume controller.

use super::Instant;
use super::Simulation;
use crate::grid::Coord;
use crate::grid::Halo;
use crate::sim::flows;
use crate::sim::flows::Acting;
use crate::sim::flows::Applied;
use crate::sim::flows::FlowSite;
use crate::sim::ledger::Ledger;
use crate::sim::stages;
use crate::sim::stages::share;
use crate::sim::stats::Timings;
use crate::sources;

impl Simulation {
    /// The step's book opened (the volume it starts from) and the sources and drains applied:
    /// what they book now, with what the rate flows asked of the last step's projection, which
    /// moves the liquid in this step's advection (so the book and the controller's target move
    /// with the liquid). Returns the book and what the rate flows ask of this step's projection.
    pub(super) fn book_flows(&mut self, dt: f64, t: &mut Timings) -> (Ledger, (f64, f64)) {
        let mut book = Ledger {
            start: self.liquid_volume(),
            ..Ledger::default()
        };
        let asked = self.apply_flows(dt, t);
        let (added, taken) = std::mem::take(&mut self.carried_rates);
        self.flowed_volume += added - taken;
        if let Some((f, _)) = self.last_flows.as_mut() {
            f.added += added;
            f.removed += taken;
            f.net = self.flowed_volume;
            book.sources = f.added;
            book.drains = -f.removed;
        }
        (book, asked)
    }

    /// The tiles of the acting sources `src` join the topology where missing, before the
    /// sources fill them. Collective.
    fn admit_source_tiles(&mut self, src: &[usize], t: &mut Timings) {
        let mut extra: Vec<Coord> = src
            .iter()
            .flat_map(|&i| self.flow_tiles.0[i].iter().copied())
            .collect();
        extra.sort_unstable();
        extra.dedup();
        let now = match &self.dist {
            Some(d) => d.global_tiles(),
            None => self.grid.topology.coords(),
        };
        if extra.iter().any(|c| now.binary_search(c).is_err()) {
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
            let life = scene.particles.ballistic_lifetime;
            let p = particles.as_mut();
            let d = dist.as_mut();
            stages::update_topology(grid, p, domain, solids, &scene.solver, life, d, &extra, t);
            if let (Some(th), Some(p)) = (theta.as_mut(), particles.as_ref()) {
                *th = crate::transition::rasterize(&grid.topology, p, share(dist.as_ref()));
            }
        }
    }

    /// The sources and drains acting at the start of a step of length `dt` (`flows::act_source`,
    /// `flows::act_drain`), a source's tiles joining the topology first if missing. What they book
    /// moves the volume controller's target; returns what the rate sources and drains ask of
    /// the projection (added, taken; m³), booked once it has applied it. Collective.
    fn apply_flows(&mut self, dt: f64, t: &mut Timings) -> (f64, f64) {
        if self.scene.sources.is_empty() && self.scene.drains.is_empty() {
            return (0.0, 0.0);
        }
        let start = Instant::now();
        let time = self.time;
        let acting = |s: f64, e: f64| sources::acts(s, e, time);
        let src: Vec<usize> = (0..self.scene.sources.len())
            .filter(|&i| acting(self.scene.sources[i].start, self.scene.sources[i].end))
            .collect();
        self.admit_source_tiles(&src, t);
        // Whether each source and drain acted in the last step (its contents are then not new).
        let started = std::mem::take(&mut self.flows_started);
        let Simulation {
            scene,
            domain,
            grid,
            particles,
            dist,
            flow_tiles,
            steps,
            sources_ahead,
            ..
        } = self;
        let halo: &dyn Halo = share(dist.as_ref());
        let site = FlowSite { domain, halo, dt };
        let acts = Acting {
            sources: &src,
            started: &started,
            steps: *steps,
            time,
        };
        let Applied {
            mut stats,
            divergence,
            rates,
        } = flows::apply(
            &site,
            grid,
            particles.as_mut(),
            scene,
            flow_tiles,
            &acts,
            sources_ahead,
        );
        self.flowed_volume += stats.added - stats.removed;
        stats.net = self.flowed_volume;
        self.last_flows = Some((stats, divergence));
        let sc = &self.scene;
        self.flows_started = (
            sc.sources.iter().map(|s| acting(s.start, s.end)).collect(),
            sc.drains.iter().map(|d| acting(d.start, d.end)).collect(),
        );
        t.add("flows", start.elapsed().as_secs_f64() * 1e3);
        rates
    }
}
