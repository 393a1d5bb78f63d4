//! A counter-based random stream: every draw is a pure function of (seed, step, tile, cell,
//! index), so seeding is identical whatever the thread count or the order of work.

/// splitmix64's finaliser: a well-mixed 64-bit hash.
#[inline]
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A key for the draws of one cell at one step.
#[inline]
pub fn cell_key(seed: u64, step: u64, cell: [i32; 3]) -> u64 {
    let c =
        ((cell[0] as u32 as u64) << 42) ^ ((cell[1] as u32 as u64) << 21) ^ (cell[2] as u32 as u64);
    mix(mix(seed ^ mix(step)) ^ c)
}

/// The `k`-th uniform number in [0, 1) of a key.
#[inline]
pub fn uniform(key: u64, k: u64) -> f32 {
    (mix(key ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03)) >> 40) as f32 / (1u64 << 24) as f32
}
