//! Surface meshes and particle clouds as binary PLY: closed, outward-facing meshes that enclose
//! the liquid's volume, and particle files that hold every particle.

mod common;

use common::*;
use exnb::output;
use exnb::sim::Simulation;
use std::collections::HashMap;

/// The header lines and the body of a PLY file.
fn split_ply(data: &[u8]) -> (Vec<String>, &[u8]) {
    let end = data
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("a PLY header")
        + 11;
    let header = String::from_utf8(data[..end].to_vec()).unwrap();
    (header.lines().map(String::from).collect(), &data[end..])
}

fn count(header: &[String], element: &str) -> usize {
    header
        .iter()
        .find_map(|l| l.strip_prefix(&format!("element {element} ")))
        .unwrap()
        .parse()
        .unwrap()
}

/// Vertices (position and normal) and triangles of a mesh PLY written by exnb.
fn read_mesh(data: &[u8]) -> (Vec<[f32; 6]>, Vec<[u32; 3]>) {
    let (verts, tris) = read_mesh_records(data);
    (
        verts
            .iter()
            .map(|v| std::array::from_fn(|k| v[k]))
            .collect(),
        tris,
    )
}

/// Every float property of each vertex of a mesh PLY written by exnb (x y z nx ny nz, then
/// vx vy vz where written), and the triangles.
fn read_mesh_records(data: &[u8]) -> (Vec<Vec<f32>>, Vec<[u32; 3]>) {
    let (h, body) = split_ply(data);
    assert_eq!(h[1], "format binary_little_endian 1.0");
    let (nv, nf) = (count(&h, "vertex"), count(&h, "face"));
    let props = vertex_properties(&h);
    assert_eq!(props[..6], ["x", "y", "z", "nx", "ny", "nz"]);
    let size = 4 * props.len();
    let f = |b: &[u8]| f32::from_le_bytes(b.try_into().unwrap());
    let verts: Vec<Vec<f32>> = (0..nv)
        .map(|i| {
            (0..props.len())
                .map(|k| f(&body[i * size + 4 * k..i * size + 4 * k + 4]))
                .collect()
        })
        .collect();
    let faces = &body[nv * size..];
    assert_eq!(faces.len(), nf * 13, "face records");
    let tris = (0..nf)
        .map(|i| {
            assert_eq!(faces[i * 13], 3);
            std::array::from_fn(|k| {
                u32::from_le_bytes(
                    faces[i * 13 + 1 + 4 * k..i * 13 + 5 + 4 * k]
                        .try_into()
                        .unwrap(),
                )
            })
        })
        .collect();
    (verts, tris)
}

/// The names of the vertex element's float properties, in order.
fn vertex_properties(header: &[String]) -> Vec<String> {
    let start = header
        .iter()
        .position(|l| l.starts_with("element vertex "))
        .unwrap();
    header[start + 1..]
        .iter()
        .map_while(|l| l.strip_prefix("property float "))
        .map(String::from)
        .collect()
}

/// Every edge is shared by exactly two triangles, in opposite directions (closed and oriented).
fn assert_closed(tris: &[[u32; 3]]) {
    let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
        }
    }
    let mut uses: HashMap<(u32, u32), u32> = HashMap::new();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let open = uses.values().filter(|&&n| n != 2).count();
    assert_eq!(open, 0, "{open} edges not shared by exactly two triangles");
    assert!(edges.values().all(|&d| d == 0), "inconsistent orientation");
}

