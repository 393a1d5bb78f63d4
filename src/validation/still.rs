//! Hydrostatic rest around obstacles: the exact answer is no motion at all, so the largest speed
//! over the run is the spurious current the discretisation makes.

use super::CaseError;
use super::Run;
use std::collections::BTreeMap;

pub(super) fn measure(
    run: &mut Run,
) -> Result<(&'static str, &'static str, BTreeMap<String, f64>), CaseError> {
    let duration = run.sim.scene.time.frames as f64 / run.sim.scene.time.fps;
    let mut final_speed = 0.0;
    let mut worst: f64 = 0.0;
    run.until(duration, |s| {
        final_speed = crate::velocity::max_speed(&s.grid.vel);
        worst = worst.max(final_speed);
    })?;
    let sim = &run.sim;
    let mut m = BTreeMap::new();
    m.insert("max_spurious_speed".into(), worst.max(run.tally.max_speed));
    m.insert("final_speed".into(), final_speed);
    m.insert(
        "volume_drift".into(),
        sim.liquid_volume() / sim.initial_volume - 1.0,
    );
    m.insert(
        "particles_at_end".into(),
        sim.particles.as_ref().map_or(0, |p| p.liquid_count()) as f64,
    );
    m.insert("all_converged".into(), run.tally.all_converged as u8 as f64);
    m.insert("duration_s".into(), duration);
    Ok((
        "max_spurious_speed",
        "hydrostatic rest: the exact velocity is zero",
        m,
    ))
}
