//! `robot-agent --zygote`: the robot zygote of `coordinator run --spawn`
//! (the lines it speaks are [`ipc_types::zygote`]'s).
//!
//! It compiles the scenario once and forks every robot from that state.
//! A robot is forked twice: the middle process exits at once, so the robot
//! is handed to the coordinator, a child subreaper, which waits for it and
//! signals it like a robot it started itself.

use super::{exit, exit_code, run_prepared, Args, Hook, Prepared};
use ipc_types::zygote::{self as wire, Line};
use runtime::transport::Announcement;
use std::io::{self, BufRead, Write};

/// Serves the coordinator until its end of stdin closes; the exit code.
pub(crate) fn serve(args: &Args, hook: &mut Hook<'_>) -> i32 {
    // SAFETY: getppid and prctl with integer arguments.
    let parent = unsafe { libc::getppid() };
    // SAFETY: as above. A zygote outlives no coordinator.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    // SAFETY: as above.
    if unsafe { libc::getppid() } != parent {
        return exit::COORDINATOR_LOST;
    }
    let me = Zygote {
        args,
        // Read before this process's own arguments are rewritten below.
        original: std::env::args().skip(1).collect(),
        // Its robots inherit the area: looked up once for all of them.
        area: argument_area(),
    };
    // Not a robot of the run to `ps`, `pgrep` or a script counting them.
    set_arguments(me.area, &format!("--zygote-of-run\0{}", args.run_id));
    // Its own buffer, to see which requests have already arrived.
    let mut input = io::BufReader::with_capacity(1 << 16, io::stdin());
    let mut prepared = match read_scenario(&mut input) {
        Ok(p) => Some(p),
        Err(e) => {
            let _ = reply(&wire::error_line(&e));
            return exit::INVALID_INPUT;
        }
    };
    // The robots it forks share its text; on huge pages, a robot's code
    // costs a few page walks per tick instead of one per page
    // (`FPF_HUGE_TEXT=0` keeps the file's pages, e.g. for `perf` to name
    // the robots' functions).
    if std::env::var_os("FPF_HUGE_TEXT").is_none_or(|v| v != "0") {
        match crate::huge_text::remap() {
            Ok(bytes) => tracing::info!(bytes, "zygote text on huge pages"),
            Err(e) => tracing::info!("zygote text stays on the file's pages: {e}"),
        }
    }
    if reply(&wire::ready_line(std::process::id())).is_err() {
        return exit::OK;
    }
    while let Some(lines) = read_requests(&mut input) {
        let (answers, lost) = me.answer(&lines, hook, &mut prepared);
        if reply(&answers).is_err() {
            break;
        }
        if let Some(why) = lost {
            // The coordinator reads the end of the answers as a robot that
            // may exist, and fails its run rather than start it again.
            eprintln!(
                "robot-agent zygote: {why}; it may have forked the robot, so the zygote stops"
            );
            return exit::IPC;
        }
    }
    exit::OK
}

/// What became of one robot asked for.
#[derive(Debug)]
enum Forked {
    /// Its process, with this pid.
    Started(u32),
    /// Not forked, and why.
    Refused(io::Error),
    /// Its middle process ended without saying: the robot may exist.
    Unknown,
}

/// The next request line, and those already read after it (up to
/// [`wire::MAX_ASKED`]); `None` once the coordinator's end is closed.
fn read_requests(input: &mut io::BufReader<impl io::Read>) -> Option<Vec<String>> {
    let mut lines = Vec::new();
    while lines.is_empty() || (lines.len() < wire::MAX_ASKED && input.buffer().contains(&b'\n')) {
        let mut line = String::new();
        match input.read_line(&mut line) {
            Ok(0) | Err(_) => return None,
            Ok(_) => lines.push(line),
        }
    }
    Some(lines)
}

/// What the zygote's robots inherit besides the compiled scenario.
struct Zygote<'a> {
    /// The zygote's own parsed arguments.
    args: &'a Args,
    /// Its arguments after `argv[0]`, as given.
    original: Vec<String>,
    /// Where its arguments are shown ([`argument_area`]).
    area: Option<(usize, usize)>,
}