/// Volume enclosed by an oriented closed mesh (divergence theorem).
fn enclosed_volume(verts: &[[f32; 6]], tris: &[[u32; 3]]) -> f64 {
    tris.iter()
        .map(|t| {
            let p = |i: u32| {
                let v = verts[i as usize];
                [v[0] as f64, v[1] as f64, v[2] as f64]
            };
            let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum()
}

const BALL: &str = r#"
    name = "ball"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 32
    [solver]
    method = "levelset"
    [output]
    mesh = true
    [[liquid]]
    shape = "sphere"
    center = [0.5, 0.5, 0.5]
    radius = 0.25
"#;

#[test]
fn a_ball_meshes_closed_outward_and_with_its_volume() {
    for sub in [1, 2] {
        let mut sim =
            Simulation::new(scene(BALL, &[&format!("output.mesh_resolution={sub}")])).unwrap();
        sim.frame = 1;
        let dir = scratch(&format!("mesh-ball-{sub}"));
        output::write_extras(&sim, &dir, (true, true)).unwrap();
        let (verts, tris) = read_mesh(
            &std::fs::read(output::mesh_path(&dir, "ball", output::file_number(&sim))).unwrap(),
        );
        assert!(tris.len() > 1000);
        assert_closed(&tris);
        let v = enclosed_volume(&verts, &tris);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.25f64.powi(3);
        assert!(
            (v / exact - 1.0).abs() < 0.02,
            "sub {sub}: mesh volume {v} vs {exact}"
        );
        // Vertices on the sphere, normals pointing away from its centre.
        for p in &verts {
            let r = [p[0] as f64 - 0.5, p[1] as f64 - 0.5, p[2] as f64 - 0.5];
            let len = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            assert!((len - 0.25).abs() < 0.01, "vertex at radius {len}");
            let dot = (r[0] * p[3] as f64 + r[1] * p[4] as f64 + r[2] * p[5] as f64) / len;
            assert!(dot > 0.9, "normal · radial = {dot}");
        }
        // Vertex normals against the mesh's own shape: the area-weighted mean of the normals
        // of the triangles around each vertex, within 10°.
        let mut faces = vec![[0.0f64; 3]; verts.len()];
        for t in &tris {
            let p = t.map(|i| verts[i as usize]);
            let e1 = [0, 1, 2].map(|a| (p[1][a] - p[0][a]) as f64);
            let e2 = [0, 1, 2].map(|a| (p[2][a] - p[0][a]) as f64);
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            for &i in t {
                for a in 0..3 {
                    faces[i as usize][a] += n[a];
                }
            }
        }
        let worst = verts
            .iter()
            .zip(&faces)
            .map(|(p, f)| {
                let len = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
                let cos = (f[0] * p[3] as f64 + f[1] * p[4] as f64 + f[2] * p[5] as f64) / len;
                cos.clamp(-1.0, 1.0).acos().to_degrees()
            })
            .fold(0.0, f64::max);
        assert!(
            worst < 10.0,
            "sub {sub}: a normal {worst:.1}° off its faces'"
        );
    }
}

#[test]
fn a_pool_against_the_walls_is_closed_on_the_walls() {
    let mut sim = Simulation::new(repo_scene(
        "still_pool.toml",
        &["solver.method=levelset", "output.mesh=true"],
    ))
    .unwrap();
    sim.frame = 1;
    let dir = scratch("mesh-pool");
    output::write_extras(&sim, &dir, (true, true)).unwrap();
    let (verts, tris) = read_mesh(
        &std::fs::read(output::mesh_path(
            &dir,
            &sim.scene.name,
            output::file_number(&sim),
        ))
        .unwrap(),
    );
    assert_closed(&tris);
    let v = enclosed_volume(&verts, &tris);
    let want = sim.liquid_volume();
    assert!(
        (v / want - 1.0).abs() < 0.02,
        "mesh volume {v} vs liquid {want}"
    );
    // The caps that close the pool on the walls shade flat: a cap vertex more than a cell
    // below the free surface has the wall's outward normal; the free surface's normals point
    // up, and the seam's, where cap and free surface meet, between the two.
    let (lo, h) = (sim.domain.transform.origin, sim.domain.h());
    let size = sim.domain.size();
    let hi: [f64; 3] = std::array::from_fn(|a| lo[a] + size[a]);
    let top = verts.iter().map(|p| p[1] as f64).fold(f64::MIN, f64::max);
    let (mut caps, mut seams) = (0, 0);
    for p in &verts {
        // Past the last cell centre (half a cell from the wall): the closing cap.
        let on = |a: usize| {
            if (p[a] as f64) < lo[a] + 0.5 * h - 1e-6 {
                -1.0
            } else if (p[a] as f64) > hi[a] - 0.5 * h + 1e-6 {
                1.0
            } else {
                0.0
            }
        };
        let wall = [on(0), on(1), on(2)];
        let n = [p[3] as f64, p[4] as f64, p[5] as f64];
        let count = wall.iter().filter(|w| **w != 0.0).count();
        if count == 1 && (p[1] as f64) < top - 1.5 * h {
            caps += 1;
            for a in 0..3 {
                assert!(
                    (n[a] - wall[a]).abs() < 1e-3,
                    "cap normal {n:?} on wall {wall:?} at {p:?}, top {top}"
                );
            }
        } else if wall[1] == 0.0 && (p[1] as f64 - top).abs() < 0.1 * h {
            seams += usize::from(count > 0);
            if count == 0 {
                assert!(n[1] > 0.99, "free-surface normal {n:?} at {p:?}");
            } else {
                // The seam, where the free surface meets a wall at a right angle: between the
                // two, never into the liquid (and at a corner of two walls, out of both).
                let out: f64 = (0..3).map(|a| n[a] * wall[a]).sum();
                let up = if count == 1 { 0.3 } else { -1e-6 };
                assert!(n[1] > up && out > -0.05, "seam normal {n:?} at {p:?}");
            }
        }
    }
    assert!(
        caps > 100 && seams > 10,
        "{caps} cap and {seams} seam vertices"
    );
}

/// One particle of a particle file: world position, velocity and id.
type ParticleRecord = ([f32; 3], [f32; 3], u32);

/// A particle file's records and the number flagged ballistic.
fn read_particles(data: &[u8]) -> (Vec<ParticleRecord>, usize) {
    let (h, body) = split_ply(data);
    let n = count(&h, "vertex");
    assert_eq!(body.len(), n * RECORD);
    let f = |o: usize| f32::from_le_bytes(body[o..o + 4].try_into().unwrap());
    let records = (0..n)
        .map(|i| {
            let o = i * RECORD;
            let id = u32::from_le_bytes(body[o + 29..o + 33].try_into().unwrap());
            (
                [f(o), f(o + 4), f(o + 8)],
                [f(o + 12), f(o + 16), f(o + 20)],
                id,
            )
        })
        .collect();
    let flagged = (0..n).filter(|i| body[i * RECORD + 28] == 1).count();
    (records, flagged)
}

/// Bytes per particle: seven floats, the ballistic flag and the id.
const RECORD: usize = 33;

#[test]
fn particle_files_hold_every_particle_with_its_flag_and_a_stable_id() {
    let mut sim = Simulation::new(repo_scene(
        "dam_break.toml",
        &[
            "solver.method=nbflip",
            "domain.resolution=48",
            "output.particles=true",
            "output.spray=true",
            "output.vdb=false",
        ],
    ))
    .unwrap();
    run_frames(&mut sim, 11);
    let dir = scratch("particles-ply");
    output::write_extras(&sim, &dir, (true, true)).unwrap();
    let before = std::fs::read(output::particles_path(
        &dir,
        "dam_break",
        output::file_number(&sim),
    ))
    .unwrap();
    run_frames(&mut sim, 1);
    output::write_extras(&sim, &dir, (true, true)).unwrap();
    let data = std::fs::read(output::particles_path(
        &dir,
        "dam_break",
        output::file_number(&sim),
    ))
    .unwrap();
    let (h, body) = split_ply(&data);
    assert!(h.iter().any(|l| l == "property uint id"), "{h:?}");
    assert!(
        h.iter().any(|l| l == "comment domain 0 0 0 1 0.5 0.25"),
        "{h:?}"
    );
    let p = sim.particles.as_ref().unwrap();
    let (records, flagged) = read_particles(&data);
    assert_eq!(records.len(), p.liquid_count() + p.spray.len());
    assert_eq!(flagged, p.spray.len());
    let time = format!("comment time {}", sim.time);
    assert!(h.contains(&time), "{h:?} lacks {time}");
    // The spray file holds the flagged particles, the same records, and nothing else.
    let spray = std::fs::read(output::spray_path(
        &dir,
        "dam_break",
        output::file_number(&sim),
    ))
    .unwrap();
    let (alone, all_flagged) = read_particles(&spray);
    assert!(
        !alone.is_empty(),
        "no spray twelve frames into the dam break"
    );
    assert_eq!(all_flagged, alone.len());
    assert!(alone[..] == records[records.len() - flagged..]);
    // Positions inside the tank, the radius in metres.
    for (x, _, _) in &records {
        assert!(
            (-0.01..=1.01).contains(&x[0])
                && (-0.01..=0.51).contains(&x[1])
                && (-0.01..=0.26).contains(&x[2])
        );
    }
    let radius = f32::from_le_bytes(body[24..28].try_into().unwrap());
    assert!((radius - p.radius * sim.domain.h() as f32).abs() < 1e-7);

    // Ids are unique in each frame; a particle in both frames is where its velocity took it
    // (numbering the particles afresh each frame would pair far-apart points).
    let (old, _) = read_particles(&before);
    let unique = |r: &[([f32; 3], [f32; 3], u32)]| {
        let mut ids: Vec<u32> = r.iter().map(|p| p.2).collect();
        ids.sort_unstable();
        ids.windows(2).all(|w| w[0] != w[1])
    };
    assert!(unique(&old) && unique(&records));
    let then: std::collections::HashMap<u32, ([f32; 3], [f32; 3])> =
        old.iter().map(|(x, v, id)| (*id, (*x, *v))).collect();
    let frame = 1.0 / sim.scene.time.fps as f32;
    let h = sim.domain.h() as f32;
    let mut kept = 0;
    for (x, v, id) in &records {
        if let Some((x0, v0)) = then.get(id) {
            kept += 1;
            let moved = (0..3).map(|a| (x[a] - x0[a]).powi(2)).sum::<f32>().sqrt();
            let speed = (0..3)
                .map(|a| v[a].powi(2).max(v0[a].powi(2)))
                .sum::<f32>()
                .sqrt();
            assert!(
                moved <= 1.5 * speed * frame + 2.0 * h,
                "id {id} moved {moved} m in a frame at {speed} m/s"
            );
        }
    }
    assert!(
        kept as f64 > 0.8 * old.len() as f64,
        "{kept} of {} particles kept their ids",
        old.len()
    );
}

#[test]
fn the_run_writes_meshes_and_particles_per_frame() {
    let dir = scratch("extras-run");
    run_default_scene(
        &dir,
        &[
            "--set",
            "output.mesh=true",
            "--set",
            "output.particles=true",
        ],
    );
    for f in [
        "dam_break.0002.ply",
        "dam_break.0002.particles.ply",
        "dam_break.0002.vdb",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
}

/// Mean angle (degrees) between the normals of triangles sharing an edge, over the free surface
/// (triangles farther than `margin` from the walls of the mesh's bounding box): how faceted the
/// surface is.
fn mean_dihedral(verts: &[[f32; 3]], tris: &[[u32; 3]], margin: f32) -> f64 {
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in verts {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let on_wall = |i: u32| {
        let p = verts[i as usize];
        (0..3).any(|a| p[a] - lo[a] < margin || hi[a] - p[a] < margin)
    };
    let tris: Vec<[u32; 3]> = tris
        .iter()
        .filter(|t| !t.iter().any(|&i| on_wall(i)))
        .copied()
        .collect();
    let tris = &tris[..];
    let normal = |t: &[u32; 3]| {
        let n = area_normal(verts, t);
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-30);
        n.map(|c| c / len)
    };
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    let angles: Vec<f64> = by_edge
        .values()
        .filter(|f| f.len() == 2)
        .map(|faces| {
            let (a, b) = (normal(&tris[faces[0]]), normal(&tris[faces[1]]));
            let cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            cos.clamp(-1.0, 1.0).acos().to_degrees()
        })
        .collect();
    angles.iter().sum::<f64>() / angles.len() as f64
}

#[test]
fn smoothing_what_is_written_evens_the_surface_and_keeps_its_volume() {
    // The dam break (EXNB-FLIP, obstacles) at 48 cells, 8 frames in: its crest is the particle
    // surface. Two steps, the default, off the simulated surface.
    let mut sim = Simulation::new(repo_scene(
        "dam_break.toml",
        &["domain.resolution=48", "output.mesh=true"],
    ))
    .unwrap();
    run_frames(&mut sim, 8);
    let phi_before = sim.grid.phi.clone();
    let mut measured = Vec::new();
    for steps in [0, 2] {
        sim.scene.output.smooth = steps;
        let m = output::surface_mesh(&sim);
        let tris = m.triangles.clone();
        let verts: Vec<[f32; 6]> = m
            .vertices
            .iter()
            .zip(&m.normals)
            .map(|(p, n)| [p[0], p[1], p[2], n[0], n[1], n[2]])
            .collect();
        assert_closed(&tris);
        measured.push((
            enclosed_volume(&verts, &tris),
            mean_dihedral(&m.vertices, &tris, 1.5 * sim.domain.h() as f32),
        ));
    }
    let [(v0, rough0), (v2, rough2)] = measured[..] else {
        unreachable!()
    };
    eprintln!(
        "mesh volume {v0:.6} -> {v2:.6} m³ ({:+.3} %), mean dihedral {rough0:.2}° -> {rough2:.2}°",
        100.0 * (v2 / v0 - 1.0)
    );
    // Measured: −0.015 %, 1.33° -> 0.87°.
    assert!((v2 / v0 - 1.0).abs() < 1e-3, "volume {v0} -> {v2}");
    assert!(
        rough2 < 0.75 * rough0,
        "mean dihedral {rough0}° -> {rough2}°"
    );
    // Output only: the simulation's level set is untouched.
    assert!(sim.grid.phi.tiles() == phi_before.tiles());
}

/// `output.smooth` at its limit never loses what the run holds: a 0.3 m square sheet 1.5 cells
/// thick (32 cells, EXNB-FLIP), three frames into its fall, smoothed by 20 steps is written with
/// the run's volume and a surface (the flow stops before it would erase the sheet), where 16 to
/// 20 steps wrote nothing.
#[test]
fn the_strongest_smoothing_keeps_a_thin_sheet() {
    let toml = r#"
        name = "sheet"
        [domain]
        resolution = 32
        ceiling = true
        [solver]
        method = "exnb"
        [output]
        smooth = 20
        [[liquid]]
        shape = "box"
        min = [0.35, 0.41, 0.35]
        max = [0.65, 0.456875, 0.65]
        "#;
    let mut sim = Simulation::new(scene(toml, &[])).unwrap();
    run_frames(&mut sim, 3);
    let held = sim.liquid_volume();
    let written = output::written_level_set(&sim);
    let g = &sim.grid;
    let v = exnb::levelset::liquid_volume(&g.topology, &sim.domain, &written, None);
    assert!(held > 0.002, "{held}");
    assert!((v / held - 1.0).abs() < 0.01, "written {v} m³ of {held}");
    assert!(!output::surface_mesh(&sim).triangles.is_empty());
}

/// `output.smooth` at its limit erases no piece beside a larger one: a drop of 2.2 cells' radius
/// above a pool (level set, 32 cells), smoothed by 20 steps, is still written (a quarter of it:
/// the flow stops once the surface has moved a cell inward past a liquid cell, and the volume
/// shift is the whole surface's). The whole volume is no guard here: the pool's surface gives
/// back what the drop loses (before, the drop was written empty).
#[test]
fn the_strongest_smoothing_keeps_a_small_drop_beside_a_pool() {
    let toml = r#"
        name = "drop"
        [domain]
        resolution = 32
        ceiling = true
        [solver]
        method = "levelset"
        [output]
        smooth = 20
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, 0.2, 1.1]
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.6, 0.5]
        radius = 0.06875
        "#;
    let sim = Simulation::new(scene(toml, &[])).unwrap();
    let g = &sim.grid;
    let above = |phi: &exnb::grid::Field<f32>| {
        let h = sim.domain.h();
        let mut v = 0.0;
        for s in 0..g.topology.len() {
            let o = exnb::grid::tile_origin(g.topology.coord(s));
            for (n, c) in exnb::grid::tile_voxels(o) {
                if (c[1] as f64 + 0.5) * h > 0.4 {
                    v += (0.5 - phi.tile(s)[n] as f64 / h).clamp(0.0, 1.0) * h.powi(3);
                }
            }
        }
        v
    };
    let held = above(&g.phi);
    let written = above(&output::written_level_set(&sim));
    assert!(held > 1e-4, "{held}");
    assert!(
        written > 0.2 * held,
        "the drop is written with {written} m³ of {held}"
    );
}

/// Triangle `t`'s normal, twice its area long (f64, from the f32 positions).
fn area_normal(verts: &[[f32; 3]], t: &[u32; 3]) -> [f64; 3] {
    let p = t.map(|i| verts[i as usize].map(f64::from));
    let e1 = [0, 1, 2].map(|a| p[1][a] - p[0][a]);
    let e2 = [0, 1, 2].map(|a| p[2][a] - p[0][a]);
    [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ]
}

/// The area-weighted mean of each vertex's triangles' normals (unit).
fn faces_mean(verts: &[[f32; 3]], tris: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut sum = vec![[0.0f64; 3]; verts.len()];
    for t in tris {
        let n = area_normal(verts, t);
        for &i in t {
            for a in 0..3 {
                sum[i as usize][a] += n[a];
            }
        }
    }
    sum.into_iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                n.map(|c| c / len)
            } else {
                n
            }
        })
        .collect()
}

