//! Which rank owns which tile: contiguous runs of tiles along the Morton curve, split where the
//! running weight (active voxels) crosses each rank's share.
//!
//! A partition is its split codes, so a tile that did not exist when it was made still has an
//! owner; the eight children of a tile are consecutive on the curve, which keeps a rank's tiles in
//! compact blocks (and keeps coarse multigrid tiles on one rank where it can).

use crate::grid::Coord;

/// Offset that makes every tile coordinate of a domain non-negative for the curve.
const BIAS: i64 = 1 << 20;

/// The tile's position on the Morton (Z-order) curve: x, y, z bits interleaved, 21 bits each.
pub fn morton(c: Coord) -> u64 {
    fn spread(v: i32) -> u64 {
        let mut x = ((v as i64 + BIAS).clamp(0, (1 << 21) - 1)) as u64;
        x = (x | (x << 32)) & 0x1f00000000ffff;
        x = (x | (x << 16)) & 0x1f0000ff0000ff;
        x = (x | (x << 8)) & 0x100f00f00f00f00f;
        x = (x | (x << 4)) & 0x10c30c30c30c30c3;
        x = (x | (x << 2)) & 0x1249249249249249;
        x
    }
    (spread(c[0]) << 2) | (spread(c[1]) << 1) | spread(c[2])
}

/// Owners of tiles by their Morton code: rank r owns codes in `splits[r] .. splits[r + 1]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Partition {
    splits: Vec<u64>,
}

impl Partition {
    /// Everything on rank 0 of `ranks`.
    pub fn single(ranks: usize) -> Partition {
        let mut splits = vec![u64::MAX; ranks + 1];
        splits[0] = 0;
        Partition { splits }
    }

    /// The partition that gives each of `ranks` ranks an equal share of the total weight:
    /// `tiles` (any order) with `weight(tile)`.
    pub fn balanced(tiles: &[Coord], weight: impl Fn(Coord) -> u64, ranks: usize) -> Partition {
        let mut order: Vec<(u64, u64)> = tiles.iter().map(|&t| (morton(t), weight(t))).collect();
        order.sort_unstable();
        let total: u64 = order.iter().map(|o| o.1).sum();
        let mut splits = vec![0u64; ranks + 1];
        splits[ranks] = u64::MAX;
        let mut r = 1;
        let mut before = 0u64;
        for &(code, w) in &order {
            // Rank r starts at the first tile whose weight before it reaches r shares.
            while r < ranks && before as u128 * ranks as u128 >= r as u128 * total as u128 {
                splits[r] = code;
                r += 1;
            }
            before += w;
        }
        for s in splits.iter_mut().take(ranks).skip(r) {
            *s = u64::MAX;
        }
        Partition { splits }
    }

    /// The first Morton code of each rank, then `u64::MAX` (what a checkpoint's parts record).
    pub fn splits(&self) -> &[u64] {
        &self.splits
    }

    /// The partition [`Partition::splits`] gave (`None` unless it starts at 0, ends at
    /// `u64::MAX` and never decreases).
    pub fn from_splits(splits: Vec<u64>) -> Option<Partition> {
        let ok = splits.len() >= 2
            && splits[0] == 0
            && splits.last() == Some(&u64::MAX)
            && splits.windows(2).all(|w| w[0] <= w[1]);
        ok.then_some(Partition { splits })
    }

    /// Number of ranks.
    pub fn ranks(&self) -> usize {
        self.splits.len() - 1
    }

    /// The rank owning tile `t`.
    pub fn owner(&self, t: Coord) -> usize {
        let code = morton(t);
        // The last rank whose first code is at most this one.
        self.splits[1..self.ranks()].partition_point(|&s| s <= code)
    }

    /// Each rank's total weight.
    pub fn loads(&self, tiles: &[Coord], weight: impl Fn(Coord) -> u64) -> Vec<u64> {
        let mut l = vec![0u64; self.ranks()];
        for &t in tiles {
            l[self.owner(t)] += weight(t);
        }
        l
    }
}

/// The heaviest rank's load over the mean load (1 is perfect balance).
pub fn imbalance(loads: &[u64]) -> f64 {
    let total: u64 = loads.iter().sum();
    if total == 0 {
        return 1.0;
    }
    let max = *loads.iter().max().unwrap_or(&0);
    max as f64 * loads.len() as f64 / total as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_interleaves_and_keeps_children_together() {
        assert_eq!(morton([-BIAS as i32, -BIAS as i32, -BIAS as i32]), 0);
        let o = morton([0, 0, 0]);
        assert_eq!(morton([0, 0, 1]), o + 1);
        assert_eq!(morton([0, 1, 0]), o + 2);
        assert_eq!(morton([1, 0, 0]), o + 4);
        // The children 2T + {0,1}³ of a tile are the eight codes after its own code × 8.
        let t = [3, -2, 5];
        let mut kids: Vec<u64> = (0..8)
            .map(|k| {
                morton([
                    2 * t[0] + (k >> 2),
                    2 * t[1] + ((k >> 1) & 1),
                    2 * t[2] + (k & 1),
                ])
            })
            .collect();
        kids.sort_unstable();
        assert!(kids.windows(2).all(|w| w[1] == w[0] + 1));
    }

    #[test]
    fn balanced_partition_splits_the_weight_evenly() {
        let tiles: Vec<Coord> = (0..10)
            .flat_map(|x| (0..7).flat_map(move |y| (0..3).map(move |z| [x, y, z])))
            .collect();
        let weight = |t: Coord| 1 + (t[0] as u64 % 3) * 100;
        for ranks in 1..6 {
            let p = Partition::balanced(&tiles, weight, ranks);
            let loads = p.loads(&tiles, weight);
            assert_eq!(
                loads.iter().sum::<u64>(),
                tiles.iter().map(|&t| weight(t)).sum::<u64>()
            );
            // Within one heaviest tile of the mean.
            let mean = loads.iter().sum::<u64>() as f64 / ranks as f64;
            for &l in &loads {
                assert!((l as f64 - mean).abs() <= 201.0, "{loads:?}");
            }
            // Each rank's tiles are one run of the curve.
            let mut by_code: Vec<(u64, usize)> =
                tiles.iter().map(|&t| (morton(t), p.owner(t))).collect();
            by_code.sort_unstable();
            assert!(by_code.windows(2).all(|w| w[0].1 <= w[1].1));
        }
    }

    #[test]
    fn more_ranks_than_tiles_leaves_some_empty() {
        let tiles = [[0, 0, 0], [1, 0, 0]];
        let p = Partition::balanced(&tiles, |_| 512, 4);
        let loads = p.loads(&tiles, |_| 512);
        assert_eq!(loads.iter().sum::<u64>(), 1024);
        assert_eq!(loads.iter().filter(|&&l| l > 0).count(), 2);
        assert_eq!(imbalance(&loads), 2.0);
        assert_eq!(Partition::single(3).owner([5, 5, 5]), 0);
    }
}
