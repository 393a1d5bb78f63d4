//! What a frame writes: OpenVDB grids built from the simulation's tiles (each active tile becomes
//! a leaf), encoded by `io::vdb` and written atomically as `OUT/<scene>.<frame>.vdb`.

use crate::grid::{local_coord, tile_origin, Coord, Field, Topology};
use crate::io::vdb::{self, AnyGrid, GridClass, Leaf, Meta, VdbGrid};
use crate::io::write_atomic;
use crate::sim::params::{SurfaceWalls, UpAxis};
use crate::sim::Simulation;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The grids `output.grids` may name, in the order a frame file holds them.
pub const GRID_NAMES: [&str; 6] = ["surface", "vel", "pressure", "theta", "heat", "collision"];

/// Path of file number `frame`'s volume file (see [`file_number`]).
pub fn frame_path(out: &Path, scene: &str, frame: u32) -> PathBuf {
    out.join(format!("{scene}.{frame:04}.vdb"))
}

/// The grids of the current state that the scene asks for and the method produces, in the
/// file's order.
pub fn frame_grids(sim: &Simulation) -> Vec<AnyGrid> {
    GRID_NAMES
        .iter()
        .filter_map(|name| frame_grid(sim, name))
        .collect()
}

/// Grid `name` of the current state, if the scene asks for it and the method produces it (one
/// at a time, so a writer need not hold every grid at once).
pub fn frame_grid(sim: &Simulation, name: &str) -> Option<AnyGrid> {
    let want = sim.scene.output.grids.iter().any(|g| g == name);
    match name {
        "surface" if want => Some(AnyGrid::Float(surface_grid(sim))),
        "vel" if want => Some(AnyGrid::Vec3(velocity_grid(sim))),
        "pressure" if want => Some(AnyGrid::Float(pressure_grid(sim))),
        "theta" if want => sim
            .theta()
            .map(|t| AnyGrid::Float(scalar_grid(sim, "theta", t, GridClass::FogVolume))),
        "heat" if want => sim
            .grid_heat()
            .map(|h| AnyGrid::Float(scalar_grid(sim, "heat", &h, GridClass::Unknown))),
        // Static obstacles on request, once, in the first frame; a moving obstacle in every
        // frame, asked for or not: it is the animated geometry a renderer needs beside the
        // liquid.
        "collision" => {
            let moving = sim.solids.any_moving();
            let first = want && sim.frame <= 1;
            (!sim.solids.is_empty() && (first || moving))
                .then(|| AnyGrid::Float(collision_grid(sim)))
        }
        _ => None,
    }
}

/// The obstacles' own narrow-band level set ([`crate::solids::surface_tiles`]), whole wherever
/// the liquid is: node distances, node (i,j,k) at the domain's origin + (i,j,k)·h. Rank 0 of a
/// distributed run writes it all (every rank knows the obstacles; the others add nothing).
fn collision_grid(sim: &Simulation) -> VdbGrid<f32> {
    let bg = sim.grid.band;
    let mut grid = grid_frame(sim, "collision", GridClass::LevelSet, bg);
    grid.translation = sim.domain.transform.origin;
    if sim.halo().rank().0 != 0 {
        return grid;
    }
    let (band, inside) =
        crate::solids::surface_tiles(&sim.solids, &sim.domain, sim.solids.time, bg as f64);
    let blocks: Vec<Block> = (band.par_iter())
        .map(|(t, v)| level_set_block(tile_origin(*t), v, &|_| true, bg))
        .collect();
    for (leaf, tile) in blocks {
        grid.leaves.extend(leaf);
        grid.tiles.extend(tile.map(|o| (o, -bg)));
    }
    grid.tiles
        .extend(inside.iter().map(|&t| (tile_origin(t), -bg)));
    grid
}

/// Encodes the current state's grids as one OpenVDB file.
pub fn encode_frame(sim: &Simulation) -> Vec<u8> {
    let o = &sim.scene.output;
    vdb::encode_file(&frame_grids(sim), o.compression, o.half, uuid_seed(sim))
}