/// A film two thirds of a cell thick pressed against the x = 0 wall, and a pool filling the
/// bottom of the box from wall to wall (level set, 32 cells, mesh at 1 and 2 samples per cell):
/// no vertex lies outside the box, and every vertex normal is within 60° of its triangles' mean
/// normal. Before, the lattice's diagonal crossings put vertices up to half a cell past the
/// walls, and on the film φ's gradient (its stencil clamped at the wall) pointed into the liquid.
#[test]
fn a_film_on_a_wall_meshes_inside_the_box_with_outward_normals() {
    let toml = r#"
        name = "film"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 32
        [solver]
        method = "levelset"
        [[liquid]]
        shape = "box"
        min = [-0.1, 0.3, 0.2]
        max = [0.02, 0.9, 0.8]
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, 0.2, 1.1]
        "#;
    for sub in [1, 2] {
        let sim =
            Simulation::new(scene(toml, &[&format!("output.mesh_resolution={sub}")])).unwrap();
        let m = output::surface_mesh(&sim);
        assert!(m.triangles.len() > 500, "{} triangles", m.triangles.len());
        let eps = 1e-5;
        let outside = m
            .vertices
            .iter()
            .filter(|p| p.iter().any(|&c| !(-eps..=1.0 + eps).contains(&c)))
            .count();
        assert_eq!(outside, 0, "sub {sub}: {outside} vertices outside the box");
        // The film is there: vertices within a cell of the wall, above the pool.
        let film = m
            .vertices
            .iter()
            .filter(|p| p[0] < 1.0 / 32.0 && p[1] > 0.35 && p[1] < 0.85)
            .count();
        assert!(film > 50, "sub {sub}: {film} film vertices");
        // Vertices whose triangles all have no area (along the box's edges, where two caps
        // meet) are never shaded, and have no faces' normal to be measured against.
        let mean = faces_mean(&m.vertices, &m.triangles);
        let off = m
            .normals
            .iter()
            .zip(&mean)
            .filter(|(n, f)| {
                let c: f64 = (0..3).map(|a| n[a] as f64 * f[a]).sum();
                **f != [0.0; 3] && c < 0.5 - 1e-4
            })
            .count();
        eprintln!("sub {sub}: {film} film vertices, {off} normals over 60° off their faces");
        assert_eq!(off, 0, "sub {sub}: {off} normals over 60° off their faces");
    }
}

