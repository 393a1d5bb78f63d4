//! The collapse of a liquid column (width a, height 2a) on a dry floor against Martin & Moyce's
//! measurements: J. C. Martin and W. J. Moyce, "An experimental study of the collapse of liquid
//! columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244 (1952) 312–324, their
//! n² = 2 case, in their dimensionless forms: the surge front against T = t·sqrt(2g/a), the
//! residual height against τ = t·sqrt(g/a).

use super::{interpolate, probe, CaseError, Run};
use crate::shapes::Shape;
use crate::vec3::norm;
use std::collections::BTreeMap;

/// Surge front Z = x/a against T, for a = 2.25 in (Martin & Moyce 1952, Fig. 3,
/// doi:10.1098/rsta.1952.0007), up to the front's reaching Z ≈ 4: the first five points of the
/// digitised curve that PySPH ships as `mm_data_2` ("n^2=2 and a=2.25 from Figure 3") in
/// `pysph/examples/db_exp_data.py` (github.com/pypr/pysph, BSD), checked digit for digit.
const FRONT: [(f64, f64); 5] = [
    (0.832, 1.217),
    (1.219, 1.474),
    (1.997, 2.292),
    (2.547, 2.995),
    (3.345, 4.134),
];

/// Residual column height at the back wall, H = h/(n²a), against τ = t·sqrt(g/a) (no factor n:
/// for n² = 2, T = √2·τ), for a = 2¼ in: Martin & Moyce 1952, Table 6, as tabulated in
/// TormodLandet/Ocellaris `scripts/plot_dam_break.py` ("Table 2 and 6"; that file's Table 2 fronts
/// agree with `FRONT` to the digitising error), up to the last point before `T_END`. The heights
/// step by 1/18 of the column, a quarter inch, as the front's steps are a quarter inch of a.
const HEIGHT: [(f64, f64); 10] = [
    (0.56, 0.94),
    (0.77, 0.89),
    (0.93, 0.83),
    (1.08, 0.78),
    (1.28, 0.72),
    (1.46, 0.67),
    (1.66, 0.61),
    (1.84, 0.56),
    (2.00, 0.50),
    (2.21, 0.44),
];

/// Where the comparison stops: the last measured point.
const T_END: f64 = 3.4;

pub(super) fn measure(
    run: &mut Run,
) -> Result<(&'static str, &'static str, BTreeMap<String, f64>), CaseError> {
    let sim = &run.sim;
    let origin = sim.domain.transform.origin;
    let (a, height) = column(sim)?;
    let g = sim.scene.physics.gravity;
    let g = norm(g);
    let to_t = (2.0 * g / a).sqrt();
    // The heights were tabulated against τ = T / n.
    let n = (height / a).sqrt();
    let heights: Vec<(f64, f64)> = HEIGHT.iter().map(|&(tau, h)| (n * tau, h)).collect();

    let mut front: Vec<(f64, f64)> = Vec::new();
    let mut residual: Vec<(f64, f64)> = Vec::new();
    let mut observe = |s: &crate::sim::Simulation| {
        let t = s.time * to_t;
        if let Some(x) = probe::mean_over_z(s, |k| probe::front_position(s, 0, k)) {
            front.push((t, (x - origin[0]) / a));
        }
        if let Some(y) = probe::mean_over_z(s, |k| probe::surface_height(s, 0, k)) {
            residual.push((t, (y - origin[1]) / height));
        }
    };
    observe(sim);
    run.until(T_END / to_t, &mut observe)?;

    let rel = rms_and_worst;
    let (front_rms, front_max) = rel(&front, &FRONT)
        .ok_or_else(|| CaseError::NotMeasurable("the front was never found".into()))?;
    let (height_rms, height_max) = rel(&residual, &heights)
        .ok_or_else(|| CaseError::NotMeasurable("the residual column was never found".into()))?;
    let (offset, offset_rms, offset_max) = gate_offset(&front);
    let mut m = BTreeMap::new();
    m.insert("gate_offset_T".into(), offset);
    // In the experiment's seconds: T = t·sqrt(2g/a) for a = 2¼ in.
    m.insert(
        "gate_offset_s_experiment".into(),
        offset / (2.0 * 9.81 / (2.25 * 0.0254f64)).sqrt(),
    );
    m.insert("front_rms_rel_after_offset".into(), offset_rms);
    m.insert("front_max_rel_after_offset".into(), offset_max);
    for &(t, _) in &FRONT {
        m.insert(
            format!("front_Z_at_T{t}"),
            interpolate(&front, t).unwrap_or(f64::NAN),
        );
    }
    for &(tau, _) in &HEIGHT {
        m.insert(
            format!("height_H_at_tau{tau}"),
            interpolate(&residual, n * tau).unwrap_or(f64::NAN),
        );
    }
    m.insert("front_rms_rel".into(), front_rms);
    m.insert("front_max_rel".into(), front_max);
    m.insert("height_rms_rel".into(), height_rms);
    m.insert("height_max_rel".into(), height_max);
    m.insert(
        "volume_drift".into(),
        run.sim.liquid_volume() / run.sim.initial_volume - 1.0,
    );
    Ok((
        "front_rms_rel",
        "Martin & Moyce 1952, Phil. Trans. R. Soc. A 244:312, n^2 = 2",
        m,
    ))
}

