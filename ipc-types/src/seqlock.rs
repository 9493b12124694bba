//! The sequence lock under which a sample that was sent once is rewritten
//! in place: the coordinator's snapshot (its word is on the futex page) and
//! each robot's report (its word is in the report sample's header).
//!
//! One writer, any number of readers, no waiting on either side. The word
//! is odd while the writer rewrites the data and moves on by two per
//! rewrite. A reader takes the word before it reads ([`read_begin`], `None`
//! while odd) and checks it afterwards ([`read_valid`]); a read that
//! overlapped a rewrite is dropped, never retried in a loop, because only a
//! party that is already late can overlap one. The data itself is read and
//! written with plain copies: a dropped read is never used.

use std::sync::atomic::{fence, AtomicU32, Ordering};

/// Writer: a rewrite begins. Readers that begin from now on are refused,
/// and one that began earlier fails its [`read_valid`].
pub fn write_begin(word: &AtomicU32) {
    word.store(word.load(Ordering::Relaxed) | 1, Ordering::Relaxed);
    // The odd word is visible before any of the writes after it.
    fence(Ordering::Release);
}

/// Writer: the rewrite is whole again.
pub fn write_end(word: &AtomicU32) {
    word.store(
        (word.load(Ordering::Relaxed) | 1).wrapping_add(1),
        Ordering::Release,
    );
}

/// Reader: the word before a read, or `None` while a rewrite is under way.
pub fn read_begin(word: &AtomicU32) -> Option<u32> {
    let g = word.load(Ordering::Acquire);
    (g & 1 == 0).then_some(g)
}

/// Reader: whether the read begun when [`read_begin`] returned `g` saw no
/// rewrite, so that what it read is one whole version.
pub fn read_valid(word: &AtomicU32, g: u32) -> bool {
    // The reads before this fence happen before the load after it.
    fence(Ordering::Acquire);
    word.load(Ordering::Relaxed) == g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_read_is_valid_only_without_a_rewrite_in_between() {
        let w = AtomicU32::new(0);
        let g = read_begin(&w).expect("whole at first");
        assert!(read_valid(&w, g));
        write_begin(&w);
        assert_eq!(read_begin(&w), None, "being rewritten");
        assert!(!read_valid(&w, g), "began before the rewrite");
        write_end(&w);
        assert!(!read_valid(&w, g), "a rewrite came in between");
        let g2 = read_begin(&w).expect("whole again");
        assert_ne!(g, g2);
        assert!(read_valid(&w, g2));
    }

    #[test]
    fn the_word_wraps_and_stays_even_between_rewrites() {
        let w = AtomicU32::new(u32::MAX - 1);
        write_begin(&w);
        write_end(&w);
        assert_eq!(read_begin(&w), Some(0));
    }
}
