//! Loss counting by sequence numbers, per publisher.
//!
//! Only an *accepted* input (a state planned on, a cloud whose map was installed) moves
//! the mark a gap is measured from, because the sequence number of a rejected input is
//! as untrustworthy as its other fields: one corrupt state numbered 2^62 must not count
//! 2^62 lost states. Inputs that arrived but were not accepted are never counted as
//! lost:
//! - a *rejected* input (examined and refused, or not planned) is counted, and the
//!   count is taken off the next gap, whatever its number says;
//! - a *superseded* input (never examined) is remembered by its number above the mark,
//!   because clouds are accepted out of arrival order: one is fitted while newer ones
//!   arrive and supersede each other, so a superseded cloud can belong to the gap after
//!   the next accepted one.

/// True when a sample from `publisher` stamped `timestamp_ns` replaces the candidate
/// `(candidate_publisher, candidate_timestamp_ns)`: a later sample of the same
/// publisher always does, another publisher's only if it is not older.
pub(super) fn replaces(candidate: Option<(u128, u64)>, publisher: u128, timestamp_ns: u64) -> bool {
    match candidate {
        Some((p, t)) => p == publisher || timestamp_ns >= t,
        None => true,
    }
}

/// Runs of numbers above the mark remembered per publisher. A publisher's inputs
/// arrive in order, so what is superseded while one is fitted is one run of
/// consecutive numbers, however many: runs break only at a real gap or an accepted
/// or rejected input.
const REMEMBERED: usize = 8;

/// What is known of one publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mark {
    publisher: u128,
    /// The highest sequence number of an input accepted from it.
    highest: Option<u64>,
    /// Inclusive runs `(first, last)` above `highest` of superseded inputs from it
    /// (the first `len`), disjoint.
    passed: [(u64, u64); REMEMBERED],
    len: usize,
    /// Inputs from it rejected since the last accepted one.
    rejected: u64,
}

impl Mark {
    fn new(publisher: u128) -> Self {
        Self {
            publisher,
            highest: None,
            passed: [(0, 0); REMEMBERED],
            len: 0,
            rejected: 0,
        }
    }

    fn remember(&mut self, seq: u64) {
        let runs = &mut self.passed[..self.len];
        if self.highest.is_some_and(|h| seq <= h)
            || runs.iter().any(|&(a, b)| (a..=b).contains(&seq))
        {
            return;
        }
        // Next to a run (the usual case: the number after the last one): extend it.
        if let Some(r) = runs.iter_mut().find(|r| r.1.checked_add(1) == Some(seq)) {
            r.1 = seq;
            return;
        }
        if let Some(r) = runs.iter_mut().find(|r| seq.checked_add(1) == Some(r.0)) {
            r.0 = seq;
            return;
        }
        if self.len < REMEMBERED {
            self.passed[self.len] = (seq, seq);
            self.len += 1;
        } else if let Some(i) = (0..self.len).max_by_key(|&i| self.passed[i].0)
            && seq < self.passed[i].0
        {
            // Full: forget the highest run (the least likely to lie in a real gap).
            self.passed[i] = (seq, seq);
        }
    }

    /// Accepts `seq`: the numbers between the mark and it that never arrived.
    fn accept(&mut self, seq: u64) -> u64 {
        let lost = self.highest.map_or(0, |high| {
            let arrived: u64 = self.passed[..self.len]
                .iter()
                .map(|&(a, b)| {
                    // the numbers of [a, b] inside (high, seq)
                    let (lo, hi) = (a.max(high.saturating_add(1)), b.min(seq.saturating_sub(1)));
                    if lo <= hi { hi - lo + 1 } else { 0 }
                })
                .sum();
            seq.saturating_sub(high)
                .saturating_sub(1)
                .saturating_sub(arrived)
                .saturating_sub(self.rejected)
        });
        self.rejected = 0;
        let high = self.highest.map_or(seq, |h| h.max(seq));
        self.highest = Some(high);
        let mut kept = 0;
        for i in 0..self.len {
            let (a, b) = self.passed[i];
            if b > high {
                self.passed[kept] = (a.max(high + 1), b);
                kept += 1;
            }
        }
        self.len = kept;
        lost
    }
}

/// Per-publisher marks. Bounded: the least recently seen publisher is forgotten first.
/// Never allocates after construction.
pub(super) struct Sequences {
    marks: Vec<Mark>,
}

impl Sequences {
    pub(super) const CAPACITY: usize = 16;

    pub(super) fn new() -> Self {
        Self {
            marks: Vec::with_capacity(Self::CAPACITY + 1),
        }
    }

    /// The mark of `publisher`, moved to the most recent end (created if new).
    fn mark(&mut self, publisher: u128) -> &mut Mark {
        let mark = match self.marks.iter().position(|m| m.publisher == publisher) {
            Some(i) => self.marks.remove(i),
            None => Mark::new(publisher),
        };
        if self.marks.len() >= Self::CAPACITY {
            self.marks.remove(0);
        }
        self.marks.push(mark);
        self.marks.last_mut().expect("just pushed")
    }

    /// The input numbered `seq` from `publisher` arrived and a newer one replaced it
    /// before it was examined: it is not lost, and its number moves no mark.
    pub(super) fn superseded(&mut self, publisher: u128, seq: u64) {
        self.mark(publisher).remember(seq);
    }

    /// An input from `publisher` arrived and was rejected (or not planned): it is not
    /// lost, and its number (as untrusted as the rest of it) is not used.
    pub(super) fn rejected(&mut self, publisher: u128) {
        let m = self.mark(publisher);
        m.rejected = m.rejected.saturating_add(1);
    }

