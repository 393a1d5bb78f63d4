//! How an obstacle moves: rigid keyframes (a translation and a rotation about a pivot, linear or
//! Catmull-Rom between keys) or a sequence of level sets, one per frame, blended linearly in
//! time. A motion is a function of time alone, so the solid at any moment is evaluated afresh:
//! a resumed run, or a rank that takes over a tile, needs nothing stored.

use crate::shapes::{SampledSdf, Shape};
use crate::vec3::{add, norm, sub};
use std::sync::Arc;

type Vec3 = [f64; 3];

/// One keyframe: where the shape is at `time`.
#[derive(Clone, Debug, PartialEq)]
pub struct Key {
    /// Seconds.
    pub time: f64,
    /// Offset from where the shape is written (m).
    pub translate: Vec3,
    /// Euler angles about x, then y, then z (degrees), turning about the pivot.
    pub rotate: Vec3,
}

/// How keyframes blend between keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// Straight lines: constant speed from key to key.
    Linear,
    /// Catmull-Rom (tangents from the neighbouring keys; one-sided at the ends): smooth speed.
    CatmullRom,
}

/// A rigid motion given by keys in time order; before the first key and after the last the
/// shape holds still.
#[derive(Clone, Debug, PartialEq)]
pub struct Keyframes {
    /// The keys, in increasing time.
    pub keys: Vec<Key>,
    /// Between keys.
    pub interpolation: Interpolation,
    /// The point (in the shape's own frame) rotations turn about.
    pub pivot: Vec3,
}

/// A level set per frame: frame k is the solid at time k·`interval`; before the first and
/// after the last the solid holds still.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// The frames.
    pub frames: Vec<Arc<SampledSdf>>,
    /// Seconds between frames.
    pub interval: f64,
    /// Per interval between frames, the fastest the surface moves along its normal (m/s).
    pub speeds: Vec<f64>,
}

/// What moves an obstacle.
#[derive(Clone, Debug, PartialEq)]
pub enum Motion {
    /// A rigid body on keyframes.
    Keys(Keyframes),
    /// A deforming solid read frame by frame.
    Sequence(Sequence),
}

/// A rigid placement: a point x of the shape's frame sits at R·(x − pivot) + pivot + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    r: [[f64; 3]; 3],
    pivot: Vec3,
    t: Vec3,
}

impl Pose {
    /// Where the shape's point `x` is.
    pub fn apply(&self, x: Vec3) -> Vec3 {
        let d = sub(x, self.pivot);
        let r = &self.r;
        let rd: Vec3 = std::array::from_fn(|i| r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2]);
        add(add(rd, self.pivot), self.t)
    }

    /// The shape's point that sits at world `p`.
    pub fn invert(&self, p: Vec3) -> Vec3 {
        let d = sub(sub(p, self.pivot), self.t);
        let r = &self.r;
        let rd: Vec3 = std::array::from_fn(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2]);
        add(rd, self.pivot)
    }
}

/// R = Rz·Ry·Rx for Euler angles in degrees (x applied first, as Blender's XYZ order).
fn rotation(deg: Vec3) -> [[f64; 3]; 3] {
    let [a, b, c] = deg.map(f64::to_radians);
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    let (sc, cc) = c.sin_cos();
    [
        [cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa],
        [sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa],
        [-sb, cb * sa, cb * ca],
    ]
}

impl Keyframes {
    /// The pose at `time`.
    pub fn pose(&self, time: f64) -> Pose {
        let (t, rot) = self.channels(time);
        Pose {
            r: rotation(rot),
            pivot: self.pivot,
            t,
        }
    }

