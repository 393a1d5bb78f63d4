//! `[[liquid]]`, `[[obstacle]]`, `[[source]]` and `[[drain]]` entries: a `shape` name and the
//! keys that shape takes.

use super::SceneError;
use crate::shapes::Shape;
use crate::sim::params::TimeParams;
use crate::solids::{normal_speed, Interpolation, Key, Keyframes, Motion, Obstacle, Sequence};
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
    /// Moving obstacle only: the point of the shape that rotations turn about (default the
    /// centre of its bounds).
    pub pivot: Option<[f64; 3]>,
    /// Moving obstacle only: `linear` (default) or `catmull-rom` between keys.
    pub interpolation: Option<String>,
    /// VDB sequence only: the number of the file that holds the solid at t = 0 (default 1).
    pub first_frame: Option<u32>,
    /// VDB sequence only: files per second (default `time.fps`).
    pub fps: Option<f64>,
    /// Moving obstacle only: `[[obstacle.key]]` keyframes (`time`, `translate`, `rotate`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub key: Vec<KeySpec>,
}

/// One `[[obstacle.key]]`: where the obstacle is at `time`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySpec {
    /// Seconds.
    pub time: f64,
    /// Offset from where the shape is written (m; default none).
    pub translate: Option<[f64; 3]>,
    /// Euler angles about x, y then z, in degrees, about the pivot (default none).
    pub rotate: Option<[f64; 3]>,
}

