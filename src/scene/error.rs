//! Errors in scene input: one message naming the file, the line or key, and what is expected.

use std::fmt;

/// A scene that cannot be run as written.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneError {
    /// The file (or embedded scene) at fault.
    pub source: String,
    /// What is wrong and what is expected.
    pub message: String,
}

impl SceneError {
    /// An error about `source`.
    pub fn new(source: &str, message: impl Into<String>) -> Self {
        SceneError {
            source: source.to_string(),
            message: message.into(),
        }
    }

    /// Wraps a TOML error in `text`, naming the line and column it points at.
    pub fn toml(source: &str, text: &str, e: &toml::de::Error) -> Self {
        let mut msg = super::user_terms(e.message());
        if let Some(span) = e.span() {
            let (line, col) = line_col(text, span.start);
            msg = format!("line {line}, column {col}: {msg}");
        }
        SceneError::new(source, msg)
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
    (line, col)
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.source, self.message)
    }
}

impl std::error::Error for SceneError {}
