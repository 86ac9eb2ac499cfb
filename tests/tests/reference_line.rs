//! The reference line over the wire (issue #22, item 4): the real daemon, two of them in
//! private iceoryx2 namespaces, fed the same cloud and states. Planner B also gets
//! reference lines; planner A never does, so its plans are what B's would be without
//! them.
//! - a line 1 m beside A's plan pulls B's plan towards it (the drive objective is the
//!   default), and B's status stays planned;
//! - refused lines (NaN, one point, over capacity, a foreign version) are counted and
//!   named in the status, and B's plan is A's, to the last bit that the solve is
//!   deterministic in (every node within 1e-9 m);
//! - clearing the line brings B's plan back to A's (a changed line makes the next
//!   solve cold, see `cycle::solve`).
//!
//! The distances are the test's own geometry (point to polyline), not the planner's.

use riskplan_client::PlannerClient;
use riskplan_tests::harness::{Harness, MS, WAIT, small_cloud};
use riskplan_tests::{ego, info};
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::wire::{
    MAX_REFERENCE_POINTS, PlannerStatus, ReferenceLine, ReferenceLineStatus, Trajectory,
    VehicleState,
};

/// Distance (m) of `p` from the polyline `line`.
fn distance(line: &[[f64; 2]], p: [f64; 2]) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len2 = d[0] * d[0] + d[1] * d[1];
            let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0);
            (p[0] - a[0] - t * d[0]).hypot(p[1] - a[1] - t * d[1])
        })
        .fold(f64::INFINITY, f64::min)
}

/// Mean distance of the plan's nodes after the first (the first is the state) from
/// `line`.
fn mean_offset(t: &Trajectory, line: &[[f64; 2]]) -> f64 {
    let nodes = &t.node_states()[1..];
    nodes
        .iter()
        .map(|x| distance(line, [x[0], x[1]]))
        .sum::<f64>()
        / nodes.len() as f64
}