/// The liquid column's width and height (m): the scene's `box` liquid, twice as high as wide.
fn column(sim: &crate::sim::Simulation) -> Result<(f64, f64), CaseError> {
    let origin = sim.domain.transform.origin;
    let column = sim
        .scene
        .liquids
        .iter()
        .find_map(|b| match b.shape {
            Shape::Box { max, .. } => Some(max),
            _ => None,
        })
        .ok_or_else(|| {
            CaseError::NotMeasurable("the dam_collapse case needs a `box` liquid column".into())
        })?;
    let a = column[0] - origin[0];
    let height = column[1] - origin[1];
    if !(a > 0.0 && (height / a - 2.0).abs() < 0.05) {
        return Err(CaseError::NotMeasurable(format!(
            "the column must be twice as high as it is wide (n² = 2), got width {a} m, height {height} m"
        )));
    }
    Ok((a, height))
}

/// The RMS and the largest of `series`' relative errors against the measured `data` (`None`
/// where the series does not reach a measured time).
fn rms_and_worst(series: &[(f64, f64)], data: &[(f64, f64)]) -> Option<(f64, f64)> {
    let mut sq = 0.0;
    let mut worst: f64 = 0.0;
    for &(t, v) in data {
        let e = interpolate(series, t)? / v - 1.0;
        sq += e * e;
        worst = worst.max(e.abs());
    }
    Some(((sq / data.len() as f64).sqrt(), worst))
}

/// The delay (in T) that best fits the simulated front to the measured one, Z_sim(T − delay)
/// against Z(T), with the RMS and largest relative error left after it. The experiment's gate
/// took time to lift, which a simulation that starts with the column free does not have: the
/// usual reading of the early lead of every inviscid simulation. Searched from 0 to the first
/// measured time in steps of 0.001.
fn gate_offset(front: &[(f64, f64)]) -> (f64, f64, f64) {
    let fit = |delay: f64| -> Option<(f64, f64)> {
        let mut sq = 0.0;
        let mut worst: f64 = 0.0;
        for &(t, z) in &FRONT {
            let e = interpolate(front, t - delay)? / z - 1.0;
            sq += e * e;
            worst = worst.max(e.abs());
        }
        Some(((sq / FRONT.len() as f64).sqrt(), worst))
    };
    let steps = (FRONT[0].0 / 0.001) as usize;
    (0..=steps)
        .filter_map(|k| {
            let delay = k as f64 * 0.001;
            fit(delay).map(|(rms, worst)| (delay, rms, worst))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0.0, f64::NAN, f64::NAN))
}
