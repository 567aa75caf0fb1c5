//! Goals keep their sender's identity across a bridge.
//!
//! An interpolator tells senders apart by the iceoryx2 publisher a goal came from, and a goal id
//! is its sender's own. Across a bridge every goal reaches the interpolator from the receiving
//! bridge's one publisher: goal 7 of one sender and goal 7 of another (on one host, or on two
//! hosts sending to the same robot) would meet as the same goal, and the statuses would carry
//! the receiving bridge's publisher, which no sender knows, so a sender that reads the statuses
//! of its own goals only (the dance's conductor does) would hear nothing back.
//!
//! So the sending bridge gives every (sender, goal id) a wire id of its own session: 32 bits of
//! its Zenoh id above a 32-bit count. Its statuses in with such an id get their sender's own
//! publisher id and goal id back. Statuses of goals it did not send (another host's, the
//! robot's own, the broadcasts of goal 0) pass as they are.

use std::collections::HashMap;
use std::num::NonZeroUsize;

use lru::LruCache;
use tactus_ipc::{BeatEvent, GoalStatus, JointSample, TrajectoryGoal};

/// How many (sender, goal id) pairs a bridge remembers: the least recently used are forgotten
/// beyond it (a dance sends two goals a second: over 9 hours of them).
pub const GOAL_IDS_KEPT: usize = 65_536;

/// The wire ids of the goals this bridge sent, both ways.
#[derive(Debug)]
pub struct GoalIds {
    salt: u64,
    next: u32,
    wire: LruCache<(u128, u64), u64>,
    own: HashMap<u64, (u128, u64)>,
}

impl GoalIds {
    /// The ids of a bridge whose session's id is `session_id` (Zenoh's, random per session
    /// unless a configuration sets it: hashed, so that ids differing in any bit give other
    /// wire ids), remembering `kept` pairs.
    pub fn new(session_id: [u8; 16], kept: NonZeroUsize) -> GoalIds {
        let id = u128::from_le_bytes(session_id);
        let mut salt = (mix(mix(id as u64) ^ (id >> 64) as u64) >> 32) as u32;
        if salt == 0 {
            salt = 1;
        }
        GoalIds {
            salt: u64::from(salt) << 32,
            next: 0,
            wire: LruCache::new(kept),
            own: HashMap::new(),
        }
    }

    /// The wire id of goal `goal_id` of local publisher `sender`: the same for every message
    /// about that goal (its renewals and its cancel too), never 0.
    pub fn outgoing(&mut self, sender: u128, goal_id: u64) -> u64 {
        if let Some(&id) = self.wire.get(&(sender, goal_id)) {
            return id;
        }
        self.next = self.next.wrapping_add(1).max(1);
        let id = self.salt | u64::from(self.next);
        if let Some((_, forgotten)) = self.wire.push((sender, goal_id), id) {
            self.own.remove(&forgotten);
        }
        // A count that went round reuses an id: the older pair is forgotten for it.
        if let Some(old) = self.own.insert(id, (sender, goal_id)) {
            self.wire.pop(&old);
        }
        id
    }

    /// The local sender and goal id behind wire id `id`, if this bridge gave it.
    pub fn incoming(&self, id: u64) -> Option<(u128, u64)> {
        self.own.get(&id).copied()
    }

    /// Pairs remembered now.
    pub fn len(&self) -> usize {
        self.own.len()
    }

    /// Whether none is remembered.
    pub fn is_empty(&self) -> bool {
        self.own.is_empty()
    }
}

