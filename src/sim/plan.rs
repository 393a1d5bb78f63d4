//! What each method runs, decided once from the scene: the one place that reads the method. The
//! step asks the plan which stages exist; no stage looks at the method itself.

use super::params::Method;

/// Where a particle method keeps its particles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParticleRegion {
    /// All of the liquid (`flip`, the full-domain reference).
    Everywhere,
    /// A band of `particles.band` cells under the surface (`nbflip`, Ferstl et al. 2016).
    Band,
    /// Where the transition function θ says the flow is dynamic, within the band (`exnb`).
    Hot,
}

/// The stages and data a method runs with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MethodPlan {
    /// The method.
    pub method: Method,
    /// Particles and where they live; `None` for the level set.
    pub particles: Option<ParticleRegion>,
}

impl MethodPlan {
    /// The plan of `method`.
    pub fn new(method: Method) -> MethodPlan {
        let particles = match method {
            Method::Levelset => None,
            Method::Nbflip => Some(ParticleRegion::Band),
            Method::Exnb => Some(ParticleRegion::Hot),
            Method::Flip => Some(ParticleRegion::Everywhere),
        };
        MethodPlan { method, particles }
    }

    /// Whether the method carries particles.
    pub fn has_particles(&self) -> bool {
        self.particles.is_some()
    }

    /// Whether the method runs EXNB-FLIP's transition function (grid heat, particle heat, θ and
    /// the θ-blend of the particle and grid surfaces), and snaps its seeds onto the particle layer.
    pub fn has_transition(&self) -> bool {
        self.particles == Some(ParticleRegion::Hot)
    }

    /// The particle band the level-set band must cover, in cells (0 without particles).
    pub fn particle_band(&self, band: u32) -> u32 {
        if self.has_particles() {
            band
        } else {
            0
        }
    }

    /// How deep under the surface particles are seeded, in metres: the band, or everywhere.
    pub fn seed_depth(&self, band: u32, h: f32) -> f32 {
        match self.particles {
            Some(ParticleRegion::Everywhere) => f32::INFINITY,
            _ => band as f32 * h,
        }
    }

    /// Whether the particle region can end inside the liquid, away from the surface (EXNB-FLIP's
    /// cold regions), where a surface calibration without margin would round it away.
    pub fn region_ends_inside_liquid(&self) -> bool {
        self.has_transition()
    }
}