/// Largest distance (m) between the two plans' node positions.
fn max_gap(a: &Trajectory, b: &Trajectory) -> f64 {
    assert_eq!(a.nodes(), b.nodes());
    a.node_states()
        .iter()
        .zip(b.node_states())
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// The line 1 m to the left of the plan's nodes (each node moved along its heading's
/// left normal).
fn beside(t: &Trajectory) -> Vec<[f64; 2]> {
    t.node_states()
        .iter()
        .map(|x| [x[0] - x[2].sin(), x[1] + x[2].cos()])
        .collect()
}

/// One planner and its client, fed the same inputs as the other.
struct Side {
    h: Harness,
    c: PlannerClient,
}

impl Side {
    fn start(s: &Scenario) -> Self {
        let mut h = Harness::new();
        let mut c = h.client();
        h.start(&mut c, &[]);
        let seq = c
            .publish_points(&small_cloud(s), info(s, 10 * MS))
            .expect("cloud");
        c.wait_cloud_taken(seq, WAIT).expect("the cloud is fitted");
        Side { h, c }
    }

    /// State `seq` (the scenario's ego, 10 ms apart), answered with a plan.
    fn plan(&mut self, s: &Scenario, seq: u64) -> Trajectory {
        let state = VehicleState::new(seq, 10 * MS * seq, ego(s));
        self.c.publish_state(&state).expect("state");
        let t = self.c.wait_answer(seq, WAIT).expect("an answer");
        assert!(t.is_finite());
        assert!(
            t.plan_status().is_some_and(|st| st.is_planned()),
            "{} state {seq}: {:?}",
            self.h.instance,
            t.plan_status()
        );
        t
    }

    fn line_taken(&mut self, seq: u64) -> PlannerStatus {
        self.c
            .wait_reference_line_taken(seq, WAIT)
            .expect("the line is taken")
    }
}

/// The refused messages: what a client that skips the checks (or a foreign one) sends.
fn bad_lines(good: &[[f64; 2]], first_sequence: u64) -> Vec<(ReferenceLine, ReferenceLineStatus)> {
    let ok = ReferenceLine::from_points(0, good).expect("a line");
    let mut nan = ok;
    nan.points[2][1] = f64::NAN;
    let mut one = ok;
    one.count = 1;
    let mut over = ok;
    over.count = MAX_REFERENCE_POINTS as u32 + 1;
    let mut same = ok;
    same.points[..good.len()].fill([1.0, 2.0]);
    let mut old = ok;
    old.version = 2;
    let back = ReferenceLine::from_points(0, &[[0.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
        .expect("checks pass: only the planner sees the U-turn");
    let mut v = vec![
        (nan, ReferenceLineStatus::NonFinite),
        (one, ReferenceLineStatus::TooFewPoints),
        (over, ReferenceLineStatus::OverCapacity),
        (same, ReferenceLineStatus::TooFewPoints),
        (old, ReferenceLineStatus::VersionMismatch),
        (back, ReferenceLineStatus::Degenerate),
    ];
    for (k, (m, _)) in v.iter_mut().enumerate() {
        m.sequence = first_sequence + k as u64;
    }
    v
}

#[test]
fn a_line_pulls_the_plan_a_refused_one_changes_nothing_and_clearing_restores_it() {
    let s = paper_case(1).expect("case");
    let mut a = Side::start(&s);
    let mut b = Side::start(&s);
    let (a1, b1) = (a.plan(&s, 1), b.plan(&s, 1));
    assert!(max_gap(&a1, &b1) < 1e-9, "same inputs, same plan");
    let line = beside(&a1);

    // Refused lines: counted and named, the plan is A's.
    let bad = bad_lines(&line, 1);
    for (msg, want) in &bad {
        b.c.send_reference_line_message(msg).expect("sent");
        let st = b.line_taken(msg.sequence);
        assert_eq!(
            st.last_reference_line_status,
            want.code(),
            "line {}: {:?}",
            msg.sequence,
            ReferenceLineStatus::from_u32(st.last_reference_line_status)
        );
        assert_eq!(st.reference_line_points, 0, "no line in use");
    }
    let st = b.c.status().expect("status").expect("a status");
    assert_eq!(st.reference_lines_received, bad.len() as u64);
    assert_eq!(st.reference_lines_rejected, bad.len() as u64);
    let (a2, b2) = (a.plan(&s, 2), b.plan(&s, 2));
    assert!(
        max_gap(&a2, &b2) < 1e-9,
        "refused lines change nothing: gap {} m",
        max_gap(&a2, &b2)
    );
    assert_eq!(a2.j2, b2.j2);

    // A line 1 m beside the plan pulls it over.
    let seq = b.c.send_reference_line(&line).expect("line");
    let st = b.line_taken(seq);
    assert_eq!(
        st.last_reference_line_status,
        ReferenceLineStatus::Accepted.code()
    );
    assert_eq!(st.reference_line_points as usize, line.len());
    let (a3, b3) = (a.plan(&s, 3), b.plan(&s, 3));
    let (off_a, off_b) = (mean_offset(&a3, &line), mean_offset(&b3, &line));
    eprintln!(
        "mean offset from the line: without {off_a:.3} m, with {off_b:.3} m; gap {:.3} m",
        max_gap(&a3, &b3)
    );
    assert!(off_a > 0.9, "A's plan is about 1 m from the line: {off_a}");
    // measured: 0.874 m with, 1.000 m without (the risk budget binds: J1 = J1* + eps)
    assert!(
        off_b < off_a - 0.05,
        "the line pulls the plan: {off_b} m vs {off_a} m without"
    );
    assert!(
        b3.j1 <= b3.j1_star + b3.epsilon + 1e-9,
        "still within the risk budget: J1 {} J1* {} eps {}",
        b3.j1,
        b3.j1_star,
        b3.epsilon
    );
    // a bad line now leaves this line in use
    let (mut msg, _) = bad[0];
    msg.sequence = seq + 1;
    b.c.send_reference_line_message(&msg).expect("sent");
    let st = b.line_taken(seq + 1);
    assert_eq!(
        st.last_reference_line_status,
        ReferenceLineStatus::NonFinite.code()
    );
    assert_eq!(
        st.reference_line_points as usize,
        line.len(),
        "the line stays"
    );
    let b4 = b.plan(&s, 4);
    a.plan(&s, 4);
    assert!(
        mean_offset(&b4, &line) < off_a - 0.05,
        "still pulled: {}",
        mean_offset(&b4, &line)
    );

    // Cleared: the plan returns to A's.
    let seq = b.c.clear_reference_line().expect("clear");
    let st = b.line_taken(seq);
    assert_eq!(
        st.last_reference_line_status,
        ReferenceLineStatus::Cleared.code()
    );
    assert_eq!(st.reference_line_points, 0);
    let mut gap = f64::INFINITY;
    for k in 5..8 {
        let (ak, bk) = (a.plan(&s, k), b.plan(&s, k));
        gap = max_gap(&ak, &bk);
        eprintln!("state {k}: gap after clearing {gap:.2e} m");
    }
    // measured: 0 (the cold solve after the change is A's plan)
    assert!(
        gap < 1e-6,
        "cleared: the plan is back to A's ({gap} m vs {} m with the line)",
        max_gap(&a3, &b3)
    );
    let st = b.c.status().expect("status").expect("a status");
    assert_eq!(st.reference_lines_received, bad.len() as u64 + 3);
    assert_eq!(st.reference_lines_rejected, bad.len() as u64 + 1);
}