/// Whether the frame's OpenVDB file can be assembled from the ranks' own encoded leaves (see
/// [`encode_frame_shared`]): every grid but `heat` (whose blurs need the whole state).
pub fn can_share_frame(sim: &Simulation) -> bool {
    !sim.scene.output.grids.iter().any(|g| g == "heat")
}

/// The current state's OpenVDB file, on rank 0 of a distributed run (`None` on the others),
/// without gathering the state: each rank encodes and deflates the leaves of its own tiles, and
/// rank 0 receives them and assembles the file (the same bytes as [`encode_frame`] of the
/// gathered state). Collective.
pub fn encode_frame_shared(sim: &Simulation) -> Option<Vec<u8>> {
    let (d, mine) = frame_share(sim);
    let parts = sim.gather_to_root(&mine)?;
    // Every part is this run's own, just encoded: one that does not decode is a bug.
    Some(vdb::assemble(d, &parts).expect("every rank's frame part decodes"))
}

/// The current frame's grids as described for its file, and this rank's share of their leaves
/// (see [`vdb::assemble`]).
pub fn frame_share(sim: &Simulation) -> (vdb::Described, Vec<u8>) {
    let o = &sim.scene.output;
    let grids = frame_grids(sim);
    let mine = vdb::encode_share(&grids, o.compression, o.half);
    let described = vdb::described(&grids, o.compression, o.half, uuid_seed(sim));
    (described, mine)
}

/// The seed of the current frame file's UUID (the same for every rank and every way of writing).
pub fn uuid_seed(sim: &Simulation) -> u64 {
    (sim.frame as u64) ^ hash(&sim.scene.name)
}

/// The stem of frame file number `frame`'s parts (see [`crate::io::parts`]): its file name.
pub fn frame_stem(scene: &str, frame: u32) -> String {
    format!("{scene}.{frame:04}.vdb")
}

/// Writes the current state as frame `sim.frame` (the frame just completed) and returns its size.
pub fn write_frame(sim: &Simulation, out: &Path) -> std::io::Result<usize> {
    let bytes = encode_frame(sim);
    write_atomic(&frame_path(out, &sim.scene.name, file_number(sim)), &bytes)?;
    Ok(bytes.len())
}

/// The number in the current frame's file names (`output.start_frame` plus the frame).
pub fn file_number(sim: &Simulation) -> u32 {
    sim.scene.output.file_number(sim.frame)
}

/// Path of file number `frame`'s surface mesh.
pub fn mesh_path(out: &Path, scene: &str, frame: u32) -> PathBuf {
    out.join(format!("{scene}.{frame:04}.ply"))
}

/// Path of file number `frame`'s particle cloud.
pub fn particles_path(out: &Path, scene: &str, frame: u32) -> PathBuf {
    out.join(format!("{scene}.{frame:04}.particles.ply"))
}

/// Path of file number `frame`'s spray (its ballistic particles alone).
pub fn spray_path(out: &Path, scene: &str, frame: u32) -> PathBuf {
    out.join(format!("{scene}.{frame:04}.spray.ply"))
}

/// The surface mesh of the current state, in world coordinates (the files' axes).
pub fn surface_mesh(sim: &Simulation) -> crate::mesh::Mesh {
    let g = &sim.grid;
    let mut m = crate::mesh::extract(
        &g.topology,
        &sim.domain,
        &written_level_set(sim),
        crate::mesh::Settings {
            samples: sim.scene.output.mesh_resolution,
            relax: sim.scene.output.mesh_relax,
            min_piece: sim.scene.output.mesh_min_piece,
        },
    );
    m.velocities = vertex_velocities(sim, &m.vertices);
    let t = &sim.domain.transform;
    let up = sim.scene.output.up;
    for v in &mut m.vertices {
        *v = to_file_axes(up, t.index_to_world(v.map(f64::from))).map(|x| x as f32);
    }
    for v in m.normals.iter_mut().chain(&mut m.velocities) {
        *v = to_file_axes_f32(up, *v);
    }
    m
}

