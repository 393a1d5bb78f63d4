//! The obstacles as the particles see them around one tile: their node distances, sampled only
//! where a bound over the tile's block of tiles does not already answer. Most tiles lie far from
//! every obstacle, and there a particle's test against them is a comparison instead of a sample.

use crate::advect::PositionClamp;
use crate::grid::{tile_origin, Field, Sampler, TileMinima, Topology};
use crate::vec3::dot;

/// The obstacles' node distances around one tile, with the least of them over its 3×3×3 block of
/// tiles. A trilinear sample blends its eight nodes with weights in [0, 1], and rounding keeps a
/// blend of values ≥ 0 at ≥ 0, so a sample whose nodes all lie in a block whose least distance
/// is ≥ 0 is outside every obstacle, as the sample itself would say.
pub struct Obstacles<'a> {
    sampler: Sampler<'a>,
    /// The least node distance over the block (NaN: no bound).
    least: f32,
    /// Node-space positions in [lo, hi) have their eight nodes in the block.
    lo: [f32; 3],
    hi: [f32; 3],
}

/// The obstacles' node distances with the least of them per tile: made once per stage, asked for
/// the view around each tile it visits.
pub struct ObstacleField<'a> {
    field: &'a Field<f32>,
    minima: TileMinima,
}

impl<'a> ObstacleField<'a> {
    /// The obstacles of node distances `field`.
    pub fn new(field: &'a Field<f32>) -> Self {
        ObstacleField {
            field,
            minima: TileMinima::new(field),
        }
    }

    /// The obstacles around slot `s`.
    pub fn around(&self, topology: &'a Topology, s: usize) -> Obstacles<'a> {
        let o = tile_origin(topology.coord(s));
        Obstacles {
            sampler: Sampler::new(self.field, topology, s),
            least: self.minima.block(topology, s),
            // The block spans local voxels −8..16: a sample's lower nodes at −8..=14.
            lo: o.map(|v| (v - 8) as f32),
            hi: o.map(|v| (v + 15) as f32),
        }
    }
}

impl Obstacles<'_> {
    /// Whether a sample at node-space `q` reads at least `d` by the block's bound alone (false
    /// for a non-finite `q`).
    #[inline(always)]
    pub fn surely_at_least(&self, q: [f32; 3], d: f32) -> bool {
        self.least >= d && (0..3).all(|a| q[a] >= self.lo[a] && q[a] < self.hi[a])
    }

    /// The node distance at node-space `q` (metres).
    #[inline(always)]
    pub fn distance(&self, q: [f32; 3]) -> f32 {
        self.sampler.trilinear(q)
    }

    /// Whether cell-space `p` lies outside the obstacles.
    #[inline]
    pub fn outside(&self, walls: &PositionClamp, p: [f32; 3]) -> bool {
        let q = walls.solid_nodes([p[0] + 0.5, p[1] + 0.5, p[2] + 0.5]);
        self.surely_at_least(q, 0.0) || self.distance(q) >= 0.0
    }

    /// `p` pushed out of the obstacles along their gradient (unchanged outside them).
    #[inline]
    pub fn push_out(&self, walls: &PositionClamp, p: [f32; 3]) -> [f32; 3] {
        // Node (i,j,k) sits at cell-centred position (i − ½, j − ½, k − ½).
        let q = [p[0] + 0.5, p[1] + 0.5, p[2] + 0.5];
        let qn = walls.solid_nodes(q);
        if self.surely_at_least(qn, 0.0) {
            return p;
        }
        let d = self.distance(qn);
        if d >= 0.0 {
            return p;
        }
        let e = 0.25;
        let mut g = [0.0f32; 3];
        for a in 0..3 {
            let mut hi = q;
            let mut lo = q;
            hi[a] += e;
            lo[a] -= e;
            let (hi, lo) = (walls.solid_nodes(hi), walls.solid_nodes(lo));
            g[a] = (self.distance(hi) - self.distance(lo)) / (2.0 * e);
        }
        // g is in metres per cell, so −d·g/|g|² is the way out in cells, whatever the cell size.
        let n2 = dot(g, g);
        if n2 < 1e-20 {
            return p;
        }
        let step = -d / n2;
        [p[0] + g[0] * step, p[1] + g[1] * step, p[2] + g[2] * step]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Domain;

    /// Wherever the block's bound answers, it answers as the sample does: node distances ≥ 0
    /// over a block (some exactly 0, some tiny) sample to ≥ 0 at every position whose nodes lie
    /// in it, and a block holding a negative distance is sampled.
    #[test]
    fn the_block_bound_agrees_with_the_samples() {
        let tiles: Vec<[i32; 3]> = (-1..2)
            .flat_map(|x| (-1..2).flat_map(move |y| (-1..2).map(move |z| [x, y, z])))
            .collect();
        let topology = Topology::from_tiles(tiles);
        let mut solid = Field::new(&topology, 1.0f32);
        let mut x = 12345u32;
        for t in 0..topology.len() {
            for v in solid.tile_mut(t).iter_mut() {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                *v = match x >> 29 {
                    0 => 0.0,
                    1 => 1e-30,
                    _ => (x >> 8) as f32 * 1e-6,
                };
            }
        }
        let domain = Domain::walled_unit_cells([64; 3]);
        let walls = PositionClamp::new(&domain);
        let home = topology.slot([0, 0, 0]).unwrap();
        let field = ObstacleField::new(&solid);
        let ob = field.around(&topology, home);
        let mut answered = 0;
        for i in 0..20_000 {
            let q = [0, 1, 2].map(|a| -8.0 + 23.0 * ((i * (7 + 5 * a) % 997) as f32 / 997.0));
            if ob.surely_at_least(q, 0.0) {
                answered += 1;
                assert!(ob.distance(q) >= 0.0, "at {q:?}");
            }
        }
        assert!(answered > 10_000);
        // A negative distance anywhere in the block: every position is sampled.
        solid.tile_mut(topology.slot([1, 1, 1]).unwrap())[0] = -0.5;
        let field = ObstacleField::new(&solid);
        let ob = field.around(&topology, home);
        assert!(!ob.surely_at_least([4.0; 3], 0.0));
        assert!(ob.outside(&walls, [4.0; 3]));
        assert!(!ob.surely_at_least([f32::NAN, 4.0, 4.0], -1.0));
    }
}