    /// An input numbered `seq` from `publisher` was accepted; returns how many numbers
    /// between it and the highest accepted one never arrived. A sequence that goes back
    /// (a restarted publisher, a duplicate) counts no loss and does not lower the mark,
    /// so `10, 3, 11` counts 0.
    pub(super) fn accepted(&mut self, publisher: u128, seq: u64) -> u64 {
        self.mark(publisher).accept(seq)
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.marks.len()
    }

    #[cfg(test)]
    fn capacity(&self) -> usize {
        self.marks.capacity()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_state_across_publishers() {
        assert!(replaces(None, 1, 0));
        assert!(
            replaces(Some((1, 50)), 1, 10),
            "same publisher: later sample"
        );
        assert!(!replaces(Some((1, 50)), 2, 10), "other publisher: older");
        assert!(replaces(Some((1, 50)), 2, 50));
    }

    #[test]
    fn gaps_are_counted_per_publisher() {
        let mut s = Sequences::new();
        assert_eq!(s.accepted(1, 1), 0);
        assert_eq!(s.accepted(2, 100), 0);
        assert_eq!(s.accepted(1, 2), 0);
        assert_eq!(s.accepted(1, 5), 2);
        assert_eq!(s.accepted(2, 101), 0);
        // Going back is not a gap, and does not make the next number look like one.
        assert_eq!(s.accepted(2, 50), 0);
        assert_eq!(s.accepted(2, 102), 0);
        assert_eq!(s.accepted(2, 104), 1);
        // The largest sequence number does not overflow.
        assert_eq!(s.accepted(3, u64::MAX - 1), 0);
        assert_eq!(s.accepted(3, u64::MAX), 0);
        assert_eq!(s.accepted(3, u64::MAX), 0);
        assert_eq!(s.accepted(3, 0), 0);
        for p in 10..40 {
            s.accepted(p, 1);
        }
        assert!(s.len() <= Sequences::CAPACITY);
        assert_eq!(s.capacity(), Sequences::CAPACITY + 1);
    }

    #[test]
    fn a_rejected_input_moves_no_mark_and_inputs_passed_over_are_not_lost() {
        let mut s = Sequences::new();
        assert_eq!(s.accepted(1, 1), 0);
        // A corrupt input numbered 2^62, rejected: no loss, now or at the next one.
        s.rejected(1);
        assert_eq!(s.accepted(1, 3), 0, "2 arrived (with a corrupt number)");
        // A real gap of 5 right after is counted.
        assert_eq!(s.accepted(1, 9), 5);
        // A corrupt number, then a gap of 5: the corrupt one arrived, 5 did not.
        s.rejected(1);
        assert_eq!(s.accepted(1, 16), 5);
        // 17 and 18 superseded, 19 rejected, 20 accepted: nothing lost.
        s.superseded(1, 17);
        s.superseded(1, 18);
        s.rejected(1);
        assert_eq!(s.accepted(1, 20), 0);
        // 21 superseded, 22-23 lost, 24 accepted; twelve rejected in a row lose nothing.
        s.superseded(1, 21);
        assert_eq!(s.accepted(1, 24), 2);
        for _ in 0..12 {
            s.rejected(1);
        }
        assert_eq!(s.accepted(1, 37), 0);
        // A superseded input numbered 2^62 hides no later gap.
        s.superseded(1, 1 << 62);
        assert_eq!(s.accepted(1, 40), 2);
        // Inputs before the first accepted one count nothing.
        s.superseded(2, 7);
        assert_eq!(s.accepted(2, 1 << 62), 0);
        assert_eq!(s.accepted(2, (1 << 62) + 3), 2);
    }

    #[test]
    fn clouds_accepted_out_of_arrival_order_lose_nothing() {
        // Cloud 2 is fitted while 3 and 4 arrive; 4 supersedes 3 before 2's fit ends.
        let mut s = Sequences::new();
        assert_eq!(s.accepted(1, 1), 0);
        s.superseded(1, 3);
        assert_eq!(s.accepted(1, 2), 0);
        assert_eq!(s.accepted(1, 4), 0, "3 arrived (superseded), none lost");
        // Many superseded while one is fitted (a starved fit thread): one run, none
        // lost, however many.
        for seq in 6..100 {
            s.superseded(1, seq);
        }
        assert_eq!(s.accepted(1, 5), 0);
        assert_eq!(s.accepted(1, 100), 0, "6..=99 arrived");
        // Runs broken by real gaps: only the gaps count, also split by an accept.
        for seq in (101..110).chain(112..120).chain(125..130) {
            s.superseded(1, seq);
        }
        assert_eq!(s.accepted(1, 115), 2, "110 and 111 lost");
        assert_eq!(s.accepted(1, 131), 5 + 1, "120..=124 and 130 lost");
    }

    #[test]
    fn more_broken_runs_than_remembered_forget_the_highest_first() {
        let mut s = Sequences::new();
        assert_eq!(s.accepted(1, 0), 0);
        // 2 * REMEMBERED runs of one number each, every other number lost.
        let runs = 2 * REMEMBERED as u64;
        for k in 0..runs {
            s.superseded(1, 2 * k + 1);
        }
        // The lowest REMEMBERED runs are kept: only the even numbers between are lost.
        let kept_top = 2 * (REMEMBERED as u64 - 1) + 1;
        assert_eq!(s.accepted(1, kept_top + 1), REMEMBERED as u64 - 1);
        // The forgotten ones are counted lost with the real gaps (an upper bound).
        assert_eq!(s.accepted(1, 2 * runs), runs - 1);
    }
}