/// The grid velocity (m/s) at each vertex (index space), read within the domain's cells: the
/// motion a renderer blurs a mesh frame with. Air within a few cells of the surface holds the
/// liquid's velocity extended, so a vertex reads the liquid it bounds.
fn vertex_velocities(sim: &Simulation, vertices: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let g = &sim.grid;
    let last = sim.domain.cells.map(|c| (c - 1) as f32);
    vertices
        .par_iter()
        .map(|v| {
            let p: [f32; 3] = std::array::from_fn(|a| v[a].clamp(0.0, last[a]));
            let slot = (g.topology)
                .slot(crate::grid::tile_of(crate::particles::cell_of(p)))
                .unwrap_or(0);
            crate::advect::VelocitySampler::new(&g.vel, &g.topology, slot).at(p)
        })
        .collect()
}

/// Writes the frame's mesh (with `mesh`) and particle files (with `clouds`) where the scene asks
/// for them; returns bytes written.
pub fn write_extras(
    sim: &Simulation,
    out: &Path,
    (mesh, clouds): (bool, bool),
) -> std::io::Result<usize> {
    let o = &sim.scene.output;
    let mut bytes = 0;
    if o.mesh && mesh {
        let m = surface_mesh(sim);
        let velocities = (m.velocities.len() == m.vertices.len()).then_some(&m.velocities[..]);
        let data = crate::io::ply::mesh(
            framing(sim),
            &m.vertices,
            &m.normals,
            velocities,
            &m.triangles,
        );
        write_atomic(&mesh_path(out, &sim.scene.name, file_number(sim)), &data)?;
        bytes += data.len();
    }
    if let (true, Some(p)) = (o.particles && clouds, &sim.particles) {
        let data = particle_cloud(sim, p, true);
        write_atomic(
            &particles_path(out, &sim.scene.name, file_number(sim)),
            &data,
        )?;
        bytes += data.len();
    }
    if let (true, Some(p)) = (o.spray && clouds, &sim.particles) {
        let data = particle_cloud(sim, p, false);
        write_atomic(&spray_path(out, &sim.scene.name, file_number(sim)), &data)?;
        bytes += data.len();
    }
    Ok(bytes)
}

/// A particle PLY of the spray (ballistic particles) and, with `liquid`, every liquid particle
/// before it, in the files' axes.
fn particle_cloud(sim: &Simulation, p: &crate::particles::Particles, liquid: bool) -> Vec<u8> {
    let t = &sim.domain.transform;
    let up = sim.scene.output.up;
    let world =
        |q: &[f32; 3]| to_file_axes(up, t.index_to_world(q.map(f64::from))).map(|x| x as f32);
    let file_vel = |v: &[f32; 3]| to_file_axes_f32(up, *v);
    let n = if liquid { p.liquid_count() } else { 0 } + p.spray.len();
    let mut pos = Vec::with_capacity(n);
    let mut vel = Vec::with_capacity(n);
    let mut ballistic = Vec::with_capacity(n);
    let mut ids = Vec::with_capacity(if p.with_ids { n } else { 0 });
    if liquid {
        for b in &p.buckets {
            pos.extend(b.pos.iter().map(world));
            vel.extend(b.vel.iter().map(file_vel));
            ballistic.extend(std::iter::repeat_n(false, b.len()));
            ids.extend_from_slice(&b.id);
        }
    }
    pos.extend(p.spray.pos.iter().map(world));
    vel.extend(p.spray.vel.iter().map(file_vel));
    ballistic.extend(std::iter::repeat_n(true, p.spray.len()));
    ids.extend_from_slice(&p.spray.id);
    let radius = p.radius * t.voxel_size as f32;
    let ids = p.with_ids.then_some(&ids[..]);
    crate::io::ply::particles(framing(sim), &pos, &vel, radius, &ballistic, ids)
}

