//! The first sloshing mode of a closed tank against linear theory: ω² = g k tanh(k d) for a
//! surface `d + a cos(k x)` (Lamb, Hydrodynamics, §227). The period is read from the zero
//! crossings of the water line at the −x wall, where the mode has its antinode.

use super::{probe, CaseError, Run};
use crate::shapes::Shape;
use crate::vec3::norm;
use std::collections::BTreeMap;

pub(super) fn measure(
    run: &mut Run,
) -> Result<(&'static str, &'static str, BTreeMap<String, f64>), CaseError> {
    let sim = &run.sim;
    let (point, amplitude, wavelength) = wave(sim)?;
    let g = sim.scene.physics.gravity;
    let g = norm(g);
    let floor = sim.domain.transform.origin[1];
    let depth = point[1] - floor;
    let k = 2.0 * std::f64::consts::PI / wavelength;
    let omega = (g * k * (k * depth).tanh()).sqrt();
    let period = 2.0 * std::f64::consts::PI / omega;

    // Water line at the first column of cells, against the mean water line of the whole tank (the
    // mode averages to zero over it), so that a method's volume drift does not read as a wave.
    let mut series: Vec<(f64, f64)> = Vec::new();
    let mut levels: Vec<f64> = Vec::new();
    let mut wall = |s: &crate::sim::Simulation| {
        let at = |i: i32| probe::mean_over_z(s, |kz| probe::surface_height(s, i, kz));
        let nx = s.domain.cells[0];
        let all: Vec<f64> = (0..nx).filter_map(at).collect();
        if all.len() as i32 == nx {
            let level = all.iter().sum::<f64>() / nx as f64;
            series.push((s.time, all[0] - level));
            levels.push(level);
        }
    };
    wall(sim);
    run.until(2.4 * period, &mut wall)?;
    let level_rise = match (levels.first(), levels.last()) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };

    let crossings = zero_crossings(&series);
    if crossings.len() < 3 {
        return Err(CaseError::NotMeasurable(format!(
            "the water line crossed its mean level {} times in {:.2} s (expected 4): the wave did not oscillate",
            crossings.len(),
            run.sim.time
        )));
    }
    let n = crossings.len();
    let measured = 2.0 * (crossings[n - 1] - crossings[0]) / (n - 1) as f64;
    // The largest excursion over the last half period against the initial crest at the wall: below
    // 1 is damping; a few per cent above 1 is the second-order crest of a standing wave (ka/2).
    let t_end = run.sim.time;
    let late = series
        .iter()
        .filter(|e| e.0 >= t_end - 0.5 * period)
        .map(|e| e.1.abs())
        .fold(0.0, f64::max);
    let initial = series.first().map(|e| e.1.abs()).unwrap_or(amplitude);
    let mut m = BTreeMap::new();
    m.insert("period_theory_s".into(), period);
    m.insert("period_measured_s".into(), measured);
    m.insert("period_error".into(), (measured / period - 1.0).abs());
    m.insert("period_signed_error".into(), measured / period - 1.0);
    m.insert("zero_crossings".into(), n as f64);
    m.insert("late_crest_ratio".into(), late / initial.max(1e-12));
    m.insert(
        "volume_drift".into(),
        run.sim.liquid_volume() / run.sim.initial_volume - 1.0,
    );
    m.insert("mean_level_rise_m".into(), level_rise);
    m.insert("max_speed".into(), run.tally.max_speed);
    Ok((
        "period_error",
        "linear theory: omega^2 = g k tanh(k d) (Lamb 1932, Hydrodynamics, art. 227)",
        m,
    ))
}

/// The scene's standing wave: a crest's point, its amplitude and its wavelength (m).
fn wave(sim: &crate::sim::Simulation) -> Result<([f64; 3], f64, f64), CaseError> {
    sim.scene
        .liquids
        .iter()
        .find_map(|b| match b.shape {
            Shape::Wave {
                point,
                amplitude,
                wavelength,
            } => Some((point, amplitude, wavelength)),
            _ => None,
        })
        .ok_or_else(|| CaseError::NotMeasurable("the sloshing case needs a `wave` liquid".into()))
}

/// The times a series crosses zero, interpolated linearly between its samples.
fn zero_crossings(series: &[(f64, f64)]) -> Vec<f64> {
    let mut crossings = Vec::new();
    for w in series.windows(2) {
        let ((t0, e0), (t1, e1)) = (w[0], w[1]);
        if (e0 > 0.0) != (e1 > 0.0) && e1 != e0 {
            crossings.push(t0 + (t1 - t0) * e0 / (e0 - e1));
        }
    }
    crossings
}
