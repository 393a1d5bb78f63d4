//! Deterministic parallel helpers: results come back in slot order, so reductions summed in that
//! order are bit-identical whatever the thread count.

use rayon::prelude::*;

/// `f(slot)` for every slot, in parallel, collected in slot order.
pub fn map_slots<R: Send>(n: usize, f: impl Fn(usize) -> R + Sync + Send) -> Vec<R> {
    (0..n).into_par_iter().map(f).collect()
}

/// Sum of `f(slot)` over all slots, added in slot order (f64).
pub fn sum_slots(n: usize, f: impl Fn(usize) -> f64 + Sync + Send) -> f64 {
    map_slots(n, f).into_iter().sum()
}

/// Maximum of `f(slot)` over all slots (order-independent).
pub fn max_slots(n: usize, f: impl Fn(usize) -> f64 + Sync + Send) -> f64 {
    (0..n)
        .into_par_iter()
        .map(f)
        .reduce(|| f64::NEG_INFINITY, f64::max)
}
