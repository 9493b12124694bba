//! Validation problems: what is wrong, at which field path. Every module
//! that validates (scenario, field, obstacle) reports through these, so
//! none of them imports another's validation.

use serde::Serialize;
use std::fmt;

/// One validation problem: the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Issue {
    /// Dotted field path, e.g. `robots.start[2]`.
    pub path: String,
    /// What is wrong and how to fix it.
    pub message: String,
}

impl Issue {
    /// A new issue.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Issue {
            path: path.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for Issue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

/// Every problem found in a scenario.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Issues(pub Vec<Issue>);

impl fmt::Display for Issues {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} problem(s):", self.0.len())?;
        for i in &self.0 {
            write!(f, "\n  - {i}")?;
        }
        Ok(())
    }
}

/// Checks that a point is finite.
pub fn check_point(path: &str, p: [f64; 2], issues: &mut Vec<Issue>) {
    if !(p[0].is_finite() && p[1].is_finite()) {
        issues.push(Issue::new(
            path,
            format!(
                "coordinates must be finite numbers, got [{}, {}]",
                p[0], p[1]
            ),
        ));
    }
}

/// Checks that a number is finite and positive.
pub(crate) fn check_positive(path: &str, x: f64, issues: &mut Vec<Issue>) {
    if !(x.is_finite() && x > 0.0) {
        issues.push(Issue::new(
            path,
            format!("must be a finite number > 0, got {x}"),
        ));
    }
}

/// Checks that a number is finite and not negative.
pub(crate) fn check_non_negative(path: &str, x: f64, issues: &mut Vec<Issue>) {
    if !(x.is_finite() && x >= 0.0) {
        issues.push(Issue::new(
            path,
            format!("must be a finite number >= 0, got {x}"),
        ));
    }
}