/// SplitMix64's finaliser: every bit of the input moves about half of the output's.
fn mix(mut x: u64) -> u64 {
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// What a message's identity becomes on its way out of and into a stack.
pub trait Identity {
    /// On its way out, from local publisher `sender`.
    fn leaving(&mut self, _sender: u128, _ids: &mut GoalIds) {}
    /// On its way in.
    fn arriving(&mut self, _ids: &GoalIds) {}
}

impl Identity for BeatEvent {}

impl Identity for JointSample {}

impl Identity for TrajectoryGoal {
    fn leaving(&mut self, sender: u128, ids: &mut GoalIds) {
        self.goal_id = ids.outgoing(sender, self.goal_id);
    }
}

impl Identity for GoalStatus {
    fn arriving(&mut self, ids: &GoalIds) {
        if let Some((sender, goal_id)) = ids.incoming(self.goal_id) {
            self.sender = sender;
            self.goal_id = goal_id;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use tactus_ipc::{GoalReason, GoalState, Side, Stamp};

    fn ids(kept: usize) -> GoalIds {
        GoalIds::new(*b"0123456789abcdef", NonZeroUsize::new(kept).unwrap())
    }

    #[test]
    fn senders_goal_ids_stay_apart_and_statuses_find_their_sender() {
        let mut ids = ids(16);
        let (a, b) = (11u128, 22u128);
        let mut goal_a = TrajectoryGoal::target(7, Side::Left, [0.0; 7], 100);
        let mut goal_b = goal_a;
        goal_a.leaving(a, &mut ids);
        goal_b.leaving(b, &mut ids);
        assert_ne!(goal_a.goal_id, goal_b.goal_id, "goal 7 of two senders");
        assert_ne!(goal_a.goal_id, 0);
        // Another message about the same goal (a renewal, a cancel) travels under the same id.
        let mut again = TrajectoryGoal::target(7, Side::Left, [0.0; 7], 200);
        again.leaving(a, &mut ids);
        assert_eq!(again.goal_id, goal_a.goal_id);

        let at_remote = |goal_id| {
            let mut s = GoalStatus::new(
                goal_id,
                GoalState::Reached,
                GoalReason::None,
                Stamp::default(),
                "reached",
            );
            s.sender = 99; // the receiving bridge's publisher
            s
        };
        let mut st = at_remote(goal_b.goal_id);
        st.arriving(&ids);
        assert_eq!((st.sender, st.goal_id), (b, 7));
        // Not one of ours (another host's goal, a broadcast): as it came.
        for foreign in [goal_b.goal_id + 1000, 0] {
            let mut st = at_remote(foreign);
            st.arriving(&ids);
            assert_eq!((st.sender, st.goal_id), (99, foreign));
        }
    }

    #[test]
    fn two_bridges_give_the_same_goal_different_wire_ids() {
        let mut one = GoalIds::new([1; 16], NonZeroUsize::new(4).unwrap());
        let mut two = GoalIds::new([2; 16], NonZeroUsize::new(4).unwrap());
        assert_ne!(one.outgoing(5, 1), two.outgoing(5, 1));
        // Zenoh ids set by hand ("1", "2") differ in one byte only.
        let mut low = [0; 16];
        let mut three = GoalIds::new(low, NonZeroUsize::new(4).unwrap());
        low[0] = 1;
        let mut four = GoalIds::new(low, NonZeroUsize::new(4).unwrap());
        assert_ne!(three.outgoing(5, 1), four.outgoing(5, 1));
    }

    #[test]
    fn the_least_recently_used_pair_is_forgotten_both_ways() {
        let mut ids = ids(2);
        let first = ids.outgoing(1, 1);
        let second = ids.outgoing(1, 2);
        assert_eq!(ids.outgoing(1, 1), first, "used again: now the newest");
        let third = ids.outgoing(1, 3);
        assert_eq!(ids.len(), 2);
        assert_eq!(ids.incoming(second), None, "forgotten");
        assert_eq!(ids.incoming(first), Some((1, 1)));
        assert_eq!(ids.incoming(third), Some((1, 3)));
    }

    proptest! {
        /// Whatever the senders and ids, each remembered pair has one wire id of its own and
        /// maps back to itself; never more than `kept` are remembered.
        #[test]
        fn wire_ids_map_back_one_to_one(
            pairs in prop::collection::vec((0u128..4, 0u64..6), 1..200),
            kept in 1usize..12,
        ) {
            let mut ids = ids(kept);
            let mut given = HashMap::new();
            for (sender, goal) in pairs {
                let id = ids.outgoing(sender, goal);
                prop_assert_ne!(id, 0);
                prop_assert_eq!(ids.incoming(id), Some((sender, goal)));
                given.insert((sender, goal), id);
                prop_assert!(ids.len() <= kept);
            }
            let mut seen = HashMap::new();
            for ((sender, goal), id) in given {
                if ids.incoming(id) == Some((sender, goal)) {
                    prop_assert!(seen.insert(id, (sender, goal)).is_none());
                }
            }
        }
    }
}