impl ShapeSpec {
    fn keys_present(&self) -> Vec<&'static str> {
        let mut k = Vec::new();
        let opts: [(&'static str, bool); 21] = [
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
            ("pivot", self.pivot.is_some()),
            ("interpolation", self.interpolation.is_some()),
            ("first_frame", self.first_frame.is_some()),
            ("fps", self.fps.is_some()),
            ("key", !self.key.is_empty()),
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
            return self.vdb_shape(file, key, extra, base, src);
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
        let (needs, shape) = self.primitive(key, src)?;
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

    /// A `vdb` entry's level set, refusing shape keys beside it (other than `extra`, the keys
    /// the entry's kind allows) and sequence patterns where sequences do not apply.
    fn vdb_shape(
        &self,
        file: &str,
        key: &str,
        extra: &[&str],
        base: &std::path::Path,
        src: &str,
    ) -> Result<Shape, SceneError> {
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
        refuse_sequence(key, file, src)?;
        let g = crate::shapes::read_level_set(&base.join(file), self.grid.as_deref())
            .map_err(|e| SceneError::new(src, format!("`{key}.vdb`: {e}")))?;
        Ok(Shape::Sampled(std::sync::Arc::new(g)))
    }

    /// The primitive `shape` names, with the keys it needs (`None` where one is missing).
    #[allow(clippy::type_complexity)]
    fn primitive(
        &self,
        key: &str,
        src: &str,
    ) -> Result<(&'static [&'static str], Option<Shape>), SceneError> {
        let made: (&'static [&'static str], Option<Shape>) = match self.shape.as_str() {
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
        Ok(made)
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

    /// An obstacle: its shape, whether it is inverted, and how it moves. A `vdb` path with a
    /// run of `#` is a sequence, one file per frame, which must hold every frame the run's
    /// `time` reaches.
    pub fn to_obstacle(
        &self,
        key: &str,
        time: &TimeParams,
        base: &std::path::Path,
        src: &str,
    ) -> Result<Obstacle, SceneError> {
        let err = |m: String| SceneError::new(src, m);
        if self.subtract.is_some() {
            return Err(err(format!(
                "`{key}.subtract` applies to liquid only; carve obstacles with `invert`"
            )));
        }
        let invert = self.invert.unwrap_or(false);
        let sequence = self.vdb.as_deref().filter(|f| f.contains('#'));
        if let Some(pattern) = sequence {
            for k in ["key", "pivot", "interpolation"] {
                if self.keys_present().contains(&k) {
                    return Err(err(format!(
                        "`{key}.{k}` applies to keyframes; a VDB sequence moves by its frames"
                    )));
                }
            }
            let seq = self.to_sequence(key, pattern, time, base, src)?;
            let shape = Shape::Sampled(seq.frames[0].clone());
            return Ok(Obstacle {
                shape,
                invert,
                motion: Some(Motion::Sequence(seq)),
            });
        }
        for k in ["first_frame", "fps"] {
            if self.keys_present().contains(&k) {
                return Err(err(format!(
                    "`{key}.{k}` applies to a VDB sequence (`vdb = \"name.####.vdb\"`)"
                )));
            }
        }
        if self.key.is_empty() {
            for k in ["pivot", "interpolation"] {
                if self.keys_present().contains(&k) {
                    return Err(err(format!(
                        "`{key}.{k}` applies to a moving obstacle: add `[[obstacle.key]]` keyframes"
                    )));
                }
            }
        }
        let extra = ["invert", "key", "pivot", "interpolation"];
        let shape = self.to_shape(key, &extra, base, src)?;
        let motion = if self.key.is_empty() {
            None
        } else {
            Some(Motion::Keys(self.to_keyframes(key, &shape, src)?))
        };
        Ok(Obstacle {
            shape,
            invert,
            motion,
        })
    }

    /// `[[obstacle.key]]` in time order, with finite offsets and angles.
    fn to_keyframes(&self, key: &str, shape: &Shape, src: &str) -> Result<Keyframes, SceneError> {
        let err = |m: String| SceneError::new(src, m);
        let mut keys: Vec<Key> = Vec::with_capacity(self.key.len());
        for (j, k) in self.key.iter().enumerate() {
            let name = format!("{key}.key[{j}]");
            if !(k.time.is_finite() && (0.0..=1e9).contains(&k.time)) {
                return Err(err(format!(
                    "`{name}.time`: expected a time of 0 to 1e9 s, got {}",
                    k.time
                )));
            }
            if let Some(prev) = keys.last() {
                if k.time <= prev.time {
                    return Err(err(format!(
                        "`{name}.time`: keyframes must be in increasing time order, but {} s \
                         follows {} s (`{key}.key[{}]`); sort the keys",
                        k.time,
                        prev.time,
                        j - 1
                    )));
                }
            }
            let translate = k.translate.unwrap_or([0.0; 3]);
            if !point_ok(&translate) {
                return Err(err(format!(
                    "`{name}.translate`: expected a finite offset within ±{} m, got {translate:?}",
                    crate::scene::MAX_COORDINATE
                )));
            }
            let rotate = k.rotate.unwrap_or([0.0; 3]);
            if !rotate.iter().all(|a| a.is_finite() && a.abs() <= 1e6) {
                return Err(err(format!(
                    "`{name}.rotate`: expected finite angles in degrees within ±1e6, got {rotate:?}"
                )));
            }
            keys.push(Key {
                time: k.time,
                translate,
                rotate,
            });
        }
        let interpolation = match self.interpolation.as_deref() {
            None | Some("linear") => Interpolation::Linear,
            Some("catmull-rom") => Interpolation::CatmullRom,
            Some(other) => {
                return Err(err(format!(
                    "`{key}.interpolation`: expected \"linear\" or \"catmull-rom\", got \"{other}\""
                )))
            }
        };
        let pivot = match self.pivot {
            Some(p) if point_ok(&p) => p,
            Some(p) => {
                return Err(err(format!(
                    "`{key}.pivot`: expected a finite point within ±{} m, got {p:?}",
                    crate::scene::MAX_COORDINATE
                )))
            }
            None => shape.bounds().map_or([0.0; 3], |(lo, hi)| {
                std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]))
            }),
        };
        Ok(Keyframes {
            keys,
            interpolation,
            pivot,
        })
    }

    /// The frames of a VDB sequence the run reaches, each read and checked, and how fast the
    /// surface moves between them.
    fn to_sequence(
        &self,
        key: &str,
        pattern: &str,
        time: &TimeParams,
        base: &std::path::Path,
        src: &str,
    ) -> Result<Sequence, SceneError> {
        let err = |m: String| SceneError::new(src, m);
        let runs = pattern
            .as_bytes()
            .windows(2)
            .filter(|w| w[0] != b'#' && w[1] == b'#')
            .count()
            + usize::from(pattern.starts_with('#'));
        if runs != 1 {
            return Err(err(format!(
                "`{key}.vdb`: a sequence's name holds one run of `#` for the frame number, got \"{pattern}\""
            )));
        }
        let fps = self.fps.unwrap_or(time.fps);
        if !(fps.is_finite() && fps > 0.0 && fps <= 1e6) {
            return Err(err(format!(
                "`{key}.fps`: expected frames per second above 0 and at most 1e6, got {fps}"
            )));
        }
        let first = self.first_frame.unwrap_or(1);
        let run_end = time.frames as f64 / time.fps;
        let count = (run_end * fps - 1e-9).ceil().max(0.0) as u32 + 1;
        if first.checked_add(count - 1).is_none() {
            return Err(err(format!(
                "`{key}.first_frame`: {first} plus the run's {count} sequence frames passes the largest \
                 frame number ({}); number the files from a smaller first frame",
                u32::MAX
            )));
        }
        let width = pattern.matches('#').count();
        let mut frames = Vec::with_capacity(count as usize);
        for k in 0..count {
            let n = first.saturating_add(k);
            let name = pattern.replacen(&"#".repeat(width), &format!("{n:0width$}"), 1);
            let path = base.join(&name);
            match std::fs::metadata(&path) {
                Ok(_) => {}
                // There is an entry, but it cannot be followed (a symlink loop, no permission).
                Err(e) if path.symlink_metadata().is_ok() => {
                    return Err(err(format!(
                        "`{key}.vdb`: frame {n} of the sequence, {}, cannot be read: {e}",
                        path.display()
                    )));
                }
                Err(_) => {
                    return Err(err(format!(
                    "`{key}.vdb`: frame {n} of the sequence is missing: {} (the run's {} frames \
                     at {} fps need files {first} to {} at {fps} fps)",
                    path.display(),
                    time.frames,
                    time.fps,
                    first.saturating_add(count - 1)
                )));
                }
            }
            let g = crate::shapes::read_level_set(&path, self.grid.as_deref())
                .map_err(|e| err(format!("`{key}.vdb`: {e}")))?;
            frames.push(std::sync::Arc::new(g));
        }
        let interval = 1.0 / fps;
        let speeds = frames
            .windows(2)
            .map(|w| normal_speed(&w[0], &w[1], interval))
            .collect();
        Ok(Sequence {
            frames,
            interval,
            speeds,
        })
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

/// A `vdb` name with a run of `#` is a sequence, which only obstacles read.
fn refuse_sequence(key: &str, file: &str, src: &str) -> Result<(), SceneError> {
    if !file.contains('#') {
        return Ok(());
    }
    Err(SceneError::new(
        src,
        format!(
            "`{key}.vdb`: \"{file}\" is a sequence (a run of `#`), and sequences are for \
             obstacles; this shape reads one file"
        ),
    ))
}
