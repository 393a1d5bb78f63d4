//! How long the next step is: the CFL rule with its look-ahead, the floor that keeps one fast
//! jet from setting every step, and the frame boundary.

use super::Simulation;
use crate::grid::Domain;
use crate::grid::Halo;
use crate::sim::params::LookAhead;
use crate::sim::state::FluidGrid;
use crate::sim::stats::StepRule;
use crate::sources;
use crate::vec3::norm;
use crate::velocity;

/// How far a step carries its liquid, against the CFL number (further where the floor on the
/// step held): the largest liquid cell speed, and how many of the liquid cells are faster than
/// the CFL number allows.
pub(super) struct Travel {
    /// Cells travelled per m/s over the step.
    pub(super) cells_per_speed: f64,
    /// The largest liquid cell speed (m/s).
    pub(super) fastest: f64,
    /// Liquid cells over the CFL number, and all of them.
    pub(super) over: (u64, u64),
}

impl Travel {
    pub(super) fn census(
        grid: &FluidGrid,
        domain: &Domain,
        cfl: f64,
        dt: f64,
        halo: &dyn Halo,
    ) -> Travel {
        let cells_per_speed = dt / domain.h();
        let limit = cfl / cells_per_speed;
        let (fastest, over, liquid) =
            velocity::liquid_speed_census(&grid.topology, &grid.phi, &grid.vel, limit, halo);
        Travel {
            cells_per_speed,
            fastest,
            over: (over, liquid),
        }
    }

    pub(super) fn over_fraction(&self) -> f64 {
        match self.over {
            (_, 0) => 0.0,
            (n, all) => n as f64 / all as f64,
        }
    }
}

impl Simulation {
    /// The next time step: the CFL limit (looking ahead to gravity as `time.look_ahead` says),
    /// capped by `time.max_dt`, and shaped so the frame ends exactly on its time.
    pub fn choose_dt(&self) -> f64 {
        self.shape_dt(self.stable_dt().0)
    }

    /// The longest step the rules allow (the CFL limit with `time.look_ahead`, capped by
    /// `time.max_dt`), and which rule set it. NaN when the velocity is not finite.
    pub(super) fn stable_dt(&self) -> (f64, String, StepRule) {
        let h = self.domain.h();
        let g = if self.is_kinematic() {
            0.0
        } else {
            norm(self.scene.physics.gravity)
        };
        // A source acting now sets its velocity in its shape at the start of the step. The
        // grid's speed stays NaN if it is (f64::max would drop it).
        let fastest_source = self
            .scene
            .sources
            .iter()
            .filter(|s| sources::acts(s.start, s.end, self.time))
            .map(|s| norm(s.velocity))
            .fold(0.0, f64::max);
        let grid_speed = velocity::max_speed_on(&self.grid.vel, self.halo());
        let speed = if grid_speed.is_nan() {
            grid_speed
        } else {
            grid_speed.max(fastest_source)
        };
        let cfl = self.scene.solver.cfl;
        let mut cap = self.scene.time.max_dt;
        let mut capped_by = "`time.max_dt`".to_string();
        let mut cap_rule = StepRule::MaxDt;
        // A moving obstacle passes at most one cell per step, so a thin wall never steps over
        // liquid (and the level set extended into what it uncovers stays within reach).
        if self.solids.any_moving() {
            let look = cap.min(1.0 / self.scene.time.fps);
            let fastest = (0..4)
                .map(|i| {
                    let a = self.time + look * i as f64 / 4.0;
                    self.solids.max_speed(a, a + look / 4.0, &self.domain)
                })
                .fold(0.0, f64::max);
            if fastest > 0.0 && h / fastest < cap {
                cap = h / fastest;
                capped_by = format!("a moving obstacle at {fastest:.3e} m/s (one cell per step)");
                cap_rule = StepRule::Obstacle;
            }
        }
        let dt = match self.scene.time.look_ahead {
            LookAhead::Bridson => cfl * h / (speed + (5.0 * h * g).sqrt()),
            LookAhead::Gravity => cfl_step(cfl * h, speed, g),
        };
        let floor = self.step_floor();
        if speed.is_finite() && dt < floor && floor < cap {
            (
                floor,
                format!(
                    "the floor `time.max_substeps` = {} (CFL {cfl} at {speed:.3e} m/s asked for {dt:.3e} s)",
                    self.scene.time.max_substeps
                ),
                StepRule::Floor,
            )
        } else if dt < cap && dt >= floor {
            (
                dt,
                format!(
                    "CFL {cfl} at {speed:.3e} m/s (with {:?} look-ahead) in {h:.3e} m cells",
                    self.scene.time.look_ahead
                ),
                StepRule::Cfl,
            )
        } else if speed.is_finite() {
            (cap, capped_by, cap_rule)
        } else {
            (f64::NAN, "the velocity is not finite".into(), StepRule::Cfl)
        }
    }

