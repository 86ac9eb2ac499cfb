//! What the garbage soak checks on the service's status after every input: the
//! counter invariant of the status topic, and that an input moved exactly the counters
//! it should (one state: `states_received`, `cycles_served` and its status's count;
//! one cloud: `clouds_received`, `clouds_finished`, and `fits` only if it was valid).
//! Failures are gathered by (counter, input kind), so a bug that fires on every
//! garbage input is one line with a count, not thousands.

use std::collections::BTreeMap;

use riskplan_types::wire::PlannerStatus;

/// How an input should move the counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Moves {
    /// A state answered with status `code`.
    State { code: u32 },
    /// A cloud, fitted (`valid`) or rejected.
    Cloud { valid: bool },
}

/// The counters of [`PlannerStatus`] the check compares, by name.
fn counters(s: &PlannerStatus) -> [(&'static str, u64); 13] {
    [
        ("states_received", s.states_received),
        ("cycles_served", s.cycles_served),
        ("superseded_states", s.superseded_states),
        ("dropped_states", s.dropped_states),
        ("failed_cycles", s.failed_cycles),
        ("timer_cycles", s.timer_cycles),
        ("clouds_received", s.clouds_received),
        ("clouds_finished", s.clouds_finished),
        ("fits", s.fits),
        ("superseded_clouds", s.superseded_clouds),
        ("dropped_clouds", s.dropped_clouds),
        ("undelivered_trajectories", s.undelivered_trajectories),
        ("dead_nodes_cleaned", s.dead_nodes_cleaned),
    ]
}

/// The expected change of counter `name` for `moves`.
fn expected(name: &str, moves: Moves) -> u64 {
    match (moves, name) {
        (Moves::State { .. }, "states_received" | "cycles_served") => 1,
        (Moves::Cloud { .. }, "clouds_received" | "clouds_finished") => 1,
        (Moves::Cloud { valid: true }, "fits") => 1,
        _ => 0,
    }
}

/// Messages for every counter that moved other than `moves` says between `before`
/// and `after` (the status right after the input was answered or finished).
pub(super) fn counter_moves(
    before: &PlannerStatus,
    after: &PlannerStatus,
    moves: Moves,
) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for ((name, b), (_, a)) in counters(before).into_iter().zip(counters(after)) {
        let want = expected(name, moves);
        let got = a.wrapping_sub(b) as i64;
        if got != want as i64 {
            out.push((
                name.to_string(),
                format!("{name} moved by {got:+} (expected {want:+})"),
            ));
        }
    }
    for (code, (b, a)) in before
        .status_counts
        .iter()
        .zip(&after.status_counts)
        .enumerate()
    {
        let want = match moves {
            Moves::State { code: c } => u64::from(c as usize == code),
            Moves::Cloud { .. } => 0,
        };
        let got = a.wrapping_sub(*b) as i64;
        if got != want as i64 {
            let name = format!("status_counts[{code}]");
            out.push((
                name.clone(),
                format!("{name} moved by {got:+} (expected {want:+})"),
            ));
        }
    }
    out
}

/// The status topic's invariant (README "Guarantees"): every state that reached the
/// planner was answered or counted.
pub(super) fn invariant(s: &PlannerStatus) -> Option<String> {
    let answered = (s.cycles_served as i128) - (s.timer_cycles as i128)
        + (s.superseded_states as i128)
        + (s.failed_cycles as i128);
    (s.states_received as i128 != answered).then(|| {
        format!(
            "counter invariant broken: states_received {} != cycles_served {} - timer_cycles {} \
             + superseded_states {} + failed_cycles {}",
            s.states_received,
            s.cycles_served,
            s.timer_cycles,
            s.superseded_states,
            s.failed_cycles
        )
    })
}

/// One kind of failure: how often it happened and its first occurrence.
#[derive(Debug, Clone)]
struct Seen {
    count: u64,
    first: String,
}

/// Failures gathered by (what failed, input kind).
#[derive(Debug, Clone, Default)]
pub(super) struct Failures {
    seen: BTreeMap<(String, String), Seen>,
}

impl Failures {
    /// Records `message` under (`what`, `kind`); the first message of each is kept.
    pub(super) fn add(&mut self, what: &str, kind: &str, message: String) {
        self.seen
            .entry((what.to_string(), kind.to_string()))
            .and_modify(|s| s.count += 1)
            .or_insert(Seen {
                count: 1,
                first: message,
            });
    }

    /// One line per (what, kind): the first message and how often it happened.
    pub(super) fn lines(&self) -> Vec<String> {
        self.seen
            .values()
            .map(|s| match s.count {
                1 => s.first.clone(),
                n => format!("{} ({n} times; the first shown)", s.first),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_garbage_sequence_that_moves_dropped_states_is_named() {
        let before = PlannerStatus::default();
        let mut after = before;
        after.states_received = 1;
        after.cycles_served = 1;
        after.status_counts[13] = 1;
        assert!(counter_moves(&before, &after, Moves::State { code: 13 }).is_empty());
        after.dropped_states = (1 << 62) - 2;
        let m = counter_moves(&before, &after, Moves::State { code: 13 });
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].0, "dropped_states");
        assert!(m[0].1.contains("+4611686018427387902"), "{}", m[0].1);
        let cloud = counter_moves(&before, &after, Moves::Cloud { valid: false });
        assert!(cloud.iter().any(|(n, _)| n == "states_received"));
        assert!(invariant(&after).is_none());
        after.states_received = 2;
        assert!(invariant(&after).is_some_and(|m| m.contains("states_received 2")));
    }

    #[test]
    fn failures_are_gathered_by_what_and_kind() {
        let mut f = Failures::default();
        f.add("dropped_states", "state-version", "first".into());
        f.add("dropped_states", "state-version", "second".into());
        f.add("status", "cloud-empty", "other".into());
        let lines = f.lines();
        assert_eq!(lines.len(), 2);
        assert!(
            lines
                .iter()
                .any(|l| l == "first (2 times; the first shown)")
        );
    }
}
