//! The lines `coordinator run --spawn` and its robot zygote
//! (`robot-agent --zygote`) exchange over the zygote's stdin and stdout.
//!
//! The zygote loads the robot binary, parses and compiles the run's
//! scenario once, and forks every robot process from that state, so the
//! robots share its pages (the compiled model among them) and none of
//! them pays for an `exec`, the dynamic loader or the scenario's parse.
//! Each robot is still its own process, with its own iceoryx2 node created
//! after the fork, and a child of the coordinator (a child subreaper).
//!
//! 1. Coordinator: [`announce_line`], the run's announcement (the
//!    [`AnnounceHeader`] the announce service carries), then the canonical
//!    JSON's bytes. Over iceoryx2 a robot forked from the zygote takes it
//!    as its announcement and does not subscribe to the announce service.
//! 2. Zygote: [`ready_line`] once the model is compiled (or an `error`
//!    line, then it exits).
//! 3. Coordinator, per robot: [`start_line`], up to [`MAX_ASKED`] of them
//!    before it reads their answers. Zygote, per request in order:
//!    [`started_line`] with the robot process's pid, or an `error` line.
//!
//! End of its stdin ends the zygote; its robots live on.

use crate::common::{from_hex, hex};
use crate::wire::AnnounceHeader;

/// The version of these lines; both ends refuse any other.
pub const ZYGOTE_PROTOCOL: u32 = 2;

/// The most [`start_line`]s the coordinator writes before it reads their
/// answers: at most 17 bytes each, they fit in one atomic pipe write
/// (`PIPE_BUF`, 4096 bytes). The zygote forks the robots of the lines it
/// has read together, then answers them in order.
pub const MAX_ASKED: usize = 4096 / 17;

/// The first line the coordinator writes: the announcement's header, whose
/// `len` bytes of canonical scenario JSON follow.
pub fn announce_line(h: &AnnounceHeader) -> String {
    format!(
        "announce {ZYGOTE_PROTOCOL} {} {} {} {} {}\n",
        h.protocol_version,
        h.coordinator_pid,
        h.wake,
        hex(&h.scenario_hash),
        h.len
    )
}

/// The zygote's answer once it can start robots.
pub fn ready_line(pid: u32) -> String {
    format!("ready {ZYGOTE_PROTOCOL} {pid}\n")
}

/// Asks for robot `id`'s process.
pub fn start_line(id: u32) -> String {
    format!("start {id}\n")
}

/// Robot `id`'s process started as `pid`.
pub fn started_line(id: u32, pid: u32) -> String {
    format!("started {id} {pid}\n")
}

/// Something failed: `what`, on one line.
pub fn error_line(what: &str) -> String {
    format!("error {}\n", what.replace('\n', " "))
}

/// A line either end reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Line {
    /// [`announce_line`]: the announcement, whose `len` bytes follow.
    Announce(AnnounceHeader),
    /// [`ready_line`]: the zygote's pid.
    Ready(u32),
    /// [`start_line`]: a robot id.
    Start(u32),
    /// [`started_line`]: a robot id and its process's pid.
    Started(u32, u32),
    /// [`error_line`]: why.
    Error(String),
}

/// A line that is not one of this protocol's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    /// The other end speaks another version.
    #[error("zygote protocol {0}, this binary speaks {ZYGOTE_PROTOCOL}: use a robot-agent and a coordinator of the same version")]
    Version(u64),
    /// A number is missing or malformed.
    #[error("zygote line `{line}`: word {word} is not a number in range")]
    NotANumber {
        /// The line.
        line: String,
        /// Which word (1-based).
        word: usize,
    },
    /// The scenario hash is not 64 lower-case hex digits.
    #[error("zygote line `{0}`: word 6 is not a scenario hash (64 lower-case hex digits)")]
    Hash(String),
    /// Nothing this protocol sends.
    #[error("zygote line `{0}` is not one of this protocol's")]
    Unknown(String),
}