impl Zygote<'_> {
    /// One answer line per request line, in order; the robots asked for
    /// are forked together. At a robot whose fate is unknown the answers
    /// end, with why.
    fn answer(
        &self,
        lines: &[String],
        hook: &mut Hook<'_>,
        prepared: &mut Option<Prepared>,
    ) -> (String, Option<String>) {
        let parsed: Vec<_> = lines.iter().map(|l| wire::parse(l.trim_end())).collect();
        let ids: Vec<u32> = (parsed.iter())
            .filter_map(|p| match p {
                Ok(Line::Start(id)) => Some(*id),
                _ => None,
            })
            .collect();
        let mut started = self.start(&ids, hook, prepared).into_iter();
        let mut out = String::new();
        for p in parsed {
            out += &match p {
                Ok(Line::Start(id)) => match started.next() {
                    Some(Forked::Started(pid)) => wire::started_line(id, pid),
                    Some(Forked::Refused(e)) => {
                        wire::error_line(&format!("cannot start robot {id}: {e}"))
                    }
                    Some(Forked::Unknown) | None => {
                        let why = format!("robot {id}'s middle process ended without its pid");
                        return (out, Some(why));
                    }
                },
                Ok(other) => wire::error_line(&format!("unexpected {other:?}")),
                Err(e) => wire::error_line(&e.to_string()),
            };
        }
        (out, None)
    }

    /// Forks the processes of robots `ids`, each through a middle process
    /// that exits at once; what became of each, in order. The middle
    /// processes run side by side and answer on one pipe, so no robot
    /// waits for the one before it to be forked.
    fn start(
        &self,
        ids: &[u32],
        hook: &mut Hook<'_>,
        prepared: &mut Option<Prepared>,
    ) -> Vec<Forked> {
        let fail = |e: &io::Error| {
            (ids.iter())
                .map(|_| Forked::Refused(io::Error::new(e.kind(), e.to_string())))
                .collect()
        };
        // A fork copies only the calling thread: the robot would inherit
        // any other thread's locks held, and none of its threads.
        if threads() != Some(1) {
            return fail(&io::Error::other(
                "the zygote is not single-threaded, so it cannot fork robots",
            ));
        }
        let mut fds = [0; 2];
        // SAFETY: pipe2 fills `fds`.
        if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
            return fail(&io::Error::last_os_error());
        }
        let [answers, answer_out] = fds;
        let mut pids: Vec<Forked> = Vec::with_capacity(ids.len());
        let mut middles = Vec::with_capacity(ids.len());
        for (slot, &id) in ids.iter().enumerate() {
            // SAFETY: this process is single-threaded; the middle process
            // makes only async-signal-safe calls (fork, write, _exit).
            match unsafe { libc::fork() } {
                0 => self.middle(slot as u32, id, answer_out, hook, prepared),
                -1 => pids.push(Forked::Refused(io::Error::last_os_error())),
                middle => {
                    middles.push(middle);
                    pids.push(Forked::Unknown);
                }
            }
        }
        // SAFETY: closing our copy of the write end: the read below ends
        // once every middle process has written or died.
        unsafe { libc::close(answer_out) };
        read_answers(answers, &mut pids, middles.len());
        for m in middles {
            let mut status = 0;
            // SAFETY: reaping our own child; once it is gone its robot
            // has been handed to the subreaper.
            unsafe { libc::waitpid(m, &mut status, 0) };
        }
        // SAFETY: closing the read end we own.
        unsafe { libc::close(answers) };
        pids
    }

    /// The middle process of the robot in `slot`: forks robot `id`, writes
    /// the slot and the robot's pid (or minus an errno) to `out`, exits.
    fn middle(
        &self,
        slot: u32,
        id: u32,
        out: libc::c_int,
        hook: &mut Hook<'_>,
        prepared: &mut Option<Prepared>,
    ) -> ! {
        // SAFETY: getpid has no preconditions; fork as in `start`.
        let (me, robot) = unsafe { (libc::getpid(), libc::fork()) };
        if robot == 0 {
            self.become_robot(hook, prepared, id, me);
        }
        let word = if robot > 0 {
            robot
        } else {
            -io::Error::last_os_error()
                .raw_os_error()
                .unwrap_or(libc::EAGAIN)
        };
        let record = answer_record(slot, word);
        // SAFETY: one write of 8 bytes (atomic on a pipe), then _exit.
        unsafe {
            libc::write(out, record.as_ptr().cast(), record.len());
            libc::_exit(0);
        }
    }

    /// The robot process: once handed over by the `middle` process, with
    /// stdin and stdout on `/dev/null` and no descriptor of the zygote's,
    /// it runs robot `id`.
    fn become_robot(
        &self,
        hook: &mut Hook<'_>,
        prepared: &mut Option<Prepared>,
        id: u32,
        middle: libc::pid_t,
    ) -> ! {
        // SAFETY: getppid, sched_yield, _exit and close_range on this
        // process's own state.
        unsafe {
            // The middle process exits right after the fork: wait for it, so
            // that the coordinator is this robot's parent when it arms its
            // parent-death signal.
            while libc::getppid() == middle {
                libc::sched_yield();
            }
            if !ipc_types::common::stdio_to_null() {
                libc::_exit(exit::IPC);
            }
            if libc::syscall(libc::SYS_close_range, 3u32, u32::MAX, 0u32) != 0 {
                close_from_3();
            }
        }
        // Shown as the robot it is (the zygote's arguments with this id, less
        // `--zygote`): `ps`, `pgrep -f` and the fault scripts find it by them.
        set_arguments(self.area, &robot_arguments(&self.original, id));
        let mut args = self.args.clone();
        args.id = id;
        args.zygote = false;
        let code = exit_code(&args, run_prepared(&args, hook, prepared.take()));
        std::process::exit(code)
    }
}

