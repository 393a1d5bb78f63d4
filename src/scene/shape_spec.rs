//! `[[liquid]]`, `[[obstacle]]`, `[[source]]` and `[[drain]]` entries: a `shape` name and the
//! keys that shape takes.

use super::SceneError;
use crate::shapes::Shape;
use serde::{Deserialize, Serialize};

/// One entry of `[[liquid]]`, `[[obstacle]]`, `[[source]]` or `[[drain]]`.
///
/// `shape` is `box` (`min`, `max`), `sphere` (`center`, `radius`), `cylinder` or `capsule` (`from`,
/// `to`, `radius`), `plane` (`point`, `normal`: solid on the side opposite the normal) or `wave`
/// (`point`, `amplitude`, `wavelength`: below a cosine along x with a crest at `point`). Liquid
/// takes an initial `velocity`, or `subtract = true` to carve the shape out of the liquid (a
/// slotted sphere); obstacles may be `invert`ed (solid outside the shape). Instead of a
/// shape, `vdb = "file.vdb"` (relative to the scene file) takes a level set from an OpenVDB file,
/// with `grid` naming the grid when the file has several. Sources and drains act from `start` to
/// `end` (s); a source fills its shape with liquid at `velocity`, or emits `rate` m³/s through it;
/// a drain empties its shape, or takes `rate` m³/s from the liquid inside it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeSpec {
    /// `box`, `sphere`, `cylinder`, `capsule`, `plane` or `wave` (empty with `vdb`).
    #[serde(default)]
    pub shape: String,
    /// An OpenVDB file holding a float level set.
    pub vdb: Option<String>,
    /// The grid of `vdb` to use.
    pub grid: Option<String>,
    /// Box: lowest corner.
    pub min: Option<[f64; 3]>,
    /// Box: highest corner.
    pub max: Option<[f64; 3]>,
    /// Sphere: centre.
    pub center: Option<[f64; 3]>,
    /// Sphere, cylinder, capsule: radius.
    pub radius: Option<f64>,
    /// Cylinder, capsule: one end of the axis.
    pub from: Option<[f64; 3]>,
    /// Cylinder, capsule: the other end of the axis.
    pub to: Option<[f64; 3]>,
    /// Plane: a point on it.
    pub point: Option<[f64; 3]>,
    /// Plane: the normal, pointing away from the solid.
    pub normal: Option<[f64; 3]>,
    /// Wave: crest height above the mean level (m).
    pub amplitude: Option<f64>,
    /// Wave: wavelength along x (m).
    pub wavelength: Option<f64>,
    /// Liquid only: carve this shape out of the other liquid bodies instead of adding it.
    pub subtract: Option<bool>,
    /// Liquid only: initial velocity in m/s.
    pub velocity: Option<[f64; 3]>,
    /// Obstacle only: solid outside the shape instead of inside.
    pub invert: Option<bool>,
    /// Source and drain only: when it starts acting (s).
    pub start: Option<f64>,
    /// Source and drain only: when it stops acting (s).
    pub end: Option<f64>,
    /// Source and drain only: the volume it emits or takes per second (m³/s), instead of filling
    /// or emptying its shape.
    pub rate: Option<f64>,
}

impl ShapeSpec {
    fn keys_present(&self) -> Vec<&'static str> {
        let mut k = Vec::new();
        let opts: [(&'static str, bool); 16] = [
            ("min", self.min.is_some()),
            ("max", self.max.is_some()),
            ("center", self.center.is_some()),
            ("radius", self.radius.is_some()),
            ("from", self.from.is_some()),
            ("to", self.to.is_some()),
            ("point", self.point.is_some()),
            ("normal", self.normal.is_some()),
            ("velocity", self.velocity.is_some()),
            ("amplitude", self.amplitude.is_some()),
            ("wavelength", self.wavelength.is_some()),
            ("subtract", self.subtract.is_some()),
            ("invert", self.invert.is_some()),
            ("start", self.start.is_some()),
            ("end", self.end.is_some()),
            ("rate", self.rate.is_some()),
        ];
        for (name, on) in opts {
            if on {
                k.push(name);
            }
        }
        k
    }

