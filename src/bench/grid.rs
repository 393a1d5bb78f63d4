//! The sparse grid against a dense array holding the same voxels: a 7-point stencil sweep,
//! trilinear sampling, and the cost of rebuilding the topology and its neighbour table.

use super::median_seconds;
use crate::grid::{
    index_position, tile_origin, tile_voxels, voxel_coord, Coord, Field, Mask, Sampler, Topology,
    TILE_VOXELS,
};
use rayon::prelude::*;
use serde::Serialize;

/// Results of `exnb bench grid`.
#[derive(Debug, Serialize)]
pub struct GridBench {
    /// Edge of the cube of voxels (all active).
    pub edge: i32,
    /// Active voxels.
    pub voxels: u64,
    /// Worker threads.
    pub threads: usize,
    /// Seconds per 7-point sweep on the sparse grid.
    pub stencil_sparse_s: f64,
    /// Seconds per 7-point sweep on the dense array.
    pub stencil_dense_s: f64,
    /// sparse / dense (goal ≤ 1.3).
    pub stencil_ratio: f64,
    /// Sparse stencil throughput, voxels per second.
    pub stencil_sparse_voxels_per_s: f64,
    /// Trilinear samples per second on the sparse grid (positions near each tile, as back-traces).
    pub sample_sparse_per_s: f64,
    /// Trilinear samples per second on the dense array, same positions.
    pub sample_dense_per_s: f64,
    /// sparse time / dense time for sampling.
    pub sample_ratio: f64,
    /// Seconds to build the topology and neighbour table of all tiles.
    pub rebuild_s: f64,
    /// Seconds to remap one field onto a rebuilt topology.
    pub remap_field_s: f64,
    /// Tiles rebuilt.
    pub tiles: usize,
}

fn value(g: Coord) -> f32 {
    ((g[0] * 7 + g[1] * 13 + g[2] * 29) % 97) as f32 * 0.01
}

/// The benchmark's data: an `edge`³ block of voxels, as sparse tiles and as a dense array.
struct Block {
    edge: i32,
    coords: Vec<Coord>,
    topo: Topology,
    src: Field<f32>,
    dense: Vec<f32>,
}

impl Block {
    fn new(edge: i32) -> Block {
        let tiles_per_edge = edge / 8;
        let coords: Vec<Coord> = (0..tiles_per_edge)
            .flat_map(|x| {
                (0..tiles_per_edge).flat_map(move |y| (0..tiles_per_edge).map(move |z| [x, y, z]))
            })
            .collect();
        let topo = Topology::from_tiles(coords.clone());
        let mut src = Field::new(&topo, 0.0f32);
        src.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let o = tile_origin(topo.coord(s));
                for ((_, c), v) in tile_voxels(o).zip(t.iter_mut()) {
                    *v = value(c);
                }
            });
        let e = edge as usize;
        let dense: Vec<f32> = (0..e * e * e)
            .into_par_iter()
            .map(|i| value([(i / (e * e)) as i32, ((i / e) % e) as i32, (i % e) as i32]))
            .collect();
        Block {
            edge,
            coords,
            topo,
            src,
            dense,
        }
    }
}

/// Runs the benchmark on an `edge`³ block of voxels (`edge` a multiple of 8).
pub fn run(edge: i32) -> GridBench {
    let block = Block::new(edge);
    let (stencil_sparse_s, stencil_dense_s) = stencil_seconds(&block);
    let (sample_sparse, sample_dense, samples) = sampling_seconds(&block);
    let (rebuild_s, remap_field_s) = rebuild_seconds(&block);
    let topo = &block.topo;
    let voxels = topo.active_voxels();
    GridBench {
        edge,
        voxels,
        threads: rayon::current_num_threads(),
        stencil_sparse_s,
        stencil_dense_s,
        stencil_ratio: stencil_sparse_s / stencil_dense_s,
        stencil_sparse_voxels_per_s: voxels as f64 / stencil_sparse_s,
        sample_sparse_per_s: samples / sample_sparse,
        sample_dense_per_s: samples / sample_dense,
        sample_ratio: sample_sparse / sample_dense,
        rebuild_s,
        remap_field_s,
        tiles: topo.len(),
    }
}

