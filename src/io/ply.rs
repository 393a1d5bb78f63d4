//! Binary little-endian PLY files: particle clouds and triangle meshes, for renderers that take
//! points or meshes rather than volumes.

/// Where and when a file's geometry lies, written as header comments: the simulation box (world
/// corners, m: `comment domain x0 y0 z0 x1 y1 z1`) so a renderer can frame the domain, whether
/// the file's z axis is up (`comment up z`; y otherwise), and the simulated time of the frame
/// (`comment time T`, s) so frames can be followed by their velocities.
#[derive(Clone, Copy, Debug)]
pub struct Framing {
    /// The box's low corner (m).
    pub lo: [f64; 3],
    /// The box's high corner (m).
    pub hi: [f64; 3],
    /// Whether the file's z axis is up.
    pub z_up: bool,
    /// Simulated time of the frame (s).
    pub time: f64,
}

/// A PLY header for `vertices` vertices with `props` float properties, optional extra lines.
fn header(
    framing: Framing,
    vertices: usize,
    props: &[&str],
    extra_vertex: &[&str],
    faces: Option<usize>,
) -> Vec<u8> {
    let mut h = String::from("ply\nformat binary_little_endian 1.0\ncomment written by exnb\n");
    let Framing { lo, hi, z_up, time } = framing;
    h += &format!(
        "comment domain {} {} {} {} {} {}\n",
        lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    );
    if z_up {
        h += "comment up z\n";
    }
    h += &format!("comment time {time}\n");
    h += &format!("element vertex {vertices}\n");
    for p in props {
        h += &format!("property float {p}\n");
    }
    for e in extra_vertex {
        h += &format!("{e}\n");
    }
    if let Some(f) = faces {
        h += &format!("element face {f}\nproperty list uchar uint vertex_indices\n");
    }
    h += "end_header\n";
    h.into_bytes()
}

/// Particles: world position (m), velocity (m/s), radius (m), a ballistic flag and, where
/// given, an id per particle (`uint`: the low 32 bits of exnb's 64-bit id).
pub fn particles(
    framing: Framing,
    pos: &[[f32; 3]],
    vel: &[[f32; 3]],
    radius: f32,
    ballistic: &[bool],
    ids: Option<&[u64]>,
) -> Vec<u8> {
    let mut out = particles_header(framing, pos.len(), ids.is_some());
    out.reserve(pos.len() * particle_record_bytes(ids.is_some()));
    for i in 0..pos.len() {
        let id = ids.map(|d| d[i]);
        particle_record((pos[i], vel[i], radius), ballistic[i], id, &mut out);
    }
    out
}

/// The header of [`particles`]'s file for `n` particles.
fn particles_header(framing: Framing, n: usize, ids: bool) -> Vec<u8> {
    let extra: &[&str] = match ids {
        true => &["property uchar ballistic", "property uint id"],
        false => &["property uchar ballistic"],
    };
    let props = ["x", "y", "z", "vx", "vy", "vz", "radius"];
    header(framing, n, &props, extra, None)
}

/// Bytes of one particle's record in [`particles`]'s file.
pub fn particle_record_bytes(ids: bool) -> usize {
    29 + 4 * ids as usize
}

/// One particle's record of [`particles`]'s file, appended to `out`.
pub fn particle_record(
    (pos, vel, radius): ([f32; 3], [f32; 3], f32),
    ballistic: bool,
    id: Option<u64>,
    out: &mut Vec<u8>,
) {
    for v in pos.iter().chain(&vel).chain(std::iter::once(&radius)) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.push(ballistic as u8);
    if let Some(id) = id {
        out.extend_from_slice(&(id as u32).to_le_bytes());
    }
}

/// [`particles`]'s file from its records (whole records, [`particle_record`]'s, in order).
pub fn particles_from_records(framing: Framing, ids: bool, records: &[u8]) -> Vec<u8> {
    let rec = particle_record_bytes(ids);
    debug_assert_eq!(records.len() % rec, 0, "whole records only");
    let mut out = particles_header(framing, records.len() / rec, ids);
    out.extend_from_slice(records);
    out
}

impl Framing {
    /// As bytes (a rank file's description): 7 doubles and the up flag.
    pub fn to_bytes(self) -> Vec<u8> {
        let mut b = Vec::with_capacity(57);
        for v in self.lo.iter().chain(&self.hi).chain([&self.time]) {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.push(self.z_up as u8);
        b
    }

    /// What [`Framing::to_bytes`] wrote (`None` unless `b` is 57 bytes).
    pub fn from_bytes(b: &[u8]) -> Option<Framing> {
        if b.len() != 57 {
            return None;
        }
        let f = |k: usize| f64::from_le_bytes(b[8 * k..8 * k + 8].try_into().unwrap());
        Some(Framing {
            lo: [f(0), f(1), f(2)],
            hi: [f(3), f(4), f(5)],
            time: f(6),
            z_up: b[56] == 1,
        })
    }
}

/// A triangle mesh with per-vertex normals and, where given, velocities (`vx vy vz`, m/s: what a
/// renderer needs for motion blur).
pub fn mesh(
    framing: Framing,
    vertices: &[[f32; 3]],
    normals: &[[f32; 3]],
    velocities: Option<&[[f32; 3]]>,
    triangles: &[[u32; 3]],
) -> Vec<u8> {
    let props: &[&str] = if velocities.is_some() {
        &["x", "y", "z", "nx", "ny", "nz", "vx", "vy", "vz"]
    } else {
        &["x", "y", "z", "nx", "ny", "nz"]
    };
    let mut out = header(framing, vertices.len(), props, &[], Some(triangles.len()));
    out.reserve(vertices.len() * 4 * props.len() + triangles.len() * 13);
    for (i, (v, n)) in vertices.iter().zip(normals).enumerate() {
        let vel = velocities.map_or(&[][..], |u| &u[i][..]);
        for c in v.iter().chain(n).chain(vel) {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in triangles {
        out.push(3);
        for i in t {
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    out
}
