//! Messages of any size over collectives that count in 32 bits: each message is sent in pieces
//! of at most a chunk, in rounds every rank agrees on, so a frame's or a checkpoint's parts
//! above 2 GiB cross ranks as any other. Lengths travel as u64 in a header of the first round's
//! piece, which every all-gather and all-to-all sends anyway: a message under a chunk costs the
//! one collective it always did, and 8 or 16 bytes more.

use super::comm::Comm;
use std::sync::Arc;

/// The largest piece of one message per round by default (bytes): far below MPI's 2³¹ − 1
/// count, and with room for every rank's piece in one receive buffer up to 8 ranks.
pub const DEFAULT_CHUNK: usize = 256 << 20;

/// Bytes of a first piece's header at most (two u64).
const HEADER: usize = 16;

/// The environment variable that sets the chunk (bytes, at least 1): tests force a small one.
pub const CHUNK_VAR: &str = "EXNB_MPI_CHUNK_BYTES";

/// `inner` with every message cut into pieces of at most `chunk` bytes (and at most what a
/// receive buffer of every rank's piece can count in 32 bits).
pub struct Chunked {
    inner: Arc<dyn Comm>,
    chunk: usize,
}

impl Chunked {
    /// Chunks `inner`'s messages at `chunk` bytes (`None`: [`CHUNK_VAR`] if set, else
    /// [`DEFAULT_CHUNK`]).
    pub fn new(inner: Arc<dyn Comm>, chunk: Option<usize>) -> Result<Chunked, String> {
        let chunk = match chunk {
            Some(c) => c,
            None => match std::env::var(CHUNK_VAR) {
                Ok(v) => v
                    .trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&c| c >= 1)
                    .ok_or_else(|| {
                        format!("{CHUNK_VAR}={v}: expected a chunk size in bytes, at least 1")
                    })?,
                Err(_) => DEFAULT_CHUNK,
            },
        };
        let fits = (i32::MAX as usize - 1) / inner.size().max(1) - HEADER;
        Ok(Chunked {
            chunk: chunk.min(fits).max(1),
            inner,
        })
    }

    /// Rounds needed for messages of at most `longest` bytes (at least one).
    fn rounds(&self, longest: u64) -> usize {
        (longest as usize).div_ceil(self.chunk).max(1)
    }

    /// Piece `k` of `m`.
    fn piece<'a>(&self, m: &'a [u8], k: usize) -> &'a [u8] {
        let start = (k * self.chunk).min(m.len());
        &m[start..(start + self.chunk).min(m.len())]
    }

    /// The longest of every rank's `len` (a reduction).
    fn longest(&self, len: usize) -> u64 {
        // Exact: lengths are far below 2⁵³.
        self.inner.max(len as f64) as u64
    }
}

/// The u64 at byte `at` of a header.
fn read_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("a chunk header"))
}

impl Comm for Chunked {
    fn rank(&self) -> usize {
        self.inner.rank()
    }