/// Seconds per 7-point sweep (out = 6c − Σ neighbours, zero outside) on the tiles and on the
/// dense array, after checking that the two agree.
fn stencil_seconds(block: &Block) -> (f64, f64) {
    let Block {
        topo, src, dense, ..
    } = block;
    let e = block.edge as usize;
    let mut out_sparse = Field::new(topo, 0.0f32);
    let stencil_sparse_s = median_seconds(5, || {
        out_sparse
            .tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, out)| {
                sweep_tile(src, topo, s, out);
            });
    });
    // The dense baseline gets a zero-padded copy so its inner loop has no branches at all.
    let pe = e + 2;
    let mut padded = vec![0.0f32; pe * pe * pe];
    for x in 0..e {
        for y in 0..e {
            let src_row = &dense[(x * e + y) * e..(x * e + y) * e + e];
            let at = ((x + 1) * pe + y + 1) * pe + 1;
            padded[at..at + e].copy_from_slice(src_row);
        }
    }
    let mut out_dense = vec![0.0f32; e * e * e];
    let stencil_dense_s = median_seconds(5, || {
        out_dense
            .par_chunks_mut(e * e)
            .enumerate()
            .for_each(|(x, slab)| {
                let px = x + 1;
                for y in 0..e {
                    let py = y + 1;
                    let row = |xx: usize, yy: usize| {
                        &padded[(xx * pe + yy) * pe..(xx * pe + yy) * pe + pe]
                    };
                    let (c, xm, xp, ym, yp) = (
                        row(px, py),
                        row(px - 1, py),
                        row(px + 1, py),
                        row(px, py - 1),
                        row(px, py + 1),
                    );
                    let o = &mut slab[y * e..y * e + e];
                    for (z, v) in o.iter_mut().enumerate() {
                        let pz = z + 1;
                        *v = 6.0 * c[pz]
                            - (xm[pz] + xp[pz] + ym[pz] + yp[pz] + c[pz - 1] + c[pz + 1]);
                    }
                }
            });
    });
    // The two must agree (the benchmark would be meaningless otherwise).
    for (s, &c) in topo.coords().iter().enumerate().step_by(97) {
        let o = tile_origin(c);
        for n in (0..TILE_VOXELS).step_by(37) {
            let g = voxel_coord(o, n);
            let d = out_dense[((g[0] as usize) * e + g[1] as usize) * e + g[2] as usize];
            assert!(
                (out_sparse.tile(s)[n] - d).abs() < 1e-4,
                "stencils disagree at {g:?}"
            );
        }
    }
    (stencil_sparse_s, stencil_dense_s)
}

/// Seconds per pass of trilinear samples on the tiles and on the dense array, and the samples a
/// pass takes.
fn sampling_seconds(block: &Block) -> (f64, f64, f64) {
    let Block {
        topo,
        src,
        dense,
        edge,
        ..
    } = block;
    let (topo, edge) = (topo, *edge);
    let e = edge as usize;
    // Trilinear sampling at positions offset up to ±3 cells from each voxel (like back-traces).
    let per_tile = 512usize;
    let offsets: Vec<[f32; 3]> = (0..per_tile)
        .map(|i| {
            let f = |k: usize| (((i * 2654435761 + k * 40503) % 1000) as f32 / 1000.0 - 0.5) * 6.0;
            [f(1), f(2), f(3)]
        })
        .collect();
    let samples = (topo.len() * per_tile) as f64;
    let mut sink = vec![0.0f32; topo.len()];
    let hi = (edge - 1) as f32;
    let sample_sparse = sample_pass(
        topo,
        &offsets,
        hi,
        &mut sink,
        |s| Sampler::new(src, topo, s),
        |m, p| m.trilinear(p),
    );
    let sample_dense = sample_pass(
        topo,
        &offsets,
        hi,
        &mut sink,
        |_| (),
        |_, p| dense_trilinear(dense, e, p),
    );
    (sample_sparse, sample_dense, samples)
}