/// This rank's share of a particle file (`liquid`: the liquid particles' file, else the spray's):
/// its spray as (order key, record) and, with `liquid`, per owned tile its coordinates, its
/// particle count and their records (see [`assemble_particles`]).
pub fn particle_share(sim: &Simulation, liquid: bool) -> Vec<u8> {
    let Some(p) = &sim.particles else {
        return 0u64.to_le_bytes().to_vec();
    };
    let t = &sim.domain.transform;
    let up = sim.scene.output.up;
    let radius = p.radius * t.voxel_size as f32;
    let record = |x: &[f32; 3], v: &[f32; 3], ballistic: bool, id: Option<u64>, out: &mut _| {
        let world = to_file_axes(up, t.index_to_world(x.map(f64::from))).map(|c| c as f32);
        let moving = (world, to_file_axes_f32(up, *v), radius);
        crate::io::ply::particle_record(moving, ballistic, id, out);
    };
    let s = &p.spray;
    let sprayed = s.len() * (24 + crate::io::ply::particle_record_bytes(p.with_ids));
    let mut out = (sprayed as u64).to_le_bytes().to_vec();
    for i in 0..s.len() {
        let k = s.key[i];
        for w in [k.spill, k.tile, k.index] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        record(&s.pos[i], &s.vel[i], true, s.id.get(i).copied(), &mut out);
    }
    if !liquid {
        return out;
    }
    let halo = sim.halo();
    for (slot, b) in p.buckets.iter().enumerate() {
        if !halo.owns(slot) || b.is_empty() {
            continue;
        }
        for c in sim.grid.topology.coord(slot) {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&(b.len() as u64).to_le_bytes());
        for i in 0..b.len() {
            record(&b.pos[i], &b.vel[i], false, b.id.get(i).copied(), &mut out);
        }
    }
    out
}

/// What every share of a particle file goes with: the file's framing and whether it has ids.
pub fn particle_description(sim: &Simulation) -> Vec<u8> {
    let mut d = framing(sim).to_bytes();
    d.push(sim.particles.as_ref().is_some_and(|p| p.with_ids) as u8);
    d
}

/// The particle file of `description` and every rank's share ([`particle_share`]; `liquid`: the
/// liquid particles' file, else the spray's): the liquid particles tile by tile in the tiles'
/// order, then the spray in key order, as one process writes it.
pub fn assemble_particles(
    description: &[u8],
    shares: &[impl AsRef<[u8]>],
    liquid: bool,
) -> Result<Vec<u8>, crate::io::FormatError> {
    let bad = |what: &str| crate::io::corrupt!("a particle file's {what}");
    let (framing, ids) = match description.split_last() {
        Some((&ids, f)) if ids <= 1 => (crate::io::ply::Framing::from_bytes(f), ids == 1),
        _ => (None, false),
    };
    let framing = framing.ok_or_else(|| bad("description"))?;
    let rec = crate::io::ply::particle_record_bytes(ids);
    let (mut tiles, mut sprayed) = (Vec::new(), Vec::new());
    for share in shares {
        let mut r = crate::io::bytes::ByteReader::new(share.as_ref());
        let n = usize::try_from(r.u64("a share's spray length")?).unwrap_or(usize::MAX);
        let spray = r.take(n, "a share's spray")?;
        if n % (24 + rec) != 0 {
            return Err(bad("spray cut short"));
        }
        for c in spray.chunks_exact(24 + rec) {
            let w = |k: usize| u64::from_le_bytes(c[8 * k..8 * k + 8].try_into().unwrap());
            sprayed.push(((w(0), w(1), w(2)), &c[24..]));
        }
        if r.remaining() > 0 && !liquid {
            return Err(bad("spray file holding liquid particles"));
        }
        while r.remaining() > 0 {
            let t = [r.i32("a tile")?, r.i32("a tile")?, r.i32("a tile")?];
            let n = r.u64("a tile's particle count")?;
            let bytes = usize::try_from(n).ok().and_then(|n| n.checked_mul(rec));
            let records = r.take(bytes.unwrap_or(usize::MAX), "a tile's particles")?;
            tiles.push((t, records));
        }
    }
    // The ballistic flag (after the 7 floats): 0 for liquid particles, 1 for the spray.
    let flagged = |records: &[u8], f: u8| records.chunks_exact(rec).all(|c| c[28] == f);
    if !tiles.iter().all(|t| flagged(t.1, 0)) || !sprayed.iter().all(|s| flagged(s.1, 1)) {
        return Err(bad("particles with a wrong ballistic flag"));
    }
    tiles.sort_unstable_by_key(|t| t.0);
    sprayed.sort_unstable_by_key(|s| s.0);
    if tiles.windows(2).any(|w| w[0].0 == w[1].0) || sprayed.windows(2).any(|w| w[0].0 == w[1].0) {
        return Err(bad("parts holding a tile or a spray particle twice"));
    }
    let mut records = Vec::new();
    tiles.iter().for_each(|t| records.extend_from_slice(t.1));
    sprayed.iter().for_each(|s| records.extend_from_slice(s.1));
    Ok(crate::io::ply::particles_from_records(
        framing, ids, &records,
    ))
}

