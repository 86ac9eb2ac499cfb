//! The scenario's reference line (`ego.reference_line`), sent to the service before
//! the first frame, so the drive objective's lateral term plans the replay as
//! `riskplan plan` plans the scenario. A scenario without one clears the service's
//! line (a running service may hold another client's).
//!
//! A line longer than the wire carries ([`MAX_REFERENCE_POINTS`]) goes as a window
//! from just behind the ego forward; once the ego has driven a part (`--resend-line-at`)
//! of the window's length, the next window goes. Not every frame: a changed line makes
//! the planner's next solve cold. Each line waits for the service's acknowledgement,
//! so the next state is planned with it; a refused line ends the replay with an error
//! naming the window, its points of `ego.reference_line`, the reason and the point to
//! fix. A scenario file allows lines the planner refuses only in a window (a vertex
//! where the line turns straight back, a point beyond the wire's coordinate bound), so
//! a later window can be refused after the first was taken.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use glam::DVec2;
use riskplan_client::{ClientError, PlannerClient};
use riskplan_service::ocp::{DEFAULT_OFFSET_CAP, ReferenceLine};
use riskplan_types::scenario::Scenario;
use riskplan_types::wire::{
    MAX_REFERENCE_COORDINATE, MAX_REFERENCE_POINTS, PlannerStatus, ReferenceLineStatus,
};

/// Points of the line kept behind the vertex nearest the ego (so the line covers it).
const BEHIND: usize = 4;

/// Default of `--resend-line-at`: the next window once the ego is half-way along the
/// current one (the half ahead still covers the horizon of lines with a point every
/// 1-2 m, see [`MAX_REFERENCE_POINTS`]).
pub const DEFAULT_RESEND_AT: f64 = 0.5;

