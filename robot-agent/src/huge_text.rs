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

/// Why the text stays on the file's pages.
#[derive(Debug, thiserror::Error)]
pub(crate) enum Kept {
    /// The text holds no 2 MiB-aligned stretch.
    #[error("the text holds no aligned 2 MiB")]
    TooSmall,
    /// Other threads run: the scratch mapping's slack is unmapped after
    /// the move, which another thread's mapping could have taken.
    #[error("the zygote is not single-threaded")]
    Threads,
    /// The kernel gave the copy fewer huge pages than it spans
    /// (transparent huge pages off or memory too fragmented): moving it
    /// would gain nothing and hide the functions' names from `perf`.
    #[error("the kernel gave {huge} of {bytes} bytes as huge pages")]
    NotHuge {
        /// Bytes on huge pages.
        huge: usize,
        /// Bytes copied.
        bytes: usize,
    },
    /// A system call failed.
    #[error("{0}")]
    Io(#[from] io::Error),
}

/// Moves the 2 MiB-aligned interior of this process's text onto huge
/// pages; the bytes moved, all of them on huge pages.
///
/// Only the final `mremap` touches the text. It unmaps the old text before
/// it moves the copy in; should it fail after that (out of memory), the
/// process dies at its return, and the coordinator starts robots with an
/// exec, as for any zygote that dies.
pub(crate) fn remap() -> Result<usize, Kept> {
    let (start, end) = text_range()?;
    let (lo, hi) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
    if hi <= lo {
        return Err(Kept::TooSmall);
    }
    if crate::zygote::threads() != Some(1) {
        return Err(Kept::Threads);
    }
    let len = hi - lo;
    // One huge page more than needed, to align the copy's start.
    let scratch = Scratch::map(len + HUGE)?;
    let at = scratch.start.next_multiple_of(HUGE);
    // SAFETY: [at, at + len) lies inside the scratch mapping; [lo, hi) is
    // this process's text, mapped readable, of the same length and apart
    // from it.
    unsafe {
        check(libc::madvise(at as *mut _, len, libc::MADV_HUGEPAGE))?;
        std::ptr::copy_nonoverlapping(lo as *const u8, at as *mut u8, len);
    }
    let huge = anon_huge_in(at)?;
    if huge < len {
        return Err(Kept::NotHuge { huge, bytes: len });
    }
    // SAFETY: as above; mremap replaces [lo, hi) as a whole with identical
    // bytes, so the code that makes the call runs on after it.
    unsafe {
        check(libc::mprotect(
            at as *mut _,
            len,
            libc::PROT_READ | libc::PROT_EXEC,
        ))?;
        let flags = libc::MREMAP_MAYMOVE | libc::MREMAP_FIXED;
        if libc::mremap(at as *mut _, len, len, flags, lo as *mut libc::c_void) == libc::MAP_FAILED
        {
            return Err(io::Error::last_os_error().into());
        }
    }
    Ok(len)
}

/// `AnonHugePages` of the mapping that holds address `at`, in bytes.
fn anon_huge_in(at: usize) -> io::Result<usize> {
    let smaps = std::fs::read_to_string("/proc/self/smaps")?;
    let mut inside = false;
    for line in smaps.lines() {
        // A mapping's head is `start-end perms ...`; its fields follow.
        if let Some((a, b)) = Some(line)
            .filter(|l| !l.ends_with("kB"))
            .and_then(mapping_range)
        {
            inside = a <= at && at < b;
        } else if let Some(v) = line.strip_prefix("AnonHugePages:").filter(|_| inside) {
            let kib = v.trim().trim_end_matches("kB").trim().parse::<usize>();
            return kib.map(|k| k * 1024).map_err(io::Error::other);
        }
    }
    Ok(0)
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
    maps.lines()
        .filter(|l| l.split_whitespace().nth(1) == Some("r-xp") && l.ends_with(exe.as_ref()))
        .find_map(mapping_range)
        .ok_or_else(|| io::Error::other("no executable mapping of this binary"))
}

/// `[start, end)` of a `/proc/self/maps` or `smaps` mapping line
/// (`start-end perms ...`, hexadecimal); `None` for any other line.
fn mapping_range(line: &str) -> Option<(usize, usize)> {
    let (a, b) = line.split_whitespace().next()?.split_once('-')?;
    Some((
        usize::from_str_radix(a, 16).ok()?,
        usize::from_str_radix(b, 16).ok()?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `anon_huge_in` reads the mapping that holds the address: a fresh
    /// mapping advised `MADV_HUGEPAGE` and written is huge where THP is
    /// on, one never advised holds none.
    #[test]
    fn anon_huge_in_reads_the_mapping_that_holds_the_address() {
        let len = 2 * HUGE;
        let advised = Scratch::map(len + HUGE).unwrap();
        let plain = Scratch::map(len).unwrap();
        let at = advised.start.next_multiple_of(HUGE);
        // SAFETY: both ranges lie inside their own fresh mappings.
        unsafe {
            check(libc::madvise(at as *mut _, len, libc::MADV_HUGEPAGE)).unwrap();
            std::ptr::write_bytes(at as *mut u8, 1, len);
            std::ptr::write_bytes(plain.start as *mut u8, 1, len);
        }
        let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .unwrap_or_default();
        let huge = anon_huge_in(at + 4096).unwrap();
        if thp.contains("[madvise]") || thp.contains("[always]") {
            assert!(huge >= HUGE, "{huge} bytes huge");
        }
        if !thp.contains("[always]") {
            assert_eq!(anon_huge_in(plain.start).unwrap(), 0);
        }
        assert_eq!(anon_huge_in(0).unwrap(), 0);
    }
}
