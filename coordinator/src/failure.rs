//! An error with the exit code it maps to, and how it is printed.

/// An error with the exit code it maps to.
#[derive(Debug)]
pub struct Failure {
    /// Exit code (see [`crate::exit`]).
    pub code: i32,
    /// What went wrong.
    pub error: anyhow::Error,
}

impl Failure {
    /// A failure with a code.
    pub fn new(code: i32, error: impl Into<anyhow::Error>) -> Self {
        Failure {
            code,
            error: error.into(),
        }
    }
}

/// The error and its causes, `: `-separated, leaving out a cause whose text
/// the message already holds (the library errors name their source in
/// their own message: `{:#}` printed "No such file or directory" twice).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut out = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !out.contains(&c) {
            out.push_str(": ");
            out.push_str(&c);
        }
    }
    escape_controls(&out)
}

/// `text` with every control character but newline and tab escaped
/// (`\u{1b}`): a file or run name can carry escape sequences, which a
/// terminal would otherwise act on.
pub fn escape_controls(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() && c != '\n' && c != '\t' {
            out.extend(c.escape_unicode());
        } else {
            out.push(c);
        }
    }
    out
}
