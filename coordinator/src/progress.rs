//! The progress line of a long run.

/// Progress of a long run on stderr: a line rewritten in place about 4
/// times a second on a terminal; elsewhere (CI, scripts, pipes) a plain line
/// every 10 s, so logs stay line-oriented.
#[derive(Debug)]
pub struct Progress {
    quiet: bool,
    tty: bool,
    max_ticks: u64,
    start: std::time::Instant,
    last: std::time::Instant,
    drawn: bool,
}

impl Progress {
    /// A progress display for a run of at most `max_ticks`.
    pub fn new(quiet: bool, max_ticks: u64) -> Progress {
        use std::io::IsTerminal;
        let now = std::time::Instant::now();
        Progress {
            quiet,
            tty: std::io::stderr().is_terminal(),
            max_ticks,
            start: now,
            last: now,
            drawn: false,
        }
    }

    /// Reports tick `tick`; prints only when its interval has passed.
    pub fn update(&mut self, tick: u64, members: usize, deviation: f64) {
        if self.quiet {
            return;
        }
        let every = if self.tty { 0.25 } else { 10.0 };
        if self.last.elapsed().as_secs_f64() < every {
            return;
        }
        self.last = std::time::Instant::now();
        let rate = tick as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        let line = format!(
            "tick {tick}/{} ({:.0}%), {rate:.0} ticks/s, {members} members, deviation {deviation:.3} m",
            self.max_ticks,
            100.0 * tick as f64 / self.max_ticks.max(1) as f64
        );
        if self.tty {
            eprint!("\r\x1b[2K{line}");
            self.drawn = true;
        } else {
            eprintln!("{line}");
        }
    }

    /// Ends the display (clears the terminal line).
    pub fn finish(&mut self) {
        if self.drawn {
            eprint!("\r\x1b[2K");
            self.drawn = false;
        }
    }
}
