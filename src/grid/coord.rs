//! Integer coordinates of voxels and tiles, and the voxel layout inside a tile.

/// A voxel or tile coordinate in the unbounded index space.
pub type Coord = [i32; 3];

/// log2 of the tile edge length.
pub const TILE_LOG2: i32 = 3;
/// Voxels along one tile edge (an OpenVDB leaf is 8³).
pub const TILE_DIM: i32 = 1 << TILE_LOG2;
/// Voxels in one tile.
pub const TILE_VOXELS: usize = 512;

/// The tile holding voxel `v` (floor division, correct for negative coordinates).
#[inline(always)]
pub fn tile_of(v: Coord) -> Coord {
    [v[0] >> TILE_LOG2, v[1] >> TILE_LOG2, v[2] >> TILE_LOG2]
}

/// The voxel coordinate of a tile's lowest corner.
#[inline(always)]
pub fn tile_origin(t: Coord) -> Coord {
    [t[0] << TILE_LOG2, t[1] << TILE_LOG2, t[2] << TILE_LOG2]
}

/// Offset of voxel `v` inside its tile: x-major, z fastest, exactly OpenVDB's leaf offset, so a
/// tile's block is a leaf buffer as it stands.
#[inline(always)]
pub fn voxel_offset(v: Coord) -> usize {
    (((v[0] & 7) << 6) | ((v[1] & 7) << 3) | (v[2] & 7)) as usize
}

/// Local coordinate (0..8 per axis) of a voxel offset.
#[inline(always)]
pub fn local_coord(offset: usize) -> Coord {
    let o = offset as i32;
    [(o >> 6) & 7, (o >> 3) & 7, o & 7]
}

/// The coordinate of voxel `offset` of the tile whose lowest corner is `origin`.
#[inline(always)]
pub fn voxel_coord(origin: Coord, offset: usize) -> Coord {
    let l = local_coord(offset);
    [origin[0] + l[0], origin[1] + l[1], origin[2] + l[2]]
}

/// A tile's voxels in storage order, as (offset, coordinate): the loop every per-voxel pass over
/// a tile runs.
#[inline]
pub fn tile_voxels(origin: Coord) -> impl Iterator<Item = (usize, Coord)> {
    (0..TILE_VOXELS).map(move |n| (n, voxel_coord(origin, n)))
}

/// A voxel coordinate as a position in cells (the voxel's centre in index space).
#[inline(always)]
pub fn index_position(c: Coord) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_coordinates_floor() {
        assert_eq!(tile_of([-1, -8, -9]), [-1, -1, -2]);
        assert_eq!(tile_origin([-1, 0, 2]), [-8, 0, 16]);
        assert_eq!(voxel_offset([-1, 0, 0]), 7 << 6);
        for o in 0..TILE_VOXELS {
            assert_eq!(voxel_offset(local_coord(o)), o);
        }
        let origin = tile_origin([-1, 2, 0]);
        for (n, v) in tile_voxels(origin) {
            assert_eq!(tile_of(v), [-1, 2, 0]);
            assert_eq!(voxel_offset(v), n);
        }
        assert_eq!(tile_voxels(origin).count(), TILE_VOXELS);
    }
}
