//! A 512-bit voxel mask for one tile, laid out like OpenVDB's leaf value mask.

/// One bit per voxel of a tile; bit `i` is voxel offset `i` (see [`super::voxel_offset`]).
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct Mask(pub [u64; 8]);

impl Mask {
    /// No voxel set.
    pub const EMPTY: Mask = Mask([0; 8]);
    /// Every voxel set.
    pub const FULL: Mask = Mask([u64::MAX; 8]);

    /// Whether voxel `i` is set.
    #[inline(always)]
    pub fn get(&self, i: usize) -> bool {
        (self.0[i >> 6] >> (i & 63)) & 1 == 1
    }

    /// Sets or clears voxel `i`.
    #[inline(always)]
    pub fn set(&mut self, i: usize, on: bool) {
        let bit = 1u64 << (i & 63);
        if on {
            self.0[i >> 6] |= bit;
        } else {
            self.0[i >> 6] &= !bit;
        }
    }

    /// Number of set voxels.
    pub fn count(&self) -> u32 {
        self.0.iter().map(|w| w.count_ones()).sum()
    }

    /// Whether no voxel is set.
    pub fn is_empty(&self) -> bool {
        self.0.iter().all(|&w| w == 0)
    }

    /// Whether every voxel is set.
    pub fn is_full(&self) -> bool {
        self.0.iter().all(|&w| w == u64::MAX)
    }

    /// Offsets of the set voxels in increasing order.
    pub fn iter_ones(&self) -> impl Iterator<Item = usize> + '_ {
        self.0.iter().enumerate().flat_map(|(w, &word)| {
            let mut bits = word;
            std::iter::from_fn(move || {
                if bits == 0 {
                    return None;
                }
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                Some(w * 64 + b)
            })
        })
    }

    /// The mask as 64 little-endian bytes, OpenVDB's on-disk layout.
    pub fn to_bytes(&self) -> [u8; 64] {
        let mut out = [0u8; 64];
        for (w, word) in self.0.iter().enumerate() {
            out[w * 8..w * 8 + 8].copy_from_slice(&word.to_le_bytes());
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_count_iterate() {
        let mut m = Mask::EMPTY;
        for i in [0, 63, 64, 300, 511] {
            m.set(i, true);
        }
        assert_eq!(m.count(), 5);
        assert_eq!(m.iter_ones().collect::<Vec<_>>(), vec![0, 63, 64, 300, 511]);
        m.set(300, false);
        assert!(!m.get(300) && m.get(511));
        assert!(Mask::FULL.is_full() && Mask::EMPTY.is_empty());
        assert_eq!(m.to_bytes()[63], 0x80);
    }
}