/// Median seconds of one pass over every tile: a per-tile sampler from `setup`, then each voxel's
/// offset position (clamped into the block) read through `read`.
fn sample_pass<S>(
    topo: &Topology,
    offsets: &[[f32; 3]],
    hi: f32,
    sink: &mut [f32],
    setup: impl Fn(usize) -> S + Sync,
    read: impl Fn(&S, [f32; 3]) -> f32 + Sync,
) -> f64 {
    median_seconds(3, || {
        sink.par_iter_mut().enumerate().for_each(|(s, acc)| {
            let smp = setup(s);
            let o = tile_origin(topo.coord(s));
            let mut a = 0.0;
            for (n, d) in offsets.iter().enumerate() {
                let c = index_position(voxel_coord(o, n));
                let p = [
                    (c[0] + d[0]).clamp(0.0, hi),
                    (c[1] + d[1]).clamp(0.0, hi),
                    (c[2] + d[2]).clamp(0.0, hi),
                ];
                a += read(&smp, p);
            }
            *acc = a;
        });
    })
}

/// Seconds to build the topology of every tile from scratch, and to remap one field onto a
/// shifted one.
fn rebuild_seconds(block: &Block) -> (f64, f64) {
    let Block {
        coords, topo, src, ..
    } = block;
    let rebuild_s = median_seconds(3, || {
        let t = Topology::build(coords.clone(), |_| Mask::FULL);
        std::hint::black_box(t.len());
    });
    let (shifted, remap) = topo.rebuild(
        coords.iter().map(|c| [c[0] + 1, c[1], c[2]]).collect(),
        |_| Mask::FULL,
    );
    let remap_field_s = median_seconds(3, || {
        let mut f = src.clone();
        f.remap(&remap);
        std::hint::black_box(f.len());
    });
    std::hint::black_box(shifted.len());
    (rebuild_s, remap_field_s)
}

/// The stencil on one tile, a row of 8 voxels at a time.
fn sweep_tile(src: &Field<f32>, topo: &Topology, s: usize, out: &mut [f32; TILE_VOXELS]) {
    let nb = src.neighborhood(topo, s);
    for i in 0..8 {
        for j in 0..8 {
            let base = ((i << 6) | (j << 3)) as usize;
            let c = nb.row(i, j);
            let xm = nb.row(i - 1, j);
            let xp = nb.row(i + 1, j);
            let ym = nb.row(i, j - 1);
            let yp = nb.row(i, j + 1);
            let zlo = nb.at(i, j, -1);
            let zhi = nb.at(i, j, 8);
            for k in 0..8 {
                let zm = if k == 0 { zlo } else { c[k - 1] };
                let zp = if k == 7 { zhi } else { c[k + 1] };
                out[base + k] = 6.0 * c[k] - (xm[k] + xp[k] + ym[k] + yp[k] + zm + zp);
            }
        }
    }
}

fn dense_trilinear(d: &[f32], e: usize, p: [f32; 3]) -> f32 {
    let i = [p[0] as usize, p[1] as usize, p[2] as usize];
    let i = [i[0].min(e - 2), i[1].min(e - 2), i[2].min(e - 2)];
    let t = [p[0] - i[0] as f32, p[1] - i[1] as f32, p[2] - i[2] as f32];
    let at = |x: usize, y: usize, z: usize| d[(x * e + y) * e + z];
    let c00 = at(i[0], i[1], i[2]) * (1.0 - t[2]) + at(i[0], i[1], i[2] + 1) * t[2];
    let c01 = at(i[0], i[1] + 1, i[2]) * (1.0 - t[2]) + at(i[0], i[1] + 1, i[2] + 1) * t[2];
    let c10 = at(i[0] + 1, i[1], i[2]) * (1.0 - t[2]) + at(i[0] + 1, i[1], i[2] + 1) * t[2];
    let c11 = at(i[0] + 1, i[1] + 1, i[2]) * (1.0 - t[2]) + at(i[0] + 1, i[1] + 1, i[2] + 1) * t[2];
    let c0 = c00 * (1.0 - t[1]) + c01 * t[1];
    let c1 = c10 * (1.0 - t[1]) + c11 * t[1];
    c0 * (1.0 - t[0]) + c1 * t[0]
}
