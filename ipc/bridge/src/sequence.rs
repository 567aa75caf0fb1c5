//! Sequence stamps, so a receiver knows what it missed. Samples travel with Zenoh's
//! drop-on-congestion (a late sample is worth less than the next), and a link can drop: each
//! out-route numbers what it sends, in a 16-byte Zenoh attachment (its sender's random id, then
//! the message's number, both little-endian), and each in-route counts the numbers that never
//! came. Pure: no I/O, tested alone.

use std::hash::{BuildHasher, Hasher};
use std::num::NonZeroUsize;

use lru::LruCache;

/// Bytes of a [`SequenceStamp`] as an attachment.
pub const STAMP_LEN: usize = 16;

/// Senders a [`LossCounter`] follows at once (the least recently heard is forgotten).
pub const SENDERS_FOLLOWED: usize = 8;

/// Who sent a message and its number in that sender's stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceStamp {
    /// The sending route's id, random per route and run (a restarted bridge is a new sender).
    pub sender: u64,
    /// Messages that sender sent before this one.
    pub seq: u64,
}

impl SequenceStamp {
    /// The attachment's bytes.
    pub fn to_bytes(self) -> [u8; STAMP_LEN] {
        let mut out = [0u8; STAMP_LEN];
        out[..8].copy_from_slice(&self.sender.to_le_bytes());
        out[8..].copy_from_slice(&self.seq.to_le_bytes());
        out
    }

    /// Reads a stamp; `None` for anything but [`STAMP_LEN`] bytes (a sender that stamps
    /// nothing, such as a program of its own, is simply not counted).
    pub fn from_bytes(bytes: &[u8]) -> Option<SequenceStamp> {
        if bytes.len() != STAMP_LEN {
            return None;
        }
        let (sender, seq) = bytes.split_at(8);
        Some(SequenceStamp {
            sender: u64::from_le_bytes(sender.try_into().ok()?),
            seq: u64::from_le_bytes(seq.try_into().ok()?),
        })
    }
}

/// Numbers one route's messages as it sends them.
#[derive(Debug)]
pub struct Stamper {
    sender: u64,
    next: u64,
}

impl Stamper {
    /// A new sender with a random id.
    pub fn new() -> Stamper {
        // The standard library's per-instance random hash keys: a random id without a crate.
        let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
        hasher.write_u32(std::process::id());
        Stamper {
            sender: hasher.finish(),
            next: 0,
        }
    }

    /// The stamp for the next message sent.
    pub fn next_stamp(&mut self) -> SequenceStamp {
        let stamp = SequenceStamp {
            sender: self.sender,
            seq: self.next,
        };
        self.next += 1;
        stamp
    }
}

impl Default for Stamper {
    fn default() -> Stamper {
        Stamper::new()
    }
}

/// Counts the messages each sender numbered but that never arrived.
#[derive(Debug)]
pub struct LossCounter {
    next_expected: LruCache<u64, u64>,
    lost: u64,
}

impl LossCounter {
    /// Nothing heard yet.
    pub fn new() -> LossCounter {
        LossCounter {
            next_expected: LruCache::new(
                NonZeroUsize::new(SENDERS_FOLLOWED).expect("SENDERS_FOLLOWED is not zero"),
            ),
            lost: 0,
        }
    }

    /// Takes one arrival and returns how many of its sender's messages went missing just
    /// before it. A sender's first message counts nothing (what it sent before this receiver
    /// listened was never meant for it); one at or below a number already heard (a repeat)
    /// counts nothing either.
    pub fn heard(&mut self, stamp: SequenceStamp) -> u64 {
        let missed = match self.next_expected.get_mut(&stamp.sender) {
            Some(next) if stamp.seq >= *next => {
                let missed = stamp.seq - *next;
                *next = stamp.seq + 1;
                missed
            }
            Some(_) => 0,
            None => {
                self.next_expected.put(stamp.sender, stamp.seq + 1);
                0
            }
        };
        self.lost += missed;
        missed
    }

    /// Messages missed so far, all senders together.
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

impl Default for LossCounter {
    fn default() -> LossCounter {
        LossCounter::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_stamp_reads_back_and_other_lengths_are_not_stamps() {
        let stamp = SequenceStamp {
            sender: 0x0123_4567_89ab_cdef,
            seq: 42,
        };
        assert_eq!(SequenceStamp::from_bytes(&stamp.to_bytes()), Some(stamp));
        assert_eq!(SequenceStamp::from_bytes(&[0u8; 15]), None);
        assert_eq!(SequenceStamp::from_bytes(&[0u8; 17]), None);
        assert_eq!(SequenceStamp::from_bytes(&[]), None);
    }

    #[test]
    fn two_stampers_are_two_senders_and_each_counts_from_zero() {
        let (mut a, mut b) = (Stamper::new(), Stamper::new());
        let (a0, a1, b0) = (a.next_stamp(), a.next_stamp(), b.next_stamp());
        assert_ne!(a0.sender, b0.sender);
        assert_eq!((a0.seq, a1.seq, b0.seq), (0, 1, 0));
        assert_eq!(a0.sender, a1.sender);
    }

    #[test]
    fn gaps_are_counted_per_sender_and_a_restarted_sender_starts_afresh() {
        let mut counter = LossCounter::new();
        let at = |sender, seq| SequenceStamp { sender, seq };
        // Joined sender 1 at its 5th message: nothing before counts.
        assert_eq!(counter.heard(at(1, 5)), 0);
        assert_eq!(counter.heard(at(1, 6)), 0);
        assert_eq!(counter.heard(at(2, 0)), 0);
        assert_eq!(counter.heard(at(1, 9)), 2);
        assert_eq!(counter.heard(at(2, 1)), 0);
        // A repeat and an old one count nothing and do not move the expectation back.
        assert_eq!(counter.heard(at(1, 9)), 0);
        assert_eq!(counter.heard(at(1, 3)), 0);
        assert_eq!(counter.heard(at(1, 10)), 0);
        // Sender 1 restarted: a new id, its numbers from 0 again.
        assert_eq!(counter.heard(at(3, 0)), 0);
        assert_eq!(counter.heard(at(3, 4)), 3);
        assert_eq!(counter.lost(), 5);
    }

    proptest! {
        /// Whatever subset of one sender's stream arrives, the count is what is missing
        /// between the first and last that came.
        #[test]
        fn the_count_is_the_missing_numbers_between_the_first_and_last_heard(
            arrived in proptest::collection::btree_set(0u64..500, 1..200),
        ) {
            let mut counter = LossCounter::new();
            for &seq in &arrived {
                counter.heard(SequenceStamp { sender: 7, seq });
            }
            let (first, last) = (*arrived.first().unwrap(), *arrived.last().unwrap());
            prop_assert_eq!(counter.lost(), last - first + 1 - arrived.len() as u64);
        }
    }
}
