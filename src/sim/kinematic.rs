//! Prescribed velocity fields, for measuring surface tracking alone: the liquid is carried by a
//! known flow, so its shape after a full cycle can be compared with the start.

use super::params::{Flow, KinematicParams};
use crate::grid::Domain;
use crate::grid::{Field, Topology};
use crate::vec3::norm;
use std::f64::consts::PI;

/// Velocity (m/s) of the prescribed flow at world point `p` and time `t`.
pub fn velocity(k: &KinematicParams, domain: &Domain, p: [f64; 3], t: f64) -> [f64; 3] {
    match k.flow {
        Flow::Dynamic => [0.0; 3],
        Flow::Translation => k.velocity,
        Flow::Rotation => {
            let c = k.center.unwrap_or_else(|| {
                let o = domain.transform.origin;
                let s = domain.size();
                [o[0] + 0.5 * s[0], o[1] + 0.5 * s[1], o[2] + 0.5 * s[2]]
            });
            let n = k.axis;
            let len = norm(n);
            let w = 2.0 * PI / k.period;
            let a = [n[0] / len * w, n[1] / len * w, n[2] / len * w];
            let r = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            [
                a[1] * r[2] - a[2] * r[1],
                a[2] * r[0] - a[0] * r[2],
                a[0] * r[1] - a[1] * r[0],
            ]
        }
        Flow::Enright => {
            let o = domain.transform.origin;
            let (x, y, z) = (p[0] - o[0], p[1] - o[1], p[2] - o[2]);
            let c = (PI * t / k.period).cos();
            let s2 = |v: f64| (PI * v).sin().powi(2);
            let s = |v: f64| (2.0 * PI * v).sin();
            [
                2.0 * s2(x) * s(y) * s(z) * c,
                -s(x) * s2(y) * s(z) * c,
                -s(x) * s(y) * s2(z) * c,
            ]
        }
    }
}

/// Sets every face of the active tiles to the prescribed flow at time `t`.
pub fn fill_faces(
    k: &KinematicParams,
    domain: &Domain,
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
    t: f64,
) {
    crate::velocity::fill_faces(domain, topology, vel, |p, a| {
        velocity(k, domain, p, t)[a] as f32
    });
}