/// A mesh frame carries each vertex's velocity (`vx vy vz`, m/s) for motion blur: a ball thrown
/// at (1.5, −0.5, 0.25) m/s, written at its start, gives that velocity at every vertex.
#[test]
fn a_mesh_frame_carries_the_velocity_of_its_vertices() {
    let toml = r#"
        name = "thrown"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 32
        [solver]
        method = "levelset"
        [output]
        mesh = true
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.5, 0.5]
        radius = 0.2
        velocity = [1.5, -0.5, 0.25]
        "#;
    let sim = Simulation::new(scene(toml, &[])).unwrap();
    let dir = scratch("mesh-velocity");
    output::write_extras(&sim, &dir, (true, true)).unwrap();
    let data = std::fs::read(output::mesh_path(&dir, "thrown", output::file_number(&sim))).unwrap();
    let (h, _) = split_ply(&data);
    assert_eq!(vertex_properties(&h)[6..], ["vx", "vy", "vz"]);
    let (verts, tris) = read_mesh_records(&data);
    assert_closed(&tris);
    let worst = verts
        .iter()
        .map(|v| {
            let d = [v[6] - 1.5, v[7] + 0.5, v[8] - 0.25];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
        .fold(0.0f32, f32::max);
    assert!(
        worst < 1e-3,
        "a vertex's velocity is {worst} m/s off the ball's"
    );
}

/// A crown's rim stand-in: a cylindrical wall a cell thick (outer radius 0.3 m, inner 0.269 m,
/// 32 cells a metre, level set at t = 0). Sampled once a cell, the wall's cross-section repeats
/// with the cells around it, and marching tetrahedra draw it as rows of facets. The relaxed mesh
/// (`output.mesh_relax`, its default 6) is smoother and still on the wall: every vertex within
/// half a cell of the analytic surface, on average within 0.02 cells as near as the unrelaxed
/// mesh, the same enclosed volume to 1 %, closed. Measured: mean dihedral 11.0° → 6.1°, volume
/// +0.7 %, mean distance 0.133 → 0.147 cells, worst 0.496 both.
#[test]
fn relaxing_the_mesh_smooths_a_thin_rim_and_keeps_it_on_the_surface() {
    let toml = r#"
        name = "rim"
        [domain]
        resolution = 32
        [solver]
        method = "levelset"
        [output]
        mesh = true
        [[liquid]]
        shape = "cylinder"
        from = [0.5, 0.3, 0.5]
        to = [0.5, 0.6, 0.5]
        radius = 0.3
        [[liquid]]
        shape = "cylinder"
        from = [0.5, 0.2, 0.5]
        to = [0.5, 0.7, 0.5]
        radius = 0.269
        subtract = true
        "#;
    let h = 1.0 / 32.0;
    let mut measured = Vec::new();
    for relax in ["0", "6"] {
        let sim = Simulation::new(scene(toml, &[&format!("output.mesh_relax={relax}")])).unwrap();
        let m = output::surface_mesh(&sim);
        assert_closed(&m.triangles);
        let verts: Vec<[f32; 6]> = m
            .vertices
            .iter()
            .zip(&m.normals)
            .map(|(p, n)| [p[0], p[1], p[2], n[0], n[1], n[2]])
            .collect();
        // Distance (cells) to the nearer wall face, for vertices on the walls away from the
        // rim's top and bottom (the dihedral too: their edges are the rim's own).
        let off: Vec<f64> = m
            .vertices
            .iter()
            .filter(|p| p[1] > 0.33 && p[1] < 0.57)
            .map(|p| {
                let r = ((p[0] as f64 - 0.5).powi(2) + (p[2] as f64 - 0.5).powi(2)).sqrt();
                (r - 0.3).abs().min((r - 0.269).abs()) / h
            })
            .collect();
        let mean_off = off.iter().sum::<f64>() / off.len() as f64;
        let worst_off = off.iter().copied().fold(0.0, f64::max);
        measured.push((
            enclosed_volume(&verts, &m.triangles),
            mean_dihedral(&m.vertices, &m.triangles, h as f32),
            mean_off,
            worst_off,
        ));
    }
    let [(v0, rough0, mean0, worst0), (v3, rough3, mean3, worst3)] = measured[..] else {
        unreachable!()
    };
    eprintln!(
        "rim: volume {v0:.6} -> {v3:.6} m³, mean dihedral {rough0:.2}° -> {rough3:.2}°, \
         off the wall mean {mean0:.3} -> {mean3:.3} cells, worst {worst0:.3} -> {worst3:.3}"
    );
    assert!(
        rough3 < 0.7 * rough0,
        "mean dihedral {rough0}° -> {rough3}°"
    );
    assert!((v3 / v0 - 1.0).abs() < 0.01, "volume {v0} -> {v3}");
    assert!(
        mean3 <= mean0 + 0.02,
        "mean distance {mean0} -> {mean3} cells"
    );
    assert!(worst3 < 0.5, "a relaxed vertex {worst3} cells off the wall");
}

/// Pieces that appear and vanish between consecutive mesh frames, as `tools/mesh_check.py`
/// counts them (each piece followed by its vertices' velocities).
fn blinks(files: &[std::path::PathBuf]) -> u32 {
    let out = std::process::Command::new("python3")
        .arg(repo_path("tools/mesh_check.py"))
        .args(files)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let count = |line: &str, key: &str| -> u32 {
        let Some(at) = line.find(&format!("\"{key}\": ")) else {
            return 0;
        };
        let rest = &line[at + key.len() + 4..];
        rest[..rest.find([',', '}']).unwrap()]
            .trim()
            .parse()
            .unwrap()
    };
    text.lines()
        .map(|l| count(l, "appeared") + count(l, "vanished"))
        .sum()
}

/// The obstacle course at 64, frames 12 to 17: the splash off the ramp throws drops the grid
/// cannot hold. With every piece kept (`output.mesh_min_piece = 0`) specks of hundredths of a
/// cell come and go between frames; the default leaves out pieces under half a cell³, and the
/// mesh blinks a quarter as often or less. Measured: 23 pieces appearing or vanishing over the
/// five frame changes with every piece kept, 3 by default (at 96: 34 and 5 over frames 13–16).
#[test]
fn specks_are_left_out_so_few_pieces_blink_in_a_splash() {
    let mut sim = Simulation::new(repo_scene(
        "obstacle_course.toml",
        &["domain.resolution=64", "output.mesh=true"],
    ))
    .unwrap();
    run_frames(&mut sim, 11);
    let (all, kept) = (scratch("blink-all"), scratch("blink-default"));
    let mut files = (Vec::new(), Vec::new());
    for _ in 0..6 {
        run_frames(&mut sim, 1);
        let n = output::file_number(&sim);
        for (dir, min, list) in [(&all, 0.0, &mut files.0), (&kept, 0.5, &mut files.1)] {
            sim.scene.output.mesh_min_piece = min;
            output::write_extras(&sim, dir, (true, true)).unwrap();
            list.push(output::mesh_path(dir, "obstacle_course", n));
        }
    }
    let (every, default) = (blinks(&files.0), blinks(&files.1));
    eprintln!("pieces appearing or vanishing: {every} with every piece kept, {default} by default");
    assert!(
        every >= 10,
        "only {every} blinks with every piece kept: the test shows nothing"
    );
    assert!(
        4 * default <= every,
        "{default} blinks by default against {every}"
    );
}

/// Smoothing the written surface is not stopped by the level set inside obstacles: there the
/// liquid's surface is extended into the solid (`output.surface_walls = "extend"`), with kinks
/// the flow moves more than a cell in a step, and counting those cells as liquid thinning away
/// stopped the obstacle course's smoothing before its first step in every frame (at 96: "stopped
/// after 0 steps" for the initial state onwards). Its first frames now take both default steps.
#[test]
fn smoothing_reads_obstacles_as_no_liquid() {
    let dir = scratch("smooth-obstacles");
    let out = exnb_run(&[
        "run",
        &repo_path("scenes/obstacle_course.toml")
            .display()
            .to_string(),
        "--resolution",
        "96",
        "--frames",
        "1",
        "--quiet",
        "--set",
        "output.checkpoint_every=0",
        "--out",
        &dir.display().to_string(),
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(
        !out.stderr.contains("stopped after"),
        "smoothing stopped early: {}",
        out.stderr
    );
}