    fn size(&self) -> usize {
        self.inner.size()
    }

    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        // Round 0: every rank's length and first piece.
        let mut first = (mine.len() as u64).to_le_bytes().to_vec();
        first.extend_from_slice(self.piece(mine, 0));
        let got = self.inner.all_gather(&first);
        let longest = got.iter().map(|g| read_u64(g, 0)).max().unwrap_or(0);
        let mut out: Vec<Vec<u8>> = got.into_iter().map(|g| g[8..].to_vec()).collect();
        for k in 1..self.rounds(longest) {
            for (o, p) in out
                .iter_mut()
                .zip(self.inner.all_gather(self.piece(mine, k)))
            {
                o.extend_from_slice(&p);
            }
        }
        out
    }

    fn all_to_all(&self, out: &[Vec<u8>]) -> Vec<Vec<u8>> {
        // Round 0: to every rank, this rank's longest message, the message's length and its
        // first piece; every rank hears every rank's longest, so all agree on the rounds.
        let longest_out = out.iter().map(Vec::len).max().unwrap_or(0) as u64;
        let first: Vec<Vec<u8>> = out
            .iter()
            .map(|m| {
                let mut f = longest_out.to_le_bytes().to_vec();
                f.extend_from_slice(&(m.len() as u64).to_le_bytes());
                f.extend_from_slice(self.piece(m, 0));
                f
            })
            .collect();
        let heard = self.inner.all_to_all(&first);
        let longest = heard.iter().map(|g| read_u64(g, 0)).max().unwrap_or(0);
        let mut got: Vec<Vec<u8>> = heard.into_iter().map(|g| g[16..].to_vec()).collect();
        for k in 1..self.rounds(longest) {
            let pieces: Vec<Vec<u8>> = out.iter().map(|m| self.piece(m, k).to_vec()).collect();
            for (g, p) in got.iter_mut().zip(self.inner.all_to_all(&pieces)) {
                g.extend_from_slice(&p);
            }
        }
        got
    }

    /// Only the root hears the lengths, so the rounds come from one reduction first (a gather
    /// runs once a frame, not every step).
    fn gather(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
        let mut out = (self.rank() == 0).then(|| vec![Vec::new(); self.size()]);
        for k in 0..self.rounds(self.longest(mine.len())) {
            let got = self.inner.gather(self.piece(mine, k));
            if let (Some(out), Some(got)) = (out.as_mut(), got) {
                for (o, p) in out.iter_mut().zip(got) {
                    o.extend_from_slice(&p);
                }
            }
        }
        out
    }

    /// Point to point: both sides know each pair's length, so each cuts it the same way and the
    /// pieces of a pair arrive in order (MPI does not overtake between two ranks). Ranks may
    /// take different numbers of rounds.
    fn exchange(&self, to: &[(usize, &[u8])], from: &[(usize, usize)]) -> Vec<Vec<u8>> {
        let longest = (to.iter().map(|t| t.1.len()))
            .chain(from.iter().map(|f| f.1))
            .max()
            .unwrap_or(0);
        let mut got: Vec<Vec<u8>> = from.iter().map(|&(_, n)| Vec::with_capacity(n)).collect();
        for k in 0..self.rounds(longest as u64) {
            let start = k * self.chunk;
            let sends: Vec<(usize, &[u8])> = (to.iter())
                .filter(|t| t.1.len() > start)
                .map(|&(p, m)| (p, self.piece(m, k)))
                .collect();
            let (index, recvs): (Vec<usize>, Vec<(usize, usize)>) = (from.iter().enumerate())
                .filter(|(_, f)| f.1 > start)
                .map(|(i, &(p, n))| (i, (p, (n - start).min(self.chunk))))
                .unzip();
            for (i, p) in index.into_iter().zip(self.inner.exchange(&sends, &recvs)) {
                got[i].extend_from_slice(&p);
            }
        }
        got
    }

    fn max(&self, v: f64) -> f64 {
        self.inner.max(v)
    }

    fn abort(&self, code: i32) -> ! {
        self.inner.abort(code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ranks::comm::Alone;

    #[test]
    fn pieces_join_into_the_message_whatever_the_chunk() {
        let msg: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        for chunk in [1, 3, 64, 999, 1000, 4096] {
            let c = Chunked::new(Arc::new(Alone), Some(chunk)).unwrap();
            assert_eq!(c.all_gather(&msg), vec![msg.clone()], "chunk {chunk}");
            assert_eq!(c.all_to_all(std::slice::from_ref(&msg)), vec![msg.clone()]);
            assert_eq!(c.gather(&msg), Some(vec![msg.clone()]));
            assert_eq!(
                c.exchange(&[(0, &msg[..])], &[(0, msg.len())]),
                vec![msg.clone()]
            );
            assert_eq!(c.all_gather(&[]), vec![Vec::<u8>::new()]);
            assert_eq!(
                c.exchange(&[(0, &[][..])], &[(0, 0)]),
                vec![Vec::<u8>::new()]
            );
        }
    }
}