/// Writes one line to the coordinator, at once.
fn reply(line: &str) -> io::Result<()> {
    let mut out = io::stdout().lock();
    out.write_all(line.as_bytes())?;
    out.flush()
}

/// The announcement line and the scenario's text after it, compiled.
fn read_scenario(input: &mut impl BufRead) -> Result<Prepared, String> {
    let mut line = String::new();
    input
        .read_line(&mut line)
        .map_err(|e| format!("zygote: reading the announcement line: {e}"))?;
    let Line::Announce(header) = wire::parse(line.trim_end()).map_err(|e| e.to_string())? else {
        return Err(format!(
            "zygote: expected the announcement line, got `{}`",
            line.trim_end()
        ));
    };
    let len = usize::try_from(header.len).map_err(|e| format!("zygote: scenario length: {e}"))?;
    let mut text = vec![0u8; len];
    input
        .read_exact(&mut text)
        .map_err(|e| format!("zygote: reading {len} bytes of scenario: {e}"))?;
    let text = String::from_utf8(text).map_err(|e| format!("zygote: scenario: {e}"))?;
    let announced = Announcement::from_header(&header, text).map_err(|e| e.to_string())?;
    Prepared::from_announcement(announced).map_err(|e| e.to_string())
}

/// A middle process's answer: its slot and its word, 8 bytes.
fn answer_record(slot: u32, word: i32) -> [u8; 8] {
    let mut r = [0; 8];
    r[..4].copy_from_slice(&slot.to_ne_bytes());
    r[4..].copy_from_slice(&word.to_ne_bytes());
    r
}

/// Reads the answers of `count` middle processes from `fd` into `pids`
/// (by slot), until all have answered or the pipe's writers are gone.
fn read_answers(fd: libc::c_int, pids: &mut [Forked], count: usize) {
    let mut bytes = Vec::with_capacity(8 * count);
    let mut buf = [0u8; 4096];
    while bytes.len() < 8 * count {
        // SAFETY: a read into a live buffer of its length.
        let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
        match n {
            n if n > 0 => bytes.extend_from_slice(&buf[..n as usize]),
            n if n < 0 && io::Error::last_os_error().kind() == io::ErrorKind::Interrupted => {}
            _ => break,
        }
    }
    for r in bytes.chunks_exact(8) {
        let slot = u32::from_ne_bytes(r[..4].try_into().expect("4 bytes")) as usize;
        let word = i32::from_ne_bytes(r[4..].try_into().expect("4 bytes"));
        if let Some(p) = pids.get_mut(slot) {
            *p = match word {
                w if w > 0 => Forked::Started(w as u32),
                w if w < 0 => Forked::Refused(io::Error::from_raw_os_error(-w)),
                _ => Forked::Unknown,
            };
        }
    }
}

/// The number of this process's threads (`/proc/self/status`).
pub(crate) fn threads() -> Option<usize> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("Threads:"))?;
    line["Threads:".len()..].trim().parse().ok()
}

/// Closes every descriptor from 3 on, listed in `/proc/self/fd` (kernels
/// before 5.9 have no `close_range`).
fn close_from_3() {
    let Ok(dir) = std::fs::read_dir("/proc/self/fd") else {
        return;
    };
    let fds: Vec<libc::c_int> = dir
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .filter(|&fd| fd > 2)
        .collect();
    for fd in fds {
        // SAFETY: closing descriptors of this process, which holds nothing
        // that uses them (the directory's own is already closed).
        unsafe { libc::close(fd) };
    }
}

/// The arguments after `argv[0]` of a robot `id` started alone: the
/// zygote's `original` ones, with `--id` set to `id` and without
/// `--zygote`, separated by NULs.
fn robot_arguments(original: &[String], id: u32) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut args = original.iter().cloned();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--zygote" => {}
            "--id" => {
                let _ = args.next();
                out.extend(["--id".into(), id.to_string()]);
            }
            _ => out.push(a),
        }
    }
    out.join("\0")
}

