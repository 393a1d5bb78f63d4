//! Decompression of the c-blosc 1.x frames OpenVDB writes by default (LZ4 or zlib inside, byte
//! shuffle), in Rust, so that no corrupt frame reaches C code. The frame is a 16-byte header
//! (version, flags, type size, sizes), a start offset per block, then per block one stream per
//! byte of the type (or one stream), each prefixed by its compressed size.

use crate::io::{corrupt, unsupported, FormatError};

const HEADER: usize = 16;
const DO_SHUFFLE: u8 = 0x1;
const MEMCPYED: u8 = 0x2;
const DO_BITSHUFFLE: u8 = 0x4;
const DONT_SPLIT: u8 = 0x10;
/// blosc splits a block into one stream per byte of the type only for types up to this size and
/// blocks of at least `MIN_SPLIT_BLOCK` values.
const MAX_SPLITS: usize = 16;
const MIN_SPLIT_BLOCK: usize = 128;

/// The bytes a blosc frame holds, which must be exactly `expected` of them.
pub fn decompress(src: &[u8], expected: usize) -> Result<Vec<u8>, FormatError> {
    if src.len() < HEADER {
        return Err(corrupt!(
            "a blosc frame of {} bytes has no header",
            src.len()
        ));
    }
    let word = |at: usize| u32::from_le_bytes([src[at], src[at + 1], src[at + 2], src[at + 3]]);
    let flags = src[2];
    let typesize = src[3] as usize;
    let nbytes = word(4) as usize;
    let blocksize = word(8) as usize;
    let cbytes = word(12) as usize;
    if nbytes != expected {
        return Err(corrupt!(
            "a blosc frame holds {nbytes} bytes where {expected} are expected"
        ));
    }
    if cbytes != src.len() {
        return Err(corrupt!(
            "a blosc frame says it is {cbytes} bytes long but {} are stored",
            src.len()
        ));
    }
    if nbytes == 0 {
        return Ok(Vec::new());
    }
    if flags & MEMCPYED != 0 {
        return src
            .get(HEADER..HEADER + nbytes)
            .map(<[u8]>::to_vec)
            .ok_or_else(|| corrupt!("a stored blosc frame is truncated"));
    }
    if typesize == 0 || blocksize == 0 {
        return Err(corrupt!("a blosc frame has a zero type or block size"));
    }
    if flags & DO_BITSHUFFLE != 0 && blocksize >= typesize {
        return Err(unsupported!(
            "the file uses blosc's bit shuffle, which exnb does not read; re-save it with zip \
             (vdb_tool -read IN -write codec=zip OUT)"
        ));
    }
    let codec = Codec::from_flags(flags)?;
    let nblocks = nbytes.div_ceil(blocksize);
    let starts_end = HEADER + 4 * nblocks;
    if starts_end > src.len() {
        return Err(corrupt!("a blosc frame's block table is truncated"));
    }
    let shuffle = flags & DO_SHUFFLE != 0 && typesize > 1;
    let mut out = vec![0u8; nbytes];
    let mut tmp = vec![0u8; blocksize.min(nbytes)];
    for (j, block) in out.chunks_mut(blocksize).enumerate() {
        let start = word(HEADER + 4 * j) as usize;
        let leftover = block.len() < blocksize;
        let splits = if flags & DONT_SPLIT == 0
            && typesize <= MAX_SPLITS
            && blocksize / typesize >= MIN_SPLIT_BLOCK
            && !leftover
        {
            typesize
        } else {
            1
        };
        if block.len() % splits != 0 {
            return Err(corrupt!("a blosc block does not divide into its streams"));
        }
        let stream_len = block.len() / splits;
        let dest: &mut [u8] = if shuffle {
            &mut tmp[..block.len()]
        } else {
            &mut *block
        };
        read_streams(src, start, dest, stream_len, &codec)?;
        if shuffle {
            unshuffle(typesize, &tmp[..block.len()], block);
        }
    }
    Ok(out)
}

