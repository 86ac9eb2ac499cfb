//! Loss counting by sequence numbers, per publisher.
//!
//! Only an *accepted* input (a state planned on, a cloud whose map was installed) moves
//! the mark a gap is measured from, because the sequence number of a rejected input is
//! as untrustworthy as its other fields: one corrupt state numbered 2^62 must not count
//! 2^62 lost states. Inputs that arrived but were not accepted (superseded, rejected,
//! or not planned) are counted per publisher and subtracted from the next gap, so they
//! are never counted as lost either.

/// What is known of one publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mark {
    publisher: u128,
    /// The highest sequence number of an input accepted from it.
    highest: Option<u64>,
    /// Inputs from it that arrived since that one and were not accepted.
    passed_over: u64,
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
            None => Mark {
                publisher,
                highest: None,
                passed_over: 0,
            },
        };
        if self.marks.len() >= Self::CAPACITY {
            self.marks.remove(0);
        }
        self.marks.push(mark);
        self.marks.last_mut().expect("just pushed")
    }

    /// An input from `publisher` arrived and was not accepted (superseded, rejected or
    /// not planned): it is not lost, and its sequence number is not trusted.
    pub(super) fn passed_over(&mut self, publisher: u128) {
        let m = self.mark(publisher);
        m.passed_over = m.passed_over.saturating_add(1);
    }

    /// An input numbered `seq` from `publisher` was accepted; returns how many numbers
    /// between it and the highest accepted one never arrived. A sequence that goes back
    /// (a restarted publisher, a duplicate) counts no loss and does not lower the mark,
    /// so `10, 3, 11` counts 0.
    pub(super) fn accepted(&mut self, publisher: u128, seq: u64) -> u64 {
        let m = self.mark(publisher);
        let lost = m.highest.map_or(0, |high| {
            seq.saturating_sub(high)
                .saturating_sub(1)
                .saturating_sub(m.passed_over)
        });
        m.highest = Some(m.highest.map_or(seq, |high| high.max(seq)));
        m.passed_over = 0;
        lost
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
        s.passed_over(1);
        assert_eq!(s.accepted(1, 2), 0);
        // A real gap of 5 right after is counted.
        assert_eq!(s.accepted(1, 8), 5);
        // 9 and 10 superseded, 11 rejected, 12 accepted: nothing lost.
        s.passed_over(1);
        s.passed_over(1);
        s.passed_over(1);
        assert_eq!(s.accepted(1, 12), 0);
        // 13 passed over, 14-15 lost, 16 accepted.
        s.passed_over(1);
        assert_eq!(s.accepted(1, 16), 2);
        // Inputs before the first accepted one count nothing.
        s.passed_over(2);
        assert_eq!(s.accepted(2, 1 << 62), 0);
        assert_eq!(s.accepted(2, (1 << 62) + 3), 2);
    }
}