/// Rewrites the arguments `/proc/self/cmdline` shows after `argv[0]` to
/// `rest` (NUL-separated), in place, in `area` (this process's
/// [`argument_area`], or its zygote's): it fits in the memory the kernel
/// shows, which this process's own arguments filled. The rest is padded
/// with NULs, which the kernel shows too (as empty arguments). Nothing is
/// done if `area` is `None` or `rest`
/// does not fit. Afterwards `std::env::args()` reads the new text through
/// the old offsets: read the arguments before.
fn set_arguments(area: Option<(usize, usize)>, rest: &str) {
    let Some((start, end)) = area else {
        return;
    };
    // SAFETY: [start, end) is this process's argument area (the kernel's
    // arg_start and arg_end), mapped and writable on the initial stack;
    // argv[0] is kept as it is, and no Rust reference points into it.
    unsafe {
        let area = std::slice::from_raw_parts_mut(start as *mut u8, end - start);
        let Some(first) = area.iter().position(|&b| b == 0) else {
            return;
        };
        let tail = &mut area[first + 1..];
        if rest.len() + 1 > tail.len() {
            return;
        }
        tail[..rest.len()].copy_from_slice(rest.as_bytes());
        tail[rest.len()..].fill(0);
    }
}

/// `arg_start` and `arg_end` of this process (fields 48 and 49 of
/// `/proc/self/stat`).
fn argument_area() -> Option<(usize, usize)> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which may hold spaces: field 3 first.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let start: usize = fields.get(48 - 3)?.parse().ok()?;
    let end: usize = fields.get(49 - 3)?.parse().ok()?;
    (start > 0 && end > start).then_some((start, end))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Action;
    use clap::Parser;
    use formation::Scenario;
    use ipc_types::{AnnounceHeader, PROTOCOL_VERSION};

    /// The coordinator's first lines for `text`, with `edit` applied to
    /// the header it would send.
    fn input(text: &str, edit: impl FnOnce(&mut AnnounceHeader)) -> Vec<u8> {
        let sc = Scenario::from_canonical_json(text).expect("parse");
        let mut h = AnnounceHeader {
            protocol_version: PROTOCOL_VERSION,
            coordinator_pid: 4242,
            wake: 2,
            _reserved: 0,
            scenario_hash: sc.hash(),
            len: text.len() as u64,
        };
        edit(&mut h);
        [wire::announce_line(&h).as_bytes(), text.as_bytes()].concat()
    }

    /// Requests already read are answered together, each in its place.
    #[test]
    fn requests_that_came_together_are_answered_together_in_order() {
        let text = b"start 1\nstart 2\nhello\nstart 3\nstart 4";
        let mut input = io::BufReader::new(&text[..]);
        let lines = read_requests(&mut input).expect("lines");
        // The last line has no end yet: it waits for the next round.
        assert_eq!(lines, ["start 1\n", "start 2\n", "hello\n", "start 3\n"]);
        assert_eq!(read_requests(&mut input).expect("last"), ["start 4"]);
        assert!(read_requests(&mut input).is_none());

        // A test binary runs threads, so the zygote refuses every fork
        // (before forking anything), and says so for each in its place.
        let args = Args::try_parse_from(["robot-agent", "--run-id", "r", "--id", "0"]);
        let me = Zygote {
            args: &args.expect("args"),
            original: Vec::new(),
            area: None,
        };
        let mut prepared = None;
        let (answers, lost) = me.answer(&lines, &mut |_, _| Action::Send, &mut prepared);
        assert!(lost.is_none(), "{lost:?}");
        let answers: Vec<&str> = answers.lines().collect();
        assert_eq!(answers.len(), 4, "{answers:?}");
        for (line, id) in [(0, 1), (1, 2), (3, 3)] {
            let want = format!("error cannot start robot {id}: the zygote is not single-threaded");
            assert!(answers[line].starts_with(&want), "{answers:?}");
        }
        assert!(
            answers[2].starts_with("error ") && answers[2].contains("hello"),
            "{answers:?}"
        );
    }

    /// What a forked robot takes as its announcement is the coordinator's
    /// header and text; a forged hash or another protocol is refused.
    #[test]
    fn the_announcement_the_zygote_hands_its_robots_is_the_coordinators() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/self_organize_5.toml");
        let text = Scenario::load(&path).expect("scenario").canonical_json();
        let p = read_scenario(&mut &input(&text, |_| {})[..]).expect("read");
        assert_eq!(p.announced.scenario, text);
        assert_eq!((p.announced.coordinator_pid, p.announced.wake), (4242, 2));
        assert_eq!(p.scenario.robots.count, 5);

        let forged = input(&text, |h| h.scenario_hash[0] ^= 1);
        let e = read_scenario(&mut &forged[..]).unwrap_err();
        assert!(e.contains("does not match its announced hash"), "{e}");
        let other = input(&text, |h| h.protocol_version += 1);
        let e = read_scenario(&mut &other[..]).unwrap_err();
        assert!(e.contains("use binaries of the same version"), "{e}");
        let short = input(&text, |h| h.len -= 1);
        assert!(read_scenario(&mut &short[..]).is_err(), "a cut text parsed");
    }
}