/// A block's streams, from `start` in the frame `src`, each of `stream_len` bytes into `dest`:
/// each prefixed by its compressed size, stored as it is where that equals its length.
fn read_streams(
    src: &[u8],
    start: usize,
    dest: &mut [u8],
    stream_len: usize,
    codec: &Codec,
) -> Result<(), FormatError> {
    let mut at = start;
    for stream in dest.chunks_mut(stream_len) {
        let size = src
            .get(at..at + 4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or(corrupt!("a blosc stream header lies past the frame"))?;
        at += 4;
        let data = usize::try_from(size)
            .ok()
            .and_then(|n| src.get(at..at.checked_add(n)?))
            .ok_or(corrupt!("a blosc stream is longer than its frame"))?;
        at += data.len();
        if data.len() == stream_len {
            stream.copy_from_slice(data);
        } else {
            codec.decompress(data, stream)?;
        }
    }
    Ok(())
}

/// The compressor inside a frame (bits 5–7 of the flags).
enum Codec {
    Lz4,
    Zlib,
}

impl Codec {
    fn from_flags(flags: u8) -> Result<Codec, FormatError> {
        match flags >> 5 {
            1 => Ok(Codec::Lz4),
            3 => Ok(Codec::Zlib),
            n => Err(unsupported!(
                "the file's blosc frames use {}, which exnb does not read (it reads LZ4 and zlib, \
                 what OpenVDB writes); re-save it with zip (vdb_tool -read IN -write codec=zip OUT)",
                match n {
                    0 => "blosclz",
                    2 => "snappy",
                    4 => "zstd",
                    _ => "an unknown compressor",
                }
            )),
        }
    }

    /// Decompresses `src` into exactly `dest.len()` bytes.
    fn decompress(&self, src: &[u8], dest: &mut [u8]) -> Result<(), FormatError> {
        let n = match self {
            Codec::Lz4 => lz4_flex::block::decompress_into(src, dest)
                .map_err(|e| corrupt!("a blosc LZ4 stream is corrupt ({e})"))?,
            Codec::Zlib => {
                let mut z = flate2::Decompress::new(true);
                z.decompress(src, dest, flate2::FlushDecompress::Finish)
                    .map_err(|e| corrupt!("a blosc zlib stream is corrupt ({e})"))?;
                z.total_out() as usize
            }
        };
        if n != dest.len() {
            return Err(corrupt!(
                "a blosc stream gave {n} bytes where {} are expected",
                dest.len()
            ));
        }
        Ok(())
    }
}

/// Undoes blosc's byte shuffle: byte `b` of value `i` is stored at `b·count + i`; bytes past the
/// last whole value are stored as they are.
fn unshuffle(typesize: usize, src: &[u8], dest: &mut [u8]) {
    let count = src.len() / typesize;
    for i in 0..count {
        for b in 0..typesize {
            dest[i * typesize + b] = src[b * count + i];
        }
    }
    let tail = count * typesize;
    dest[tail..].copy_from_slice(&src[tail..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame as c-blosc writes it for `data` with one block, split streams stored raw.
    fn raw_split_frame(data: &[u8], typesize: usize) -> Vec<u8> {
        let n = data.len();
        let count = n / typesize;
        let mut f = vec![2u8, 1, DO_SHUFFLE | (1 << 5), typesize as u8];
        f.extend_from_slice(&(n as u32).to_le_bytes());
        f.extend_from_slice(&(n as u32).to_le_bytes());
        f.extend_from_slice(&0u32.to_le_bytes());
        f.extend_from_slice(&((HEADER + 4) as u32).to_le_bytes());
        for b in 0..typesize {
            f.extend_from_slice(&(count as i32).to_le_bytes());
            f.extend((0..count).map(|i| data[i * typesize + b]));
        }
        let len = f.len() as u32;
        f[12..16].copy_from_slice(&len.to_le_bytes());
        f
    }

    #[test]
    fn unshuffles_raw_streams_and_refuses_wrong_sizes() {
        let data: Vec<u8> = (0..2048u32).map(|i| (i * 37 % 251) as u8).collect();
        let frame = raw_split_frame(&data, 4);
        assert_eq!(decompress(&frame, 2048).unwrap(), data);
        assert!(matches!(
            decompress(&frame, 2047).unwrap_err(),
            FormatError::Corrupt(m) if m.contains("2047")
        ));
        let mut cut = frame.clone();
        cut.truncate(frame.len() - 10);
        assert!(decompress(&cut, 2048).is_err());
        let mut bad = frame;
        bad[2] = DO_SHUFFLE; // blosclz
        assert!(matches!(
            decompress(&bad, 2048).unwrap_err(),
            FormatError::Unsupported(m) if m.contains("blosclz")
        ));
    }

    #[test]
    fn decodes_lz4_streams() {
        let data: Vec<u8> = (0..4096u32).map(|i| (i / 64) as u8).collect();
        let packed = lz4_flex::block::compress(&data);
        let mut f = vec![2u8, 1, DONT_SPLIT | (1 << 5), 1];
        f.extend_from_slice(&4096u32.to_le_bytes());
        f.extend_from_slice(&4096u32.to_le_bytes());
        f.extend_from_slice(&((HEADER + 8 + packed.len()) as u32).to_le_bytes());
        f.extend_from_slice(&((HEADER + 4) as u32).to_le_bytes());
        f.extend_from_slice(&(packed.len() as i32).to_le_bytes());
        f.extend_from_slice(&packed);
        assert_eq!(decompress(&f, 4096).unwrap(), data);
    }
}
