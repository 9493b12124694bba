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

pub use ipc_types::common::escape_controls;