/// The vertex of `line[from..to]` nearest `ego`, and the start of the window for it:
/// [`BEHIND`] points before it, so that the window (at most [`MAX_REFERENCE_POINTS`]
/// points) ends no later than the line.
fn window_start(line: &[[f64; 2]], ego: DVec2, from: usize, to: usize) -> (usize, usize) {
    let nearest = line[from..to.min(line.len())]
        .iter()
        .enumerate()
        .map(|(i, &p)| (from + i, DVec2::from(p).distance_squared(ego)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(from, |(i, _)| i);
    let start = nearest
        .saturating_sub(BEHIND)
        .min(line.len().saturating_sub(MAX_REFERENCE_POINTS));
    (nearest, start)
}

/// Length (m) of the polyline `points`.
fn arc_length(points: &[[f64; 2]]) -> f64 {
    points
        .windows(2)
        .map(|w| DVec2::from(w[0]).distance(DVec2::from(w[1])))
        .sum()
}

/// One line the replay sent and the service applied.
#[derive(Debug, Clone, PartialEq)]
pub struct LineWindow {
    /// The frame before whose state it was sent.
    pub frame: usize,
    /// Index of its first point in the scenario's line.
    pub first: usize,
    /// Its points (0: the service's line cleared).
    pub points: usize,
    /// Its sequence number on the wire.
    pub sequence: u64,
}

/// The scenario's line and the window of it the service holds.
pub(super) struct LineFeed {
    /// The scenario's line (empty: none).
    line: Vec<[f64; 2]>,
    /// The window in use: `line[start..start + len]`.
    start: usize,
    len: usize,
    resend_at: f64,
    timeout: Duration,
    /// The service's line counters (received, refused) before the first line.
    before: (u64, u64),
    /// The lines sent, in order.
    pub(super) sent: Vec<LineWindow>,
}

impl LineFeed {
    /// Sends the scenario's line (its first window) or clears the service's, and
    /// waits until the service has applied it.
    pub(super) fn start(
        client: &mut PlannerClient,
        s: &Scenario,
        resend_at: f64,
        timeout: f64,
    ) -> Result<Self> {
        let status = client.status()?;
        let mut feed = Self {
            line: s.reference_line.clone().unwrap_or_default(),
            start: 0,
            len: 0,
            resend_at,
            timeout: Duration::from_secs_f64(timeout),
            before: status.map_or((0, 0), |st| {
                (st.reference_lines_received, st.reference_lines_rejected)
            }),
            sent: Vec::new(),
        };
        let ego = DVec2::new(s.ego.x, s.ego.y);
        if feed.line.len() > MAX_REFERENCE_POINTS {
            tracing::info!(
                points = feed.line.len(),
                window = MAX_REFERENCE_POINTS,
                "the scenario's reference line is longer than the wire carries: \
                 sending it as windows from the ego on as it drives"
            );
        }
        let (_, first) = window_start(&feed.line, ego, 0, feed.line.len());
        feed.send(client, 0, first)?;
        Ok(feed)
    }

    /// Points of the first line in use (0: none).
    pub(super) fn first_points(&self) -> usize {
        self.sent.first().map_or(0, |w| w.points)
    }

    /// Points of the scenario's line.
    pub(super) fn line_points(&self) -> usize {
        self.line.len()
    }

    /// Before frame `frame`'s state: sends the next window if the ego at `ego` has
    /// driven `resend_at` of the current one's length and the line goes on beyond it.
    pub(super) fn update(
        &mut self,
        client: &mut PlannerClient,
        frame: usize,
        ego: DVec2,
    ) -> Result<()> {
        match self.due(ego) {
            Some(first) => self.send(client, frame, first),
            None => Ok(()),
        }
    }

    /// The start of the next window if one is due for an ego at `ego`.
    fn due(&self, ego: DVec2) -> Option<usize> {
        if self.len == 0 || self.start + self.len >= self.line.len() {
            return None;
        }
        // the nearest point ahead of the window's start (up to a window beyond its end,
        // for an ego that drove past it): never back along a line passing near itself
        let (from, to) = (self.start, self.start + 2 * self.len);
        let (nearest, next) = window_start(&self.line, ego, from, to);
        let used = arc_length(&self.line[self.start..=nearest]);
        let window = arc_length(&self.line[self.start..self.start + self.len]);
        tracing::debug!(nearest, next, used, window, "the reference line's window");
        (next > self.start && used >= self.resend_at * window).then_some(next)
    }

    /// Sends `line[first..]` (at most the wire's capacity; none: a clear) and waits
    /// for the service to apply it. A window refused (by the client before sending, or
    /// by the service) is an error naming it, see [`refusal`].
    fn send(&mut self, client: &mut PlannerClient, frame: usize, first: usize) -> Result<()> {
        let before = client.status()?.map_or(0, |st| st.reference_lines_received);
        let part = match self.line.is_empty() {
            true => &[][..],
            false => &self.line[first..(first + MAX_REFERENCE_POINTS).min(self.line.len())],
        };
        let refused = |by: &str, status: Option<ReferenceLineStatus>, code: u32| Refused {
            by: by.to_string(),
            window: self.sent.len() + 1,
            first,
            part,
            total: self.line.len(),
            frame,
            status,
            code,
        };
        let sequence = match part.is_empty() {
            false => match client.send_reference_line(part) {
                Ok(sequence) => sequence,
                Err(ClientError::InvalidReferenceLine { status, .. }) => {
                    bail!(refusal(&refused(
                        "the client (before sending)",
                        Some(status),
                        status.code()
                    )))
                }
                Err(e) => {
                    return Err(anyhow::Error::new(e)).with_context(|| {
                        format!("sending the reference line before frame {frame}")
                    });
                }
            },
            true => client
                .clear_reference_line()
                .context("clearing the service's reference line")?,
        };
        let st = client
            .wait_status(self.timeout, |st| {
                st.reference_lines_received > before && st.last_reference_line_sequence == sequence
            })
            .with_context(|| {
                format!("waiting for the service to take the reference line before frame {frame}")
            })?;
        let code = st.last_reference_line_status;
        match ReferenceLineStatus::from_u32(code) {
            Some(status) if status.is_applied() => {}
            status => bail!(refusal(&refused("the service", status, code))),
        }
        self.start = first;
        self.len = part.len();
        self.sent.push(LineWindow {
            frame,
            first,
            points: st.reference_line_points as usize,
            sequence,
        });
        Ok(())
    }

    /// The service's line counters since the first line: (received, refused), from
    /// its newest status.
    pub(super) fn counted(&self, st: &PlannerStatus) -> (u64, u64) {
        (
            st.reference_lines_received.saturating_sub(self.before.0),
            st.reference_lines_rejected.saturating_sub(self.before.1),
        )
    }
}

/// A window of the scenario's line that was refused.
struct Refused<'a> {
    /// Who refused it: the client (its checks, before sending) or the service.
    by: String,
    /// Its number (1: the first window).
    window: usize,
    /// Index of its first point in the scenario's line, its points, the line's length.
    first: usize,
    part: &'a [[f64; 2]],
    total: usize,
    /// The frame before whose state it was sent.
    frame: usize,
    /// Why (`None`: a status code this build does not know, `code`).
    status: Option<ReferenceLineStatus>,
    code: u32,
}

/// The error of a refused window, in the scenario's terms: which window (its points of
/// `ego.reference_line`), before which frame, why and, where it can be found, at which
/// point of the scenario's line, so the user knows what to fix.
fn refusal(r: &Refused) -> String {
    let why = match r.status {
        None => format!(
            "status code {} that this riskplan does not know (is the service newer?)",
            r.code
        ),
        Some(status) => {
            let at = offending_point(r.part, status)
                .map(|i| {
                    let [x, y] = r.part[i];
                    format!(", at ego.reference_line[{}] = [{x}, {y}]", r.first + i)
                })
                .unwrap_or_default();
            format!("{status:?} ({}{at})", meaning(status))
        }
    };
    // the line's own faults are the scenario's to fix; the others are a service of
    // another build (the replay cuts windows to the wire's capacity)
    let fix = match r.status {
        Some(
            ReferenceLineStatus::NonFinite
            | ReferenceLineStatus::TooFewPoints
            | ReferenceLineStatus::Degenerate,
        ) => "fix the scenario's ego.reference_line there (or remove it) and make the stream again",
        _ => "replay with --spawn (this riskplan's own service) or update the running service",
    };
    format!(
        "{} refused window {} of the scenario's reference line (ego.reference_line points \
         {}..{} of {}) before frame {}: {why}; the replay stops here: {fix}",
        r.by,
        r.window,
        r.first,
        r.first + r.part.len(),
        r.total,
        r.frame,
    )
}

/// What a refusing [`ReferenceLineStatus`] means for the line's author.
fn meaning(status: ReferenceLineStatus) -> String {
    match status {
        ReferenceLineStatus::Accepted | ReferenceLineStatus::Cleared => "taken".into(),
        ReferenceLineStatus::VersionMismatch => {
            "the service speaks another wire version: run this riskplan's service".into()
        }
        ReferenceLineStatus::NonFinite => {
            format!("a point is not finite or farther than {MAX_REFERENCE_COORDINATE} m")
        }
        ReferenceLineStatus::TooFewPoints => "fewer than 2 distinct points".into(),
        ReferenceLineStatus::OverCapacity => format!("more than {MAX_REFERENCE_POINTS} points"),
        ReferenceLineStatus::Degenerate => {
            "the line turns straight back on itself, leaving no side to offset to".into()
        }
    }
}

/// Index in `part` of the point that makes the planner refuse it with `status`, where
/// one point does: the first unusable coordinate, or the vertex where the line turns
/// straight back (found with the planner's own line builder: the shortest refused
/// prefix ends one point after it). Runs only for a refused window.
fn offending_point(part: &[[f64; 2]], status: ReferenceLineStatus) -> Option<usize> {
    match status {
        ReferenceLineStatus::NonFinite => part.iter().position(|p| {
            !p.iter()
                .all(|c| c.is_finite() && c.abs() <= MAX_REFERENCE_COORDINATE)
        }),
        ReferenceLineStatus::Degenerate => (3..=part.len())
            .find(|&n| ReferenceLine::new(&part[..n], DEFAULT_OFFSET_CAP).is_err())
            .map(|n| n - 2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first window for an ego at `ego`, as `LineFeed::start` picks it.
    fn window(line: &[[f64; 2]], ego: DVec2) -> &[[f64; 2]] {
        let (_, s) = window_start(line, ego, 0, line.len());
        &line[s..(s + MAX_REFERENCE_POINTS).min(line.len())]
    }

    #[test]
    fn a_long_line_is_cut_to_the_window_from_the_ego_on() {
        let line: Vec<[f64; 2]> = (0..1000).map(|i| [i as f64, 0.0]).collect();
        let w = window(&line, DVec2::new(300.2, 1.0));
        assert_eq!(w.len(), MAX_REFERENCE_POINTS);
        assert_eq!(w[0], [296.0, 0.0], "a few points behind the ego");
        // near the end: the last MAX points
        let w = window(&line, DVec2::new(990.0, 0.0));
        assert_eq!(w.last(), line.last());
        assert_eq!(w.len(), MAX_REFERENCE_POINTS);
        let short = &line[..10];
        assert_eq!(window(short, DVec2::ZERO), short);
    }

    #[test]
    fn the_next_window_is_due_once_the_ego_drove_the_part_of_the_window() {
        let line: Vec<[f64; 2]> = (0..1000).map(|i| [0.5 * i as f64, 0.0]).collect();
        let mut feed = LineFeed {
            line,
            start: 0,
            len: MAX_REFERENCE_POINTS,
            resend_at: 0.5,
            timeout: Duration::from_secs(1),
            before: (0, 0),
            sent: Vec::new(),
        };
        // the window is 127.5 m long: due from 63.75 m on
        assert_eq!(feed.due(DVec2::new(63.0, 0.3)), None);
        assert_eq!(feed.due(DVec2::new(64.1, 0.3)), Some(128 - BEHIND));
        // an ego beyond the window's end: the window from it
        assert_eq!(feed.due(DVec2::new(200.0, 0.0)), Some(400 - BEHIND));
        // the last window (ending with the line): nothing more to send
        feed.start = 1000 - MAX_REFERENCE_POINTS;
        assert_eq!(feed.due(DVec2::new(499.0, 0.0)), None);
        // a line the wire carries whole: never re-sent
        feed.line.truncate(100);
        (feed.start, feed.len) = (0, 100);
        assert_eq!(feed.due(DVec2::new(49.0, 0.0)), None);
    }

    #[test]
    fn the_nearest_point_is_searched_ahead_of_the_window_only() {
        // a loop: out along y = 0, back along y = 1; the ego at x = 10, nearer the way out
        let mut line: Vec<[f64; 2]> = (0..600).map(|i| [i as f64, 0.0]).collect();
        line.extend((0..600).rev().map(|i| [i as f64, 1.0]));
        let ego = DVec2::new(10.0, 0.4);
        assert_eq!(
            window_start(&line, ego, 0, line.len()),
            (10, 6),
            "the way out"
        );
        let (nearest, start) = window_start(&line, ego, 1000, line.len());
        assert_eq!(nearest, 1189, "from index 1000 on: the way back");
        assert_eq!(
            start,
            line.len() - MAX_REFERENCE_POINTS,
            "a full window to the end"
        );
    }

    #[test]
    fn a_refused_window_is_named_with_the_point_to_fix() {
        // along +x to x = 10, then straight back at point 10
        let mut line: Vec<[f64; 2]> = (0..=10).map(|i| [f64::from(i), 0.0]).collect();
        line.extend([[9.0, 0.0], [9.0, 5.0]]);
        let at = offending_point(&line[2..], ReferenceLineStatus::Degenerate);
        assert_eq!(at, Some(8), "point 10 of the line, 8 of the window from 2");
        let mut far = line.clone();
        far[7] = [2.0e6, 0.0];
        assert_eq!(
            offending_point(&far[2..], ReferenceLineStatus::NonFinite),
            Some(5)
        );
        assert_eq!(
            offending_point(&line, ReferenceLineStatus::OverCapacity),
            None
        );
        let r = Refused {
            by: "the service".into(),
            window: 2,
            first: 2,
            part: &line[2..],
            total: line.len(),
            frame: 7,
            status: Some(ReferenceLineStatus::Degenerate),
            code: 6,
        };
        let e = refusal(&r);
        for want in [
            "the service refused window 2",
            "ego.reference_line points 2..13 of 13",
            "before frame 7",
            "Degenerate (the line turns straight back",
            "at ego.reference_line[10] = [10, 0]",
        ] {
            assert!(e.contains(want), "{want:?} in {e}");
        }
        let unknown = refusal(&Refused {
            status: None,
            code: 42,
            ..r
        });
        assert!(unknown.contains("status code 42"), "{unknown}");
        assert!(unknown.contains("replay with --spawn"), "{unknown}");
        assert!(
            e.contains("fix the scenario's ego.reference_line there"),
            "{e}"
        );
    }
}
