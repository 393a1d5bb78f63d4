//! Errors decoding exnb's binary inputs (OpenVDB files, checkpoints): what was being read, where,
//! and whether the bytes are damaged or only outside what exnb reads.

use thiserror::Error;

/// A binary input that cannot be decoded.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum FormatError {
    /// The data ends inside a value.
    #[error("truncated at byte {at} (reading {what})")]
    Truncated {
        /// The value being read.
        what: String,
        /// Its offset.
        at: usize,
    },
    /// An offset points past the end of the data.
    #[error("{what} at byte {at} lies past the end ({len} bytes)")]
    PastEnd {
        /// What the offset locates.
        what: String,
        /// The offset.
        at: usize,
        /// The data's length.
        len: usize,
    },
    /// A count of items that could not fit in the bytes left: never used to size anything.
    #[error(
        "{what} {count} at byte {at} cannot fit in the {left} bytes left (truncated or corrupt)"
    )]
    Count {
        /// What is counted.
        what: String,
        /// The count as stored.
        count: usize,
        /// The count's offset.
        at: usize,
        /// Bytes after it.
        left: usize,
    },
    /// Not this format at all (a wrong magic number).
    #[error("not {0}")]
    NotThisFormat(&'static str),
    /// A valid file using a feature exnb does not read; the message says what to do instead.
    #[error("{0}")]
    Unsupported(String),
    /// Bytes that contradict the format or themselves.
    #[error("{0}")]
    Corrupt(String),
    /// An error inside a named part of the input (a grid, a chunk).
    #[error("{place}: {error}")]
    Within {
        /// The part, e.g. "grid `surface`".
        place: String,
        /// What went wrong in it.
        error: Box<FormatError>,
    },
}

impl FormatError {
    /// This error, located inside `place`.
    pub fn within(self, place: impl Into<String>) -> Self {
        FormatError::Within {
            place: place.into(),
            error: Box::new(self),
        }
    }
}

/// A [`FormatError::Corrupt`] with a formatted message.
macro_rules! corrupt {
    ($($arg:tt)*) => {
        $crate::io::FormatError::Corrupt(format!($($arg)*))
    };
}

/// A [`FormatError::Unsupported`] with a formatted message.
macro_rules! unsupported {
    ($($arg:tt)*) => {
        $crate::io::FormatError::Unsupported(format!($($arg)*))
    };
}

pub(crate) use {corrupt, unsupported};
