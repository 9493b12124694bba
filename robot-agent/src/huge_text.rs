//! The zygote's text on transparent huge pages, for the robots it forks.
//!
//! Every robot runs the same few pages of code at every tick, but with
//! hundreds of processes per core each switch finds the TLB holding
//! another process's entries, so each page of code costs a page walk per
//! tick. This kernel maps file-backed text only in 4 KiB pages (no
//! `CONFIG_READ_ONLY_THP_FOR_FS`). Anonymous memory can be huge, though: the
//! zygote copies the 2 MiB-aligned part of its text into anonymous memory
//! advised `MADV_HUGEPAGE` and moves that over the text with one `mremap`.
//! The bytes are the same, so the code that makes the call runs on across
//! it. A fork copies the huge mappings into every robot, never written,
//! so the pages stay shared.

use std::io;

const HUGE: usize = 2 << 20;

/// What [`remap`] did: bytes of text copied, and how many of them the
/// kernel put on huge pages (none where transparent huge pages are off).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Remapped {
    /// Bytes of text moved into anonymous memory.
    pub(crate) bytes: usize,
    /// Of those, the bytes on huge pages (`AnonHugePages` of the range).
    pub(crate) huge: usize,
}

/// [`remap_interior`], and how much of it is on huge pages.
pub(crate) fn remap() -> io::Result<Remapped> {
    let (lo, bytes) = remap_interior()?;
    let huge = if bytes == 0 { 0 } else { anon_huge_at(lo)? };
    Ok(Remapped { bytes, huge })
}

/// `AnonHugePages` of the mapping that starts at `at`, in bytes.
fn anon_huge_at(at: usize) -> io::Result<usize> {
    let smaps = std::fs::read_to_string("/proc/self/smaps")?;
    let head = format!("{at:08x}-");
    let Some(i) = smaps.find(&head) else {
        return Ok(0);
    };
    // Every entry has this line: the first one after the head is its own.
    let kib = smaps[i..]
        .lines()
        .find_map(|l| l.strip_prefix("AnonHugePages:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<usize>().ok())
        .unwrap_or(0);
    Ok(kib * 1024)
}

/// Remaps the 2 MiB-aligned interior of this process's text onto huge
/// pages: where it starts and the bytes remapped (0 if the text holds no
/// aligned 2 MiB).
fn remap_interior() -> io::Result<(usize, usize)> {
    let (start, end) = text_range()?;
    let (lo, hi) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
    if hi <= lo {
        return Ok((lo, 0));
    }
    let len = hi - lo;
    // One huge page more than needed, to align the copy's start.
    let scratch = Scratch::map(len + HUGE)?;
    let at = scratch.start.next_multiple_of(HUGE);
    // SAFETY: [at, at + len) lies inside the scratch mapping; [lo, hi) is
    // this process's text, mapped readable, of the same length and apart
    // from it. mremap replaces [lo, hi) as a whole with identical bytes.
    unsafe {
        check(libc::madvise(at as *mut _, len, libc::MADV_HUGEPAGE))?;
        std::ptr::copy_nonoverlapping(lo as *const u8, at as *mut u8, len);
        let rx = libc::PROT_READ | libc::PROT_EXEC;
        check(libc::mprotect(at as *mut _, len, rx))?;
        let flags = libc::MREMAP_MAYMOVE | libc::MREMAP_FIXED;
        if libc::mremap(at as *mut _, len, len, flags, lo as *mut libc::c_void) == libc::MAP_FAILED
        {
            return Err(io::Error::last_os_error());
        }
    }
    Ok((lo, len))
}

fn check(r: libc::c_int) -> io::Result<()> {
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// A private anonymous mapping, unmapped when dropped: after the copy has
/// moved onto the text, only the alignment slack around it is left to go
/// (unmapping a range with holes is allowed).
struct Scratch {
    start: usize,
    len: usize,
}

impl Scratch {
    fn map(len: usize) -> io::Result<Scratch> {
        // SAFETY: a fresh private anonymous mapping, checked for MAP_FAILED.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        Ok(Scratch {
            start: p as usize,
            len,
        })
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // SAFETY: the range this value mapped; what moved away is no longer in it.
        unsafe { libc::munmap(self.start as *mut _, self.len) };
    }
}

/// The executable mapping of this binary's file: `[start, end)`.
fn text_range() -> io::Result<(usize, usize)> {
    let exe = std::fs::read_link("/proc/self/exe")?;
    let exe = exe.to_string_lossy();
    let maps = std::fs::read_to_string("/proc/self/maps")?;
    for line in maps.lines() {
        let mut f = line.split_whitespace();
        let (Some(range), Some(perms)) = (f.next(), f.next()) else {
            continue;
        };
        if perms != "r-xp" || !line.ends_with(exe.as_ref()) {
            continue;
        }
        let parse = |s: &str| usize::from_str_radix(s, 16).ok();
        if let Some((a, b)) = range.split_once('-') {
            if let (Some(a), Some(b)) = (parse(a), parse(b)) {
                return Ok((a, b));
            }
        }
    }
    Err(io::Error::other("no executable mapping of this binary"))
}
