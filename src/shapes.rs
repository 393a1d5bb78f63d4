//! Signed-distance primitives shared by initial liquid and obstacles (negative inside, metres).

/// A 3-vector in world space (metres).
pub type Vec3 = [f64; 3];

/// A primitive with an exact (or, for the capped cylinder, exact up to rounding) signed distance.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// Axis-aligned box between two corners.
    Box {
        /// Lowest corner.
        min: Vec3,
        /// Highest corner.
        max: Vec3,
    },
    /// Ball.
    Sphere {
        /// Centre.
        center: Vec3,
        /// Radius.
        radius: f64,
    },
    /// Solid cylinder with flat caps, axis from `from` to `to`.
    Cylinder {
        /// Centre of one cap.
        from: Vec3,
        /// Centre of the other cap.
        to: Vec3,
        /// Radius.
        radius: f64,
    },
    /// Segment swept by a ball.
    Capsule {
        /// One end of the axis.
        from: Vec3,
        /// The other end of the axis.
        to: Vec3,
        /// Radius.
        radius: f64,
    },
    /// Half-space below a plane; `normal` points out of the solid side.
    Plane {
        /// A point on the plane.
        point: Vec3,
        /// Unit normal (normalised on construction).
        normal: Vec3,
    },
}

#[inline]
fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

impl Shape {
    /// Signed distance from `p` to the surface: negative inside.
    pub fn sdf(&self, p: Vec3) -> f64 {
        match *self {
            Shape::Box { min, max } => {
                let mut outside = 0.0;
                let mut inside = f64::NEG_INFINITY;
                for a in 0..3 {
                    let c = 0.5 * (min[a] + max[a]);
                    let q = (p[a] - c).abs() - 0.5 * (max[a] - min[a]);
                    outside += q.max(0.0).powi(2);
                    inside = inside.max(q);
                }
                outside.sqrt() + inside.min(0.0)
            }
            Shape::Sphere { center, radius } => norm(sub(p, center)) - radius,
            Shape::Cylinder { from, to, radius } => {
                let ba = sub(to, from);
                let pa = sub(p, from);
                let len = norm(ba);
                let axis = [ba[0] / len, ba[1] / len, ba[2] / len];
                let t = dot(pa, axis);
                let radial = norm(sub(pa, [axis[0] * t, axis[1] * t, axis[2] * t])) - radius;
                let along = (t - 0.5 * len).abs() - 0.5 * len;
                let outside = (radial.max(0.0).powi(2) + along.max(0.0).powi(2)).sqrt();
                outside + radial.max(along).min(0.0)
            }
            Shape::Capsule { from, to, radius } => {
                let ba = sub(to, from);
                let pa = sub(p, from);
                let t = (dot(pa, ba) / dot(ba, ba).max(f64::MIN_POSITIVE)).clamp(0.0, 1.0);
                norm(sub(pa, [ba[0] * t, ba[1] * t, ba[2] * t])) - radius
            }
            Shape::Plane { point, normal } => dot(sub(p, point), normal),
        }
    }

    /// An axis-aligned box containing the shape, or `None` for unbounded shapes.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        match *self {
            Shape::Box { min, max } => Some((min, max)),
            Shape::Sphere { center, radius } => Some((
                [center[0] - radius, center[1] - radius, center[2] - radius],
                [center[0] + radius, center[1] + radius, center[2] + radius],
            )),
            Shape::Cylinder { from, to, radius } | Shape::Capsule { from, to, radius } => {
                let mut lo = [0.0; 3];
                let mut hi = [0.0; 3];
                for a in 0..3 {
                    lo[a] = from[a].min(to[a]) - radius;
                    hi[a] = from[a].max(to[a]) + radius;
                }
                Some((lo, hi))
            }
            Shape::Plane { .. } => None,
        }
    }

    /// The plane with its normal normalised (other shapes unchanged).
    pub fn normalized(self) -> Shape {
        match self {
            Shape::Plane { point, normal } => {
                let n = norm(normal);
                Shape::Plane {
                    point,
                    normal: [normal[0] / n, normal[1] / n, normal[2] / n],
                }
            }
            s => s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_exact_on_easy_points() {
        let b = Shape::Box {
            min: [0.0, 0.0, 0.0],
            max: [2.0, 1.0, 1.0],
        };
        assert!((b.sdf([1.0, 0.5, 0.5]) + 0.5).abs() < 1e-12);
        assert!((b.sdf([3.0, 0.5, 0.5]) - 1.0).abs() < 1e-12);
        assert!((b.sdf([3.0, 2.0, 0.5]) - 2f64.sqrt()).abs() < 1e-12);
        let c = Shape::Cylinder {
            from: [0.0, 0.0, 0.0],
            to: [0.0, 1.0, 0.0],
            radius: 0.5,
        };
        assert!((c.sdf([0.0, 0.5, 0.0]) + 0.5).abs() < 1e-12);
        assert!((c.sdf([1.0, 0.5, 0.0]) - 0.5).abs() < 1e-12);
        assert!((c.sdf([0.0, 1.5, 0.0]) - 0.5).abs() < 1e-12);
        assert!((c.sdf([1.5, 2.0, 0.0]) - 2f64.sqrt()).abs() < 1e-12);
        let cap = Shape::Capsule {
            from: [0.0, 0.0, 0.0],
            to: [1.0, 0.0, 0.0],
            radius: 0.25,
        };
        assert!((cap.sdf([2.0, 0.0, 0.0]) - 0.75).abs() < 1e-12);
        let p = Shape::Plane {
            point: [0.0, 1.0, 0.0],
            normal: [0.0, 2.0, 0.0],
        }
        .normalized();
        assert!((p.sdf([5.0, 3.0, 1.0]) - 2.0).abs() < 1e-12);
    }
}
