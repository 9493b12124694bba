//! The progress line of a long run.

use std::io::Write;
use std::time::{Duration, Instant};

/// How often the line is drawn on a terminal (rewritten in place).
const TTY_EVERY: Duration = Duration::from_millis(250);
/// How often a plain line is written elsewhere (CI, scripts, pipes).
const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// Progress of a long run on stderr: a line rewritten in place about 4
/// times a second on a terminal; elsewhere (CI, scripts, pipes) a plain line
/// every 10 s, so logs stay line-oriented.
pub struct Progress {
    quiet: bool,
    tty: bool,
    max_ticks: u64,
    start: Instant,
    last: Instant,
    drawn: bool,
    out: Box<dyn Write>,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("quiet", &self.quiet)
            .field("tty", &self.tty)
            .field("max_ticks", &self.max_ticks)
            .finish_non_exhaustive()
    }
}

impl Progress {
    /// A progress display on stderr for a run of at most `max_ticks`.
    pub fn new(quiet: bool, max_ticks: u64) -> Progress {
        use std::io::IsTerminal;
        let tty = std::io::stderr().is_terminal();
        Progress::to(
            Box::new(std::io::stderr()),
            tty,
            quiet,
            max_ticks,
            Instant::now(),
        )
    }

    /// A progress display on `out`, drawn as on a terminal if `tty`, for a
    /// run that starts at `start`.
    fn to(out: Box<dyn Write>, tty: bool, quiet: bool, max_ticks: u64, start: Instant) -> Progress {
        Progress {
            quiet,
            tty,
            max_ticks,
            start,
            last: start,
            drawn: false,
            out,
        }
    }

    /// Reports tick `tick`; prints only when its interval has passed.
    pub fn update(&mut self, tick: u64, members: usize, deviation: f64) {
        self.update_at(Instant::now(), tick, members, deviation);
    }

    fn update_at(&mut self, now: Instant, tick: u64, members: usize, deviation: f64) {
        if self.quiet {
            return;
        }
        let every = if self.tty { TTY_EVERY } else { PLAIN_EVERY };
        if now.saturating_duration_since(self.last) < every {
            return;
        }
        self.last = now;
        let secs = now.saturating_duration_since(self.start).as_secs_f64();
        let rate = tick as f64 / secs.max(1e-9);
        let line = format!(
            "tick {tick}/{} ({:.0}%), {rate:.0} ticks/s, {members} members, deviation {deviation:.3} m",
            self.max_ticks,
            100.0 * tick as f64 / self.max_ticks.max(1) as f64
        );
        // A progress line that cannot be written (a closed stderr) is not
        // worth failing a run for.
        let _ = if self.tty {
            self.drawn = true;
            write!(self.out, "\r\x1b[2K{line}")
        } else {
            writeln!(self.out, "{line}")
        };
        let _ = self.out.flush();
    }

    /// Ends the display (clears the terminal line).
    pub fn finish(&mut self) {
        if self.drawn {
            let _ = write!(self.out, "\r\x1b[2K");
            let _ = self.out.flush();
            self.drawn = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// A writer whose bytes the test reads back.
    #[derive(Clone, Default)]
    struct Sink(Arc<Mutex<Vec<u8>>>);

    impl Write for Sink {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Sink {
        fn text(&self) -> String {
            String::from_utf8(self.0.lock().unwrap().clone()).unwrap()
        }
    }

    /// Ticks 1..=n, one every 10 ms from `t0`.
    fn drive(p: &mut Progress, t0: Instant, n: u64) {
        for k in 1..=n {
            p.update_at(t0 + Duration::from_millis(10 * k), k, 5, 0.25);
        }
    }

    #[test]
    fn off_a_terminal_it_writes_a_plain_line_every_ten_seconds() {
        let sink = Sink::default();
        let t0 = Instant::now();
        let mut p = Progress::to(Box::new(sink.clone()), false, false, 5000, t0);
        drive(&mut p, t0, 2500); // 25 s
        p.finish();
        let text = sink.text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text:?}");
        assert_eq!(
            lines[0],
            "tick 1000/5000 (20%), 100 ticks/s, 5 members, deviation 0.250 m"
        );
        assert!(!text.contains('\x1b') && !text.contains('\r'), "{text:?}");
    }

    #[test]
    fn on_a_terminal_it_rewrites_one_line_and_clears_it_at_the_end() {
        let sink = Sink::default();
        let t0 = Instant::now();
        let mut p = Progress::to(Box::new(sink.clone()), true, false, 100, t0);
        drive(&mut p, t0, 100); // 1 s: drawn at 0.25, 0.5, 0.75 and 1 s
        p.finish();
        let text = sink.text();
        assert_eq!(text.matches("\r\x1b[2Ktick ").count(), 4, "{text:?}");
        assert!(text.ends_with("\r\x1b[2K"), "cleared: {text:?}");
        assert!(!text.contains('\n'), "{text:?}");
    }

    #[test]
    fn quiet_writes_nothing() {
        let sink = Sink::default();
        let t0 = Instant::now();
        let mut p = Progress::to(Box::new(sink.clone()), true, true, 100, t0);
        drive(&mut p, t0, 2000);
        p.finish();
        assert_eq!(sink.text(), "");
    }
}
