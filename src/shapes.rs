//! Signed-distance primitives shared by initial liquid and obstacles (negative inside, metres), and
//! narrow-band level sets read from OpenVDB files.

use crate::vec3::add;
use crate::vec3::{dot, norm, sub};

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
    /// Liquid below a standing cosine wave along x, `y < point.y + amplitude·cos(2π(x − point.x)/wavelength)`:
    /// the initial state of a sloshing test.
    Wave {
        /// A crest: its x and the mean level's y (z unused).
        point: Vec3,
        /// Crest height above the mean level (m).
        amplitude: f64,
        /// Wavelength along x (m).
        wavelength: f64,
    },
    /// A level set read from a file (an OpenVDB grid), sampled trilinearly.
    Sampled(std::sync::Arc<SampledSdf>),
}

/// A narrow-band level set on a voxel lattice (as read from an OpenVDB file): the band's values,
/// and for voxels off the band the sign found along their x row (the first band voxel beyond a
/// point is on the same side of the surface as the point, for a closed surface).
pub struct SampledSdf {
    /// Where it came from (file and grid), for messages.
    pub source: String,
    voxel_size: f64,
    /// World position of voxel (0,0,0)'s centre.
    translation: Vec3,
    /// Magnitude given to voxels off the band.
    background: f32,
    leaves: hashbrown::HashMap<[i32; 3], Box<[f32; 512]>>,
    rows: hashbrown::HashMap<[i32; 2], Vec<(i32, f32)>>,
    bounds: (Vec3, Vec3),
}

impl std::fmt::Debug for SampledSdf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "SampledSdf({}, {} leaves, voxel {})",
            self.source,
            self.leaves.len(),
            self.voxel_size
        )
    }
}

impl PartialEq for SampledSdf {
    fn eq(&self, other: &Self) -> bool {
        self.source == other.source && self.leaves.len() == other.leaves.len()
    }
}

impl SampledSdf {
    /// From the band's voxels (index coordinates and signed distance in world units).
    pub fn from_voxels(
        source: String,
        voxel_size: f64,
        translation: Vec3,
        voxels: &[([i32; 3], f32)],
    ) -> SampledSdf {
        let mut leaves: hashbrown::HashMap<[i32; 3], Box<[f32; 512]>> = hashbrown::HashMap::new();
        let mut rows: hashbrown::HashMap<[i32; 2], Vec<(i32, f32)>> = hashbrown::HashMap::new();
        let mut background = 0.0f32;
        let (mut lo, mut hi) = ([i32::MAX; 3], [i32::MIN; 3]);
        for &(c, v) in voxels {
            let t = [c[0] >> 3, c[1] >> 3, c[2] >> 3];
            let leaf = leaves.entry(t).or_insert_with(|| Box::new([f32::NAN; 512]));
            leaf[crate::grid::voxel_offset(c)] = v;
            rows.entry([c[1], c[2]]).or_default().push((c[0], v));
            background = background.max(v.abs());
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        for r in rows.values_mut() {
            r.sort_by_key(|e| e.0);
        }
        let world = |c: [i32; 3]| -> Vec3 {
            std::array::from_fn(|a| translation[a] + c[a] as f64 * voxel_size)
        };
        SampledSdf {
            source,
            voxel_size,
            translation,
            background: background.max(voxel_size as f32),
            leaves,
            rows,
            bounds: (world(lo), world(hi)),
        }
    }

    /// Number of band voxels' leaves (8³ blocks).
    pub fn leaf_count(&self) -> usize {
        self.leaves.len()
    }

    /// A box holding the band's voxel centres.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.bounds
    }

    /// Edge of a voxel (m).
    pub fn voxel_size(&self) -> f64 {
        self.voxel_size
    }

