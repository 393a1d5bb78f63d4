//! Three-component vectors as plain arrays (positions, velocities, gradients in f32 or f64): the
//! few operations the stages share, evaluated in the order written out by hand (x, then y, then
//! z), so results are bit-for-bit what the expanded arithmetic gives.

use std::ops::{Add, Mul, Sub};

/// A float type with a square root.
pub trait Real: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    /// The square root.
    fn sqrt(self) -> Self;
}

impl Real for f32 {
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// a · b.
#[inline(always)]
pub fn dot<T: Copy + Add<Output = T> + Mul<Output = T>>(a: [T; 3], b: [T; 3]) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// |a|.
#[inline(always)]
pub fn norm<T: Real>(a: [T; 3]) -> T {
    dot(a, a).sqrt()
}

/// a + b.
#[inline(always)]
pub fn add<T: Copy + Add<Output = T>>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// a − b.
#[inline(always)]
pub fn sub<T: Copy + Sub<Output = T>>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// a × b.
#[inline(always)]
pub fn cross<T: Copy + Sub<Output = T> + Mul<Output = T>>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_written_out_arithmetic() {
        let (a, b) = ([0.1f32, -2.5, 3.25], [7.0f32, 0.3, -1.125]);
        assert_eq!(dot(a, b), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
        assert_eq!(norm(a), (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt());
        assert_eq!(add([1, 2, 3], [4, 5, 6]), [5, 7, 9]);
        assert_eq!(sub([1.5f64, 2.0, 3.0], [0.5, 0.5, 0.5]), [1.0, 1.5, 2.5]);
    }
}
