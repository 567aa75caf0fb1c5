//! The clock offset between two hosts, measured the way NTP does over the bridge's own link:
//! this host notes its monotonic clock when it asks (`sent`) and when the answer comes back
//! (`received`); the other host answers with its own clock (`remote`). If the way there and
//! the way back take equally long, the remote clock read `remote` at the midpoint of
//! `sent` and `received`, so `offset = remote − (sent + received) / 2`, and whatever the
//! asymmetry, the true offset lies within ± round trip / 2 of it. Of the recent exchanges the
//! one with the shortest round trip is kept: queueing only ever adds delay, so the fastest
//! exchange is the one least distorted by it.

use std::collections::VecDeque;

/// One measured offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct ClockEstimate {
    /// Remote clock minus this host's clock \[ns\]: a remote time `t` is `t - offset_ns` here.
    pub offset_ns: i64,
    /// The round trip of the exchange it came from \[ns\]; the offset is exact to ± half of it.
    pub round_trip_ns: u64,
    /// This host's clock at the midpoint of that exchange \[ns\].
    pub measured_at_ns: u64,
}

impl ClockEstimate {
    /// `remote_ns`, a time on the remote host's clock, on this host's clock (saturating at 0).
    pub fn to_local(&self, remote_ns: u64) -> u64 {
        (remote_ns as i128 - self.offset_ns as i128).clamp(0, u64::MAX as i128) as u64
    }

    /// The bound on this estimate's error \[ns\].
    pub fn error_bound_ns(&self) -> u64 {
        self.round_trip_ns.div_ceil(2)
    }
}

/// Keeps the last `window` exchanges and answers with the shortest round trip's offset.
#[derive(Debug, Clone)]
pub struct ClockEstimator {
    window: usize,
    exchanges: VecDeque<ClockEstimate>,
}

impl ClockEstimator {
    /// An estimator over the last `window` exchanges (at least 1).
    pub fn new(window: usize) -> ClockEstimator {
        ClockEstimator {
            window: window.max(1),
            exchanges: VecDeque::with_capacity(window.max(1)),
        }
    }

    /// Adds one exchange; returns `false` (and keeps nothing) for one whose answer came
    /// before its question (a clock that went backwards, or times from another exchange).
    pub fn add(&mut self, sent_ns: u64, remote_ns: u64, received_ns: u64) -> bool {
        if received_ns < sent_ns {
            return false;
        }
        let round_trip_ns = received_ns - sent_ns;
        let midpoint = sent_ns + round_trip_ns / 2;
        let offset_ns =
            (remote_ns as i128 - midpoint as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64;
        if self.exchanges.len() == self.window {
            self.exchanges.pop_front();
        }
        self.exchanges.push_back(ClockEstimate {
            offset_ns,
            round_trip_ns,
            measured_at_ns: midpoint,
        });
        true
    }

    /// The best estimate so far: the exchange with the shortest round trip in the window.
    pub fn best(&self) -> Option<ClockEstimate> {
        self.exchanges
            .iter()
            .min_by_key(|e| (e.round_trip_ns, std::cmp::Reverse(e.measured_at_ns)))
            .copied()
    }

    /// Exchanges in the window.
    pub fn len(&self) -> usize {
        self.exchanges.len()
    }

    /// Whether no exchange has been kept yet.
    pub fn is_empty(&self) -> bool {
        self.exchanges.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_fastest_exchange_wins_and_old_ones_leave_the_window() {
        let mut e = ClockEstimator::new(3);
        assert!(e.best().is_none());
        // Remote is 5 s ahead; a symmetric 200 µs round trip.
        assert!(e.add(1_000_000, 5_001_100_000, 1_200_000));
        assert_eq!(e.best().unwrap().offset_ns, 5_000_000_000);
        // A slow, lopsided exchange (answer queued 3 ms on the way back) does not displace it.
        assert!(e.add(2_000_000, 5_002_100_000, 5_200_000));
        assert_eq!(e.best().unwrap().round_trip_ns, 200_000);
        e.add(3_000_000, 5_003_100_000, 3_400_000);
        e.add(4_000_000, 5_004_100_000, 4_400_000);
        // The 200 µs exchange has left the window of 3: the 400 µs ones remain, newest first.
        let best = e.best().unwrap();
        assert_eq!(best.round_trip_ns, 400_000);
        assert_eq!(best.measured_at_ns, 4_200_000);
        assert_eq!(best.to_local(5_004_200_000), 4_300_000);
        assert!(!e.add(10, 0, 5), "an answer before its question is refused");
        assert_eq!(e.len(), 3);
    }

    proptest! {
        /// Whatever the delays each way, the true offset is within the reported bound.
        #[test]
        fn the_true_offset_lies_within_half_the_round_trip(
            true_offset in -1_000_000_000_000i64..1_000_000_000_000,
            sent in 2_000_000_000_000u64..3_000_000_000_000,
            there in 0u64..50_000_000,
            back in 0u64..50_000_000,
        ) {
            let remote = (sent as i64 + there as i64 + true_offset) as u64;
            let received = sent + there + back;
            let mut e = ClockEstimator::new(4);
            prop_assert!(e.add(sent, remote, received));
            let best = e.best().unwrap();
            prop_assert!((best.offset_ns - true_offset).unsigned_abs() <= best.error_bound_ns());
        }
    }
}