    /// Translation and Euler angles at `time`.
    fn channels(&self, time: f64) -> (Vec3, Vec3) {
        let k = &self.keys;
        let (first, last) = (&k[0], &k[k.len() - 1]);
        if k.len() == 1 || time <= first.time {
            return (first.translate, first.rotate);
        }
        if time >= last.time {
            return (last.translate, last.rotate);
        }
        let i = k.partition_point(|x| x.time <= time) - 1;
        let (a, b) = (&k[i], &k[i + 1]);
        let span = b.time - a.time;
        let s = (time - a.time) / span;
        match self.interpolation {
            Interpolation::Linear => (
                std::array::from_fn(|j| a.translate[j] + s * (b.translate[j] - a.translate[j])),
                std::array::from_fn(|j| a.rotate[j] + s * (b.rotate[j] - a.rotate[j])),
            ),
            Interpolation::CatmullRom => {
                let tangent = |j: usize, value: fn(&Key) -> Vec3| -> Vec3 {
                    let (lo, hi) = (j.saturating_sub(1), (j + 1).min(k.len() - 1));
                    let dt = k[hi].time - k[lo].time;
                    std::array::from_fn(|c| (value(&k[hi])[c] - value(&k[lo])[c]) / dt)
                };
                let hermite = |value: fn(&Key) -> Vec3| -> Vec3 {
                    let (m0, m1) = (tangent(i, value), tangent(i + 1, value));
                    let (p0, p1) = (value(a), value(b));
                    let (s2, s3) = (s * s, s * s * s);
                    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
                    let h10 = s3 - 2.0 * s2 + s;
                    let h01 = -2.0 * s3 + 3.0 * s2;
                    let h11 = s3 - s2;
                    std::array::from_fn(|c| {
                        h00 * p0[c] + h10 * span * m0[c] + h01 * p1[c] + h11 * span * m1[c]
                    })
                };
                (hermite(|k| k.translate), hermite(|k| k.rotate))
            }
        }
    }
}

impl Sequence {
    /// The frames bracketing `time` and the blend between them.
    fn bracket(&self, time: f64) -> (usize, usize, f64) {
        let last = self.frames.len() - 1;
        let x = (time / self.interval).max(0.0);
        let i = (x.floor() as usize).min(last);
        if i == last {
            (last, last, 0.0)
        } else {
            (i, i + 1, x - i as f64)
        }
    }

    /// A box holding the surface of every frame that `[t0, t1]` reaches.
    fn bounds(&self, t0: f64, t1: f64) -> (Vec3, Vec3) {
        let (i, _, _) = self.bracket(t0);
        let (_, j, _) = self.bracket(t1);
        let mut b = self.frames[i].bounds();
        for f in &self.frames[i..=j] {
            b = union(b, f.bounds());
        }
        b
    }
}

fn union(a: (Vec3, Vec3), b: (Vec3, Vec3)) -> (Vec3, Vec3) {
    (
        std::array::from_fn(|i| a.0[i].min(b.0[i])),
        std::array::from_fn(|i| a.1[i].max(b.1[i])),
    )
}

/// The eight corners of a box.
fn corners(b: (Vec3, Vec3)) -> [Vec3; 8] {
    std::array::from_fn(|k| {
        std::array::from_fn(|a| if (k >> a) & 1 == 1 { b.1[a] } else { b.0[a] })
    })
}

/// The fastest normal speed of a surface moving from level set `a` to `b` over `dt`, over
/// `b`'s band voxels within two voxels of its surface.
pub fn normal_speed(a: &SampledSdf, b: &SampledSdf, dt: f64) -> f64 {
    let near = 2.0 * b.voxel_size();
    b.band_points()
        .filter(|&(_, v)| (v as f64).abs() <= near)
        .map(|(p, v)| (v as f64 - a.sdf(p)).abs().min(near) / dt)
        .fold(0.0, f64::max)
}

/// Where a moving shape is at one moment: evaluated once, then read at many points.
#[derive(Clone, Copy, Debug)]
pub enum Placement {
    /// A rigid body's pose.
    Rigid(Pose),
    /// A sequence's bracketing frames and the blend between them.
    Blend(usize, usize, f64),
}

impl Motion {
    /// The placement at `time`.
    pub fn place(&self, time: f64) -> Placement {
        match self {
            Motion::Keys(k) => Placement::Rigid(k.pose(time)),
            Motion::Sequence(s) => {
                let (i, j, f) = s.bracket(time);
                Placement::Blend(i, j, f)
            }
        }
    }

    /// The moving shape's own signed distance at world `p`, placed at `at` (`shape` is where
    /// keyframes start from; a sequence has its own frames).
    pub fn sdf_placed(&self, shape: &Shape, at: &Placement, p: Vec3) -> f64 {
        match (self, at) {
            (_, Placement::Rigid(pose)) => shape.sdf(pose.invert(p)),
            (Motion::Sequence(s), &Placement::Blend(i, j, f)) => {
                let a = s.frames[i].sdf(p);
                if f == 0.0 {
                    a
                } else {
                    a + f * (s.frames[j].sdf(p) - a)
                }
            }
            (Motion::Keys(_), Placement::Blend(..)) => unreachable!("keyframes place rigidly"),
        }
    }