/// The domain's corners (m) in the files' axes (`output.up`), whether z is up there, and the
/// frame's time.
fn framing(sim: &Simulation) -> crate::io::ply::Framing {
    let lo = sim.domain.transform.origin;
    let size = sim.domain.size();
    let hi: [f64; 3] = std::array::from_fn(|a| lo[a] + size[a]);
    let up = sim.scene.output.up;
    let (a, b) = (to_file_axes(up, lo), to_file_axes(up, hi));
    let z_up = up.rotation().is_some();
    crate::io::ply::Framing {
        lo: std::array::from_fn(|i| a[i].min(b[i])),
        hi: std::array::from_fn(|i| a[i].max(b[i])),
        z_up,
        time: sim.time,
    }
}

/// A position or vector of the simulation's world in the files' axes (`output.up`).
pub fn to_file_axes(up: UpAxis, v: [f64; 3]) -> [f64; 3] {
    match up.rotation() {
        None => v,
        Some(r) => std::array::from_fn(|i| (0..3).map(|j| r[i][j] * v[j]).sum()),
    }
}

/// [`to_file_axes`] for f32 triples.
fn to_file_axes_f32(up: UpAxis, v: [f32; 3]) -> [f32; 3] {
    to_file_axes(up, v.map(f64::from)).map(|x| x as f32)
}

fn hash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

fn metadata(sim: &Simulation) -> Vec<(String, Meta)> {
    let crate::io::ply::Framing { lo, hi, .. } = framing(sim);
    vec![
        (
            "creator".into(),
            Meta::Str(format!("exnb {}", env!("CARGO_PKG_VERSION"))),
        ),
        ("frame".into(), Meta::Int(file_number(sim) as i32)),
        ("time".into(), Meta::Double(sim.time)),
        ("method".into(), Meta::Str(sim.method().name().into())),
        ("scene".into(), Meta::Str(sim.scene.name.clone())),
        // The simulation box's corners in metres: a renderer frames the domain from them.
        ("domain_min".into(), Meta::Vec3d(lo)),
        ("domain_max".into(), Meta::Vec3d(hi)),
        // The files' up axis (`output.up`): y as simulated, or z.
        (
            "up_axis".into(),
            Meta::Str(sim.scene.output.up.name().into()),
        ),
    ]
}

fn grid_frame<T: vdb::VdbValue>(
    sim: &Simulation,
    name: &str,
    class: GridClass,
    bg: T,
) -> VdbGrid<T> {
    let t = &sim.domain.transform;
    VdbGrid {
        name: name.into(),
        class,
        background: bg,
        leaves: Vec::new(),
        tiles: Vec::new(),
        voxel_size: t.voxel_size,
        // Voxel (i,j,k)'s centre, exactly where the simulation has cell (i,j,k).
        translation: t.voxel_center([0, 0, 0]),
        rotation: sim.scene.output.up.rotation(),
        metadata: metadata(sim),
        vector_type: None,
    }
}

