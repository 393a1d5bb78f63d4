//! The map between voxel index space and world space.

/// A uniform-scale, translated map: voxel `(i, j, k)` is centred at `origin + (i + ½, j + ½, k + ½)·h`.
/// `origin` is the world position of voxel (0,0,0)'s lowest corner, so a cell-centred simulation whose
/// cell (i,j,k) covers `[i·h, (i+1)·h]` and OpenVDB (which puts voxel centres at integer index
/// coordinates) agree when the OpenVDB translation is `origin + h/2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transform {
    /// World position of the lowest corner of voxel (0,0,0).
    pub origin: [f64; 3],
    /// Voxel edge length in world units.
    pub voxel_size: f64,
}

impl Transform {
    /// World position of a voxel centre.
    pub fn voxel_center(&self, ijk: [i32; 3]) -> [f64; 3] {
        let h = self.voxel_size;
        [
            self.origin[0] + (ijk[0] as f64 + 0.5) * h,
            self.origin[1] + (ijk[1] as f64 + 0.5) * h,
            self.origin[2] + (ijk[2] as f64 + 0.5) * h,
        ]
    }

    /// Continuous index coordinates of a world point, voxel centres at integers.
    pub fn world_to_index(&self, p: [f64; 3]) -> [f64; 3] {
        let inv = 1.0 / self.voxel_size;
        [
            (p[0] - self.origin[0]) * inv - 0.5,
            (p[1] - self.origin[1]) * inv - 0.5,
            (p[2] - self.origin[2]) * inv - 0.5,
        ]
    }

    /// World position of continuous index coordinates `p` (voxel centres at integers): the
    /// inverse of [`Transform::world_to_index`], for particles and mesh vertices.
    pub fn index_to_world(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + (p[a] + 0.5) * self.voxel_size)
    }

    /// The translation OpenVDB needs for this map (the world position of voxel (0,0,0)'s centre).
    pub fn vdb_translation(&self) -> [f64; 3] {
        self.voxel_center([0, 0, 0])
    }
}