/// Parses one line (without its newline).
pub fn parse(line: &str) -> Result<Line, LineError> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let not_a_number = |i: usize| LineError::NotANumber {
        line: line.to_owned(),
        word: i + 1,
    };
    let num = |i: usize| -> Result<u64, LineError> {
        words
            .get(i)
            .and_then(|w| w.parse().ok())
            .ok_or_else(|| not_a_number(i))
    };
    let version = || -> Result<(), LineError> {
        match num(1)? {
            v if v == u64::from(ZYGOTE_PROTOCOL) => Ok(()),
            v => Err(LineError::Version(v)),
        }
    };
    let u32_at = |i: usize| num(i).and_then(|v| u32::try_from(v).map_err(|_| not_a_number(i)));
    // A versioned line of another version is named as such, whatever
    // else it holds.
    if matches!(words.first(), Some(&("announce" | "scenario" | "ready"))) {
        version()?;
    }
    match words.first().copied() {
        Some("announce") if words.len() == 7 => Ok(Line::Announce(AnnounceHeader {
            protocol_version: u32_at(2)?,
            coordinator_pid: u32_at(3)?,
            wake: u32_at(4)?,
            _reserved: 0,
            scenario_hash: from_hex(words[5]).ok_or_else(|| LineError::Hash(line.to_owned()))?,
            len: num(6)?,
        })),
        Some("ready") if words.len() == 3 => Ok(Line::Ready(u32_at(2)?)),
        Some("start") if words.len() == 2 => Ok(Line::Start(u32_at(1)?)),
        Some("started") if words.len() == 3 => Ok(Line::Started(u32_at(1)?, u32_at(2)?)),
        Some("error") => Ok(Line::Error(
            line.trim_start()
                .trim_start_matches("error")
                .trim()
                .to_owned(),
        )),
        _ => Err(LineError::Unknown(line.to_owned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_line_reads_back_as_written() {
        let header = AnnounceHeader {
            protocol_version: 6,
            coordinator_pid: 4242,
            wake: 2,
            _reserved: 0,
            scenario_hash: std::array::from_fn(|i| (i * 37) as u8),
            len: 1234,
        };
        let cases = [
            (announce_line(&header), Line::Announce(header)),
            (ready_line(77), Line::Ready(77)),
            (start_line(4095), Line::Start(4095)),
            (started_line(3, 9001), Line::Started(3, 9001)),
            (error_line("no\nfork"), Line::Error("no fork".into())),
        ];
        for (text, want) in cases {
            assert_eq!(parse(text.trim_end()), Ok(want), "{text:?}");
        }
    }

    #[test]
    fn another_version_and_garbage_are_named() {
        let e = parse("ready 99 12").unwrap_err();
        assert_eq!(e, LineError::Version(99));
        assert!(e.to_string().contains("same version"), "{e}");
        assert!(matches!(
            parse("start x"),
            Err(LineError::NotANumber { word: 2, .. })
        ));
        assert!(matches!(parse("hello"), Err(LineError::Unknown(_))));
        let short_hash = format!("announce {ZYGOTE_PROTOCOL} 6 1 2 abcd 10");
        assert!(matches!(parse(&short_hash), Err(LineError::Hash(_))));
        let bad_hex = format!("announce {ZYGOTE_PROTOCOL} 6 1 2 {} 10", "zz".repeat(32));
        let e = parse(&bad_hex).unwrap_err();
        assert!(e.to_string().contains("64 lower-case hex digits"), "{e}");
        // Version 1's first line, and a later version's of another shape.
        assert_eq!(parse("scenario 1 1234"), Err(LineError::Version(1)));
        assert_eq!(parse("announce 3 6 1"), Err(LineError::Version(3)));
        assert!(matches!(
            parse("started 1 99999999999"),
            Err(LineError::NotANumber { word: 3, .. })
        ));
    }
}