/// The level set: signed distance in metres, active in the band |φ| < background (the band the
/// simulation keeps), inactive values exactly ±background, interior tiles as −background tiles.
pub fn surface_grid(sim: &Simulation) -> VdbGrid<f32> {
    let t = sim.domain.transform.voxel_center([0, 0, 0]);
    let beyond_walls = sim.scene.output.surface_walls == SurfaceWalls::Extend;
    level_set_grid(sim, "surface", &written_level_set(sim), t, beyond_walls)
}

/// The liquid's level set as frames write it (the `surface` grid and the mesh): extended into
/// obstacles with `surface_walls = "extend"`, then smoothed by `output.smooth` steps of
/// mean-curvature flow with its volume restored. The simulation's own φ is never changed.
/// Collective.
pub fn written_level_set(sim: &Simulation) -> std::borrow::Cow<'_, Field<f32>> {
    let o = &sim.scene.output;
    let mut phi = match o.surface_walls {
        SurfaceWalls::Extend if sim.grid.solid.is_some() => {
            std::borrow::Cow::Owned(extended_into_obstacles(sim))
        }
        _ => std::borrow::Cow::Borrowed(&sim.grid.phi),
    };
    if o.smooth > 0 {
        let g = &sim.grid;
        let done = crate::levelset::smooth(
            &g.topology,
            &sim.domain,
            phi.to_mut(),
            g.band,
            g.solid.as_ref(),
            o.smooth,
            sim.halo(),
        );
        if done.steps < o.smooth && sim.halo().rank().0 == 0 {
            eprintln!(
                "warning: frame {}: `output.smooth` = {} stopped after {} steps: another would have thinned liquid away (a sheet, a small piece) further than the volume shift can give back; the frame keeps the run's volume",
                file_number(sim), o.smooth, done.steps
            );
        }
    }
    phi
}

/// The liquid's level set with the cells inside obstacles taken from the liquid beside them
/// (extended a cell per layer across the band's width), so that a mesher closes the liquid
/// against an obstacle's surface rather than along whatever the solid's cells held. Collective.
fn extended_into_obstacles(sim: &Simulation) -> Field<f32> {
    let g = &sim.grid;
    let mut phi = g.phi.clone();
    if let Some(solid) = &g.solid {
        let topo = &g.topology;
        // Known everywhere on the tiles but in the solid; nothing beyond them is a source (past
        // a wall it would be the background's air, a pocket of air under an obstacle's foot).
        let mut ok = Field::new(topo, crate::grid::BLOCKED);
        ok.fill(1);
        ok.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let nodes = solid.neighborhood(topo, s);
                for (n, v) in t.iter_mut().enumerate() {
                    if crate::levelset::cell_in_solid(&nodes, n) {
                        *v = 0;
                    }
                }
            });
        let layers = (g.band / sim.domain.h() as f32).ceil() as u32 + 1;
        crate::grid::extend(topo, &mut phi, &mut ok, layers, sim.halo());
    }
    phi
}

/// A level set on the tiles (signed distance in metres), active within the band, translated so
/// that voxel (0,0,0) sits at `translation`. With `beyond_walls`, the band continues a tile past
/// each closed wall, every voxel there taking the value of the nearest cell inside (constant
/// along the wall's normal).
fn level_set_grid(
    sim: &Simulation,
    name: &str,
    field: &Field<f32>,
    translation: [f64; 3],
    beyond_walls: bool,
) -> VdbGrid<f32> {
    let g = &sim.grid;
    let bg = g.band;
    let topo = &g.topology;
    let halo = sim.halo();
    let domain = &sim.domain;
    let h = domain.h() as f32;
    // Per tile, its block and (beyond walls) the blocks past the walls it meets. A rank of a
    // distributed run writes the tiles it owns.
    let parts: Vec<Vec<Block>> = (0..topo.len())
        .into_par_iter()
        .map(|s| {
            if !halo.owns(s) {
                return Vec::new();
            }
            let tile = topo.coord(s);
            let phi = field.tile(s);
            if !beyond_walls {
                let inside = topo.active_mask(s);
                return vec![level_set_block(
                    tile_origin(tile),
                    phi,
                    &|n| inside.get(n),
                    bg,
                )];
            }
            closed_blocks(domain, tile, phi, h, bg)
        })
        .collect();
    let mut grid = grid_frame(sim, name, GridClass::LevelSet, bg);
    grid.translation = translation;
    for (leaf, tile) in parts.into_iter().flatten() {
        grid.leaves.extend(leaf);
        grid.tiles.extend(tile.map(|o| (o, -bg)));
    }
    grid
}

