//! The client's own count of the states a planner never answered because it exited:
//! states published to a planner that died before it answered them (or while none
//! ran) are visible to no planner's counters, so the client counts them.

use std::collections::VecDeque;

/// The sequence numbers of this client's states not yet answered, oldest first.
#[derive(Debug)]
pub(crate) struct Unanswered {
    pending: VecDeque<u64>,
    /// Pending states forgotten because the window was full (still unanswered).
    overflow: u64,
    /// States lost at planner restarts so far.
    lost: u64,
}

impl Unanswered {
    /// Pending states remembered by sequence number (more are counted, not matched).
    const WINDOW: usize = 64;

    pub(crate) fn new() -> Self {
        Self {
            pending: VecDeque::with_capacity(Self::WINDOW),
            overflow: 0,
            lost: 0,
        }
    }

    /// A state numbered `seq` was published.
    pub(crate) fn published(&mut self, seq: u64) {
        if self.pending.len() == Self::WINDOW {
            self.pending.pop_front();
            self.overflow += 1;
        }
        self.pending.push_back(seq);
    }

    /// The planner answered the state numbered `seq`: it and every state of this
    /// client published before it are accounted for by the planner (answered, or
    /// counted as superseded). A number not pending is another client's.
    pub(crate) fn answered(&mut self, seq: u64) {
        if let Some(i) = self.pending.iter().rposition(|&s| s == seq) {
            self.pending.drain(..=i);
            self.overflow = 0;
        }
    }

    /// A new planner process was noticed: the states still pending reached a planner
    /// that is gone, except the newest, which is re-offered to the new one.
    pub(crate) fn restarted(&mut self) {
        let pending = self.pending.len() as u64 + self.overflow;
        self.lost += pending.saturating_sub(1);
        let newest = self.pending.back().copied();
        self.pending.clear();
        self.overflow = 0;
        if let Some(seq) = newest {
            self.pending.push_back(seq);
        }
    }

    pub(crate) fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_pending_at_a_restart_are_counted_but_the_re_offered_one() {
        let mut u = Unanswered::new();
        for s in 1..=5 {
            u.published(s);
        }
        u.answered(3);
        u.answered(99); // another client's state
        u.restarted();
        assert_eq!(u.lost(), 1, "4 lost, 5 re-offered");
        u.answered(5);
        u.restarted();
        assert_eq!(u.lost(), 1, "nothing pending");
        for s in 0..100 {
            u.published(s);
        }
        u.restarted();
        assert_eq!(u.lost(), 100, "99 lost beyond the window too");
    }
}