    /// The geometric shape, checking that exactly the keys it needs are given. `base` is the
    /// directory relative paths start from.
    fn to_shape(
        &self,
        key: &str,
        extra: &[&str],
        base: &std::path::Path,
        src: &str,
    ) -> Result<Shape, SceneError> {
        if let Some(file) = &self.vdb {
            let mut others = self.keys_present();
            others.retain(|k| !extra.contains(k));
            if !self.shape.is_empty() || !others.is_empty() {
                return Err(SceneError::new(
                    src,
                    format!(
                        "`{key}`: `vdb` replaces the shape; remove `shape`{}",
                        others
                            .iter()
                            .map(|k| format!(", `{k}`"))
                            .collect::<String>()
                    ),
                ));
            }
            let g = crate::shapes::read_level_set(&base.join(file), self.grid.as_deref())
                .map_err(|e| SceneError::new(src, format!("`{key}.vdb`: {e}")))?;
            return Ok(Shape::Sampled(std::sync::Arc::new(g)));
        }
        if self.grid.is_some() {
            return Err(SceneError::new(
                src,
                format!("`{key}.grid` only applies with `vdb`"),
            ));
        }
        if self.shape.is_empty() {
            return Err(SceneError::new(src, format!(
                "`{key}`: give a `shape` (box, sphere, cylinder, capsule, plane, wave) or a `vdb` file"
            )));
        }
        let (needs, shape): (&[&str], Option<Shape>) = match self.shape.as_str() {
            "box" => (
                &["min", "max"],
                self.min
                    .zip(self.max)
                    .map(|(min, max)| Shape::Box { min, max }),
            ),
            "sphere" => (
                &["center", "radius"],
                self.center
                    .zip(self.radius)
                    .map(|(center, radius)| Shape::Sphere { center, radius }),
            ),
            "cylinder" => (
                &["from", "to", "radius"],
                self.from
                    .zip(self.to)
                    .zip(self.radius)
                    .map(|((from, to), radius)| Shape::Cylinder { from, to, radius }),
            ),
            "capsule" => (
                &["from", "to", "radius"],
                self.from
                    .zip(self.to)
                    .zip(self.radius)
                    .map(|((from, to), radius)| Shape::Capsule { from, to, radius }),
            ),
            "plane" => (
                &["point", "normal"],
                self.point
                    .zip(self.normal)
                    .map(|(point, normal)| Shape::Plane { point, normal }),
            ),
            "wave" => (
                &["point", "amplitude", "wavelength"],
                self.point
                    .zip(self.amplitude)
                    .zip(self.wavelength)
                    .map(|((point, amplitude), wavelength)| Shape::Wave {
                        point,
                        amplitude,
                        wavelength,
                    }),
            ),
            other => {
                return Err(SceneError::new(src, format!(
                    "`{key}.shape`: unknown shape \"{other}\": expected box, sphere, cylinder, capsule, plane or wave"
                )))
            }
        };
        for k in self.keys_present() {
            if !needs.contains(&k) && !extra.contains(&k) {
                return Err(SceneError::new(
                    src,
                    format!(
                        "`{key}.{k}` does not apply to shape \"{}\" (it takes {})",
                        self.shape,
                        needs
                            .iter()
                            .chain(extra)
                            .map(|s| format!("`{s}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let shape = shape.ok_or_else(|| {
            SceneError::new(
                src,
                format!(
                    "`{key}`: shape \"{}\" needs {}",
                    self.shape,
                    needs
                        .iter()
                        .map(|s| format!("`{s}`"))
                        .collect::<Vec<_>>()
                        .join(" and ")
                ),
            )
        })?;
        check_shape(&shape, key, src)?;
        Ok(shape.normalized())
    }

    /// `velocity` (at rest if absent), finite and within the speeds a scene may give.
    fn checked_velocity(&self, key: &str, src: &str) -> Result<[f64; 3], SceneError> {
        let v = self.velocity.unwrap_or([0.0; 3]);
        let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if v.iter().all(|x| x.is_finite()) && speed <= crate::scene::MAX_SPEED {
            return Ok(v);
        }
        Err(SceneError::new(
            src,
            format!(
                "`{key}.velocity`: expected a finite velocity of at most {} m/s, got {v:?}",
                crate::scene::MAX_SPEED
            ),
        ))
    }

    /// A liquid body: its shape, initial velocity and whether it is carved out.
    pub fn to_liquid(
        &self,
        key: &str,
        base: &std::path::Path,
        src: &str,
    ) -> Result<(Shape, [f64; 3], bool), SceneError> {
        let shape = self.to_shape(key, &["velocity", "subtract"], base, src)?;
        let v = self.checked_velocity(key, src)?;
        let subtract = self.subtract.unwrap_or(false);
        if subtract && self.velocity.is_some() {
            return Err(SceneError::new(
                src,
                format!(
                "`{key}`: a subtracted shape carries no liquid; remove `velocity` or `subtract`"
            ),
            ));
        }
        Ok((shape, v, subtract))
    }

    /// An obstacle: its shape and whether it is inverted.
    pub fn to_obstacle(
        &self,
        key: &str,
        base: &std::path::Path,
        src: &str,
    ) -> Result<(Shape, bool), SceneError> {
        if self.subtract.is_some() {
            return Err(SceneError::new(
                src,
                format!("`{key}.subtract` applies to liquid only; carve obstacles with `invert`"),
            ));
        }
        let shape = self.to_shape(key, &["invert"], base, src)?;
        Ok((shape, self.invert.unwrap_or(false)))
    }
}

/// A source or drain as written: its shape, velocity (m/s, sources), active window (s) and rate
/// (m³/s, sources that emit a volume).
pub struct FlowSpec {
    /// Where it acts.
    pub shape: Shape,
    /// The liquid's velocity inside a source.
    pub velocity: [f64; 3],
    /// When it starts acting.
    pub start: f64,
    /// When it stops.
    pub end: f64,
    /// The volume per second a source emits or a drain takes, if given.
    pub rate: Option<f64>,
}

impl ShapeSpec {
    /// A source (`drain` false) or drain entry: the shape, checking its keys, and a window with
    /// `start` < `end`.
    pub fn to_flow(
        &self,
        key: &str,
        drain: bool,
        base: &std::path::Path,
        src: &str,
    ) -> Result<FlowSpec, SceneError> {
        let extra: &[&str] = if drain {
            &["start", "end", "rate"]
        } else {
            &["velocity", "start", "end", "rate"]
        };
        let shape = self.to_shape(key, extra, base, src)?;
        let velocity = self.checked_velocity(key, src)?;
        let start = self.start.unwrap_or(0.0);
        let end = self.end.unwrap_or(f64::INFINITY);
        if !(start.is_finite() && (0.0..=1e9).contains(&start)) {
            return Err(SceneError::new(
                src,
                format!("`{key}.start`: expected a time of 0 to 1e9 s, got {start}"),
            ));
        }
        if end.partial_cmp(&start) != Some(std::cmp::Ordering::Greater) {
            return Err(SceneError::new(
                src,
                format!("`{key}.end`: must come after `start` ({start} s), got {end} s"),
            ));
        }
        if let Some(q) = self.rate {
            if !(q.is_finite() && q > 0.0 && q <= 1e6) {
                return Err(SceneError::new(
                    src,
                    format!("`{key}.rate`: expected a volume per second above 0 and at most 1e6 m³/s, got {q}"),
                ));
            }
        }
        Ok(FlowSpec {
            shape,
            velocity,
            start,
            end,
            rate: self.rate,
        })
    }
}

/// A point within the scene's coordinate range.
fn point_ok(v: &[f64; 3]) -> bool {
    v.iter()
        .all(|x| x.is_finite() && x.abs() <= crate::scene::MAX_COORDINATE)
}

/// A length in (0, the scene's coordinate range].
fn length_ok(v: f64) -> bool {
    v > 0.0 && v <= crate::scene::MAX_COORDINATE
}

fn check_shape(shape: &Shape, key: &str, src: &str) -> Result<(), SceneError> {
    let max = crate::scene::MAX_COORDINATE;
    let point = |name: &str, v: &[f64; 3]| {
        if point_ok(v) {
            Ok(())
        } else {
            Err(SceneError::new(
                src,
                format!("`{key}.{name}`: expected a finite point within ±{max} m, got {v:?}"),
            ))
        }
    };
    let length = |name: &str, v: f64| {
        if length_ok(v) {
            Ok(())
        } else {
            Err(SceneError::new(
                src,
                format!("`{key}.{name}`: expected a length > 0 and at most {max} m, got {v}"),
            ))
        }
    };
    match shape {
        Shape::Box { min, max } => {
            point("min", min)?;
            point("max", max)?;
            if (0..3).any(|a| max[a] <= min[a]) {
                return Err(SceneError::new(
                    src,
                    format!(
                    "`{key}.max`: a box needs max > min on every axis, got min {min:?}, max {max:?}"
                ),
                ));
            }
        }
        Shape::Sphere { center, radius } => {
            point("center", center)?;
            length("radius", *radius)?;
        }
        Shape::Cylinder { from, to, radius } | Shape::Capsule { from, to, radius } => {
            point("from", from)?;
            point("to", to)?;
            length("radius", *radius)?;
            if from == to {
                return Err(SceneError::new(
                    src,
                    format!("`{key}.to`: must differ from `from`"),
                ));
            }
        }
        Shape::Plane { point: p, normal } => {
            point("point", p)?;
            let n: f64 = normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !(normal.iter().all(|x| x.is_finite()) && n > 0.0 && n.is_finite()) {
                return Err(SceneError::new(
                    src,
                    format!("`{key}.normal`: expected a finite, non-zero vector, got {normal:?}"),
                ));
            }
        }
        Shape::Wave {
            point: p,
            amplitude,
            wavelength,
        } => {
            point("point", p)?;
            if !(amplitude.is_finite() && amplitude.abs() <= max) {
                return Err(SceneError::new(
                    src,
                    format!(
                    "`{key}.amplitude`: expected a finite height within ±{max} m, got {amplitude}"
                ),
                ));
            }
            length("wavelength", *wavelength)?;
        }
        Shape::Sampled(_) => {}
    }
    Ok(())
}