    /// The shortest step the CFL rule may ask for: a frame over `time.max_substeps` (0 when
    /// there is no floor).
    pub(super) fn step_floor(&self) -> f64 {
        match self.scene.time.max_substeps {
            0 => 0.0,
            n => 1.0 / (self.scene.time.fps * n as f64),
        }
    }

    /// `dt` shortened so that the frame ends exactly on its time.
    pub(super) fn shape_dt(&self, dt: f64) -> f64 {
        let left = self.frame_end_time() - self.time;
        if left <= dt * (1.0 + 1e-9) {
            left.max(0.0)
        } else if left < 2.0 * dt {
            0.5 * left
        } else {
            dt
        }
    }
}

/// [`LookAhead::Gravity`]'s step: the longest over which the fastest liquid, accelerated by
/// gravity `g` for the whole step, travels at most `reach` (the CFL number's cells), the
/// positive root of (speed + g·dt)·dt = reach. From rest it is √(reach/g), the step in which
/// gravity alone reaches the CFL number (Bridson's look-ahead gives the same at CFL 5); at speed
/// the margin shrinks to what gravity adds within the step. Infinite when nothing moves or
/// accelerates, NaN when the speed is not finite.
fn cfl_step(reach: f64, speed: f64, g: f64) -> f64 {
    if !speed.is_finite() {
        return f64::NAN;
    }
    // 2r / (u + √(u² + 4gr)): the root without cancellation when g·r ≪ u².
    2.0 * reach / (speed + (speed * speed + 4.0 * g * reach).sqrt())
}

#[cfg(test)]
mod tests {
    use super::cfl_step;

    #[test]
    fn the_cfl_step_travels_the_cfl_number_with_gravity_over_the_step() {
        let (reach, g) = (5.0 / 128.0, 9.81);
        // From rest, gravity alone covers the reach: g·dt² = reach.
        let rest = cfl_step(reach, 0.0, g);
        assert!((rest - (reach / g).sqrt()).abs() < 1e-12 * rest);
        // Bridson's look-ahead gives the same step from rest at CFL 5.
        let h = 1.0 / 128.0;
        assert!((rest - 5.0 * h / (5.0 * h * g).sqrt()).abs() < 1e-12);
        for u in [0.1, 1.0, 3.0, 30.0, 3e4] {
            let dt = cfl_step(reach, u, g);
            let travel = (u + g * dt) * dt;
            assert!((travel - reach).abs() < 1e-9 * reach, "{u}: {travel}");
            // Closer to the CFL number than the look-ahead √(5hg), and never past it.
            assert!(
                u * dt <= reach && dt > 5.0 * h / (u + (5.0 * h * g).sqrt()),
                "{u}"
            );
        }
        // Without gravity the plain CFL limit; nothing moving: no limit; non-finite: no step.
        assert!((cfl_step(reach, 2.0, 0.0) - reach / 2.0).abs() < 1e-15);
        assert_eq!(cfl_step(reach, 0.0, 0.0), f64::INFINITY);
        assert!(cfl_step(reach, f64::NAN, g).is_nan());
        assert!(cfl_step(reach, f64::INFINITY, g).is_nan());
    }
}