    /// The velocity of the solid at world `p` over a step of `dt` from placement `a` to `b`:
    /// for keyframes, the path of the body point at `p` at the step's end (so the faces sweep
    /// exactly the body's volume over the step); for a sequence, the surface's normal speed
    /// along the level set's gradient (its tangential motion is unknown, and free-slip walls
    /// ignore it).
    pub fn velocity_placed(
        &self,
        shape: &Shape,
        (a, b): (&Placement, &Placement),
        p: Vec3,
        dt: f64,
    ) -> Vec3 {
        if dt <= 0.0 {
            return [0.0; 3];
        }
        match (a, b) {
            (Placement::Rigid(p0), Placement::Rigid(p1)) => {
                let before = p0.apply(p1.invert(p));
                std::array::from_fn(|i| (p[i] - before[i]) / dt)
            }
            _ => {
                let Motion::Sequence(s) = self else {
                    unreachable!("keyframes place rigidly")
                };
                let at = |q: Vec3, pl: &Placement| self.sdf_placed(shape, pl, q);
                let change = at(p, b) - at(p, a);
                if change == 0.0 {
                    return [0.0; 3];
                }
                let e = 0.5 * s.frames[0].voxel_size();
                let g: Vec3 = std::array::from_fn(|i| {
                    let (mut hi, mut lo) = (p, p);
                    hi[i] += e;
                    lo[i] -= e;
                    (at(hi, b) - at(lo, b)) / (2.0 * e)
                });
                let g2 = g.iter().map(|x| x * x).sum::<f64>().max(0.25);
                std::array::from_fn(|i| -change / dt * g[i] / g2)
            }
        }
    }

    /// The velocity of the solid at world `p` over the step from `t0` to `t1` (see
    /// [`Motion::velocity_placed`]).
    pub fn velocity(&self, shape: &Shape, p: Vec3, t0: f64, t1: f64) -> Vec3 {
        let (a, b) = (self.place(t0), self.place(t1));
        self.velocity_placed(shape, (&a, &b), p, t1 - t0)
    }

    /// The fastest the solid's surface moves between `t0` and `t1` (m/s); `domain` bounds an
    /// unbounded shape.
    pub fn max_speed(&self, shape: &Shape, t0: f64, t1: f64, domain: (Vec3, Vec3)) -> f64 {
        match self {
            Motion::Keys(k) => {
                // The velocity over a step is affine in the point, so its largest magnitude
                // over a box is at a corner.
                let pose = k.pose(t1);
                let b = shape.bounds().unwrap_or(domain);
                corners(b)
                    .iter()
                    .map(|&c| norm(self.velocity(shape, pose.apply(c), t0, t1)))
                    .fold(0.0, f64::max)
            }
            Motion::Sequence(s) => {
                let (i, _, _) = s.bracket(t0);
                let (_, j, _) = s.bracket(t1);
                s.speeds
                    .get(i..j.min(s.speeds.len()))
                    .map_or(0.0, |v| v.iter().copied().fold(0.0, f64::max))
            }
        }
    }

    /// A world box holding the solid's surface at `t0` and at `t1`, or `None` where the shape
    /// is unbounded.
    pub fn swept_bounds(&self, shape: &Shape, t0: f64, t1: f64) -> Option<(Vec3, Vec3)> {
        match self {
            Motion::Keys(k) => {
                let b = shape.bounds()?;
                let (p0, p1) = (k.pose(t0), k.pose(t1));
                let pts = corners(b)
                    .into_iter()
                    .flat_map(|c| [p0.apply(c), p1.apply(c)]);
                let mut out = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
                for q in pts {
                    out = union(out, (q, q));
                }
                Some(out)
            }
            Motion::Sequence(s) => Some(s.bounds(t0, t1)),
        }
    }

