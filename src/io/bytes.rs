//! Little-endian bytes for the binary formats exnb reads and writes (OpenVDB files, checkpoints):
//! a cursor over a byte slice with bounds checks, and its writing side, [`ByteWriter`]. Every
//! read names what it was reading, so a truncated or corrupt input becomes a message instead of a
//! panic, and no length field is trusted before it is checked against the bytes that are left.

use super::FormatError;

/// Reads little-endian values from `data`, starting at `at`.
pub struct ByteReader<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> ByteReader<'a> {
    /// A cursor at the start of `data`.
    pub fn new(data: &'a [u8]) -> Self {
        ByteReader { data, at: 0 }
    }

    /// The current offset.
    pub fn position(&self) -> usize {
        self.at
    }

    /// Bytes left after the cursor.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.at
    }

    /// Moves the cursor to `at` (within the data).
    pub fn seek(&mut self, at: usize, what: &str) -> Result<(), FormatError> {
        if at > self.data.len() {
            return Err(FormatError::PastEnd {
                what: what.to_string(),
                at,
                len: self.data.len(),
            });
        }
        self.at = at;
        Ok(())
    }

    /// The next `n` bytes.
    pub fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], FormatError> {
        if self.remaining() < n {
            return Err(FormatError::Truncated {
                what: what.to_string(),
                at: self.at,
            });
        }
        self.at += n;
        Ok(&self.data[self.at - n..self.at])
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], FormatError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    /// One byte.
    pub fn u8(&mut self, what: &str) -> Result<u8, FormatError> {
        Ok(self.take(1, what)?[0])
    }

    /// A `u32`.
    pub fn u32(&mut self, what: &str) -> Result<u32, FormatError> {
        self.array(what).map(u32::from_le_bytes)
    }

    /// An `i32`.
    pub fn i32(&mut self, what: &str) -> Result<i32, FormatError> {
        self.array(what).map(i32::from_le_bytes)
    }

    /// A `u64`.
    pub fn u64(&mut self, what: &str) -> Result<u64, FormatError> {
        self.array(what).map(u64::from_le_bytes)
    }

    /// An `i64`.
    pub fn i64(&mut self, what: &str) -> Result<i64, FormatError> {
        self.array(what).map(i64::from_le_bytes)
    }

    /// An `f32`.
    pub fn f32(&mut self, what: &str) -> Result<f32, FormatError> {
        self.array(what).map(f32::from_le_bytes)
    }

    /// An `f64`.
    pub fn f64(&mut self, what: &str) -> Result<f64, FormatError> {
        self.array(what).map(f64::from_le_bytes)
    }

    /// A count of items of at least `min_size` bytes each: refused if that many could not fit in
    /// what is left, so a corrupt count never sizes an allocation.
    pub fn count(&mut self, min_size: usize, what: &str) -> Result<usize, FormatError> {
        let n = self.u32(what)? as usize;
        if n.saturating_mul(min_size.max(1)) > self.remaining() {
            return Err(FormatError::Count {
                what: what.to_string(),
                count: n,
                at: self.at - 4,
                left: self.remaining(),
            });
        }
        Ok(n)
    }

    /// A `u32`-length-prefixed string (lossy UTF-8).
    pub fn string(&mut self, what: &str) -> Result<String, FormatError> {
        let n = self.count(1, what)?;
        Ok(String::from_utf8_lossy(self.take(n, what)?).into_owned())
    }
}

/// A number stored little-endian.
pub trait LittleEndian: Copy {
    /// Appends the value's bytes to `out`.
    fn append_to(self, out: &mut Vec<u8>);
}

macro_rules! little_endian {
    ($($t:ty),*) => {
        $(impl LittleEndian for $t {
            #[inline]
            fn append_to(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        })*
    };
}

little_endian!(u8, u32, i32, u64, i64, f32, f64, half::f16);

/// Appending little-endian numbers and `u32`-length-prefixed strings: the writing side of
/// [`ByteReader`].
pub trait ByteWriter {
    /// Appends `v`.
    fn put<T: LittleEndian>(&mut self, v: T);
    /// Appends the string's length as a `u32`, then its bytes.
    fn put_str(&mut self, s: &str);
}

impl ByteWriter for Vec<u8> {
    #[inline]
    fn put<T: LittleEndian>(&mut self, v: T) {
        v.append_to(self);
    }

    fn put_str(&mut self, s: &str) {
        self.put(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
}

/// A string from untrusted input as a message shows it: at most 64 characters, control characters
/// escaped, so that a corrupt name never floods a terminal or breaks a one-line message.
pub fn printable(s: &str) -> String {
    let mut out: String = s.chars().take(64).flat_map(char::escape_debug).collect();
    if s.chars().count() > 64 {
        out.push('…');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_values_and_refuses_lengths_past_the_end() {
        let mut bytes = 7u32.to_le_bytes().to_vec();
        bytes.extend_from_slice(&(-2i64).to_le_bytes());
        bytes.extend_from_slice(&3u32.to_le_bytes());
        bytes.extend_from_slice(b"abc");
        bytes.extend_from_slice(&u32::MAX.to_le_bytes());
        let mut r = ByteReader::new(&bytes);
        assert_eq!(r.u32("a").unwrap(), 7);
        assert_eq!(r.i64("b").unwrap(), -2);
        assert_eq!(r.string("c").unwrap(), "abc");
        let e = r.string("a name").unwrap_err();
        assert!(
            matches!(&e, FormatError::Count { what, count, at: 19, left: 0 }
                if what == "a name" && *count == u32::MAX as usize),
            "{e}"
        );
        assert!(e.to_string().contains("cannot fit"), "{e}");
        let mut r = ByteReader::new(&bytes[..3]);
        assert_eq!(
            r.u32("x").unwrap_err(),
            FormatError::Truncated {
                what: "x".into(),
                at: 0
            }
        );
    }
}