/// A block of level-set values (`live`: which voxels may be active) as a leaf, an interior tile
/// (its origin), or nothing (all outside); `bg` is the band's half-width.
fn level_set_block(
    origin: Coord,
    values: &[f32; 512],
    live: &dyn Fn(usize) -> bool,
    bg: f32,
) -> Block {
    let mut leaf = Leaf::new(origin, bg);
    let mut all_in = true;
    for (n, &v) in values.iter().enumerate() {
        let active = live(n) && v.abs() < bg;
        if active {
            leaf.set_active(n, v);
        } else if v < 0.0 {
            leaf.values[n] = -bg;
        }
        all_in &= !active && v < 0.0;
    }
    if all_in {
        (None, Some(leaf.origin))
    } else if !leaf.any_active() && leaf.values.iter().all(|&v| v == bg) {
        (None, None)
    } else {
        (Some(leaf), None)
    }
}

/// Tile `tile`'s block (values `phi`) and the blocks past the walls it meets, the liquid closed
/// there. Every voxel of a block past a wall reads the cell its coordinates clamp to, which lies
/// in this tile for exactly the blocks counted here, intersected with the half-spaces `CLOSE`
/// voxels past each wall: the liquid closes there, in a band of active voxels, so a mesher of
/// the file alone (which closes surfaces between band voxels, not between an interior tile and
/// the background) makes a closed mesh a renderer clips to the domain. Up to CLOSE − 1 voxels
/// past a wall, the voxels within a cell of the free surface keep their values, and the free
/// surface its mesh.
fn closed_blocks(
    domain: &crate::grid::Domain,
    tile: Coord,
    phi: &[f32; 512],
    h: f32,
    bg: f32,
) -> Vec<Block> {
    const CLOSE: f32 = 6.0;
    let o = tile_origin(tile);
    let clamped = |origin: Coord| -> [f32; 512] {
        std::array::from_fn(|n| {
            let l = local_coord(n);
            let v = [origin[0] + l[0], origin[1] + l[1], origin[2] + l[2]];
            let c = domain.clamp_walls(v);
            let past = (0..3).map(|a| (v[a] - c[a]).abs()).max().unwrap_or(0);
            let value = phi[crate::grid::voxel_offset(c)];
            if past == 0 {
                value
            } else {
                value.max(h * (past as f32 - CLOSE))
            }
        })
    };
    let (lo, hi) = domain.tile_bounds();
    let mut out = vec![level_set_block(o, &clamped(o), &|_| true, bg)];
    for d in neighbour_offsets() {
        let t = [tile[0] + d[0], tile[1] + d[1], tile[2] + d[2]];
        let past = (0..3).all(|a| match d[a] {
            1 => t[a] > hi[a] && !domain.is_open(a, 1),
            -1 => t[a] < lo[a] && !domain.is_open(a, 0),
            _ => true,
        });
        if past {
            let origin = tile_origin(t);
            out.push(level_set_block(origin, &clamped(origin), &|_| true, bg));
        }
    }
    out
}

/// One block of a level-set grid: a leaf, an interior tile (its origin), or neither.
type Block = (Option<Leaf<f32>>, Option<Coord>);

