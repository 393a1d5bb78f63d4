//! A direct sparse Cholesky solve (faer) of a Poisson operator: the reference answer for tests on
//! small grids, and the exact solve at the coarsest multigrid level.

use super::operator::Poisson;
use crate::grid::{local_coord, Field, Topology, TILE_VOXELS};
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};

/// Why a direct solve could not be set up.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectError(pub String);

/// A factorised operator.
pub struct Direct {
    /// Per unknown, its slot and offset.
    cells: Vec<(u32, u16)>,
    llt: faer::sparse::linalg::solvers::Llt<usize, f64>,
}

impl Direct {
    /// Factorises `op`; `shift` (relative to the largest diagonal) is added to the diagonal to
    /// keep closed, all-Neumann regions definite (0 for an exact solve).
    pub fn new(topology: &Topology, op: &Poisson, shift: f64) -> Result<Direct, DirectError> {
        let mut index = vec![[u32::MAX; TILE_VOXELS]; topology.len()];
        let mut cells = Vec::new();
        let mut max_diag = 0.0f64;
        for (s, ix) in index.iter_mut().enumerate() {
            if !op.in_system[s] {
                continue;
            }
            let d = op.diag.tile(s);
            for n in 0..TILE_VOXELS {
                if d[n] > 0.0 {
                    ix[n] = cells.len() as u32;
                    cells.push((s as u32, n as u16));
                    max_diag = max_diag.max(d[n] as f64);
                }
            }
        }
        let mut triplets = Vec::with_capacity(cells.len() * 4);
        for (i, &(s, n)) in cells.iter().enumerate() {
            let (s, n) = (s as usize, n as usize);
            triplets.push(Triplet::new(
                i,
                i,
                op.diag.tile(s)[n] as f64 + shift * max_diag,
            ));
            let l = local_coord(n);
            for a in 0..3 {
                // The coupling to the −e_a neighbour is the weight stored at this cell.
                let mut q = l;
                q[a] -= 1;
                let d = [q[0] >> 3, q[1] >> 3, q[2] >> 3];
                let Some(ns) = topology.neighbor(s, d) else {
                    continue;
                };
                let no = (((q[0] & 7) << 6) | ((q[1] & 7) << 3) | (q[2] & 7)) as usize;
                let j = index[ns][no];
                if j == u32::MAX {
                    continue;
                }
                let w = -(op.weights[a].tile(s)[n] as f64);
                triplets.push(Triplet::new(i, j as usize, w));
                triplets.push(Triplet::new(j as usize, i, w));
            }
        }
        let n = cells.len();
        let mat = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
            .map_err(|e| DirectError(format!("cannot assemble the matrix: {e:?}")))?;
        let llt = mat
            .sp_cholesky(Side::Lower)
            .map_err(|e| DirectError(format!("Cholesky factorisation failed: {e:?}")))?;
        Ok(Direct { cells, llt })
    }

    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether the system is empty.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Writes A⁻¹ b into x (zero outside the unknowns).
    pub fn solve(&self, b: &Field<f32>, x: &mut Field<f32>) {
        let mut rhs = Mat::<f64>::zeros(self.cells.len(), 1);
        for (i, &(s, n)) in self.cells.iter().enumerate() {
            rhs[(i, 0)] = b.tile(s as usize)[n as usize] as f64;
        }
        self.llt.solve_in_place(rhs.as_mut());
        x.fill(0.0);
        for (i, &(s, n)) in self.cells.iter().enumerate() {
            x.tile_mut(s as usize)[n as usize] = rhs[(i, 0)] as f32;
        }
    }
}
