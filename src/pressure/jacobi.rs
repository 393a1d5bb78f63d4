//! The diagonal preconditioner, the simplest baseline.

use super::operator::Poisson;
use super::pcg::Preconditioner;
use crate::grid::{Field, Topology};
use rayon::prelude::*;

/// z = r / diag(A).
pub struct Jacobi<'a> {
    /// The operator whose diagonal is used.
    pub op: &'a Poisson,
}

impl Preconditioner for Jacobi<'_> {
    fn apply(&self, _topology: &Topology, r: &Field<f32>, z: &mut Field<f32>) {
        z.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, zt)| {
                if !self.op.in_system[s] {
                    return;
                }
                let (rt, d) = (r.tile(s), self.op.diag.tile(s));
                for n in 0..512 {
                    zt[n] = if d[n] > 0.0 { rt[n] / d[n] } else { 0.0 };
                }
            });
    }
}