/// The 26 offsets to a tile's neighbours.
fn neighbour_offsets() -> impl Iterator<Item = Coord> {
    (0..27)
        .map(|k| [k / 9 - 1, (k / 3) % 3 - 1, k % 3 - 1])
        .filter(|d| *d != [0, 0, 0])
}

/// Whether a voxel is in the liquid or its band (where velocities mean something).
fn in_band(topo: &Topology, phi: &Field<f32>, band: f32, s: usize, n: usize) -> bool {
    topo.active_mask(s).get(n) && phi.tile(s)[n] < band
}

/// Cell-centred velocity (m/s), the mean of each cell's two faces per axis, on the liquid and
/// its band.
pub fn velocity_grid(sim: &Simulation) -> VdbGrid<[f32; 3]> {
    let g = &sim.grid;
    let topo = &g.topology;
    let mut grid = grid_frame(sim, "vel", GridClass::Unknown, [0.0; 3]);
    grid.vector_type = Some("contravariant relative");
    let up = sim.scene.output.up;
    grid.leaves = leaves(sim, [0.0; 3], |s, leaf| {
        let u = [
            g.vel[0].neighborhood(topo, s),
            g.vel[1].neighborhood(topo, s),
            g.vel[2].neighborhood(topo, s),
        ];
        for n in topo.active_mask(s).iter_ones() {
            if g.phi.tile(s)[n] >= g.band {
                continue;
            }
            let l = local_coord(n);
            let v = std::array::from_fn(|a| {
                let mut hi = l;
                hi[a] += 1;
                0.5 * (u[a].home()[n] + u[a].at(hi[0], hi[1], hi[2]))
            });
            leaf.set_active(n, to_file_axes_f32(up, v));
        }
    });
    grid
}

/// Pressure (Pa) in the liquid.
pub fn pressure_grid(sim: &Simulation) -> VdbGrid<f32> {
    let phi = &sim.grid.phi;
    masked_grid(
        sim,
        "pressure",
        &sim.grid.pressure,
        GridClass::Unknown,
        |s, n| phi.tile(s)[n] < 0.0,
    )
}

/// A cell-centred scalar on the liquid and its band.
pub fn scalar_grid(
    sim: &Simulation,
    name: &str,
    field: &Field<f32>,
    class: GridClass,
) -> VdbGrid<f32> {
    let g = &sim.grid;
    masked_grid(sim, name, field, class, |s, n| {
        in_band(&g.topology, &g.phi, g.band, s, n)
    })
}

/// `field` on the active voxels where `keep(slot, voxel)`, background 0.
fn masked_grid(
    sim: &Simulation,
    name: &str,
    field: &Field<f32>,
    class: GridClass,
    keep: impl Fn(usize, usize) -> bool + Sync,
) -> VdbGrid<f32> {
    let topo = &sim.grid.topology;
    let mut grid = grid_frame(sim, name, class, 0.0);
    grid.leaves = leaves(sim, 0.0, |s, leaf| {
        let f = field.tile(s);
        for n in topo.active_mask(s).iter_ones() {
            if keep(s, n) {
                leaf.set_active(n, f[n]);
            }
        }
    });
    grid
}

/// One leaf per (owned) tile, `fill`ed in parallel from `background`; tiles left with no active
/// voxel are dropped. Leaves come in tile order, so files do not depend on the thread count.
fn leaves<T: Copy + Send + Sync>(
    sim: &Simulation,
    background: T,
    fill: impl Fn(usize, &mut Leaf<T>) + Sync,
) -> Vec<Leaf<T>> {
    let topo = &sim.grid.topology;
    let halo = sim.halo();
    let per_tile: Vec<Option<Leaf<T>>> = (0..topo.len())
        .into_par_iter()
        .map(|s| {
            if !halo.owns(s) {
                return None;
            }
            let mut leaf = Leaf::new(tile_origin(topo.coord(s)), background);
            fill(s, &mut leaf);
            leaf.any_active().then_some(leaf)
        })
        .collect();
    per_tile.into_iter().flatten().collect()
}