    /// The band's voxels: world position of each centre and its value.
    pub fn band_points(&self) -> impl Iterator<Item = (Vec3, f32)> + '_ {
        self.leaves.iter().flat_map(move |(t, leaf)| {
            leaf.iter()
                .enumerate()
                .filter(|e| !e.1.is_nan())
                .map(move |(n, &v)| {
                    let l = crate::grid::local_coord(n);
                    let p = std::array::from_fn(|a| {
                        self.translation[a] + (t[a] * 8 + l[a]) as f64 * self.voxel_size
                    });
                    (p, v)
                })
        })
    }

    fn voxel(&self, c: [i32; 3]) -> f32 {
        if let Some(l) = self.leaves.get(&[c[0] >> 3, c[1] >> 3, c[2] >> 3]) {
            let v = l[crate::grid::voxel_offset(c)];
            if !v.is_nan() {
                return v;
            }
        }
        let next = self.rows.get(&[c[1], c[2]]).and_then(|r| {
            let i = r.partition_point(|e| e.0 <= c[0]);
            r.get(i).map(|e| e.1)
        });
        match next {
            Some(v) if v < 0.0 => -self.background,
            _ => self.background,
        }
    }

    /// Signed distance at world point `p` (clamped to the band's magnitude off the band).
    pub fn sdf(&self, p: Vec3) -> f64 {
        let q: [f64; 3] = std::array::from_fn(|a| (p[a] - self.translation[a]) / self.voxel_size);
        let i: [i32; 3] = std::array::from_fn(|a| q[a].floor() as i32);
        let t: [f64; 3] = std::array::from_fn(|a| q[a] - i[a] as f64);
        let mut sum = 0.0;
        for k in 0..8 {
            let o = [(k >> 2) & 1, (k >> 1) & 1, k & 1];
            let w: f64 = (0..3)
                .map(|a| if o[a] == 1 { t[a] } else { 1.0 - t[a] })
                .product();
            if w > 0.0 {
                sum += w * self.voxel(add(i, o)) as f64;
            }
        }
        sum
    }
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
            Shape::Wave {
                point,
                amplitude,
                wavelength,
            } => {
                // Vertical distance scaled by the slope: exact to first order in the slope, and the
                // reinitialisation that follows makes it a distance function.
                let k = 2.0 * std::f64::consts::PI / wavelength;
                let phase = k * (p[0] - point[0]);
                let eta = point[1] + amplitude * phase.cos();
                let slope = amplitude * k * phase.sin();
                (p[1] - eta) / (1.0 + slope * slope).sqrt()
            }
            Shape::Sampled(ref g) => g.sdf(p),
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
            Shape::Plane { .. } | Shape::Wave { .. } => None,
            Shape::Sampled(ref g) => Some(g.bounds),
        }
    }

    /// The smallest extent of a bounded primitive (a box's thinnest side, a sphere's or tube's
    /// diameter), to tell a user that liquid thinner than a cell will not be resolved.
    pub fn thickness(&self) -> Option<f64> {
        match *self {
            Shape::Box { min, max } => {
                Some((0..3).map(|a| max[a] - min[a]).fold(f64::MAX, f64::min))
            }
            Shape::Sphere { radius, .. } | Shape::Capsule { radius, .. } => Some(2.0 * radius),
            Shape::Cylinder { from, to, radius } => {
                let len = (0..3)
                    .map(|a| (to[a] - from[a]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                Some(len.min(2.0 * radius))
            }
            Shape::Plane { .. } | Shape::Wave { .. } | Shape::Sampled(_) => None,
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

/// Why a VDB file cannot serve as a level-set shape.
#[derive(Debug, thiserror::Error)]
pub enum LevelSetFileError {
    /// The file cannot be read.
    #[error("cannot read {file}: {error}")]
    Read {
        /// The file.
        file: String,
        /// The system's reason.
        error: std::io::Error,
    },
    /// The file does not decode.
    #[error("{file}: {error}")]
    Format {
        /// The file.
        file: String,
        /// What is wrong with its bytes.
        error: crate::io::FormatError,
    },
    /// The grid decodes but is no level set exnb can use.
    #[error("{file}: grid `{grid}` {problem}")]
    NotALevelSet {
        /// The file.
        file: String,
        /// The grid's (printable) name.
        grid: String,
        /// What it lacks.
        problem: String,
    },
}

/// The float level set `grid` of the file at `path` (or its only float grid, or `surface`).
pub fn read_level_set(
    path: &std::path::Path,
    grid: Option<&str>,
) -> Result<SampledSdf, LevelSetFileError> {
    let file = path.display().to_string();
    let data =
        crate::io::read_regular(path, u64::MAX).map_err(|error| LevelSetFileError::Read {
            file: file.clone(),
            error,
        })?;
    let g = crate::io::vdb::read_float(&data, grid).map_err(|error| LevelSetFileError::Format {
        file: file.clone(),
        error,
    })?;
    let name = crate::io::bytes::printable(&g.name);
    let refuse = |problem: String| LevelSetFileError::NotALevelSet {
        file: file.clone(),
        grid: name.clone(),
        problem,
    };
    if g.voxels.is_empty() {
        return Err(refuse("has no active voxels".into()));
    }
    if let Some(v) = g.voxels.iter().find(|v| !v.1.is_finite()) {
        return Err(refuse(format!(
            "holds a non-finite value at voxel {:?}",
            v.0
        )));
    }
    if !g.voxels.iter().any(|v| v.1 < 0.0) || !g.voxels.iter().any(|v| v.1 > 0.0) {
        return Err(refuse(
            "is not a level set (its values do not change sign)".into(),
        ));
    }
    Ok(SampledSdf::from_voxels(
        format!("{file}:{name}"),
        g.voxel_size,
        g.translation,
        &g.voxels,
    ))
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
