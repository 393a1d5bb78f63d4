//! Binary little-endian PLY files: particle clouds and triangle meshes, for renderers that take
//! points or meshes rather than volumes.

/// A PLY header for `vertices` vertices with `props` float properties, optional extra lines.
fn header(vertices: usize, props: &[&str], extra_vertex: &[&str], faces: Option<usize>) -> Vec<u8> {
    let mut h = String::from("ply\nformat binary_little_endian 1.0\ncomment written by exnb\n");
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

/// Particles: world position (m), velocity (m/s), radius (m) and a ballistic flag per particle.
pub fn particles(pos: &[[f32; 3]], vel: &[[f32; 3]], radius: f32, ballistic: &[bool]) -> Vec<u8> {
    let mut out = header(
        pos.len(),
        &["x", "y", "z", "vx", "vy", "vz", "radius"],
        &["property uchar ballistic"],
        None,
    );
    out.reserve(pos.len() * 29);
    for i in 0..pos.len() {
        for v in pos[i].iter().chain(&vel[i]).chain(std::iter::once(&radius)) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(ballistic[i] as u8);
    }
    out
}

/// A triangle mesh with per-vertex normals.
pub fn mesh(vertices: &[[f32; 3]], normals: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut out = header(
        vertices.len(),
        &["x", "y", "z", "nx", "ny", "nz"],
        &[],
        Some(triangles.len()),
    );
    out.reserve(vertices.len() * 24 + triangles.len() * 13);
    for (v, n) in vertices.iter().zip(normals) {
        for c in v.iter().chain(n) {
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