    /// Whether the motion changes anything between `t0` and `t1`.
    pub fn moves_between(&self, t0: f64, t1: f64) -> bool {
        let (start, end) = match self {
            Motion::Keys(k) => (k.keys[0].time, k.keys[k.keys.len() - 1].time),
            Motion::Sequence(s) => (0.0, (s.frames.len() - 1) as f64 * s.interval),
        };
        t1 > start && t0 < end
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(interpolation: Interpolation, k: &[(f64, Vec3, Vec3)]) -> Keyframes {
        Keyframes {
            keys: k
                .iter()
                .map(|&(time, translate, rotate)| Key {
                    time,
                    translate,
                    rotate,
                })
                .collect(),
            interpolation,
            pivot: [1.0, 0.0, 0.0],
        }
    }

    #[test]
    fn linear_keys_hold_outside_and_blend_between() {
        let k = keys(
            Interpolation::Linear,
            &[(1.0, [0.0; 3], [0.0; 3]), (3.0, [2.0, 0.0, 0.0], [0.0; 3])],
        );
        assert_eq!(k.pose(0.0).apply([0.0; 3]), [0.0; 3]);
        assert_eq!(k.pose(5.0).apply([0.0; 3]), [2.0, 0.0, 0.0]);
        let mid = k.pose(2.5).apply([0.0; 3]);
        assert!((mid[0] - 1.5).abs() < 1e-12, "{mid:?}");
    }

    #[test]
    fn rotation_turns_about_the_pivot_and_inverts() {
        let k = keys(
            Interpolation::Linear,
            &[(0.0, [0.0; 3], [0.0, 0.0, 90.0]), (1.0, [0.0; 3], [0.0; 3])],
        );
        let p = k.pose(0.0);
        // (2,0,0) is 1 m from the pivot (1,0,0) along x: 90° about z takes it to (1,1,0).
        let q = p.apply([2.0, 0.0, 0.0]);
        assert!(
            (q[0] - 1.0).abs() < 1e-12 && (q[1] - 1.0).abs() < 1e-12,
            "{q:?}"
        );
        let back = p.invert(q);
        assert!((back[0] - 2.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        // The pivot stays put.
        let c = p.apply([1.0, 0.0, 0.0]);
        assert!((c[0] - 1.0).abs() < 1e-12 && c[1].abs() < 1e-12);
    }

    #[test]
    fn catmull_rom_passes_through_keys_and_is_smooth_at_them() {
        let k = keys(
            Interpolation::CatmullRom,
            &[
                (0.0, [0.0; 3], [0.0; 3]),
                (1.0, [1.0, 0.0, 0.0], [0.0; 3]),
                (2.0, [4.0, 0.0, 0.0], [0.0; 3]),
                (3.0, [9.0, 0.0, 0.0], [0.0; 3]),
            ],
        );
        let x = |t: f64| k.pose(t).apply([0.0; 3])[0];
        for (t, v) in [(0.0, 0.0), (1.0, 1.0), (2.0, 4.0), (3.0, 9.0)] {
            assert!((x(t) - v).abs() < 1e-12, "x({t}) = {}", x(t));
        }
        // At key 1 the slope from both sides is the central difference (4 − 0) / 2 = 2.
        let e = 1e-6;
        let left = (x(1.0) - x(1.0 - e)) / e;
        let right = (x(1.0 + e) - x(1.0)) / e;
        assert!((left - 2.0).abs() < 1e-4 && (right - 2.0).abs() < 1e-4);
    }

    #[test]
    fn step_velocity_is_the_path_of_the_body_point() {
        let shape = Shape::Box {
            min: [0.0; 3],
            max: [2.0, 1.0, 1.0],
        };
        let m = Motion::Keys(keys(
            Interpolation::Linear,
            &[
                (0.0, [0.0; 3], [0.0; 3]),
                (1.0, [0.5, 0.0, 0.0], [0.0, 0.0, 90.0]),
            ],
        ));
        // Pure translation part: 0.5 m/s; the rotation about the pivot (1,0,0) moves a point
        // 1 m from it by a chord of √2 per second at the full turn.
        let v = m.velocity(&shape, [1.5, 0.0, 0.0], 0.0, 1.0);
        let Motion::Keys(k) = &m else { unreachable!() };
        let x = k.pose(1.0).invert([1.5, 0.0, 0.0]);
        let before = k.pose(0.0).apply(x);
        assert!((v[0] - (1.5 - before[0])).abs() < 1e-12);
        assert!(m.max_speed(&shape, 0.0, 1.0, ([0.0; 3], [1.0; 3])) >= norm(v));
        let (lo, hi) = m.swept_bounds(&shape, 0.0, 1.0).unwrap();
        assert!(lo[0] <= 0.0 && hi[0] >= 2.0 && lo[1] < 0.0);
        assert!(m.moves_between(0.5, 0.6) && !m.moves_between(1.0, 2.0));
    }
}
