//! Scenario files: the TOML schema, its validation, and its compilation into a
//! [`Model`] and the initial state.
//!
//! Every table denies unknown fields, and [`Scenario::validate`] reports
//! *every* problem with its field path (for example `robots.start[3]`), so a
//! user fixes a file in one pass.

mod compile;
mod schema;
mod start;
mod validate;

pub use crate::issue::{check_point, Issue, Issues};
pub use compile::InitialState;
pub use schema::*;
pub use start::SplitMix64;
pub use validate::{FORCE_BOUND, REACH_FRACTION};

use crate::field::FpfParams;
use crate::obstacle::Obstacle;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Why scenario text does not parse (before any validation).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// TOML that does not fit the schema (unknown field, wrong type, ...):
    /// the parser's message, with the line.
    #[error("{0}")]
    Toml(String),
    /// The canonical JSON form does not parse: the parser's message.
    #[error("{0}")]
    Json(String),
}

/// Why the `[fpf]` table's parameters could not be resolved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FpfSpecError {
    /// Neither or both of the two forms were given.
    #[error("give either `s1` and `s2`, or `varsigma` and `radius`")]
    Form,
    /// The radius form has no ring of minima through the design map.
    #[error(transparent)]
    DesignMap(#[from] crate::design_map::DesignMapError),
}

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid TOML for the schema (unknown field, wrong type, ...).
    #[error("scenario {path} is malformed: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: ParseError,
    },
    /// The file parsed but its values are invalid.
    #[error("scenario {path} is invalid: {issues}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every problem.
        issues: Issues,
    },
}

impl Scenario {
    /// Parses TOML text (no validation).
    pub fn from_toml(text: &str) -> Result<Scenario, ParseError> {
        toml::from_str(text).map_err(|e| {
            // An obstacle is read whole before its `type` picks the variant,
            // so toml can only point at the list's first `[[obstacles]]`
            // header, whichever entry is wrong: find the entry and the line.
            let first_header = e
                .span()
                .and_then(|span| text.get(span.start..))
                .and_then(|t| t.lines().next())
                .is_some_and(|l| l.trim() == "[[obstacles]]");
            if first_header {
                if let Some(m) = obstacle_parse_error(text) {
                    return ParseError::Toml(m);
                }
            }
            ParseError::Toml(e.to_string())
        })
    }

    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_owned(),
            source,
        })?;
        let scenario = Scenario::from_toml(&text).map_err(|message| ScenarioError::Parse {
            path: path.to_owned(),
            message,
        })?;
        scenario
            .validate()
            .map_err(|issues| ScenarioError::Invalid {
                path: path.to_owned(),
                issues,
            })?;
        Ok(scenario)
    }

    /// The canonical text of the scenario (JSON, fields in schema order),
    /// what the coordinator announces to robots and what is hashed.
    pub fn canonical_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses the canonical text.
    pub fn from_canonical_json(text: &str) -> Result<Scenario, ParseError> {
        serde_json::from_str(text).map_err(|e| ParseError::Json(e.to_string()))
    }

    /// SHA-256 of the canonical text: two files that parse to the same
    /// scenario have the same hash, whatever their layout or comments.
    pub fn hash(&self) -> [u8; 32] {
        Sha256::digest(self.canonical_json().as_bytes()).into()
    }

    /// The FPF parameters, resolving `varsigma` + `radius` through the design map.
    pub fn fpf_params(&self) -> Result<FpfParams, FpfSpecError> {
        let p = self.written_fpf_params()?;
        Ok(match self.swarm_scale(&p) {
            Some(k) => FpfParams {
                s1: p.s1 / k,
                s2: p.s2 / k,
                gain: p.gain * k,
                ..p
            },
            None => p,
        })
    }

    /// How much the field is stretched so that the robots, spread evenly
    /// on its ring, are `formation.spacing` apart (`None`: they are
    /// already, or spacing is 0). Stretched by `k`, the field is
    /// `k gain U_v(d / k)`: its ring is `k` times larger and its pull as
    /// strong as the written field's, so a swarm too large for the ring
    /// still forms a stable one. Not for a ring narrower than a robot.
    pub fn swarm_scale(&self, p: &FpfParams) -> Option<f64> {
        let spacing = self.formation.spacing_for(self.robots.radius);
        let radius = crate::design_map::scaled_radius(p.kv, p.varsigma()).ok()? / p.s1;
        // A ring narrower than a robot is a mistake to name, not a swarm to
        // make room for (validation refuses it).
        if radius.is_nan() || radius < 2.0 * self.robots.radius {
            return None;
        }
        let k = self.robots.count as f64 * spacing / (2.0 * std::f64::consts::PI * radius);
        (k.is_finite() && k > 1.0).then_some(k)
    }

    /// The FPF as the file writes it, before [`Scenario::swarm_scale`].
    fn written_fpf_params(&self) -> Result<FpfParams, FpfSpecError> {
        let f = &self.fpf;
        match (f.s1, f.s2, f.varsigma, f.radius) {
            (Some(s1), Some(s2), None, None) => Ok(FpfParams {
                kv: f.kv,
                s1,
                s2,
                gain: f.gain,
            }),
            (None, None, Some(vs), Some(r)) => {
                let (s1, s2) = crate::design_map::spreads_for_radius(f.kv, vs, r)?;
                Ok(FpfParams {
                    kv: f.kv,
                    s1,
                    s2,
                    gain: f.gain,
                })
            }
            _ => Err(FpfSpecError::Form),
        }
    }
}

/// The first obstacle of a `[[obstacles]]` list that does not parse, as
/// `obstacles[k]: <why> (at line L: <the line>)`: the line of the field the
/// reason names in that entry, else the entry's header.
fn obstacle_parse_error(text: &str) -> Option<String> {
    let table = text.parse::<toml::Table>().ok()?;
    let list = table.get("obstacles")?.as_array()?;
    let (k, why) = list.iter().enumerate().find_map(|(k, o)| {
        o.clone()
            .try_into::<Obstacle>()
            .err()
            .map(|e| (k, e.message().to_owned()))
    })?;
    let lines: Vec<&str> = text.lines().collect();
    let header = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.trim() == "[[obstacles]]")
        .nth(k)
        .map(|(i, _)| i)?;
    let end = (header + 1..lines.len())
        .find(|&i| lines[i].trim_start().starts_with('['))
        .unwrap_or(lines.len());
    // The field a message names, as `name`: its key line in this entry.
    let field = why.split('`').nth(1).unwrap_or("");
    let at = (header + 1..end)
        .find(|&i| {
            let key = lines[i].split('=').next().unwrap_or("").trim();
            !field.is_empty() && (key == field || lines[i].contains(&format!("\"{field}\"")))
        })
        .unwrap_or(header);
    Some(format!(
        "obstacles[{k}]: {why} (at line {}: `{}`)",
        at + 1,
        lines[at].trim()
    ))
}
